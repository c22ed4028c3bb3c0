"""Tuned-gains bench: the README's "Tracking on the simulated rig" comparison, run end to end and printed.

The procedure whose figures the README quotes ("Tracking on the simulated rig"; docs/sysid.md,
"Tuned gains work"), the one ``test/graph/test_tuned_gains.py`` runs too (it calls :func:`compare`):

1. ``spanmorph sysid sweep --joint shoulder,elbow --supply 6 --backend sim --out DIR`` with the
   sweep of :data:`SWEEPS` (offline, deterministic): by default ``short``, 1 and 3 rad/s only
   (``--freqs 1,3 --bands 1-3 --cycles 2 --window 2``), the sweep the README's figures come from;
   ``--sweep full`` is the sweep of the README's commands (the paper's 11 frequencies, its five
   bands, 3 cycles and 5 s windows), about 2.5 times as long;
2. ``spanmorph tune --model DIR/results.json --joint J --band 1-3 --method skogestad
   --closed-loop-tau 0.3 -o gains.yaml``, once per joint;
3. the ``make demo`` bring-up with the span sine inside what the calibrated twin can hold (50 +/- 8 %
   at 0.5 rad/s, :data:`AMPLITUDE`; docs/plant.md) in lockstep, ``spanmorph bringup --sim
   --lockstep --record``, :data:`DURATION` s of sim time, with the rig config's hand-tuned gains
   and again with ``--params gains.yaml``;
4. per joint the RMS error of measured vs target angle (``spanmorph plot``'s fig15.tracking) from
   :data:`START` s of sim time on, on the messages' header stamps (sim time; the bag's log times
   are wall receive times).

Each run reports whether it held the lockstep contract: the valve driver's tally (every plant step
answered, none stale) and, per topic, whether every step of the analysed window was recorded.
Exit status 1 if a run did not hold it. Discovery stays on loopback; ROS_DOMAIN_ID defaults to one
of 100-119 from the pid (set your own).

    .venv/bin/python bench/tuned_gains.py [--sweep short|full] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from spanmorph_ros.analysis.fig15 import Series, Stages, Tracking, span_omega, tracking
from spanmorph_ros.cli import main as spanmorph
from spanmorph_ros.core.lockstep import parse_tally
from spanmorph_ros.recording.reader import Bag

JOINTS = ("shoulder", "elbow")
SUPPLY_BAR = 6.0  # [bar gauge] of the sweep
SWEEPS = {"short": ["--freqs", "1,3", "--bands", "1-3", "--cycles", "2", "--window", "2"], "full": []}
"""The sweep's `spanmorph sysid sweep` flags beside joints, supply and backend (full: the defaults)."""
BAND = "1-3"  # [rad/s] band model tuned on
CLOSED_LOOP_TAU = 0.3  # [s] SIMC's closed-loop time constant
AMPLITUDE = 8.0  # [% span] of the sine: 42-58 %, inside the 40-59 % the twin's joints reach together,
# so the gains, not the antagonists' resistance, decide the error
DURATION = 20  # [s] of sim time per bring-up
START = 5  # [s] of sim time: the analysed window is [START, DURATION]
STEP_NS = 10_000_000  # the valve driver's sample period (rig YAML sample_rate 100 Hz)
TOPICS = ("/span/command", "/joints/target", "/joints/state")
BRINGUP_TIMEOUT = 120.0  # [s] of wall time per bring-up; load stretches it, and it judges nothing


@dataclass(frozen=True)
class Run:
    """One bring-up: its tracking per joint, the driver's lockstep tally and the window's coverage."""

    tracking: dict[str, Tracking]
    tally: tuple[int, float, int] | None  # (steps, sim time [s], stale steps) of the driver's tally line;
    # None: no tally line
    missing: dict[str, int]  # per topic, how many steps of the window it has no sample of (or extra)
    omega: float  # [rad/s] of the span command's sine fit

    @property
    def rms(self) -> dict[str, float]:
        """RMS joint error [rad] per joint."""
        return {joint: row.rms_error for joint, row in self.tracking.items()}

    @property
    def complete(self) -> bool:
        """True if the run held the lockstep contract over the whole run and the analysed window."""
        steps = DURATION * 10**9 // STEP_NS
        return self.tally == (steps, float(DURATION), 0) and not any(self.missing.values())


@dataclass(frozen=True)
class Comparison:
    """The hand-tuned (rig config) run beside the run with the gains of ``spanmorph tune``."""

    default: Run
    tuned: Run
    gains: Path
    sweep: str  # the key of SWEEPS the gains were tuned on


def tune(out: Path, sweep: str = "short") -> Path:
    """Steps 1-2: the sweep ``sweep`` of :data:`SWEEPS` into ``out``/sweep, then ``spanmorph tune`` per
    joint; the gains YAML."""
    sweep_dir, gains = out / "sweep", out / "gains.yaml"
    if spanmorph(["sysid", "sweep", "--joint", ",".join(JOINTS), "--supply", f"{SUPPLY_BAR:g}",
                  "--backend", "sim", *SWEEPS[sweep], "--out", str(sweep_dir)]) != 0:
        raise RuntimeError("spanmorph sysid sweep failed")
    for joint in JOINTS:
        if spanmorph(["tune", "--model", str(sweep_dir / "results.json"), "--joint", joint, "--band", BAND,
                      "--method", "skogestad", "--closed-loop-tau", f"{CLOSED_LOOP_TAU:g}",
                      "-o", str(gains)]) != 0:
            raise RuntimeError(f"spanmorph tune --joint {joint} failed")
    return gains


def _bringup(args: list[str]) -> None:
    """Run `spanmorph bringup` to its end; stopped with SIGINT (so it stops its graph) if it overruns."""
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "bringup", *args],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        code = proc.wait(timeout=BRINGUP_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    if code != 0:
        raise RuntimeError(f"spanmorph bringup {' '.join(args)} exited {code}")


def _stages(bag: Path) -> tuple[Stages, dict[str, list[int]]]:
    """Span command, joint targets and joint states in the window, on their header stamps (s from START);
    and per topic the distinct stamps [ns] in the window."""
    start, end = START * 10**9, DURATION * 10**9
    values: dict[str, dict[str, dict[int, float]]] = {}
    with Bag(bag) as b:
        for topic, _log, msg in b.decoded(TOPICS):
            t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if not start <= t <= end:
                continue
            if topic == "/span/command":
                values.setdefault(topic, {}).setdefault("span", {})[t] = msg.span_pct
            else:
                for name, position in zip(msg.name, msg.position, strict=True):
                    values.setdefault(topic, {}).setdefault(name, {})[t] = float(position)

    def series(topic: str) -> Series:
        out = Series()
        for name, by_stamp in values.get(topic, {}).items():
            stamps = sorted(by_stamp)
            out.add(name, [(s - start) * 1e-9 for s in stamps], [by_stamp[s] for s in stamps])
        return out

    stamps = {topic: sorted({s for by_stamp in values.get(topic, {}).values() for s in by_stamp})
              for topic in TOPICS}
    stages = Stages(series(TOPICS[0]), Series(), series(TOPICS[1]), Series(), series(TOPICS[2]), start)
    return stages, stamps


def run(out: Path, name: str, extra: list[str]) -> Run:
    """Step 3-4 for one set of gains: the lockstep bring-up recorded in ``out``/``name``, analysed."""
    bag, logs = out / name, out / f"{name}_logs"
    _bringup(["--sim", "--lockstep", "--record", "--bag", str(bag), "--duration", str(DURATION),
              "--log-dir", str(logs), "--set", "span_command:profile.kind:=sine",
              "--set", f"span_command:profile.amplitude:={AMPLITUDE}", *extra])
    stages, stamps = _stages(bag)
    window = set(range(START * 10**9, DURATION * 10**9 + 1, STEP_NS))
    missing = {topic: len(window.symmetric_difference(stamps[topic])) for topic in TOPICS}
    omega = span_omega(stages)
    rows = {row.joint: row for row in tracking(stages, omega) if row.joint in JOINTS}
    tally = parse_tally((logs / "valve_driver.log").read_text())
    return Run(rows, None if tally is None else tally[:3], missing, omega)


def compare(out: Path, sweep: str = "short") -> Comparison:
    """The whole procedure in ``out``: tune (on the sweep ``sweep``), then the default and the tuned run."""
    gains = tune(out, sweep)
    return Comparison(run(out, "default", []), run(out, "tuned", ["--params", str(gains)]), gains, sweep)


def report(result: Comparison) -> str:
    """The figures as the README quotes them: RMS joint error default -> tuned, rad and deg."""
    lines = [f"tuned gains ({result.gains.name}: {SUPPLY_BAR:g} bar {result.sweep} sweep, band {BAND} rad/s, "
             f"SIMC, closed-loop tau {CLOSED_LOOP_TAU:g} s) vs the rig config's, lockstep, {DURATION} s "
             f"of sim time, error from {START} s on:"]
    for joint in JOINTS:
        d, t = result.default.tracking[joint], result.tuned.tracking[joint]
        lines.append(f"  {joint:<9} RMS {d.rms_error:.4f} -> {t.rms_error:.4f} rad "
                     f"({math.degrees(d.rms_error):.2f} -> {math.degrees(t.rms_error):.2f} deg), "
                     f"lag {math.degrees(d.phase_lag):.1f} -> {math.degrees(t.phase_lag):.1f} deg, "
                     f"tuned/default {t.rms_error / d.rms_error:.3f}")
    for name, r in (("default", result.default), ("tuned", result.tuned)):
        lines.append(f"  {name} run: span sine {r.omega:.4f} rad/s, lockstep tally {r.tally}, window steps "
                     f"missing {r.missing}{'' if r.complete else '  << lockstep contract broken'}")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sweep", choices=sorted(SWEEPS), default="short",
                   help="the sweep tuned on (default short)")
    p.add_argument("--out", type=Path, help="keep the sweep, gains and bags here (default: a temporary "
                   "folder)")
    args = p.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 20))
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        result = compare(out, args.sweep)
    print(report(result))
    return 0 if result.default.complete and result.tuned.complete else 1


if __name__ == "__main__":
    sys.exit(main())
