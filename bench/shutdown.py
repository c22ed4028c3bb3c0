"""Stop-time bench: SIGINT -> end of ``run()`` -> process exit of one node, quiet and under load.

The node is the sim valve_driver (plant stepped at the rig YAML's sample rate, the heaviest node of
the graph), started the way the supervisor starts it (own process group, rig YAML as params file)
through a wrapper that prints ``time.monotonic()`` when ``run()`` returns (CLOCK_MONOTONIC is one
clock for every process of the machine). For each condition it is started ``--stops`` times; after
``--settle`` s plus up to 0.5 s (so the signal lands anywhere in the spin and step cycle) its group
gets SIGINT. Per condition it prints, in seconds, median and max of

* teardown: SIGINT -> ``run()`` returned (spin slice, ``shutdown()`` hook, destroy_node, executor
  and rclpy shutdown, ROS context): what :data:`~spanmorph_ros.ros.runner.SHUTDOWN_GRACE` bounds;
* exit: SIGINT -> the process is reaped (teardown plus the interpreter's and DDS' own exit);

and the exit codes and how many stderr logs hold a faulthandler ``Timeout`` dump. "loaded" runs
``--busy`` (default 2) ``python -c 'while True: pass'`` loops beside the node, started and killed
by pid. The machine may be shared: the figures include whatever else runs.

Discovery stays on loopback; ROS_DOMAIN_ID defaults to one of 60-79 from the pid (set your own).

    .venv/bin/python bench/shutdown.py [--stops 20] [--busy 2] [--settle 1.5] [--conditions quiet,loaded]
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = Path(__file__).resolve().parent.parent / "config" / "rig_6bar_20_10.yaml"
WRAPPER = """
import sys, time
from spanmorph_ros.nodes.valve_driver import main
try:
    main()
finally:
    print(f"run-returned {time.monotonic():.6f}", flush=True)
"""
KILL_AFTER = 10.0
"""A node not gone this long after SIGINT is SIGKILLed and counted as such [s]."""


def one_stop(env: dict[str, str], config: Path, settle: float, log: Path) -> tuple[float | None, float, int]:
    """Start the node, SIGINT it after ``settle`` s; return (teardown, exit) times [s] and the exit code."""
    with open(log, "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", WRAPPER, "--ros-args", "-r", "__node:=valve_driver",
                                 "--params-file", str(config), "-p", "backend:=sim"],
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err,
                                text=True, start_new_session=True)
    try:
        time.sleep(settle + random.uniform(0.0, 0.5))
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(KILL_AFTER)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        t_exit = time.monotonic()
        out = proc.stdout.read() if proc.stdout else ""
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    marks = [float(line.split()[1]) for line in out.splitlines() if line.startswith("run-returned ")]
    return (marks[0] - t0 if marks else None), t_exit - t0, proc.returncode


def condition(name: str, busy: int, stops: int, env: dict[str, str], config: Path, settle: float,
              logs: Path) -> None:
    """Run ``stops`` stops with ``busy`` busy loops beside the node and print the figures."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
             for _ in range(busy)]
    try:
        rows = [one_stop(env, config, settle, logs / f"{name}_{i}.log") for i in range(stops)]
    finally:
        for p in loops:
            p.kill()
            p.wait()
    teardown = [t for t, _, _ in rows if t is not None]
    exits = [e for _, e, _ in rows]
    codes: dict[int, int] = {}
    for _, _, code in rows:
        codes[code] = codes.get(code, 0) + 1
    dumps = sum("Timeout (" in (logs / f"{name}_{i}.log").read_text() for i in range(stops))
    def fmt(xs: list[float]) -> str:
        return f"median {statistics.median(xs):.3f}  max {max(xs):.3f}" if xs else "n/a"
    print(f"{name:7s} ({busy} busy loops, {stops} stops)")
    print(f"  teardown  SIGINT -> run() returned : {fmt(teardown)}  ({len(teardown)} seen)")
    print(f"  exit      SIGINT -> process reaped : {fmt(exits)}")
    print(f"  exit codes {dict(sorted(codes.items()))}  faulthandler dumps {dumps}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stops", type=int, default=20, help="stops per condition")
    ap.add_argument("--busy", type=int, default=2, help="busy loops beside the node when loaded")
    ap.add_argument("--settle", type=float, default=1.5, help="time from start to SIGINT, plus 0-0.5 s [s]")
    ap.add_argument("--conditions", default="quiet,loaded", help="comma-separated: quiet, loaded")
    args = ap.parse_args()
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 20))
    with tempfile.TemporaryDirectory(prefix="spanmorph_shutdown_") as tmp:
        for name in args.conditions.split(","):
            busy = args.busy if name == "loaded" else 0
            condition(name, busy, args.stops, env, CONFIG, args.settle, Path(tmp))


if __name__ == "__main__":
    main()
