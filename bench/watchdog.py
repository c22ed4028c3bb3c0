"""Kill-to-centre bench: how long a valve stays open after a peer dies, by header stamps, quiet and loaded.

The sim graph (``rig_graph("sim")``, default rig YAML) runs as separate processes, as ``spanmorph
bringup --sim`` starts them (the supervisor), with span_command on its sine profile so both valves
are open and moving; a listener in this process records ValveCommand, JointState and /diagnostics.
Each trial waits for control (both PIDs commanding off-centre, the driver's valves OK), SIGKILLs
one node, waits for the centre, restarts the node and waits for control again:

* ``pot``: SIGKILL potentiometer_publisher; each joint_pid's watchdog must publish the 5 V centre.
  Time (one per joint) = stamp of the joint's first 5 V ValveCommand after the kill minus the stamp
  of the last /joints/state (the last one published: the PID cannot have had a later one).
* ``pid``: SIGKILL joint_pid_<joint> (shoulder and elbow in turn); the valve driver must centre that
  valve. Time = stamp of the driver's first valves diagnostic with ``<joint>.state: centred`` (it is
  published at once when a valve is centred) minus the stamp of the joint's last ValveCommand.

Every stamp is a node's clock at publish, the system clock of this one machine. The bound is issue
12's 200 ms (timeout 100 ms + one check period + delivery). "loaded" runs ``--busy`` (default 2)
``python -c 'while True: pass'`` loops beside the graph, started and killed by pid. The machine may
be shared: the figures include whatever else runs. Per condition and kind it prints n, median, p95,
max [ms] and how many trials missed the bound.

Discovery stays on loopback; ROS_DOMAIN_ID defaults to one of 120-139 from the pid (set your own).

    .venv/bin/python bench/watchdog.py [--trials 10] [--busy 2] [--conditions quiet,loaded] [--kinds pot,pid]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(120 + os.getpid() % 20))

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import ValveCommand

from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.dac import load_dac_params
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.graph import Supervisor, rig_graph
from spanmorph_ros.graph.supervisor import Child
from spanmorph_ros.ros import dds
from spanmorph_ros.ros.convert import stamp_ns
from spanmorph_ros.ros.topics import DIAGNOSTICS, JOINTS_STATE, VALVE_COMMAND

BOUND = 0.2
"""Kill-to-centre bound of issue 12 [s]."""
CENTRE_V = load_dac_params(default_config()).valve_centre
"""The rig YAML's ``dac.valve_centre`` [V]: what a centred valve is commanded."""
UP_TIMEOUT = 40.0
"""Longest wait for the graph (or a restarted node) to control again [s]."""
CENTRE_TIMEOUT = 3.0
"""Longest wait for the centre after a kill; a trial past it counts as a miss without a time [s]."""
SETTLE = 0.5
"""Control time before each kill [s]."""
DRIVER_STATUS = "valve_driver: valves"


class Listener:
    """Records (stamp ns) of every ValveCommand per joint, JointState and valves diagnostic."""

    def __init__(self) -> None:
        self.node = Node("watchdog_bench")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.commands: dict[str, list[tuple[int, float]]] = {j: [] for j in ACTIVE_JOINTS}  # (stamp, V)
        self.states: list[int] = []
        self.valves: list[tuple[int, dict[str, str]]] = []  # (stamp, values) of the driver's valves status
        for joint in ACTIVE_JOINTS:
            self.node.create_subscription(ValveCommand, VALVE_COMMAND.format(joint=joint),
                                          lambda m, j=joint: self.commands[j].append(
                                              (stamp_ns(m.header.stamp), m.volts)), 1000)
        self.node.create_subscription(JointState, JOINTS_STATE,
                                      lambda m: self.states.append(stamp_ns(m.header.stamp)), 1000)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, 1000)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == DRIVER_STATUS:
                self.valves.append((stamp_ns(msg.header.stamp), {kv.key: kv.value for kv in s.values}))

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Spin for ``seconds`` or until ``until()``; whether it became true."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return False

    def controlling(self) -> bool:
        """Both PIDs command off-centre and the driver reports both valves active."""
        recent = all(len(c) >= 10 and all(v != CENTRE_V for _, v in c[-10:]) for c in self.commands.values())
        return recent and bool(self.valves) and all(self.valves[-1][1].get(f"{j}.state") == "active"
                                                     for j in ACTIVE_JOINTS)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def centre_after(commands: list[tuple[int, float]], since: int) -> int | None:
    """Stamp of the first centre command stamped after ``since``, or None."""
    return next((t for t, v in commands if t > since and v == CENTRE_V), None)


def driver_centred_after(valves: list[tuple[int, dict[str, str]]], joint: str, since: int) -> int | None:
    """Stamp of the driver's first valves status after ``since`` with ``joint`` centred, or None."""
    return next((t for t, v in valves if t > since and v.get(f"{joint}.state") == "centred"), None)


class Graph:
    """The sim graph under the supervisor; nodes can be killed and restarted by name."""

    def __init__(self, log_dir: Path) -> None:
        self.config = default_config()
        self.sup = Supervisor(log_dir=log_dir)
        self.specs = {s.name: s for s in rig_graph("sim")}
        self.children: dict[str, Child] = {}
        for name in self.specs:
            self.start(name)

    def start(self, name: str) -> None:
        spec = self.specs[name]
        extra = {"profile.kind": "sine"} if spec.module == "span_command" else None
        self.children[name] = self.sup.start(spec, self.config, extra)

    def kill(self, name: str) -> None:
        child = self.children[name]
        os.killpg(child.proc.pid, signal.SIGKILL)
        child.proc.wait()

    def dead(self) -> list[str]:
        return [n for n, c in self.children.items() if c.proc.poll() is not None]

    def stop(self) -> None:
        self.sup.stop_all(5.0)


def trial(graph: Graph, listener: Listener, kind: str, joint: str) -> list[float | None]:
    """One kill; the kill-to-centre times [s] it gives (None: no centre within CENTRE_TIMEOUT)."""
    if not listener.spin(UP_TIMEOUT, listener.controlling):
        raise RuntimeError(f"the graph does not control (dead: {graph.dead()})")
    listener.spin(SETTLE)
    name = "potentiometer_publisher" if kind == "pot" else f"joint_pid_{joint}"
    graph.kill(name)
    if kind == "pot":
        def times() -> list[int | None]:
            last = max(listener.states)
            return [None if (c := centre_after(listener.commands[j], last)) is None else c - last
                    for j in ACTIVE_JOINTS]
    else:
        def times() -> list[int | None]:
            last = max(t for t, _ in listener.commands[joint])
            centred = driver_centred_after(listener.valves, joint, last)
            return [None if centred is None else centred - last]
    listener.spin(CENTRE_TIMEOUT, lambda: None not in times())
    listener.spin(0.05)  # late arrivals of the last messages before the kill
    result = [None if t is None else t * 1e-9 for t in times()]
    graph.start(name)
    return result


def summary(label: str, values: list[float | None]) -> str:
    got = sorted(v for v in values if v is not None)
    missed = sum(1 for v in values if v is None or v > BOUND)
    if not got:
        return f"{label:<22} n={len(values):<3} no centre seen"
    p95 = got[min(len(got) - 1, round(0.95 * (len(got) - 1)))]
    return (f"{label:<22} n={len(values):<3} median {statistics.median(got) * 1e3:6.1f} ms  p95 "
            f"{p95 * 1e3:6.1f} ms  max {got[-1] * 1e3:6.1f} ms  over {BOUND * 1e3:.0f} ms: {missed}")


def run_condition(condition: str, kinds: list[str], trials: int, busy: int, log_dir: Path) -> list[str]:
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)] \
        if condition == "loaded" else []
    graph = Graph(log_dir / condition)
    listener = Listener()
    lines = []
    try:
        for kind in kinds:
            values: list[float | None] = []
            for k in range(trials):
                values += trial(graph, listener, kind, ACTIVE_JOINTS[k % len(ACTIVE_JOINTS)])
            lines.append(summary(f"{condition} {kind} kill", values))
            print(lines[-1], flush=True)
            each = " ".join("-" if v is None else f"{v * 1e3:.0f}" for v in values)
            print(f"  each [ms]: {each}", flush=True)
    finally:
        listener.close()
        graph.stop()
        for hog in hogs:
            hog.kill()
            hog.wait()
    return lines


def main() -> None:
    """Run the bench (see the module doc)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--trials", type=int, default=10, help="kills per kind and condition")
    parser.add_argument("--busy", type=int, default=2, help="busy loops beside the graph when loaded")
    parser.add_argument("--conditions", default="quiet,loaded", help="comma-separated: quiet, loaded")
    parser.add_argument("--kinds", default="pot,pid", help="comma-separated: pot, pid")
    args = parser.parse_args()
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}, bound {BOUND * 1e3:.0f} ms", flush=True)
    dds.init()
    lines = []
    try:
        with tempfile.TemporaryDirectory(prefix="watchdog_bench_") as tmp:
            for condition in args.conditions.split(","):
                lines += run_condition(condition, args.kinds.split(","), args.trials, args.busy, Path(tmp))
    finally:
        rclpy.try_shutdown()
    print("\n".join(["", "kill-to-centre by header stamps:", *lines]))


if __name__ == "__main__":
    main()
