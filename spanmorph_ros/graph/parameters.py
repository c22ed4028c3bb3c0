"""Every node's ROS parameters in one table, and the checks that no setting is silently ignored.

:data:`NODE_PARAMETERS` holds, per node module (the executable's name), the parameter groups the
node declares (``bind(node, group.cls, group.prefix)``: one core dataclass under a name prefix,
flattened by :func:`~spanmorph_ros.core.config.iter_specs`), its single parameters (``joint``,
``backend``) and, for the valve driver, each backend's groups (:data:`BACKEND_PARAMETERS`).
:data:`BUILTINS` are what rclpy 7.1.6 (Jazzy; Kilted's 9.x alike) declares on every node:
``use_sim_time`` (TimeSource) and ``start_type_description_service`` (TypeDescriptionService).
rclpy declares ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` only for publishers and
subscriptions created with ``qos_overriding_options``, which no node here uses, so a
``qos_overrides.*`` setting would be ignored and is refused like any unknown name. A test builds
every node in-process and compares its declared parameters with this table.

Groups name their dataclass as ``"module:Class"``, imported on first use: some live in the node
modules, which are to bind from this table (an import at load time would be circular).

The checks (one line each, the closest valid name from :func:`difflib.get_close_matches`):

* :func:`check_files`: every section of a params file must reach a node the graph can have (rcl's
  rules: ``/**``, ``/*``, ``NODE``, ``/NODE``, ``/**/NODE``) and each of its keys be a parameter
  of a node it reaches (``/**``: of at least one), its value of that parameter's type and range. A
  rig YAML describes the rig in every configuration: the valve driver's parameters of either backend
  and the recorder's section count whether or not this run uses them; what this run does not use is
  returned as notes to print. ``backend`` and ``joint`` are the graph's own (the ``backend``
  argument, the node's name): a file value that differs is refused.
* :func:`check_set`: each ``NODE:PARAM:=VALUE`` must name a node of this graph and a parameter of it
  (the valve driver's: of the backend it runs), with a value of its type and range.
* :func:`check_overrides`: the same rule inside a node, for ``ros2 run`` without bringup.
"""

from __future__ import annotations

import difflib
import importlib
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence, Set
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spanmorph_ros.backends.base import BACKENDS
from spanmorph_ros.core.config import (
    ConfigError,
    Spec,
    check_value,
    iter_specs,
    parse_value,
    read_params_file,
)
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.lockstep import LOCKSTEP_DOC

if TYPE_CHECKING:
    from rclpy.node import Node

    from spanmorph_ros.graph.description import NodeSpec

__all__ = ["BACKEND_PARAMETERS", "BUILTINS", "FIXED", "NODE_PARAMETERS", "QOS_OVERRIDES", "Group",
           "NodeParameters", "Param", "check_files", "check_overrides", "check_set", "closest", "node_params",
           "reaches", "rig_names"]


@dataclass(frozen=True)
class Param:
    """One ROS parameter: full name, type hint of its core field, spec (range, unit) and default."""

    name: str
    hint: Any
    spec: Spec
    default: Any


@dataclass(frozen=True)
class Group:
    """The parameters a node declares from one core dataclass: ``bind(node, *group, on_change)``.

    Unpacks as ``(cls, prefix)``, the first two arguments of :func:`spanmorph_ros.ros.params.bind`
    and of a backend's ``declare``.

    Args:
        ref: the dataclass as ``"package.module:Class"`` (imported on first use).
        prefix: the ROS name prefix of its fields, e.g. ``"pid."``.
    """

    ref: str
    prefix: str = ""

    @property
    def cls(self) -> type:
        """The dataclass."""
        return _resolve(self.ref)

    def __iter__(self) -> Iterator[Any]:
        """``cls``, then ``prefix``."""
        return iter((self.cls, self.prefix))

    def params(self) -> list[Param]:
        """Its parameters, flattened (``pid.kp`` ...)."""
        return [Param(self.prefix + name, hint, spec, default)
                for name, hint, default, spec in iter_specs(self.cls)]


@cache
def _resolve(ref: str) -> type:
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class NodeParameters:
    """What one node module declares, beyond :data:`BUILTINS`.

    Args:
        groups: its groups by a short key (``NODE_PARAMETERS["joint_pid"].groups["pid"]``).
        singles: parameters declared one by one, by name.
        backends: per value of its ``backend`` parameter, the groups the backend declares.
    """

    groups: Mapping[str, Group]
    singles: Mapping[str, Param] = field(default_factory=dict)
    backends: Mapping[str, Mapping[str, Group]] = field(default_factory=dict)

    def params(self, backend: str | None = None) -> dict[str, Param]:
        """Every parameter by name, built-ins included; with backends, ``backend``'s (None: every one's)."""
        groups = [*self.groups.values()]
        for name, extra in self.backends.items():
            if backend is None or name == backend:
                groups += extra.values()
        out = {p.name: p for p in (*BUILTINS, *self.singles.values())}
        for group in groups:
            out.update((p.name, p) for p in group.params())
        return out


BUILTINS = (
    Param("use_sim_time", bool, Spec("take time from /clock (rclpy's TimeSource)"), False),
    Param("start_type_description_service", bool,
          Spec("start the ~/get_type_description service (rclpy; read-only)"), True),
)
"""The parameters rclpy declares on every node."""

_MAPPING = Group("spanmorph_ros.core.mapping:MappingParams", "span_map.")
_GEOMETRY = Group("spanmorph_ros.core.kinematics:KinematicsParams", "geometry.")
_PLANFORM = Group("spanmorph_ros.core.planform:PlanformParams", "wing_area.")
_DAC = Group("spanmorph_ros.core.dac:DacParams", "dac.")
_JOINT = Param("joint", str, Spec("the joint this controller drives (read-only)", choices=ACTIVE_JOINTS), "")
_LOCKSTEP = Param("lockstep", bool, Spec(LOCKSTEP_DOC), False)
_BACKEND = Param("backend", str, Spec("the rig behind the driver: sim (simulated plant) or serial (the "
                                      "board) (read-only)", choices=tuple(BACKENDS)), "sim")

BACKEND_PARAMETERS: dict[str, dict[str, Group]] = {
    "sim": {"plant": Group("spanmorph_ros.core.plant.rig:PlantModelParams", "plant."), "dac": _DAC,
            "sim": Group("spanmorph_ros.backends.sim:SimParams", "sim.")},
    "serial": {"serial": Group("spanmorph_ros.backends.serial:SerialParams", "serial."), "dac": _DAC},
}
"""Per backend (``valve_driver``'s ``backend``), the groups its ``create(declare, ...)`` declares."""

NODE_PARAMETERS: dict[str, NodeParameters] = {
    "span_command": NodeParameters({
        "span_map": _MAPPING,
        "limits": Group("spanmorph_ros.core.profiles:RateLimits"),
        "command": Group("spanmorph_ros.nodes.span_command:SpanCommandParams"),
        "profile": Group("spanmorph_ros.core.profiles:ProfileParams", "profile."),
        "geometry": _GEOMETRY,
        "wing_area": _PLANFORM,
    }, singles={"lockstep": _LOCKSTEP}),
    "avian_mapping": NodeParameters({"span_map": _MAPPING, "geometry": _GEOMETRY}),
    "inverse_kinematics": NodeParameters({
        "ik": Group("spanmorph_ros.nodes.inverse_kinematics:InverseKinematicsParams"),
        "geometry": _GEOMETRY,
        "span_map": _MAPPING,
        "wing_area": _PLANFORM,
    }),
    "joint_pid": NodeParameters({
        "pid": Group("spanmorph_ros.core.pid:PidParams", "pid."),
        "dac": _DAC,
        "watchdog": Group("spanmorph_ros.nodes.joint_pid:WatchdogParams", "watchdog_"),
        "geometry": _GEOMETRY,
    }, singles={"joint": _JOINT, "lockstep": _LOCKSTEP}),
    "valve_driver": NodeParameters({
        "driver": Group("spanmorph_ros.nodes.valve_driver:DriverParams"),
        "clock": Group("spanmorph_ros.nodes.valve_driver:ClockParams", "sim."),
        "pressure": Group("spanmorph_ros.core.calibration:PressureParams", "calibration.pressure."),
    }, singles={"backend": _BACKEND}, backends=BACKEND_PARAMETERS),
    "potentiometer_publisher": NodeParameters({
        "calibration": Group("spanmorph_ros.core.calibration:PotentiometerParams", "calibration."),
        "filter": Group("spanmorph_ros.core.calibration:FilterParams", "filter."),
        "end_stops": Group("spanmorph_ros.core.end_stops:EndStopParams", "end_stops."),
        "monitor": Group("spanmorph_ros.nodes.potentiometer_publisher:MonitorParams", "raw_"),
    }, singles={"lockstep": _LOCKSTEP}),
    "recorder": NodeParameters({"options": Group("spanmorph_ros.recording.options:RecordOptions")}),
}
"""Per node module: the parameters it declares (see the module docstring)."""

FIXED = {"backend": "the graph's backend argument", "joint": "the node's name"}
"""Parameters the graph itself sets on every node that has them, and what sets them."""


QOS_OVERRIDES = "qos_overrides."
"""Prefix of the QoS parameters rclpy declares for entities created with ``qos_overriding_options``."""


def closest(name: str, names: Iterable[str]) -> str:
    """The name of ``names`` most like ``name`` (difflib's ratio)."""
    return next(iter(difflib.get_close_matches(name, list(names), n=1, cutoff=0.0)), "")


def _hint(name: str, names: Iterable[str]) -> str:
    """What to say of unknown ``name``: the closest of ``names``, or why there are no QoS overrides."""
    if name.startswith(QOS_OVERRIDES):
        return "no node here has QoS overrides (rclpy declares them only for qos_overriding_options)"
    return f"closest: {closest(name, names)}"


def node_params(node: NodeSpec, any_backend: bool = False) -> Mapping[str, Param]:
    """The parameters of graph node ``node``: its backend's, or with ``any_backend`` every backend's."""
    return _params(node.module, None if any_backend else node.params.get("backend"))


@cache
def _params(module: str, backend: str | None) -> Mapping[str, Param]:
    return NODE_PARAMETERS[module].params(backend)


@cache
def rig_names() -> frozenset[str]:
    """Every parameter name of every node, with every backend: what a shared ``/**`` section may hold."""
    return frozenset(name for table in NODE_PARAMETERS.values() for name in table.params())


_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|\*\*?")


def reaches(section: str, node: str) -> bool | None:
    """Whether the params-file section ``section`` applies to node ``node`` of the root namespace (rcl's
    matching: ``*`` one name token, ``**`` any number); None if ``section`` is no valid node name."""
    tokens = section.removeprefix("/").split("/")
    if not all(_TOKEN.fullmatch(t) for t in tokens):
        return None
    pattern = "".join("(?:/[^/]+)*" if t == "**" else "/[^/]+" if t == "*" else "/" + re.escape(t)
                      for t in tokens)
    return re.fullmatch(pattern, "/" + node) is not None


def _owners(name: str, nodes: Iterable[NodeSpec]) -> str:
    """`` but of NODE, ...`` for the ``nodes`` that have parameter ``name`` (any backend), else ``""``."""
    owners = [n.name for n in nodes if name in node_params(n, any_backend=True)]
    return f" but of {', '.join(owners)}" if owners else ""


def _check_fixed(node: NodeSpec, key: str, value: Any, source: str) -> None:
    """Refuse a value of a :data:`FIXED` parameter other than the one the graph gives ``node``."""
    if key in FIXED and key in node.params and value != parse_value(node.params[key]):
        raise ConfigError(key, f"{value!r} conflicts with {node.params[key]!r} for {node.name}, set by "
                          f"{FIXED[key]}", source)


def _collapse(names: Iterable[str]) -> str:
    """``plant.a.b, plant.c, sim.seed`` -> ``plant.*, sim.seed``."""
    parts = {n.split(".")[0] + (".*" if "." in n else "") for n in names}
    return ", ".join(sorted(parts))


def _reached(section: str, path: Path, possible: Sequence[NodeSpec]) -> list[NodeSpec]:
    """The nodes of ``possible`` that params-file section ``section`` of ``path`` applies to.

    Raises:
        ConfigError: ``section`` is no valid node name, or reaches no node of ``possible``.
    """
    matched = [reaches(section, n.name) for n in possible]
    names = [n.name for n in possible]
    if None in matched:
        raise ConfigError("", f"not a node name (rcl refuses it; allowed NODE, /NODE, /**, /*, "
                          f"/**/NODE); closest node: {closest(section, names)}", f"{path}: {section}")
    reached = [n for n, hit in zip(possible, matched, strict=True) if hit]
    if not reached:
        node = section.removeprefix("/")
        raise ConfigError("", f"no node {node} in the graph; closest: {closest(node, names)}", path)
    return reached


def _unknown_key(key: str, reached: Sequence[NodeSpec], tables: Mapping[str, Mapping[str, Param]],
                 possible: Sequence[NodeSpec]) -> str:
    """Why file key ``key`` is refused: no node of ``reached`` (parameters ``tables``) has it."""
    who = f"node {reached[0].name}{_owners(key, possible)}" if len(reached) == 1 else "any node of the graph"
    names = {name for table in tables.values() for name in table}
    return f"not a parameter of {who}; {_hint(key, names)}"


def _check_key(key: str, value: Any, reached: Sequence[NodeSpec], possible: Sequence[NodeSpec],
               source: str) -> None:
    """Check one key of a section that reaches ``reached``: a parameter of one of them, valid for each."""
    tables = {n.name: node_params(n, any_backend=True) for n in reached}
    params = {table[key] for table in tables.values() if key in table}
    if not params:
        raise ConfigError(key, _unknown_key(key, reached, tables, possible), source)
    for param in params:
        check_value(param.hint, value, param.spec, key, source)
    for node in reached:
        _check_fixed(node, key, value, source)


def _unused_note(source: str, keys: Iterable[str], reached: Sequence[NodeSpec],
                 started: Set[str]) -> str | None:
    """The note on what of a section (its ``keys``, reaching ``reached``) the ``started`` nodes do not use."""
    used = [n for n in reached if n.name in started]
    if not used:
        return f"{source}: not used: {', '.join(n.name for n in reached)} not started by this graph"
    unused = [k for k in keys if not any(k in node_params(n) for n in used)]
    return f"{source}: not used by this graph's nodes: {_collapse(unused)}" if unused else None


def _check_section(path: Path, section: str, values: Mapping[str, Any], possible: Sequence[NodeSpec],
                   started: Set[str]) -> str | None:
    """Check one section of params file ``path``; its note on what this graph does not use, if any."""
    source = f"{path}: {section}"
    reached = _reached(section, path, possible)
    for key, value in values.items():
        _check_key(key, value, reached, possible, source)
    return _unused_note(source, values, reached, started)


def check_files(files: Sequence[Path], running: Sequence[NodeSpec],
                possible: Sequence[NodeSpec]) -> list[str]:
    """Check every key of every params file against the nodes its section reaches; see the module doc.

    Args:
        files: the params files, in order.
        running: this graph's nodes (the valve driver with its ``backend``).
        possible: every node the graph can have (``running`` and those it starts only on request).

    Returns:
        One-line notes on what this graph does not use (a section of a node not started, another
        backend's parameters).

    Raises:
        ConfigError: a file unreadable, not YAML, without any parameter; a section for no node of
            ``possible``; a key no reached node has, a value not of its type and range, a :data:`FIXED`
            value the graph overrides.
    """
    started = {n.name for n in running}
    notes = []
    for path in files:
        sections = read_params_file(path)
        if not any(sections.values()):
            raise ConfigError("", "no parameters at all: the nodes would run on their built-in defaults, "
                              "not a rig's", path)
        for section, values in sections.items():
            note = _check_section(path, section, values, possible, started)
            if note is not None:
                notes.append(note)
    return notes


def _unknown_param(node: NodeSpec, name: str, running: Sequence[NodeSpec]) -> str:
    """Why ``set`` name ``name`` is refused for ``node``: another backend's parameter, or none of its own."""
    others = [b for b, groups in NODE_PARAMETERS[node.module].backends.items()
              if any(name == p.name for g in groups.values() for p in g.params())]
    if others:
        return (f"is a parameter of {node.name} only with backend {', '.join(others)} (this graph: "
                f"{node.params['backend']})")
    return f"is not a parameter of {node.name}{_owners(name, running)}; {_hint(name, node_params(node))}"


def _set_value(text: str, source: str) -> Any:
    """The YAML value of a ``set`` item's ``text``.

    Raises:
        ConfigError: ``text`` is blank or not YAML.
    """
    if not text.strip():
        raise ConfigError("", "empty value; allowed a YAML value, e.g. '' for an empty string", source)
    try:
        return parse_value(text)
    except ConfigError as exc:
        raise ConfigError("", exc.problem, source) from None


def check_set(item: str, node: str, name: str, text: str, running: Sequence[NodeSpec],
              optional: Mapping[str, str]) -> None:
    """Check one ``--set`` item, ``NODE:PARAM:=VALUE`` split into ``node``, ``name`` and ``text``.

    Args:
        optional: nodes this graph could have but does not start, with why
            (``"it runs only with record"``).

    Raises:
        ConfigError: an unknown node (or one not started), not one of its parameters, an empty value,
            one that is not YAML or not of the parameter's type and range, a :data:`FIXED` conflict.
    """
    source = f"set {item}"
    nodes = {n.name: n for n in running}
    if node not in nodes:
        why = f" ({optional[node]})" if node in optional else f"; closest: {closest(node, nodes)}"
        raise ConfigError("", f"unknown node {node}{why}", source)
    spec = nodes[node]
    params = node_params(spec)
    if name not in params:
        raise ConfigError("", f"{name} {_unknown_param(spec, name, running)}", source)
    value = _set_value(text, source)
    param = params[name]
    check_value(param.hint, value, param.spec, name, source)
    _check_fixed(spec, name, value, source)


def check_overrides(node: Node) -> None:
    """Refuse an override (params file, ``-p``) that reached ``node`` and is none of its parameters.

    Call it once the node is constructed (every parameter declared). rclpy keeps the overrides
    (``Node._parameter_overrides``) and ignores those never declared. A name of another node of the
    rig (:func:`rig_names`) is let through: a shared ``/**`` section carries it to every node, and
    the overrides no longer say which section they came from (``spanmorph bringup`` checks that).

    Raises:
        ConfigError: naming the node, the first unknown name and its closest declared one (and any others).
    """
    declared = node.get_parameters_by_prefix("")
    unknown = sorted(k for k in node._parameter_overrides if k not in declared and k not in rig_names())
    if unknown:
        more = f" (also unknown: {', '.join(unknown[1:])})" if unknown[1:] else ""
        raise ConfigError(unknown[0], f"not a parameter of this node; {_hint(unknown[0], declared)}{more}",
                          f"parameters of node {node.get_name()}")
