"""The sweep signal: how many whole input cycles each frequency holds, settle and analysed."""

from __future__ import annotations

import math
from dataclasses import dataclass

from spanmorph_ros.analysis.sweep.options import SweepOptions
from spanmorph_ros.core.sysid import InsufficientDataError, check_sampling

__all__ = ["RunPlan", "plan", "settle_count"]


@dataclass(frozen=True)
class RunPlan:
    """One frequency of a sim sweep: cycles to run and the first analysed sample."""

    omega: float
    settle_cycles: int
    cycles: int
    start: int


def _whole_cycles(cycles: float, seconds: float, period: float) -> int:
    """The fewest whole cycles of ``period`` [s] that are at least ``cycles`` cycles and ``seconds`` [s]."""
    return max(math.ceil(cycles), math.ceil(seconds / period - 1e-9))


def settle_count(options: SweepOptions, period: float) -> int:
    """Whole input cycles of ``period`` [s] dropped before the analysed window (``settle_cycles``,
    ``settle_time``)."""
    return _whole_cycles(options.settle_cycles, options.settle_time, period)


def plan(options: SweepOptions) -> list[RunPlan]:
    """Cycles per frequency (whole cycles: settle, then analysed).

    Raises:
        NyquistError: a frequency is at or above pi/dt.
        InsufficientDataError: ``cycles`` is below ``min_cycles``.
    """
    if options.cycles < options.min_cycles:
        raise InsufficientDataError(f"{options.cycles:g} cycles per frequency cannot be fitted; need at "
                                    f"least min_cycles = {options.min_cycles:g}")
    out = []
    for w in sorted(options.freqs):
        check_sampling(w, options.dt)
        period = 2 * math.pi / w
        settle = settle_count(options, period)
        cycles = _whole_cycles(options.cycles, options.window, period)
        out.append(RunPlan(w, settle, cycles, round(settle * period / options.dt)))
    return out
