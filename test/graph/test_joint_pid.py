"""joint_pid in the graph: control law, retuning, watchdog, refused and clamped inputs, shutdown.

Most tests run the node in this process with a tester node on one SingleThreadedExecutor; two run
it as a real process, as bringup does: with a params file, and behind a real
potentiometer_publisher. Discovery is awaited by matched counts.
Each deadline is judged net of the time the machine kept this process waiting for a CPU
(:class:`harness.HeldUp`): the same bound on a quiet machine, and no failure beside busy loops
for a delay the node could not act on.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from itertools import pairwise

import pytest
from harness import HeldUp, Probe, Status, stop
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


class PidHarness(Probe):
    """The test's side of one joint_pid: feeds /joints/{target,state}, records its outputs and status."""

    def __init__(self, node: Node | None, joint: str = "shoulder") -> None:
        super().__init__("pid_tester", *([] if node is None else [node]), diagnostics=False)
        self.joint = joint
        self.status = f"joint_pid_{joint}: {STATUS}"  # the name of our /diagnostics status
        self.target_pub = self.publisher(JointState, "/joints/target", 10)
        self.state_pub = self.publisher(JointState, "/joints/state", 10)
        self.commands: list[ValveCommand] = []
        self.states: list[PidState] = []
        self.sent_stamps: list[int] = []  # stamps [ns] of the /joints/state messages sent
        self.target_stamps: list[int] = []  # and of the /joints/target messages
        subs = [self.subscribe(ValveCommand, f"/valve/{joint}/command", self.commands.append, 50),
                self.subscribe(PidState, f"/pid/{joint}/state", self.states.append, 50),
                self.watch_diagnostics(50)]  # after the outputs: a centre command is in before its ERROR
        # in-process: wait for both ends of every connection; with a start of the node
        self.wait_matched(subscriptions=subs + [s for n in self.nodes for s in n.subscriptions],
                          timeout=60.0, what="joint_pid")

    @property
    def diags(self) -> list[Status]:
        """Our node's statuses, oldest first."""
        return self.reported(self.status)

    def feed_until(self, done: Callable[[], bool], feed: tuple[float, float], timeout: float = 20.0,
                   skip: str | None = None, target_msg: JointState | None = None,
                   state_msg: JointState | None = None) -> None:
        """Spin until ``done()``; meanwhile publish ``feed`` (target, measurement) [rad] every 10 ms.

        ``skip`` names a topic not to publish; ``target_msg`` / ``state_msg`` replace the target /
        state built from ``feed`` (stamped now).
        """
        self.spin_until(done, timeout, lambda: self.publish(*feed, skip, target_msg, state_msg),
                        what="joint_pid state")

    def publish(self, target: float, measured: float, skip: str | None = None,
                target_msg: JointState | None = None, state_msg: JointState | None = None) -> None:
        stamp = self.node.get_clock().now().to_msg()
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

    def commands_after(self, stamp: int) -> list[ValveCommand]:
        """The valve commands stamped after ``stamp`` [ns], oldest first (the node stamps them when sent).

        Judged by stamps, not by an index into :attr:`commands`: the executor takes one message per
        topic per wait, so the commands seen can lag the PID steps and statuses seen."""
        return [c for c in self.commands if stamp_ns(c.header.stamp) > stamp]

    def centre_after(self, stamp: int) -> ValveCommand | None:
        """The first centre command stamped after ``stamp`` [ns], if one is in."""
        return next((c for c in self.commands_after(stamp) if c.volts == 5.0), None)

    def controlling(self) -> bool:
        """The node has published a PID step of the latest inputs and reports OK."""
        return len(self.states) >= 2 and self.states[-1].output != 5.0 and self.level() == OK

    def level(self) -> int | None:
        last = self.latest(self.status)
        return None if last is None else last.level


def make_pid(joint: str = "shoulder", **params: object) -> JointPid:
    overrides = [Parameter("joint", value=joint)] + [Parameter(k, value=v) for k, v in params.items()]
    return JointPid(parameter_overrides=overrides,
                    cli_args=["--ros-args", "-r", f"__node:=joint_pid_{joint}"])


@pytest.fixture()
def kp_only(ros):
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 0.0, "pid.kd": 0.0})
    tester = PidHarness(node)
    yield tester, node
    tester.close()
    node.destroy_node()


def test_kp_only_command_has_the_expected_value_and_direction(kp_only):
    tester, _ = kp_only
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    cmd, state = tester.commands[-1], tester.states[-1]
    assert cmd.valve == "shoulder"
    assert cmd.volts == pytest.approx(5.0 + 2.0 * 0.2)  # setpoint above measurement: above centre
    assert cmd.dac_counts == 138  # 5.4 V of 0-10 V, 8 bits: 137.7
    assert (state.setpoint, state.measurement) == (TARGET, MEASURED)
    assert state.error == pytest.approx(0.2) and state.p_term == pytest.approx(0.4)
    assert state.i_term == 0.0 and not state.saturated and not state.held
    tester.feed_until(lambda: tester.commands[-1].volts < 5.0, feed=(0.1, MEASURED))
    assert tester.commands[-1].volts == pytest.approx(5.0 - 2.0 * 0.2)
    assert tester.commands[-1].dac_counts == 117  # 4.6 V: 117.3


def test_pid_state_is_stamped_with_the_feedback_stamp(kp_only):
    tester, _ = kp_only
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    assert len(tester.states) >= 2
    assert {stamp_ns(s.header.stamp) for s in tester.states} <= set(tester.sent_stamps)


PI_GAINS = {"pid.kp": 2.0, "pid.ki": 1.0, "pid.kd": 0.0}


def _with_client(node: JointPid) -> Iterator[tuple[PidHarness, JointPid, AsyncParameterClient]]:
    """The tester, ``node`` and a parameter client of it; closes both afterwards."""
    tester = PidHarness(node)
    client = AsyncParameterClient(tester.node, NAME)
    assert client.wait_for_services(timeout_sec=30.0)
    yield tester, node, client
    tester.close()
    node.destroy_node()


@pytest.fixture()
def pi(ros):
    yield from _with_client(make_pid(**PI_GAINS))


@pytest.fixture()
def patient_pi(ros):
    """The PI node with a 10 s input watchdog, for the retune tests: what they compare is consecutive
    PID steps, and a tester held up past the default 0.1 s on a loaded machine would have the
    watchdog centre the valve and reset the integral between two of them (the fail-safe, which
    test_watchdog_centres_the_valve_and_recovers judges)."""
    yield from _with_client(make_pid(**PI_GAINS, watchdog_timeout=10.0))


def set_remote(tester: PidHarness, client: AsyncParameterClient, name: str, value: object):
    future = client.set_parameters([Parameter(name, value=value)])
    tester.feed_until(future.done, feed=(TARGET, MEASURED))
    return future.result().results[0]


def _dt(before: PidState, after: PidState) -> float:
    return (stamp_ns(after.header.stamp) - stamp_ns(before.header.stamp)) * 1e-9


def retune(tester: PidHarness, client: AsyncParameterClient, name: str, value: float) -> list[PidState]:
    """Retune while controlling at error 0.2 rad; return the PidStates from 10 steps before on."""
    tester.feed_until(lambda: len(tester.states) >= 20 and tester.level() == OK, feed=(TARGET, MEASURED))
    assert set_remote(tester, client, name, value).successful
    n = len(tester.states)
    tester.feed_until(lambda: len(tester.states) >= n + 3, feed=(TARGET, MEASURED))
    return tester.states[n - 10:]


def test_kp_retune_moves_the_output_by_the_gain_change_times_the_error_only(patient_pi):
    tester, node, client = patient_pi
    e = 0.2
    steps = retune(tester, client, "pid.kp", 4.0)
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
    tester, _, client = patient_pi
    e = 0.2
    steps = retune(tester, client, "pid.ki", 10.0)
    gains = []
    for s0, before, after in zip(steps, steps[1:], steps[2:], strict=False):
        di = after.i_term - before.i_term
        gains.append(round(di / (e * _dt(s0, before)), 6))
        assert after.output - before.output == pytest.approx(di, abs=1e-12)
    # each step's integral increment is ki e dt with the old or the new ki: no rescaling jump
    assert set(gains) <= {1.0, 10.0} and gains[-1] == 10.0 and gains == sorted(gains)


def test_out_of_range_and_read_only_sets_are_rejected(pi):
    tester, node, client = pi
    res = set_remote(tester, client, "pid.kp", -1.0)
    assert not res.successful
    assert node.get_parameter("pid.kp").value == 2.0
    res = set_remote(tester, client, "pid.u_min", 6.0)  # above u_center: the core's cross-field check
    assert not res.successful and "u_center" in res.reason
    res = set_remote(tester, client, "joint", "elbow")
    assert not res.successful and node.joint == "shoulder"
    assert set_remote(tester, client, "dac.bits", 9).successful is False


@pytest.mark.parametrize("stops", ["/joints/state", "/joints/target"])
def test_watchdog_centres_the_valve_and_recovers(pi, stops):
    """One input stops: the valve is centred with an ERROR, kept centred, and control resumes from a
    reset integral when the input returns.

    The deadline is judged by header stamps (the tester's stamp of the last input, the node's stamps
    of the centre command and of the ERROR status: one clock): at most 0.2 s, the 0.1 s
    ``watchdog_timeout``, one check of the 50 Hz ``watchdog_rate`` and delivery, the bound README
    "Deadlines under load" measures (105 / 123 / 123 ms median / p95 / max beside two busy loops).
    """
    tester, node, _ = pi
    # controlling with an integral grown since the last reset (a tester held up past the 0.1 s
    # watchdog on a loaded machine resets it: the fail-safe this test judges)
    tester.feed_until(lambda: len(tester.states) >= 10 and tester.controlling()
                      and tester.states[-1].i_term > 0.0, feed=(TARGET, MEASURED))
    last = (tester.sent_stamps if stops == "/joints/state" else tester.target_stamps)[-1]
    held = HeldUp()
    # one input stops (the other keeps coming): centre at once, ERROR
    tester.feed_until(lambda: tester.centre_after(last) is not None and tester.level() == ERROR,
                      feed=(TARGET, MEASURED), skip=stops)
    centre = tester.centre_after(last)
    assert centre.dac_counts == 128
    assert (stamp_ns(centre.header.stamp) - last) * 1e-9 - held() <= 0.2
    error = tester.reported(tester.status, level=ERROR)[0]
    assert f"{stops} stale" in error.message and (error.stamp - last) * 1e-9 - held() <= 0.2
    first = tester.commands.index(centre)
    tester.feed_until(lambda: len(tester.commands) >= first + 4, feed=(TARGET, MEASURED), skip=stops)
    assert all(c.volts == 5.0 for c in tester.commands[first:])  # kept centred while stale
    # feedback returns: control resumes from a reset integral, OK again
    n_state = len(tester.states)
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    resumed = tester.states[n_state:]
    assert resumed[0].i_term == 0.0 and resumed[0].output == 5.0  # first step after reset: dt = 0
    assert resumed[-1].output == pytest.approx(5.0 + 2.0 * 0.2 + resumed[-1].i_term)


BAD_VALUES = {"nan": math.nan, "+inf": math.inf, "-inf": -math.inf}


@pytest.mark.parametrize("value", BAD_VALUES.values(), ids=BAD_VALUES.keys())
def test_non_finite_feedback_holds_the_output_then_centres_it_as_stale(kp_only, value):
    """Each PID step on a non-finite reading repeats the step before it; the valve is centred once the
    last good feedback is ``watchdog_timeout`` old.

    Judged by the PID's own steps (/pid/shoulder/state) and by stamps, not by arrival order: the
    tester takes one message per topic per wait, so its list of commands can lag its list of steps,
    and a tester held up past the 0.1 s watchdog on a loaded machine sees the valve centred between
    two held steps (the fail-safe, which adds no step)."""
    tester, node = kp_only
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    last_good = tester.sent_stamps[-1]
    n_state = len(tester.states)
    tester.feed_until(lambda: tester.states[-1].held and tester.level() == WARN, feed=(TARGET, value))
    steps = tester.states[n_state - 1:]
    repeats = [(a.output, b.output) for a, b in pairwise(steps) if b.held]
    assert repeats and all(b == a for a, b in repeats), f"(previous, held) outputs: {repeats}"
    outputs = {s.output for s in steps} | {5.0}  # every command is a PID step's output or the centre
    after = tester.commands_after(last_good)
    assert all(c.volts in outputs for c in after), [c.volts for c in after]
    assert "held updates" in tester.diags[-1].message and node._pid.fault_count >= 1
    # a non-finite reading is no fresh feedback: the valve is centred once it lasts the timeout
    held = HeldUp()
    tester.feed_until(lambda: tester.centre_after(last_good) is not None and tester.level() == ERROR,
                      feed=(TARGET, value))
    assert "valve centred: /joints/state stale for" in tester.diags[-1].message
    centre = tester.centre_after(last_good)
    assert (stamp_ns(centre.header.stamp) - last_good) * 1e-9 - held() <= 0.2  # 0.1 s + a 50 Hz check
    tester.feed_until(lambda: tester.level() == OK and not tester.states[-1].held, feed=(TARGET, MEASURED))


@pytest.mark.parametrize("value", BAD_VALUES.values(), ids=BAD_VALUES.keys())
def test_a_non_finite_target_stream_ends_centred_with_error_not_held_open(kp_only, value):
    tester, _ = kp_only
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    last_good = tester.sent_stamps[-1]  # the stamp of the last good target too
    n_state = len(tester.states)
    held = HeldUp()
    tester.feed_until(lambda: tester.centre_after(last_good) is not None and tester.level() == ERROR,
                      feed=(value, MEASURED))
    message = tester.diags[-1].message
    assert "valve centred: /joints/target stale for" in message
    assert f"/joints/target refused: shoulder target {value} rad is not finite" in message
    assert all(s.setpoint == TARGET and not s.held for s in tester.states[n_state:])  # never used
    centre = tester.centre_after(last_good)
    assert (stamp_ns(centre.header.stamp) - last_good) * 1e-9 - held() <= 0.2
    first = tester.commands.index(centre)
    tester.feed_until(lambda: len(tester.commands) >= first + 10, feed=(value, MEASURED))
    assert all(c.volts == 5.0 for c in tester.commands[first:])  # stays centred while only NaN comes
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))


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
    tester = PidHarness(node, joint)
    try:
        limit = BEYOND[(joint, target)]
        measured = 0.3
        # the clamp's WARN replaces the start-up one ('waiting ...', also a WARN): it is sent at the
        # next 1 Hz refresh, not at once, so the wait is for its message, not for the level
        tester.feed_until(lambda: len(tester.states) >= 2 and tester.states[-1].setpoint == limit
                          and tester.states[-1].output != 5.0 and tester.level() == WARN
                          and tester.diags[-1].message.startswith("controlling; "), feed=(target, measured))
        state, message = tester.states[-1], tester.diags[-1].message
        assert state.error == pytest.approx(limit - measured) and not state.held
        assert message.startswith("controlling; ")
        assert (f"/joints/target {joint} target {target:.6g} rad ({math.degrees(target):.6g} deg) beyond its "
                f"limits [0, {math.degrees(LIMITS[joint][1]):g}] deg: clamped to {math.degrees(limit):g} deg"
                ) in message
    finally:
        tester.close()
        node.destroy_node()


def test_a_target_at_the_limit_is_used_without_a_warning_and_limits_come_from_the_geometry(ros):
    node = make_pid("shoulder", **{"pid.kp": 2.0, "pid.ki": 0.0, "geometry.shoulder_range": [0.2, 1.0]})
    tester = PidHarness(node)
    try:
        tester.feed_until(lambda: tester.controlling() and tester.states[-1].setpoint == 1.0,
                          feed=(1.0, MEASURED))
        tester.feed_until(lambda: tester.states[-1].setpoint == 1.0 and tester.level() == WARN,
                          feed=(1.2, MEASURED))
        assert "clamped to 57.2958 deg" in tester.diags[-1].message
        assert node.set_parameters([Parameter("geometry.shoulder_range", value=[0.0, 1.5])])[0].successful
        tester.feed_until(lambda: tester.states[-1].setpoint == 1.2,
                          feed=(1.2, MEASURED))  # within the new limits
    finally:
        tester.close()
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
    tester, _ = kp_only
    build, reason = MALFORMED[case]
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))
    n_state, last_good = len(tester.states), tester.sent_stamps[-1]
    bad = {"target_msg" if topic == "/joints/target" else "state_msg": build()}
    tester.feed_until(lambda: tester.centre_after(last_good) is not None and tester.level() == ERROR,
                      feed=(TARGET, MEASURED), **bad)
    message = tester.diags[-1].message
    assert f"valve centred: {topic} stale for" in message and f"{topic} refused: " in message
    assert reason in message
    assert all(MARK not in (s.setpoint, s.measurement) for s in tester.states[n_state:])  # never read partly
    tester.feed_until(tester.controlling, feed=(TARGET, MEASURED))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_a_killed_or_stopped_feedback_publisher_centres_the_valve_within_the_bound(ros, spawn, sig):
    """A real potentiometer_publisher process between raw samples and a joint_pid process, then
    SIGKILL or SIGSTOP to the potentiometer_publisher.

    Both nodes are processes, as bringup runs them: the chain from a raw sample to the PID's answer
    is then theirs, not this process's executor (with the PID in it, a CI run measured 0.47 s to
    the centre with no CPU wait to explain it: the test's own work). Judged by stamps, from the raw
    sample behind the last feedback to the centre command, net of the time the two node processes
    waited for a CPU meanwhile (each feed notes the waits so far under its stamp)."""
    pots = spawn([sys.executable, "-m", "spanmorph_ros.nodes.potentiometer_publisher",
                  "--ros-args", "-p", "filter.velocity_tau:=0.0"], "potentiometer_publisher")
    pid = spawn([sys.executable, "-m", "spanmorph_ros.nodes.joint_pid", "--ros-args", "-r", f"__node:={NAME}",
                 "-p", "joint:=shoulder", "-p", "pid.kp:=2.0", "-p", "pid.ki:=0.0",
                 "-p", "watchdog_rate:=100.0"], "joint_pid")
    tester = PidHarness(None)
    raw = tester.publisher(RawSample, "/rig/raw", 10)
    feedback: list[int] = []  # stamps [ns] of the /joints/state the potentiometer_publisher sent
    tester.subscribe(JointState, "/joints/state", lambda m: feedback.append(stamp_ns(m.header.stamp)), 100)
    held = HeldUp(pots.pid, pid.pid)
    waits: dict[int, list[float]] = {}  # raw sample stamp [ns] -> the run-queue waits when it was sent

    def feed() -> None:
        stamp = tester.node.get_clock().now().to_msg()
        msg = RawSample(joints=["shoulder", "elbow"], pot_counts=[200, 500])  # 0.61 rad: below the target
        msg.header.stamp = stamp
        waits[stamp_ns(stamp)] = held.now()
        raw.publish(msg)
        tester.target_pub.publish(joint_state(["shoulder", "elbow"], [1.2, 1.0], stamp=stamp))
    try:
        tester.spin_until(lambda: len(tester.states) >= 3 and tester.controlling(), 60.0, feed,
                          what="control")
        os.killpg(pots.pid, sig)
        killed = time.monotonic()
        # a tester held up past 0.1 s by load lets the target go stale too: judged is the feedback's ERROR
        stale = lambda: tester.reported(tester.status, killed, ERROR,
                                        lambda s: "valve centred: /joints/state stale for" in s.message)
        centred = lambda: tester.centre_after(max(feedback)) is not None and bool(stale())
        tester.spin_until(centred, 5.0, feed, what="a centred valve with the feedback's ERROR")
        last = max(feedback)
        centre = tester.centre_after(last)
        late, allowance = (stamp_ns(centre.header.stamp) - last) * 1e-9, held.since(waits[last])
        # 0.1 s + a 100 Hz check + delivery
        assert late - allowance <= 0.2, (late, allowance, stale()[0].message)
    finally:
        tester.close()


def test_waits_with_valve_centred_before_any_input(ros):
    node = make_pid()
    tester = PidHarness(node)
    try:
        tester.spin_until(lambda: len(tester.commands) >= 2 and tester.level() == WARN)
        assert all(c.volts == 5.0 and c.dac_counts == 128 for c in tester.commands)
        assert "waiting for /joints/state" in tester.diags[-1].message
    finally:
        tester.close()
        node.destroy_node()


def test_the_pid_centres_on_and_about_the_rig_wide_dac_valve_centre(ros):
    node = make_pid(**{"pid.kp": 2.0, "pid.ki": 0.0, "pid.kd": 0.0, "dac.u_lo": 3.0, "dac.u_hi": 7.0,
                       "dac.valve_centre": 5.5})
    assert not node.has_parameter("pid.u_center")  # one valve centre: dac.valve_centre
    tester = PidHarness(node)
    client = AsyncParameterClient(tester.node, NAME)
    assert client.wait_for_services(timeout_sec=30.0)
    try:
        dac = Dac(DacParams(u_lo=3.0, u_hi=7.0))
        tester.spin_until(lambda: len(tester.commands) >= 2
                          and tester.level() == WARN)  # no input yet: centred
        assert all(c.volts == 5.5 and c.dac_counts == dac.code(5.5) == 159 for c in tester.commands)
        tester.feed_until(lambda: tester.states and tester.states[-1].output != 5.5 and tester.level() == OK,
                          feed=(TARGET, MEASURED))
        cmd = tester.commands[-1]
        assert cmd.volts == pytest.approx(5.5 + 2.0 * 0.2) and cmd.dac_counts == dac.code(cmd.volts)
        res = set_remote(tester, client, "dac.valve_centre", 7.5)  # outside the DAC span and pid u_max
        assert not res.successful and node._pid.u_center == 5.5
        res = set_remote(tester, client, "pid.u_max", 5.4)  # below the centre
        assert not res.successful and "u_center" in res.reason and "dac.valve_centre" in res.reason
        assert set_remote(tester, client, "dac.valve_centre", 4.5).successful and node._pid.u_center == 4.5
    finally:
        tester.close()
        node.destroy_node()


def test_a_command_beyond_the_dac_span_goes_out_clipped_with_its_code(ros):
    """pid 0-10 V on a 3-7 V DAC: the command is sent as the DAC can output it, so the driver accepts it."""
    node = make_pid(**{"pid.kp": 50.0, "pid.ki": 0.0, "pid.kd": 0.0, "pid.u_min": 0.0, "pid.u_max": 10.0,
                       "dac.u_lo": 3.0, "dac.u_hi": 7.0})
    tester = PidHarness(node)
    try:
        tester.feed_until(lambda: tester.states and tester.states[-1].output == 10.0 and tester.level() == OK,
                          feed=(TARGET, MEASURED))
        cmd = tester.commands[-1]
        assert (cmd.volts, cmd.dac_counts) == (7.0, 255)
        Dac(DacParams(u_lo=3.0, u_hi=7.0)).check(cmd.volts, cmd.dac_counts)  # what the driver checks
    finally:
        tester.close()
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
    tester = None
    try:
        tester = PidHarness(None)
        tester.feed_until(lambda: tester.commands and tester.commands[-1].volts != 5.0, timeout=60.0,
                          feed=(TARGET, MEASURED))
        assert tester.commands[-1].volts == pytest.approx(5.0 + 3.0 * 0.2)
        assert tester.commands[-1].dac_counts == 166  # 5.6 V on a 3-7 V DAC: 165.75
        proc.send_signal(signal.SIGINT)
        tester.spin_until(lambda: proc.poll() is not None, timeout=10.0)
        tester.executor.spin_once(timeout_sec=0.1)
        assert proc.returncode == 0, proc.stderr.read()
        assert tester.commands[-1].volts == 5.0 and tester.commands[-1].dac_counts == 128  # 127.5 rounds up
    finally:
        stop(proc, signal.SIGKILL)
        if tester is not None:
            tester.close()
