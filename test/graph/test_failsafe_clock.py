"""Safety never depends on a clock that can stop: every safety path on ``use_sim_time`` without /clock.

Issue 12, failure 1: with ``use_sim_time`` and no /clock the node clock stays at 0, and the valve
command timeout, the PID watchdog and the diagnostics stopped. Here each node runs on sim time with
nobody publishing /clock; a stale input must still centre the valve (5 V) within the stated bound,
the 200 ms of issue 12 (timeout 100 ms + one check period + delivery), and diagnostics must keep
coming at their steady 1 Hz. The nodes' own stamps are sim time (0 here), so the times are the
tester's steady receive and send times, or the emulated board's receive times of the frames. Each
deadline is judged net of the time the machine kept the nodes' processes waiting for a CPU
(:class:`harness.HeldUp`).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import harness
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import RawSample, ValveCommand

from spanmorph_ros.core.dac import Dac, load_dac_params
from spanmorph_ros.core.plant.rig import Rig, load_plant_params
from spanmorph_ros.core.protocol import SetValves
from spanmorph_ros.mcu.emulator import Emulator
from spanmorph_ros.nodes.joint_pid import JointPid
from spanmorph_ros.nodes.potentiometer_publisher import PotentiometerPublisher
from spanmorph_ros.ros.convert import joint_state
from spanmorph_ros.ros.diagnostics import ERROR

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "rig_6bar_20_10.yaml"
DAC = Dac(load_dac_params(CONFIG))  # the driver's DAC: the rig-wide dac section
BOUND = 0.2  # [s] stale input -> centred, issue 12 (timeout 0.1 s + one check period + delivery)
CENTRE = (128, 128)


class Probe(harness.Probe):
    """A node on the wall clock (a harness :class:`~harness.Probe`: diagnostics with steady receive times)
    that records valve commands with steady receive times and counts /clock messages."""

    def __init__(self, *nodes: Node) -> None:
        super().__init__("failsafe_probe", *nodes, spin_timeout=0.002)
        self.commands = self.record(ValveCommand, "/valve/shoulder/command")
        self.clock_seen = 0
        self.subscribe(Clock, "/clock", self._on_clock, 10)

    def _on_clock(self, msg: Clock) -> None:
        self.clock_seen += 1

    def keeps_reporting(self, name: str, since: float) -> None:
        """Status ``name`` comes at least twice more, a second or more apart (the steady 1 Hz timer)."""
        self.wait_reported(name, since + 1.5, timeout=5.0)
        times = [s.rx for s in self.reported(name, since)]
        assert times[-1] - times[0] >= 1.0


def sim_time() -> Parameter:
    return Parameter("use_sim_time", value=True)


CLOCK_CASES = ("no /clock", "/clock stops", "use_sim_time set at run time")


@pytest.mark.parametrize("case", CLOCK_CASES)
def test_joint_pid_on_sim_time_centres_on_stale_feedback_and_keeps_reporting(ros, case):
    params = [Parameter("joint", value="shoulder"), Parameter("watchdog_rate", value=100.0)]
    node = JointPid(parameter_overrides=params + ([] if case.endswith("run time") else [sim_time()]),
                    cli_args=["--ros-args", "-r", "__node:=joint_pid_shoulder"])
    probe = Probe(node)
    target = probe.publisher(JointState, "/joints/target", 10)
    state = probe.publisher(JointState, "/joints/state", 10)
    clock = probe.publisher(Clock, "/clock", 10)
    sent: list[float] = []

    def feed() -> None:
        stamp = probe.node.get_clock().now().to_msg()  # the PID's dt comes from the stamps
        if case == "/clock stops":
            clock.publish(Clock(clock=stamp))
        target.publish(joint_state(["shoulder", "elbow"], [1.2, 1.0], stamp=stamp))
        state.publish(joint_state(["shoulder", "elbow", "wrist"], [0.3, 1.0, 1.0], stamp=stamp))
        sent.append(time.monotonic())
    try:
        probe.spin_until(lambda: any(c.volts != 5.0 for _, c in probe.commands[-3:]), 5.0, feed)
        if case.endswith("run time"):
            assert node.set_parameters([sim_time()])[0].successful
            n = len(probe.commands)  # control goes on with the node clock at 0
            probe.spin_until(lambda: len(probe.commands) >= n + 10, 5.0, feed)
            assert node.get_clock().now().nanoseconds == 0
        last = sent[-1]  # feeding (and /clock) stops
        held = harness.HeldUp()
        probe.spin_until(lambda: probe.commands[-1][0] > last and probe.commands[-1][1].volts == 5.0, 5.0)
        t, centre = next((t, c) for t, c in probe.commands if t > last and c.volts == 5.0)
        assert centre.dac_counts == 128 and t - last - held() <= BOUND
        frozen = node.get_clock().now().nanoseconds
        assert (frozen == 0) == (case != "/clock stops")
        message = probe.wait_reported("joint_pid_shoulder: control", last, ERROR, timeout=5.0).message
        # feedback and target stop together: the first ERROR names the one that went stale first
        assert re.search(r"valve centred: /joints/(state|target) stale for", message), message
        probe.keeps_reporting("joint_pid_shoulder: control", last)
        assert node.get_clock().now().nanoseconds == frozen  # sim time stood still throughout
    finally:
        probe.close()
        node.destroy_node()


def test_potentiometer_publisher_on_sim_time_without_clock_reports_stale_samples(ros):
    node = PotentiometerPublisher(parameter_overrides=[sim_time()])
    probe = Probe(node)
    raw = probe.publisher(RawSample, "/rig/raw", 10)
    sent: list[float] = []
    name = "potentiometer_publisher: potentiometers"

    def feed() -> None:
        raw.publish(RawSample(joints=["shoulder", "elbow"], pot_counts=[300, 600]))
        sent.append(time.monotonic())
    try:
        probe.spin_until(lambda: bool(probe.reported(name, level=0)), 5.0, feed)
        last = sent[-1]
        held = harness.HeldUp()
        error = probe.wait_reported(name, last, ERROR, timeout=5.0)
        assert error.message.startswith("no /rig/raw sample for")
        assert error.rx - last - held() <= BOUND  # 0.1 s + a 20 Hz check
        probe.keeps_reporting(name, last)
    finally:
        probe.close()
        node.destroy_node()


def driver(*params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args", "--params-file",
            str(CONFIG)]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop(proc: subprocess.Popen) -> int | None:
    """SIGCONT (a stopped group cannot act on SIGINT), then :func:`harness.stop` of the process group:
    SIGINT, SIGKILL after 10 s; the exit code, None if it had to be killed."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGCONT)
    return harness.stop(proc, group=True, grace=10.0)


@pytest.fixture()
def sim_driver(ros):
    proc = driver("use_sim_time:=true")
    probe = Probe()
    try:
        yield probe, proc
    finally:
        probe.close()
        code = stop(proc)
    assert code == 0, proc.stdout.read().decode()


def test_valve_driver_on_sim_time_without_clock_centres_stale_commands_and_keeps_reporting(sim_driver):
    probe, proc = sim_driver
    pub = probe.publisher(ValveCommand, "/valve/shoulder/command", 10)
    sent: list[float] = []
    name = "valve_driver: valves"

    def feed() -> None:
        pub.publish(ValveCommand(valve="shoulder", volts=6.5, dac_counts=DAC.code(6.5)))
        sent.append(time.monotonic())
    active = lambda s: s.values.get("shoulder.state") == "active"
    probe.spin_until(lambda: bool(probe.reported(name, where=active)), 15.0, feed)
    last = sent[-1]
    held = harness.HeldUp(proc.pid)
    centred = probe.wait_reported(name, last, where=lambda s: s.values["shoulder.state"] == "centred",
                                  timeout=5.0)
    assert centred.level == ERROR and centred.values["shoulder.command_v"] == "5.0000"
    assert centred.rx - last - held() <= BOUND
    assert "shoulder: centred, no valid command for" in centred.message
    probe.keeps_reporting(name, last)
    assert probe.clock_seen == 0


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL], ids=["SIGSTOP", "SIGKILL"])
def test_serial_rig_on_sim_time_a_stopped_pid_leaves_the_valve_open_no_longer_than_the_bound(ros, tmp_path,
                                                                                            sig):
    """The issue's reproduction: a SIGSTOPped (or killed) PID after a 7 V command, the driver on sim time."""
    emulator = Emulator(Rig(load_plant_params(CONFIG), seed=4), link=tmp_path / "board")
    emulator.start()
    procs = []
    probe = None
    try:
        procs.append(driver("use_sim_time:=true", "backend:=serial", f"serial.port:={tmp_path / 'board'}"))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "spanmorph_ros.nodes.joint_pid", "--ros-args", "-r",
             "__node:=joint_pid_shoulder", "--params-file", str(CONFIG), "-p", "joint:=shoulder",
             "-p", "use_sim_time:=true"], cwd=REPO, start_new_session=True))
        probe = Probe()
        target = probe.publisher(JointState, "/joints/target", 10)
        state = probe.publisher(JointState, "/joints/state", 10)

        def feed() -> None:  # far below the target: the PID saturates at u_max = 7 V
            stamp = probe.node.get_clock().now().to_msg()
            target.publish(joint_state(["shoulder", "elbow"], [1.5, 1.0], stamp=stamp))
            state.publish(joint_state(["shoulder", "elbow", "wrist"], [0.2, 1.0, 1.0], stamp=stamp))
        probe.spin_until(lambda: emulator.state().counts == (255, 128), 20.0, feed)
        trips = emulator.state().watchdog_trips  # a host held up by load before this may have tripped it
        os.killpg(procs[1].pid, sig)  # the PID hangs (or dies) with the valve open
        stopped = time.monotonic()
        held = harness.HeldUp(procs[0].pid)

        def set_valves() -> list[tuple[float, tuple[int, ...]]]:
            """(receive time [s], counts) of the SET_VALVES frames the board took, a snapshot."""
            return [(t, tuple(m.counts)) for t, _, m in list(emulator.rx_log) if isinstance(m, SetValves)]

        def centre_frame() -> bool:  # the driver's centre frame after the last open one
            frames = set_valves()
            opened = [t for t, counts in frames if counts != CENTRE]
            return bool(opened) and any(t > max(opened) and counts == CENTRE for t, counts in frames)
        probe.spin_until(centre_frame, timeout=5.0, what="the driver's centre frame")
        frames = set_valves()
        open_until = max(t for t, counts in frames if counts != CENTRE)  # the last 7 V frame the board got
        centred_at = next(t for t, counts in frames if t > open_until and counts == CENTRE)
        assert open_until < stopped + 0.05 + held()  # nothing but the PID's commands kept the valve open
        assert centred_at - open_until - held() <= BOUND
        # the driver centred it; the board had to only if the driver could not run for its timeout
        board = emulator.state()
        assert board.watchdog_trips == trips or held() > board.watchdog_ms * 1e-3, (board, held())
    finally:
        if probe is not None:
            probe.close()
        codes = [stop(p) for p in procs]
        emulator.stop()
    expected = [0, -signal.SIGKILL if sig == signal.SIGKILL else 0]  # driver, PID
    assert codes == expected, procs[0].stdout.read().decode(errors="replace")[-4000:]  # the driver's log
