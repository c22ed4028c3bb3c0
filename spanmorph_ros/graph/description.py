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
from typing import Any, Literal, NamedTuple, TypedDict, cast

from spanmorph_ros.backends.base import BACKENDS as BACKEND_MODULES
from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.config import ConfigError, Spec, check_value, parse_value
from spanmorph_ros.graph.parameters import NODE_PARAMETERS, check_files, check_set
from spanmorph_ros.ros.dds import DEFAULT_DISCOVERY, DISCOVERY_ENV, DISCOVERY_RANGES

__all__ = ["BACKENDS", "BAG_DIR", "CONTAINER", "DEFAULT_RATE", "NOT_COMPOSED", "RECORDER", "Argument",
           "Graph", "GraphError", "GraphValues", "Kind", "NodeSpec", "Override", "arguments", "build_graph",
           "container_argv", "parameter_values", "parse_launch", "parse_overrides", "rig_graph"]

BACKENDS = tuple(BACKEND_MODULES)
RECORDER = "recorder"
"""Module and node name of the recorder, which runs only with ``record``."""
CONTAINER = "rig_container"
"""Module (executable) and process name of the composed graph (``composed``)."""
DEFAULT_RATE = 1.0
"""The simulation's real-time factor without ``rate`` (real time)."""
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
        Argument("rate", "real-time factor of the simulation on sim time [1]", str(DEFAULT_RATE), "number",
                 metavar="R"),
        Argument("lockstep", "sim time in lockstep (implies sim_time): the plant steps when every PID has "
                 "answered its latest sample; deterministic, as fast as the graph answers", "false", "flag"),
        Argument("set", "per-node parameter NODE:PARAM:=VALUE, read after every params file, e.g. "
                 "span_command:profile.kind:=sine", kind="list", metavar="NODE:PARAM:=VALUE"),
        Argument("discovery_range", f"{DISCOVERY_ENV} of every node; the default is the environment's, "
                 f"or {DEFAULT_DISCOVERY} (never leaves loopback) when unset",
                 os.environ.get(DISCOVERY_ENV) or DEFAULT_DISCOVERY, choices=DISCOVERY_RANGES),
        Argument("composed", f"every rig node in one process ({CONTAINER}), on one single-threaded "
                 "executor; the recorder stays a process of its own", "false", "flag"),
        Argument("only", "start only these nodes of the rig (node names), e.g. the board side of a "
                 "two-host split", kind="list", metavar="NODE"),
        Argument("skip", "start every node of the rig but these (node names)", kind="list", metavar="NODE"),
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
    """``name: "value"`` strings (as on a ``-p`` command line) -> values, typed as rcl does (``""`` stays)."""
    return {key: parse_value(value) if value.strip() else value for key, value in params.items()}


class Override(NamedTuple):
    """One ``set`` item, ``NODE:PARAM:=VALUE``, as given and split."""

    item: str
    node: str
    param: str
    value: str


def parse_overrides(items: Sequence[str]) -> list[Override]:
    """``["node:param:=value", ...]`` -> one :class:`Override` each, in order.

    Raises:
        GraphError: an item is not ``NODE:PARAM:=VALUE``.
    """
    out = []
    for item in items:
        node, sep, rest = item.partition(":")
        param, sep2, value = rest.partition(":=")
        if not (sep and sep2 and node and param):
            raise GraphError(f"set {item!r}: expected NODE:PARAM:=VALUE")
        out.append(Override(item, node, param, value))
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
    container: tuple[str, ...] | None = None
    """With ``composed``: the options of :data:`CONTAINER`, which runs every node but the recorder
    in one process (:func:`container_argv`); None: a process per node."""
    notes: tuple[str, ...] = ()
    """One line each: what the params files set that this graph does not use (to print)."""


def parse_launch(values: Mapping[str, str]) -> dict[str, object]:
    """Launch strings by argument name (missing: the default) -> the typed values of :func:`build_graph`."""
    return {a.name: a.parse(values.get(a.name, a.default)) for a in arguments()}


def _rate_spec() -> Spec:
    """``rate`` becomes the valve driver's ``sim.real_time_factor``: its range is the rate's."""
    return NODE_PARAMETERS["valve_driver"].params("sim")["sim.real_time_factor"].spec


class GraphValues(TypedDict):
    """The typed argument values :func:`build_graph` works on, by name (see :func:`arguments`)."""

    backend: str
    port: str | None
    config: Path | str | None
    params: Sequence[Path | str]
    record: bool
    bag: Path | str | None
    sim_time: bool
    rate: float
    """Real-time factor of the simulation [1]."""
    lockstep: bool
    set: Sequence[str]
    discovery_range: str
    composed: bool
    only: Sequence[str]
    skip: Sequence[str]


def _with_defaults(values: Mapping[str, object]) -> GraphValues:
    """``values`` over every argument's default, as :class:`GraphValues`."""
    # The values are typed by their arguments' kinds (Argument.parse, bringup's options), which the
    # per-name table of Mapping[str, object] does not carry: the cast states that contract.
    return cast(GraphValues, {**parse_launch({}), **values})


def _check_choices(values: Mapping[str, object]) -> None:
    """Refuse a value outside its argument's choices."""
    for a in arguments():
        if a.choices is not None and values[a.name] not in a.choices:
            raise GraphError(f"{a.name}: {values[a.name]!r} is not one of {', '.join(a.choices)}")


def _check_combination(v: GraphValues) -> None:
    """Refuse an argument this graph would not use (``port``, ``bag``, ``lockstep``, ``rate``)."""
    if v["port"] and v["backend"] != "serial":
        raise GraphError(f"port: {v['port']} applies only with backend serial")
    if v["bag"] and not v["record"]:
        raise GraphError(f"bag: {v['bag']} applies only with record")
    if v["lockstep"] and v["backend"] != "sim":
        raise GraphError(f"lockstep: the simulated plant only; backend {v['backend']} runs on its own clock")
    if v["rate"] != DEFAULT_RATE and v["lockstep"]:
        raise GraphError(f"rate: {v['rate']:g} applies only without lockstep (it runs as fast as the graph "
                         "answers)")
    if v["rate"] != DEFAULT_RATE and not v["sim_time"]:
        raise GraphError(f"rate: {v['rate']:g} applies only with sim_time")


def _params_files(config: Path | str | None, params: Sequence[Path | str]) -> tuple[Path, ...]:
    """``config`` (None or empty: :func:`default_config`), then ``params``, resolved.

    Raises:
        GraphError: an empty path in ``params``, a file that does not exist.
    """
    if any(not str(p).strip() for p in params):
        raise GraphError("params: an empty path is not allowed; give a params file")
    files = tuple(Path(p).resolve() for p in [config or default_config(), *params])
    for path in files:
        if not path.exists():
            raise GraphError(f"params file {path} does not exist")
    return files


def _bag_folder(bag: Path | str | None) -> Path:
    """The recorder's bag folder: ``bag``, or (None or empty) a UTC-timestamped folder in :data:`BAG_DIR`.

    Raises:
        GraphError: the folder already exists.
    """
    folder = Path(bag or BAG_DIR / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ"))
    if folder.exists():
        raise GraphError(f"bag folder {folder} already exists")
    return folder


def _check_settings(rate: float, overrides: Sequence[Override], files: Sequence[Path],
                    nodes: Sequence[NodeSpec], optional: Mapping[str, NodeSpec], why: Mapping[str, str]
                    ) -> list[str]:
    """Check ``rate`` [1], each ``set`` and each params file against ``nodes`` (not started:
    ``optional``, by name, for the reason ``why`` gives).

    Returns:
        The notes of :func:`~spanmorph_ros.graph.parameters.check_files`.

    Raises:
        GraphError: as the checks' ConfigError says.
    """
    try:
        check_value(float, rate, _rate_spec(), "rate")
        for o in overrides:
            check_set(o.item, o.node, o.param, o.value, nodes, why)
        return check_files(files, nodes, [*nodes, *optional.values()])
    except ConfigError as exc:
        raise GraphError(str(exc)) from None


def _clock_params(module: str, v: GraphValues) -> dict[str, str]:
    """The parameters that put node ``module`` on sim time and in lockstep, as ``v`` asks."""
    params = {}
    if v["sim_time"] or v["lockstep"]:
        params["use_sim_time"] = "true"
        if module == "valve_driver":
            params.update({"sim.publish_clock": "true", "sim.real_time_factor": str(float(v["rate"]))})
    if v["lockstep"]:
        if module == "valve_driver":
            params["sim.lockstep"] = "true"
        elif "lockstep" in NODE_PARAMETERS[module].singles:
            params["lockstep"] = "true"
    return params


def _configured(node: NodeSpec, v: GraphValues, overrides: Sequence[Override]) -> NodeSpec:
    """``node`` with its clock parameters, then the ``overrides`` for it (later values win)."""
    params = {**node.params, **_clock_params(node.module, v)}
    params.update({o.param: o.value for o in overrides if o.node == node.name})
    return replace(node, params=params)


def build_graph(values: Mapping[str, object]) -> Graph:
    """The graph for typed argument values by name (as :meth:`Argument.parse` types them; missing: default).

    Every setting is checked before anything starts (:mod:`~spanmorph_ros.graph.parameters`): each
    key of each params file against the nodes its section reaches, each ``set`` against its node.

    Raises:
        GraphError: a value outside its choices or range, an argument that this graph would not use
            (``port`` without backend serial, ``bag`` without record, ``rate`` without sim_time), a
            params file that does not exist or is not valid (unknown node or key, wrong type, YAML
            error, no parameters), a malformed, unknown or mistyped ``set``, an existing bag folder.
    """
    v = _with_defaults(values)
    _check_choices(v)
    _check_combination(v)
    files = _params_files(v["config"], v["params"])
    rig = rig_graph(v["backend"], v["port"] or None)
    nodes = _selected(rig, v["only"], v["skip"])
    optional = {n.name: n for n in rig if n not in nodes}
    why = dict.fromkeys(optional, "not started: only/skip")
    bag = _bag_folder(v["bag"]) if v["record"] else None
    recorder = NodeSpec(RECORDER, RECORDER, {"output": str(bag), "all_topics": "true"})
    if bag is not None:
        nodes.append(recorder)
    else:
        optional[RECORDER], why[RECORDER] = recorder, "it runs only with record"
    overrides = parse_overrides(v["set"])
    notes = _check_settings(v["rate"], overrides, files, nodes, optional, why)
    container = tuple(container_argv(v)) if v["composed"] else None
    return Graph(tuple(_configured(node, v, overrides) for node in nodes), files, v["discovery_range"], bag,
                 container, tuple(notes))


NOT_COMPOSED = ("record", "bag", "composed")
"""The arguments :data:`CONTAINER` does not take: the recorder runs beside it."""


def container_argv(values: Mapping[str, object]) -> list[str]:
    """The options of :data:`CONTAINER` for typed argument values by name (missing: the default), all
    but :data:`NOT_COMPOSED`: it builds the same graph from them."""
    v = _with_defaults(values)
    argv: list[str] = []
    for a in arguments():
        value = cast(Mapping[str, object], v)[a.name]
        if a.name in NOT_COMPOSED or value is None or value == "" or value is False:
            continue
        if a.kind == "flag":
            argv.append(a.option)
        elif a.kind == "list":
            argv += [f"{a.option}={item}" for item in cast(Sequence[str], value)]
        else:
            argv.append(f"{a.option}={value}")
    return argv


def _selected(rig: Sequence[NodeSpec], only: Sequence[str], skip: Sequence[str]) -> list[NodeSpec]:
    """The nodes of ``rig`` to start: those named in ``only`` (all if empty), less those in ``skip``.

    Raises:
        GraphError: a name that is no node of the rig, both lists given, or no node left.
    """
    names = [n.name for n in rig]
    for name in [*only, *skip]:
        if name not in names:
            raise GraphError(f"only/skip: {name!r} is no node of the rig ({', '.join(names)})")
    if only and skip:
        raise GraphError("only and skip: give one of them")
    nodes = [n for n in rig if (not only or n.name in only) and n.name not in skip]
    if not nodes:
        raise GraphError("skip: no node of the rig is left to start")
    return nodes
