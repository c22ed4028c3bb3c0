"""Fig 15 of the paper from a bag: the five stages of the control chain, and per-joint tracking.

Panels (time in s from the start of the window, on the bag's log times = receive times):
(a) span command ``/span/command`` [% of max span] (``span_pct`` of spanmorph_msgs/SpanCommand, or
``data`` of the std_msgs/Float64 that bags of older versions carry); (b) dependent variables y3
[mm] and theta3 [deg] from ``/wing/target``; (c) IK joint targets ``/joints/target`` [deg]; (d) PAM
pressures ``/rig/pressure/*`` [bar absolute]; (e) measured joint angles ``/joints/state`` [deg] over
their targets of (c), dashed;
and, when the bag has ``/wing/area/measured``, (f) the wing area [m^2]: measured (the area of the
measured pose) and requested (``/wing/area/setpoint``, held from each setpoint on).

Tracking, per joint present in both ``/joints/target`` and ``/joints/state``: the angular
frequency w is found by a least-squares sine fit to the span command (FFT peak, then refined);
target and measured angles are fitted at that w with ``a sin wt + b cos wt + c + d t`` (offset and
drift removed, as the paper de-trends). amplitude ratio = measured / target fitted amplitude;
phase lag = target phase - measured phase, wrapped to (-180, 180] deg (positive: measured lags),
also as a time lag; RMS error = RMS of measured (interpolated onto the target's times) minus
target. If the target fit explains less than ``min_fit_r2`` of its variance, the signal is not
a sine: the amplitude ratio is then the ratio of standard deviations and no phase is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.optimize import minimize_scalar

from spanmorph_ros.core.config import param
from spanmorph_ros.core.sysid import MIN_SAMPLES, SineFit, wrap_phase
from spanmorph_ros.core.sysid import fit_sine as fit_at
from spanmorph_ros.recording.errors import UnknownTopicError, UnknownTypeError
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros.topics import (
    JOINTS_STATE,
    JOINTS_TARGET,
    RIG_PRESSURE,
    SPAN_COMMAND,
    WING_AREA_MEASURED,
    WING_AREA_SETPOINT,
    WING_TARGET,
)

__all__ = ["MIN_TARGET_STD", "PA_PER_BAR", "PRESSURE_PREFIX", "REQUIRED", "SPAN_FIELDS", "STAGE_TOPICS",
           "Fig15Options", "Series", "Signals", "Stages", "Tracking", "fit_sine", "format_tracking",
           "load_stages", "plot", "span_field", "span_omega", "tracking"]

PRESSURE_PREFIX = RIG_PRESSURE.split("{")[0]
REQUIRED = (SPAN_COMMAND, WING_TARGET, JOINTS_TARGET, JOINTS_STATE)
PA_PER_BAR = 1e5
SPAN_FIELDS = {"spanmorph_msgs/msg/SpanCommand": "span_pct", "std_msgs/msg/Float64": "data"}
"""The field holding the span command [%], per type of /span/command (std_msgs/Float64: older bags)."""


@dataclass(frozen=True)
class Fig15Options:
    """Window and fit settings of ``spanmorph plot``."""

    start: float = param(0.0, "window start after the bag's first message", unit="s", lo=0.0, hi=1e7)
    end: float = param(0.0, "window end after the bag's first message; 0: the bag's end", unit="s",
                       lo=0.0, hi=1e7)
    min_fit_r2: float = param(0.8, "a target whose sine fit explains less variance is not treated as a sine",
                              lo=0.0, hi=1.0)
    dpi: int = param(150, "figure resolution", unit="dpi", lo=30, hi=1200)


MIN_TARGET_STD = 1e-6
"""A target varying less than this [rad] is constant: no amplitude ratio is defined."""


@dataclass
class Series:
    """Named signals sampled at times ``t`` [s from the window start]; one (t, v) pair per signal."""

    signals: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def add(self, name: str, t: list[float], v: list[float]) -> None:
        """Store one signal."""
        self.signals[name] = (np.asarray(t, dtype=float), np.asarray(v, dtype=float))


@dataclass
class Stages:
    """The five stages of Fig 15, SI units (%, m, rad, Pa)."""

    span: Series
    wing: Series
    targets: Series
    pressures: Series
    measured: Series
    start_ns: int
    area: Series | None = None
    """The wing area stage ("measured", and "requested" where set in the window), if the bag has it."""


@dataclass(frozen=True)
class Tracking:
    """Measured vs target angle of one joint."""

    joint: str
    amplitude_ratio: float
    phase_lag: float  # rad, positive: measured lags target; NaN when not a sine
    time_lag: float  # s; NaN when not a sine
    rms_error: float  # rad
    method: str  # "sine fit" or "std ratio"


def _window(bag: Bag, options: Fig15Options) -> tuple[int, int]:
    """The plotted window [ns, log time] of ``bag``: ``options.start`` to ``options.end`` (0: its end)."""
    start = bag.start + round(options.start * 1e9)
    end = bag.start + round(options.end * 1e9) if options.end else bag.end
    return start, end


def span_field(bag: Bag) -> str:
    """The field of the bag's /span/command messages holding the command [%] (:data:`SPAN_FIELDS`);
    raises :class:`UnknownTypeError` for any other type."""
    msgtype = bag.topics[SPAN_COMMAND].msgtype
    if msgtype not in SPAN_FIELDS:
        raise UnknownTypeError(f"{bag.path}: {SPAN_COMMAND} carries {msgtype}; Fig 15 reads "
                               f"{' or '.join(SPAN_FIELDS)}")
    return SPAN_FIELDS[msgtype]


STAGE_TOPICS = {"span": SPAN_COMMAND, "wing": WING_TARGET, JOINTS_TARGET: JOINTS_TARGET,
                "pressure": RIG_PRESSURE.format(muscle="*"), JOINTS_STATE: JOINTS_STATE}
"""The signal groups of the five stages and the topic each is read from."""
Signals = dict[str, dict[str, tuple[list[float], list[float]]]]
"""Samples per group, per signal name: (times [s from the window start], values [SI])."""


def _pressure_topics(bag: Bag) -> list[str]:
    """The bag's ``/rig/pressure/*`` topics; raises :class:`UnknownTopicError` naming every topic
    Fig 15 needs that the bag lacks."""
    pressure_topics = sorted(t for t in bag.topics if t.startswith(PRESSURE_PREFIX))
    missing = [t for t in REQUIRED if t not in bag.topics]
    missing += [] if pressure_topics else [RIG_PRESSURE.format(muscle="*")]
    if missing:
        raise UnknownTopicError(f"{bag.path}: Fig 15 needs topics missing from the bag: {', '.join(missing)}")
    return pressure_topics


def _samples(topic: str, msg: Any, span: str) -> list[tuple[str, str, float]]:
    """``(group, signal, value [SI])`` of each signal one message of ``topic`` carries (``span``: the
    field of the span command)."""
    if topic == SPAN_COMMAND:
        return [("span", "span", getattr(msg, span))]
    if topic == WING_TARGET:
        return [("wing", "y3", msg.y3), ("wing", "theta3", msg.theta3)]
    if topic == WING_AREA_MEASURED:
        return [("area", "measured", msg.data)]
    if topic == WING_AREA_SETPOINT:
        return [("area", "requested", msg.data)]
    if topic in (JOINTS_TARGET, JOINTS_STATE):
        return [(topic, name, float(pos)) for name, pos in zip(msg.name, msg.position, strict=False)]
    return [("pressure", topic[len(PRESSURE_PREFIX):], msg.fluid_pressure)]


def _read_window(bag: Bag, topics: list[str], span: str, start: int, end: int) -> Signals:
    """The samples of ``topics`` logged in [``start``, ``end``] [ns], timed from ``start``."""
    raw: Signals = {}
    for topic, stamp, msg in bag.decoded(topics):
        if not start <= stamp <= end:
            continue
        t = (stamp - start) * 1e-9
        for group, name, value in _samples(topic, msg, span):
            ts, vs = raw.setdefault(group, {}).setdefault(name, ([], []))
            ts.append(t)
            vs.append(value)
    return raw


def _series(raw: Signals, path: str | Path) -> dict[str, Series]:
    """One :class:`Series` per group of :data:`STAGE_TOPICS`; raises :class:`UnknownTopicError` naming
    the topics with no message in the window."""
    if empty := [topic for group, topic in STAGE_TOPICS.items() if group not in raw]:
        raise UnknownTopicError(f"{path}: no messages in the plotted window on: {', '.join(empty)}")
    series = {g: Series() for g in (*STAGE_TOPICS, "area")}
    for group, signals in raw.items():
        for name, (ts, vs) in signals.items():
            series[group].add(name, ts, vs)
    return series


def load_stages(path: str | Path, options: Fig15Options | None = None) -> Stages:
    """Read the five stages from a bag; raises :class:`UnknownTopicError` naming missing topics and
    :class:`UnknownTypeError` for a /span/command type not in :data:`SPAN_FIELDS`."""
    options = options or Fig15Options()
    with Bag(path) as bag:
        pressure_topics = _pressure_topics(bag)
        span = span_field(bag)
        start, end = _window(bag, options)
        area_topics = [t for t in (WING_AREA_MEASURED, WING_AREA_SETPOINT) if t in bag.topics]
        raw = _read_window(bag, [*REQUIRED, *pressure_topics, *area_topics], span, start, end)
    series = _series(raw, path)
    area = series["area"] if "measured" in series["area"].signals else None
    return Stages(series["span"], series["wing"], series[JOINTS_TARGET], series["pressure"],
                  series[JOINTS_STATE], start, area)


def fit_sine(t: np.ndarray, v: np.ndarray) -> SineFit:
    """Least-squares sine with unknown frequency: FFT peak of the resampled signal, then refined
    with :func:`spanmorph_ros.core.sysid.fit_sine` (known frequency, offset and linear drift)."""
    if len(t) < MIN_SAMPLES or np.ptp(t) <= 0:
        return SineFit(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    n = len(t)
    grid = np.linspace(t[0], t[-1], n)
    u = np.interp(grid, t, v)
    spectrum = np.abs(np.fft.rfft((u - u.mean()) * np.hanning(n), 8 * n))
    freqs = np.fft.rfftfreq(8 * n, d=(grid[1] - grid[0]))
    k = int(np.argmax(spectrum[1:])) + 1
    omega0 = 2 * math.pi * freqs[k]
    width = 2 * math.pi / (t[-1] - t[0])
    best = minimize_scalar(lambda w: -fit_at(t, v, w).r2, bounds=(max(omega0 - width, 1e-6), omega0 + width),
                           method="bounded")
    return fit_at(t, v, float(best.x))


def span_omega(stages: Stages) -> float:
    """Angular frequency of the span command's sine fit [rad/s] (0 if it has too few samples)."""
    t, v = stages.span.signals["span"]
    return fit_sine(t, v).omega


def tracking(stages: Stages, omega: float, min_fit_r2: float = 0.8) -> list[Tracking]:
    """Per-joint amplitude ratio, phase lag and RMS error of measured vs target angle at ``omega`` [rad/s]."""
    out = []
    for joint, (tt, tv) in stages.targets.signals.items():
        if joint not in stages.measured.signals or len(tt) < 2:
            continue
        mt, mv = stages.measured.signals[joint]
        inside = (tt >= mt[0]) & (tt <= mt[-1])
        tt, tv = tt[inside], tv[inside]
        if len(tt) < 2:
            continue
        on_target = np.interp(tt, mt, mv)
        rms = float(np.sqrt(np.mean((on_target - tv) ** 2)))
        target = fit_at(tt, tv, omega) if omega > 0 and min(len(tt), len(mt)) >= MIN_SAMPLES else None
        if target is not None and target.r2 >= min_fit_r2 and target.amplitude > 0:
            measured = fit_at(mt, mv, omega)
            lag = wrap_phase(target.phase - measured.phase)
            ratio = measured.amplitude / target.amplitude
            out.append(Tracking(joint, ratio, lag, lag / omega, rms, "sine fit"))
        else:
            std = float(np.std(tv))
            ratio = float(np.std(on_target)) / std if std > MIN_TARGET_STD else math.nan
            out.append(Tracking(joint, ratio, math.nan, math.nan, rms, "std ratio"))
    return out


def format_tracking(rows: list[Tracking], omega: float) -> str:
    """The tracking table (angles in deg)."""
    lines = [f"tracking (span command sine fit: w = {omega:.4g} rad/s)",
             f"{'joint':<10} {'amp ratio':>9} {'phase lag [deg]':>15} {'lag [s]':>8} "
             f"{'RMS err [deg]':>13}  method"]
    for r in rows:
        lag = "n/a" if math.isnan(r.phase_lag) else f"{math.degrees(r.phase_lag):.1f}"
        tl = "n/a" if math.isnan(r.time_lag) else f"{r.time_lag:.3f}"
        lines.append(f"{r.joint:<10} {r.amplitude_ratio:>9.3f} {lag:>15} {tl:>8} "
                     f"{math.degrees(r.rms_error):>13.2f}  {r.method}")
    return "\n".join(lines)


def _panel(ax: Axes, series: Series, scale: float, ylabel: str, title: str) -> None:
    """One stage panel: every signal of ``series`` times ``scale`` (SI to the ``ylabel`` unit)."""
    for name, (t, v) in series.signals.items():
        ax.plot(t, v * scale, label=name, linewidth=1.0)
    ax.set_ylabel(ylabel)
    ax.set_title(title, loc="left", fontsize=9)
    if len(series.signals) > 1:
        ax.legend(fontsize=7, loc="upper right", ncol=min(len(series.signals), 4))
    ax.grid(alpha=0.3)


def _measured_panel(ax: Axes, measured: Series, targets: Series) -> None:
    """(e): each measured joint angle [deg], over its IK target of (c) dashed in the same colour, so the
    measured swing reads against the demand's."""
    for i, (name, (t, v)) in enumerate(measured.signals.items()):
        ax.plot(t, np.degrees(v), color=f"C{i}", linewidth=1.0, label=name)
        if name in targets.signals:
            tt, tv = targets.signals[name]
            ax.plot(tt, np.degrees(tv), color=f"C{i}", linewidth=0.8, linestyle="--", alpha=0.6)
    ax.set_ylabel("angle [deg]")
    ax.set_title("(e) measured joint angles (dashed: their IK targets)", loc="left", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", ncol=min(len(measured.signals), 4))
    ax.grid(alpha=0.3)


def _area_panel(ax: Axes, area: Series) -> None:
    """(f): the measured area, and each requested area held until the next one (to the window's end)."""
    t, v = area.signals["measured"]
    ax.plot(t, v, color="C0", linewidth=1.0, label="measured")
    if "requested" in area.signals:
        rt, rv = area.signals["requested"]
        ax.step(np.append(rt, t[-1]), np.append(rv, rv[-1]), where="post", color="C3", linewidth=1.0,
                linestyle="--", label="requested")
    ax.set_ylabel("area [m^2]")
    ax.set_title("(f) wing area", loc="left", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)


def plot(stages: Stages, out: str | Path, dpi: int = 150) -> None:
    """Write the stacked panels of Fig 15 (five, six with the area) to ``out`` (format from the suffix)."""
    rows = 5 if stages.area is None else 6
    fig = Figure(figsize=(7.0, 2.0 * rows), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True)
    _panel(axes[0], stages.span, 1.0, "span [%]", "(a) span command")
    y_t, y_v = stages.wing.signals["y3"]
    axes[1].plot(y_t, y_v * 1e3, color="C0", linewidth=1.0)
    axes[1].set_ylabel("y3 [mm]", color="C0")
    twin = axes[1].twinx()
    th_t, th_v = stages.wing.signals["theta3"]
    twin.plot(th_t, np.degrees(th_v), color="C1", linewidth=1.0)
    twin.set_ylabel("theta3 [deg]", color="C1")
    axes[1].set_title("(b) dependent variables y3, theta3", loc="left", fontsize=9)
    axes[1].grid(alpha=0.3)
    _panel(axes[2], stages.targets, math.degrees(1.0), "angle [deg]", "(c) IK joint targets")
    _panel(axes[3], stages.pressures, 1 / PA_PER_BAR, "pressure [bar abs]", "(d) PAM pressures")
    _measured_panel(axes[4], stages.measured, stages.targets)
    if stages.area is not None:
        _area_panel(axes[5], stages.area)
    axes[-1].set_xlabel("time [s]")
    fig.savefig(out, dpi=dpi)

