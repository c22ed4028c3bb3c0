"""span_command, avian_mapping and inverse_kinematics on the wire.

The nodes run in this process with a probe node on one SingleThreadedExecutor; the last test runs
the three as real processes with a params file, as bringup does. Discovery is awaited by matched
counts, never by sleeping. The rate-limit test drives the node's clock (use_sim_time) from /clock
in lockstep, so every command step is exact.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import SpanCommand as SpanCommandMsg
from spanmorph_msgs.msg import WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.config_files import CONFIG_DIR
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, span_to_joints, span_to_tip
from spanmorph_ros.core.profiles import ProfileParams, RateLimiter, RateLimits, make_profile
from spanmorph_ros.graph import NodeSpec, Supervisor
from spanmorph_ros.nodes.avian_mapping import AvianMapping
from spanmorph_ros.nodes.inverse_kinematics import InverseKinematics
from spanmorph_ros.nodes.span_command import SpanCommand
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN

TICK_NS = 20_000_000  # 50 Hz


class Probe:
    """A tester node spinning with the nodes under test; records what it hears."""

    def __init__(self, *nodes: Node) -> None:
        self.node = Node("span_probe")
        self.executor = SingleThreadedExecutor()
        for n in (self.node, *nodes):
            self.executor.add_node(n)
        self.heard: dict[str, list] = {}
        self.diags: list[tuple[str, int, str]] = []  # (status name, level, message)
        self._subs = []
        self._pubs = []
        self.listen(DiagnosticArray, "/diagnostics", self._on_diag)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diags += [(s.name, s.level[0], s.message) for s in msg.status]

    def listen(self, kind: type, topic: str, callback: Callable | None = None) -> list:
        heard = self.heard.setdefault(topic, [])
        self._subs.append(self.node.create_subscription(kind, topic, callback or heard.append, 100))
        return heard

    def publisher(self, kind: type, topic: str):
        pub = self.node.create_publisher(kind, topic, 10)
        self._pubs.append(pub)
        return pub

    def connect(self) -> None:
        """Wait until every probe publisher and subscription is matched."""
        self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in self._pubs)
                        and all(s.get_publisher_count() >= 1 for s in self._subs), timeout=10.0)

    def spin_until(self, done: Callable[[], bool], timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, "condition not reached in time"
            self.executor.spin_once(timeout_sec=0.01)

    def next_message(self, topic: str, timeout: float = 5.0):
        heard = self.heard[topic]
        count = len(heard)
        self.spin_until(lambda: len(heard) > count, timeout)
        return heard[count]

    def wait_diag(self, name: str, level: int, contains: str = "") -> str:
        def seen() -> bool:
            return any(n == name and lv == level and contains in m for n, lv, m in self.diags)
        self.spin_until(seen)
        return next(m for n, lv, m in self.diags if n == name and lv == level and contains in m)


def params(**values: object) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


def test_span_command_refuses_bad_setpoints_and_keeps_the_last_good(ros):
    node = SpanCommand(parameter_overrides=params(max_extension_rate=1000.0, max_retraction_rate=1000.0))
    probe = Probe(node)
    commands = probe.listen(SpanCommandMsg, "/span/command")
    setpoint = probe.publisher(Float64, "/span/setpoint")
    probe.connect()
    for good, bad, why in [(40.0, math.nan, "not a finite number"), (45.0, math.inf, "not a finite number"),
                           (55.0, 90.0, "outside the operating domain"), (60.0, 10.0, "outside the")]:
        setpoint.publish(Float64(data=good))
        probe.spin_until(lambda g=good: bool(commands) and commands[-1].span_pct == g)
        assert (node.get_parameter("profile.kind").value, node.get_parameter("profile.offset").value) == \
            ("hold", good)
        probe.diags.clear()
        setpoint.publish(Float64(data=bad))
        message = probe.wait_diag("span_command: setpoint", ERROR, why)
        assert "refused" in message
        count = len(commands)
        probe.spin_until(lambda c=count: len(commands) >= c + 5)
        assert {m.span_pct for m in commands[count:]} == {good}
        assert node.get_parameter("profile.offset").value == good
    assert node.set_parameters(params(**{"span_map.out_of_domain": "clamp"}))[0].successful
    setpoint.publish(Float64(data=90.0))  # now saturated to the domain instead of refused
    probe.wait_diag("span_command: setpoint", WARN, "saturated to the domain")
    probe.spin_until(lambda: commands[-1].span_pct == 75.0)
    node.destroy_node()


def test_rate_limits_profile_switch_and_rejection_on_the_sim_clock(ros):
    limits = RateLimits(max_extension_rate=10.0, max_retraction_rate=30.0)
    node = SpanCommand(parameter_overrides=params(use_sim_time=True, publish_rate=50.0,
                                                  max_extension_rate=10.0, max_retraction_rate=30.0))
    probe = Probe(node)
    commands = probe.listen(SpanCommandMsg, "/span/command")
    clock = probe.publisher(Clock, "/clock")
    setpoint = probe.publisher(Float64, "/span/setpoint")
    probe.connect()
    now = [1_000_000_000]

    def tick() -> float:
        now[0] += TICK_NS
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(now[0], 1_000_000_000)
        clock.publish(msg)
        command = probe.next_message("/span/command")
        assert (command.header.stamp.sec, command.header.stamp.nanosec) == divmod(now[0], 1_000_000_000)
        return command.span_pct

    assert tick() == 50.0  # the default hold at 50 %

    def steps_to(value: float, count: int) -> list[float]:
        setpoint.publish(Float64(data=value))
        probe.spin_until(lambda: node.get_parameter("profile.offset").value == value)
        values = [tick() for _ in range(count)]
        return [b - a for a, b in zip([commands[-count - 1].span_pct, *values], values, strict=False)]

    up = steps_to(60.0, 55)  # +10 % at 10 %/s, 0.02 s ticks: 50 steps of 0.2 %
    assert up[:50] == pytest.approx([0.2] * 50, abs=1e-9) and up[50:] == [0.0] * 5
    assert commands[-1].span_pct == 60.0
    down = steps_to(30.0, 55)  # -30 % at 30 %/s: 50 steps of 0.6 %
    assert down[:50] == pytest.approx([-0.6] * 50, abs=1e-9) and down[50:] == [0.0] * 5

    sine = dict(kind="sine", offset=40.0, amplitude=10.0, omega=0.5)
    result = node.set_parameters_atomically(params(**{f"profile.{k}": v for k, v in sine.items()}))
    assert result.successful, result.reason
    expected = RateLimiter(limits, 30.0)
    profile = make_profile(ProfileParams(**sine))
    values = [tick() for _ in range(200)]
    model = [expected.step(profile.at(k * 0.02), 0.02) for k in range(200)]
    assert values == pytest.approx(model, abs=1e-9)  # starts from 30 %: no jump, then tracks the sine
    assert values[-1] == pytest.approx(40.0 + 10.0 * math.sin(0.5 * 199 * 0.02), abs=1e-9)

    rejected = node.set_parameters_atomically(params(**{"profile.amplitude": 40.0}))
    assert not rejected.successful
    assert "sine profile: spans 0 to 80 %, outside the operating domain [25, 75]" in rejected.reason
    assert tick() == pytest.approx(expected.step(profile.at(200 * 0.02), 0.02), abs=1e-9)  # sine runs on
    missing = node.set_parameters_atomically(params(**{"profile.kind": "csv", "profile.csv": "nope.csv"}))
    assert not missing.successful and "no such file" in missing.reason
    node.destroy_node()


def test_span_command_plays_a_packaged_csv_profile_by_relative_name(ros):
    name = "avian_profiles/extension_retraction_illustrative.csv"
    node = SpanCommand(parameter_overrides=params(**{"use_sim_time": True, "profile.kind": "csv",
                                                     "profile.csv": name, "profile.loop": True}))
    probe = Probe(node)
    probe.listen(SpanCommandMsg, "/span/command")
    clock = probe.publisher(Clock, "/clock")
    probe.connect()
    table = make_profile(ProfileParams(kind="csv", csv=name, loop=True), [CONFIG_DIR]).table
    values = []
    for k in range(1, 751):  # 15 s: extension, hold, retraction, hold, and into the second loop
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(k * TICK_NS, 1_000_000_000)
        clock.publish(msg)
        values.append(probe.next_message("/span/command").span_pct)
    # the table stays inside the default rate limits, so the command is the table itself
    assert values == pytest.approx([table.at(k * 0.02, loop=True) for k in range(750)], abs=1e-9)
    assert (min(values), max(values)) == (25.0, 75.0)
    node.destroy_node()


def test_avian_mapping_numbers_flags_and_refusals(ros):
    node = AvianMapping()
    probe = Probe(node)
    targets = probe.listen(WingTarget, "/wing/target")
    command = probe.publisher(SpanCommandMsg, "/span/command")
    probe.connect()
    sent = [0]

    def publish(span: float) -> None:
        sent[0] += 1
        msg = SpanCommandMsg(span_pct=span)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + sent[0], 7
        command.publish(msg)

    def mapped(span: float) -> WingTarget:
        publish(span)
        target = probe.next_message("/wing/target")
        assert (target.header.stamp.sec, target.header.stamp.nanosec) == (100 + sent[0], 7)  # the command's
        return target

    t = mapped(50.0)
    assert (t.span_pct, t.x3) == (50.0, pytest.approx(0.350, abs=1e-12))
    assert t.y3 == pytest.approx(0.134185, abs=5e-7)
    assert math.degrees(t.theta3) == pytest.approx(85.383, abs=5e-4)
    assert (t.ik_mode, t.reachable, t.clamped) == ("coupled_xy", True, False)
    capped = mapped(35.0)  # eq 19 gives 90.97 deg: capped at 90 deg in the linked modes
    assert math.degrees(capped.theta3) == pytest.approx(90.0) and capped.clamped and capped.reachable

    assert node.set_parameters(params(**{"geometry.shoulder_range": [0.0, 0.5]}))[0].successful
    unreachable = mapped(50.0)  # needs shoulder 59.4 deg > 0.5 rad
    assert (unreachable.reachable, unreachable.clamped) == (False, False)
    probe.wait_diag("avian_mapping: mapping", WARN, "unreachable in coupled_xy")

    for bad, why in [(math.nan, "not a finite number"), (80.0, "outside the operating domain")]:
        count = len(targets)
        publish(bad)
        probe.wait_diag("avian_mapping: mapping", ERROR, why)
        assert mapped(60.0).span_pct == 60.0 and len(targets) == count + 1  # nothing published for bad
    node.destroy_node()


def wing_target(span: float) -> WingTarget:
    tip = span_to_tip(span, MappingParams())
    return WingTarget(span_pct=span, x3=tip.x3, y3=tip.y3, theta3=tip.theta3, ik_mode="coupled_xy",
                      reachable=True, clamped=False)


def test_inverse_kinematics_coupled_xy_and_unreachable_policies(ros):
    node = InverseKinematics()
    probe = Probe(node)
    probe.listen(JointState, "/joints/target")
    target = probe.publisher(WingTarget, "/wing/target")
    probe.connect()

    def solved(msg: WingTarget) -> list[float]:
        target.publish(msg)
        joints = probe.next_message("/joints/target")
        assert list(joints.name) == ["shoulder", "elbow", "wrist"]
        return [math.degrees(a) for a in joints.position]

    assert solved(wing_target(50.0)) == pytest.approx([59.413, 120.341, 120.341], abs=5e-4)
    probe.wait_diag("inverse_kinematics: ik", OK)
    far = WingTarget(x3=0.8, y3=0.0, theta3=0.0, ik_mode="coupled_xy", reachable=False)
    assert solved(far) == pytest.approx([0.0, 0.0, 0.0], abs=1e-5)  # clamp: the straight wing [deg]
    probe.wait_diag("inverse_kinematics: ik", WARN, "unreachable target clamped")

    assert node.set_parameters(params(unreachable_policy="hold"))[0].successful
    good = solved(wing_target(40.0))
    assert solved(far) == good  # hold: the last good joint target again
    probe.wait_diag("inverse_kinematics: ik", ERROR, "radius 800.000 mm is outside [160.000, 700.000] mm")
    node.destroy_node()


def test_forward_kinematics_reproduces_the_span(ros):
    node = InverseKinematics()
    probe = Probe(node)
    probe.listen(WingTarget, "/wing/measured")
    state = probe.publisher(JointState, "/joints/state")
    probe.connect()
    coupled = KinematicsParams()
    for span, names in [(50.0, ("shoulder", "elbow")), (30.0, ("shoulder", "elbow", "wrist"))]:
        tip, joints = span_to_joints(span, MappingParams(), coupled)
        msg = JointState(name=list(names), position=list(joints.angles[:len(names)]))
        msg.header.stamp.sec = 7
        state.publish(msg)
        measured = probe.next_message("/wing/measured")
        assert measured.span_pct == pytest.approx(span, abs=1e-9)
        assert measured.x3 == pytest.approx(tip.x3, abs=1e-12)
        assert measured.y3 == pytest.approx(tip.y3, abs=1e-12)
        assert measured.theta3 == pytest.approx(joints.shoulder, abs=1e-12)  # coupled: theta3 = theta0
        assert measured.header.stamp.sec == 7
    state.publish(JointState(name=["shoulder"], position=[0.5]))
    probe.wait_diag("inverse_kinematics: fk", WARN, "lacks elbow, wrist")
    count = len(probe.heard["/wing/measured"])
    state.publish(JointState(name=["shoulder", "elbow", "wrist"], position=[0.5]))  # never read partly
    probe.wait_diag("inverse_kinematics: fk", WARN, "refused: JointState with 3 names")
    assert len(probe.heard["/wing/measured"]) == count
    node.destroy_node()


def test_the_chain_in_real_processes_with_a_params_file(ros, tmp_path):
    config = tmp_path / "rig.yaml"
    config.write_text(
        "/**:\n  ros__parameters:\n    span_map: {domain_lo: 20.0}\n    geometry: {ik_mode: coupled_xy}\n"
        "span_command:\n  ros__parameters:\n    max_extension_rate: 1000.0\n    max_retraction_rate: 1000.0\n"
    )
    supervisor = Supervisor()
    try:
        for module in ("span_command", "avian_mapping", "inverse_kinematics"):
            supervisor.start(NodeSpec(module, module), config)
        probe = Probe()
        joints = probe.listen(JointState, "/joints/target")
        setpoint = probe.publisher(Float64, "/span/setpoint")
        probe.connect()
        setpoint.publish(Float64(data=22.0))  # inside the widened domain only
        _, expected = span_to_joints(22.0, replace(MappingParams(), domain_lo=20.0), KinematicsParams())
        probe.spin_until(lambda: bool(joints) and joints[-1].position[0] == pytest.approx(expected.shoulder),
                         timeout=10.0)
        assert list(joints[-1].position) == pytest.approx(list(expected.angles), abs=1e-12)
        assert not supervisor.dead()
    finally:
        codes = supervisor.stop_all(timeout=10.0)
    assert codes == {"inverse_kinematics": 0, "avian_mapping": 0, "span_command": 0}
