"""Graph latency bench: raw sample -> valve command through the sim graph, against the rclpy hop floor.

For each mode (``--modes``: ``separate``, a process per node as ``spanmorph bringup`` starts them;
``composed``, every node in one ``rig_container`` process on one executor, as ``bringup --composed``)
and each sensor rate (valve_driver ``sample_rate``) the whole sim graph (``rig_graph("sim")``, default
rig YAML) runs, with one listener in this process (raw subscriptions, depth 1000; decoded after the
run). Over ``--seconds`` of steady control it reports:

* e2e latency: ValveCommand publish stamp (the PID's node clock) minus the stamp of the raw sample
  it answers (valve_driver's node clock). The PID stamps its PidState with the feedback stamp,
  i.e. the raw stamp, and publishes it right after the command, so each PidState is paired with
  the command just before it (same volts, listener order). Both clocks are the system clock of
  this one machine. Split at the DDS source timestamp of the /joints/state message (its write
  by potentiometer_publisher): hop 1 + pot, hop 2 + PID. Also raw stamp -> the listener's
  receive time of the command (one hop more, and the listener's own lag).
* the floor: one-way latency of a publisher process -> a subscriber (this process, single
  threaded executor like the nodes) at the same rate, for RawSample, JointState (3 joints) and
  ValveCommand copied from the graph's own messages: receive time at callback entry minus the
  stamp taken just before publish. The chain has 2 hops, so the target is
  e2e <= 1.3 x (RawSample floor + JointState floor), for the median and for the p99; the
  percentiles of that sum are taken over every pair of one latency of each (independent hops).
* loop jitter: deviation of the valve_driver sample period (consecutive /rig/raw stamps) from
  1 / rate: standard deviation, p99 and largest of |deviation|.
* CPU: the children's user + system time (/proc/<pid>/stat) over the window / wall time, in % of
  one core, for the whole graph and per node (with CPU time per raw sample); the listener's own;
  and what other processes used meanwhile (busy time of /proc/stat minus those), since the
  machine is shared and that load moves every figure.
* drops: raw samples published (RawSample seq range) vs received by the listener vs /joints/state
  vs answered by both PIDs.

Last, the Python callbacks of the chain are timed in this process (the node classes with the
rig YAML, their callbacks called directly, nothing subscribed): valve_driver's plant step and
sample publishing, potentiometer_publisher's ``_on_raw``, joint_pid's ``_on_state``.

Discovery stays on loopback; ROS_DOMAIN_ID defaults to one of 60-99 from the pid (set your own).

    .venv/bin/python bench/graph.py [--seconds 10] [--rates 100,500] [--modes separate,composed]
                                    [--floor-seconds 4]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(60 + os.getpid() % 40))

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import PidState, RawSample, ValveCommand

from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.graph import NodeSpec, Supervisor, rig_graph, write_overlay
from spanmorph_ros.graph.description import CONTAINER, container_argv
from spanmorph_ros.graph.supervisor import executable
from spanmorph_ros.ros.convert import joint_state, ns_stamp, stamp_ns
from spanmorph_ros.ros.topics import JOINTS_STATE, PID_STATE, RIG_RAW, VALVE_COMMAND

TICK = os.sysconf("SC_CLK_TCK")
TARGET_FACTOR = 1.3
"""The e2e target: at most this many times the sum of the two hop floors."""
UP_TIMEOUT = 40.0
"""Seconds for the graph to start controlling (both PIDs publishing) [s]."""
WARMUP = 2.0
"""Seconds of control before the measurement window opens [s]."""
DRAIN = 0.5
"""Seconds the listener keeps spinning after the window, for the answers to its last samples [s]."""
FLOOR_WARMUP = 0.5
"""Seconds of each floor run that are not counted (discovery completing) [s]."""
CALLBACK_CALLS = 1000
"""Calls per timed callback."""
MATCH_LOOKAHEAD = 4
"""Commands after the previous match searched for the one a PidState belongs to."""
DEPTH = QoSProfile(depth=1000)
FLOOR_TYPES = {"RawSample": (RawSample, RIG_RAW), "JointState": (JointState, JOINTS_STATE),
               "ValveCommand": (ValveCommand, VALVE_COMMAND.format(joint=ACTIVE_JOINTS[0]))}
"""Floor message kinds: type, and the graph topic whose messages serve as templates."""


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def machine_busy_seconds() -> float:
    """CPU time the whole machine spent busy (all cores, steal included) since boot [s]."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(fields[:8]) - fields[3] - fields[4]) / TICK  # all but idle and iowait; guest is in user


def pct(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The ``q``-th percentile of ``values`` (NaN if empty)."""
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else float("nan")


def spin(executor: SingleThreadedExecutor, seconds: float, until: Callable[[], bool] | None = None) -> bool:
    """Spin for ``seconds`` or until ``until()`` is true; returns whether it became true."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
        if until is not None and until():
            return True
    return False


# --- the graph run ------------------------------------------------------------------------------


class Capture:
    """Raw subscriptions to the chain's topics.

    ``rx[topic]`` lists (receive ns, the publisher's DDS source timestamp ns, CDR bytes).
    """

    TYPES = {RIG_RAW: RawSample, JOINTS_STATE: JointState,
             **{VALVE_COMMAND.format(joint=j): ValveCommand for j in ACTIVE_JOINTS},
             **{PID_STATE.format(joint=j): PidState for j in ACTIVE_JOINTS}}

    def __init__(self, node: Node) -> None:
        self.rx: dict[str, list[tuple[int, int, bytes]]] = {t: [] for t in self.TYPES}
        self.step_cost_us: list[float] = []  # valve_driver's own plant step cost (its diagnostics)
        for topic, cls in self.TYPES.items():
            node.create_subscription(cls, topic, lambda raw, info, t=topic: self.rx[t].append(
                (time.time_ns(), info["source_timestamp"], raw)), DEPTH, raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 50)

    def _diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name.endswith("valve_driver: backend"):
                v = {kv.key: kv.value for kv in s.values}
                if v.get("step_cost_mean_us", "-") != "-":
                    self.step_cost_us.append(float(v["step_cost_mean_us"]))

    def decoded(self, topic: str) -> list[tuple[int, int, Any]]:
        """(receive ns, source timestamp ns, message) of ``topic`` in arrival order."""
        cls = self.TYPES[topic]
        return [(t, src, deserialize_message(b, cls)) for t, src, b in self.rx[topic]]


@dataclass
class GraphResult:
    """Figures of one graph run (times in ns unless named otherwise)."""

    rate: int
    window_s: float
    mode: str = "separate"
    e2e: list[int] = field(default_factory=list)  # command publish stamp - raw stamp
    e2e_rx: list[int] = field(default_factory=list)  # listener receive of the command - raw stamp
    to_state: list[int] = field(default_factory=list)  # /joints/state DDS write - raw stamp (hop 1 + pot)
    to_command: list[int] = field(default_factory=list)  # command stamp - /joints/state write (hop 2 + PID)
    e2e_joint: dict[str, list[int]] = field(default_factory=dict)
    periods: list[int] = field(default_factory=list)
    published: int = 0  # raw samples by seq range in the window
    received: int = 0
    states: int = 0
    answered: dict[str, int] = field(default_factory=dict)  # per joint
    answered_both: int = 0
    unmatched: int = 0  # PidStates without a command found
    achieved_hz: float = 0.0
    cpu: dict[str, float] = field(default_factory=dict)  # node -> CPU seconds in the window
    listener_cpu: float = 0.0
    machine_cpu: float = 0.0  # busy CPU seconds of the whole machine in the window
    step_cost_us: float = float("nan")
    templates: dict[str, bytes] = field(default_factory=dict)


def pair_commands(states: list[tuple[int, int, PidState]], commands: list[tuple[int, int, ValveCommand]]
                  ) -> list[tuple[int, int, int]]:
    """(raw stamp, command stamp, command receive ns) for each PidState whose command is found.

    Commands come in publish order; the one of a PidState is, of the MATCH_LOOKAHEAD commands after
    the previous match stamped no earlier than the feedback, the first with the same volts.
    """
    out = []
    j = 0
    for _rx, _src, s in states:
        raw = stamp_ns(s.header.stamp)
        while j < len(commands) and stamp_ns(commands[j][2].header.stamp) < raw:
            j += 1  # earlier commands answer earlier samples, or are the watchdog's
        for k in range(j, min(j + MATCH_LOOKAHEAD, len(commands))):
            c_rx, _src, c = commands[k]
            if c.volts == s.output:
                out.append((raw, stamp_ns(c.header.stamp), c_rx))
                j = k + 1
                break
    return out


def run_graph(rate: int, seconds: float, config: Path, log_dir: Path, mode: str = "separate") -> GraphResult:
    """Start the sim graph (``mode``: separate or composed) at sensor rate ``rate`` [Hz], measure
    ``seconds`` of control, stop it."""
    sup = Supervisor(log_dir=log_dir)
    node = rclpy.create_node(f"bench_graph_listener_{rate}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    cap = Capture(node)
    pid_topics = [PID_STATE.format(joint=j) for j in ACTIVE_JOINTS]
    try:
        if mode == "composed":
            options = container_argv({"config": config, "set": [f"valve_driver:sample_rate:={rate}"]})
            sup.start(NodeSpec(CONTAINER, CONTAINER), config, argv=[*executable(CONTAINER), *options])
        else:
            for spec in rig_graph("sim"):
                sup.start(spec, config, {"sample_rate": str(rate)} if spec.module == "valve_driver" else None)
        if not spin(executor, UP_TIMEOUT, lambda: all(cap.rx[t] for t in pid_topics) or bool(sup.dead())):
            raise RuntimeError(f"graph at {rate} Hz not controlling after {UP_TIMEOUT:.0f} s "
                               f"(logs in {log_dir})")
        spin(executor, WARMUP)
        if sup.dead():
            names = ", ".join(c.spec.name for c in sup.dead())
            raise RuntimeError(f"graph at {rate} Hz: {names} exited; logs in {log_dir}")
        pids = {c.spec.name: c.proc.pid for c in sup.children}
        cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
        own0 = cpu_seconds(os.getpid())
        busy0 = machine_busy_seconds()
        t0 = time.time_ns()
        spin(executor, seconds)
        t1 = time.time_ns()
        cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
        own1 = cpu_seconds(os.getpid())
        busy1 = machine_busy_seconds()
        spin(executor, DRAIN)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        sup.stop_all(5.0)
    res = GraphResult(rate, (t1 - t0) * 1e-9, mode)
    res.cpu = {n: cpu1[n] - cpu0[n] for n in pids}
    res.listener_cpu = own1 - own0
    res.machine_cpu = busy1 - busy0
    if cap.step_cost_us:
        res.step_cost_us = float(np.median(cap.step_cost_us))
    analyse(cap, res, t0, t1)
    return res


def analyse(cap: Capture, res: GraphResult, t0: int, t1: int) -> None:
    """Fill ``res`` from the captured messages of the window [t0, t1] (raw stamps, ns)."""
    inside = lambda stamp: t0 <= stamp <= t1
    raws = sorted((m.seq, stamp_ns(m.header.stamp)) for _t, _src, m in cap.decoded(RIG_RAW)
                  if inside(stamp_ns(m.header.stamp)))
    if len(raws) < 2:
        raise RuntimeError(f"{res.rate} Hz: only {len(raws)} raw samples in the window")
    raw_stamps = {s for _q, s in raws}
    res.received = len(raws)
    res.published = raws[-1][0] - raws[0][0] + 1
    res.periods = [b[1] - a[1] for a, b in zip(raws, raws[1:], strict=False) if b[0] == a[0] + 1]
    res.achieved_hz = (raws[-1][0] - raws[0][0]) / ((raws[-1][1] - raws[0][1]) * 1e-9)
    state_written = {stamp_ns(m.header.stamp): src for _t, src, m in cap.decoded(JOINTS_STATE)}
    res.states = len(state_written.keys() & raw_stamps)
    answered: list[set[int]] = []
    for j in ACTIVE_JOINTS:
        states = cap.decoded(PID_STATE.format(joint=j))
        pairs = [p for p in pair_commands(states, cap.decoded(VALVE_COMMAND.format(joint=j))) if inside(p[0])]
        n_states = sum(1 for _t, _src, s in states if inside(stamp_ns(s.header.stamp)))
        res.unmatched += n_states - len(pairs)
        res.e2e_joint[j] = [c - r for r, c, _rx in pairs]
        res.e2e += res.e2e_joint[j]
        res.to_state += [state_written[r] - r for r, _c, _rx in pairs if r in state_written]
        res.to_command += [c - state_written[r] for r, c, _rx in pairs if r in state_written]
        res.e2e_rx += [rx - r for r, _c, rx in pairs]
        answered.append({r for r, _c, _rx in pairs})
        res.answered[j] = len(answered[-1])
    res.answered_both = len(set.intersection(*answered))
    res.templates = {kind: cap.rx[topic][-1][2] for kind, (_cls, topic) in FLOOR_TYPES.items()}


# --- the hop floor ------------------------------------------------------------------------------


def floor_topic(kind: str) -> str:
    """Topic of the floor run of message kind ``kind``."""
    return f"/bench/floor/{kind.lower()}"


def floor_publisher(rate: float, seconds: float, templates: Path) -> int:
    """Helper process: publish each template kind in turn at ``rate`` Hz for ``seconds``, stamped now."""
    rclpy.init()
    node = rclpy.create_node("bench_graph_floor_publisher")
    blobs = json.loads(templates.read_text())
    try:
        for kind, (cls, _topic) in FLOOR_TYPES.items():
            msg = deserialize_message(bytes.fromhex(blobs[kind]), cls)
            pub = node.create_publisher(cls, floor_topic(kind), 10)
            deadline = time.monotonic() + 20.0
            while pub.get_subscription_count() == 0:
                if time.monotonic() > deadline:
                    print(f"floor publisher: no subscriber on {floor_topic(kind)}", file=sys.stderr)
                    return 1
                time.sleep(0.01)
            start = time.monotonic()
            for k in range(int(rate * seconds)):
                delay = start + k / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                msg.header.stamp = ns_stamp(time.time_ns())
                pub.publish(msg)
            pub.wait_for_all_acked(Duration(seconds=5))
            node.destroy_publisher(pub)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


@dataclass
class FloorResult:
    """One-way latencies [ns] per message kind, and the subscriber's CPU per message [s]."""

    latency: dict[str, list[int]]
    cpu_per_message: float
    machine_share: float  # busy CPU of the whole machine over the run / its wall time [cores]


def run_floor(rate: int, seconds: float, templates: dict[str, bytes], tmp: Path) -> FloorResult:
    """One-way latency per message kind, publisher process -> this process, at ``rate`` Hz.

    The CPU per message is this process's CPU time from the first message to the end of the run
    over the messages after the first (idle waits between the kinds included).
    """
    blob_file = tmp / f"templates_{rate}.json"
    blob_file.write_text(json.dumps({k: v.hex() for k, v in templates.items()}))
    node = rclpy.create_node(f"bench_graph_floor_{rate}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    lat: dict[str, list[int]] = {k: [] for k in FLOOR_TYPES}
    cpu_first: list[float] = []

    def received(kind: str, msg: Any) -> None:
        lat[kind].append(time.time_ns() - stamp_ns(msg.header.stamp))
        if not cpu_first:
            cpu_first.append(cpu_seconds(os.getpid()))

    for kind, (cls, _topic) in FLOOR_TYPES.items():
        node.create_subscription(cls, floor_topic(kind), lambda m, k=kind: received(k, m), 10)
    busy0, wall0 = machine_busy_seconds(), time.monotonic()
    proc = subprocess.Popen([sys.executable, __file__, "--floor-publisher", "--rates", str(rate),
                             "--floor-seconds", str(seconds), "--templates", str(blob_file)])
    try:
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.02)
        spin(executor, 0.3)
        cpu = cpu_seconds(os.getpid()) - cpu_first[0] if cpu_first else math.nan
        share = (machine_busy_seconds() - busy0) / (time.monotonic() - wall0)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        executor.remove_node(node)
        node.destroy_node()
    if proc.returncode:
        raise RuntimeError(f"floor publisher at {rate} Hz exited with {proc.returncode}")
    skip = int(FLOOR_WARMUP * rate)
    count = sum(len(v) for v in lat.values())
    return FloorResult({k: v[skip:] for k, v in lat.items()}, cpu / max(count - 1, 1), share)


# --- callback costs -----------------------------------------------------------------------------


def node_args(name: str, config: Path, overlay: dict[str, str], tmp: Path) -> list[str]:
    """Node-local ``--ros-args`` for node ``name`` with ``config`` and an overlay of ``overlay``."""
    over = write_overlay(tmp / f"cb_{name}.yaml", name, overlay)
    return ["--ros-args", "-r", f"__node:={name}", "--params-file", str(config), "--params-file", str(over)]


def timed(calls: int, prepare: Callable[[int], None], call: Callable[[int], None]) -> list[int]:
    """Duration [ns] of each of ``calls`` calls of ``call(k)``, each after an untimed ``prepare(k)``."""
    out = []
    for k in range(calls):
        prepare(k)
        start = time.perf_counter_ns()
        call(k)
        out.append(time.perf_counter_ns() - start)
    return out


def callback_costs(rate: int, config: Path, templates: dict[str, bytes], tmp: Path) -> dict[str, list[int]]:
    """Duration [ns] of the chain's per-sample Python work at sensor rate ``rate``, in this process.

    Calls the nodes' callbacks directly (private methods: the nodes expose no timing hook).
    """
    from spanmorph_ros.nodes.joint_pid import JointPid
    from spanmorph_ros.nodes.potentiometer_publisher import PotentiometerPublisher
    from spanmorph_ros.nodes.valve_driver import ValveDriver

    period = round(1e9 / rate)
    base = time.time_ns()
    raw = deserialize_message(templates["RawSample"], RawSample)
    state = deserialize_message(templates["JointState"], JointState)
    target = joint_state(list(state.name), [p + 0.01 for p in state.position])
    driver = ValveDriver(cli_args=node_args("valve_driver", config, {"sample_rate": str(rate)}, tmp))
    pot = PotentiometerPublisher(cli_args=node_args("potentiometer_publisher", config, {}, tmp))
    pid = JointPid(cli_args=node_args("joint_pid_shoulder", config, {"joint": ACTIVE_JOINTS[0]}, tmp))
    stamp = lambda msg, k: setattr(msg.header, "stamp", ns_stamp(base + k * period))
    none = lambda k: None
    try:
        costs = {
            "valve_driver plant step": timed(CALLBACK_CALLS, none, lambda k: driver.backend.tick()),
            "valve_driver publish (raw + 4 pressures)": timed(
                CALLBACK_CALLS, lambda k: driver.backend.tick(), lambda k: driver._publish_samples()),
            "potentiometer_publisher _on_raw": timed(CALLBACK_CALLS, lambda k: stamp(raw, k),
                                                      lambda k: pot._on_raw(raw)),
            "joint_pid _on_state": timed(CALLBACK_CALLS, lambda k: (stamp(state, k), pid._on_target(target)),
                                         lambda k: pid._on_state(state)),
        }
    finally:
        for n in (driver, pot, pid):
            n.destroy_node()
    return costs


# --- report -------------------------------------------------------------------------------------


def ms(ns: Sequence[float] | np.ndarray, q: float) -> float:
    """Percentile ``q`` of ``ns`` [ns] in ms."""
    return pct(ns, q) * 1e-6


def two_hop_floor(first: list[int], second: list[int]) -> np.ndarray:
    """Latency [ns] of two independent hops in a row: every sum of one of ``first`` and one of ``second``.

    Its percentiles are those of the 2-hop floor (a sum of the two p99s would overstate its p99).
    """
    a, b = np.asarray(first, dtype=float)[:2000], np.asarray(second, dtype=float)[:2000]
    return (a[:, None] + b[None, :]).ravel()


def report(results: list[GraphResult], floors: dict[int, FloorResult],
           costs: dict[int, dict[str, list[int]]], load: tuple[float, float, float]) -> None:
    """Print the figures as a markdown table (one column per rate), then the per-node breakdown."""
    cols = [f"{r.mode} {r.rate} Hz" for r in results]
    rows: list[tuple[str, list[str]]] = []
    add = lambda name, f: rows.append((name, [f(r) for r in results]))
    mp = lambda v: f"{ms(v, 50):.2f} / {ms(v, 99):.2f}"
    fl = lambda r, kind: floors[r.rate].latency[kind]
    target = lambda r, q: TARGET_FACTOR * ms(two_hop_floor(fl(r, "RawSample"), fl(r, "JointState")), q)
    add("sample rate achieved [Hz]", lambda r: f"{r.achieved_hz:.1f}")
    add("**e2e** raw stamp -> command publish, median / p99 [ms]", lambda r: f"**{mp(r.e2e)}**")
    for j in ACTIVE_JOINTS:
        add(f"  e2e {j} only [ms]", lambda r, j=j: mp(r.e2e_joint[j]))
    add("  of which raw stamp -> /joints/state written (hop 1 + pot) [ms]", lambda r: mp(r.to_state))
    add("  of which /joints/state written -> command stamp (hop 2 + PID) [ms]", lambda r: mp(r.to_command))
    add("e2e raw stamp -> command received (listener) [ms]", lambda r: mp(r.e2e_rx))
    for kind in FLOOR_TYPES:
        add(f"floor, 1 hop {kind} [ms]", lambda r, k=kind: mp(fl(r, k)))
    add(f"target {TARGET_FACTOR} x (RawSample + JointState floor), percentiles of the sum [ms]",
        lambda r: f"{target(r, 50):.2f} / {target(r, 99):.2f}")
    add("e2e / target, median / p99", lambda r: f"{ms(r.e2e, 50) / target(r, 50):.2f} / "
        f"{ms(r.e2e, 99) / target(r, 99):.2f}")
    add("e2e / (sum of the 2 floors), median",
        lambda r: f"{ms(r.e2e, 50) * TARGET_FACTOR / target(r, 50):.2f}")
    add("period jitter: std / p99 abs dev / max abs dev [ms]", lambda r: (
        f"{np.std(r.periods) * 1e-6:.3f} / "
        f"{pct(np.abs(np.asarray(r.periods) - 1e9 / r.rate), 99) * 1e-6:.3f} / "
        f"{np.max(np.abs(np.asarray(r.periods) - 1e9 / r.rate)) * 1e-6:.3f}"))
    add("graph CPU [% of one core] (7 nodes)", lambda r: f"{100 * sum(r.cpu.values()) / r.window_s:.0f}")
    add("listener CPU (this process) [% of one core]", lambda r: f"{100 * r.listener_cpu / r.window_s:.0f}")
    add("other processes on the machine meanwhile [% of one core]", lambda r: (
        f"{100 * (r.machine_cpu - sum(r.cpu.values()) - r.listener_cpu) / r.window_s:.0f}"))
    add("floor subscriber CPU per message received [us]",
        lambda r: f"{floors[r.rate].cpu_per_message * 1e6:.0f}")
    add("whole machine busy during the floor run, its own 2 processes included [% of one core]",
        lambda r: f"{100 * floors[r.rate].machine_share:.0f}")
    add("raw published (seq) / received / joint states / answered by both PIDs",
        lambda r: f"{r.published} / {r.received} / {r.states} / {r.answered_both}")
    add("dropped (published - answered by both)", lambda r: f"{r.published - r.answered_both} "
        f"({100 * (r.published - r.answered_both) / r.published:.2f} %)")
    add("answered by the shoulder / elbow PID",
        lambda r: " / ".join(str(r.answered[j]) for j in ACTIVE_JOINTS))
    add("PidStates without their command in the listener", lambda r: str(r.unmatched))
    add("valve_driver plant step (own diagnostics) [us]", lambda r: f"{r.step_cost_us:.0f}")
    for name in next(iter(costs.values())):
        add(f"callback {name}, median / p99 [us]", lambda r, n=name: (
            f"{pct(costs[r.rate][n], 50) / 1e3:.0f} / {pct(costs[r.rate][n], 99) / 1e3:.0f}"))
    print()
    print(f"| figure | {' | '.join(cols)} |")
    print(f"|---|{'---|' * len(cols)}")
    for name, vals in rows:
        print(f"| {name} | {' | '.join(vals)} |")
    print()
    print(f"load average before the run: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)")
    for r in results:
        per_sample = {n: 1e6 * c / (r.published or 1) for n, c in r.cpu.items()}
        print(f"{r.mode} {r.rate} Hz, CPU per process [% of one core] (CPU per raw sample [us]): "
              + ", ".join(f"{n} {100 * c / r.window_s:.0f} ({per_sample[n]:.0f})" for n, c in r.cpu.items()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window per rate [s]")
    parser.add_argument("--rates", default="100,500", help="sensor rates, comma separated [Hz]")
    parser.add_argument("--modes", default="separate,composed", help="graph modes, comma separated: "
                        "separate (a process per node), composed (one rig_container process)")
    parser.add_argument("--floor-seconds", type=float, default=4.0, help="floor run per message kind [s]")
    parser.add_argument("--config", type=Path, default=None, help="rig params YAML (default: the 6 bar rig)")
    parser.add_argument("--floor-publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--templates", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    rates = [int(r) for r in args.rates.split(",")]
    if args.floor_publisher:
        return floor_publisher(rates[0], args.floor_seconds, args.templates)
    config = (args.config or default_config()).resolve()
    load = os.getloadavg()
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, config {config}", flush=True)
    rclpy.init()
    results, floors, costs = [], {}, {}
    try:
        with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp_name:
            tmp = Path(tmp_name)
            for rate in rates:
                for mode in args.modes.split(","):
                    t = time.monotonic()
                    results.append(run_graph(rate, args.seconds, config, tmp / f"logs_{mode}_{rate}", mode))
                    print(f"{mode} graph at {rate} Hz measured ({time.monotonic() - t:.0f} s)", flush=True)
            for rate, r in {r.rate: r for r in results}.items():
                t = time.monotonic()
                floors[rate] = run_floor(rate, args.floor_seconds, r.templates, tmp)
                print(f"floor at {rate} Hz measured ({time.monotonic() - t:.0f} s)", flush=True)
                costs[rate] = callback_costs(rate, config, r.templates, tmp)
    finally:
        rclpy.try_shutdown()
    report(results, floors, costs, load)
    return 0


if __name__ == "__main__":
    sys.exit(main())
