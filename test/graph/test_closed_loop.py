"""End to end: the whole sim graph as separate processes, closing the loop on the simulated rig.

Tracking runs in lockstep (README, "Lockstep"), judged on sim time (the header stamps), so a busy
machine only makes it take longer; the watchdog and the run-time retune are wall-clock behaviour
of the free-running graph.

Tolerances (justified by the rig, not tuned to pass):
- SPAN_TOL = 1.0 % of span. One potentiometer count is 3.1 mrad (0.18 deg); through the FK that is
  about 0.3 % of span, and the PID limit-cycles by a DAC step (15.7 mV) around the target, which
  moves the measured span by another ~0.3 %. 1 % is about 1.5 x those two together.
- SETTLE = 8 s of sim time, from the span command tick at which the setpoint lands. The span
  command is rate-limited to 20 %/s (0.6 s for the 12 % step); on the calibrated sim the span is
  settled 0.84 s after the tick for 44 -> 56 %, and 1.52 s after it at 44 %, the first step, which
  also waits for the rig's start-up from rest (measured by the end of the first 1 s settled window,
  minus that window). SETTLE is the bound from before the calibration, when the first step took
  5.3-6.6 s. The test takes 1 s more than SETTLE: the settled window is 1 s long.
- AREA_TOL = 1 % of the area requested: over 40-59 % of span the area rises 0.00054-0.00070 m^2
  per % of span (core/planform.py's default planform), so SPAN_TOL is 0.6-0.7 % of the area; the
  measured area comes from both measured joints, not the span alone, hence the margin.
- 200 ms for the watchdog is the issue's figure (watchdog timeout 100 ms + a 50 Hz check + latency).
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from harness import HeldUp, Probe
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import PidState, SpanCommand, ValveCommand, WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.config import build, read_ros_params
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams
from spanmorph_ros.core.pid import PidParams
from spanmorph_ros.core.planform import Planform, PlanformParams, planform
from spanmorph_ros.graph import Supervisor, build_graph, rig_graph
from spanmorph_ros.ros import dds
from spanmorph_ros.ros.convert import stamp_ns

SPAN_TOL = 1.0
AREA_TOL = 0.01  # of the area requested
SETTLE = 8.0
WALL_TIMEOUT = 120.0  # s: waiting for a lockstep run; load stretches it, and it judges nothing
CONFIG = default_config()
ERROR = DiagnosticStatus.ERROR[0]


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


class Listener(Probe):
    """The test's node recording what the graph publishes, with receive times.

    Receive times order what this node saw; latencies inside the graph are taken from header stamps,
    because this node handles one callback per spin and may lag behind the graph.
    """

    def __init__(self) -> None:
        super().__init__("closed_loop_test")
        self.span: deque[tuple[float, float, float]] = deque(maxlen=2000)  # (rx, stamp [s], span %)
        self.commands: deque[tuple[float, float]] = deque(maxlen=2000)  # /span/command (stamp [s], span %)
        self.valves: dict[str, deque[tuple[float, float, float]]] = {j: deque(maxlen=2000)
                                                                      for j in ("shoulder", "elbow")}
        self.state_t = 0.0  # receive time of the latest /joints/state
        self.state_stamp = 0.0  # its header stamp [s]
        self.state_lag = 0.0  # its receive time here minus its stamp [s] (both wall clock)
        self.pid: deque[tuple[float, float, float]] = deque(maxlen=4000)
        self.area: deque[float] = deque(maxlen=2000)  # /wing/area/measured [m^2]
        self.subscribe(WingTarget, "/wing/measured", lambda m: self.span.append(
            (time.monotonic(), _seconds(m.header.stamp), m.span_pct)), 50)
        self.subscribe(SpanCommand, "/span/command", lambda m: self.commands.append(
            (_seconds(m.header.stamp), m.span_pct)), 50)
        self.subscribe(JointState, "/joints/state", self._state, 50)
        for j in self.valves:
            self.subscribe(ValveCommand, f"/valve/{j}/command", lambda m, j=j: self.valves[j].append(
                (time.monotonic(), m.volts, _seconds(m.header.stamp))), 50)
        self.pid_states: deque[tuple[float, PidState]] = deque(maxlen=4000)  # (receive time, message)
        # As deep as the publisher's history (PUBLISH_DEPTH): a lagging probe misses no PID step, which
        # the I-term identity of the retuning test needs (it reads consecutive steps).
        self.subscribe(PidState, "/pid/shoulder/state", self._pid, 1000)
        self.subscribe(Float64, "/wing/area/measured", lambda m: self.area.append(m.data), 50)
        self.setpoint = self.publisher(Float64, "/span/setpoint")
        self.area_setpoint = self.publisher(Float64, "/wing/area/setpoint")
        self.params = self.node.create_client(SetParameters, "/joint_pid_shoulder/set_parameters")

    def _pid(self, msg: PidState) -> None:
        now = time.monotonic()
        self.pid.append((now, msg.output, msg.error))
        self.pid_states.append((now, msg))

    def _state(self, msg: JointState) -> None:
        self.state_t, self.state_stamp = time.monotonic(), _seconds(msg.header.stamp)
        self.state_lag = time.time() - self.state_stamp

    def reported_error(self, node: str, since: float, error: bool) -> bool:
        """True once ``node`` has published an ERROR (or, with ``error=False``, a non-ERROR) status."""
        return bool(self.reported(node, since, prefix=True, where=lambda s: (s.level == ERROR) == error))

    def command_span(self, value: float) -> None:
        self.wait_matched([self.setpoint], timeout=10.0, what="span_command")
        self.setpoint.publish(Float64(data=value))

    def settled(self, target: float, since: float, window: float = 1.0, sim: bool = False) -> bool:
        """True once every measured span in the last ``window`` s is within SPAN_TOL of target.

        Times are receive times (``time.monotonic()``), or with ``sim`` the header stamps (sim time in
        lockstep, the graph's clock otherwise).
        """
        key = 1 if sim else 0
        now = self.span[-1][key] if sim and self.span else time.monotonic()
        recent = [p[2] for p in self.span if p[key] >= now - window and p[key] >= since]
        return len(recent) >= 10 and all(abs(s - target) <= SPAN_TOL for s in recent)


def _planform() -> Planform:
    """The planform of the rig YAML's ``/**`` sections, as span_command builds it."""
    tree = read_ros_params(CONFIG)
    return planform(build(PlanformParams, tree["wing_area"], prefix="wing_area."),
                    build(KinematicsParams, tree["geometry"], prefix="geometry."),
                    build(MappingParams, tree["span_map"], prefix="span_map."))


def _start(tmp_path_factory, specs, files, name: str):
    logs = Path(tmp_path_factory.mktemp(name))
    sup = Supervisor(log_dir=logs)
    children = {spec.name: sup.start(spec, files) for spec in specs}
    dds.init()
    listener = Listener()
    try:
        assert listener.poll(lambda: len(listener.span) > 20, 30.0), "no /wing/measured from the graph"
        yield sup, children, listener
    finally:
        listener.close()
        rclpy.shutdown()
        sup.stop_all(5.0)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """The free-running graph (real time)."""
    yield from _start(tmp_path_factory, rig_graph("sim"), CONFIG, "graph_logs")


@pytest.fixture()
def lockstep_graph(tmp_path_factory):
    """The lockstep graph, as ``spanmorph bringup --sim --lockstep`` starts it."""
    described = build_graph({"lockstep": True})
    yield from _start(tmp_path_factory, described.nodes, described.params_files, "lockstep_logs")


def test_measured_span_settles_at_44_then_56_in_sim_time(lockstep_graph):
    # both inside the spans the calibrated twin can hold (40-59 %, docs/plant.md)
    _sup, _children, g = lockstep_graph
    for target in (44.0, 56.0):
        # The sim does not wait for this node, so the setpoint lands at a sim time of its own: the
        # settling time starts at the last span command tick that still held the previous value.
        assert g.poll(lambda: len(g.commands) > 0, WALL_TIMEOUT)
        held = g.commands[-1][1]
        g.command_span(target)
        assert g.poll(lambda held=held: g.commands[-1][1] != held, WALL_TIMEOUT)
        t0 = max(stamp for stamp, value in g.commands if value == held)
        assert g.poll(lambda target=target, t0=t0: g.settled(target, t0, sim=True), WALL_TIMEOUT), (
            f"span did not settle at {target} %: last {[round(p[2], 2) for p in list(g.span)[-10:]]}")
        assert g.span[-1][1] - t0 <= SETTLE + 1.0


def test_an_area_setpoint_is_tracked_through_the_span_in_sim_time(lockstep_graph):
    _sup, _children, g = lockstep_graph
    wing = _planform()
    area = wing.area_of_span(48.0)  # inside the spans the calibrated twin can hold (40-59 %)
    span = wing.span_of_area(area)
    assert g.poll(lambda: len(g.commands) > 0, WALL_TIMEOUT)
    held = g.commands[-1][1]
    g.wait_matched([g.area_setpoint], timeout=10.0, what="span_command")
    g.area_setpoint.publish(Float64(data=area))
    assert g.poll(lambda: g.commands[-1][1] != held, WALL_TIMEOUT)
    t0 = max(stamp for stamp, value in g.commands if value == held)
    assert g.poll(lambda: g.settled(span, t0, sim=True), WALL_TIMEOUT), (
        f"span did not settle at {span:.2f} %: last {[round(p[2], 2) for p in list(g.span)[-10:]]}")
    g.spin_for(0.5)
    measured = list(g.area)[-20:]
    assert len(measured) == 20 and all(abs(a - area) <= AREA_TOL * area for a in measured), (area, measured)


def test_lost_feedback_centres_the_valves_then_control_resumes(graph):
    sup, children, g = graph
    pot = children["potentiometer_publisher"]
    g.command_span(56.0)
    # The precondition: settled, and this node hears the feedback itself. It discovers each node of the
    # graph on its own, so /wing/measured can arrive here while /joints/state does not yet (a CI run
    # stopped the publisher before this node had any of its messages: last stamp 0.0).
    assert g.poll(lambda: g.settled(56.0, time.monotonic() - 0.5) and time.monotonic() - g.state_t < 0.1,
                  WALL_TIMEOUT)
    held = HeldUp(*(c.proc.pid for name, c in children.items() if name.startswith("joint_pid")))
    sup.stop(pot)
    try:
        centred = lambda: all(q and q[-1][1] == 5.0 and q[-1][0] > g.state_t for q in g.valves.values())
        assert g.poll(centred, 2.0), "valves were not centred after the feedback stopped"
        # The listener takes one message per topic per spin, so joint states can still be queued here
        # behind the centre commands: take the last feedback once none has arrived for 0.3 s.
        assert g.poll(lambda: time.monotonic() - g.state_t > 0.3, 5.0)
        t_last_feedback, last_stamp = g.state_t, g.state_stamp
        centre_stamp = max(min(stamp for _, v, stamp in q if stamp > last_stamp and v == 5.0)
                           for q in g.valves.values())
        assert centre_stamp - last_stamp - held() <= 0.2, (
            f"centre {centre_stamp - last_stamp:.3f} s after the last feedback stamp, the PIDs held up "
            f"{held():.3f} s; that feedback reached this node {g.state_lag:.3f} s after its stamp")
        assert g.poll(lambda: g.reported_error("joint_pid", t_last_feedback, error=True), 1.0)
    finally:
        # Restart the potentiometer publisher (also if the checks failed, for the next test).
        t_restart = time.monotonic()
        children["potentiometer_publisher"] = sup.start(pot.spec, CONFIG)
    # Control resumes on its own, with no other restart (how well it tracks is the lockstep test's),
    # judged on spans stamped after the last feedback before the stop: spans still queued in this
    # node from before the stop carry receive times after the restart.
    assert g.poll(lambda: g.settled(56.0, last_stamp + 1e-6, sim=True), WALL_TIMEOUT)
    # The listener takes one callback per spin, so the status may still be queued behind the spans.
    assert g.poll(lambda: g.reported_error("joint_pid_shoulder", t_restart, error=False), 2.0), [
        (round(s.rx - t_restart, 2), s.level, s.message)
        for s in g.reported("joint_pid_shoulder", t_restart - 1.0, prefix=True)]


def test_retuning_kp_at_run_time_changes_the_output_without_a_bump(graph):
    """A bumpless kp change, by the PID's own reported terms (/pid/shoulder/state), exactly.

    With kd = 0 and no feed-forward (the rig YAML), v = u_center + P + I and u = clamp(v, 3 V, 7 V).
    Bumpless means: P = kp e with the old kp up to one sample and the new kp from the next on, and I
    runs on through the switch by its own law (forward Euler with back-calculation, the defaults of
    core/pid.py: I_next = I + ki e dt + min(1, dt / t_track) (u - v), dt from the feedback stamps),
    never rescaled by the kp change. These are identities of the messages, so neither load nor timing
    jitter can move them (the bound on the output's step this test had failed once on a quiet run).
    """
    _sup, _children, g = graph
    assert g.params.wait_for_service(timeout_sec=5.0)
    # The precondition: the loop is closed (the previous test restarts the feedback publisher).
    assert g.poll(lambda: sum(1 for t, m in g.pid_states if t > time.monotonic() - 0.3 and not m.held) > 10,
                  WALL_TIMEOUT)
    g.spin_for(1.0)
    old_kp, new_kp, ki = 20.0, 40.0, 5.0  # joint_pid_shoulder in the rig YAML, then the new kp
    law = PidParams()  # antiwindup and t_track: the rig YAML keeps the defaults
    assert law.antiwindup == "back_calculation"
    request = SetParameters.Request(parameters=[Parameter(
        name="pid.kp", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=new_kp))])
    t_set = time.monotonic()
    future = g.params.call_async(request)
    assert g.poll(future.done, 5.0) and future.result().results[0].successful
    # This node may lag the graph (one message per topic per spin): wait until a step of the new kp
    # has arrived, then 1 s more of them (a loaded machine jitters the sample period: the I-term
    # identity below needs 20 steps at the sample rate).
    new_gain = lambda m: abs(m.error) > 1e-6 and m.p_term == pytest.approx(new_kp * m.error, rel=1e-9)
    assert g.poll(lambda: any(new_gain(m) for t, m in g.pid_states if t >= t_set), WALL_TIMEOUT)
    g.spin_for(1.0)
    states = [m for t, m in g.pid_states if t >= t_set - 0.5]
    gains = []
    for m in states:
        assert not m.held and m.d_term == 0.0 and m.feedforward == 0.0, m
        v = 5.0 + m.p_term + m.i_term
        assert m.output == pytest.approx(min(max(v, 3.0), 7.0), abs=1e-12)
        assert m.saturated == (not 3.0 <= v <= 7.0)
        kp = [k for k in (old_kp, new_kp) if m.p_term == pytest.approx(k * m.error, rel=1e-9, abs=1e-12)]
        assert kp, f"P = {m.p_term} is neither kp e for kp {old_kp} nor {new_kp} (e = {m.error})"
        if abs(m.error) > 1e-6:
            gains.append(kp[0])
    assert gains[0] == old_kp and gains[-1] == new_kp and gains == sorted(gains)  # one switch, once
    checked = 0
    for prev, a, b in zip(states, states[1:], states[2:], strict=False):
        dt_a, dt_b = ((stamp_ns(y.header.stamp) - stamp_ns(x.header.stamp)) * 1e-9
                      for x, y in ((prev, a), (a, b)))
        if 0.005 < dt_a < 0.015 and 0.005 < dt_b < 0.015:  # three consecutive updates at the sample rate
            v = 5.0 + a.p_term + a.i_term
            i_next = a.i_term + ki * a.error * dt_a + min(1.0, dt_a / law.t_track) * (a.output - v)
            assert b.i_term == pytest.approx(max(-law.i_max, min(law.i_max, i_next)), rel=1e-9, abs=1e-12)
            checked += 1
    assert checked >= 20, checked
