"""Lockstep bench: how fast the closed-loop sim graph runs in lockstep, beside the free-running mode.

Each mode runs ``spanmorph bringup --sim`` (separate processes, default rig YAML, the sine span
profile) for ``--seconds`` of sim time; this process reads /clock and reports sim seconds per wall
second over the run (from the last /clock message at the first sim time to the first at the last, so
the start-up and the driver's hold at the end are left out):

* lockstep (``--lockstep``): as fast as the graph answers; also its stale steps (the driver's exit
  line) and the bit-for-bit check that the joint states equal those of a second lockstep run made
  while two busy loops (``python -c 'while True: pass'``) load the machine, with that run's speed
  and stale steps;
* free-running on sim time (``--sim-time --rate R``, R = ``--rate``): the factor it achieves of the
  one it is asked for.

Discovery stays on loopback; ROS_DOMAIN_ID defaults to one of 60-99 from the pid.

    .venv/bin/python bench/lockstep.py [--seconds 20] [--rate 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from spanmorph_ros.core.lockstep import parse_tally
from spanmorph_ros.ros import dds


def run(extra: list[str], seconds: float, logs: Path, busy: int = 0) -> tuple[float, dict[int, tuple], str]:
    """One bring-up: (sim s per wall s, joint positions by stamp [ns], the driver's lockstep line)."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    cmd = [sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--duration", f"{seconds:g}",
           "--log-dir", str(logs), "--set", "span_command:profile.kind:=sine", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = Node("lockstep_bench")
    clock: list[tuple[float, float]] = []  # (wall s, sim s)
    states: dict[int, tuple] = {}
    node.create_subscription(Clock, "/clock", lambda m: clock.append(
        (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)), 1000)
    node.create_subscription(JointState, "/joints/state", lambda m: states.__setitem__(
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, tuple(m.position)), 1000)
    executor = EventsExecutor()  # the graph's executor (spanmorph_ros.ros.runner): it keeps up at 4x and more
    executor.add_node(node)
    try:
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        for loop in loops:
            loop.kill()
            loop.wait()
    # the driver repeats /clock while it holds: at the start until the graph answers, at the end
    # until bringup stops it; the run is from the last message at the first time to the first at the last
    w0, s0 = next(c for c in reversed(clock) if c[1] == clock[0][1])
    w1, s1 = next(c for c in clock if c[1] == clock[-1][1])
    log = (logs / "valve_driver.log").read_text()
    tally = parse_tally(log)
    line = "-" if tally is None else tally.line()
    for stale in (text for text in log.splitlines() if "stale step at" in text):
        line += "\n    " + stale
    return (s1 - s0) / (w1 - w0), states, line


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0, help="sim seconds per run")
    p.add_argument("--rate", type=float, default=3.0, help="real-time factor asked of the free-running mode")
    args = p.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))
    dds.init()
    with tempfile.TemporaryDirectory() as tmp:
        quiet, quiet_states, quiet_line = run(["--lockstep"], args.seconds, Path(tmp, "quiet"))
        loaded, loaded_states, loaded_line = run(["--lockstep"], args.seconds, Path(tmp, "loaded"), busy=2)
        free, _, _ = run(["--sim-time", "--rate", f"{args.rate:g}"], args.seconds, Path(tmp, "free"))
    rclpy.try_shutdown()
    common = sorted(set(quiet_states) & set(loaded_states))
    diff = max((abs(a - b) for k in common for a, b in zip(quiet_states[k], loaded_states[k], strict=True)),
               default=float("nan"))
    print(f"lockstep, quiet:            {quiet:5.2f}x real time; {quiet_line}")
    print(f"lockstep, two busy loops:   {loaded:5.2f}x real time; {loaded_line}")
    print(f"  joint states compared: {len(common)} samples, largest difference {diff:.3g} rad")
    print(f"free-running, asked {args.rate:g}x:  {free:5.2f}x real time")


if __name__ == "__main__":
    main()
