"""Issue 7, "tuned gains work": sweep -> `spanmorph tune` -> the sim graph tracks a 0.5 rad/s span sine
with less RMS joint error than the rig config's hand-tuned gains.

The sweep is the short one (1 and 3 rad/s, the 1-3 band) on the 6 bar rig (offline, deterministic);
both graph runs are the `make demo` bring-up (span 50 +/- 20 % at 0.5 rad/s) in lockstep
(`spanmorph bringup --sim --lockstep`), 20 s of sim time each, so the comparison does not depend
on the machine's load. Tracking is `spanmorph plot`'s (fig15.tracking) from 5 s of sim time on, on
the messages' header stamps (sim time; the bag's log times are wall receive times). Each run must
hold the lockstep contract: every plant step answered (2000 steps to 20 s, 0 stale) and every
step's target and joint state in the analysed window recorded.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from spanmorph_ros.analysis import sweep
from spanmorph_ros.analysis.fig15 import Series, Stages, span_omega, tracking
from spanmorph_ros.cli import main
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.config import build
from spanmorph_ros.core.plant.rig import load_plant_params
from spanmorph_ros.recording.reader import Bag

JOINTS = ("shoulder", "elbow")
DURATION = 20  # [s] of sim time
START = 5  # [s] of sim time: the analysed window is [START, DURATION]
STEP_NS = 10_000_000  # the valve driver's sample period (rig YAML sample_rate 100 Hz)
TOPICS = ("/span/command", "/joints/target", "/joints/state")
LOCKSTEP = re.compile(r"lockstep: (\d+) steps to sim time ([\d.]+) s, (\d+) stale")


def _bringup(args: list[str], timeout: float) -> None:
    """Run `spanmorph bringup` to its end; stopped with SIGINT (so it stops its graph) if it overruns."""
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "bringup", *args],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        assert proc.wait(timeout=timeout) == 0
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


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


def _rms_errors(tmp_path: Path, name: str, extra: list[str]) -> dict[str, float]:
    bag, logs = tmp_path / name, tmp_path / f"{name}_logs"
    _bringup(["--sim", "--lockstep", "--record", "--bag", str(bag), "--duration", str(DURATION),
              "--log-dir", str(logs), "--set", "span_command:profile.kind:=sine", *extra], timeout=120.0)
    driver = LOCKSTEP.search((logs / "valve_driver.log").read_text())
    assert driver is not None, "no lockstep line from the valve driver"
    assert driver.groups() == (str(DURATION * 10**9 // STEP_NS), f"{DURATION:.3f}", "0"), driver[0]
    stages, stamps = _stages(bag)
    window = list(range(START * 10**9, DURATION * 10**9 + 1, STEP_NS))
    for topic in TOPICS:
        assert stamps[topic] == window, f"{name}: {topic} is missing steps of the window"
    omega = span_omega(stages)
    assert omega == pytest.approx(0.5, rel=0.05)
    return {row.joint: row.rms_error for row in tracking(stages, omega)}


def test_gains_from_tune_track_better_than_the_default_gains(tmp_path):
    options = build(sweep.SweepOptions, {"freqs": [1.0, 3.0], "bands": ["1-3"], "cycles": 2, "window": 2.0,
                                         "supply": 6.0e5})
    records = sweep.run_sim_sweep(load_plant_params(default_config()), JOINTS, options, workers=2)
    results = {j: sweep.analyse(j, records[j], options) for j in JOINTS}
    document = sweep.to_json(results, options, {"backend": "sim"})
    model = sweep.write_results(tmp_path / "results.json", document)
    gains = tmp_path / "gains.yaml"
    for joint in JOINTS:
        assert main(["tune", "--model", str(model), "--joint", joint, "--band", "1-3",
                     "--method", "skogestad", "--closed-loop-tau", "0.3", "-o", str(gains)]) == 0

    default = _rms_errors(tmp_path, "default", [])
    tuned = _rms_errors(tmp_path, "tuned", ["--params", str(gains)])
    print(f"RMS joint error [rad] default {default}, tuned {tuned}")
    for joint in JOINTS:
        assert tuned[joint] < 0.85 * default[joint], (joint, default, tuned)
