"""The graph split across two hosts: two network namespaces joined by a veth pair.

The test creates the namespaces ``board`` and ``control`` (named with its pid) and the veth link
between them (10.213.<n>.1/24 and .2/24), and removes them whatever happens. In ``board``,
``spanmorph bringup --sim --only valve_driver --only potentiometer_publisher`` (the rig's computer);
in ``control``, ``spanmorph bringup --sim --skip valve_driver --skip potentiometer_publisher``
(controllers and tools), both in real time. Discovery is widened only inside the namespaces:
``--discovery-range SUBNET`` (multicast on the link: the test routes 224.0.0.0/4 to it), and
``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``, so that no sample takes Fast DDS' shared memory (the
namespaces share /dev/shm, two hosts would not): every message crosses the link. Outside the
namespaces nothing changes; the test's own processes stay on LOCALHOST.

It shows, by message stamps (system clock: both namespaces are on one kernel):

* a span setpoint sent in ``control`` (``spanmorph setpoint``) is tracked: /wing/measured, computed
  in ``control`` from the joint states of ``board``, settles within SPAN_TOL of it;
* with the link down, valve_driver centres both valves within its watchdog bound: its valves
  status (``<joint>.state`` centred) is stamped at most ``command_timeout`` + CENTRE_SLACK after
  the link went down (the figure is printed);
* with the link up again the graph recovers without a restart: both valves active again, and a
  new setpoint is tracked.

Skipped, with the reason, where namespaces cannot be created (not root, no iproute2, no veth).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from harness import stop

COMMAND_TIMEOUT = 0.1  # [s] valve_driver command_timeout in the rig YAML
CENTRE_SLACK = 0.1  # [s] beyond it: one watchdog period (10 ms) and the timer's lag on a loaded 2-core host
SPAN_TOL = 1.0  # [% of span] as test_closed_loop
SETTLE = 15.0  # [s] of wall time for a setpoint to be tracked (a 20 % step takes ~3 s)
SETTLED = 1.0  # [s] of stamps inside SPAN_TOL that count as tracked
UP = 60.0  # [s] for both halves of the graph to start and connect
BOARD = ["valve_driver", "potentiometer_publisher"]

WATCH = """
import json, sys, time
import rclpy
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from spanmorph_msgs.msg import WingTarget
from spanmorph_ros.ros import dds

dds.init(args=[])
node = Node("two_host_watch_" + sys.argv[1])
def say(**kw):
    print(json.dumps(kw), flush=True)
def stamp(h):
    return h.stamp.sec + h.stamp.nanosec * 1e-9
def diagnostics(msg):
    for s in msg.status:
        if s.name == "valve_driver: valves":
            values = {kv.key: kv.value for kv in s.values}
            states = [values.get(j + ".state") for j in ("shoulder", "elbow")]
            say(kind="valves", t=stamp(msg.header), states=states)
def measured(msg):
    say(kind="span", t=stamp(msg.header), span=msg.span_pct)
if sys.argv[1] == "board":
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics, 100)
else:
    node.create_subscription(WingTarget, "/wing/measured", measured, 100)
say(kind="up", t=time.time())
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""
"""Prints, as JSON lines: in ``board`` valve_driver's valve states, in ``control`` the measured span."""


@dataclass
class Host:
    """One network namespace, its address and the environment of the processes in it."""

    ns: str
    address: str
    env: dict[str, str]
    lines: list[dict[str, Any]] = field(default_factory=list)
    """What its WATCH process printed, in order."""

    def command(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *argv]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10.0)


@pytest.fixture()
def hosts() -> Iterator[tuple[Host, Host]]:
    """The namespaces and their link, removed at the end."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("two hosts: creating network namespaces needs root and iproute2 (ip)")
    tag = os.getpid() % 100000
    names = (f"smboard{tag}", f"smcontrol{tag}")
    veth = (f"smb{tag}", f"smc{tag}")
    subnet = f"10.213.{tag % 250}"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
           "ROS_DOMAIN_ID": str(100 + tag % 100)}
    board, control = (Host(n, f"{subnet}.{i + 1}", dict(env)) for i, n in enumerate(names))
    try:
        for n in names:
            _ip("netns", "add", n)
        _ip("link", "add", veth[0], "type", "veth", "peer", "name", veth[1])
        for host, dev in ((board, veth[0]), (control, veth[1])):
            _ip("link", "set", dev, "netns", host.ns)
            _ip("-n", host.ns, "addr", "add", f"{host.address}/24", "dev", dev)
            _ip("-n", host.ns, "link", "set", dev, "up")
            _ip("-n", host.ns, "link", "set", "lo", "up")
            _ip("-n", host.ns, "route", "add", "224.0.0.0/4", "dev", dev)  # DDS discovery's multicast
    except subprocess.CalledProcessError as exc:
        for n in names:
            subprocess.run(["ip", "netns", "del", n], capture_output=True)
        why = f"{' '.join(exc.cmd)}: {exc.stderr.strip()}"
        pytest.skip(f"two hosts: cannot create the namespaces here: {why}")
    try:
        yield board, control
    finally:
        for n in names:  # the veth pair goes with them
            subprocess.run(["ip", "netns", "del", n], capture_output=True)


@pytest.fixture()
def split_graph(hosts: tuple[Host, Host], tmp_path: Path
                ) -> Iterator[tuple[Host, Host, Callable[[str], None]]]:
    """Both halves of the graph and a WATCH process in each; every process group stopped at the end.

    Yields the hosts and ``link(state)``, which sets the board's end of the link ``up`` or ``down``
    (``ip -batch``, so the change follows the call within about a millisecond).
    """
    board, control = hosts
    procs: list[subprocess.Popen] = []

    def start(host: Host, argv: list[str], log: Path | None, watch: bool = False) -> subprocess.Popen:
        proc = subprocess.Popen(host.command(argv), env=host.env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE if watch else log.open("wb"),
                                stderr=subprocess.STDOUT if not watch else None, start_new_session=True,
                                text=watch or None)
        procs.append(proc)
        if watch:
            threading.Thread(target=lambda: host.lines.extend(json.loads(line) for line in proc.stdout),
                             daemon=True).start()
        return proc

    bringup = [sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--sim", "--discovery-range", "SUBNET"]
    halves = [(board, "board", [f"--only={n}" for n in BOARD]),
              (control, "control", [f"--skip={n}" for n in BOARD])]
    try:
        for host, side, which in halves:
            start(host, [*bringup, *which, "--log-dir", str(tmp_path / host.ns)], tmp_path / f"{host.ns}.out")
            start(host, [sys.executable, "-c", WATCH, side], None, watch=True)
        dev = next(iter(_devices(board)))
        # one `ip -batch` process, started now: setting the link is a line on its stdin, not a fork/exec,
        # so the time taken just before it is within ~1 ms of the link's change
        switch = subprocess.Popen(["ip", "-n", board.ns, "-batch", "-"], stdin=subprocess.PIPE, text=True,
                                  start_new_session=True)
        procs.append(switch)  # its group is stopped as the others are

        def link(state: str) -> None:
            assert switch.stdin is not None
            switch.stdin.write(f"link set dev {dev} {state}\n")
            switch.stdin.flush()

        yield board, control, link
    finally:
        for proc in procs:
            stop(proc, group=True)


def _devices(host: Host) -> list[str]:
    out = subprocess.run(["ip", "-n", host.ns, "-o", "link", "show", "type", "veth"], capture_output=True,
                         text=True, check=True).stdout
    return [line.split(":")[1].strip().split("@")[0] for line in out.splitlines()]


def _wait(what: str, done: Callable[[], bool], timeout: float, logs: Path) -> None:
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            tails = {p.name: p.read_text()[-1500:] for p in logs.glob("*.out")}
            pytest.fail(f"{what}: not within {timeout:g} s; bringup output: {tails}")
        time.sleep(0.05)


def _tracked(control: Host, target: float, after: float) -> bool:
    """The spans stamped after ``after`` [s] end in a run of SETTLED s inside SPAN_TOL of ``target``."""
    spans = [(line["t"], line["span"]) for line in list(control.lines)
             if line["kind"] == "span" and line["t"] > after]
    if not spans or abs(spans[-1][1] - target) > SPAN_TOL:
        return False
    start = spans[-1][0]
    for t, span in reversed(spans):
        if abs(span - target) > SPAN_TOL:
            break
        start = t
    return spans[-1][0] - start >= SETTLED


def _valves(board: Host, after: float, state: str) -> float | None:
    """Stamp [s] of the first valves status after ``after`` with both valves in ``state``."""
    return next((line["t"] for line in list(board.lines) if line["kind"] == "valves" and line["t"] > after
                 and line["states"] == [state, state]), None)


def _setpoint(control: Host, span: float) -> None:
    argv = [sys.executable, "-m", "spanmorph_ros.cli", "setpoint", f"{span:g}", "--timeout", "20"]
    done = subprocess.run(control.command(argv), env=control.env, capture_output=True, text=True,
                          timeout=60.0, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_graph_split_across_two_hosts_tracks_fails_safe_on_link_loss_and_recovers(split_graph, tmp_path):
    board, control, link = split_graph
    _wait("valves active across the link", lambda: _valves(board, 0.0, "active") is not None, UP, tmp_path)
    t0 = time.time()
    _setpoint(control, 56.0)  # inside the spans the calibrated twin can hold (40-59 %, docs/plant.md)
    _wait("56 % tracked across the link", lambda: _tracked(control, 56.0, t0), SETTLE, tmp_path)

    down = time.time()
    link("down")
    _wait("both valves centred", lambda: _valves(board, down, "centred") is not None, 5.0, tmp_path)
    centred = _valves(board, down, "centred")
    assert centred is not None
    print(f"link down -> both valves centred: {centred - down:.3f} s")
    assert centred - down <= COMMAND_TIMEOUT + CENTRE_SLACK
    time.sleep(1.0)  # down for a while: the graph must come back by itself, not by a restart

    up = time.time()
    link("up")
    _wait("valves active again", lambda: _valves(board, up, "active") is not None, 20.0, tmp_path)
    print(f"link up -> both valves active: {_valves(board, up, 'active') - up:.3f} s")
    t1 = time.time()
    _setpoint(control, 45.0)
    _wait("45 % tracked after the link came back", lambda: _tracked(control, 45.0, t1), SETTLE, tmp_path)
