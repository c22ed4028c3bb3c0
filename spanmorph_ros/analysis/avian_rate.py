"""Span extension and retraction rates on the simulated rig: which rates the rig follows.

The paper states that span retraction and extension rates measured on birds (Common buzzard,
Harris hawk) are achieved by the rig, but it gives no numbers for them: this experiment measures
what the rig follows instead. A run drives a span demand through the whole chain offline
(:func:`spanmorph_ros.analysis.closed_loop.run_loop`: mapping, IK, one PID per joint, the DAC and
the twin, no span rate limit) and measures the span of the measured pose (FK, x3 / X_max).

With ``live`` (:func:`run_live`) the same demand is played through the ROS graph instead: a
``spanmorph bringup --lockstep --record`` of the rig whose span_command plays the demand as a CSV
profile with its rate limits lifted, and the span read from the bag (/span/command against
/wing/measured, on their sim-time stamps).

Demands: a ramp profile (:func:`ramp`: hold ``lo``, extend to ``hi`` at the rate, hold, retract at
the rate, hold), or any span table (a CSV of config/avian_profiles). Each transition of the demand
(a run of samples where it moves, at least ``MIN_STEP`` of span) is measured on its own, from its
start to the next transition: with m0 the measured span at its start and d1 the demand at its end,

* mean rate: 0.8 |d1 - m0| / (t90 - t10), t10 and t90 the first crossings of 10 % and 90 % of the
  way from m0 to d1 (NaN if the measured span never gets there);
* peak rate: the largest |dm/dt| (central difference over ``rate_window``);
* lag: the 50 % crossing minus the demand's own 50 % crossing [s];
* overshoot: the measured span's excursion past d1, in % of the transition;
* amplitude loss: the share of |d1 - m0| the measured span never covers, in %.

A transition is followed when its mean rate is at least (1 - ``max_shortfall``) of the demand's
mean rate and its amplitude loss at most ``max_loss``; a run is followed when every transition is.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spanmorph_ros.analysis.closed_loop import Chain, LoopRun, run_loop
from spanmorph_ros.core.config import param
from spanmorph_ros.core.kinematics import forward
from spanmorph_ros.core.mapping import span_from_x3

__all__ = ["MIN_STEP", "FollowCriteria", "LiveRateError", "RampSpec", "RateRun", "Transition",
           "measured_span", "plot", "ramp", "ramp_table", "rate_limit", "run_live", "run_rate", "transitions",
           "write_csv"]

MIN_STEP = 1.0
"""Smallest demanded span change [%] measured as a transition."""


@dataclass(frozen=True)
class FollowCriteria:
    """When the rig follows a rate [A]: the paper gives no avian rates, hence no criterion."""

    max_shortfall: float = param(0.10, "largest shortfall of the measured mean rate below the demanded one",
                                 lo=0.0, hi=1.0)
    max_loss: float = param(5.0, "largest amplitude loss of a transition", unit="%", lo=0.0, hi=100.0)
    rate_window: float = param(0.1, "window of the measured rate's central difference", unit="s",
                               lo=0.01, hi=10.0)


@dataclass(frozen=True)
class RampSpec:
    """An extension then a retraction at ``rate`` between spans ``lo`` and ``hi``."""

    rate: float = param(10.0, "demanded span rate", unit="%/s", lo=0.01, hi=10000.0)
    lo: float = param(42.0, "retracted span (the twin holds 40-59 %)", unit="%", lo=0.0, hi=100.0)
    hi: float = param(56.0, "extended span", unit="%", lo=0.0, hi=100.0)
    settle: float = param(10.0, "hold at lo before the extension (the start-up from rest)", unit="s",
                          lo=0.0, hi=600.0)
    hold: float = param(4.0, "hold after each transition", unit="s", lo=0.1, hi=600.0)


def ramp_table(spec: RampSpec) -> list[tuple[float, float]]:
    """The corners (time [s], span [%]) of ``spec``'s demand: linear between them, as a CSV profile."""
    move = abs(spec.hi - spec.lo) / spec.rate
    t1 = spec.settle
    t2, t3 = t1 + move, t1 + move + spec.hold
    t4 = t3 + move
    return [(0.0, spec.lo), (t1, spec.lo), (t2, spec.hi), (t3, spec.hi), (t4, spec.lo),
            (t4 + spec.hold, spec.lo)]


def ramp(spec: RampSpec) -> tuple[Callable[[float], float], float]:
    """The demand span(t) [%] of ``spec`` (:func:`ramp_table`, interpolated) and its duration [s]."""
    table = ramp_table(spec)
    times, spans = [t for t, _ in table], [x for _, x in table]
    return (lambda t: float(np.interp(t, times, spans))), times[-1]


@dataclass(frozen=True)
class Transition:
    """One measured transition (see the module); rates [%/s], times [s], losses [%]."""

    direction: str
    """``extension`` or ``retraction``."""
    start: float
    demanded_mean: float
    demanded_peak: float
    mean_rate: float
    peak_rate: float
    lag: float
    overshoot: float
    amplitude_loss: float
    followed: bool


@dataclass(frozen=True)
class RateRun:
    """One run: its name, the demanded and measured span [%] at times ``t`` [s], its transitions."""

    name: str
    t: np.ndarray
    demand: np.ndarray
    measured: np.ndarray
    transitions: tuple[Transition, ...]

    @property
    def followed(self) -> bool:
        """Every transition followed (and there is one)."""
        return bool(self.transitions) and all(tr.followed for tr in self.transitions)


def measured_span(run: LoopRun, chain: Chain) -> np.ndarray:
    """The span [%] of the measured pose at each sample (the linked wrist follows the elbow)."""
    i, j = run.joints.index("shoulder"), run.joints.index("elbow")
    return np.array([span_from_x3(forward(s, e, e, chain.kinematics).x3, chain.mapping)
                     for s, e in zip(run.measured[:, i], run.measured[:, j], strict=True)])


def _crossing(t: np.ndarray, m: np.ndarray, level: float, sign: float) -> float:
    """First time [s] at which ``sign * m`` reaches ``sign * level`` (NaN: never), interpolated."""
    above = np.nonzero(sign * (m - level) >= 0.0)[0]
    if not len(above):
        return math.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    m0, m1 = m[k - 1], m[k]
    return float(t[k - 1] + (t[k] - t[k - 1]) * (level - m0) / (m1 - m0))


def transitions(t: np.ndarray, demand: np.ndarray, measured: np.ndarray,
                criteria: FollowCriteria | None = None) -> list[Transition]:
    """The transitions of ``demand`` and how ``measured`` followed each (see the module).

    ``t`` [s] is uniform (one sample period apart); ValueError if it does not increase.
    """
    criteria = criteria or FollowCriteria()
    dt = float(t[1] - t[0])
    if not dt > 0.0:
        raise ValueError(f"sample times must increase: t[1] - t[0] = {dt:g} s")
    moving = np.abs(np.diff(demand)) > 1e-9
    edges = np.flatnonzero(np.diff(np.concatenate(([0], moving.astype(int), [0]))))
    segments = list(zip(edges[::2], edges[1::2], strict=True))  # [a, b): demand moves from sample a to b
    half = max(1, round(criteria.rate_window / dt / 2))
    rate = np.zeros_like(measured)
    rate[half:-half] = (measured[2 * half:] - measured[:-2 * half]) / (2 * half * dt)
    found = []
    for n, (a, b) in enumerate(segments):
        step = demand[b] - demand[a]
        if abs(step) < MIN_STEP:
            continue
        end = segments[n + 1][0] if n + 1 < len(segments) else len(t) - 1
        sign = 1.0 if step > 0 else -1.0
        tw, mw = t[a:end + 1], measured[a:end + 1]
        m0, d1 = float(measured[a]), float(demand[b])
        span = d1 - m0
        t10, t50, t90 = (_crossing(tw, mw, m0 + f * span, sign) for f in (0.1, 0.5, 0.9))
        demanded_mean = abs(step) / ((b - a) * dt)
        mean_rate = 0.8 * abs(span) / (t90 - t10) if math.isfinite(t90 - t10) and t90 > t10 else math.nan
        demand_t50 = _crossing(t[a:b + 1], demand[a:b + 1], float(demand[a]) + 0.5 * step, sign)
        extreme = float(np.max(sign * mw))
        overshoot = max(0.0, extreme - sign * d1) / abs(step) * 100.0
        loss = max(0.0, 1.0 - (extreme - sign * m0) / abs(span)) * 100.0 if span else 0.0
        followed = (math.isfinite(mean_rate) and mean_rate >= (1.0 - criteria.max_shortfall) * demanded_mean
                    and loss <= criteria.max_loss)
        found.append(Transition("extension" if step > 0 else "retraction", float(t[a]), demanded_mean,
                                float(np.max(np.abs(np.diff(demand[a:b + 1])))) / dt,
                                mean_rate, float(np.max(sign * rate[a:end + 1])), t50 - demand_t50,
                                overshoot, loss, bool(followed)))
    return found


def run_rate(chain: Chain, name: str, span: Callable[[float], float], duration: float,
             criteria: FollowCriteria | None = None, dt: float = 0.01) -> RateRun:
    """One run of demand ``span(t)`` [%] for ``duration`` [s] through the offline chain."""
    loop = run_loop(chain, span, duration, dt)
    measured = measured_span(loop, chain)
    found = transitions(loop.t, loop.span, measured, criteria)
    return RateRun(name, loop.t, loop.span, measured, tuple(found))


def rate_limit(run_one: Callable[[float], RateRun], rates: Sequence[float], refine: int = 3
               ) -> tuple[list[RateRun], float | None]:
    """``run_one(rate)`` at each of ``rates`` [%/s], then ``refine`` bisections (of the logarithm: rates
    span decades) between the highest rate followed and the lowest above it that is not: the runs,
    and the highest rate followed (None: none was)."""
    runs: list[RateRun] = []

    def one(rate: float) -> bool:
        runs.append(run_one(rate))
        return runs[-1].followed

    ordered = sorted(rates)
    followed = [r for r in ordered if one(r)]
    best = max(followed) if followed else None
    above = [r for r in ordered if best is not None and r > best]
    if best is not None and above:
        lo, hi = best, above[0]
        for _ in range(refine):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if one(mid) else (lo, mid)
        best = lo
    return runs, best


def write_csv(runs: Sequence[RateRun], path: Path) -> None:
    """One row per transition of every run."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "direction", "start_s", "demanded_mean_pct_s", "demanded_peak_pct_s",
                    "mean_rate_pct_s", "peak_rate_pct_s", "lag_s", "overshoot_pct", "amplitude_loss_pct",
                    "followed"])
        for run in runs:
            for tr in run.transitions:
                w.writerow([run.name, tr.direction, f"{tr.start:.3f}", f"{tr.demanded_mean:.4g}",
                            f"{tr.demanded_peak:.4g}", f"{tr.mean_rate:.4g}", f"{tr.peak_rate:.4g}",
                            f"{tr.lag:.4g}", f"{tr.overshoot:.4g}", f"{tr.amplitude_loss:.4g}",
                            "yes" if tr.followed else "no"])


class LiveRateError(RuntimeError):
    """The live run failed: bringup exited with an error, or its bag lacks the spans."""


def run_live(name: str, table: Sequence[tuple[float, float]], out: Path, config: Path,
             criteria: FollowCriteria | None = None, timeout: float = 600.0) -> RateRun:
    """One run of the demand ``table`` (time [s], span [%]) through the lockstep graph (see the module).

    Writes ``out/<name>.csv`` (the profile), ``out/bag_<name>`` and ``out/logs_<name>``.

    Raises:
        LiveRateError: bringup failed or timed out, or the bag has no spans.
    """
    import subprocess
    import sys

    from spanmorph_ros.recording.reader import Bag
    from spanmorph_ros.ros.topics import SPAN_COMMAND, WING_MEASURED

    slug = name.replace(" ", "_").replace("/", "_per_").replace("%", "pct")
    profile, bag, logs = out / f"{slug}.csv", out / f"bag_{slug}", out / f"logs_{slug}"
    profile.write_text("time_s,span_pct\n" + "".join(f"{t:.6f},{x:.6f}\n" for t, x in table))
    sets = ["span_command:profile.kind:=csv", f"span_command:profile.csv:={profile.resolve()}",
            "span_command:max_extension_rate:=10000.0", "span_command:max_retraction_rate:=10000.0"]
    argv = [sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--lockstep", "--record", "--bag", str(bag),
            "--duration", f"{table[-1][0]:g}", "--config", str(config), "--log-dir", str(logs),
            *(a for item in sets for a in ("--set", item))]
    try:
        done = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise LiveRateError(f"{name}: bringup did not finish within {timeout:g} s (logs: {logs})") from None
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise LiveRateError(f"{name}: bringup exited with code {done.returncode}: {last[0]} (logs: {logs})")
    demand: list[tuple[float, float]] = []
    measured: list[tuple[float, float]] = []
    with Bag(bag) as b:
        for topic, _log, msg in b.decoded([SPAN_COMMAND, WING_MEASURED]):
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            (demand if topic == SPAN_COMMAND else measured).append((stamp, msg.span_pct))
    demand, measured = _by_stamp(demand), _by_stamp(measured)
    if len(demand) < 2 or len(measured) < 2:
        raise LiveRateError(f"{bag}: {len(demand)} span commands and {len(measured)} measured spans")
    t = np.array([x for x, _ in demand])
    d = np.array([v for _, v in demand])
    m = np.interp(t, [x for x, _ in measured], [v for _, v in measured])
    return RateRun(f"{name} (live)", t - t[0], d, m, tuple(transitions(t - t[0], d, m, criteria)))


def _by_stamp(samples: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(stamp [s], value) pairs in stamp order, one per stamp: the last recorded. The lockstep
    driver's start-up handshake can repeat the first tick, and each node then answers it again."""
    return sorted(dict(samples).items())


def plot(runs: Sequence[RateRun], out: Path, limit: float | None) -> Path:
    """Demand and measured span of every run, and the measured mean rate against the demanded one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.0, 7.5), constrained_layout=True)
    for k, run in enumerate(runs):
        colour = f"C{k % 10}"
        top.plot(run.t, run.demand, color=colour, linewidth=0.8, linestyle="--")
        top.plot(run.t, run.measured, color=colour, linewidth=1.0, label=run.name)
    top.set_xlabel("time [s]")
    top.set_ylabel("span [%] (dashed: demand)")
    top.legend(fontsize=7, ncol=2)
    top.grid(alpha=0.3)
    for direction, marker in (("extension", "o"), ("retraction", "s")):
        points = sorted((tr.demanded_mean, tr.mean_rate) for run in runs for tr in run.transitions
                        if tr.direction == direction)
        if points:
            bottom.plot(*zip(*points, strict=True), marker=marker, label=direction)
    top_rate = max((tr.demanded_mean for run in runs for tr in run.transitions), default=1.0)
    bottom.plot([0, top_rate], [0, top_rate], color="0.6", linewidth=0.8, label="followed exactly")
    if limit is not None:
        bottom.axvline(limit, color="C3", linestyle=":", label=f"limit {limit:.3g} %/s")
    bottom.set_xlabel("demanded mean rate [%/s]")
    bottom.set_ylabel("measured mean rate (10-90 %) [%/s]")
    bottom.legend(fontsize=7)
    bottom.grid(alpha=0.3)
    path = out / "avian_rate.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
