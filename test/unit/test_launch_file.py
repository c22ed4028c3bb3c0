"""launch/rig.launch.py against the real launch and launch_ros: it declares the description's arguments
and turns them into the nodes of :func:`~spanmorph_ros.graph.launch_adapter.launch_nodes`.

launch and launch_ros are not installable from PyPI: without them (as in the project's venv) this
module is skipped and test_graph_description.py covers the translation the file delegates to.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

pytest.importorskip("launch_ros", reason="launch/launch_ros not importable (not on PyPI; a ROS install has "
                                         "them): the launch file's translation is tested without them")

from launch import LaunchContext
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node

from spanmorph_ros.graph.launch_adapter import launch_arguments, launch_nodes, on_node_exit

LAUNCH_FILE = Path(__file__).resolve().parents[2] / "launch" / "rig.launch.py"


def description():
    spec = importlib.util.spec_from_file_location("rig_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def test_the_launch_file_declares_every_argument_with_its_description_and_choices():
    declared = [e for e in description().entities if isinstance(e, DeclareLaunchArgument)]
    wanted = launch_arguments()
    assert [d.name for d in declared] == [w["name"] for w in wanted]
    for d, w in zip(declared, wanted, strict=True):
        assert d.description.startswith(w["description"])
        assert d.choices == w["choices"]
        assert "".join(s.describe().strip("'") for s in d.default_value) == w["default_value"]


@pytest.mark.parametrize("values", [
    {},
    {"backend": "serial", "port": "/dev/ttyUSB7", "sim_time": "true"},
    {"record": "true", "bag": "/tmp/nowhere/bag",
     "set": "span_command:profile.kind:=sine 'span_command:profile.csv:=a b.csv'"},
])
def test_the_launch_file_starts_the_description_s_nodes_with_its_parameters(values):
    ld = description()
    context = LaunchContext()
    for d in ld.entities:
        if isinstance(d, DeclareLaunchArgument):
            context.launch_configurations[d.name] = values.get(d.name, "".join(
                s.perform(context) for s in d.default_value))
    opaque = next(e for e in ld.entities if isinstance(e, OpaqueFunction))
    nodes = opaque.execute(context)
    wanted = launch_nodes(values)
    assert len(nodes) == len(wanted) and all(isinstance(n, Node) for n in nodes)
    for node, want in zip(nodes, wanted, strict=True):
        assert (node.node_package, node.node_executable) == (want["package"], want["executable"])
        node._perform_substitutions(context)  # what Node.execute does first: name, params files
        assert node.node_name == "/" + want["name"]  # fully qualified: its values are not under /**
        files = node._Node__expanded_parameter_arguments  # [(path, is_file)], as passed to --params-file
        assert all(is_file for _, is_file in files)
        paths = [path for path, _ in files]
        own = [p for p in want["parameters"] if isinstance(p, dict)]
        assert paths[:len(paths) - len(own)] == [p for p in want["parameters"] if isinstance(p, str)]
        for path, values in zip(paths[len(paths) - len(own):], own, strict=True):  # read last, typed as given
            assert yaml.safe_load(Path(path).read_text()) == {node.node_name: {"ros__parameters": values}}


def test_a_node_that_stopped_cleanly_shuts_the_launch_down():
    event = SimpleNamespace(process_name="span_command-7", returncode=0)
    actions = on_node_exit(event, SimpleNamespace(is_shutdown=False))
    assert [type(a) for a in actions] == [Shutdown]
    assert on_node_exit(event, SimpleNamespace(is_shutdown=True)) is None
