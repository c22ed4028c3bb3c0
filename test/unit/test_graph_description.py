"""One graph description, two front ends: `spanmorph bringup` and launch/rig.launch.py start the same
processes with the same parameters; the supervisor resolves executables as `ros2 run` does.

The launch side is the launch-free translation rig.launch.py hands to launch_ros
(spanmorph_ros.graph.launch_adapter); test_launch_file.py checks the file itself against real launch.
"""

from __future__ import annotations

import argparse
import os
import stat
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple

import pytest
import yaml
from ament_index_python.packages import get_package_prefix

from spanmorph_ros.cli import UsageError, bringup
from spanmorph_ros.config_files import PACKAGE, default_config
from spanmorph_ros.graph import GraphError, Supervisor, build_graph
from spanmorph_ros.graph.description import arguments, parse_launch
from spanmorph_ros.graph.launch_adapter import NodeExited, launch_arguments, launch_nodes, on_node_exit
from spanmorph_ros.graph.supervisor import executable
from spanmorph_ros.ros.dds import DISCOVERY_ENV

RIG = ["valve_driver", "potentiometer_publisher", "joint_pid_shoulder", "joint_pid_elbow",
       "inverse_kinematics", "avian_mapping", "span_command"]
EXES = ["valve_driver", "potentiometer_publisher", "joint_pid", "joint_pid", "inverse_kinematics",
        "avian_mapping", "span_command"]


class Started(NamedTuple):
    """One process as it would run: command up to --ros-args, node name, params files, its own values."""

    command: list[str]
    name: str
    files: list[str]
    values: dict[str, Any]


def bringup_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="spanmorph")
    bringup.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(["bringup", *argv])


def bringup_side(argv: list[str]) -> tuple[list[Started], str]:
    """What `spanmorph bringup ARGV` starts (the supervisor's command lines, its overlays read back)."""
    graph = bringup.graph_for(bringup_args(argv))
    sup = Supervisor()
    try:
        out = []
        for node in graph.nodes:
            cmd = sup.command(node, graph.params_files)
            ros = cmd.index("--ros-args")
            rest = cmd[ros + 1:]
            assert rest[:2] == ["-r", f"__node:={node.name}"]
            files = [rest[i + 1] for i, arg in enumerate(rest) if arg == "--params-file"]
            values = {}
            if Path(files[-1]).parent.name.startswith("spanmorph_params_"):  # the per-node overlay, read last
                overlay = yaml.safe_load(Path(files.pop()).read_text())
                values = overlay[node.name]["ros__parameters"]
            out.append(Started(cmd[:ros], node.name, files, values))
        return out, graph.discovery_range
    finally:
        sup.stop_all()


def launch_side(values: dict[str, str]) -> tuple[list[Started], str]:
    """What rig.launch.py hands launch_ros, its executable resolved as launch_ros does (ExecutableInPackage).

    launch_ros writes the dict as given (test_launch_file.py checks it): its values must be typed.
    """
    out, ranges = [], set()
    for kw in launch_nodes(values):
        assert kw["package"] == PACKAGE and kw["on_exit"] is on_node_exit and kw["output"] == "screen"
        assert kw["namespace"] == "/"  # launch_ros then writes the node's own values under its name
        params = kw["parameters"]
        files = [p for p in params if isinstance(p, str)]
        dicts = [p for p in params if isinstance(p, dict)]
        assert params == [*files, *dicts] and len(dicts) <= 1  # per-node values last, as bringup's overlay
        exe = str(Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / kw["executable"])
        out.append(Started([exe], kw["name"], files, {k: v for d in dicts for k, v in d.items()}))
        ranges.add(kw["additional_env"][DISCOVERY_ENV])
    assert len(ranges) == 1
    return out, ranges.pop()


@pytest.fixture()
def gains(tmp_path: Path) -> list[Path]:
    files = [tmp_path / "gains.yaml", tmp_path / "more gains.yaml"]
    for f in files:
        f.write_text("joint_pid_shoulder:\n  ros__parameters:\n    pid.kp: 10.0\n")
    return files


def cases(tmp: Path, gains: list[Path]) -> list[tuple[list[str], dict[str, str]]]:
    bag = str(tmp / "bag")
    return [
        ([], {}),
        (["--sim"], {"backend": "sim"}),
        (["--serial", "/dev/ttyUSB7"], {"backend": "serial", "port": "/dev/ttyUSB7"}),
        (["--backend", "serial", "--port", "/dev/ttyUSB7"], {"backend": "serial", "port": "/dev/ttyUSB7"}),
        (["--sim", "--record", "--bag", bag], {"record": "true", "bag": bag}),
        (["--sim-time", "--rate", "2.5"], {"sim_time": "true", "rate": "2.5"}),
        (["--sim", "--lockstep"], {"lockstep": "true"}),  # with --record, bringup also holds the start
        (["--params", str(gains[0]), "--params", str(gains[1])],
         {"params": f"{gains[0]} '{gains[1]}'"}),
        (["--set", "span_command:profile.kind:=sine", "--set", "joint_pid_shoulder:pid.kp:=12.5",
          "--set", "span_command:profile.csv:=my profile.csv"],
         {"set": "span_command:profile.kind:=sine joint_pid_shoulder:pid.kp:=12.5 "
                 "'span_command:profile.csv:=my profile.csv'"}),
        (["--config", str(gains[0]), "--discovery-range", "SUBNET", "--serial", "/dev/ttyS0", "--sim-time",
          "--record", "--bag", bag, "--set", "recorder:all_topics:=false"],
         {"config": str(gains[0]), "discovery_range": "SUBNET", "backend": "serial", "port": "/dev/ttyS0",
          "sim_time": "true", "record": "true", "bag": bag, "set": "recorder:all_topics:=false"}),
    ]


def test_bringup_and_launch_start_the_same_processes_with_the_same_parameters(tmp_path, gains):
    for argv, launch_values in cases(tmp_path, gains):
        assert bringup_side(argv) == launch_side(launch_values), argv


def test_the_processes_carry_what_the_arguments_ask(tmp_path, gains, monkeypatch):
    monkeypatch.delenv(DISCOVERY_ENV, raising=False)
    config = str(default_config().resolve())
    plain, discovery = launch_side({})
    assert [p.name for p in plain] == RIG and discovery == "LOCALHOST"
    prefix = Path(get_package_prefix(PACKAGE))
    assert [p.command for p in plain] == [[str(prefix / "lib" / PACKAGE / exe)] for exe in EXES]
    assert all(p.files == [config] for p in plain)
    assert plain[0].values == {"backend": "sim"} and plain[2].values == {"joint": "shoulder"}

    serial = {p.name: p.values for p in launch_side({"backend": "serial", "port": "/dev/ttyUSB7"})[0]}
    assert serial["valve_driver"] == {"backend": "serial", "serial.port": "/dev/ttyUSB7"}

    timed = {p.name: p.values for p in launch_side({"sim_time": "true", "rate": "2.5"})[0]}
    assert all(v["use_sim_time"] is True for v in timed.values())
    assert timed["valve_driver"] == {"backend": "sim", "use_sim_time": True, "sim.publish_clock": True,
                                     "sim.real_time_factor": 2.5}

    locked = {p.name: p.values for p in launch_side({"lockstep": "true"})[0]}
    assert all(v["use_sim_time"] is True for v in locked.values())
    assert locked["valve_driver"] == {"backend": "sim", "use_sim_time": True, "sim.publish_clock": True,
                                      "sim.real_time_factor": 1.0, "sim.lockstep": True}
    for name in ("span_command", "joint_pid_shoulder", "joint_pid_elbow", "potentiometer_publisher"):
        assert locked[name]["lockstep"] is True, name
    assert "lockstep" not in locked["avian_mapping"] and "lockstep" not in locked["inverse_kinematics"]
    ended = bringup.graph_for(bringup_args(["--lockstep", "--duration", "12.5"]))
    assert dict(ended.nodes[0].params)["sim.end_time"] == "12.5"  # --duration counts sim seconds
    held = bringup.graph_for(bringup_args(["--lockstep", "--record", "--bag", str(tmp_path / "b")]))
    assert dict(held.nodes[0].params)["sim.lockstep_hold"] == "true"  # released once the recorder is on

    recorded = launch_side({"record": "true", "bag": str(tmp_path / "bag")})[0]
    assert [p.name for p in recorded] == [*RIG, "recorder"]
    assert recorded[-1].values == {"output": str(tmp_path / "bag"), "all_topics": True}

    files = launch_side({"params": f"{gains[0]} '{gains[1]}'"})[0][0].files
    assert files == [config, str(gains[0]), str(gains[1])]

    overridden = {p.name: p.values for p in launch_side(
        {"set": "joint_pid_shoulder:pid.kp:=12.5 'span_command:profile.csv:=a b.csv' "
                "joint_pid_shoulder:pid.kp:=13"})[0]}
    assert overridden["joint_pid_shoulder"] == {"joint": "shoulder", "pid.kp": 13}  # the last one wins
    assert overridden["span_command"] == {"profile.csv": "a b.csv"}


def test_bringup_defaults_to_the_simulated_rig_and_keeps_its_shorthands():
    assert bringup_args([]).backend == "sim"
    args = bringup_args(["--serial", "/dev/ttyACM0"])
    assert (args.backend, args.port) == ("serial", "/dev/ttyACM0")
    with pytest.raises(SystemExit) as exc:  # one backend only
        bringup_args(["--sim", "--serial", "/dev/ttyACM0"])
    assert exc.value.code == 2


def test_both_refuse_the_same_bad_values(tmp_path, capsys):
    with pytest.raises(SystemExit):
        bringup_args(["--backend", "bogus"])
    assert "invalid choice: 'bogus'" in capsys.readouterr().err
    with pytest.raises(GraphError, match="backend: 'bogus' is not one of sim, serial"):
        launch_nodes({"backend": "bogus"})
    with pytest.raises(GraphError, match="record: 'yes' is not one of true, false"):
        launch_nodes({"record": "yes"})
    with pytest.raises(GraphError, match="rate: 'fast' is not a number"):
        launch_nodes({"rate": "fast"})
    (tmp_path / "bag").mkdir()
    bad = [
        (["--set", "nobody:x:=1"], {"set": "nobody:x:=1"}, "unknown node.*nobody"),
        (["--set", "span_command:x=1"], {"set": "span_command:x=1"}, "expected NODE:PARAM:=VALUE"),
        (["--params", str(tmp_path / "no.yaml")], {"params": str(tmp_path / "no.yaml")}, "does not exist"),
        (["--record", "--bag", str(tmp_path / "bag")], {"record": "true", "bag": str(tmp_path / "bag")},
         "already exists"),
        (["--set", "recorder:x:=1"], {"set": "recorder:x:=1"}, "unknown node.*recorder"),  # not recording
        (["--serial", "/dev/ttyS0", "--lockstep"],
         {"backend": "serial", "port": "/dev/ttyS0", "lockstep": "true"}, "lockstep: the simulated plant"),
        (["--lockstep", "--rate", "2"], {"lockstep": "true", "rate": "2"},
         "rate: 2 applies only without lockstep"),
    ]
    for argv, values, why in bad:
        with pytest.raises(UsageError, match=why):
            bringup.graph_for(bringup_args(argv))
        with pytest.raises(GraphError, match=why):
            launch_nodes(values)


def test_every_argument_has_a_description_and_the_launch_file_declares_each(monkeypatch):
    monkeypatch.setenv(DISCOVERY_ENV, "SUBNET")
    declared = {a["name"]: a for a in launch_arguments()}
    assert list(declared) == [a.name for a in arguments()]
    assert all(a["description"] and a["default_value"] is not None for a in declared.values())
    assert declared["backend"]["choices"] == ["sim", "serial"]
    assert declared["backend"]["default_value"] == "sim"
    assert declared["record"]["choices"] == declared["sim_time"]["choices"] == ["true", "false"]
    assert declared["discovery_range"]["default_value"] == "SUBNET"  # the environment's
    assert set(declared["discovery_range"]["choices"]) >= {"LOCALHOST", "SUBNET"}
    assert "space-separated" in declared["set"]["description"]
    for a in declared.values():  # each default is a valid value, as DeclareLaunchArgument demands
        assert a["choices"] is None or a["default_value"] in a["choices"]
    assert build_graph(parse_launch({a: d["default_value"] for a, d in declared.items()})).discovery_range \
        == "SUBNET"


def test_a_node_that_fails_fails_the_launch_unless_it_is_shutting_down():
    for code in (2, 1, -9):
        event = SimpleNamespace(process_name="valve_driver-1", returncode=code)
        with pytest.raises(NodeExited, match=f"valve_driver-1 exited with code {code}"):
            on_node_exit(event, SimpleNamespace(is_shutdown=False))
        assert on_node_exit(event, SimpleNamespace(is_shutdown=True)) is None
    # a clean exit (0) outside a shutdown stops the launch with exit 0: test_launch_file.py, with launch


def _fake_prefix(root: Path, with_exe: bool) -> Path:
    marker = root / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    if with_exe:
        exe = root / "lib" / PACKAGE / "valve_driver"
        exe.parent.mkdir(parents=True)
        exe.write_text("#!/bin/sh\n")
        exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return root


def test_the_supervisor_runs_the_executable_ros2_run_would(tmp_path, monkeypatch):
    venv = Path(get_package_prefix(PACKAGE))
    assert executable("joint_pid") == [str(venv / "lib" / PACKAGE / "joint_pid")]
    driver = bringup.graph_for(bringup_args([])).nodes[0]
    install = _fake_prefix(tmp_path / "install", with_exe=True)  # an install space ahead of the venv
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{install}{os.pathsep}{venv}")
    assert executable("valve_driver") == [str(install / "lib" / PACKAGE / "valve_driver")]
    sup = Supervisor()
    assert sup.command(driver, [tmp_path / "c.yaml"])[0] == str(install / "lib" / PACKAGE / "valve_driver")
    sup.stop_all()
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(_fake_prefix(tmp_path / "broken", with_exe=False)))
    with pytest.raises(FileNotFoundError, match="lacks node valve_driver"):
        executable("valve_driver")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "elsewhere"))  # not in the index
    assert executable("valve_driver")[1:] == ["-m", "spanmorph_ros.nodes.valve_driver"]
    monkeypatch.delenv("AMENT_PREFIX_PATH")
    assert executable("valve_driver")[1:] == ["-m", "spanmorph_ros.nodes.valve_driver"]


def test_composed_runs_the_same_nodes_in_one_container_and_launch_agrees(tmp_path, gains):
    from spanmorph_ros.nodes import rig_container

    bag = str(tmp_path / "bag")
    argv = ["--sim", "--lockstep", "--record", "--bag", bag, "--params", str(gains[0]), "--duration", "5",
            "--set", "span_command:profile.kind:=sine"]
    separate = bringup.graph_for(bringup_args(argv))
    composed = bringup.graph_for(bringup_args([*argv, "--composed"]))
    assert separate.container is None and composed.container is not None
    assert "--record" not in composed.container and "--bag" not in " ".join(composed.container)
    # from its options alone the container builds the rig's nodes as the processes would run them
    rebuilt = rig_container.graph_from(list(composed.container))
    assert rebuilt.nodes == tuple(n for n in separate.nodes if n.name != "recorder")
    assert rebuilt.params_files == separate.params_files
    assert dict(rebuilt.nodes[0].params)["sim.lockstep_hold"] == "true"  # bringup releases it, as ever
    sup = Supervisor()
    try:
        cli = [sup.command(n, separate.params_files) for n in separate.nodes if n.name != "recorder"]
        made = rig_container.node_args(rebuilt, tmp_path)
        assert [c[c.index("--ros-args"):-2] for c in cli] == [m[:-2] for m in made]  # all but the overlay
        for c, m in zip(cli, made, strict=True):
            assert yaml.safe_load(Path(c[-1]).read_text()) == yaml.safe_load(Path(m[-1]).read_text())
    finally:
        sup.stop_all()
    launched = launch_nodes({"lockstep": "true", "record": "true", "bag": bag, "params": str(gains[0]),
                             "set": "span_command:profile.kind:=sine", "composed": "true"})
    assert [k["executable"] for k in launched] == ["recorder", "rig_container"]
    assert launched[1]["arguments"] == list(build_graph(parse_launch(
        {"lockstep": "true", "params": str(gains[0]), "set": "span_command:profile.kind:=sine",
         "composed": "true"})).container)


def test_only_and_skip_split_the_rig_between_hosts():
    board = ["valve_driver", "potentiometer_publisher"]
    assert [n.name for n in build_graph({"only": board}).nodes] == board
    assert [n.name for n in build_graph({"skip": board}).nodes] == [n for n in RIG if n not in board]
    with pytest.raises(GraphError, match="'valve' is no node of the rig"):
        build_graph({"only": ["valve"]})
    with pytest.raises(GraphError, match="give one of them"):
        build_graph({"only": board, "skip": ["span_command"]})
    with pytest.raises(GraphError, match="no node of the rig is left"):
        build_graph({"skip": RIG})
    with pytest.raises(GraphError, match=r"unknown node span_command \(not started: only/skip\)"):
        build_graph({"only": board, "set": ["span_command:profile.kind:=sine"]})
    args = bringup_args(["--only", "valve_driver", "--only", "potentiometer_publisher"])
    assert [n.name for n in bringup.graph_for(args).nodes] == board
