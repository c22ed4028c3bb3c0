"""The lockstep twin is deterministic: the same bring-up gives the same run, idle or under load.

Two runs of ``spanmorph bringup --sim --lockstep --record --duration 6`` (sim seconds; separate
processes), the sine span profile, one on an idle machine and one with two busy loops beside it
(``python -c 'while True: pass'`` twice, started and killed by this test by pid). The contract
(README, "Lockstep"): with no stale step, the recorded joint states are bit-identical sample by
sample, and so are the valve commands that answered them. Each run covers every sample: the
driver's tally says 600 steps to sim time 6.000 s, 0 stale. The step bound is raised to
STEP_BOUND: a stale step is the one way a run can depend on the machine, and this test is about
the waiting, which must not give up because two busy loops slow a 2-core machine down. The same
holds between the separate processes and the composed graph (``--composed``, one process).
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from spanmorph_ros.core.lockstep import Tally, parse_tally
from spanmorph_ros.recording.reader import Bag

SIM_SECONDS = 6.0
SAMPLE_RATE = 100  # Hz, the rig YAML's valve_driver sample_rate
WALL_TIMEOUT = 180.0  # s, generous: the run's length in wall time is what load changes
STEP_BOUND = 10.0  # s of wall time a step may wait (valve_driver sim.lockstep_timeout; default 1 s)


@pytest.fixture()
def busy_loops() -> Iterator[list[subprocess.Popen]]:
    """Two busy loops for the test's duration, killed (by pid) whatever happens."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        yield loops
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()


Recorded = dict[str, dict[int, tuple[float, ...]]]
"""Per topic, the recorded values by header stamp [ns]."""


def _run(tmp: Path, name: str, composed: bool = False) -> tuple[Recorded, Tally]:
    """One lockstep run (``composed``: the rig's nodes in one process): what it recorded; the driver's
    tally."""
    bag, logs = tmp / f"bag_{name}", tmp / f"logs_{name}"
    cmd = [sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--lockstep", "--record",
           "--bag", str(bag), "--duration", f"{SIM_SECONDS:g}", "--log-dir", str(logs),
           "--set", "span_command:profile.kind:=sine",
           "--set", f"valve_driver:sim.lockstep_timeout:={STEP_BOUND}", *(["--composed"] if composed else [])]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=WALL_TIMEOUT)
    assert done.returncode == 0, done.stdout + done.stderr
    log = logs / ("rig_container.log" if composed else "valve_driver.log")
    tally = parse_tally(log.read_text())
    assert tally is not None, log.read_text()[-2000:]
    values: dict[str, dict[int, tuple[float, ...]]] = {}
    topics = {"/joints/state": lambda m: tuple(m.position),
              "/valve/shoulder/command": lambda m: (m.volts,), "/valve/elbow/command": lambda m: (m.volts,)}
    with Bag(bag) as reader:
        for topic, _t, msg in reader.decoded(list(topics)):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            values.setdefault(topic, {}).setdefault(stamp, topics[topic](msg))  # the answer, not a stop's
    return values, tally


def _largest_difference(a: Recorded, a_tally: Tally, b: Recorded, b_tally: Tally) -> float:
    """Check that both runs covered every sample without a stale step; the largest difference."""
    steps = round(SIM_SECONDS * SAMPLE_RATE)
    assert a_tally == b_tally == (steps, SIM_SECONDS, 0, {"shoulder": 0, "elbow": 0})
    largest = 0.0
    for topic in ("/joints/state", "/valve/shoulder/command", "/valve/elbow/command"):
        # the recorder is up before the rig starts: both bags hold every sample, 10 ms to 6 s
        period = 1_000_000_000 // SAMPLE_RATE
        grid = list(range(period, steps * period + 1, period))
        assert sorted(a[topic]) == sorted(b[topic]) == grid, (topic, len(a[topic]), len(b[topic]))
        largest = max(largest, max(abs(x - y) for k in grid
                                   for x, y in zip(a[topic][k], b[topic][k], strict=True)))
    return largest


def test_the_same_run_idle_and_under_two_busy_loops_is_bit_identical(tmp_path, request):
    idle, idle_tally = _run(tmp_path, "idle")
    request.getfixturevalue("busy_loops")
    loaded, loaded_tally = _run(tmp_path, "loaded")
    largest = _largest_difference(idle, idle_tally, loaded, loaded_tally)
    print(f"largest difference between the idle and the loaded run: {largest!r}")
    assert largest == 0.0


def test_the_composed_graph_runs_bit_identical_to_the_separate_processes(tmp_path):
    """Same nodes, parameters and topics: the one process (bringup --composed) answers each sample as
    the eight processes do."""
    separate, separate_tally = _run(tmp_path, "separate")
    composed, composed_tally = _run(tmp_path, "composed", composed=True)
    largest = _largest_difference(separate, separate_tally, composed, composed_tally)
    print(f"largest difference between the separate and the composed run: {largest!r}")
    assert largest == 0.0
