"""The frequency-response analysis of one joint's sweep records: sine fit per frequency, one model
per band, and the cross-validation of every band model against every record (Fig 9)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from spanmorph_ros.analysis.sweep.bag import SweepTopics
from spanmorph_ros.analysis.sweep.options import SweepOptions
from spanmorph_ros.analysis.sweep.segment import read_bag_sweep
from spanmorph_ros.core.sysid import (
    Band,
    Dataset,
    FrequencyPoint,
    Model,
    SysidError,
    TimeFit,
    Validation,
    fit_time_domain,
    frequency_point,
    validate,
)

__all__ = ["BandResult", "JointResult", "PointResult", "analyse", "analyse_bag"]


@dataclass(frozen=True)
class PointResult:
    """The sine fit at one frequency; ``problems`` non-empty: flagged, not used in band fits.

    ``nominal`` is the requested frequency [rad/s], ``point.omega`` the one analysed (a bag's
    estimate)."""

    nominal: float
    point: FrequencyPoint
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Usable."""
        return not self.problems


@dataclass(frozen=True)
class BandResult:
    """One band's model; ``problems`` non-empty: flagged (or no model could be fitted); ``notes``:
    worth knowing, not a flag (e.g. an integrator-like band)."""

    band: Band
    freqs: tuple[float, ...]
    fit: TimeFit | None
    problems: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Fitted and good enough to tune on."""
        return self.fit is not None and not self.problems


@dataclass(eq=False)
class JointResult:
    """Everything :func:`analyse` finds for one joint (``validation`` keyed (band name, nominal omega))."""

    joint: str
    records: list[Dataset]
    points: list[PointResult]
    bands: list[BandResult]
    validation: dict[tuple[str, float], Validation] = field(default_factory=dict)


def _point(data: Dataset, nominal: float, options: SweepOptions) -> PointResult:
    """The sine fit of a record swept at ``nominal`` [rad/s]; flagged below ``min_r2``, ``min_input_r2``."""
    p = frequency_point(data, options.min_cycles)
    problems = []
    if p.r2 < options.min_r2:
        problems.append(f"angle sine fit R^2 {p.r2:.3f} < min_r2 {options.min_r2:g} (not a response at "
                        f"{nominal:g} rad/s)")
    if p.r2_input < options.min_input_r2:
        problems.append(f"voltage sine fit R^2 {p.r2_input:.3f} < min_input_r2 {options.min_input_r2:g}")
    return PointResult(nominal, p, tuple(problems))


def _nominal(data: Dataset, options: SweepOptions) -> float:
    """The frequency of ``options.freqs`` [rad/s] nearest (in log scale) a record's frequency."""
    omega = data.omega
    assert omega is not None
    return min(options.freqs, key=lambda w: abs(math.log(w / omega)))


def _notes(model: Model, options: SweepOptions) -> tuple[str, ...]:
    """What is worth knowing about a band model, not a flag: a first order whose tau [s] reached its
    search bound is integrator-like."""
    if model.order == 1 and model.tau > 0.99 * options.fit.tau_max:
        return (f"integrator-like: tau reached the search bound {options.fit.tau_max:g} s, only K/tau = "
                f"{model.gain / model.tau:.4g} rad/(V s) is determined",)
    return ()


def _band(band: Band, swept: Sequence[float], usable: Sequence[tuple[float, Dataset]], options: SweepOptions
          ) -> BandResult:
    """``band``'s model fitted on the ``usable`` (nominal frequency [rad/s], record) pairs inside it;
    ``swept``: every nominal frequency [rad/s] inside it (named when none is usable)."""
    chosen = [(w, d) for w, d in usable if band.contains(w)]
    if not chosen:
        return BandResult(band, (), None, (f"no usable record in {band.name} rad/s (swept: "
                                           f"{', '.join(f'{w:g}' for w in swept)})",))
    freqs = tuple(w for w, _ in chosen)
    try:
        fit = fit_time_domain([d for _, d in chosen], options.order, options.delay, options=options.fit)
    except SysidError as exc:
        return BandResult(band, freqs, None, (str(exc),))
    problems = [f"fit R^2 {r2:.3f} < min_model_r2 {options.min_model_r2:g} at {w:g} rad/s"
                for w, r2 in zip(freqs, fit.r2, strict=True) if r2 < options.min_model_r2]
    return BandResult(band, freqs, fit, tuple(problems), _notes(fit.model, options))


def _validation(bands: Sequence[BandResult], nominal: Sequence[float], records: Sequence[Dataset]
                ) -> dict[tuple[str, float], Validation]:
    """Every fitted band model simulated against every record, keyed (band name, nominal [rad/s])."""
    return {(b.band.name, w): validate(b.fit.model, d) for b in bands if b.fit is not None
            for w, d in zip(nominal, records, strict=True)}


def analyse(joint: str, records: Sequence[Dataset], options: SweepOptions) -> JointResult:
    """Sine fits, band models and the validation matrix of one joint's sweep records.

    Raises:
        InsufficientDataError / NyquistError: a record cannot be fitted at all (see frequency_point).
    """
    nominal = [_nominal(d, options) for d in records]
    points = [_point(d, w, options) for d, w in zip(records, nominal, strict=True)]
    usable = [(w, d) for w, d, p in zip(nominal, records, points, strict=True) if p.ok]
    bands = []
    for band in options.band_list:
        swept = [w for w in nominal if band.contains(w)]
        if swept:
            bands.append(_band(band, swept, usable, options))
    return JointResult(joint, list(records), points, bands, _validation(bands, nominal, records))


def analyse_bag(path: str | Path, joints: Sequence[str], options: SweepOptions | None = None,
                topics: SweepTopics | None = None) -> dict[str, JointResult]:
    """Analyse a recorded sweep: the hook for a sweep run through the live ROS graph.

    Record ``topics.command`` (``/valve/<joint>/command``, ValveCommand.volts) and
    ``topics.state`` (``/joints/state``) while the sweep runs the frequencies of ``options.freqs``
    one after the other, each for at least settle + ``cycles`` cycles; then call this on the bag.
    """
    options = options or SweepOptions()
    records = read_bag_sweep(path, joints, options, topics)
    return {j: analyse(j, recs, options) for j, recs in records.items()}
