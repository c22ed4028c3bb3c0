"""The parameter table (spanmorph_ros.graph.parameters) is what the nodes declare: each node is built
in-process and its declared names and types must equal the table's, so the table cannot drift; and
a node refuses an override that none of its parameters takes (check_overrides)."""

from __future__ import annotations

import os
import typing
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.graph.description import CONTAINER
from spanmorph_ros.graph.parameters import BACKEND_PARAMETERS, NODE_PARAMETERS, Param, check_overrides
from spanmorph_ros.nodes.avian_mapping import AvianMapping
from spanmorph_ros.nodes.inverse_kinematics import InverseKinematics
from spanmorph_ros.nodes.joint_pid import JointPid
from spanmorph_ros.nodes.potentiometer_publisher import PotentiometerPublisher
from spanmorph_ros.nodes.recorder import Recorder
from spanmorph_ros.nodes.span_command import SpanCommand
from spanmorph_ros.nodes.valve_driver import ValveDriver
from spanmorph_ros.recording.options import RecordOptions
from spanmorph_ros.ros.params import bind, descriptor

NODES_DIR = Path(__file__).resolve().parents[2] / "spanmorph_ros" / "nodes"
SCALARS = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, str: Parameter.Type.STRING,
           bool: Parameter.Type.BOOL}
ARRAYS = {float: Parameter.Type.DOUBLE_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
          str: Parameter.Type.STRING_ARRAY, bool: Parameter.Type.BOOL_ARRAY}


def ros_type(param: Param) -> Parameter.Type:
    """The ROS type a field of this hint is declared with (ros.params: static types)."""
    if typing.get_origin(param.hint) is tuple:
        kinds = {a for a in typing.get_args(param.hint) if a is not Ellipsis}
        assert len(kinds) == 1, param
        return ARRAYS[kinds.pop()]
    return SCALARS[param.hint]


@pytest.fixture()
def build(ros, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[..., Node]]:
    """Nodes built in-process (in a scratch working directory), shut down and destroyed after the test."""
    monkeypatch.chdir(tmp_path)  # the recorder's default bag goes under bags/ here
    made: list[Node] = []

    def make(factory: Callable[..., Node], **kwargs: object) -> Node:
        made.append(factory(**kwargs))
        return made[-1]

    yield make
    for node in reversed(made):
        hook = getattr(node, "shutdown", None)
        if callable(hook):
            hook()
        node.destroy_node()


@pytest.fixture()
def pty_port() -> Iterator[str]:
    """A pseudo-terminal for the serial backend to open (nobody answers on it)."""
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(slave)
    os.close(master)


def test_the_table_has_every_node_module_and_every_backend():
    modules = {p.stem for p in NODES_DIR.glob("*.py") if p.stem not in ("__init__", CONTAINER)}
    assert set(NODE_PARAMETERS) == modules  # the container is no node: it runs these
    from spanmorph_ros.backends.base import BACKENDS

    assert set(BACKEND_PARAMETERS) == set(BACKENDS)


CASES = [
    ("span_command", lambda: (SpanCommand, {}), None),
    ("avian_mapping", lambda: (AvianMapping, {}), None),
    ("inverse_kinematics", lambda: (InverseKinematics, {}), None),
    ("joint_pid", lambda: (JointPid, {"parameter_overrides": [Parameter("joint", value="shoulder")]}), None),
    ("joint_pid", lambda: (JointPid, {"parameter_overrides": [Parameter("joint", value="elbow")]}), None),
    ("valve_driver", lambda: (ValveDriver, {}), "sim"),
    ("potentiometer_publisher", lambda: (PotentiometerPublisher, {}), None),
    ("recorder", lambda: (Recorder, {"defaults": RecordOptions(all_topics=True)}), None),
]


@pytest.mark.parametrize(("module", "factory", "backend"), CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_each_node_declares_exactly_the_table_s_parameters_with_its_types(build, module, factory, backend):
    cls, kwargs = factory()
    node = build(cls, **kwargs)
    table = NODE_PARAMETERS[module].params(backend)
    declared = node.get_parameters_by_prefix("")
    assert sorted(declared) == sorted(table)
    for name, param in table.items():
        assert node.get_parameter(name).type_ is ros_type(param), name


def test_the_serial_valve_driver_declares_the_serial_backend_s_parameters(build, pty_port):
    node = build(ValveDriver, parameter_overrides=[Parameter("backend", value="serial"),
                                                   Parameter("serial.port", value=pty_port)])
    table = NODE_PARAMETERS["valve_driver"].params("serial")
    assert sorted(node.get_parameters_by_prefix("")) == sorted(table)
    assert "plant.supply_pressure" not in table and "serial.port" in table
    for name, param in table.items():
        assert node.get_parameter(name).type_ is ros_type(param), name


QOS = "qos_overrides./joints/state.subscription.depth"


@pytest.mark.parametrize(("overrides", "key", "hint"), [
    pytest.param({"pid.kpp": 3.0}, "pid.kpp", "closest: pid.kp", id="typo"),
    pytest.param({"watchdog_timout": 0.2}, "watchdog_timout", "closest: watchdog_timeout",
                 id="typo-unprefixed"),
    pytest.param({"geometry": 0.2}, "geometry", "closest: geometry.a3", id="section-as-value"),
    pytest.param({QOS: 5}, QOS, "no node here has QoS overrides (rclpy declares them only for "
                 "qos_overriding_options)", id="qos-overrides"),
    pytest.param({"pid.kp": 3.0, "zz_unknown": 1, "aa_unknown": 2}, "aa_unknown",
                 "(also unknown: zz_unknown)", id="several"),
])
def test_a_node_refuses_an_override_it_does_not_declare(build, overrides, key, hint):
    node = build(JointPid, parameter_overrides=[Parameter("joint", value="shoulder"),
                                                *(Parameter(k, value=v) for k, v in overrides.items())])
    with pytest.raises(ConfigError) as exc:
        check_overrides(node)
    assert exc.value.key == key and exc.value.source == "parameters of node joint_pid"
    assert exc.value.problem.startswith("not a parameter of this node; ") and hint in exc.value.problem


def test_a_node_takes_its_own_parameters_and_the_rig_s_shared_ones(build, tmp_path):
    rig = Path(__file__).resolve().parents[2] / "config" / "rig_6bar_20_10.yaml"
    gains = tmp_path / "gains.yaml"
    gains.write_text("joint_pid_shoulder:\n  ros__parameters:\n    pid.kpp: 3.0\n")
    args = ["--ros-args", "-r", "__node:=joint_pid_shoulder", "--params-file", str(rig),
            "-p", "joint:=shoulder"]
    node = build(JointPid, cli_args=[*args, "-p", "use_sim_time:=false"])
    check_overrides(node)  # plant.* from /** is the valve driver's: let through
    assert "plant.supply_pressure" in node._parameter_overrides
    typo = build(JointPid, cli_args=[*args, "--params-file", str(gains)])
    with pytest.raises(ConfigError, match="^parameters of node joint_pid_shoulder: pid.kpp: not a parameter "
                                          "of this node; closest: pid.kp$"):
        check_overrides(typo)
    flag = build(JointPid, cli_args=[*args, "-p", "pid.kd_:=0.1"])  # -p, as ros2 run takes it
    with pytest.raises(ConfigError, match="pid.kd_: not a parameter of this node; closest: pid.kd$"):
        check_overrides(flag)


@pytest.mark.parametrize("module", sorted(NODE_PARAMETERS))
def test_binding_from_the_table_declares_what_the_node_declares(ros, module):
    """What each node's constructor will do once it binds from the table (``bind(node, *group, ...)``)."""
    table = NODE_PARAMETERS[module]
    node = Node(f"from_table_{module}", parameter_overrides=[Parameter("joint", value="shoulder"),
                                                             Parameter("all_topics", value=True)])
    try:
        for group in [*table.groups.values(), *table.backends.get("sim", {}).values()]:
            bind(node, *group)
        for p in table.singles.values():
            node.declare_parameter(p.name, p.default, descriptor(p.name, p.hint, p.spec))
        assert sorted(node.get_parameters_by_prefix("")) == sorted(table.params("sim"))
    finally:
        node.destroy_node()
