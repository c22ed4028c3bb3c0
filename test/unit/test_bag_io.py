"""Bags without ROS: write, read back with three readers, info, verify, recover, and bad input."""

import errno
import hashlib
import math
import os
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
from spanmorph_ros.recording import writer
from spanmorph_ros.recording.distro import RCLPY_MAJOR, ros_distro
from spanmorph_ros.recording.errors import (
    BagExistsError,
    BagFormatError,
    BagOutputError,
    BagWriteError,
    UnknownTopicError,
)
from spanmorph_ros.recording.qos import subscription_qos
from spanmorph_ros.recording.reader import Bag, format_info, info
from spanmorph_ros.recording.recover import recover
from spanmorph_ros.recording.scan import scan_file
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.verify import verify
from spanmorph_ros.recording.writer import METADATA, RESERVE, BagWriter, Topic, end_file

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


def fill(w: BagWriter, n: int) -> None:
    """/joints/state at 100 Hz and /wing/target at 50 Hz; publish time 1 ms before log time."""
    js = w.add_topic(Topic("/joints/state", T.schema(JS), (subscription_qos([], 10),)))
    wt = w.add_topic(Topic("/wing/target", T.schema(WT)))
    for i in range(n):
        stamp = T0 + i * 10_000_000
        w.write(js, stamp, joint_state(i), stamp - 1_000_000, i + 1)
        if i % 2 == 0:
            w.write(wt, stamp + 1, wing_target(i // 2), None, i // 2 + 1)
        if i % 50 == 49:
            w.flush()


def write_bag(path: Path, n: int = 300, **kwargs) -> Path:
    """:func:`fill` a new bag."""
    with BagWriter(path, **kwargs) as w:
        fill(w, n)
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


def _good(base: Path) -> Path:
    return write_bag(base / "b", n=10)


def _with_metadata(base: Path, text: bytes) -> Path:
    """A bag whose metadata.yaml is replaced by ``text``."""
    bag = _good(base)
    (bag / METADATA).write_bytes(text)
    return bag


def _version_99(base: Path) -> Path:
    bag = _good(base)
    meta = bag / METADATA
    meta.write_text(meta.read_text().replace("version: 9\n", "version: 99\n"))
    return bag


def _without_file(base: Path) -> Path:
    bag = _good(base)
    (bag / "b_0.mcap").unlink()
    return bag


BINARY = bytes(range(256)) * 8
BAD_INPUT = {  # id: (make the target in tmp, command, message)
    "info-missing": (lambda p: p / "missing", "info", "no such file or folder"),
    "info-empty-folder": (lambda p: p, "info", "folder has no metadata.yaml and no .mcap file"),
    "info-killed-recording":
        (lambda p: truncated_copy(write_bag(p / "b", n=300), p / "cut", 5000), "info",
         "folder has no metadata.yaml (it holds cut_0.mcap; run `spanmorph bag recover PATH`"),
    "info-text-as-mcap":
        (lambda p: _file(p / "x.mcap", b"garbage"), "info", "unreadable bag: File magic is invalid"),
    "info-empty-mcap": (lambda p: _file(p / "x.mcap", b""), "info", "unreadable bag"),
    "info-binary-mcap": (lambda p: _file(p / "x.mcap", BINARY), "info", "unreadable bag"),
    "info-text-file": (lambda p: _file(p / "x.txt", b"garbage"), "info", "not a bag"),
    "info-binary-file": (lambda p: _file(p / "x.bin", BINARY), "info", "not a bag"),
    "info-device": (lambda p: Path("/dev/null"), "info", "not a bag"),
    "info-empty-path": (lambda p: "", "info", "argument PATH: an empty path is not allowed"),
    "info-blank-path": (lambda p: " ", "info", "argument PATH: an empty path is not allowed"),
    "info-name-too-long": (lambda p: p / ("a" * 300), "info", "no such file or folder"),
    "info-truncated": (lambda p: _truncated_with_metadata(p), "info", "unreadable bag"),
    "info-yaml-syntax":
        (lambda p: _with_metadata(p, b"[1, 2"), "info", "unreadable bag: Could not load YAML"),
    "info-yaml-list":
        (lambda p: _with_metadata(p, b"[1, 2]"), "info", "unreadable bag: Invalid bag metadata"),
    "info-yaml-string":
        (lambda p: _with_metadata(p, b"just text"), "info", "unreadable bag: Invalid bag metadata"),
    "info-yaml-empty": (lambda p: _with_metadata(p, b""), "info", "unreadable bag"),
    "info-yaml-binary": (lambda p: _with_metadata(p, BINARY), "info", "unreadable bag"),
    "info-yaml-keys-missing":
        (lambda p: _with_metadata(p, b"rosbag2_bagfile_information: {version: 9}"), "info",
         "unreadable bag: A metadata key is missing"),
    "info-version-99": (_version_99, "info", "version 99 not supported"),
    "info-file-missing": (_without_file, "info", "files are missing"),
    "verify-missing": (lambda p: p / "missing", "verify", "no such file or folder"),
    "verify-empty-folder": (lambda p: p, "verify", "folder has no metadata.yaml and no .mcap file"),
    "verify-text-as-mcap": (lambda p: _file(p / "x.mcap", b"garbage"), "verify", "not an MCAP file"),
    "verify-empty-mcap": (lambda p: _file(p / "x.mcap", b""), "verify", "not an MCAP file"),
    "verify-binary-mcap": (lambda p: _file(p / "x.mcap", BINARY), "verify", "not an MCAP file"),
    "verify-binary-file": (lambda p: _file(p / "x.bin", BINARY), "verify", "not a bag"),
    "verify-empty-path": (lambda p: "", "verify", "argument PATH: an empty path is not allowed"),
    "verify-yaml-syntax":
        (lambda p: _with_metadata(p, b"[1, 2"), "verify", "metadata.yaml: unreadable: ParserError"),
    "verify-yaml-list":
        (lambda p: _with_metadata(p, b"[1, 2]"), "verify", "metadata.yaml: unreadable: TypeError"),
    "verify-yaml-binary":
        (lambda p: _with_metadata(p, BINARY), "verify", "metadata.yaml: unreadable: UnicodeDecodeError"),
    "verify-yaml-keys-missing":
        (lambda p: _with_metadata(p, b"rosbag2_bagfile_information: {version: 9}"), "verify",
         "metadata.yaml: unreadable: KeyError"),
    "play-missing": (lambda p: p / "missing", "play", "no such file or folder"),
    "play-empty-folder": (lambda p: p, "play", "folder has no metadata.yaml and no .mcap file"),
    "play-text-as-mcap": (lambda p: _file(p / "x.mcap", b"garbage"), "play", "unreadable bag"),
    "play-binary-file": (lambda p: _file(p / "x.bin", BINARY), "play", "not a bag"),
    "play-empty-path": (lambda p: "", "play", "argument PATH: an empty path is not allowed"),
    "play-truncated": (lambda p: _truncated_with_metadata(p), "play", "unreadable bag"),
    "play-yaml-syntax":
        (lambda p: _with_metadata(p, b"[1, 2"), "play", "unreadable bag: Could not load YAML"),
    "play-remap-no-colon": (_good, "play --remap nocolon", "old:=new"),
    "play-remap-bad-name": (_good, "play --remap /joints/state:=/no+name", "not a valid ROS topic name"),
    "play-remap-twice":
        (_good, "play --remap /joints/state:=/a /joints/state:=/b", "/joints/state is remapped twice"),
    "play-rate-0": (_good, "play --rate 0", "rate: 0.0 is out of range"),
    "play-rate-negative": (_good, "play --rate -1", "rate: -1.0 is out of range"),
    "play-rate-1000": (_good, "play --rate 1000", "rate: 1000.0 is out of range"),
    "play-rate-nan": (_good, "play --rate nan", "rate: NaN is not allowed"),
    "play-rate-inf": (_good, "play --rate inf", "rate: inf is out of range"),
    "play-rate-text": (_good, "play --rate fast", "argument -r/--rate: invalid float value: 'fast'"),
    "play-start-offset-negative": (_good, "play --start-offset -1", "start_offset: -1.0 is out of range"),
    "play-clock-negative": (_good, "play --clock -5", "clock_hz: -5.0 is out of range"),
    "play-delay-nan": (_good, "play --delay nan", "delay: NaN is not allowed"),
    "play-wait-negative": (_good, "play --wait-subscribers -1", "wait_subscribers: -1.0 is out of range"),
    "play-qos-depth-0": (_good, "play --qos-depth 0", "qos_depth: 0 is out of range"),
    "recover-missing": (lambda p: p / "missing", "recover", "no such file or folder"),
    "recover-empty-folder": (lambda p: p, "recover", "no .mcap file"),
    "recover-text-as-mcap": (lambda p: _file(p / "x.mcap", b"garbage"), "recover", "nothing recoverable"),
    "recover-text-file": (lambda p: _file(p / "x.txt", b"garbage"), "recover", "not an .mcap file"),
    "recover-empty-path": (lambda p: "", "recover", "argument PATH: an empty path is not allowed"),
    "recover-output-empty": (_good, "recover -o", "argument -o/--output: an empty path is not allowed"),
    "recover-output-under-a-file":
        (_good, "recover -o /dev/null/x", "cannot create the bag folder: Not a directory"),
    "recover-output-uncreatable": (_good, "recover -o /proc/no/bag", "cannot create the bag folder"),
}


@pytest.mark.parametrize("make, command, message", BAD_INPUT.values(), ids=BAD_INPUT.keys())
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, command, message):
    target = make(tmp_path)
    before = tree_digest(tmp_path)
    action, *extra = command.split()
    extra += [""] if extra == ["-o"] else []  # an empty output
    code = main(["bag", action, str(target), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert tree_digest(tmp_path) == before


def test_verify_reports_an_unsupported_metadata_version(tmp_path, capsys):
    assert main(["bag", "verify", str(_version_99(tmp_path))]) == 1
    assert "metadata.yaml: version 99: rosbag2 reads 1..9" in capsys.readouterr().out


def test_recover_onto_a_full_disk_is_exit_1_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    cut = truncated_copy(write_bag(tmp_path / "b", n=300), tmp_path / "cut", 12000)
    fail_writes_after(monkeypatch, 3000)
    assert main(["bag", "recover", str(cut)]) == 1
    err = capsys.readouterr().err.strip()
    removed = ("cut.recovered: write error: [Errno 28] No space left on device; "
               "the incomplete output was removed")

    assert removed in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "cut.recovered").exists()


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


RECORD_BAD_INPUT = {  # id: (arguments, message)
    "nothing-selected": ([], "nothing selected"),
    "regex-bad": (["-a", "-e", "("], "regex: not a valid regular expression"),
    "exclude-bad": (["-a", "-x", "["], "exclude: not a valid regular expression"),
    "output-empty": (["-a", "-o", ""], "argument -o/--output: an empty path is not allowed"),
    "output-blank": (["-a", "-o", "  "], "argument -o/--output: an empty path is not allowed"),
    "output-exists": (["-a", "-o", "{tmp}"], "exists already"),
    "topic-digit-token": (["/joints/1state"], "'/joints/1state' is not a valid ROS topic name"),
    "topic-space": (["/a b"], "'/a b' is not a valid ROS topic name"),
    "topic-comma": (["/a,/b"], "'/a,/b' is not a valid ROS topic name"),
    "topic-trailing-slash": (["/joints/state/"], "is not a valid ROS topic name"),
    "topic-empty-token": (["/joints//state"], "is not a valid ROS topic name"),
    "topic-bad-char": (["/joints-state"], "is not a valid ROS topic name"),
    "flush-period-0": (["-a", "--flush-period", "0"], "flush_period: 0.0 is out of range"),
    "flush-period-nan": (["-a", "--flush-period", "nan"], "flush_period: NaN is not allowed"),
    "chunk-size-0": (["-a", "--chunk-size", "0"], "chunk_size: 0 is out of range"),
    "chunk-size-negative": (["-a", "--chunk-size", "-1"], "chunk_size: -1 is out of range"),
    "chunk-size-text": (["-a", "--chunk-size", "big"], "argument --chunk-size: invalid int value: 'big'"),
    "max-bag-size-negative": (["-a", "--max-bag-size", "-1"], "max_bag_size: -1 is out of range"),
    "max-bag-duration-negative":
        (["-a", "--max-bag-duration", "-1"], "max_bag_duration: -1.0 is out of range"),
    "max-bag-duration-inf": (["-a", "--max-bag-duration", "inf"], "max_bag_duration: inf is out of range"),
    "qos-depth-0": (["-a", "--qos-depth", "0"], "qos_depth: 0 is out of range"),
    "write-reserve-negative": (["-a", "--write-reserve", "-1"], "write_reserve: -1 is out of range"),
    "compression-unknown":
        (["-a", "--compression", "gzip"], "argument --compression: invalid choice: 'gzip'"),
    "on-write-error-unknown":
        (["-a", "--on-write-error", "stop"], "argument --on-write-error: invalid choice: 'stop'"),
}


@pytest.mark.parametrize("args, message", RECORD_BAD_INPUT.values(), ids=RECORD_BAD_INPUT.keys())
def test_record_refuses_bad_input_before_starting(tmp_path, capsys, args, message):
    code = main(["record", *[a.format(tmp=tmp_path) for a in args]])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []


def fail_writes_after(mp: pytest.MonkeyPatch, budget: int) -> None:
    """The bag files' writes fail with ENOSPC once ``budget`` bytes are written (that write partly),
    as on a full disk; closing the bag (the writer's own truncate and append) still has room."""
    left = [budget]
    real = writer._File.write

    def write(self: writer._File, data: bytes) -> int:
        if len(data) > left[0]:
            os.write(self.fd, bytes(data[:left[0]]))
            left[0] = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        left[0] -= len(data)
        return real(self, data)

    mp.setattr(writer._File, "write", write)


LAYOUTS = {"small-chunks": {"compression": "none", "chunk_size": 4096},
           "size-splits": {"compression": "none", "max_file_size": 8000},
           "time-splits": {"compression": "lz4", "max_file_duration": 1_000_000_000},
           "defaults": {}}


@settings(max_examples=60, deadline=None)
@given(layout=st.sampled_from(sorted(LAYOUTS)), fraction=st.floats(0.0, 0.999))
def test_a_write_error_closes_the_bag_with_what_it_holds(tmp_path_factory, layout, fraction):
    base = tmp_path_factory.mktemp("full")
    full = write_bag(base / "a", **LAYOUTS[layout])  # names of one length: the same bytes but for one letter
    size = sum(p.stat().st_size for p in full.glob("*.mcap"))
    with pytest.MonkeyPatch.context() as mp:
        fail_writes_after(mp, 600 + int(fraction * (size - 600)))  # 600 B: the header of the first file
        w = BagWriter(base / "b", reserve=4096, **LAYOUTS[layout])
        assert (base / "b" / RESERVE).stat().st_size == 4096
        with pytest.raises(BagWriteError) as caught:
            fill(w, 300)
            w.close()
    err = caught.value
    assert err is w.error and err.closed and err.reason == "[Errno 28] No space left on device"
    with pytest.raises(BagWriteError):
        w.write(0, T0, joint_state(0))
    w.close()  # nothing to do
    bag = base / "b"
    meta = yaml.safe_load((bag / METADATA).read_text())["rosbag2_bagfile_information"]
    assert sorted(p.name for p in bag.iterdir()) == sorted([METADATA, *meta["relative_file_paths"]])
    report = verify(bag)
    assert report.ok, report.problems
    assert f"bag closed with {meta['message_count']} messages" in str(err)
    with Bag(full) as b:
        want = list(b.messages())
    with Bag(bag) as b:
        got = list(b.messages())
    assert got == want[:len(got)] and len(got) == meta["message_count"] == sum(w.counts)
    decoded = 0
    for file in meta["relative_file_paths"]:
        with open(bag / file, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            decoded += sum(1 for _ in reader.iter_decoded_messages())
    assert decoded == len(got)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_end_file_finishes_a_file_as_mcaps_writer_does(tmp_path, layout):
    path = write_bag(tmp_path / "b", **LAYOUTS[layout]) / "b_0.mcap"
    data = path.read_bytes()
    data_end = scan_file(path).data_end
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:data_end] + b"a partial record")
    assert end_file(cut, data_end)[1] and cut.read_bytes() == data


def test_without_room_for_the_summary_the_file_ends_with_a_footer(tmp_path, monkeypatch):
    appended: list[int] = []
    real = writer._append

    def append(path: Path, data: bytes) -> None:
        appended.append(len(data))
        if len(appended) == 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(path, data)

    monkeypatch.setattr(writer, "_append", append)
    w = BagWriter(tmp_path / "b")
    fail_writes_after(monkeypatch, 9000)
    with pytest.raises(BagWriteError, match="its last file without index .*bag recover"):
        fill(w, 300)
    monkeypatch.undo()
    assert appended[0] > appended[1] == 1 + 8 + 4 + 1 + 8 + 20 + 8  # DataEnd, Footer, magic
    assert verify(tmp_path / "b").problems == ["b_0.mcap: no summary (unindexed; `spanmorph bag recover` "
                                               "writes an indexed copy)"]
    with Bag(tmp_path / "b") as b:  # rosbags scans it
        assert sum(1 for _ in b.messages()) == sum(w.counts) > 0
    assert recover(tmp_path / "b").message_count == sum(w.counts)


def test_the_writer_refuses_where_it_cannot_create_a_bag(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagOutputError, match="cannot create the bag folder: Not a directory"):
        BagWriter(tmp_path / "file" / "b")
    with pytest.raises(BagOutputError, match="cannot create the bag: "):
        BagWriter(tmp_path / "huge", reserve=1 << 62)  # no room for the reserve
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    with BagWriter(tmp_path / "b", reserve=4096) as w:
        assert (tmp_path / "b" / RESERVE).is_file()
    assert not (tmp_path / "b" / RESERVE).exists() and w.error is None
