"""joint_pid in the graph: control law, retuning, watchdog, refused and clamped inputs, shutdown.

Most tests run the node in this process with a tester node on one SingleThreadedExecutor; one runs
it as a real process with a params file, as bringup does. Discovery is awaited by matched counts.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from collections.abc import Callable

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from harness import spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import PidState, RawSample, ValveCommand

from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.nodes.joint_pid import STATUS, JointPid
from spanmorph_ros.ros.convert import joint_state, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN

NAME = "joint_pid_shoulder"
TARGET, MEASURED = 0.5, 0.3  # [rad], error 0.2 rad


class Rig:
    """A tester node around one joint_pid: feeds /joints/{target,state}, records its outputs."""

    def __init__(self, node: Node | None, joint: str = "shoulder") -> None:
        self.joint = joint
        self.name = f"joint_pid_{joint}"
        self.tester = Node("pid_tester")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.tester)
        if node is not None:
            self.executor.add_node(node)
        self.target_pub = self.tester.create_publisher(JointState, "/joints/target", 10)
        self.state_pub = self.tester.create_publisher(JointState, "/joints/state", 10)
        self.commands: list[ValveCommand] = []
        self.states: list[PidState] = []
        self.diags: list[tuple[int, str, int]] = []  # (level, message, stamp ns) of our status
        self.sent_stamps: list[int] = []  # stamps [ns] of the /joints/state messages sent
        self.target_stamps: list[int] = []  # and of the /joints/target messages
        subs = [
            self.tester.create_subscription(ValveCommand, f"/valve/{joint}/command", self.commands.append,
                                            50),
            self.tester.create_subscription(PidState, f"/pid/{joint}/state", self.states.append, 50),
            self.tester.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50),
        ]
        if node is not None:  # in-process: wait for both ends of every connection
            subs += node.subscriptions
        self.spin_until(lambda: self.target_pub.get_subscription_count() >= 1
                        and self.state_pub.get_subscription_count() >= 1
                        and all(s.get_publisher_count() >= 1 for s in subs), timeout=60.0)  # with a start

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == f"{self.name}: {STATUS}":
                self.diags.append((s.level[0], s.message, stamp_ns(msg.header.stamp)))

    def spin_until(self, done: Callable[[], bool], timeout: float = 20.0,
                   feed: tuple[float, float] | None = None, skip: str | None = None,
                   target_msg: JointState | None = None, state_msg: JointState | None = None) -> None:
        """Spin until ``done()``; meanwhile publish (target, measurement) every 10 ms if ``feed``.

        ``skip`` names a topic not to publish; ``target_msg`` / ``state_msg`` replace the target /
        state built from ``feed`` (stamped now).
        """
        spin_until(lambda: self.executor.spin_once(timeout_sec=0.005), done, timeout,
                   None if feed is None else lambda: self.publish(*feed, skip, target_msg, state_msg))

    def publish(self, target: float, measured: float, skip: str | None = None,
                target_msg: JointState | None = None, state_msg: JointState | None = None) -> None:
        stamp = self.tester.get_clock().now().to_msg()
        targets, states = [0.0, 0.0], [1.0, 1.0, 1.0]
        i = ("shoulder", "elbow").index(self.joint)
        targets[i], states[i] = target, measured
        if skip != "/joints/target":
            if target_msg is None:
                target_msg = joint_state(["shoulder", "elbow"], targets)
            target_msg.header.stamp = stamp
            self.target_pub.publish(target_msg)
            self.target_stamps.append(stamp_ns(stamp))
        if skip != "/joints/state":
            if state_msg is None:
                state_msg = joint_state(["shoulder", "elbow", "wrist"], states)
            state_msg.header.stamp = stamp
            self.state_pub.publish(state_msg)
            self.sent_stamps.append(stamp_ns(stamp))

    def controlling(self) -> bool:
        """The node has published a PID step of the latest inputs and reports OK."""
        return len(self.states) >= 2 and self.states[-1].output != 5.0 and self.level() == OK

    def level(self) -> int | None:
        return self.diags[-1][0] if self.diags else None

    def close(self) -> None:
        self.executor.shutdown()
        self.tester.destroy_node()


def make_pid(joint: str = "shoulder", **params: object) -> JointPid:
    overrides = [Parameter("joint", value=joint)] + [Parameter(k, value=v) for k, v in params.items()]
    return JointPid(parameter_overrides=overrides,
                    cli_args=["--ros-args", "-r", f"__node:=joint_pid_{joint}"])


@pytest.fixture()
def kp_only(ros):
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 0.0, "pid.kd": 0.0})
    rig = Rig(node)
    yield rig, node
    rig.close()
    node.destroy_node()


def test_kp_only_command_has_the_expected_value_and_direction(kp_only):
    rig, _ = kp_only
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    cmd, state = rig.commands[-1], rig.states[-1]
    assert cmd.valve == "shoulder"
    assert cmd.volts == pytest.approx(5.0 + 2.0 * 0.2)  # setpoint above measurement: above centre
    assert cmd.dac_counts == 138  # 5.4 V of 0-10 V, 8 bits: 137.7
    assert (state.setpoint, state.measurement) == (TARGET, MEASURED)
    assert state.error == pytest.approx(0.2) and state.p_term == pytest.approx(0.4)
    assert state.i_term == 0.0 and not state.saturated and not state.held
    rig.spin_until(lambda: rig.commands[-1].volts < 5.0, feed=(0.1, MEASURED))
    assert rig.commands[-1].volts == pytest.approx(5.0 - 2.0 * 0.2)
    assert rig.commands[-1].dac_counts == 117  # 4.6 V: 117.3


def test_pid_state_is_stamped_with_the_feedback_stamp(kp_only):
    rig, _ = kp_only
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    assert len(rig.states) >= 2
    assert {stamp_ns(s.header.stamp) for s in rig.states} <= set(rig.sent_stamps)


@pytest.fixture()
def pi(ros):
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 1.0, "pid.kd": 0.0})
    rig = Rig(node)
    client = AsyncParameterClient(rig.tester, NAME)
    assert client.wait_for_services(timeout_sec=30.0)
    yield rig, node, client
    rig.close()
    node.destroy_node()


@pytest.fixture()
def patient_pi(ros):
    """The PI node with a 10 s input watchdog, for the retune tests: what they compare is consecutive
    PID steps, and a tester held up past the default 0.1 s on a loaded machine would have the
    watchdog centre the valve and reset the integral between two of them (the fail-safe, which
    test_watchdog_centres_the_valve_and_recovers judges)."""
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 1.0, "pid.kd": 0.0, "watchdog_timeout": 10.0})
    rig = Rig(node)
    client = AsyncParameterClient(rig.tester, NAME)
    assert client.wait_for_services(timeout_sec=30.0)
    yield rig, node, client
    rig.close()
    node.destroy_node()


def set_remote(rig: Rig, client: AsyncParameterClient, name: str, value: object):
    future = client.set_parameters([Parameter(name, value=value)])
    rig.spin_until(future.done, feed=(TARGET, MEASURED))
    return future.result().results[0]


def _dt(before: PidState, after: PidState) -> float:
    return (stamp_ns(after.header.stamp) - stamp_ns(before.header.stamp)) * 1e-9


def retune(rig: Rig, client: AsyncParameterClient, name: str, value: float) -> list[PidState]:
    """Retune while controlling at error 0.2 rad; return the PidStates from 10 steps before on."""
    rig.spin_until(lambda: len(rig.states) >= 20 and rig.level() == OK, feed=(TARGET, MEASURED))
    assert set_remote(rig, client, name, value).successful
    n = len(rig.states)
    rig.spin_until(lambda: len(rig.states) >= n + 3, feed=(TARGET, MEASURED))
    return rig.states[n - 10:]


def test_kp_retune_moves_the_output_by_the_gain_change_times_the_error_only(patient_pi):
    rig, node, client = patient_pi
    e = 0.2
    steps = retune(rig, client, "pid.kp", 4.0)
    k = next(k for k, s in enumerate(steps) if s.p_term == pytest.approx(4.0 * e))
    assert k >= 2
    s0, before, after = steps[k - 2], steps[k - 1], steps[k]
    assert before.p_term == pytest.approx(2.0 * e)
    # the integral term [V] grows by ki e dt (dt of the previous step): kp does not rescale it
    assert after.i_term - before.i_term == pytest.approx(1.0 * e * _dt(s0, before), abs=1e-9)
    jump = after.output - before.output
    assert jump == pytest.approx((4.0 - 2.0) * e + (after.i_term - before.i_term), abs=1e-9)
    assert jump <= 4.0 * e
    assert node.get_parameter("pid.kp").value == 4.0


def test_ki_retune_is_bumpless(patient_pi):
    rig, _, client = patient_pi
    e = 0.2
    steps = retune(rig, client, "pid.ki", 10.0)
    gains = []
    for s0, before, after in zip(steps, steps[1:], steps[2:], strict=False):
        di = after.i_term - before.i_term
        gains.append(round(di / (e * _dt(s0, before)), 6))
        assert after.output - before.output == pytest.approx(di, abs=1e-12)
    # each step's integral increment is ki e dt with the old or the new ki: no rescaling jump
    assert set(gains) <= {1.0, 10.0} and gains[-1] == 10.0 and gains == sorted(gains)


def test_out_of_range_and_read_only_sets_are_rejected(pi):
    rig, node, client = pi
    res = set_remote(rig, client, "pid.kp", -1.0)
    assert not res.successful
    assert node.get_parameter("pid.kp").value == 2.0
    res = set_remote(rig, client, "pid.u_min", 6.0)  # above u_center: the core's cross-field check
    assert not res.successful and "u_center" in res.reason
    res = set_remote(rig, client, "joint", "elbow")
    assert not res.successful and node.joint == "shoulder"
    assert set_remote(rig, client, "dac.bits", 9).successful is False


@pytest.mark.parametrize("stops", ["/joints/state", "/joints/target"])
def test_watchdog_centres_the_valve_and_recovers(pi, stops):
    """One input stops: the valve is centred with an ERROR, kept centred, and control resumes from a
    reset integral when the input returns.

    The deadline is judged by header stamps (the tester's stamp of the last input, the node's stamps
    of the centre command and of the ERROR status: one clock): at most 0.2 s, the 0.1 s
    ``watchdog_timeout``, one check of the 50 Hz ``watchdog_rate`` and delivery, the bound README
    "Deadlines under load" measures (105 / 123 / 123 ms median / p95 / max beside two busy loops).
    """
    rig, node, _ = pi
    # controlling with an integral grown since the last reset (a tester held up past the 0.1 s
    # watchdog on a loaded machine resets it: the fail-safe this test judges)
    rig.spin_until(lambda: len(rig.states) >= 10 and rig.controlling() and rig.states[-1].i_term > 0.0,
                   feed=(TARGET, MEASURED))
    n_cmd = len(rig.commands)
    # one input stops (the other keeps coming): centre at once, ERROR
    rig.spin_until(lambda: any(c.volts == 5.0 for c in rig.commands[n_cmd:]) and rig.level() == ERROR,
                   feed=(TARGET, MEASURED), skip=stops)
    stop = (rig.sent_stamps if stops == "/joints/state" else rig.target_stamps)[-1]
    centre = next(c for c in rig.commands[n_cmd:] if c.volts == 5.0)
    assert centre.dac_counts == 128
    assert (stamp_ns(centre.header.stamp) - stop) * 1e-9 <= 0.2
    level, message, diag_ns = next(d for d in rig.diags if d[0] == ERROR)
    assert f"{stops} stale" in message and (diag_ns - stop) * 1e-9 <= 0.2
    first = rig.commands.index(centre)
    rig.spin_until(lambda: len(rig.commands) >= first + 4, feed=(TARGET, MEASURED), skip=stops)
    assert all(c.volts == 5.0 for c in rig.commands[first:])  # kept centred while stale
    # feedback returns: control resumes from a reset integral, OK again
    n_state = len(rig.states)
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    resumed = rig.states[n_state:]
    assert resumed[0].i_term == 0.0 and resumed[0].output == 5.0  # first step after reset: dt = 0
    assert resumed[-1].output == pytest.approx(5.0 + 2.0 * 0.2 + resumed[-1].i_term)


BAD_VALUES = {"nan": math.nan, "+inf": math.inf, "-inf": -math.inf}


@pytest.mark.parametrize("value", BAD_VALUES.values(), ids=BAD_VALUES.keys())
def test_non_finite_feedback_holds_the_output_then_centres_it_as_stale(kp_only, value):
    rig, node = kp_only
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    held = rig.commands[-1].volts
    last_good = rig.sent_stamps[-1]
    n_cmd = len(rig.commands)
    rig.spin_until(lambda: rig.states[-1].held and rig.level() == WARN, feed=(TARGET, value))
    assert all(c.volts == held for c in rig.commands[n_cmd:])  # held while fresh enough
    assert "held updates" in rig.diags[-1][1] and node._pid.fault_count >= 1
    # a non-finite reading is no fresh feedback: the valve is centred once it lasts the timeout
    rig.spin_until(lambda: rig.level() == ERROR, feed=(TARGET, value))
    assert "valve centred: /joints/state stale for" in rig.diags[-1][1]
    centre = next(c for c in rig.commands[n_cmd:] if c.volts == 5.0)
    assert (stamp_ns(centre.header.stamp) - last_good) * 1e-9 <= 0.2  # 0.1 s + a 50 Hz check, by stamps
    rig.spin_until(lambda: rig.level() == OK and not rig.states[-1].held, feed=(TARGET, MEASURED))


@pytest.mark.parametrize("value", BAD_VALUES.values(), ids=BAD_VALUES.keys())
def test_a_non_finite_target_stream_ends_centred_with_error_not_held_open(kp_only, value):
    rig, _ = kp_only
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    last_good = rig.sent_stamps[-1]  # the stamp of the last good target too
    n_cmd, n_state = len(rig.commands), len(rig.states)
    rig.spin_until(lambda: rig.level() == ERROR, feed=(value, MEASURED))
    level, message, _ = rig.diags[-1]
    assert "valve centred: /joints/target stale for" in message
    assert f"/joints/target refused: shoulder target {value} rad is not finite" in message
    assert all(s.setpoint == TARGET and not s.held for s in rig.states[n_state:])  # never used
    centre = next(c for c in rig.commands[n_cmd:] if c.volts == 5.0)
    assert (stamp_ns(centre.header.stamp) - last_good) * 1e-9 <= 0.2
    first = rig.commands.index(centre)
    rig.spin_until(lambda: len(rig.commands) >= first + 10, feed=(value, MEASURED))
    assert all(c.volts == 5.0 for c in rig.commands[first:])  # stays centred while only NaN comes
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))


LIMITS = {"shoulder": (0.0, math.pi / 2), "elbow": (0.0, math.pi)}  # geometry.*_range defaults (Table 1)
DEG = math.radians(1.0)
BEYOND = {  # (joint, target [rad]) -> the limit it is clamped to [rad]
    ("shoulder", 1e9): math.pi / 2, ("shoulder", -1e9): 0.0, ("shoulder", math.pi / 2 + DEG): math.pi / 2,
    ("shoulder", -DEG): 0.0, ("shoulder", math.radians(170)): math.pi / 2,
    ("shoulder", math.radians(-170)): 0.0,
    ("elbow", 1e9): math.pi, ("elbow", -1e9): 0.0, ("elbow", math.pi + DEG): math.pi, ("elbow", -DEG): 0.0,
    ("elbow", math.radians(-170)): 0.0,
}


@pytest.mark.parametrize(("joint", "target"), BEYOND.keys(), ids=[f"{j}-{t:g}" for j, t in BEYOND])
def test_a_target_beyond_the_joint_limits_is_clamped_to_the_limit_with_a_warning(ros, joint, target):
    node = make_pid(joint, **{"pid.kp": 2.0, "pid.ki": 0.0, "pid.kd": 0.0})
    rig = Rig(node, joint)
    try:
        limit = BEYOND[(joint, target)]
        measured = 0.3
        # the clamp's WARN replaces the start-up one ('waiting ...', also a WARN): it is sent at the
        # next 1 Hz refresh, not at once, so the wait is for its message, not for the level
        rig.spin_until(lambda: len(rig.states) >= 2 and rig.states[-1].setpoint == limit
                       and rig.states[-1].output != 5.0 and rig.level() == WARN
                       and rig.diags[-1][1].startswith("controlling; "), feed=(target, measured))
        state, message = rig.states[-1], rig.diags[-1][1]
        assert state.error == pytest.approx(limit - measured) and not state.held
        assert message.startswith("controlling; ")
        assert (f"/joints/target {joint} target {target:.6g} rad ({math.degrees(target):.6g} deg) beyond its "
                f"limits [0, {math.degrees(LIMITS[joint][1]):g}] deg: clamped to {math.degrees(limit):g} deg"
                ) in message
    finally:
        rig.close()
        node.destroy_node()


def test_a_target_at_the_limit_is_used_without_a_warning_and_limits_come_from_the_geometry(ros):
    node = make_pid("shoulder", **{"pid.kp": 2.0, "pid.ki": 0.0, "geometry.shoulder_range": [0.2, 1.0]})
    rig = Rig(node)
    try:
        rig.spin_until(lambda: rig.controlling() and rig.states[-1].setpoint == 1.0, feed=(1.0, MEASURED))
        rig.spin_until(lambda: rig.states[-1].setpoint == 1.0 and rig.level() == WARN, feed=(1.2, MEASURED))
        assert "clamped to 57.2958 deg" in rig.diags[-1][1]
        assert node.set_parameters([Parameter("geometry.shoulder_range", value=[0.0, 1.5])])[0].successful
        rig.spin_until(lambda: rig.states[-1].setpoint == 1.2, feed=(1.2, MEASURED))  # within the new limits
    finally:
        rig.close()
        node.destroy_node()


def _js(names: list[str], position: list[float], velocity: list[float] | None = None,
        effort: list[float] | None = None) -> JointState:
    return JointState(name=names, position=position, velocity=velocity or [], effort=effort or [])


MARK = 0.9  # [rad] the value a partial read would take
MALFORMED = {
    "3 names, 1 position": (lambda: _js(["shoulder", "elbow", "wrist"], [MARK]), "1 position values"),
    "no positions": (lambda: _js(["shoulder", "elbow"], []), "0 position values"),
    "more positions than names": (lambda: _js(["shoulder"], [MARK, MARK]), "2 position values"),
    "velocity of another length": (lambda: _js(["shoulder", "elbow"], [MARK, MARK], [0.0]),
                                   "1 velocity values"),
    "effort of another length": (lambda: _js(["shoulder", "elbow"], [MARK, MARK], None, [0.0] * 3),
                                 "3 effort values"),
    "repeated name": (lambda: _js(["shoulder", "shoulder"], [MARK, MARK]), "repeated names"),
    "empty": (lambda: JointState(), "joint 'shoulder' not in JointState names []"),
    "wrong name": (lambda: _js(["tail", "elbow"], [MARK, MARK]), "joint 'shoulder' not in JointState names"),
}


@pytest.mark.parametrize("topic", ["/joints/target", "/joints/state"])
@pytest.mark.parametrize("case", MALFORMED.keys())
def test_a_malformed_joint_state_is_refused_whole_and_never_refreshes(kp_only, topic, case):
    rig, _ = kp_only
    build, reason = MALFORMED[case]
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))
    n_state, n_cmd = len(rig.states), len(rig.commands)
    bad = {"target_msg" if topic == "/joints/target" else "state_msg": build()}
    rig.spin_until(lambda: rig.level() == ERROR, feed=(TARGET, MEASURED), **bad)
    message = rig.diags[-1][1]
    assert f"valve centred: {topic} stale for" in message and f"{topic} refused: " in message
    assert reason in message
    assert all(MARK not in (s.setpoint, s.measurement) for s in rig.states[n_state:])  # never read partly
    assert any(c.volts == 5.0 for c in rig.commands[n_cmd:])
    rig.spin_until(rig.controlling, feed=(TARGET, MEASURED))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_a_killed_or_stopped_feedback_publisher_centres_the_valve_within_the_bound(ros, sig):
    """A real potentiometer_publisher process between raw samples and the PID, then SIGKILL or SIGSTOP."""
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.nodes.potentiometer_publisher",
                             "--ros-args", "-p", "filter.velocity_tau:=0.0"], start_new_session=True)
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 0.0, "watchdog_rate": 100.0})
    rig = Rig(node)
    raw = rig.tester.create_publisher(RawSample, "/rig/raw", 10)
    feedback: list[int] = []  # stamps [ns] of the /joints/state the potentiometer_publisher sent
    rig.tester.create_subscription(JointState, "/joints/state",
                                   lambda m: feedback.append(stamp_ns(m.header.stamp)), 100)

    def feed() -> None:
        stamp = rig.tester.get_clock().now().to_msg()
        msg = RawSample(joints=["shoulder", "elbow"], pot_counts=[200, 500])  # 0.61 rad: below the target
        msg.header.stamp = stamp
        raw.publish(msg)
        rig.target_pub.publish(joint_state(["shoulder", "elbow"], [1.2, 1.0], stamp=stamp))
    try:
        spin_until(lambda: rig.executor.spin_once(timeout_sec=0.005),
                   lambda: len(rig.states) >= 3 and rig.controlling(), 15.0, feed)
        os.killpg(proc.pid, sig)
        n_cmd = len(rig.commands)
        centred = lambda: any(c.volts == 5.0 for c in rig.commands[n_cmd:]) and rig.level() == ERROR
        spin_until(lambda: rig.executor.spin_once(timeout_sec=0.005), centred, 3.0, feed)
        last = max(feedback)
        centre = next(c for c in rig.commands if c.volts == 5.0 and stamp_ns(c.header.stamp) > last)
        assert (stamp_ns(centre.header.stamp) - last) * 1e-9 <= 0.2  # by stamps: 0.1 s + a 100 Hz check
        assert "valve centred: /joints/state stale for" in rig.diags[-1][1]
    finally:
        rig.close()
        node.destroy_node()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_waits_with_valve_centred_before_any_input(ros):
    node = make_pid()
    rig = Rig(node)
    try:
        rig.spin_until(lambda: len(rig.commands) >= 2 and rig.level() == WARN)
        assert all(c.volts == 5.0 and c.dac_counts == 128 for c in rig.commands)
        assert "waiting for /joints/state" in rig.diags[-1][1]
    finally:
        rig.close()
        node.destroy_node()


def test_the_pid_centres_on_and_about_the_rig_wide_dac_valve_centre(ros):
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 0.0, "pid.kd": 0.0, "dac.u_lo": 3.0, "dac.u_hi": 7.0,
                       "dac.valve_centre": 5.5})
    assert not node.has_parameter("pid.u_center")  # one valve centre: dac.valve_centre
    rig = Rig(node)
    client = AsyncParameterClient(rig.tester, NAME)
    assert client.wait_for_services(timeout_sec=30.0)
    try:
        dac = Dac(DacParams(u_lo=3.0, u_hi=7.0))
        rig.spin_until(lambda: len(rig.commands) >= 2 and rig.level() == WARN)  # no input yet: centred
        assert all(c.volts == 5.5 and c.dac_counts == dac.code(5.5) == 159 for c in rig.commands)
        rig.spin_until(lambda: rig.states and rig.states[-1].output != 5.5 and rig.level() == OK,
                       feed=(TARGET, MEASURED))
        cmd = rig.commands[-1]
        assert cmd.volts == pytest.approx(5.5 + 2.0 * 0.2) and cmd.dac_counts == dac.code(cmd.volts)
        res = set_remote(rig, client, "dac.valve_centre", 7.5)  # outside the DAC span and pid u_max
        assert not res.successful and node._pid.u_center == 5.5
        res = set_remote(rig, client, "pid.u_max", 5.4)  # below the centre
        assert not res.successful and "u_center" in res.reason and "dac.valve_centre" in res.reason
        assert set_remote(rig, client, "dac.valve_centre", 4.5).successful and node._pid.u_center == 4.5
    finally:
        rig.close()
        node.destroy_node()


def test_a_command_beyond_the_dac_span_goes_out_clipped_with_its_code(ros):
    """pid 0-10 V on a 3-7 V DAC: the command is sent as the DAC can output it, so the driver accepts it."""
    node = make_pid(**{"pid.kp": 50.0, "pid.ki": 0.0, "pid.kd": 0.0, "pid.u_min": 0.0, "pid.u_max": 10.0,
                       "dac.u_lo": 3.0, "dac.u_hi": 7.0})
    rig = Rig(node)
    try:
        rig.spin_until(lambda: rig.states and rig.states[-1].output == 10.0 and rig.level() == OK,
                       feed=(TARGET, MEASURED))
        cmd = rig.commands[-1]
        assert (cmd.volts, cmd.dac_counts) == (7.0, 255)
        Dac(DacParams(u_lo=3.0, u_hi=7.0)).check(cmd.volts, cmd.dac_counts)  # what the driver checks
    finally:
        rig.close()
        node.destroy_node()


def test_bad_joint_parameter_fails_the_process_cleanly():
    proc = subprocess.run([sys.executable, "-m", "spanmorph_ros.nodes.joint_pid", "--ros-args",
                           "-p", "joint:=wrist"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "joint: 'wrist' is not allowed; allowed one of shoulder, elbow" in proc.stderr


def test_process_with_params_file_controls_and_centres_on_sigint(ros, tmp_path):
    config = tmp_path / "rig.yaml"
    config.write_text(f"{NAME}:\n  ros__parameters:\n    pid:\n      kp: 3.0\n      ki: 0.0\n"
                      "    dac:\n      u_lo: 3.0\n      u_hi: 7.0\n")
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.nodes.joint_pid", "--ros-args",
                             "-r", f"__node:={NAME}", "--params-file", str(config), "-p", "joint:=shoulder"],
                            start_new_session=True, stderr=subprocess.PIPE, text=True)
    rig = None
    try:
        rig = Rig(None)
        rig.spin_until(lambda: rig.commands and rig.commands[-1].volts != 5.0, timeout=60.0,
                       feed=(TARGET, MEASURED))
        assert rig.commands[-1].volts == pytest.approx(5.0 + 3.0 * 0.2)
        assert rig.commands[-1].dac_counts == 166  # 5.6 V on a 3-7 V DAC: 165.75
        proc.send_signal(signal.SIGINT)
        rig.spin_until(lambda: proc.poll() is not None, timeout=10.0)
        rig.executor.spin_once(timeout_sec=0.1)
        assert proc.returncode == 0, proc.stderr.read()
        assert rig.commands[-1].volts == 5.0 and rig.commands[-1].dac_counts == 128  # 127.5 rounds up
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if rig is not None:
            rig.close()
