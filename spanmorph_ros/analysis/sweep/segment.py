"""A recorded sweep split into one record per frequency, by the input cycles between zero crossings."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from spanmorph_ros.analysis.sweep.bag import Recording, SweepTopics, read_bag
from spanmorph_ros.analysis.sweep.design import settle_count
from spanmorph_ros.analysis.sweep.options import SweepError, SweepOptions
from spanmorph_ros.core.sysid import Dataset, InsufficientDataError, check_sampling

__all__ = ["read_bag_sweep", "segment"]


def _upward_crossings(u: np.ndarray, t_start: np.ndarray, level: float) -> np.ndarray:
    """Times [s] the held input rises through 0, with hysteresis ``level`` [V] against chatter.

    A record that starts rising within ``level`` of 0 (a sine from phase 0) and one that ends rising
    within two samples of 0 (a record of whole cycles) get those crossings, extrapolated.
    """
    state, last_low, out = 0, -1, []
    first = u[1] - u[0]
    if abs(u[0]) <= level and first > 0.0 and u[0] - first <= 0.0:
        state, out = 1, [t_start[0] - (t_start[1] - t_start[0]) * u[0] / first]
    for k, v in enumerate(u):
        if v < -level:
            state, last_low = -1, k
        elif v > level and state == -1:
            state = 1
            j = k - 1
            while j > last_low and u[j] > 0.0:
                j -= 1
            a, b = u[j], u[j + 1]
            out.append(t_start[j] + (t_start[j + 1] - t_start[j]) * (-a / (b - a) if b != a else 0.0))
    step = u[-1] - u[-2]
    if state == -1 and u[-1] <= 0.0 < u[-1] + 2 * step:
        out.append(t_start[-1] + (t_start[-1] - t_start[-2]) * (-u[-1] / step))
    return np.array(out)


def _cycle_labels(crossings: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    """Per input cycle between consecutive ``crossings`` [s]: the index of the frequency of ``freqs``
    [rad/s, ascending] it is classed to, -1 for none.

    The cycle's log frequency (median of 5 neighbouring cycles, against timing jitter) is classed to
    the nearest of ``freqs`` if within half the log gap to that frequency's neighbours (0.2 with one).
    """
    logw = np.log(2 * math.pi / np.diff(crossings))
    smooth = np.array([np.median(logw[max(0, i - 2):i + 3]) for i in range(len(logw))])
    nearest = np.abs(smooth[:, None] - np.log(freqs)[None, :]).argmin(axis=1)
    gaps = np.diff(np.log(freqs))
    half = np.minimum(np.append(gaps, np.inf), np.insert(gaps, 0, np.inf)) / 2 if len(freqs) > 1 else [0.2]
    return np.where(np.abs(smooth - np.log(freqs[nearest])) < np.asarray(half)[nearest], nearest, -1)


def _longest_runs(label: np.ndarray) -> dict[int, tuple[int, int]]:
    """Per class (label >= 0): the first and last cycle index of its longest run (the earliest if tied)."""
    runs: dict[int, tuple[int, int]] = {}
    i = 0
    while i < len(label):
        j = i
        while j + 1 < len(label) and label[j + 1] == label[i]:
            j += 1
        if label[i] >= 0 and (label[i] not in runs or j - i > runs[label[i]][1] - runs[label[i]][0]):
            runs[int(label[i])] = (i, j)
        i = j + 1
    return runs


def _check_found(joint: str, freqs: np.ndarray, runs: dict[int, tuple[int, int]]) -> None:
    """Raise :class:`SweepError` naming every frequency of ``freqs`` [rad/s] with no run."""
    missing = [f"{w:g}" for k, w in enumerate(freqs) if k not in runs]
    if missing:
        found = ", ".join(f"{freqs[k]:g}" for k in sorted(runs)) or "none"
        raise SweepError(f"{joint}: no sweep segment at {', '.join(missing)} rad/s in the recording "
                         f"(found {found}); pass --freqs with the frequencies recorded")


def _cut(rec: Recording, crossings: np.ndarray, cycles: tuple[int, int], nominal: float,
         options: SweepOptions) -> Dataset:
    """The record of input cycles ``cycles`` (first, last index; classed to ``nominal`` [rad/s]) from
    ``rec``, its frequency [rad/s] from their mean period, its settle cycles dropped.

    Raises:
        InsufficientDataError: fewer than ``min_cycles`` cycles are left after the settle.
    """
    first, last = cycles
    t_start = rec.t - rec.dt
    t_a, t_b = crossings[first], crossings[last + 1]
    n_cycles = last - first + 1
    omega = 2 * math.pi * n_cycles / (t_b - t_a)
    period = 2 * math.pi / omega
    settle = settle_count(options, period)
    analysed = n_cycles - settle
    if analysed < options.min_cycles:
        raise InsufficientDataError(f"{rec.joint} {nominal:g} rad/s: {n_cycles} cycles recorded, "
                                    f"{settle} settle, {max(analysed, 0)} left to fit; need at least "
                                    f"{options.min_cycles:g}")
    a = int(np.searchsorted(t_start, t_a))
    b = int(np.searchsorted(t_start, t_b))
    start = int(np.searchsorted(t_start, t_a + settle * period)) - a
    return Dataset(rec.u[a:b], rec.y[a:b], rec.dt, omega=omega, start=start,
                   name=f"{rec.joint} {nominal:g} rad/s")


def segment(rec: Recording, options: SweepOptions) -> list[Dataset]:
    """Split a recorded sweep into one record per frequency of ``options.freqs``.

    Each input cycle (between upward zero crossings of the command) is classed to the nearest
    frequency in log scale (median of 5 neighbouring cycles, against timing jitter) if it is
    within the gap to the neighbouring frequencies; the longest run of one class is that
    frequency's record, its frequency estimated from the run's mean period. The settle cycles are
    dropped as in a sim sweep.

    Raises:
        SweepError: a frequency is not in the recording (all missing ones are named).
        InsufficientDataError: a frequency has fewer than ``min_cycles`` analysed cycles.
        NyquistError: a frequency is at or above pi/dt.
    """
    for w in options.freqs:
        check_sampling(w, rec.dt)
    amp = 0.5 * float(np.percentile(rec.u, 99) - np.percentile(rec.u, 1))
    crossings = _upward_crossings(rec.u, rec.t - rec.dt, 0.25 * amp)
    freqs = np.array(sorted(options.freqs))
    if len(crossings) < 3:
        raise SweepError(f"{rec.joint}: the command rises through its centre {len(crossings)} times; a sweep "
                         "needs whole input cycles")
    runs = _longest_runs(_cycle_labels(crossings, freqs))
    _check_found(rec.joint, freqs, runs)
    return [_cut(rec, crossings, cycles, float(freqs[k]), options) for k, cycles in sorted(runs.items())]


def read_bag_sweep(path: str | Path, joints: Sequence[str], options: SweepOptions,
                   topics: SweepTopics | None = None) -> dict[str, list[Dataset]]:
    """Records per joint from a recorded sweep (:func:`read_bag` then :func:`segment`)."""
    return {j: segment(read_bag(path, j, options, topics), options) for j in joints}
