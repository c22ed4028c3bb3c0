"""span_command, avian_mapping and inverse_kinematics on the wire.

The nodes run in this process with a probe node on one SingleThreadedExecutor; the last test runs
the three as real processes with a params file, as bringup does. Discovery is awaited by matched
counts, never by sleeping. The rate-limit test drives the node's clock (use_sim_time) from /clock
in lockstep, so every command step is exact.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest
from harness import Probe, Status
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import SpanCommand as SpanCommandMsg
from spanmorph_msgs.msg import WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.config_files import CONFIG_DIR
from spanmorph_ros.core import kinematics
from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, span_to_joints, span_to_mode_tip, span_to_tip
from spanmorph_ros.core.planform import PlanformParams, planform
from spanmorph_ros.core.profiles import ProfileParams, RateLimiter, RateLimits, make_profile
from spanmorph_ros.graph import NodeSpec, Supervisor
from spanmorph_ros.graph.description import rig_graph
from spanmorph_ros.graph.parameters import check_files, check_overrides
from spanmorph_ros.nodes.avian_mapping import AvianMapping
from spanmorph_ros.nodes.inverse_kinematics import InverseKinematics
from spanmorph_ros.nodes.span_command import SpanCommand
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN

TICK_NS = 20_000_000  # 50 Hz
WAIT = 5.0  # [s] of wall time for an in-process node's answer
CONNECT = 10.0  # [s] of wall time for discovery


class SpanProbe(Probe):
    """The ``span_probe`` node (harness :class:`Probe`): keeps the messages of each topic it listens to."""

    def __init__(self, *nodes: Node) -> None:
        super().__init__("span_probe", *nodes)
        self.heard: dict[str, list[Any]] = {}
        self.subscriptions: list[Any] = [self.diagnostics]
        """Every subscription of the probe, for :meth:`wait_matched`."""

    def listen(self, kind: type, topic: str) -> list[Any]:
        """Every ``topic`` message, in arrival order (also ``heard[topic]``)."""
        heard = self.heard.setdefault(topic, [])
        self.subscriptions.append(self.subscribe(kind, topic, heard.append))
        return heard

    def next_message(self, topic: str, timeout: float = WAIT) -> Any:
        """The next ``topic`` message, spinning for it at most ``timeout`` s."""
        heard = self.heard[topic]
        count = len(heard)
        self.spin_until(lambda: len(heard) > count, timeout, what=f"a message on {topic}")
        return heard[count]

    def connect(self) -> None:
        """Wait until every probe publisher and subscription is matched."""
        self.wait_matched(subscriptions=self.subscriptions, timeout=CONNECT)

    @classmethod
    def connected(cls, *nodes: Node, listen: tuple[type, str], publish: tuple[type, str]
                  ) -> tuple[SpanProbe, list[Any], Any]:
        """A probe around ``nodes``, listening to one topic and publishing on another, connected:
        ``(probe, the heard messages, the publisher)``."""
        probe = cls(*nodes)
        heard = probe.listen(*listen)
        publisher = probe.publisher(*publish)
        probe.connect()
        return probe, heard, publisher


def says(text: str) -> Callable[[Status], bool]:
    """A status whose message contains ``text``."""
    return lambda status: text in status.message


def params(**values: object) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


def test_span_command_refuses_bad_setpoints_and_keeps_the_last_good(ros):
    node = SpanCommand(parameter_overrides=params(max_extension_rate=1000.0, max_retraction_rate=1000.0))
    probe, commands, setpoint = SpanProbe.connected(node, listen=(SpanCommandMsg, "/span/command"),
                                                    publish=(Float64, "/span/setpoint"))
    for good, bad, why in [(40.0, math.nan, "not a finite number"), (45.0, math.inf, "not a finite number"),
                           (55.0, 90.0, "outside the operating domain"), (60.0, 10.0, "outside the")]:
        setpoint.publish(Float64(data=good))
        probe.spin_until(lambda g=good: bool(commands) and commands[-1].span_pct == g, WAIT)
        assert (node.get_parameter("profile.kind").value, node.get_parameter("profile.offset").value) == \
            ("hold", good)
        probe.statuses.clear()
        setpoint.publish(Float64(data=bad))
        message = probe.wait_reported("span_command: setpoint", level=ERROR,
                                      where=says(why), timeout=WAIT).message
        assert "refused" in message
        count = len(commands)
        probe.spin_until(lambda c=count: len(commands) >= c + 5, WAIT)
        assert {m.span_pct for m in commands[count:]} == {good}
        assert node.get_parameter("profile.offset").value == good
    assert node.set_parameters(params(**{"span_map.out_of_domain": "clamp"}))[0].successful
    setpoint.publish(Float64(data=90.0))  # now saturated to the domain instead of refused
    probe.wait_reported("span_command: setpoint", level=WARN,
                        where=says("saturated to the domain"), timeout=WAIT)
    probe.spin_until(lambda: commands[-1].span_pct == 75.0, WAIT)
    node.destroy_node()


def test_span_command_holds_the_span_of_an_area_and_refuses_areas_out_of_reach(ros):
    node = SpanCommand(parameter_overrides=params(max_extension_rate=1000.0, max_retraction_rate=1000.0))
    probe, commands, area = SpanProbe.connected(node, listen=(SpanCommandMsg, "/span/command"),
                                                publish=(Float64, "/wing/area/setpoint"))
    percent = probe.publisher(Float64, "/wing/area/setpoint_pct")
    probe.connect()
    wing = planform(PlanformParams(), KinematicsParams(), MappingParams())
    for given, pub, m2 in [(0.11, area, 0.11), (70.0, percent, 0.7 * 0.1426)]:
        pub.publish(Float64(data=given))
        span = wing.span_of_area(m2)
        holds = lambda s=span: bool(commands) and commands[-1].span_pct == pytest.approx(s, abs=1e-6)
        probe.spin_until(holds, WAIT)
        assert wing.area_of_span(node.get_parameter("profile.offset").value) == pytest.approx(m2, abs=1e-9)
    held = node.get_parameter("profile.offset").value
    beyond = "outside what the wing reaches"
    cases = [(area, math.nan, "not a finite number"), (area, 0.2, beyond), (percent, 10.0, beyond)]
    for pub, bad, why in cases:
        probe.statuses.clear()
        pub.publish(Float64(data=bad))
        message = probe.wait_reported("span_command: setpoint", level=ERROR, where=says(why),
                                      timeout=WAIT).message
        assert "refused" in message and "allowed [0.0893, 0.1216] m^2" in message
        assert node.get_parameter("profile.offset").value == held
    node.destroy_node()


def test_span_command_refuses_areas_where_the_planform_has_no_inverse(ros):
    node = SpanCommand(parameter_overrides=params(**{"geometry.ik_mode": "general_3r"}))
    probe, _commands, area = SpanProbe.connected(node, listen=(SpanCommandMsg, "/span/command"),
                                                 publish=(Float64, "/wing/area/setpoint"))
    held = node.get_parameter("profile.offset").value
    area.publish(Float64(data=0.1))
    message = probe.wait_reported("span_command: setpoint", level=ERROR, where=says("no single span"),
                                  timeout=WAIT).message
    assert "refused" in message and "ik_mode general_3r" in message
    assert node.get_parameter("profile.offset").value == held
    node.destroy_node()


def test_inverse_kinematics_publishes_the_area_of_the_measured_pose(ros):
    node = InverseKinematics()
    probe, _, state = SpanProbe.connected(node, listen=(Float64, "/wing/area/measured"),
                                          publish=(JointState, "/joints/state"))
    wing = planform(PlanformParams(), KinematicsParams(), MappingParams())
    for span in (30.0, 50.0, 70.0):
        _tip, joints = span_to_joints(span, MappingParams(), KinematicsParams())
        state.publish(JointState(name=["shoulder", "elbow"], position=list(joints.angles[:2])))
        measured = probe.next_message("/wing/area/measured").data
        assert measured == pytest.approx(wing.area_of_span(span), abs=1e-12)
    node.destroy_node()


def test_rate_limits_profile_switch_and_rejection_on_the_sim_clock(ros):
    limits = RateLimits(max_extension_rate=10.0, max_retraction_rate=30.0)
    node = SpanCommand(parameter_overrides=params(use_sim_time=True, publish_rate=50.0,
                                                  max_extension_rate=10.0, max_retraction_rate=30.0))
    probe = SpanProbe(node)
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
        probe.spin_until(lambda: node.get_parameter("profile.offset").value == value, WAIT)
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
    probe, _, clock = SpanProbe.connected(node, listen=(SpanCommandMsg, "/span/command"),
                                          publish=(Clock, "/clock"))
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
    probe, targets, command = SpanProbe.connected(node, listen=(WingTarget, "/wing/target"),
                                                  publish=(SpanCommandMsg, "/span/command"))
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
    probe.statuses.clear()
    beyond = mapped(50.0)  # needs shoulder 59.4 deg > 0.5 rad: inverse_kinematics' to tell, not the mapping's
    assert (beyond.reachable, beyond.clamped) == (True, False)
    probe.wait_reported("avian_mapping: mapping", level=OK, where=says("mapping"), timeout=WAIT)
    assert node.set_parameters(params(**{"span_map.out_of_domain": "clamp"}))[0].successful
    saturated = mapped(80.0)  # reachable is the mapping's domain check
    assert (saturated.span_pct, saturated.reachable, saturated.clamped) == (75.0, False, True)
    probe.wait_reported("avian_mapping: mapping", level=WARN,
                        where=says("span saturated to the domain"), timeout=WAIT)
    assert node.set_parameters(params(**{"span_map.out_of_domain": "error"}))[0].successful

    for bad, why in [(math.nan, "not a finite number"), (80.0, "outside the operating domain")]:
        count = len(targets)
        publish(bad)
        probe.wait_reported("avian_mapping: mapping", level=ERROR, where=says(why), timeout=WAIT)
        assert mapped(60.0).span_pct == 60.0 and len(targets) == count + 1  # nothing published for bad
    node.destroy_node()


def wing_target(span: float) -> WingTarget:
    tip = span_to_tip(span, MappingParams())
    return WingTarget(span_pct=span, x3=tip.x3, y3=tip.y3, theta3=tip.theta3, ik_mode="coupled_xy",
                      reachable=True, clamped=False)


def test_inverse_kinematics_coupled_xy_and_unreachable_policies(ros):
    node = InverseKinematics()
    probe, _, target = SpanProbe.connected(node, listen=(JointState, "/joints/target"),
                                           publish=(WingTarget, "/wing/target"))

    def solved(msg: WingTarget) -> list[float]:
        target.publish(msg)
        joints = probe.next_message("/joints/target")
        assert list(joints.name) == ["shoulder", "elbow", "wrist"]
        return [math.degrees(a) for a in joints.position]

    # derived by bisection in test/unit/test_kinematics.py (test_coupled_xy_reference_angles_by_bisection)
    assert solved(wing_target(50.0)) == pytest.approx([59.413, 120.341, 120.341], abs=5e-4)
    probe.wait_reported("inverse_kinematics: ik", level=OK, timeout=WAIT)
    far = WingTarget(x3=0.8, y3=0.0, theta3=0.0, ik_mode="coupled_xy", reachable=False)
    assert solved(far) == pytest.approx([0.0, 0.0, 0.0], abs=1e-5)  # clamp: the straight wing [deg]
    probe.wait_reported("inverse_kinematics: ik", level=WARN,
                        where=says("unreachable target clamped"), timeout=WAIT)

    assert node.set_parameters(params(unreachable_policy="hold"))[0].successful
    good = solved(wing_target(40.0))
    assert solved(far) == good  # hold: the last good joint target again
    probe.wait_reported("inverse_kinematics: ik", level=ERROR,
                        where=says("radius 800.000 mm is outside [160.000, 700.000] mm"), timeout=WAIT)
    node.destroy_node()


def test_the_ik_runs_once_per_target_in_inverse_kinematics(ros, monkeypatch):
    original = kinematics.inverse
    calls: list[tuple[float, float, float]] = []

    def counted(x3: float, y3: float, theta3: float, *args: object, **kwargs: object):
        calls.append((x3, y3, theta3))
        return original(x3, y3, theta3, *args, **kwargs)

    for name, module in list(sys.modules.items()):  # every module that imported the IK by name
        if name.startswith("spanmorph_ros") and getattr(module, "inverse", None) is original:
            monkeypatch.setattr(module, "inverse", counted)
    mapping, ik = AvianMapping(), InverseKinematics()
    probe, _, command = SpanProbe.connected(mapping, ik, listen=(JointState, "/joints/target"),
                                            publish=(SpanCommandMsg, "/span/command"))
    probe.spin_until(lambda: mapping.count_subscribers("/wing/target") >= 1, WAIT)
    for span in (30.0, 50.0, 70.0):
        command.publish(SpanCommandMsg(span_pct=span))
        probe.next_message("/joints/target")
    tips = [span_to_mode_tip(span, MappingParams(), "coupled_xy") for span in (30.0, 50.0, 70.0)]
    assert calls == [(t.x3, t.y3, t.theta3) for t in tips]  # once each, none in avian_mapping
    ik.destroy_node()
    mapping.destroy_node()


@pytest.mark.parametrize("factory", [AvianMapping, InverseKinematics])
def test_a_node_refuses_the_removed_geometry_unreachable(ros, factory):
    node = factory(parameter_overrides=params(**{"geometry.unreachable": "clamp"}))
    try:
        with pytest.raises(ConfigError, match="geometry.unreachable: not a parameter of this node"):
            check_overrides(node)
    finally:
        node.destroy_node()


def test_a_params_file_setting_geometry_unreachable_is_refused(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text("/**:\n  ros__parameters:\n    geometry: {unreachable: clamp}\n")
    nodes = rig_graph("sim", None)
    with pytest.raises(ConfigError, match=r"geometry\.unreachable"):
        check_files([path], nodes, nodes)


def test_forward_kinematics_reproduces_the_span(ros):
    node = InverseKinematics()
    probe, _, state = SpanProbe.connected(node, listen=(WingTarget, "/wing/measured"),
                                          publish=(JointState, "/joints/state"))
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
    probe.wait_reported("inverse_kinematics: fk", level=WARN, where=says("lacks elbow, wrist"), timeout=WAIT)
    count = len(probe.heard["/wing/measured"])
    state.publish(JointState(name=["shoulder", "elbow", "wrist"], position=[0.5]))  # never read partly
    probe.wait_reported("inverse_kinematics: fk", level=WARN,
                        where=says("refused: JointState with 3 names"), timeout=WAIT)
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
        probe, joints, setpoint = SpanProbe.connected(listen=(JointState, "/joints/target"),
                                                      publish=(Float64, "/span/setpoint"))
        setpoint.publish(Float64(data=22.0))  # inside the widened domain only
        _, expected = span_to_joints(22.0, replace(MappingParams(), domain_lo=20.0), KinematicsParams())
        probe.spin_until(lambda: bool(joints) and joints[-1].position[0] == pytest.approx(expected.shoulder),
                         timeout=10.0)
        assert list(joints[-1].position) == pytest.approx(list(expected.angles), abs=1e-12)
        assert not supervisor.dead()
    finally:
        codes = supervisor.stop_all(timeout=10.0)
    assert codes == {"inverse_kinematics": 0, "avian_mapping": 0, "span_command": 0}
