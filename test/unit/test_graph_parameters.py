"""No setting is silently ignored: `spanmorph bringup` (and rig.launch.py, from the same description)
refuses, before any node starts, every params-file key and every --set that no node of the graph
takes, or whose value is not of the parameter's type and range, with one line naming the file (or
--set), node and key and the closest valid name, exit 2.

Each bringup case runs the CLI's ``main()`` in-process with its argv; the supervisor's ``Popen``
and bringup's ``wait_up`` are replaced by traps, so a case that got as far as starting a node fails.
The node-side check (a node built in-process) is in test/graph/test_node_parameters.py.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

import pytest

from spanmorph_ros.cli import bringup, main
from spanmorph_ros.config_files import default_config
from spanmorph_ros.graph import supervisor
from spanmorph_ros.graph.description import GraphError, build_graph, parameter_values, parse_launch
from spanmorph_ros.graph.launch_adapter import launch_nodes
from spanmorph_ros.graph.parameters import (
    BUILTINS,
    FIXED,
    NODE_PARAMETERS,
    closest,
    reaches,
    rig_names,
)

SECTION = "{node}:\n  ros__parameters:\n{body}"
FILES = {
    "typo_node": SECTION.format(node="joint_pid_shouldr", body="    pid.kp: 3.0\n"),
    "slash_typo_node": SECTION.format(node="/avian_maping", body="    geometry.a1: 0.24\n"),
    "glob_node": SECTION.format(node="joint_pid_*", body="    pid.kp: 3.0\n"),
    "ns_node": SECTION.format(node="/rig/joint_pid_shoulder", body="    pid.kp: 3.0\n"),
    "int_node": SECTION.format(node="1", body="    pid.kp: 3.0\n"),
    "typo_key": SECTION.format(node="joint_pid_shoulder", body="    pid:\n      kpp: 3.0\n"),
    "typo_dotted_key": SECTION.format(node="joint_pid_elbow", body="    pid.kd_: 0.1\n"),
    "wild_typo": SECTION.format(node="/**", body="    pid_kp: 3.0\n"),
    "star_typo": SECTION.format(node="/*", body="    geometry.a4: 0.1\n"),
    "deep_typo": SECTION.format(node="/**/span_command", body="    publish_rat: 20.0\n"),
    "other_node_key": SECTION.format(node="span_command", body="    pid.kp: 3.0\n"),
    "section_as_value": SECTION.format(node="joint_pid_shoulder", body="    pid: 3.0\n"),
    "qos": SECTION.format(node="/**", body="    qos_overrides:\n      /joints/state:\n        subscription:\n"
                                           "          depth: 5\n"),
    "bad_type": SECTION.format(node="joint_pid_shoulder", body="    pid.kp: abc\n"),
    "bad_quoted": SECTION.format(node="joint_pid_shoulder", body="    pid.kp: '10'\n"),
    "bad_range": SECTION.format(node="joint_pid_shoulder", body="    pid.kp: -1\n"),
    "bad_nan": SECTION.format(node="/**", body="    geometry.a1: .nan\n"),
    "bad_null": SECTION.format(node="joint_pid_shoulder", body="    pid.kp:\n"),
    "bad_bool": SECTION.format(node="/**", body="    use_sim_time: 1\n"),
    "bad_choice": SECTION.format(node="span_command", body="    profile.kind: sinus\n"),
    "bad_int": SECTION.format(node="valve_driver", body="    sample_rate: 100.5\n"),
    "bad_list": SECTION.format(node="/**", body="    geometry.shoulder_range: [0.0, 1.0, 2.0]\n"),
    "bad_list_item": SECTION.format(node="/**", body="    geometry.shoulder_range: [0.0, x]\n"),
    "joint_conflict": SECTION.format(node="/**", body="    joint: elbow\n"),
    "backend_conflict": SECTION.format(node="valve_driver", body="    backend: serial\n"),
    "value_and_section": SECTION.format(node="joint_pid_shoulder", body="    pid: 3\n    pid.kp: 1.0\n"),
    "twice": SECTION.format(node="joint_pid_shoulder", body="    pid.kp: 1.0\n    pid: {kp: 2.0}\n"),
    "repeated": SECTION.format(node="joint_pid_shoulder", body="    pid:\n      kp: 1.0\n      kp: 2.0\n"),
    "syntax": "/**:\n  ros__parameters:\n    geometry: {a: 1\n  x: [\n",
    "syntax_tab": "/**:\n\tros__parameters: {}\n",
    "empty": "",
    "comments": "# gains go here\n",
    "no_params": "/**:\n  ros__parameters:\n",
    "no_params_two": "/**:\n  ros__parameters: {}\nspan_command:\n  ros__parameters:\n",
    "list": "- 1\n",
    "scalar": "joint_pid_shoulder\n",
    "no_ros_parameters": "joint_pid_shoulder:\n  pid.kp: 3.0\n",
    "ros_parameters_list": "joint_pid_shoulder:\n  ros__parameters: [1, 2]\n",
    "extra": "joint_pid_shoulder:\n  ros__parameters: {pid.kp: 3.0}\n  pid.ki: 1.0\n",
    "nested_ns": "/**:\n  joint_pid_shoulder:\n    ros__parameters: {pid.kp: 3.0}\n",
    "nul": "a\0b: 1\n",
}
"""Params files the cases name by placeholder ``{name}``; ``{binary}``, ``{dir}``, ``{missing}``, ``{rig}``
(the default rig YAML with one typo) and ``{bag}`` (an existing folder) are made too."""

P = "{typo_node}"
CASES = [
    # --set: node, name, value
    ("set-kp-abc", "--set joint_pid_shoulder:pid.kp:=abc",
     "set joint_pid_shoulder:pid.kp:=abc: pid.kp: expected a number, got 'abc'"),
    ("set-kp-quoted-abc", "--set 'joint_pid_shoulder:pid.kp:=\"abc\"'",
     "set joint_pid_shoulder:pid.kp:=\"abc\": pid.kp: expected a number, got 'abc'"),
    ("set-kp-quoted-number", "--set \"joint_pid_shoulder:pid.kp:='12'\"",
     "set joint_pid_shoulder:pid.kp:='12': pid.kp: expected a number, got '12'"),
    ("set-kp-empty", "--set joint_pid_shoulder:pid.kp:=",
     "set joint_pid_shoulder:pid.kp:=: empty value; allowed a YAML value, e.g. '' for an empty string"),
    ("set-kp-blank", "--set 'joint_pid_shoulder:pid.kp:= '",
     "set joint_pid_shoulder:pid.kp:= : empty value; allowed a YAML value, e.g. '' for an empty string"),
    ("set-csv-empty", "--set span_command:profile.csv:=",
     "set span_command:profile.csv:=: empty value; allowed a YAML value, e.g. '' for an empty string"),
    ("set-list-unclosed", "--set 'joint_pid_shoulder:geometry.shoulder_range:=[1,2'",
     "set joint_pid_shoulder:geometry.shoulder_range:=[1,2: not a YAML value (expected ',' or ']', but got "
     "'<stream end>', at character 5)"),
    ("set-map-unclosed", "--set 'span_command:profile.kind:={a: 1'",
     "set span_command:profile.kind:={a: 1: not a YAML value (expected ',' or '}', but got '<stream end>', "
     "at character 6)"),
    ("set-kp-typo", "--set joint_pid_shoulder:pid.kpp:=3",
     "set joint_pid_shoulder:pid.kpp:=3: pid.kpp is not a parameter of joint_pid_shoulder; closest: pid.kp"),
    ("set-watchdog-typo", "--set joint_pid_elbow:watchdog_timout:=0.2",
     "set joint_pid_elbow:watchdog_timout:=0.2: watchdog_timout is not a parameter of joint_pid_elbow; "
     "closest: watchdog_timeout"),
    ("set-other-node-param", "--set span_command:pid.kp:=3",
     "set span_command:pid.kp:=3: pid.kp is not a parameter of span_command but of joint_pid_shoulder, "
     "joint_pid_elbow; closest: profile.loop"),
    ("set-qos", "--set joint_pid_shoulder:qos_overrides./joints/state.subscription.depth:=5",
     "set joint_pid_shoulder:qos_overrides./joints/state.subscription.depth:=5: qos_overrides./joints/state."
     "subscription.depth is not a parameter of joint_pid_shoulder; no node here has QoS overrides (rclpy "
     "declares them only for qos_overriding_options)"),
    ("set-node-typo", "--set joint_pid_shouldr:pid.kp:=3",
     "set joint_pid_shouldr:pid.kp:=3: unknown node joint_pid_shouldr; closest: joint_pid_shoulder"),
    ("set-node-absolute", "--set /span_command:publish_rate:=20",
     "set /span_command:publish_rate:=20: unknown node /span_command; closest: span_command"),
    ("set-node-module", "--set joint_pid:pid.kp:=3",
     "set joint_pid:pid.kp:=3: unknown node joint_pid; closest: joint_pid_elbow"),
    ("set-recorder-not-recording", "--set recorder:all_topics:=false",
     "set recorder:all_topics:=false: unknown node recorder (it runs only with record)"),
    ("set-serial-param-on-sim", "--set valve_driver:serial.port:=/dev/ttyUSB0",
     "set valve_driver:serial.port:=/dev/ttyUSB0: serial.port is a parameter of valve_driver only with "
     "backend serial (this graph: sim)"),
    ("set-plant-param-on-serial", "--serial /dev/ttyUSB7 --set valve_driver:plant.supply_pressure:=3e5",
     "set valve_driver:plant.supply_pressure:=3e5: plant.supply_pressure is a parameter of valve_driver only "
     "with backend sim (this graph: serial)"),
    ("set-backend", "--set valve_driver:backend:=serial",
     "set valve_driver:backend:=serial: backend: 'serial' conflicts with 'sim' for valve_driver, set by the "
     "graph's backend argument"),
    ("set-joint", "--set joint_pid_elbow:joint:=shoulder",
     "set joint_pid_elbow:joint:=shoulder: joint: 'shoulder' conflicts with 'elbow' for joint_pid_elbow, set "
     "by the node's name"),
    ("set-kp-negative", "--set joint_pid_shoulder:pid.kp:=-1",
     "set joint_pid_shoulder:pid.kp:=-1: pid.kp: -1.0 is out of range; allowed [0, 1000] V/rad"),
    ("set-kp-huge", "--set joint_pid_shoulder:pid.kp:=1e9",
     "set joint_pid_shoulder:pid.kp:=1e9: pid.kp: 1000000000.0 is out of range; allowed [0, 1000] V/rad"),
    ("set-kp-nan", "--set joint_pid_shoulder:pid.kp:=nan",
     "set joint_pid_shoulder:pid.kp:=nan: pid.kp: NaN is not allowed; allowed [0, 1000] V/rad"),
    ("set-kp-inf", "--set joint_pid_shoulder:pid.kp:=.inf",
     "set joint_pid_shoulder:pid.kp:=.inf: pid.kp: inf is out of range; allowed [0, 1000] V/rad"),
    ("set-kp-bool", "--set joint_pid_shoulder:pid.kp:=true",
     "set joint_pid_shoulder:pid.kp:=true: pid.kp: expected a number, got True"),
    ("set-kp-list", "--set joint_pid_shoulder:pid.kp:=[1]",
     "set joint_pid_shoulder:pid.kp:=[1]: pid.kp: expected a number, got [1]"),
    ("set-kp-mapping", "--set 'joint_pid_shoulder:pid.kp:={a: 1}'",
     "set joint_pid_shoulder:pid.kp:={a: 1}: pid.kp: expected a number, got {'a': 1}"),
    ("set-kp-null", "--set joint_pid_shoulder:pid.kp:=~",
     "set joint_pid_shoulder:pid.kp:=~: pid.kp: expected a number, got None"),
    ("set-int-float", "--set valve_driver:sample_rate:=100.5",
     "set valve_driver:sample_rate:=100.5: sample_rate: expected an integer, got 100.5"),
    ("set-choice", "--set span_command:profile.kind:=sinus",
     "set span_command:profile.kind:=sinus: profile.kind: 'sinus' is not allowed; allowed one of hold, step, "
     "ramp, sine, csv"),
    ("set-string-number", "--set span_command:profile.csv:=123",
     "set span_command:profile.csv:=123: profile.csv: expected a string, got 123"),
    ("set-bool-int", "--set joint_pid_shoulder:use_sim_time:=1",
     "set joint_pid_shoulder:use_sim_time:=1: use_sim_time: expected true or false, got 1"),
    ("set-list-length", "--set 'joint_pid_shoulder:geometry.shoulder_range:=[0, 1, 2]'",
     "set joint_pid_shoulder:geometry.shoulder_range:=[0, 1, 2]: geometry.shoulder_range: expected a list of "
     "2 values, got [0, 1, 2]"),
    ("set-list-range", "--set 'joint_pid_shoulder:geometry.shoulder_range:=[0, 4]'",
     "set joint_pid_shoulder:geometry.shoulder_range:=[0, 4]: geometry.shoulder_range[1]: 4.0 is out of "
     "range; allowed [-3.14159, 3.14159] rad"),
    ("set-no-node", "--set pid.kp:=3", "set 'pid.kp:=3': expected NODE:PARAM:=VALUE"),
    ("set-no-assign", "--set joint_pid_shoulder:pid.kp=3",
     "set 'joint_pid_shoulder:pid.kp=3': expected NODE:PARAM:=VALUE"),
    ("set-no-param", "--set joint_pid_shoulder::=3",
     "set 'joint_pid_shoulder::=3': expected NODE:PARAM:=VALUE"),
    ("set-empty-item", "--set ''", "set '': expected NODE:PARAM:=VALUE"),
    # params files: sections and keys
    ("file-node-typo", "--params {typo_node}",
     "{typo_node}: no node joint_pid_shouldr in the graph; closest: joint_pid_shoulder"),
    ("file-node-typo-slash", "--params {slash_typo_node}",
     "{slash_typo_node}: no node avian_maping in the graph; closest: avian_mapping"),
    ("file-node-glob", "--params {glob_node}",
     "{glob_node}: joint_pid_*: not a node name (rcl refuses it; allowed NODE, /NODE, /**, /*, /**/NODE); "
     "closest node: joint_pid_elbow"),
    ("file-node-namespace", "--params {ns_node}",
     "{ns_node}: no node rig/joint_pid_shoulder in the graph; closest: joint_pid_shoulder"),
    ("file-node-number", "--params {int_node}",
     "{int_node}: 1: not a node name (rcl refuses it; allowed NODE, /NODE, /**, /*, /**/NODE); closest node: "
     "valve_driver"),
    ("file-key-typo", "--params {typo_key}",
     "{typo_key}: joint_pid_shoulder: pid.kpp: not a parameter of node joint_pid_shoulder; closest: pid.kp"),
    ("file-dotted-key-typo", "--params {typo_dotted_key}",
     "{typo_dotted_key}: joint_pid_elbow: pid.kd_: not a parameter of node joint_pid_elbow; closest: pid.kd"),
    ("file-wildcard-key-typo", "--params {wild_typo}",
     "{wild_typo}: /**: pid_kp: not a parameter of any node of the graph; closest: pid.kp"),
    ("file-star-key-typo", "--params {star_typo}",
     "{star_typo}: /*: geometry.a4: not a parameter of any node of the graph; closest: geometry.a3"),
    ("file-deep-key-typo", "--params {deep_typo}",
     "{deep_typo}: /**/span_command: publish_rat: not a parameter of node span_command; closest: "
     "publish_rate"),
    ("file-other-node-key", "--params {other_node_key}",
     "{other_node_key}: span_command: pid.kp: not a parameter of node span_command but of "
     "joint_pid_shoulder, joint_pid_elbow; closest: profile.loop"),
    ("file-section-as-value", "--params {section_as_value}",
     "{section_as_value}: joint_pid_shoulder: pid: not a parameter of node joint_pid_shoulder; closest: "
     "pid.kp"),
    ("file-qos", "--params {qos}",
     "{qos}: /**: qos_overrides./joints/state.subscription.depth: not a parameter of any node of the graph; "
     "no node here has QoS overrides (rclpy declares them only for qos_overriding_options)"),
    ("file-rig-typo", "--config {rig}",
     "{rig}: /**: geomtry.a1: not a parameter of any node of the graph; closest: geometry.a1"),
    ("file-type", "--params {bad_type}",
     "{bad_type}: joint_pid_shoulder: pid.kp: expected a number, got 'abc'"),
    ("file-quoted-number", "--params {bad_quoted}",
     "{bad_quoted}: joint_pid_shoulder: pid.kp: expected a number, got '10'"),
    ("file-range", "--params {bad_range}",
     "{bad_range}: joint_pid_shoulder: pid.kp: -1.0 is out of range; allowed [0, 1000] V/rad"),
    ("file-nan", "--params {bad_nan}",
     "{bad_nan}: /**: geometry.a1: NaN is not allowed; allowed [0.001, 10] m"),
    ("file-null", "--params {bad_null}",
     "{bad_null}: joint_pid_shoulder: pid.kp: expected a number, got None"),
    ("file-bool", "--params {bad_bool}",
     "{bad_bool}: /**: use_sim_time: expected true or false, got 1"),
    ("file-choice", "--params {bad_choice}",
     "{bad_choice}: span_command: profile.kind: 'sinus' is not allowed; allowed one of hold, step, ramp, "
     "sine, csv"),
    ("file-int", "--params {bad_int}",
     "{bad_int}: valve_driver: sample_rate: expected an integer, got 100.5"),
    ("file-list-length", "--params {bad_list}",
     "{bad_list}: /**: geometry.shoulder_range: expected a list of 2 values, got [0.0, 1.0, 2.0]"),
    ("file-list-item", "--params {bad_list_item}",
     "{bad_list_item}: /**: geometry.shoulder_range[1]: expected a number, got 'x'"),
    ("file-joint", "--params {joint_conflict}",
     "{joint_conflict}: /**: joint: 'elbow' conflicts with 'shoulder' for joint_pid_shoulder, set by the "
     "node's name"),
    ("file-backend", "--params {backend_conflict}",
     "{backend_conflict}: valve_driver: backend: 'serial' conflicts with 'sim' for valve_driver, set by the "
     "graph's backend argument"),
    ("file-value-and-section", "--params {value_and_section}",
     "{value_and_section}: joint_pid_shoulder: pid: is both a value and the section of pid.kp"),
    ("file-given-twice", "--params {twice}",
     "{twice}: joint_pid_shoulder: pid.kp: given twice (as a dotted name and in a section)"),
    # params files: the file itself
    ("file-yaml-syntax", "--params {syntax}",
     "{syntax}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ("file-yaml-tab", "--params {syntax_tab}",
     "{syntax_tab}:2:1: YAML syntax error: found character '\\t' that cannot start any token"),
    ("config-yaml-syntax", "--config {syntax}",
     "{syntax}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ("file-repeated-key", "--params {repeated}", "{repeated}:5:7: YAML syntax error: repeated key 'kp'"),
    ("file-empty", "--params {empty}",
     "{empty}: empty file: no parameters at all; allowed a mapping of node names to {ros__parameters: ...}"),
    ("config-empty", "--config {empty}",
     "{empty}: empty file: no parameters at all; allowed a mapping of node names to {ros__parameters: ...}"),
    ("config-comments-only", "--config {comments}",
     "{comments}: empty file: no parameters at all; allowed a mapping of node names to "
     "{ros__parameters: ...}"),
    ("config-no-parameters", "--config {no_params}",
     "{no_params}: no parameters at all: the nodes would run on their built-in defaults, not a rig's"),
    ("file-no-parameters", "--params {no_params_two}",
     "{no_params_two}: no parameters at all: the nodes would run on their built-in defaults, not a rig's"),
    ("file-list", "--params {list}",
     "{list}: <file>: expected a mapping of node names to {ros__parameters: ...}"),
    ("file-scalar", "--params {scalar}",
     "{scalar}: <file>: expected a mapping of node names to {ros__parameters: ...}"),
    ("file-no-ros-parameters", "--params {no_ros_parameters}",
     "{no_ros_parameters}: joint_pid_shoulder: expected a 'ros__parameters' mapping"),
    ("file-ros-parameters-list", "--params {ros_parameters_list}",
     "{ros_parameters_list}: joint_pid_shoulder: expected a 'ros__parameters' mapping"),
    ("file-beside-ros-parameters", "--params {extra}",
     "{extra}: joint_pid_shoulder: unexpected pid.ki beside ros__parameters (nested namespaces are not "
     "supported: name the node /NAMESPACE/NODE)"),
    ("file-nested-namespace", "--params {nested_ns}",
     "{nested_ns}: /**: expected a 'ros__parameters' mapping"),
    ("file-nul", "--params {nul}",
     "{nul}: not a text file (character 0x00 at offset 1); allowed a ROS params YAML file"),
    ("file-binary", "--params {binary}",
     "{binary}: not a text file (byte 0xca at offset 0 is not UTF-8); allowed a ROS params YAML file"),
    ("file-dir", "--params {dir}", "{dir}: is a directory; allowed a ROS params YAML file"),
    ("file-missing", "--params {missing}", "params file {missing} does not exist"),
    ("file-empty-path", "--params ''", "params: an empty path is not allowed; give a params file"),
    # options this graph would not use, or out of range
    ("rate-without-sim-time", "--rate 2", "rate: 2 applies only with sim_time"),
    ("rate-zero", "--sim-time --rate 0", "rate: 0.0 is out of range; allowed [0.25, 100]"),
    ("rate-negative", "--sim-time --rate -1", "rate: -1.0 is out of range; allowed [0.25, 100]"),
    ("rate-huge", "--sim-time --rate 1000", "rate: 1000.0 is out of range; allowed [0.25, 100]"),
    ("rate-nan", "--sim-time --rate nan", "rate: NaN is not allowed; allowed [0.25, 100]"),
    ("rate-inf", "--sim-time --rate inf", "rate: inf is out of range; allowed [0.25, 100]"),
    ("rate-too-slow", "--sim-time --rate 0.1", "rate: 0.1 is out of range; allowed [0.25, 100]"),
    ("port-without-serial", "--port /dev/ttyUSB0", "port: /dev/ttyUSB0 applies only with backend serial"),
    ("bag-without-record", "--bag {tmp}/new_bag", "bag: {tmp}/new_bag applies only with record"),
    ("bag-exists", "--record --bag {bag}", "bag folder {bag} already exists"),
]
"""(id, bringup argv with placeholders, the error after ``spanmorph bringup: error: ``)."""

ARGPARSE_CASES = [
    ("duration-negative", "--duration -1",
     "argument --duration: -1 is not in the allowed range [0.1, inf] s"),
    ("duration-zero", "--duration 0", "argument --duration: 0 is not in the allowed range [0.1, inf] s"),
    ("duration-nan", "--duration nan", "argument --duration: nan is not in the allowed range [0.1, inf] s"),
    ("duration-inf", "--duration inf", "argument --duration: inf is not in the allowed range [0.1, inf] s"),
    ("duration-word", "--duration soon",
     "argument --duration: 'soon' is not a number; allowed [0.1, inf] s"),
    ("rate-word", "--sim-time --rate fast", "argument --rate: invalid float value: 'fast'"),
    ("bag-empty", "--record --bag ''",
     "argument --bag: an empty path is not allowed; give a file or folder name"),
    ("config-empty-path", "--config ''",
     "argument --config: an empty path is not allowed; give a file or folder name"),
    ("log-dir-empty", "--log-dir ''",
     "argument --log-dir: an empty path is not allowed; give a file or folder name"),
    ("backend-bogus", "--backend bogus",
     "argument --backend: invalid choice: 'bogus' (choose from 'sim', 'serial')"),
    ("discovery-bogus", "--discovery-range WIDE",
     "argument --discovery-range: invalid choice: 'WIDE' (choose from 'LOCALHOST', 'SUBNET', "
     "'SYSTEM_DEFAULT', 'OFF')"),
]
"""(id, argv, the error after ``spanmorph bringup: error: ``): refused by the option parser."""


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, str]:
    """Placeholder -> path of every file the cases name."""
    paths = {name: tmp_path / f"{name}.yaml" for name in FILES}
    for name, text in FILES.items():
        paths[name].write_text(text)
    paths["binary"] = tmp_path / "binary.yaml"
    paths["binary"].write_bytes(bytes([0xCA, 0xFE, 0xBA, 0xBE, 0, 1]))
    paths["dir"] = tmp_path / "folder"
    paths["dir"].mkdir()
    paths["missing"] = tmp_path / "missing.yaml"
    paths["rig"] = tmp_path / "rig.yaml"
    paths["rig"].write_text(default_config().read_text().replace("    geometry:\n", "    geomtry:\n", 1))
    paths["bag"] = tmp_path / "bag"
    paths["bag"].mkdir()
    return {"{" + name + "}": str(path) for name, path in paths.items()} | {"{tmp}": str(tmp_path)}


def fill(text: str, files: dict[str, str]) -> str:
    for placeholder, path in files.items():
        text = text.replace(placeholder, path)
    return text


@pytest.fixture()
def no_start(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """Traps in place of the supervisor's ``Popen`` and bringup's ``wait_up``: what they were asked to run."""
    started: list[list[str]] = []

    def popen(command: list[str], *args: object, **kwargs: object) -> None:
        started.append(list(command))
        raise AssertionError(f"a node was started: {command}")

    def wait_up(*args: object, **kwargs: object) -> None:
        started.append(["wait_up"])
        raise AssertionError("bringup went on to wait for nodes")

    monkeypatch.setattr(supervisor.subprocess, "Popen", popen)
    monkeypatch.setattr(bringup, "wait_up", wait_up)
    return started


def run_bringup(argv: str, files: dict[str, str]) -> int:
    return main(["bringup", *(fill(a, files) for a in shlex.split(argv))])


@pytest.mark.parametrize(("argv", "expected"),
                         [pytest.param(a, e, id=i) for i, a, e in CASES + ARGPARSE_CASES])
def test_bringup_refuses_a_bad_setting_in_one_line_before_any_node_starts(argv, expected, files, no_start,
                                                                          capsys):
    assert run_bringup(argv, files) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == "spanmorph bringup: error: " + fill(expected, files) + "\n"
    assert no_start == []


def test_the_cases_are_distinct():
    ids = [i for i, _, _ in CASES + ARGPARSE_CASES]
    assert len(set(ids)) == len(ids) and len({a for _, a, _ in CASES + ARGPARSE_CASES}) == len(ids)


def _launch_values(argv: str, files: dict[str, str]) -> dict[str, str]:
    """The launch arguments of a bringup argv (only the options the CASES use)."""
    flags = {"--sim-time": ("sim_time", "true"), "--record": ("record", "true")}
    words, out, sets, params = shlex.split(fill(argv, files)), {}, [], []
    while words:
        word = words.pop(0)
        if word in flags:
            out.__setitem__(*flags[word])
        elif word == "--serial":
            out.update(backend="serial", port=words.pop(0))
        elif word == "--set":
            sets.append(words.pop(0))
        elif word == "--params":
            params.append(words.pop(0))
        else:
            out[word[2:].replace("-", "_")] = words.pop(0)
    if sets:
        out["set"] = shlex.join(sets)
    if params:
        out["params"] = shlex.join(params)
    return out


LAUNCH_SKIP = {"file-empty-path"}
"""Cases whose bringup argv has no launch spelling (launch's ``params:=''`` is no file at all)."""


@pytest.mark.parametrize(("argv", "expected"),
                         [pytest.param(a, e, id=i) for i, a, e in CASES if i not in LAUNCH_SKIP])
def test_the_launch_file_refuses_the_same_settings_with_the_same_line(argv, expected, files, no_start):
    with pytest.raises(GraphError) as exc:
        launch_nodes(_launch_values(argv, files))
    assert str(exc.value) == fill(expected, files)
    assert no_start == []


@pytest.mark.parametrize("argv", [
    "--set joint_pid_shoulder:pid.kp:=12",  # an integer for a float
    "--set joint_pid_shoulder:pid.kp:=1e1",  # rcl reads 1e1 as a float; so does the check
    "--set joint_pid_shoulder:pid.kp:=12.5 --set joint_pid_shoulder:pid.kp:=13",
    "--set \"span_command:profile.csv:=''\"",  # the empty string, written as YAML
    "--set 'span_command:profile.csv:=my profile.csv' --set span_command:profile.kind:=csv",
    "--set span_command:profile.kind:=sine --set joint_pid_elbow:geometry.elbow_range:=[-1,2]",
    "--set joint_pid_shoulder:joint:=shoulder --set valve_driver:backend:=sim",  # what the graph sets anyway
    "--set joint_pid_shoulder:use_sim_time:=false --set valve_driver:sim.seed:=7",
    "--serial /dev/ttyUSB7 --set valve_driver:serial.baudrate:=230400",
    "--record --set recorder:compression:=lz4 --set recorder:all_topics:=false "
    "--set recorder:topics:=/rig/raw",
    "--sim-time --rate 2.5", "--sim-time --rate 100", "--sim-time --rate 0.25", "--rate 1",
    "--serial /dev/ttyUSB7", "--duration 0.1",
])
def test_good_settings_pass(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a --record bag folder would go here
    parser = argparse.ArgumentParser(prog="spanmorph")
    bringup.register(parser.add_subparsers(dest="command"))
    graph = bringup.graph_for(parser.parse_args(["bringup", *shlex.split(argv)]))
    assert len(graph.nodes) == 8 if "--record" in argv else 7


def test_a_set_value_reaches_the_node_typed_as_rcl_would():
    graph = build_graph({"set": ["joint_pid_shoulder:pid.kp:=1e1", "span_command:profile.csv:=''"]})
    params = {n.name: n.params for n in graph.nodes}
    assert params["joint_pid_shoulder"]["pid.kp"] == "1e1" and params["span_command"]["profile.csv"] == "''"
    assert parameter_values(params["joint_pid_shoulder"])["pid.kp"] == 10.0
    assert parameter_values(params["span_command"])["profile.csv"] == ""


def test_what_this_graph_does_not_use_is_noted(files, tmp_path, capsys):
    serial = build_graph(parse_launch({"backend": "serial", "port": "/dev/ttyUSB7"}))
    assert serial.notes == (f"{default_config().resolve()}: /**: not used by this graph's nodes: plant.*",)
    recorder = tmp_path / "recorder.yaml"
    recorder.write_text(SECTION.format(node="recorder", body="    compression: lz4\n"))
    sim = build_graph(parse_launch({"params": str(recorder)}))
    assert sim.notes == (f"{recorder}: recorder: not used: recorder not started by this graph",)
    assert build_graph(parse_launch({"params": str(recorder), "record": "true",
                                     "bag": str(tmp_path / "b")})).notes == ()
    assert build_graph({}).notes == ()  # the default rig YAML on the sim: every key is used
    launch_nodes({"backend": "serial", "port": "/dev/ttyUSB7"})
    assert capsys.readouterr().err == f"[rig.launch.py] note: {serial.notes[0]}\n"


@pytest.mark.parametrize(("section", "node", "hit"), [
    ("/**", "valve_driver", True), ("/*", "valve_driver", True), ("valve_driver", "valve_driver", True),
    ("/valve_driver", "valve_driver", True), ("/**/valve_driver", "valve_driver", True),
    ("/*/valve_driver", "valve_driver", False), ("span_command", "valve_driver", False),
    ("/rig/valve_driver", "valve_driver", False), ("valve_driver/", "valve_driver", None),
    ("valve_*", "valve_driver", None), ("1", "valve_driver", None), ("", "valve_driver", None),
    ("valve driver", "valve_driver", None),
])
def test_a_section_reaches_the_nodes_rcl_gives_it_to(section, node, hit):
    assert reaches(section, node) is hit


def test_the_table_s_shared_names_and_built_ins():
    assert [p.name for p in BUILTINS] == ["use_sim_time", "start_type_description_service"]
    names = rig_names()
    assert {"plant.supply_pressure", "serial.port", "sim.seed", "pid.kp", "output"} <= names
    assert not any(n.startswith("qos_overrides") for n in names)
    assert set(FIXED) == {"backend", "joint"}
    driver = NODE_PARAMETERS["valve_driver"]
    assert "plant.supply_pressure" in driver.params("sim") and "serial.port" not in driver.params("sim")
    assert {"plant.supply_pressure", "serial.port"} <= set(driver.params())
    assert closest("pid.kpp", ["pid.kp", "pid.ki", "geometry.a1"]) == "pid.kp"


def test_bringup_prints_the_notes_before_it_starts_any_node(no_start, capsys):
    with pytest.raises(AssertionError, match="a node was started"):
        main(["bringup", "--serial", "/dev/ttyUSB7"])
    out = capsys.readouterr().out.splitlines()
    config = default_config().resolve()
    assert out[1] == f"[bringup] note: {config}: /**: not used by this graph's nodes: plant.*"
    assert len(no_start) == 1  # the trap stopped the first start, after the note


def test_the_dac_and_the_valve_centre_are_one_rig_wide_section():
    """Both backends (the board and the simulated plant) and joint_pid take the DAC and the centre
    from the one ``dac.*`` group; the plant has no DAC of its own and the PID no centre."""
    for backend in ("sim", "serial"):
        names = set(NODE_PARAMETERS["valve_driver"].params(backend))
        assert {"dac.bits", "dac.u_lo", "dac.u_hi", "dac.valve_centre"} <= names
        assert not [n for n in names if n.startswith("plant.") and ".dac." in n]
    pid = set(NODE_PARAMETERS["joint_pid"].params())
    assert "dac.valve_centre" in pid and "pid.u_center" not in pid
    assert "plant.shoulder.valve.u_centre" in rig_names()  # the simulated spool's null: a model fact
