"""The rig's node graph as data: its nodes, and the arguments that shape them.

One description for both front ends. ``spanmorph bringup`` makes an argparse option of each of
:func:`arguments` (``--sim-time`` for ``sim_time``), ``launch/rig.launch.py`` a
``DeclareLaunchArgument`` (``sim_time:=true``); both hand the values to :func:`build_graph`, so they
start the same nodes with the same params files and parameters. Building the graph needs no ROS.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import yaml

PACKAGE = "spanmorph_ros"
DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DEFAULT_DISCOVERY = "LOCALHOST"
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
"""The values rmw accepts for :data:`DISCOVERY_ENV`."""
BACKENDS = ("sim", "serial")
CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
DEFAULT_CONFIG = "rig_6bar_20_10.yaml"
BAG_DIR = Path("bags")
"""Where a recording goes without ``bag`` (a UTC-timestamped folder in it, relative to the cwd)."""


class GraphError(ValueError):
    """Argument values that describe no valid graph (a missing file, an unknown node...)."""


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph.

    Args:
        module: module under ``spanmorph_ros.nodes`` that has ``main()``, also the executable's name.
        name: ROS node name (``__node`` remap), which selects its section of the params file.
        params: parameters beyond the params files, as ``name: "value"`` strings (YAML scalars).
    """

    module: str
    name: str
    params: Mapping[str, str] = field(default_factory=dict)


Kind = Literal["text", "path", "flag", "number", "list"]
"""How an argument's value is typed: ``flag`` is a bool (launch: ``true``/``false``), ``number`` a
float, ``path`` a Path or None when empty, ``list`` a list of strings (launch: one shell-quoted,
space-separated string; bringup: the option repeated)."""


@dataclass(frozen=True)
class Argument:
    """One argument of the graph, as bringup's option and as the launch file's argument.

    Args:
        name: launch argument name; the bringup option is ``--name`` with ``-`` for ``_``.
        description: one line for ``--help`` and ``ros2 launch --show-args``.
        default: the default as a launch string (``""``: none).
        kind: how the value is typed (:data:`Kind`).
        choices: the allowed values, if restricted.
        metavar: the value's placeholder in ``--help``.
    """

    name: str
    description: str
    default: str = ""
    kind: Kind = "text"
    choices: tuple[str, ...] | None = None
    metavar: str | None = None

    @property
    def option(self) -> str:
        """The bringup option, e.g. ``--sim-time``."""
        return "--" + self.name.replace("_", "-")

    @property
    def launch_choices(self) -> tuple[str, ...] | None:
        """The values a launch string may take (a flag's are ``true`` and ``false``)."""
        return ("true", "false") if self.kind == "flag" else self.choices

    def parse(self, text: str) -> object:
        """A launch string -> the typed value :func:`build_graph` takes.

        Raises:
            GraphError: not one of the choices, or not a number.
        """
        if self.launch_choices is not None and text not in self.launch_choices:
            raise GraphError(f"{self.name}: {text!r} is not one of {', '.join(self.launch_choices)}")
        if self.kind == "flag":
            return text == "true"
        if self.kind == "number":
            try:
                return float(text)
            except ValueError:
                raise GraphError(f"{self.name}: {text!r} is not a number") from None
        if self.kind == "path":
            return Path(text) if text else None
        if self.kind == "list":
            try:
                return shlex.split(text)
            except ValueError as exc:
                raise GraphError(f"{self.name}: {text!r}: {exc}") from None
        return text


def default_config() -> Path:
    """The default rig YAML: the installed share directory on a ROS install, else the repo's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory(PACKAGE)) / "config" / DEFAULT_CONFIG
        if share.is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return CONFIG_DIR / DEFAULT_CONFIG


def arguments() -> tuple[Argument, ...]:
    """The graph's arguments; the defaults of ``config`` and ``discovery_range`` are read now."""
    return (
        Argument("backend", "valve driver backend: the simulated PAM rig, or the board on a serial port",
                 "sim", choices=BACKENDS),
        Argument("port", "serial device of the board with backend serial; empty: the config's serial.port",
                 metavar="TTY"),
        Argument("config", "rig params YAML given to every node", str(default_config()), "path",
                 metavar="FILE"),
        Argument("params", "extra params files read after config, later ones win (e.g. gains from "
                 "`spanmorph tune`)", kind="list", metavar="FILE"),
        Argument("record", "also run the recorder: every topic to a rosbag2 (MCAP) bag", "false", "flag"),
        Argument("bag", f"bag folder when recording, must not exist; empty: {BAG_DIR}/<UTC timestamp>",
                 kind="path", metavar="DIR"),
        Argument("sim_time", "the valve driver publishes /clock and every node uses sim time", "false",
                 "flag"),
        Argument("rate", "real-time factor of the simulation on sim time [1]", "1.0", "number",
                 metavar="R"),
        Argument("set", "per-node parameter NODE:PARAM:=VALUE, read after every params file, e.g. "
                 "span_command:profile.kind:=sine", kind="list", metavar="NODE:PARAM:=VALUE"),
        Argument("discovery_range", f"{DISCOVERY_ENV} of every node; the default is the environment's, "
                 f"or {DEFAULT_DISCOVERY} (never leaves loopback) when unset",
                 os.environ.get(DISCOVERY_ENV) or DEFAULT_DISCOVERY, choices=DISCOVERY_RANGES),
    )


def rig_graph(backend: str = "sim", serial_port: str | None = None) -> list[NodeSpec]:
    """The six kinds of node of the rig (PID once per active joint)."""
    driver = {"backend": backend}
    if serial_port:
        driver["serial.port"] = serial_port
    return [
        NodeSpec("valve_driver", "valve_driver", driver),
        NodeSpec("potentiometer_publisher", "potentiometer_publisher"),
        NodeSpec("joint_pid", "joint_pid_shoulder", {"joint": "shoulder"}),
        NodeSpec("joint_pid", "joint_pid_elbow", {"joint": "elbow"}),
        NodeSpec("inverse_kinematics", "inverse_kinematics"),
        NodeSpec("avian_mapping", "avian_mapping"),
        NodeSpec("span_command", "span_command"),
    ]


def parameter_values(params: Mapping[str, str]) -> dict[str, Any]:
    """``name: "value"`` strings (as on a ``-p`` command line) -> typed values (YAML; ``""`` stays)."""
    return {key: yaml.safe_load(value) if value.strip() else value for key, value in params.items()}


def parse_overrides(items: Sequence[str]) -> dict[str, dict[str, str]]:
    """``["node:param:=value", ...]`` -> ``{node: {param: value}}``.

    Raises:
        GraphError: an item is not ``NODE:PARAM:=VALUE``.
    """
    out: dict[str, dict[str, str]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        param, sep2, value = rest.partition(":=")
        if not (sep and sep2 and node and param):
            raise GraphError(f"set {item!r}: expected NODE:PARAM:=VALUE")
        out.setdefault(node, {})[param] = value
    return out


@dataclass(frozen=True)
class Graph:
    """What to start: every node with all of its parameters, and the params files they all read.

    Each node reads ``params_files`` in order, then its ``params`` (later values win).
    """

    nodes: tuple[NodeSpec, ...]
    params_files: tuple[Path, ...]
    discovery_range: str
    bag: Path | None
    """The recorder's bag folder, when recording."""


def parse_launch(values: Mapping[str, str]) -> dict[str, object]:
    """Launch strings by argument name (missing: the default) -> the typed values of :func:`build_graph`."""
    return {a.name: a.parse(values.get(a.name, a.default)) for a in arguments()}


def build_graph(values: Mapping[str, object]) -> Graph:
    """The graph for typed argument values by name (as :meth:`Argument.parse` types them; missing: default).

    Raises:
        GraphError: a value outside its choices, a params file that does not exist, a malformed or
            unknown-node ``set``, an existing bag folder.
    """
    v = {**parse_launch({}), **values}
    for a in arguments():
        if a.choices is not None and v[a.name] not in a.choices:
            raise GraphError(f"{a.name}: {v[a.name]!r} is not one of {', '.join(a.choices)}")
    files = tuple(Path(p).resolve() for p in [v["config"] or default_config(), *v["params"]])
    for path in files:
        if not path.is_file():
            raise GraphError(f"params file {path} does not exist")
    nodes = rig_graph(v["backend"], v["port"] or None)
    bag = None
    if v["record"]:
        bag = Path(v["bag"] or BAG_DIR / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ"))
        if bag.exists():
            raise GraphError(f"bag folder {bag} already exists")
        nodes.append(NodeSpec("recorder", "recorder", {"output": str(bag), "all_topics": "true"}))
    overrides = parse_overrides(v["set"])
    unknown = set(overrides) - {n.name for n in nodes}
    if unknown:
        raise GraphError(f"set names unknown node(s) {', '.join(sorted(unknown))}")
    out = []
    for node in nodes:
        params = dict(node.params)
        if v["sim_time"]:
            params["use_sim_time"] = "true"
            if node.module == "valve_driver":
                params.update({"sim.publish_clock": "true", "sim.real_time_factor": str(float(v["rate"]))})
        params.update(overrides.get(node.name, {}))
        out.append(replace(node, params=params))
    return Graph(tuple(out), files, str(v["discovery_range"]), bag)
