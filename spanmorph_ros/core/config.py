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
import re
import typing
from collections.abc import Callable, Hashable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = ["WILDCARD", "ConfigError", "ParamsLoader", "Spec", "build", "check_value", "flatten", "iter_specs",
           "load", "param", "parse_value", "read_params_file", "read_ros_params", "section", "to_flat",
           "unflatten", "yaml_problem"]

T = TypeVar("T")

WILDCARD = "/**"
"""ROS params-file section that applies to every node."""


class ConfigError(ValueError):
    """A configuration value is unknown, mistyped or out of range.

    The message names the source file (if any), the dotted key (if any) and what is allowed.
    """

    def __init__(self, key: str, problem: str, source: str | Path | None = None) -> None:
        self.key = key
        self.problem = problem
        self.source = str(source) if source is not None else None
        where = f"{self.source}: " if self.source else ""
        what = f"{key}: " if key else ""
        super().__init__(f"{where}{what}{problem}")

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


def _check_range(value: float, spec: Spec, key: str, source: str | Path | None) -> None:
    """Raise ConfigError unless ``spec.lo <= value <= spec.hi`` (in the field's unit; None is unbounded)."""
    if (spec.lo is not None and value < spec.lo) or (spec.hi is not None and value > spec.hi):
        raise ConfigError(key, f"{value!r} is out of range; allowed {spec.describe_range()}", source)


def _check_bool(value: Any, spec: Spec, key: str, source: str | Path | None) -> bool:
    """``value`` if it is a YAML boolean."""
    if not isinstance(value, bool):
        raise ConfigError(key, f"expected true or false, got {value!r}", source)
    return value


def _check_int(value: Any, spec: Spec, key: str, source: str | Path | None) -> int:
    """``value`` if it is an integer (not a boolean) within the range of ``spec``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, f"expected an integer, got {value!r}", source)
    _check_range(value, spec, key, source)
    return value


def _check_float(value: Any, spec: Spec, key: str, source: str | Path | None) -> float:
    """``value`` as a float if it is a number (not a boolean, not NaN) within the range of ``spec``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"expected a number, got {value!r}", source)
    number = float(value)
    if math.isnan(number):
        raise ConfigError(key, f"NaN is not allowed; allowed {spec.describe_range()}", source)
    _check_range(number, spec, key, source)
    return number


def _check_str(value: Any, spec: Spec, key: str, source: str | Path | None) -> str:
    """``value`` if it is a string, and one of ``spec.choices`` when the field is an enumeration."""
    if not isinstance(value, str):
        raise ConfigError(key, f"expected a string, got {value!r}", source)
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(key, f"{value!r} is not allowed; allowed {spec.describe_range()}", source)
    return value


_SCALAR_CHECKS: dict[type, Callable[[Any, Spec, str, str | Path | None], Any]] = {
    bool: _check_bool, int: _check_int, float: _check_float, str: _check_str,
}
"""Checker of a scalar field by its type hint."""


def _check_scalar(kind: type, value: Any, spec: Spec, key: str, source: str | Path | None) -> Any:
    """``value`` checked as a scalar field of type ``kind`` (bool, int, float or str), as built."""
    check = _SCALAR_CHECKS.get(kind)
    if check is None:  # pragma: no cover - schema authoring error
        raise TypeError(f"unsupported parameter type {kind!r} for {key}")
    return check(value, spec, key, source)


def check_value(hint: Any, value: Any, spec: Spec, key: str, source: str | Path | None = None) -> Any:
    """``value`` checked against a field's type ``hint`` and ``spec`` (type, range, choices), as built.

    An integer is a valid float (and becomes one); a list is a valid tuple.

    Raises:
        ConfigError: naming ``key`` and what is allowed.
    """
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
            kwargs[f.name] = check_value(hints[f.name], raw, f.metadata["spec"], key, source)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError as exc:
            raise ConfigError(prefix + exc.key, exc.problem, source) from None
    return obj


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Turn dotted keys (``a.b.c: 1``, as ROS parameters are named) into nested dicts.

    Raises:
        ConfigError: a name is both a value and a section (``a: 1`` and ``a.b: 2``).
    """
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(key, "is inside a section that is also given a value")
        if isinstance(node.get(leaf), dict):
            raise ConfigError(key, "is a section and is also given a value")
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


class ParamsLoader(yaml.SafeLoader):
    """PyYAML's safe loader, typing values as rcl's params parser does and refusing repeated keys.

    Where YAML 1.1 and rcl differ, rcl's reading is what a node gets: ``1e5`` (no dot) and
    ``inf``/``nan`` (any case, signed) are floats here too. A key repeated in one mapping (which rcl
    and PyYAML resolve silently, the last one winning) is a ``ConstructorError`` with its line.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        """Like SafeLoader's, but a repeated key is an error (at the repeat)."""
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` keys may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, Hashable) and key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"repeated key {key!r}",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+|inf|infinity|nan)$", re.IGNORECASE),
    list("-+0123456789.iInN"))


def yaml_problem(exc: yaml.YAMLError) -> tuple[yaml.Mark | None, str]:
    """Where a YAML error is (None if unknown) and its problem, in one line."""
    if isinstance(exc, yaml.MarkedYAMLError):
        return exc.problem_mark or exc.context_mark, str(exc.problem or exc.context)
    return None, str(exc).replace("\n", " ")


def parse_value(text: str) -> Any:
    """A parameter value as ``-p name:=TEXT`` types it: a YAML scalar or list, read as rcl reads it.

    Raises:
        ConfigError: ``text`` is not YAML (no key, no source: the caller names them).
    """
    try:
        return yaml.load(text, Loader=ParamsLoader)  # a SafeLoader
    except yaml.YAMLError as exc:
        mark, problem = yaml_problem(exc)
        where = f", at character {mark.column + 1}" if mark is not None else ""
        raise ConfigError("", f"not a YAML value ({problem}{where})") from None


def flatten(tree: Mapping[Any, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings -> dotted names (``{a: {b: 1}, a.c: 2}`` -> ``{a.b: 1, a.c: 2}``), as rcl names them.

    Raises:
        ConfigError: one name given twice (``a.b`` and ``a: {b: ...}``), or both as a value and a section.
    """
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = prefix + str(key)
        leaves = flatten(value, name + ".") if isinstance(value, Mapping) else {name: value}
        for sub, leaf in leaves.items():
            if sub in out:
                raise ConfigError(sub, "given twice (as a dotted name and in a section)")
            out[sub] = leaf
    for name in out:
        parts = name.split(".")
        for n in range(1, len(parts)):
            if ".".join(parts[:n]) in out:
                raise ConfigError(".".join(parts[:n]), f"is both a value and the section of {name}")
    return out


_ALLOWED_FILE = "allowed a ROS params YAML file"


def _read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; any failure is a one-line ConfigError naming the file."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("<file>", "no such file", path) from None
    except IsADirectoryError:
        raise ConfigError("", f"is a directory; {_ALLOWED_FILE}", path) from None
    except UnicodeDecodeError as exc:
        raise ConfigError("", f"not a text file (byte {exc.object[exc.start]:#04x} at offset {exc.start} is "
                          f"not UTF-8); {_ALLOWED_FILE}", path) from None
    except OSError as exc:
        raise ConfigError("", f"{exc.strerror.lower() if exc.strerror else exc}", path) from None


def _load_document(text: str, path: Path) -> Mapping[Any, Any]:
    """The top-level mapping of a params file's ``text``, read by :class:`ParamsLoader`.

    Raises:
        ConfigError: ``text`` holds a control character, is not YAML, is empty or not a mapping
            (YAML errors name ``path:line:column``).
    """
    try:
        doc = yaml.load(text, Loader=ParamsLoader)  # a SafeLoader
    except yaml.reader.ReaderError as exc:  # a control character: the other loader errors are marked
        raise ConfigError("", f"not a text file (character {exc.character:#04x} at offset {exc.position}); "
                          f"{_ALLOWED_FILE}", path) from None
    except yaml.YAMLError as exc:
        mark, problem = yaml_problem(exc)
        where = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        raise ConfigError("", f"YAML syntax error: {problem}", f"{path}{where}") from None
    if doc is None:
        raise ConfigError("", "empty file: no parameters at all; allowed a mapping of node names to "
                          "{ros__parameters: ...}", path)
    if not isinstance(doc, Mapping):
        raise ConfigError("<file>", "expected a mapping of node names to {ros__parameters: ...}", path)
    return doc


def _section_params(name: str, body: Any, path: Path) -> dict[str, Any]:
    """Section ``name``'s parameters by dotted name; its ``body`` must be ``{ros__parameters: mapping}``."""
    if not isinstance(body, Mapping) or "ros__parameters" not in body:
        raise ConfigError(name, "expected a 'ros__parameters' mapping", path)
    extra = sorted(str(k) for k in body if k != "ros__parameters")
    if extra:
        raise ConfigError(name, f"unexpected {', '.join(extra)} beside ros__parameters (nested "
                          "namespaces are not supported: name the node /NAMESPACE/NODE)", path)
    tree = body["ros__parameters"]
    if tree is not None and not isinstance(tree, Mapping):
        raise ConfigError(name, "expected a 'ros__parameters' mapping", path)
    try:
        return flatten(tree or {})
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.problem, f"{path}: {name}") from None


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Every section of a ROS params-format YAML file: its name as written -> parameters by dotted name.

    A section is ``NAME: {ros__parameters: {...}}`` (an empty ``ros__parameters`` has no parameters).
    Each problem is one line naming the file (and ``:line:column`` for YAML errors).

    Raises:
        ConfigError: the file cannot be read, is not UTF-8 text, not YAML (or repeats a key), empty,
            not a mapping of sections, or a section is not ``{ros__parameters: mapping}``.
    """
    path = Path(path)
    doc = _load_document(_read_text(path), path)
    return {str(name): _section_params(str(name), body, path) for name, body in doc.items()}


def read_ros_params(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read a ROS params-format YAML file and return the parameters for ``node``, nested by their dots.

    The ``/**`` section applies to every node; the section named ``node`` (with or without
    a leading slash) is merged over it. With ``node=None`` only ``/**`` is returned.

    Raises:
        ConfigError: as :func:`read_params_file`.
    """
    sections = read_params_file(path)
    bare = node.lstrip("/") if node else ""
    merged: dict[str, Any] = {}
    for name in [WILDCARD] + ([bare, "/" + bare] if bare else []):
        merged.update(sections.get(name, {}))
    return unflatten(merged)


def load(cls: type[T], path: str | Path, node: str | None = None) -> T:
    """Load ``cls`` from a ROS params YAML file, validating every key (see :func:`build`)."""
    return build(cls, read_ros_params(path, node), source=path)

