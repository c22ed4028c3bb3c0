"""Offline experiments on the simulated rig: the paper's single-joint tests (Figs 5-7).

A *sine-voltage* run holds u(t) = offset + amplitude sin(omega t) on one valve (8-bit DAC, zero-order
hold at the control period) and records the joint angle, the valve voltage and both muscle
pressures. The *single-joint* experiment repeats it at several supply pressures, as in §II.A.1.
Runs are independent, so they are spread over worker processes; each is deterministic for its seed.
No ROS here: this runs on the core plant alone.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spanmorph_ros.core.plant.rig import PlantParams, Rig

__all__ = ["BAR", "PRESSURE_PLOT_BAR", "Progress", "SineRun", "SineSpec", "deflection_pct", "plot_runs",
           "pressure_run", "repeating_swing", "run_many", "run_sine", "write_csv"]

BAR = 1.0e5
"""Pascal per bar."""
PRESSURE_PLOT_BAR = 5.0
"""Supply [bar] whose muscle pressures are plotted (paper Fig 7 shows the 5 bar run), or the nearest."""


@dataclass(frozen=True)
class SineRun:
    """One sine-voltage run: inputs and sampled outputs.

    Arrays are sampled at the end of every control period: ``t`` [s], ``u`` applied DAC voltage [V],
    ``theta`` joint angle [rad], ``p_a`` / ``p_b`` muscle gauge pressures [Pa].
    """

    joint: str
    supply: float
    offset: float
    amplitude: float
    omega: float
    t: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray


@dataclass(frozen=True)
class SineSpec:
    """What to run: joint, supply [Pa gauge], u = offset + amplitude sin(omega t) [V], cycles, dt [s]."""

    joint: str
    supply: float
    offset: float
    amplitude: float
    omega: float
    cycles: float
    dt: float
    seed: int = 0


def run_sine(params: PlantParams, spec: SineSpec) -> SineRun:
    """Simulate one sine-voltage run of a single joint (the other joint is not simulated)."""
    rig = Rig(dataclasses.replace(params, supply_pressure=spec.supply), seed=spec.seed, joints=(spec.joint,))
    periods = max(1, round(spec.cycles * 2.0 * math.pi / spec.omega / spec.dt))
    k = np.arange(periods)
    u = (spec.offset + spec.amplitude * np.sin(spec.omega * k * spec.dt))[:, None]
    traj = rig.run(u, spec.dt)
    return SineRun(spec.joint, spec.supply, spec.offset, spec.amplitude, spec.omega, traj.t,
                   traj.command_v[:, 0], traj.theta[:, 0], traj.pressure[:, 0], traj.pressure[:, 1])


def _run_one(args: tuple[PlantParams, SineSpec]) -> SineRun:
    return run_sine(*args)


def run_many(params: PlantParams, specs: Sequence[SineSpec], workers: int = 2,
             progress: Callable[[int, int], None] | None = None) -> list[SineRun]:
    """Run ``specs`` in up to ``workers`` processes; results in the order of ``specs``.

    ``progress(done, total)`` is called as each run finishes (in any order).
    """
    jobs = [(params, s) for s in specs]
    if workers <= 1 or len(jobs) == 1:
        out = []
        for i, job in enumerate(jobs):
            out.append(_run_one(job))
            if progress:
                progress(i + 1, len(jobs))
        return out
    # Not fork: a process with DDS threads (a test, a node) must not be forked; a worker could inherit
    # a lock one of those threads held.
    context = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(_run_one, job) for job in jobs]
        for i, f in enumerate(as_completed(futures)):
            f.result()
            if progress:
                progress(i + 1, len(jobs))
        return [f.result() for f in futures]


class Progress:
    """A one-line progress bar on stderr, shown only once a run has lasted ``after`` seconds."""

    def __init__(self, label: str, after: float = 2.0, width: int = 30) -> None:
        self.label, self.after, self.width = label, after, width
        self.t0 = time.monotonic()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        """Report ``done`` of ``total`` items."""
        elapsed = time.monotonic() - self.t0
        if not self.shown and elapsed < self.after:
            return
        self.shown = True
        filled = round(self.width * done / total)
        eta = elapsed / done * (total - done) if done else float("nan")
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} "
                         f"{elapsed:5.1f} s elapsed, ~{eta:4.1f} s left")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def repeating_swing(run: SineRun) -> float | None:
    """Peak-to-peak joint angle [rad] over the run's last whole input period, once the joint repeats.

    The first period includes the stroke from the joint's starting limit, so it is not counted;
    None if the run is shorter than two periods.
    """
    period = 2.0 * math.pi / run.omega
    if run.t[-1] < 2.0 * period - 1e-9:
        return None
    last = run.t > run.t[-1] - period
    return float(np.ptp(run.theta[last]))


def pressure_run(runs: Sequence[SineRun]) -> SineRun:
    """The run whose muscle pressures are plotted: supply :data:`PRESSURE_PLOT_BAR`, or the nearest."""
    return min(runs, key=lambda run: abs(run.supply - PRESSURE_PLOT_BAR * BAR))


def deflection_pct(runs: Sequence[SineRun]) -> list[np.ndarray]:
    """Joint deflection from the lower stop as % of the largest deflection measured over ``runs``."""
    lo = min(float(r.theta.min()) for r in runs)
    span = max(float(r.theta.max()) for r in runs) - lo
    return [100.0 * (r.theta - lo) / span if span > 0 else np.zeros_like(r.theta) for r in runs]


def write_csv(runs: Sequence[SineRun], path: Path) -> None:
    """All runs in one long CSV: supply [bar], t [s], u [V], theta [deg], deflection [%], p_A, p_B [bar]."""
    pct = deflection_pct(runs)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["joint", "supply_bar", "t_s", "u_V", "theta_deg", "deflection_pct", "p_A_bar", "p_B_bar"])
        for r, d in zip(runs, pct, strict=True):
            for row in zip(r.t, r.u, np.degrees(r.theta), d, r.p_a / BAR, r.p_b / BAR, strict=True):
                w.writerow([r.joint, f"{r.supply / BAR:g}", *(f"{v:.6g}" for v in row)])


def plot_runs(runs: Sequence[SineRun], out: Path) -> list[Path]:
    """Figs 5-7: deflection % vs time, deflection % vs voltage, muscle pressures vs time
    (:func:`pressure_run`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pct = deflection_pct(runs)
    paths = []
    fig, ax = plt.subplots(figsize=(8, 4))
    for r, d in zip(runs, pct, strict=True):
        ax.plot(r.t, d, label=f"{r.supply / BAR:g} bar")
    r0 = runs[0]
    ax.set(xlabel="time [s]", ylabel="joint deflection [% of max measured]",
           title=f"{r0.joint}: u = {r0.offset:g} + {r0.amplitude:g} sin({r0.omega:g} t) V")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "angle_time.png"))
    fig, ax = plt.subplots(figsize=(6, 5))
    for r, d in zip(runs, pct, strict=True):
        ax.plot(r.u, d, label=f"{r.supply / BAR:g} bar", lw=0.8)
    ax.axvspan(3.0, 7.0, color="0.9", zorder=0, label="3-7 V")
    ax.set(xlabel="valve voltage [V]", ylabel="joint deflection [% of max measured]",
           title="angle against valve voltage (hysteresis, dead range)")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "angle_voltage.png"))
    r = pressure_run(runs)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(r.t, r.p_a / BAR, label="PAM A")
    ax.plot(r.t, r.p_b / BAR, label="PAM B")
    ax.set(xlabel="time [s]", ylabel="gauge pressure [bar]",
           title=f"muscle pressures at {r.supply / BAR:g} bar")
    ax.legend()
    paths.append(_save(fig, out / "pressures.png"))
    return paths


def _save(fig: object, path: Path) -> Path:
    fig.tight_layout()  # type: ignore[attr-defined]
    fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
    import matplotlib.pyplot as plt

    plt.close(fig)  # type: ignore[arg-type]
    return path
