"""ROS parameters declared from the core's parameter specs (one source of truth for ranges).

:func:`bind` declares one ROS parameter per leaf of a :mod:`spanmorph_ros.core.config` dataclass,
with a descriptor carrying its description, unit and range, and keeps a validated instance of the
dataclass up to date. A ``set_parameters`` call that breaks a range, a choice or a cross-field
check is rejected with the core's message, and nothing changes.

Types are static: a parameter keeps the ROS type of its field (``float`` -> DOUBLE, ``int`` ->
INTEGER, ``str``, ``bool``, ``tuple[float, ...]`` -> DOUBLE_ARRAY) for the node's lifetime. A float
parameter (or float array) also takes an integer value, coerced to float, from every source: a
params file (``kp: 2``) or ``-p kp:=2`` when it is declared, and ``set_parameters`` at run time,
in-process or through the ``~/set_parameters`` services that ``ros2 param set /node kp 12`` calls
(the value is stored, published and described as DOUBLE 12.0). Any other type (string, bool, ...)
is refused by rclpy's type check, ``Wrong parameter type, expected 'Type.DOUBLE' got
'Type.STRING'``: at declaration as an ``InvalidParameterTypeException`` (the runner's exit code 2),
at run time as an unsuccessful result with that reason, and nothing changes. The coercion is one
pre-set parameters callback per node (``Node.add_pre_set_parameters_callback``); rclpy concatenates
the lists that several such callbacks return, so a node that uses :func:`bind` adds none of its own.
"""

from __future__ import annotations

import typing
import weakref
from array import array
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from spanmorph_ros.core.config import ConfigError, Spec, build, iter_specs, to_flat, unflatten
from spanmorph_ros.core.lockstep import LOCKSTEP_DOC

__all__ = ["ParamBinding", "as_float", "bind", "declare_choice", "declare_lockstep", "descriptor",
           "float_type"]

T = TypeVar("T")


def descriptor(name: str, hint: Any, spec: Spec) -> ParameterDescriptor:
    """Build the ROS descriptor of one parameter from its core spec."""
    text = spec.doc + (f" [{spec.unit}]" if spec.unit else "")
    desc = ParameterDescriptor(name=name, description=text)
    if spec.choices is not None:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif spec.lo is not None and spec.hi is not None and hint is float:
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi))]
    elif spec.lo is not None and spec.hi is not None and hint is int:
        desc.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    elif spec.lo is not None or spec.hi is not None:
        desc.additional_constraints = "range " + spec.describe_range()
    return desc


def _ros_value(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def float_type(hint: Any) -> Parameter.Type | None:
    """The ROS type of a float field (DOUBLE, or DOUBLE_ARRAY for a tuple of floats), else None."""
    if hint is float:
        return Parameter.Type.DOUBLE
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args and all(a is float or a is Ellipsis for a in args):
        return Parameter.Type.DOUBLE_ARRAY
    return None


def as_float(param: Parameter, kind: Parameter.Type | None) -> Parameter:
    """``param`` with an integer (array) value turned into float for a ``kind`` parameter; else as is."""
    if kind is Parameter.Type.DOUBLE and param.type_ is Parameter.Type.INTEGER:
        return Parameter(param.name, kind, float(param.value))
    if kind is Parameter.Type.DOUBLE_ARRAY and param.type_ is Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, kind, [float(v) for v in param.value])
    return param


_FLOATS: weakref.WeakKeyDictionary[Node, dict[str, Parameter.Type]] = weakref.WeakKeyDictionary()
"""Per node: its float parameters declared by :func:`bind`, by full name, with their ROS type."""


def _float_params(node: Node) -> dict[str, Parameter.Type]:
    """The node's float parameters; the first call adds the node's coercing pre-set callback."""
    kinds = _FLOATS.get(node)
    if kinds is None:
        kinds = _FLOATS[node] = {}
        node.add_pre_set_parameters_callback(lambda params: [as_float(p, kinds.get(p.name)) for p in params])
    return kinds


class ParamBinding(Generic[T]):
    """A validated dataclass of type ``T`` mirrored onto a node's ROS parameters.

    Args:
        node: the node that declares the parameters.
        cls: the parameter dataclass (fields declared with ``config.param``).
        prefix: ROS parameter name prefix, e.g. ``"pid."`` (dotted, as ROS nests YAML).
        on_change: called with the new instance after an accepted run-time change.
        defaults: an instance whose values replace the dataclass defaults.
    """

    def __init__(self, node: Node, cls: type[T], prefix: str = "",
                 on_change: Callable[[T], None] | None = None, defaults: T | None = None) -> None:
        self._node = node
        self._cls = cls
        self._prefix = prefix
        self._on_change = on_change
        base = to_flat(defaults) if defaults is not None else None
        floats = _float_params(node)
        # params files and -p values; rclpy has no public accessor, and declaring skips pre-set callbacks
        overrides: dict[str, Parameter] = node._parameter_overrides
        names = []
        for name, hint, default, spec in iter_specs(cls):
            full = prefix + name
            kind = float_type(hint)
            start = base[name] if base is not None else default
            if full in overrides:
                overrides[full] = as_float(overrides[full], kind)
            # the default's type is the parameter's static type
            node.declare_parameter(full, as_float(Parameter(full, value=_ros_value(start)), kind).value,
                                   descriptor(full, hint, spec))
            if kind is not None:
                floats[full] = kind
            names.append(name)
        self._names = names
        flat = {n: node.get_parameter(prefix + n).value for n in names}
        try:
            self.value: T = build(cls, unflatten(flat))
        except ConfigError as exc:
            where = f"parameters of node {node.get_name()}"
            raise ConfigError(prefix + exc.key, exc.problem, where) from None
        node.add_on_set_parameters_callback(self._check)
        node.add_post_set_parameters_callback(self._apply)

    def _mine(self, params: list[Parameter]) -> dict[str, Any]:
        n = len(self._prefix)
        # arrays arrive from the parameter services as array.array; the core takes lists
        return {p.name[n:]: list(p.value) if isinstance(p.value, array) else p.value for p in params
                if p.name.startswith(self._prefix) and p.name[n:] in self._names}

    def _merged(self, params: list[Parameter]) -> T:
        flat = to_flat(self.value)
        flat.update(self._mine(params))
        return build(self._cls, unflatten(flat))

    def _check(self, params: list[Parameter]) -> SetParametersResult:
        """Validate a proposed change without applying it (rclpy may still reject it elsewhere)."""
        if self._mine(params):
            try:
                self._merged(params)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=f"{self._prefix}{exc.key}: {exc.problem}")
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        """Apply a change once every callback has accepted it and the node has stored it."""
        if self._mine(params):
            self.value = self._merged(params)
            if self._on_change is not None:
                self._on_change(self.value)


def bind(node: Node, cls: type[T], prefix: str = "", on_change: Callable[[T], None] | None = None,
         defaults: T | None = None) -> ParamBinding[T]:
    """Declare ``cls``'s parameters on ``node`` and return the live binding (see :class:`ParamBinding`)."""
    return ParamBinding(node, cls, prefix, on_change, defaults)


def declare_lockstep(node: Node) -> bool:
    """Declare the read-only ``lockstep`` flag (see :mod:`spanmorph_ros.core.lockstep`); its value."""
    desc = ParameterDescriptor(name="lockstep", description=LOCKSTEP_DOC, read_only=True)
    return bool(node.declare_parameter("lockstep", False, desc).value)


def declare_choice(node: Node, name: str, default: str, choices: Sequence[str], description: str) -> str:
    """Declare the read-only string parameter ``name``, one of ``choices``; its value.

    Raises:
        ConfigError: the value is not one of ``choices`` (the message names the node).
    """
    allowed = ", ".join(choices)
    desc = ParameterDescriptor(description=description, read_only=True,
                               additional_constraints=f"one of: {allowed}")
    value = str(node.declare_parameter(name, default, desc).value)
    if value not in choices:
        raise ConfigError(name, f"{value!r} is not allowed; allowed one of {allowed}",
                          f"parameters of node {node.get_name()}")
    return value
