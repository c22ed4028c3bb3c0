"""Tests of spanmorph_ros.core.config: specs, validation, ROS params YAML and flattening."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from spanmorph_ros.core.config import (
    WILDCARD,
    ConfigError,
    Spec,
    build,
    check_value,
    flatten,
    iter_specs,
    load,
    param,
    parse_value,
    read_params_file,
    read_ros_params,
    section,
    to_flat,
    unflatten,
)


@dataclass(frozen=True)
class Inner:
    gain: float = param(1.0, "a gain", unit="V/rad", lo=0.0, hi=10.0)
    mode: str = param("fast", "a mode", choices=("fast", "slow"))


@dataclass(frozen=True)
class Outer:
    count: int = param(3, "a count", lo=1, hi=5)
    enabled: bool = param(True, "a flag")
    offset: float = param(0.0, "unbounded offset", unit="m")
    limits: tuple[float, ...] = param((0.0, 1.0), "increasing limits", unit="m", lo=-2.0, hi=2.0)
    pair: tuple[int, str] = param((1, "a"), "a fixed-length pair")
    inner: Inner = section(Inner, "nested section")

    def validate(self) -> None:
        if not self.limits[0] < self.limits[-1]:
            raise ConfigError("limits", f"must increase, got {list(self.limits)}")


@dataclass(frozen=True)
class Deep:
    name: str = param("rig", "free text")
    outer: Outer = section(Outer, "two levels")


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return path


# --- build ----------------------------------------------------------------------------------------

def test_build_with_defaults():
    assert build(Deep, {}) == Deep()
    assert build(Deep, None) == Deep()
    assert build(Deep, {}).outer.inner.gain == 1.0


def test_build_overrides_and_converts():
    obj = build(Deep, {"outer": {"count": 4, "limits": [-1, 2], "inner": {"gain": 2}}})
    assert obj.outer.count == 4
    assert obj.outer.limits == (-1.0, 2.0)
    assert obj.outer.inner == Inner(gain=2.0, mode="fast")
    assert isinstance(obj.outer.inner.gain, float)
    assert obj.outer.enabled is True and obj.name == "rig"


def test_unknown_key_names_file_dotted_key_and_known_keys():
    with pytest.raises(ConfigError) as exc:
        build(Deep, {"outer": {"inner": {"gian": 1.0}}}, source="config/rig.yaml")
    assert str(exc.value) == "config/rig.yaml: outer.inner.gian: unknown key; known keys: gain, mode"
    assert (exc.value.key, exc.value.source) == ("outer.inner.gian", "config/rig.yaml")


@pytest.mark.parametrize(("values", "key", "words"), [
    ({"outer": {"inner": {"gain": "high"}}}, "outer.inner.gain", "expected a number, got 'high'"),
    ({"outer": {"inner": {"gain": True}}}, "outer.inner.gain", "expected a number"),
    ({"outer": {"count": 2.5}}, "outer.count", "expected an integer"),
    ({"outer": {"count": True}}, "outer.count", "expected an integer"),
    ({"outer": {"enabled": 1}}, "outer.enabled", "expected true or false"),
    ({"name": 7}, "name", "expected a string"),
    ({"outer": {"inner": 3}}, "outer.inner", "expected a mapping (section)"),
    ({"outer": {"limits": 1.0}}, "outer.limits", "expected a list"),
])
def test_wrong_type(values, key, words):
    with pytest.raises(ConfigError) as exc:
        build(Deep, values)
    assert exc.value.key == key
    assert words in exc.value.problem


@pytest.mark.parametrize(("values", "key", "allowed"), [
    ({"count": 9}, "count", "allowed [1, 5]"),
    ({"count": 0}, "count", "allowed [1, 5]"),
    ({"inner": {"gain": 10.5}}, "inner.gain", "allowed [0, 10] V/rad"),
    ({"inner": {"gain": -math.inf}}, "inner.gain", "allowed [0, 10] V/rad"),
    ({"limits": [0.0, 2.5]}, "limits[1]", "allowed [-2, 2] m"),
])
def test_out_of_range_names_the_range(values, key, allowed):
    with pytest.raises(ConfigError) as exc:
        build(Outer, values)
    assert exc.value.key == key
    assert "out of range" in exc.value.problem and allowed in exc.value.problem


def test_unbounded_float_accepts_inf_but_never_nan():
    assert build(Outer, {"offset": math.inf}).offset == math.inf
    for values, key in [({"offset": math.nan}, "offset"), ({"inner": {"gain": math.nan}}, "inner.gain"),
                        ({"limits": [math.nan, 1.0]}, "limits[0]")]:
        with pytest.raises(ConfigError, match="NaN is not allowed") as exc:
            build(Outer, values)
        assert exc.value.key == key


def test_choices():
    assert build(Inner, {"mode": "slow"}).mode == "slow"
    with pytest.raises(ConfigError) as exc:
        build(Inner, {"mode": "medium"})
    assert exc.value.problem == "'medium' is not allowed; allowed one of fast, slow"


def test_tuples_variable_and_fixed_length():
    assert build(Outer, {"limits": (-1.0, 0.0, 1.5)}).limits == (-1.0, 0.0, 1.5)
    assert build(Outer, {"pair": [4, "b"]}).pair == (4, "b")
    with pytest.raises(ConfigError, match="expected a list of 2 values") as exc:
        build(Outer, {"pair": [4, "b", "c"]})
    assert exc.value.key == "pair"
    with pytest.raises(ConfigError, match="expected a string") as exc:
        build(Outer, {"pair": [4, 5]})
    assert exc.value.key == "pair[1]"


def test_validate_hook_error_is_prefixed_with_the_section():
    with pytest.raises(ConfigError) as exc:
        build(Deep, {"outer": {"limits": [1.0, 0.0]}}, source="r.yaml")
    assert str(exc.value) == "r.yaml: outer.limits: must increase, got [1.0, 0.0]"


def test_nested_sections_with_prefix():
    with pytest.raises(ConfigError) as exc:
        build(Outer, {"inner": {"gain": 11.0}}, prefix="joint.")
    assert exc.value.key == "joint.inner.gain"


# --- ROS params YAML ------------------------------------------------------------------------------

RIG = """\
/**:
  ros__parameters:
    count: 2
    inner:
      gain: 3.0
valve_driver:
  ros__parameters:
    count: 4
    inner.mode: slow
other_node:
  ros__parameters:
    count: 5
"""


@pytest.mark.parametrize("node", ["valve_driver", "/valve_driver"])
def test_read_ros_params_merges_wildcard_and_node(tmp_path, node):
    path = write(tmp_path, RIG)
    assert read_ros_params(path, node) == {"count": 4, "inner": {"gain": 3.0, "mode": "slow"}}


@pytest.mark.parametrize("node", ["valve_driver", "/valve_driver"])
def test_read_ros_params_node_section_with_leading_slash(tmp_path, node):
    path = write(tmp_path, RIG.replace("valve_driver:", "/valve_driver:"))
    assert read_ros_params(path, node) == {"count": 4, "inner": {"gain": 3.0, "mode": "slow"}}


def test_read_ros_params_without_node_is_the_wildcard_only(tmp_path):
    path = write(tmp_path, RIG)
    assert read_ros_params(path) == {"count": 2, "inner": {"gain": 3.0}}
    assert read_ros_params(path, "absent_node") == {"count": 2, "inner": {"gain": 3.0}}
    assert WILDCARD == "/**"


def test_dotted_keys_inside_ros_parameters(tmp_path):
    path = write(tmp_path, """\
n:
  ros__parameters:
    outer.inner.gain: 2.5
    outer:
      count: 5
      inner.mode: slow
""")
    assert read_ros_params(path, "n") == {"outer": {"inner": {"gain": 2.5, "mode": "slow"}, "count": 5}}
    assert load(Deep, path, "n").outer == Outer(count=5, inner=Inner(gain=2.5, mode="slow"))


def test_empty_ros_parameters_is_allowed(tmp_path):
    path = write(tmp_path, "/**:\n  ros__parameters:\n")
    assert read_ros_params(path, "n") == {}


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError) as exc:
        read_ros_params(path)
    assert str(exc.value) == f"{path}: <file>: no such file"


@pytest.mark.parametrize(("text", "key", "words"), [
    ("- 1\n- 2\n", "<file>", "expected a mapping of node names"),
    ("n:\n  count: 1\n", "n", "expected a 'ros__parameters' mapping"),
    ("n: 3\n", "n", "expected a 'ros__parameters' mapping"),
    ("n:\n  ros__parameters: [1, 2]\n", "n", "expected a 'ros__parameters' mapping"),
    ("n:\n  ros__parameters: {}\n  params: {a: 1}\n", "n", "unexpected params beside ros__parameters"),
    ("n:\n  ros__parameters:\n    a: 1\n    a.b: 2\n", "a", "is both a value and the section of a.b"),
    ("n:\n  ros__parameters:\n    a.b: 1\n    a: {b: 2}\n", "a.b", "given twice"),
])
def test_malformed_files(tmp_path, text, key, words):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        read_ros_params(path, "n")
    assert exc.value.key == key
    assert words in exc.value.problem
    assert exc.value.source in (str(path), f"{path}: n")  # the section, if the problem is inside it


@pytest.mark.parametrize(("content", "message"), [
    ("a: [1, 2\n", "{path}:2:1: YAML syntax error: expected ',' or ']', but got '<stream end>'"),
    ("n:\n  ros__parameters:\n    kp: 1\n    kp: 2\n", "{path}:4:5: YAML syntax error: repeated key 'kp'"),
    ("n:\n  ros__parameters: {a: 1}\nn:\n  ros__parameters: {b: 1}\n",
     "{path}:3:1: YAML syntax error: repeated key 'n'"),
    ("", "{path}: empty file: no parameters at all; allowed a mapping of node names to "
         "{{ros__parameters: ...}}"),
    ("# only a comment\n", "{path}: empty file: no parameters at all; allowed a mapping of node names to "
                           "{{ros__parameters: ...}}"),
    ("a\0b: 1\n", "{path}: not a text file (character 0x00 at offset 1); allowed a ROS params YAML file"),
    (b"\xca\xfe", "{path}: not a text file (byte 0xca at offset 0 is not UTF-8); allowed a ROS params "
                  "YAML file"),
], ids=["syntax", "repeated-key", "repeated-section", "empty", "comments-only", "nul", "binary"])
def test_an_unreadable_params_file_is_one_line_naming_the_file_and_line(tmp_path, content, message):
    path = tmp_path / "rig.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ConfigError) as exc:
        read_params_file(path)
    assert str(exc.value) == message.format(path=path)
    assert "\n" not in str(exc.value)


def test_a_folder_is_not_a_params_file(tmp_path):
    with pytest.raises(ConfigError, match=f"^{tmp_path}: is a directory; allowed a ROS params YAML file$"):
        read_params_file(tmp_path)


def test_read_params_file_gives_every_section_flat_by_dotted_name(tmp_path):
    path = write(tmp_path, "/**:\n  ros__parameters:\n    pid: {kp: 2, lim: [1, 2]}\n    pid.ki: 1e-1\n"
                           "n:\n  ros__parameters:\n"
                           "base: &b\n  ros__parameters: {x: 1}\nm:\n  <<: *b\n")
    assert read_params_file(path) == {"/**": {"pid.kp": 2, "pid.lim": [1, 2], "pid.ki": 0.1}, "n": {},
                                      "base": {"x": 1}, "m": {"x": 1}}


@pytest.mark.parametrize(("text", "value"), [
    ("2", 2), ("2.5", 2.5), ("1e5", 1e5), ("1E-3", 1e-3), ("-2e+2", -200.0), (".5e1", 5.0), ("010", 8),
    ("inf", math.inf), ("-Infinity", -math.inf), (".inf", math.inf), ("true", True), ("yes", True),
    ("abc", "abc"), ("'1e5'", "1e5"), ('"abc"', "abc"), ("information", "information"),
    ("[1, 2.5]", [1, 2.5]), ("''", ""), ("~", None),
])
def test_parse_value_types_as_rcl_does(text, value):
    assert parse_value(text) == value and type(parse_value(text)) is type(value)


def test_parse_value_nan_is_a_float():
    assert math.isnan(parse_value("nan")) and math.isnan(parse_value("NaN"))


@pytest.mark.parametrize(("text", "problem"), [
    ("[1,2", "not a YAML value (expected ',' or ']', but got '<stream end>', at character 5)"),
    ("{a: 1", "not a YAML value (expected ',' or '}', but got '<stream end>', at character 6)"),
    ("a: b: c", "not a YAML value (mapping values are not allowed here, at character 5)"),
], ids=["list-unclosed", "mapping-unclosed", "nested-mapping"])
def test_parse_value_refuses_what_is_not_yaml_in_one_line(text, problem):
    with pytest.raises(ConfigError) as exc:
        parse_value(text)
    assert str(exc.value) == problem


def test_flatten_is_unflatten_s_inverse():
    tree = {"a": {"b": {"c": 1}, "d": 2}, "e": 3}
    assert flatten(tree) == {"a.b.c": 1, "a.d": 2, "e": 3} and unflatten(flatten(tree)) == tree
    assert flatten({"a.b": 1, "a": {"c": 2}}) == {"a.b": 1, "a.c": 2}


@pytest.mark.parametrize("flat", [{"a": 1, "a.b": 2}, {"a.b": 2, "a": 1}])
def test_unflatten_refuses_a_name_that_is_a_value_and_a_section(flat):
    with pytest.raises(ConfigError, match="also given a value"):
        unflatten(flat)


def test_check_value_is_build_s_check_of_one_field():
    spec = Spec("a gain", "V/rad", 0.0, 10.0)
    assert check_value(float, 2, spec, "kp") == 2.0
    with pytest.raises(ConfigError, match="^kp: 11.0 is out of range; allowed \\[0, 10\\] V/rad$"):
        check_value(float, 11, spec, "kp")
    with pytest.raises(ConfigError, match="^f.yaml: kp: expected a number, got 'x'$"):
        check_value(float, "x", spec, "kp", "f.yaml")


def test_an_error_without_a_key_names_the_source_and_the_problem():
    assert str(ConfigError("", "no parameters", "f.yaml")) == "f.yaml: no parameters"


def test_load_reports_the_file_in_errors(tmp_path):
    path = write(tmp_path, "n:\n  ros__parameters:\n    outer:\n      inner:\n        gain: .nan\n")
    with pytest.raises(ConfigError) as exc:
        load(Deep, path, "n")
    assert str(exc.value).startswith(f"{path}: outer.inner.gain: NaN is not allowed")


# --- specs and flattening ------------------------------------------------------------------------

def test_iter_specs_lists_every_leaf_with_default_and_spec():
    specs = {name: (hint, default, spec) for name, hint, default, spec in iter_specs(Deep)}
    assert list(specs) == ["name", "outer.count", "outer.enabled", "outer.offset", "outer.limits",
                           "outer.pair", "outer.inner.gain", "outer.inner.mode"]
    assert specs["outer.inner.gain"] == (float, 1.0, Spec("a gain", "V/rad", 0.0, 10.0))
    assert specs["outer.limits"][:2] == (tuple[float, ...], (0.0, 1.0))
    assert specs["outer.inner.mode"][2].choices == ("fast", "slow")


def test_describe_range():
    assert Spec("x", unit="V", lo=0.0, hi=10.0).describe_range() == "[0, 10] V"
    assert Spec("x", lo=1.5).describe_range() == "[1.5, inf]"
    assert Spec("x", hi=-1.0).describe_range() == "[-inf, -1]"
    assert Spec("x", choices=("a", "b")).describe_range() == "one of a, b"


def test_unflatten():
    assert unflatten({"a.b.c": 1, "a.d": 2, "e": 3}) == {"a": {"b": {"c": 1}, "d": 2}, "e": 3}


@pytest.mark.parametrize("values", [
    {},
    {"name": "x", "outer": {"count": 5, "enabled": False, "offset": -3.5, "limits": [-2, 0, 2],
                            "pair": [9, "z"], "inner": {"gain": 0.25, "mode": "slow"}}},
])
def test_to_flat_round_trip(values):
    obj = build(Deep, values)
    flat = to_flat(obj)
    assert list(flat) == [name for name, *_ in iter_specs(Deep)]
    assert flat["outer.inner.gain"] == obj.outer.inner.gain
    assert build(Deep, unflatten(flat)) == obj
