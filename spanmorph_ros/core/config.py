"""Typed configuration: parameter specs, validation and ROS-params YAML loading.

Every tunable value of the project is a field of a frozen dataclass declared with
:func:`param`, which records its default, unit, allowed range (or choices) and a one-line
description. The same spec serves three purposes:

* validating a YAML file in ROS params format (``node: {ros__parameters: {...}}``), with
  errors that name the file, the dotted key and the allowed range;
* building the typed dataclass tree the core modules consume;
* declaring ROS parameters with descriptors and ranges in the nodes (see
  :func:`iter_specs`), so there is one source of truth for every range.

Units are SI (m, rad, s, Pa, kg, V) unless a field's ``unit`` says otherwise.
This module never imports rclpy.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

WILDCARD = "/**"
"""ROS params-file section that applies to every node."""


class ConfigError(ValueError):
    """A configuration value is unknown, mistyped or out of range.

    The message names the source file (if any), the dotted key and what is allowed.
    """

    def __init__(self, key: str, problem: str, source: str | Path | None = None) -> None:
        self.key = key
        self.problem = problem
        self.source = str(source) if source is not None else None
        where = f"{self.source}: " if self.source else ""
        super().__init__(f"{where}{key}: {problem}")

    def __reduce__(self) -> tuple[type, tuple[str, str, str | None]]:
        """Pickle by the constructor's arguments (the error crosses process pools)."""
        return type(self), (self.key, self.problem, self.source)


@dataclass(frozen=True)
class Spec:
    """Metadata of one scalar or array parameter."""

    doc: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None

    def describe_range(self) -> str:
        """Human-readable allowed range, e.g. ``[0, 10] V`` or ``one of a, b``."""
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"[{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")


def param(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """Declare a dataclass field as a validated parameter.

    Args:
        default: the default value (an immutable scalar or tuple).
        doc: one-line description, shown in ROS parameter descriptors.
        unit: unit of the value (SI unless stated).
        lo, hi: inclusive numeric bounds (also applied to every element of a tuple).
        choices: allowed strings, for enumerations.
    """
    spec = Spec(doc=doc, unit=unit, lo=lo, hi=hi, choices=choices)
    return dataclasses.field(default=default, metadata={"spec": spec})


def section(cls: type[T], doc: str = "") -> Any:
    """Declare a dataclass field holding a nested parameter section of type ``cls``."""
    return dataclasses.field(default_factory=cls, metadata={"section": doc})


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check_scalar(kind: type, value: Any, spec: Spec, key: str, source: str | Path | None) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}", source)
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {value!r}", source)
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {value!r}", source)
        value = float(value)
        if math.isnan(value):
            raise ConfigError(key, f"NaN is not allowed; allowed {spec.describe_range()}", source)
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}", source)
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(key, f"{value!r} is not allowed; allowed {spec.describe_range()}", source)
        return value
    else:  # pragma: no cover - schema authoring error
        raise TypeError(f"unsupported parameter type {kind!r} for {key}")
    if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
        raise ConfigError(key, f"{value!r} is out of range; allowed {spec.describe_range()}", source)
    return value


def _check_value(hint: Any, value: Any, spec: Spec, key: str, source: str | Path | None) -> Any:
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {value!r}", source)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(value) != len(args):
            raise ConfigError(key, f"expected a list of {len(args)} values, got {value!r}", source)
        return tuple(_check_scalar(kind, v, spec, f"{key}[{i}]", source)
                     for i, (kind, v) in enumerate(zip(args, value, strict=True)))
    return _check_scalar(hint, value, spec, key, source)


def _is_section(f: dataclasses.Field[Any]) -> bool:
    return "section" in f.metadata


def build(cls: type[T], values: Mapping[str, Any] | None, *, prefix: str = "",
          source: str | Path | None = None) -> T:
    """Build and validate a parameter dataclass from a nested mapping.

    Keys absent from ``values`` take their defaults. Unknown keys, wrong types and
    out-of-range values raise :class:`ConfigError`.
    """
    values = dict(values or {})
    hints = _field_types(cls)
    kwargs: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in values:
        if name not in known:
            allowed = ", ".join(sorted(known))
            raise ConfigError(prefix + str(name), f"unknown key; known keys: {allowed}", source)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        key = prefix + f.name
        if f.name not in values:
            continue
        raw = values[f.name]
        if _is_section(f):
            if not isinstance(raw, Mapping):
                raise ConfigError(key, f"expected a mapping (section), got {raw!r}", source)
            kwargs[f.name] = build(hints[f.name], raw, prefix=key + ".", source=source)
        else:
            kwargs[f.name] = _check_value(hints[f.name], raw, f.metadata["spec"], key, source)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError as exc:
            raise ConfigError(prefix + exc.key, exc.problem, source) from None
    return obj


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Turn dotted keys (``a.b.c: 1``, as ROS parameters are named) into nested dicts."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def iter_specs(cls: type, prefix: str = "") -> Iterator[tuple[str, Any, Any, Spec]]:
    """Yield ``(dotted_name, type_hint, default, spec)`` for every leaf parameter of ``cls``."""
    hints = _field_types(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        if _is_section(f):
            yield from iter_specs(hints[f.name], prefix + f.name + ".")
        else:
            yield prefix + f.name, hints[f.name], getattr(defaults, f.name), f.metadata["spec"]


def to_flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten a parameter dataclass into dotted keys (the inverse of build+unflatten)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if _is_section(f):
            out.update(to_flat(value, prefix + f.name + "."))
        else:
            out[prefix + f.name] = value
    return out


def read_ros_params(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read a ROS params-format YAML file and return the parameters for ``node``.

    The ``/**`` section applies to every node; the section named ``node`` (with or without
    a leading slash) is merged over it. With ``node=None`` only ``/**`` is returned.
    Dotted keys are expanded into nested mappings.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError("<file>", "no such file", path) from None
    except yaml.YAMLError as exc:
        raise ConfigError("<file>", f"not valid YAML: {exc}", path) from None
    if not isinstance(doc, Mapping):
        raise ConfigError("<file>", "expected a mapping of node names to {ros__parameters: ...}", path)
    merged: dict[str, Any] = {}
    bare = node.lstrip("/") if node else ""
    names = [WILDCARD] + ([bare, "/" + bare] if bare else [])
    for name in names:
        if name not in doc:
            continue
        body = doc[name]
        tree = body.get("ros__parameters", ()) if isinstance(body, Mapping) else ()
        if tree is None:
            continue
        if not isinstance(tree, Mapping):
            raise ConfigError(name, "expected a 'ros__parameters' mapping", path)
        _deep_merge(merged, _expand(tree))
    return merged


def _expand(tree: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        nested = _expand(value) if isinstance(value, Mapping) else value
        _deep_merge(out, unflatten({str(key): nested}))
    return out


def _deep_merge(into: dict[str, Any], new: Mapping[str, Any]) -> None:
    for key, value in new.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _deep_merge(into[key], value)
        else:
            into[key] = value


def load(cls: type[T], path: str | Path, node: str | None = None) -> T:
    """Load ``cls`` from a ROS params YAML file, validating every key (see :func:`build`)."""
    return build(cls, read_ros_params(path, node), source=path)

