"""Bags without ROS: write, read back with three readers, info, verify, recover, and bad input."""

import hashlib
import math
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from spanmorph_ros.cli import main
from spanmorph_ros.recording.distro import RCLPY_MAJOR, ros_distro
from spanmorph_ros.recording.errors import BagExistsError, BagFormatError, UnknownTopicError
from spanmorph_ros.recording.qos import subscription_qos
from spanmorph_ros.recording.reader import Bag, format_info, info
from spanmorph_ros.recording.recover import recover
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.verify import verify
from spanmorph_ros.recording.writer import METADATA, BagWriter, Topic

T = default_types()
T0 = 1_700_000_000_000_000_000
JS = "sensor_msgs/msg/JointState"
WT = "spanmorph_msgs/msg/WingTarget"


def joint_state(i: int) -> bytes:
    C, H, Tm = (T.message_class(n) for n in (JS, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    msg = C(H(Tm(i // 100, (i % 100) * 10_000_000), "rig"), ["shoulder", "elbow"],
            np.array([0.001 * i, -0.002 * i]), np.array([0.0, 0.0]), np.array([], dtype=float))
    return T.serialize(msg, JS)


def wing_target(i: int) -> bytes:
    C, H, Tm = (T.message_class(n) for n in (WT, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    msg = C(H(Tm(0, 0), ""), 25.0 + i, 0.1 * i, 0.05, -0.5, "coupled_xy", True, i % 2 == 0)
    return T.serialize(msg, WT)


def write_bag(path: Path, n: int = 300, **kwargs) -> Path:
    """/joints/state at 100 Hz and /wing/target at 50 Hz; publish time 1 ms before log time."""
    with BagWriter(path, **kwargs) as w:
        js = w.add_topic(Topic("/joints/state", T.schema(JS), (subscription_qos([], 10),)))
        wt = w.add_topic(Topic("/wing/target", T.schema(WT)))
        for i in range(n):
            stamp = T0 + i * 10_000_000
            w.write(js, stamp, joint_state(i), stamp - 1_000_000, i + 1)
            if i % 2 == 0:
                w.write(wt, stamp + 1, wing_target(i // 2), None, i // 2 + 1)
            if i % 50 == 49:
                w.flush()
    return path


def tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(p.name.encode() + (p.read_bytes() if p.is_file() else b""))
    return h.hexdigest()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_with_mcap_ros2_and_rosbags(tmp_path, compression):
    path = write_bag(tmp_path / "b", compression=compression)
    with open(path / "b_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == 450
        assert {s.name: s.encoding for s in summary.schemas.values()} == {JS: "ros2msg", WT: "ros2msg"}
        assert "MSG: std_msgs/Header" in summary.schemas[1].data.decode()
        meta = {c.topic: c.metadata for c in summary.channels.values()}
        assert "reliability: reliable" in meta["/joints/state"]["offered_qos_profiles"]
        assert meta["/wing/target"]["topic_type_hash"] == T.schema(WT).type_hash
        seen = {"/joints/state": [], "/wing/target": []}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic].append((message, decoded))
    message, decoded = seen["/joints/state"][7]
    assert (message.log_time - message.publish_time, message.sequence) == (1_000_000, 8)
    assert list(decoded.name) == ["shoulder", "elbow"] and decoded.position[1] == pytest.approx(-0.014)
    assert decoded.header.stamp.nanosec == 70_000_000
    message, decoded = seen["/wing/target"][3]
    assert (decoded.span_pct, decoded.ik_mode, decoded.clamped) == (28.0, "coupled_xy", False)
    assert message.publish_time == message.log_time
    with Reader(path) as r:
        assert {c.topic: c.msgcount for c in r.connections} == {"/joints/state": 300, "/wing/target": 150}
        assert sum(1 for _ in r.messages()) == 450
    assert verify(path).ok


# rosbag2_storage/include/rosbag2_storage/yaml.hpp and src/rosbag2_storage/qos.cpp, jazzy branch:
# the fields of BagMetadata version 9 in the order Jazzy's rosbag2 encodes them.
JAZZY_BAG = ["version", "storage_identifier", "duration", "starting_time", "message_count",
             "topics_with_message_count", "compression_format", "compression_mode", "relative_file_paths",
             "files", "custom_data", "ros_distro"]
JAZZY_TOPIC = ["name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"]
JAZZY_QOS = ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
             "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
JAZZY_FILE = ["path", "starting_time", "duration", "message_count"]


def test_metadata_has_jazzys_layout_version_and_distro(tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_DISTRO", raising=False)
    ros_distro.cache_clear()
    try:
        path = write_bag(tmp_path / "b", n=100)
        expected_distro = RCLPY_MAJOR[int(version("ros-rclpy").split(".")[0])]  # jazzy on the Jazzy venv
    finally:
        ros_distro.cache_clear()
    meta = yaml.safe_load((path / METADATA).read_text())["rosbag2_bagfile_information"]
    assert list(meta) == JAZZY_BAG
    assert (meta["version"], meta["storage_identifier"], meta["message_count"]) == (9, "mcap", 150)
    assert meta["ros_distro"] == expected_distro
    assert (meta["compression_format"], meta["compression_mode"]) == ("", "")
    assert meta["starting_time"] == {"nanoseconds_since_epoch": T0}
    assert meta["duration"] == {"nanoseconds": 99 * 10_000_000}
    assert meta["relative_file_paths"] == ["b_0.mcap"] and meta["custom_data"] == {}
    assert [list(f) for f in meta["files"]] == [JAZZY_FILE] and meta["files"][0]["message_count"] == 150
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert [list(t) for t in topics.values()] == [["topic_metadata", "message_count"]] * 2
    assert all(list(t["topic_metadata"]) == JAZZY_TOPIC for t in topics.values())
    assert topics["/joints/state"]["message_count"] == 100
    (qos,) = topics["/joints/state"]["topic_metadata"]["offered_qos_profiles"]  # a YAML list, not a string
    assert list(qos) == JAZZY_QOS
    assert (qos["history"], qos["depth"], qos["reliability"], qos["durability"]) == (
        "keep_last", 10, "reliable", "volatile")
    assert qos["deadline"] == {"sec": 0, "nsec": 0}
    assert topics["/wing/target"]["topic_metadata"]["offered_qos_profiles"] == []
    assert topics["/wing/target"]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    with open(path / "b_0.mcap", "rb") as f:
        reader = make_reader(f)
        stored = [m.metadata for m in reader.iter_metadata() if m.name == "rosbag2"]
        channels = {c.topic: c.metadata for c in reader.get_summary().channels.values()}
    assert len(stored) == 2  # at open and when finished, as Jazzy's MCAP plugin writes them
    assert yaml.safe_load(stored[-1]["serialized_metadata"]) == meta
    assert channels["/wing/target"]["offered_qos_profiles"] == "[]"
    with Reader(path) as r:
        assert r.ros_distro == expected_distro
    assert format_info(info(path / "b_0.mcap")).splitlines()[4] == f"ROS distro: {expected_distro}"


def test_split_by_duration_and_size(tmp_path):
    by_time = write_bag(tmp_path / "t", n=300, max_file_duration=1_000_000_000)
    files = sorted(p.name for p in by_time.glob("*.mcap"))
    assert files == ["t_0.mcap", "t_1.mcap", "t_2.mcap"]
    assert [s.message_count for s in verify(by_time).files] == [150, 150, 150]
    by_size = write_bag(tmp_path / "s", n=300, compression="none", max_file_size=8000)
    report = verify(by_size)
    assert report.ok and len(report.files) > 2
    assert report.topic_counts() == {"/joints/state": 300, "/wing/target": 150}
    with Bag(by_size) as bag:
        stamps = [s for _, s, _ in bag.messages()]
    assert len(stamps) == 450 and stamps == sorted(stamps)


def test_writer_never_overwrites(tmp_path):
    write_bag(tmp_path / "b", n=1)
    with pytest.raises(BagExistsError, match="exists already"):
        BagWriter(tmp_path / "b")


def test_info_figures(tmp_path):
    path = write_bag(tmp_path / "b", n=301)
    i = info(path)
    assert (i.message_count, i.start, i.end) == (452, T0, T0 + 3_000_000_001)
    assert i.duration == pytest.approx(3.0)
    rates = {t.name: (t.msgtype, t.count, t.rate) for t in i.topics}
    assert rates["/joints/state"][:2] == (JS, 301) and rates["/joints/state"][2] == pytest.approx(100.0)
    assert rates["/wing/target"][1] == 151 and rates["/wing/target"][2] == pytest.approx(50.0)
    assert i.size == (path / "b_0.mcap").stat().st_size
    text = format_info(i)
    assert "Duration:   3.000 s" in text and "/wing/target" in text and "50.00 Hz" in text


def test_info_gives_rates_only_where_they_mean_something(tmp_path, capsys):
    """A steady 100 Hz topic, 18 /rosout messages in a 30 us burst, one latched message; 30 s."""
    with BagWriter(tmp_path / "b") as w:
        steady, burst, latched = (w.add_topic(Topic(name, T.schema(JS)))
                                  for name in ("/joints/state", "/rosout", "/latched"))
        w.write(latched, T0 + 5, joint_state(0))
        for i in range(18):
            w.write(burst, T0 + 500_000_000 + i * 30_000 // 17, joint_state(i))
        for i in range(3001):
            w.write(steady, T0 + i * 10_000_000, joint_state(i))
    rates = {t.name: (t.count, t.rate, t.no_rate) for t in info(tmp_path / "b").topics}
    assert rates["/joints/state"] == (3001, pytest.approx(100.0), "")
    assert rates["/rosout"] == (18, None, "burst") and rates["/latched"] == (1, None, "few")
    assert main(["bag", "info", str(tmp_path / "b")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-4].endswith("3001 msgs     100.00 Hz") and "/joints/state" in lines[-4]
    assert lines[-3].endswith("1 msgs          - few") and lines[-2].endswith("18 msgs          - burst")
    assert lines[-1] == ("Rate -:     few: fewer than 10 messages; "
                         "burst: spread over less than 1 s or 10% of the bag")


def test_bag_decodes_and_rejects_unknown_topics(tmp_path):
    with Bag(write_bag(tmp_path / "b", n=10)) as bag:
        decoded = [m for _, _, m in bag.decoded(["/wing/target"])]
        assert [m.span_pct for m in decoded] == [25.0, 26.0, 27.0, 28.0, 29.0]
        with pytest.raises(UnknownTopicError, match="/nope"):
            list(bag.messages(["/nope"]))


def truncated_copy(src: Path, dst: Path, size: int) -> Path:
    dst.mkdir()
    data = (src / f"{src.name}_0.mcap").read_bytes()
    (dst / f"{dst.name}_0.mcap").write_bytes(data[:size])
    return dst


@settings(max_examples=25, deadline=None)
@given(fraction=st.floats(0.02, 0.999))
def test_recover_keeps_every_complete_chunk(tmp_path_factory, fraction):
    base = tmp_path_factory.mktemp("rec")
    src = write_bag(base / "b", n=300)
    cut_at = int((src / "b_0.mcap").stat().st_size * fraction)
    with open(src / "b_0.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut_at]
    cut = truncated_copy(src, base / "cut", cut_at)
    before = tree_digest(cut)
    if not complete:
        with pytest.raises(BagFormatError, match="nothing recoverable"):
            recover(cut)
        assert not (base / "cut.recovered").exists()
        return
    report = recover(cut)
    assert tree_digest(cut) == before
    assert report.output == base / "cut.recovered" and verify(report.output).ok
    last = max(c.message_end_time for c in complete)
    with Bag(src) as full:
        want = [m for m in full.messages() if m[1] <= last]
    with Bag(report.output) as bag:
        assert list(bag.messages()) == want
    assert report.message_count == len(want)


def test_recover_skips_a_damaged_chunk_and_verify_reports_it(tmp_path):
    src = write_bag(tmp_path / "b", n=300, compression="none")
    with open(src / "b_0.mcap", "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray((src / "b_0.mcap").read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 5] ^= 0xFF
    (src / "b_0.mcap").write_bytes(bytes(data))
    problems = verify(src).problems
    assert any("crc validation failed" in p for p in problems), problems
    report = recover(src, tmp_path / "out")
    lost = 450 - report.message_count
    after = verify(tmp_path / "out")
    assert 0 < lost < 450 and all(p.startswith("loss: ") for p in after.problems)
    assert sum(s.missing for s in after.sequences.values()) == lost  # the gap is visible


def test_recover_keeps_split_files(tmp_path):
    src = write_bag(tmp_path / "b", n=300, max_file_duration=1_000_000_000)
    (src / METADATA).unlink()
    report = recover(src, tmp_path / "out")
    assert report.message_count == 450
    names = sorted(p.name for p in (tmp_path / "out").glob("*.mcap"))
    assert names == ["out_0.mcap", "out_1.mcap", "out_2.mcap"]


@pytest.mark.parametrize("make, command, message", [
    (lambda p: p / "missing", "info", "no such file or folder"),
    (lambda p: p, "info", "folder has no metadata.yaml and no .mcap file"),
    (lambda p: truncated_copy(write_bag(p / "b", n=300), p / "cut", 5000), "info",
     "folder has no metadata.yaml (it holds cut_0.mcap; run `spanmorph bag recover PATH`"),
    (lambda p: _file(p / "x.mcap", b"garbage"), "info", "unreadable bag"),
    (lambda p: _file(p / "x.txt", b"garbage"), "info", "not a bag"),
    (lambda p: _truncated_with_metadata(p), "info", "unreadable bag"),
    (lambda p: _truncated_with_metadata(p), "play", "unreadable bag"),
    (lambda p: p / "missing", "play", "no such file or folder"),
    (lambda p: _truncated_with_metadata(p), "verify", "no such file"),
    (lambda p: p / "missing", "recover", "no such file or folder"),
    (lambda p: p, "recover", "no .mcap file"),
    (lambda p: _file(p / "x.mcap", b"garbage"), "recover", "nothing recoverable"),
    (lambda p: write_bag(p / "b", n=10), "play --remap nocolon", "old:=new"),
    (lambda p: write_bag(p / "b", n=10), "play --rate 0", "out of range"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, command, message):
    target = make(tmp_path)
    if command == "verify":
        target = tmp_path / "elsewhere"
    before = tree_digest(tmp_path)
    action, *extra = command.split()
    code = main(["bag", action, str(target), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert tree_digest(tmp_path) == before


def test_recover_refuses_an_existing_output(tmp_path, capsys):
    cut = truncated_copy(write_bag(tmp_path / "b", n=300), tmp_path / "cut", 12000)
    (tmp_path / "cut.recovered").mkdir()
    assert main(["bag", "recover", str(cut)]) == 2
    assert "cut.recovered exists already" in capsys.readouterr().err
    assert main(["bag", "recover", str(cut), "-o", str(cut / "inside")]) == 2
    assert "must not be inside the input" in capsys.readouterr().err
    assert sorted(p.name for p in cut.iterdir()) == ["cut_0.mcap"]


def _file(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _truncated_with_metadata(base: Path) -> Path:
    src = write_bag(base / "b", n=300)
    mcap = src / "b_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-100])
    return src


def test_verify_cli_reports_problems_with_exit_1(tmp_path, capsys):
    src = write_bag(tmp_path / "b", n=100)
    assert main(["bag", "verify", str(src)]) == 0
    out = capsys.readouterr().out
    assert "OK (150 messages" in out and "loss check: 0 missing on 2 topics" in out
    meta = src / METADATA
    meta.write_text(meta.read_text().replace("message_count: 100", "message_count: 99"))
    assert main(["bag", "verify", str(src)]) == 1
    assert "/joints/state: says 99, files hold 100" in capsys.readouterr().out


def test_verify_reports_publisher_sequence_gaps(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        one = w.add_topic(Topic("/one", T.schema(JS)))
        many = w.add_topic(Topic("/many", T.schema(JS)))
        for i, seq in enumerate([1, 2, 3, 5, 6, 9]):
            w.write(one, T0 + i, joint_state(i), None, seq)
        for i, seq in enumerate([1, 1, 2, 3, 2]):  # two publishers
            w.write(many, T0 + i, joint_state(i), None, seq)
    report = verify(tmp_path / "b")
    assert report.problems == ["loss: /one: 3 of 9 messages missing (publisher sequence 1..9)"]
    assert report.sequences["/one"].judged and not report.sequences["/many"].judged


def test_recover_cli_writes_beside_the_input(tmp_path, capsys):
    cut = truncated_copy(write_bag(tmp_path / "b", n=300), tmp_path / "cut", 12000)
    assert main(["bag", "recover", str(cut)]) == 0
    out = capsys.readouterr().out
    assert f"to {tmp_path / 'cut.recovered'}" in out and "incomplete record" in out
    assert main(["bag", "info", str(tmp_path / "cut.recovered")]) == 0
    assert not math.isnan(info(tmp_path / "cut.recovered").duration)


def test_an_empty_bag_reads_as_empty(tmp_path):
    with BagWriter(tmp_path / "e") as w:
        w.add_topic(Topic("/a", T.schema("std_msgs/msg/Float64")))
    i = info(tmp_path / "e")
    assert (i.message_count, i.duration) == (0, 0.0)
    assert [(t.name, t.count, t.rate, t.no_rate) for t in i.topics] == [("/a", 0, None, "few")]
    assert verify(tmp_path / "e").ok


@pytest.mark.parametrize("args, message", [([], "nothing selected"), (["-a", "-e", "("], "regex"),
                                           (["-a", "--flush-period", "0"], "flush_period"),
                                           (["-a", "-o", "{tmp}"], "exists already")])
def test_record_refuses_bad_input_before_starting(tmp_path, capsys, args, message):
    code = main(["record", *[a.format(tmp=tmp_path) for a in args]])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []
