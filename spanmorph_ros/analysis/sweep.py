"""The frequency-response sweep of paper §II.A.2 (Figs 8-10): run or read it, analyse it, plot it.

A sweep holds ``u = offset + amplitude sin(w t)`` [V] on one valve at each frequency in turn and
samples the joint angle at ``dt`` (the paper: 3 bar, 3-7 V, 50 Hz, 0.1-100 rad/s). Each record is
analysed after ``settle`` (at least ``settle_cycles`` cycles and ``settle_time`` s) over a window of
at least ``cycles`` cycles and ``window`` s. Analysis (:func:`analyse`): a sine fit per frequency
(gain, phase: :func:`~spanmorph_ros.core.sysid.frequency_point`), one model per band fitted on the
records of the frequencies in the band (:func:`~spanmorph_ros.core.sysid.fit_time_domain`), and the
cross-validation of every band model against every record (Fig 9). Input = valve voltage minus
the valve centre [V], output = joint angle [rad], gains rad/V; human-facing output in deg.

Sources: :func:`run_sim_sweep` (the simulated single-joint bench, offline, one process per run) and
:func:`read_bag_sweep` (a recorded sweep: ``/valve/<joint>/command`` and ``/joints/state``, split
into one record per frequency). :func:`analyse_bag` is the whole path from a bag, the hook for a
sweep driven through the live ROS graph. Quality is checked, never assumed: a frequency whose sine
fit explains less than ``min_r2`` of the angle's de-trended variance is flagged and left out of
the band fits; a band model whose fit R^2 is below ``min_model_r2`` on one of its records is
flagged (``spanmorph tune`` refuses it).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spanmorph_ros.analysis.experiments import SineSpec, run_many
from spanmorph_ros.core.config import ConfigError, param, section
from spanmorph_ros.core.plant.rig import PlantParams
from spanmorph_ros.core.sysid import (
    Band,
    Dataset,
    FitOptions,
    FrequencyPoint,
    InsufficientDataError,
    Model,
    SysidError,
    TimeFit,
    Validation,
    check_sampling,
    fit_time_domain,
    frequency_point,
    validate,
)
from spanmorph_ros.recording.errors import UnknownTopicError
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros.topics import JOINTS_STATE, VALVE_COMMAND

PAPER_FREQS = (0.1, 0.5, 1.0, 3.0, 5.0, 7.0, 10.0, 15.0, 25.0, 50.0, 100.0)
"""The paper's sweep frequencies [rad/s] (Fig 8)."""
PAPER_BANDS = ("0.1-1", "1-3", "3-5", "5-7", "7-10")
"""The paper's model bands [rad/s] (Fig 9)."""
PAPER_VALIDATION = (0.5, 1.0, 3.0, 5.0, 7.0)
"""The frequencies of the paper's Fig 9 panels [rad/s]."""
FORMAT = "spanmorph-sysid/1"
"""``format`` of results.json."""
DEG = 180.0 / math.pi


class SweepError(SysidError):
    """A sweep cannot be run or read as asked (missing frequency, joint or data)."""


@dataclass(frozen=True)
class SweepOptions:
    """A sweep and its analysis (defaults: the paper's §II.A.2)."""

    freqs: tuple[float, ...] = param(PAPER_FREQS, "input frequencies", unit="rad/s", lo=1e-3, hi=1e4)
    offset: float = param(5.0, "input sine offset", unit="V", lo=0.0, hi=10.0)
    amplitude: float = param(2.0, "input sine amplitude (the paper's 3-7 V)", unit="V", lo=0.01, hi=5.0)
    supply: float = param(3.0e5, "supply pressure, gauge (sim)", unit="Pa", lo=1.0e4, hi=2.0e6)
    dt: float = param(0.02, "sampling period (50 Hz as the paper)", unit="s", lo=1e-4, hi=1.0)
    cycles: float = param(3.0, "fewest input cycles analysed per frequency", lo=0.5, hi=1000.0)
    window: float = param(5.0, "shortest analysed window per frequency (the paper's 5 s)", unit="s", lo=0.0,
                          hi=1e4)
    settle_cycles: float = param(1.0, "fewest input cycles dropped before the window", lo=0.0, hi=1000.0)
    settle_time: float = param(5.0, "shortest time dropped before the window (the start-up drift)",
                               unit="s", lo=0.0, hi=1e4)
    min_cycles: float = param(2.0, "a window with fewer input cycles is refused", lo=0.5, hi=1000.0)
    min_r2: float = param(0.5, "a frequency whose angle sine fit explains less of the de-trended variance "
                          "is flagged and not used in band fits (a square wave scores 8/pi^2 = 0.81)",
                          lo=0.0, hi=1.0)
    min_input_r2: float = param(0.9, "a frequency whose voltage is less of a sine is flagged", lo=0.0, hi=1.0)
    min_model_r2: float = param(0.7, "a band model fitting one of its records worse is flagged", lo=-1.0,
                                hi=1.0)
    bands: tuple[str, ...] = param(PAPER_BANDS, "model bands LO-HI, both ends included", unit="rad/s")
    validation: tuple[float, ...] = param(PAPER_VALIDATION, "frequencies of the Fig 9 panels (those swept)",
                                          unit="rad/s", lo=1e-3, hi=1e4)
    order: int = param(1, "band model order: 1 K/(tau s+1) as the paper, 2 K wn^2/(s^2+2 zeta wn s+wn^2)",
                       lo=1, hi=2)
    delay: bool = param(False, "fit a dead time in the band models")
    u_centre: float = param(5.0, "valve centre subtracted from a recorded command (bag; the sim uses its "
                            "valve's u_centre)", unit="V", lo=0.0, hi=10.0)
    seed: int = param(0, "sensor-noise seed of the sim runs", lo=0, hi=2**31 - 1)
    fit: FitOptions = section(FitOptions, "time-domain fits")

    def validate(self) -> None:
        """Check what single ranges cannot: bands parse, the sine stays in 0-10 V, distinct freqs."""
        for i, text in enumerate(self.bands):
            try:
                Band.parse(text)
            except SysidError as exc:
                raise ConfigError(f"bands[{i}]", str(exc)) from None
        if not (0.0 <= self.offset - self.amplitude and self.offset + self.amplitude <= 10.0):
            raise ConfigError("amplitude", f"u = {self.offset:g} +/- {self.amplitude:g} V leaves the valve's "
                              "0-10 V range")
        if len(set(self.freqs)) != len(self.freqs) or not self.freqs:
            raise ConfigError("freqs", f"need distinct frequencies, got {self.freqs}")

    @property
    def band_list(self) -> list[Band]:
        """The bands, parsed."""
        return [Band.parse(b) for b in self.bands]


@dataclass(frozen=True)
class RunPlan:
    """One frequency of a sim sweep: cycles to run and the first analysed sample."""

    omega: float
    settle_cycles: int
    cycles: int
    start: int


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
        settle = max(math.ceil(options.settle_cycles), math.ceil(options.settle_time / period - 1e-9))
        cycles = max(math.ceil(options.cycles), math.ceil(options.window / period - 1e-9))
        out.append(RunPlan(w, settle, cycles, round(settle * period / options.dt)))
    return out


def run_sim_sweep(params: PlantParams, joints: Sequence[str], options: SweepOptions, workers: int = 2,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, list[Dataset]]:
    """Run the sweep on the simulated bench, one process per (joint, frequency) run.

    Each run simulates one joint alone from the rig's initial state (paper: negative-side muscle
    retracted). Returns one record per frequency per joint, ascending in frequency.
    """
    runs = plan(options)
    specs = [SineSpec(j, options.supply, options.offset, options.amplitude, r.omega,
                      r.settle_cycles + r.cycles, options.dt, options.seed) for j in joints for r in runs]
    results = run_many(params, specs, workers=workers, progress=progress)
    out: dict[str, list[Dataset]] = {j: [] for j in joints}
    for spec, run, r in zip(specs, results, runs * len(joints), strict=True):
        centre = getattr(params, spec.joint).valve.u_centre
        out[spec.joint].append(Dataset(run.u - centre, run.theta, options.dt, omega=r.omega, start=r.start,
                                       name=f"{spec.joint} {r.omega:g} rad/s"))
    return out


# --- bags --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepTopics:
    """Where a recorded sweep is: the valve command (``{joint}`` is filled in) and the joint state."""

    command: str = VALVE_COMMAND
    state: str = JOINTS_STATE


@dataclass(frozen=True, eq=False)
class Recording:
    """A recorded sweep of one joint on a uniform grid: ``u`` centred [V] held over period k, ``y``
    [rad] at its end (``t`` [s] from the first sample, the end times)."""

    joint: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    dt: float


def _stamp(msg: Any) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def read_bag(path: str | Path, joint: str, options: SweepOptions, topics: SweepTopics | None = None
             ) -> Recording:
    """Read one joint's command and angle from a bag and resample them onto a ``options.dt`` grid.

    Times are the header stamps if every message of both topics has one, else the log times. The
    command in effect at the start of each period is taken as held over it; the angle is linearly
    interpolated at the period's end.

    Raises:
        UnknownTopicError: a topic is missing, or the joint is not in the joint states.
        SweepError: too few messages to resample.
    """
    topics = topics or SweepTopics()
    command = topics.command.format(joint=joint)
    cmd_log, cmd_stamp, cmd_v, st_log, st_stamp, st_y = [], [], [], [], [], []
    with Bag(path) as bag:
        bag.check_topics([command, topics.state])
        for topic, log_time, msg in bag.decoded([command, topics.state]):
            if topic == command:
                cmd_log.append(log_time)
                cmd_stamp.append(_stamp(msg))
                cmd_v.append(float(msg.volts))
            elif joint in msg.name:
                st_log.append(log_time)
                st_stamp.append(_stamp(msg))
                st_y.append(float(msg.position[list(msg.name).index(joint)]))
        where = bag.path
    if not st_y:
        raise UnknownTopicError(f"{where}: {topics.state} has no position for joint {joint!r}")
    if len(cmd_v) < 2 or len(st_y) < 2:
        raise SweepError(f"{where}: too few messages to resample ({len(cmd_v)} on {command}, "
                         f"{len(st_y)} with {joint!r} on {topics.state})")
    stamped = all(cmd_stamp) and all(st_stamp)
    tc = np.array(cmd_stamp if stamped else cmd_log, dtype=np.int64)
    ts = np.array(st_stamp if stamped else st_log, dtype=np.int64)
    oc, os_ = np.argsort(tc, kind="stable"), np.argsort(ts, kind="stable")
    tc, vc, ts, ys = tc[oc], np.array(cmd_v)[oc], ts[os_], np.array(st_y)[os_]
    step = round(options.dt * 1e9)
    t0 = max(tc[0], ts[0] - step)  # the first period ends at the first angle
    n = min((tc[-1] - t0) // step + 1, (ts[-1] - t0) // step)
    if n < 2:
        raise SweepError(f"{where}: the command and the joint state overlap for less than two periods of "
                         f"{options.dt:g} s")
    starts = t0 + np.arange(n, dtype=np.int64) * step
    ends = starts + step
    u = vc[np.searchsorted(tc, starts, side="right") - 1] - options.u_centre
    y = np.interp((ends - t0) * 1e-9, (ts - t0) * 1e-9, ys)
    return Recording(joint, (ends - t0) * 1e-9, u, y, options.dt)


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
    t_start = rec.t - rec.dt
    amp = 0.5 * float(np.percentile(rec.u, 99) - np.percentile(rec.u, 1))
    crossings = _upward_crossings(rec.u, t_start, 0.25 * amp)
    freqs = np.array(sorted(options.freqs))
    if len(crossings) < 3:
        raise SweepError(f"{rec.joint}: the command rises through its centre {len(crossings)} times; a sweep "
                         "needs whole input cycles")
    periods = np.diff(crossings)
    logw = np.log(2 * math.pi / periods)
    smooth = np.array([np.median(logw[max(0, i - 2):i + 3]) for i in range(len(logw))])
    nearest = np.abs(smooth[:, None] - np.log(freqs)[None, :]).argmin(axis=1)
    gaps = np.diff(np.log(freqs))
    half = np.minimum(np.append(gaps, np.inf), np.insert(gaps, 0, np.inf)) / 2 if len(freqs) > 1 else [0.2]
    label = np.where(np.abs(smooth - np.log(freqs[nearest])) < np.asarray(half)[nearest], nearest, -1)
    runs: dict[int, tuple[int, int]] = {}
    i = 0
    while i < len(label):
        j = i
        while j + 1 < len(label) and label[j + 1] == label[i]:
            j += 1
        if label[i] >= 0 and (label[i] not in runs or j - i > runs[label[i]][1] - runs[label[i]][0]):
            runs[int(label[i])] = (i, j)
        i = j + 1
    missing = [f"{w:g}" for k, w in enumerate(freqs) if k not in runs]
    if missing:
        found = ", ".join(f"{freqs[k]:g}" for k in sorted(runs)) or "none"
        raise SweepError(f"{rec.joint}: no sweep segment at {', '.join(missing)} rad/s in the recording "
                         f"(found {found}); pass --freqs with the frequencies recorded")
    out = []
    for k, (i, j) in sorted(runs.items()):
        t_a, t_b = crossings[i], crossings[j + 1]
        n_cycles = j - i + 1
        omega = 2 * math.pi * n_cycles / (t_b - t_a)
        period = 2 * math.pi / omega
        settle = max(math.ceil(options.settle_cycles), math.ceil(options.settle_time / period - 1e-9))
        analysed = n_cycles - settle
        if analysed < options.min_cycles:
            raise InsufficientDataError(f"{rec.joint} {freqs[k]:g} rad/s: {n_cycles} cycles recorded, "
                                        f"{settle} settle, {max(analysed, 0)} left to fit; need at least "
                                        f"{options.min_cycles:g}")
        a = int(np.searchsorted(t_start, t_a))
        b = int(np.searchsorted(t_start, t_b))
        start = int(np.searchsorted(t_start, t_a + settle * period)) - a
        out.append(Dataset(rec.u[a:b], rec.y[a:b], rec.dt, omega=omega, start=start,
                           name=f"{rec.joint} {freqs[k]:g} rad/s"))
    return out


def read_bag_sweep(path: str | Path, joints: Sequence[str], options: SweepOptions,
                   topics: SweepTopics | None = None) -> dict[str, list[Dataset]]:
    """Records per joint from a recorded sweep (:func:`read_bag` then :func:`segment`)."""
    return {j: segment(read_bag(path, j, options, topics), options) for j in joints}


# --- analysis ----------------------------------------------------------------------------------------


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
    p = frequency_point(data, options.min_cycles)
    problems = []
    if p.r2 < options.min_r2:
        problems.append(f"angle sine fit R^2 {p.r2:.3f} < min_r2 {options.min_r2:g} (not a response at "
                        f"{nominal:g} rad/s)")
    if p.r2_input < options.min_input_r2:
        problems.append(f"voltage sine fit R^2 {p.r2_input:.3f} < min_input_r2 {options.min_input_r2:g}")
    return PointResult(nominal, p, tuple(problems))


def _nominal(data: Dataset, options: SweepOptions) -> float:
    assert data.omega is not None
    return min(options.freqs, key=lambda w: abs(math.log(w / data.omega)))  # type: ignore[operator]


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
        inside = [w for w in nominal if band.contains(w)]
        if not inside:
            continue
        chosen = [(w, d) for w, d in usable if band.contains(w)]
        if not chosen:
            bands.append(BandResult(band, (), None, (f"no usable record in {band.name} rad/s (swept: "
                                                     f"{', '.join(f'{w:g}' for w in inside)})",)))
            continue
        try:
            fit = fit_time_domain([d for _, d in chosen], options.order, options.delay, options=options.fit)
        except SysidError as exc:
            bands.append(BandResult(band, tuple(w for w, _ in chosen), None, (str(exc),)))
            continue
        problems = [f"fit R^2 {r2:.3f} < min_model_r2 {options.min_model_r2:g} at {w:g} rad/s"
                    for (w, _), r2 in zip(chosen, fit.r2, strict=True) if r2 < options.min_model_r2]
        m = fit.model
        notes = [f"integrator-like: tau reached the search bound {options.fit.tau_max:g} s, only K/tau = "
                 f"{m.gain / m.tau:.4g} rad/(V s) is determined"] if m.order == 1 and \
            m.tau > 0.99 * options.fit.tau_max else []
        bands.append(BandResult(band, tuple(w for w, _ in chosen), fit, tuple(problems), tuple(notes)))
    result = JointResult(joint, list(records), points, bands)
    for b in bands:
        if b.fit is None:
            continue
        for w, d in zip(nominal, records, strict=True):
            result.validation[(b.band.name, w)] = validate(b.fit.model, d)
    return result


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


# --- results.json ---------------------------------------------------------------------------------


def _clean(v: float) -> float | None:
    return v if math.isfinite(v) else None


def to_json(results: dict[str, JointResult], options: SweepOptions, source: dict[str, Any]) -> dict[str, Any]:
    """The results.json document (angles in deg and rad, gains rad/V and deg/V, phases deg)."""
    joints = {}
    for joint, r in results.items():
        points = [{
            "omega_rad_per_s": p.nominal, "omega_analysed_rad_per_s": p.point.omega,
            "gain_rad_per_V": p.point.gain, "gain_deg_per_V": p.point.gain * DEG,
            "gain_dB": 20 * math.log10(p.point.gain) if p.point.gain > 0 else None,
            "phase_deg": p.point.phase * DEG, "amplitude_deg": p.point.y_amplitude * DEG,
            "input_amplitude_V": p.point.u_amplitude, "r2": p.point.r2, "r2_input": p.point.r2_input,
            "cycles": p.point.cycles, "ok": p.ok, "problems": list(p.problems)} for p in r.points]
        bands = {}
        for b in r.bands:
            entry: dict[str, Any] = {"freqs_rad_per_s": list(b.freqs), "ok": b.ok,
                                     "problems": list(b.problems), "notes": list(b.notes)}
            if b.fit is not None:
                entry.update(model=b.fit.model.to_dict(), initial=b.fit.initial.to_dict(),
                             r2=dict(zip((f"{w:g}" for w in b.freqs), b.fit.r2, strict=True)),
                             r2_total=b.fit.r2_total, rmse_deg=b.fit.rmse * DEG, nfev=b.fit.nfev)
            bands[b.band.name] = entry
        names = [b.band.name for b in r.bands if b.fit is not None]
        freqs = [p.nominal for p in r.points]
        matrix = {key: [[_clean(getattr(r.validation[(n, w)], attr) * scale) for w in freqs] for n in names]
                  for key, attr, scale in (("amplitude_error_pct", "amplitude_error", 1.0),
                                           ("phase_error_deg", "phase_error", DEG), ("r2", "r2", 1.0),
                                           ("fit_r2", "fit_r2", 1.0))}
        joints[joint] = {"points": points, "bands": bands,
                         "validation": {"bands": names, "freqs_rad_per_s": freqs, **matrix}}
    return {"format": FORMAT,
            "units": {"input": "valve voltage minus its centre [V]", "output": "joint angle [rad]",
                      "gain": "rad/V", "phase": "deg, angle relative to voltage (negative: lag), "
                      "sampled-data response at dt",
                      "amplitude_error_pct": "100 (model - measured)/measured"},
            "source": source, "options": _options_json(options), "joints": joints}


def _options_json(options: SweepOptions) -> dict[str, Any]:
    d = dataclasses.asdict(options)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def write_results(path: Path, document: dict[str, Any]) -> Path:
    """Write results.json."""
    path.write_text(json.dumps(document, indent=1) + "\n")
    return path


def load_band_model(path: str | Path, band: str, joint: str | None = None
                    ) -> tuple[str, Model, dict[str, Any]]:
    """The model of ``band`` from a results.json: ``(joint, model, band entry)``.

    ``joint`` may be omitted when the file holds one joint.

    Raises:
        SweepError: not a results file, unknown joint or band, or the band has no model.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SweepError(f"{path}: cannot read a results file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise SweepError(f"{path}: not a {FORMAT} results file (written by `spanmorph sysid sweep`)")
    joints = doc.get("joints")
    if not isinstance(joints, dict) or not joints:
        raise SweepError(f"{path}: no joints in this results file")
    if joint is None:
        if len(joints) != 1:
            raise SweepError(f"{path}: holds joints {', '.join(joints)}; choose one with --joint")
        joint = next(iter(joints))
    if joint not in joints:
        raise SweepError(f"{path}: no joint {joint!r} (has {', '.join(joints)})")
    bands = joints[joint]["bands"]
    name = Band.parse(band).name
    if name not in bands:
        raise SweepError(f"{path}: {joint} has no band {name!r} (has {', '.join(bands) or 'none'})")
    entry = bands[name]
    if "model" not in entry:
        raise SweepError(f"{path}: {joint} band {name} has no model: {'; '.join(entry['problems'])}")
    return joint, Model.from_dict(entry["model"]), entry


# --- figures -----------------------------------------------------------------------------------------


def plot_bode(results: dict[str, JointResult], path: Path, dpi: int = 100) -> Path:
    """Fig 10 style: measured gain [dB re 1 rad/V] and phase [deg] per frequency with the band models.

    Models are drawn as their sampled-data response at the sweep's dt (what the points measure),
    bold over their own band. Flagged points are hollow.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5 * len(results), 6.0), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(results), sharex=True, squeeze=False)
    for col, (joint, r) in enumerate(results.items()):
        mag, ph = axes[0][col], axes[1][col]
        dt = r.records[0].dt
        lo = min(p.nominal for p in r.points) / 2
        grid = np.geomspace(lo, 0.999 * math.pi / dt, 400)
        for i, b in enumerate(r.bands):
            if b.fit is None:
                continue
            h = b.fit.model.sampled_response(grid, dt)
            inside = (grid >= b.band.lo) & (grid <= b.band.hi)
            colour = f"C{i}"
            mag.semilogx(grid, 20 * np.log10(np.abs(h)), color=colour, lw=0.8, alpha=0.6)
            mag.semilogx(grid[inside], 20 * np.log10(np.abs(h[inside])), color=colour, lw=2.5,
                         label=f"{b.band.name}: {b.fit.model.describe()}" + ("" if b.ok else " (flagged)"))
            ph.semilogx(grid, np.degrees(np.unwrap(np.angle(h))), color=colour, lw=0.8, alpha=0.6)
        order = sorted(range(len(r.points)), key=lambda i: r.points[i].nominal)
        unwrapped = dict(zip(order, np.unwrap([r.points[i].point.phase for i in order]), strict=True))
        for ok, style in ((True, {"color": "k"}), (False, {"markerfacecolor": "none", "color": "k"})):
            sel = [i for i, p in enumerate(r.points) if p.ok == ok]
            if not sel:
                continue
            w = [r.points[i].nominal for i in sel]
            mag.semilogx(w, [20 * math.log10(max(r.points[i].point.gain, 1e-300)) for i in sel], "o", ms=6,
                         ls="none", label="measured" if ok else "flagged (poor sine fit)", **style)
            ph.semilogx(w, [unwrapped[i] * DEG for i in sel], "o", ms=6, ls="none", **style)
        shown = [20 * math.log10(p.point.gain) for p in r.points if p.ok] + [
            20 * math.log10(abs(complex(b.fit.model.sampled_response(w, dt)))) for b in r.bands if b.fit
            for w in (lo, math.pi / dt * 0.999)]
        if shown:  # flagged points with no response (gain ~ 0) would squash the scale
            mag.set_ylim(min(shown) - 10, max(shown) + 5)
        mag.set(ylabel="gain [dB re 1 rad/V]",
                title=f"{joint}: frequency response (sampled at {1 / dt:g} Hz)")
        ph.set(xlabel="frequency [rad/s]", ylabel="phase [deg]")
        for ax in (mag, ph):
            ax.grid(True, which="both", alpha=0.3)
        mag.legend(fontsize=6, loc="lower left")
    fig.savefig(path, dpi=dpi)
    return path


def plot_validation(results: dict[str, JointResult], path: Path, options: SweepOptions, dpi: int = 90
                    ) -> Path:
    """Fig 9 style: at each validation frequency, the de-trended measured angle [deg] and every band
    model's simulated output; last panel the amplitude-error matrix [%] over all frequencies."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    freqs = [w for w in options.validation if any(w == p.nominal for r in results.values() for p in r.points)]
    ncol = max(2, math.ceil((len(freqs) + 1) / 2))
    fig = Figure(figsize=(3.6 * ncol, 5.6 * len(results)), constrained_layout=True)
    FigureCanvasAgg(fig)
    grid = fig.subplots(2 * len(results), ncol, squeeze=False)
    for row, (joint, r) in enumerate(results.items()):
        panels = [*grid[2 * row], *grid[2 * row + 1]]
        for ax in panels[len(freqs):-1]:
            ax.set_visible(False)
        names = [b.band.name for b in r.bands if b.fit is not None]
        for ax, w in zip(panels, freqs, strict=False):
            shown = False
            for i, b in enumerate(r.bands):
                v = r.validation.get((b.band.name, w))
                if v is None:
                    continue
                keep = v.t <= v.t[0] + max(5.0, 2 * 2 * math.pi / w)
                if not shown:
                    ax.plot(v.t[keep] - v.t[0], v.y[keep] * DEG, "k", lw=1.6, label="measured")
                    shown = True
                ax.plot(v.t[keep] - v.t[0], v.y_model[keep] * DEG, color=f"C{i}", lw=0.9,
                        label=f"{b.band.name} ({v.amplitude_error:+.0f} %)")
            ax.set(title=f"{joint} at {w:g} rad/s", xlabel="time [s]", ylabel="angle, de-trended [deg]")
            if shown:
                ax.legend(fontsize=6)
            else:
                ax.text(0.5, 0.5, "no band model", ha="center", va="center", transform=ax.transAxes)
            ax.grid(alpha=0.3)
        ax = panels[-1]
        if not names:
            ax.set(title="amplitude error [%]")
            ax.text(0.5, 0.5, "no band model", ha="center", va="center", transform=ax.transAxes)
            continue
        allw = [p.nominal for p in r.points]
        m = np.array([[r.validation[(n, w)].amplitude_error for w in allw] for n in names])
        image = ax.imshow(np.clip(m, -100, 100), cmap="RdBu_r", vmin=-100, vmax=100, aspect="auto")
        for (i, j), value in np.ndenumerate(m):
            ax.text(j, i, f"{value:.0f}", ha="center", va="center", fontsize=5)
        ax.set_xticks(range(len(allw)), [f"{w:g}" for w in allw], fontsize=6, rotation=90)
        ax.set_yticks(range(len(names)), names, fontsize=6)
        ax.set(title="amplitude error [%]", xlabel="frequency [rad/s]", ylabel="band model")
        fig.colorbar(image, ax=ax, shrink=0.8)
    fig.savefig(path, dpi=dpi)
    return path
