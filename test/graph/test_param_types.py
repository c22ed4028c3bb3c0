"""Float parameters stay DOUBLE: integers are coerced at declaration and at run time, other types refused."""

from dataclasses import dataclass

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from spanmorph_ros.core.config import param
from spanmorph_ros.ros.params import bind


@dataclass(frozen=True)
class Gains:
    kp: float = param(2.0, "proportional gain", unit="V/rad", lo=0.0, hi=100.0)
    window: tuple[float, float] = param((0.0, 1.0), "time window", unit="s")
    bits: int = param(8, "DAC bits", lo=1, hi=16)


@pytest.fixture()
def make_node(ros):
    """Nodes built with the given command-line arguments, destroyed after the test."""
    nodes: list[Node] = []

    def make(*cli_args: str, name: str = "param_types") -> Node:
        nodes.append(Node(name, cli_args=list(cli_args) or None))
        return nodes[-1]

    yield make
    for n in nodes:
        n.destroy_node()


def _double(node: Node, name: str) -> float:
    p = node.get_parameter(name)
    assert p.type_ is Parameter.Type.DOUBLE
    assert node.describe_parameter(name).type == ParameterType.PARAMETER_DOUBLE
    return p.value


def test_an_integer_from_the_command_line_or_a_params_file_declares_a_double(make_node, tmp_path):
    yaml = tmp_path / "gains.yaml"
    yaml.write_text("/**:\n  ros__parameters:\n    pid:\n      kp: 4\n      window: [1, 3]\n      bits: 10\n")
    for args in (["--ros-args", "-p", "pid.kp:=4", "-p", "pid.window:=[1, 3]", "-p", "pid.bits:=10"],
                 ["--ros-args", "--params-file", str(yaml)]):
        node = make_node(*args)
        binding = bind(node, Gains, prefix="pid.")
        assert _double(node, "pid.kp") == 4.0
        window = node.get_parameter("pid.window")
        assert window.type_ is Parameter.Type.DOUBLE_ARRAY and list(window.value) == [1.0, 3.0]
        assert node.get_parameter("pid.bits").type_ is Parameter.Type.INTEGER  # int fields stay INTEGER
        assert binding.value == Gains(kp=4.0, window=(1.0, 3.0), bits=10)
        assert isinstance(binding.value.kp, float)


def test_an_integer_default_declares_a_double(make_node):
    node = make_node()
    binding = bind(node, Gains, prefix="pid.", defaults=Gains(kp=5))
    assert _double(node, "pid.kp") == 5.0 and binding.value.kp == 5.0


def test_a_string_override_for_a_float_is_refused_at_declaration(make_node):
    node = make_node("--ros-args", "-p", "pid.kp:=high")
    with pytest.raises(InvalidParameterTypeException, match="'pid.kp' to 'high' of type 'STRING'.*DOUBLE"):
        bind(node, Gains, prefix="pid.")


def test_set_parameters_coerces_integers_and_refuses_other_types(make_node):
    node = make_node()
    seen: list[Gains] = []
    binding = bind(node, Gains, prefix="pid.", on_change=seen.append)
    assert node.set_parameters([Parameter("pid.kp", Parameter.Type.INTEGER, 12)])[0].successful
    assert _double(node, "pid.kp") == 12.0 and binding.value.kp == 12.0 and seen[-1].kp == 12.0
    assert node.set_parameters([Parameter("pid.window", value=[2, 5])])[0].successful
    assert node.get_parameter("pid.window").type_ is Parameter.Type.DOUBLE_ARRAY
    assert binding.value.window == (2.0, 5.0)
    assert not node.set_parameters([Parameter("pid.kp", value=101)])[0].successful  # range still holds
    for bad, name in (("high", "STRING"), (True, "BOOL")):
        res = node.set_parameters([Parameter("pid.kp", value=bad)])[0]
        assert not res.successful
        assert res.reason == f"Wrong parameter type, expected 'Type.DOUBLE' got 'Type.{name}'"
    assert _double(node, "pid.kp") == 12.0 and binding.value.kp == 12.0
    assert not node.set_parameters([Parameter("pid.bits", value=9.0)])[0].successful  # no float -> int


def test_two_bindings_share_one_coercion_and_other_parameters_pass_through(make_node):
    node = make_node()
    first, second = bind(node, Gains, prefix="a."), bind(node, Gains, prefix="b.")
    node.declare_parameter("other", 1)
    results = node.set_parameters([Parameter("a.kp", value=3), Parameter("b.kp", value=4),
                                   Parameter("other", value=5)])
    assert all(r.successful for r in results)
    assert (first.value.kp, second.value.kp) == (3.0, 4.0)
    assert _double(node, "a.kp") == 3.0 and _double(node, "b.kp") == 4.0
    other = node.get_parameter("other")
    assert other.type_ is Parameter.Type.INTEGER and other.value == 5


def _call(executor: SingleThreadedExecutor, client, request, timeout: float = 10.0):
    assert client.wait_for_service(timeout_sec=timeout)
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done()
    return future.result()


def test_the_parameter_services_as_ros2_param_set_uses_them(make_node):
    node = make_node(name="param_services")
    binding = bind(node, Gains, prefix="pid.")
    caller = make_node(name="param_caller")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(caller)
    try:
        setter = caller.create_client(SetParameters, "/param_services/set_parameters")

        def set_one(name: str, **value: object) -> SetParametersResult:  # what `ros2 param set` sends
            msg = ParameterMsg(name=name, value=ParameterValue(**value))
            return _call(executor, setter, SetParameters.Request(parameters=[msg])).results[0]

        res = set_one("pid.kp", type=ParameterType.PARAMETER_INTEGER, integer_value=12)
        assert res.successful, res.reason
        res = set_one("pid.kp", type=ParameterType.PARAMETER_STRING, string_value="12")
        assert not res.successful and "expected 'Type.DOUBLE'" in res.reason
        res = set_one("pid.window", type=ParameterType.PARAMETER_INTEGER_ARRAY, integer_array_value=[2, 5])
        assert res.successful, res.reason
        assert binding.value.window == (2.0, 5.0)
        res = set_one("pid.window", type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.5, 1.5])
        assert res.successful, res.reason
        assert binding.value.window == (0.5, 1.5)

        getter = caller.create_client(GetParameters, "/param_services/get_parameters")
        kp, window = _call(executor, getter, GetParameters.Request(names=["pid.kp", "pid.window"])).values
        assert kp.type == ParameterType.PARAMETER_DOUBLE and kp.double_value == 12.0
        assert window.type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert list(window.double_array_value) == [0.5, 1.5]
        describer = caller.create_client(DescribeParameters, "/param_services/describe_parameters")
        desc = _call(executor, describer, DescribeParameters.Request(names=["pid.kp"])).descriptors[0]
        assert desc.type == ParameterType.PARAMETER_DOUBLE and not desc.dynamic_typing
        assert desc.floating_point_range[0].to_value == 100.0
        assert binding.value.kp == 12.0
    finally:
        executor.shutdown()

