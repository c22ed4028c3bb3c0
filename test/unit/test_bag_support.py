"""The pure parts of recording: type definitions, options, QoS policy, playback clock, keys."""

import json
import os
import pty
import subprocess
import sys
import termios
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores

from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.recording import distro
from spanmorph_ros.recording.errors import UnknownTypeError
from spanmorph_ros.recording.guard import control_names, is_control, published_names, refusal
from spanmorph_ros.recording.options import PlayOptions, RecordOptions, is_hidden, is_topic_name, split_names
from spanmorph_ros.recording.qos import playback_qos, qos_yaml, subscription_qos
from spanmorph_ros.recording.reader import message_rate
from spanmorph_ros.recording.schedule import PlaybackClock
from spanmorph_ros.recording.terminal import Keys
from spanmorph_ros.recording.typestore import MessageTypes, default_types, find_msg_file, store_for

PURE = ["errors", "distro", "typestore", "options", "qos", "writer", "reader", "scan", "verify", "recover",
        "schedule", "terminal", "guard"]


def test_pure_recording_modules_do_not_import_ros():
    mods = [f"spanmorph_ros.recording.{m}" for m in PURE] + ["spanmorph_ros.analysis.fig15"]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}: importlib.import_module(m)\n"
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'std_msgs', 'sensor_msgs', 'spanmorph_msgs', 'rosgraph_msgs'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("typename, first_lines", [
    ("spanmorph_msgs/msg/RawSample", "std_msgs/Header header\nuint64 mcu_time_us\n"),
    ("spanmorph_msgs/msg/SpanCommand", "std_msgs/Header header\nfloat64 span_pct\n"),  # /span/command
])
def test_spanmorph_schema_carries_dependencies_and_the_installed_hash(typename, first_lines):
    schema = default_types().schema(typename)
    assert schema.encoding == "ros2msg"
    assert schema.text.startswith(first_lines)
    assert "MSG: std_msgs/Header" in schema.text and "MSG: builtin_interfaces/Time" in schema.text
    installed = find_msg_file(typename).with_suffix(".json")
    if installed.is_file():
        hashes = {h["type_name"]: h["hash_string"] for h in json.loads(installed.read_text())["type_hashes"]}
        assert hashes[typename] == schema.type_hash


@pytest.fixture
def fresh_distro(monkeypatch):
    """ros_distro() computed anew, with ROS_DISTRO unset; the cache is cleared again afterwards."""
    monkeypatch.delenv("ROS_DISTRO", raising=False)
    distro.ros_distro.cache_clear()
    yield monkeypatch
    distro.ros_distro.cache_clear()


class _Dist:
    def __init__(self, name: str) -> None:
        self.metadata = {"Name": name}


def _wheels(monkeypatch, names: list[str], rclpy: str | None) -> None:
    def version(name: str) -> str:
        if name != "ros-rclpy" or rclpy is None:
            raise distro.PackageNotFoundError(name)
        return rclpy
    monkeypatch.setattr(distro, "distributions", lambda: [_Dist(n) for n in names])
    monkeypatch.setattr(distro, "version", version)


def test_the_installed_wheels_give_the_distro(fresh_distro):
    major = int(distro.version("ros-rclpy").split(".")[0])
    assert distro.ros_distro() == distro.RCLPY_MAJOR[major]


@pytest.mark.parametrize("names, rclpy, expected", [
    (["numpy", "ros-jazzy-rclpy", "ros-rclpy"], "7.1.6", "jazzy"),
    (["ros_kilted_rclpy"], None, "kilted"),
    (["ros-rclpy"], "9.1.2", "kilted"),
    (["ros-rclpy"], "7.1.6", "jazzy"),
    (["ros-jazzy-rclpy", "ros-kilted-rclpy"], "9.1.2", "kilted"),  # two meta-packages: rclpy decides
    (["ros-rclpy"], "3.3.0", ""),
    ([], None, ""),
])
def test_distro_from_wheels(fresh_distro, names, rclpy, expected):
    _wheels(fresh_distro, names, rclpy)
    assert distro.ros_distro() == expected


def test_ros_distro_variable_wins(fresh_distro):
    _wheels(fresh_distro, ["ros-jazzy-rclpy"], "7.1.6")
    fresh_distro.setenv("ROS_DISTRO", "kilted")
    assert distro.ros_distro() == "kilted"


def test_typestore_follows_the_distro(fresh_distro):
    assert (store_for("jazzy"), store_for("kilted"), store_for("humble")) == (
        Stores.ROS2_JAZZY, Stores.ROS2_KILTED, Stores.ROS2_HUMBLE)
    assert store_for("") == store_for("nosuch") == Stores.ROS2_JAZZY
    goals = "nav_msgs/msg/Goals"  # new in Kilted
    assert goals in MessageTypes("kilted").store.fielddefs
    assert goals not in MessageTypes("jazzy").store.fielddefs
    for name, known in [("kilted", True), ("jazzy", False)]:
        fresh_distro.setenv("ROS_DISTRO", name)
        distro.ros_distro.cache_clear()
        assert (goals in MessageTypes().store.fielddefs) is known


@pytest.mark.parametrize("count, first, last, bag_span, expected", [
    (3001, 0, 30_000_000_000, 30_000_000_000, (100.0, "")),  # steady 100 Hz
    (18, 500_000_000, 500_030_000, 30_000_000_000, (None, "burst")),  # 18 messages in 30 us
    (18, 0, 30_000, 30_000, (None, "burst")),  # the same burst is the whole bag
    (1, 7, 7, 30_000_000_000, (None, "few")),  # a latched message
    (9, 0, 8_000_000_000, 30_000_000_000, (None, "few")),
    (201, 0, 2_000_000_000, 30_000_000_000, (None, "burst")),  # 2 s of a 30 s bag
    (10, 0, 1_000_000_000, 1_000_000_000, (9.0, "")),  # just enough
    (31, 0, 3_000_000_000, 30_000_000_000, (10.0, "")),  # 10 % of the bag
])
def test_rate_only_where_it_means_something(count, first, last, bag_span, expected):
    rate, why = message_rate(count, first, last, bag_span)
    assert (rate if rate is None else pytest.approx(rate), why) == expected


def test_types_load_from_a_share_dir_with_their_dependencies(tmp_path, monkeypatch):
    for pkg, name, text in [("pkg_a", "Outer", "pkg_b/Inner[2] pair\nInner2 local\n"),
                            ("pkg_a", "Inner2", "float64 x\n"),
                            ("pkg_b", "Inner", "std_msgs/Header header\nint32 n\n")]:
        (tmp_path / "share" / pkg / "msg").mkdir(parents=True, exist_ok=True)
        (tmp_path / "share" / pkg / "msg" / f"{name}.msg").write_text(text)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    types = MessageTypes()
    schema = types.schema("pkg_a/msg/Outer")
    assert "MSG: pkg_b/Inner" in schema.text and "MSG: pkg_a/Inner2" in schema.text
    Outer, Inner, Inner2 = (types.message_class(n) for n in ("pkg_a/msg/Outer", "pkg_b/msg/Inner",
                                                             "pkg_a/msg/Inner2"))
    H, Tm = types.message_class("std_msgs/msg/Header"), types.message_class("builtin_interfaces/msg/Time")
    msg = Outer([Inner(H(Tm(1, 2), "f"), 3), Inner(H(Tm(0, 0), ""), 4)], Inner2(0.5))
    back = types.deserialize(types.serialize(msg, "pkg_a/msg/Outer"), "pkg_a/msg/Outer")
    assert [p.n for p in back.pair] == [3, 4] and back.local.x == 0.5
    with pytest.raises(UnknownTypeError, match="no message definition for pkg_c/msg/Missing"):
        types.schema("pkg_c/msg/Missing")
    with pytest.raises(UnknownTypeError, match="pkg/msg/Name"):
        types.schema("notatype")


def test_record_selection_rules():
    opts = build(RecordOptions, {"topics": "/a, /_hidden/x", "regex": "^/joints/", "exclude": "target$"})
    assert opts.topic_list() == ("/a", "/_hidden/x")
    assert [opts.wants(t) for t in ("/a", "/_hidden/x", "/joints/state", "/joints/target", "/b")] == \
        [True, True, True, False, False]
    every = build(RecordOptions, {"all_topics": True, "exclude": "^/rosout$"})
    assert [every.wants(t) for t in ("/x", "/rosout", "/ns/_private")] == [True, False, False]
    assert build(RecordOptions, {"all_topics": True, "include_hidden": True}).wants("/ns/_private")


@pytest.mark.parametrize("values, key", [({}, "topics"), ({"regex": "("}, "regex"),
                                          ({"all_topics": True, "exclude": "[a"}, "exclude"),
                                          ({"all_topics": True, "compression": "gzip"}, "compression"),
                                          ({"all_topics": True, "flush_period": 0.0}, "flush_period"),
                                          ({"topics": "/a /1b"}, "topics"), ({"topics": "a b/"}, "topics"),
                                          ({"all_topics": True, "on_write_error": "stop"}, "on_write_error"),
                                          ({"all_topics": True, "write_reserve": -1}, "write_reserve")])
def test_record_options_refuse_bad_values(values, key):
    with pytest.raises(ConfigError) as err:
        build(RecordOptions, values)
    assert err.value.key == key


@given(st.lists(st.text(alphabet="/abc_", min_size=1, max_size=6), max_size=5),
       st.sampled_from([" ", ",", " , "]))
def test_split_names_round_trips(names, sep):
    names = [n for n in names if n.strip(" ,")]
    assert split_names(sep.join(names)) == tuple(names)


def test_hidden_topics():
    assert is_hidden("/_x") and is_hidden("/a/_b/c") and not is_hidden("/a_b/c")


def test_play_options_remaps():
    opts = build(PlayOptions, {"remap": ["/a:=/b", "/c:=/d/e"]})
    assert opts.remaps() == {"/a": "/b", "/c": "/d/e"}
    for bad, problem in ((":=/x", "not of the form old:=new"), ("/b:=/no way", "not a valid ROS topic name"),
                         ("/a:=/c", "/a is remapped twice")):
        with pytest.raises(ConfigError, match=f"remap\\[1\\].*{problem}"):
            build(PlayOptions, {"remap": ["/a:=/b", bad]})


@pytest.mark.parametrize("name, valid", [("/a", True), ("a/b_1", True), ("~/x", True), ("/_hidden", True),
                                         ("", False), ("/", False), ("/1a", False), ("/a/", False),
                                         ("//a", False), ("/a b", False), ("/a-b", False),
                                         ("/a/{node}", False)])
def test_topic_names(name, valid):
    assert is_topic_name(name) is valid


def test_control_topics_are_the_ones_the_rig_acts_on():
    control = ["/span/setpoint", "/span/command", "/span/other", "/wing/target", "/joints/target",
               "/joints/state", "/rig/raw", "/valve/shoulder/command", "/valve/x"]
    other = ["/wing/measured", "/pid/shoulder/state", "/rig/pressure/shoulder_A", "/diagnostics", "/clock",
             "/replay/joints/target", "/spanx", "/valves"]
    assert all(map(is_control, control)) and not any(map(is_control, other))


def test_published_names_rename_graph_topics_unless_remapped():
    names = published_names(["/diagnostics", "/rosout", "/parameter_events", "/joints/target", "/x"],
                            {"/rosout": "/rosout", "/x": "/joints/state"})
    assert names == {"/diagnostics": "/replay/diagnostics", "/rosout": "/rosout",
                     "/parameter_events": "/replay/parameter_events", "/joints/target": "/joints/target",
                     "/x": "/joints/state"}
    assert control_names(names.values()) == ["/joints/state", "/joints/target"]  # a remap onto one counts
    line = refusal(["/joints/target"], ["/valve_driver (named valve_driver)"], "42")
    assert "ROS_DOMAIN_ID 42: found /valve_driver" in line and "--allow-commands" in line


def _qos(rel: QosReliability, dur: QosDurability) -> Qos:
    t = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 7, rel, dur, t, t, QosLiveliness.AUTOMATIC, t, False)


def test_subscription_adapts_to_publishers_like_rosbag2():
    R, B = QosReliability.RELIABLE, QosReliability.BEST_EFFORT
    L, V = QosDurability.TRANSIENT_LOCAL, QosDurability.VOLATILE
    assert subscription_qos([_qos(R, L), _qos(R, L)], 500)[1:4] == (500, R, L)
    assert subscription_qos([_qos(R, L), _qos(B, V)], 500)[2:4] == (B, V)
    assert subscription_qos([], 5)[2:4] == (R, V)
    assert playback_qos([_qos(B, V), _qos(R, L)], 9)[1:4] == (9, R, L)
    assert playback_qos([_qos(B, V)], 9)[2:4] == (R, V)
    assert qos_yaml([]) == "[]" and "durability: transient_local" in qos_yaml([_qos(R, L)])


@given(rate=st.floats(0.05, 50.0), start=st.integers(0, 2**62),
       offsets=st.lists(st.integers(0, 10**12), max_size=20))
def test_clock_deadlines_are_absolute_and_scaled(rate, start, offsets):
    clock = PlaybackClock(start, rate, now=1000)
    for off in sorted(offsets):
        assert abs(clock.deadline(start + off) - (1000 + off / rate)) <= 1
        assert abs(clock.bag_time(clock.deadline(start + off)) - (start + off)) <= rate + 1


@given(pause_at=st.integers(0, 10**10), paused_for=st.integers(0, 10**10), rate=st.floats(0.1, 10.0))
def test_clock_pause_holds_bag_time_and_shifts_deadlines(pause_at, paused_for, rate):
    clock = PlaybackClock(0, rate, now=0)
    due = clock.deadline(10**11)
    clock.pause(pause_at)
    held = clock.bag_time(pause_at)
    assert clock.paused and clock.bag_time(pause_at + paused_for) == held
    clock.resume(pause_at + paused_for)
    assert not clock.paused and clock.deadline(10**11) == due + paused_for
    assert abs(clock.bag_time(pause_at + paused_for) - held) <= 1


def test_clock_restart_and_bad_rate():
    clock = PlaybackClock(5_000, 2.0, now=0)
    clock.restart(5_000, now=100)
    assert clock.deadline(7_000) == 1_100
    with pytest.raises(ValueError, match="rate"):
        PlaybackClock(0, 0.0, now=0)


def test_keys_without_a_terminal_just_sleep():
    with open(os.devnull) as null, Keys(null) as keys:
        assert not keys.interactive
        start = time.monotonic()
        assert keys.wait(0.02) == ""
        assert time.monotonic() - start >= 0.02
        with pytest.raises(ValueError, match="interactive"):
            keys.wait(None)


def test_keys_read_a_terminal_and_restore_its_mode():
    master, slave = pty.openpty()
    try:
        before = termios.tcgetattr(slave)
        with os.fdopen(os.dup(slave)) as stream, Keys(stream) as keys:
            assert keys.interactive
            assert termios.tcgetattr(slave)[3] & termios.ICANON == 0
            assert keys.wait(0.01) == ""
            os.write(master, b" ")
            assert keys.wait(1.0) == " "
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)
