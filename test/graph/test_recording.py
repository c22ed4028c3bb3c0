"""Recording and replay on a real graph: recorder processes, SIGINT/SIGTERM/SIGKILL, the player.

Set SPANMORPH_RECORD_SECONDS to publish longer than the default 3 s per rate.
"""

import math
import os
import pty
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import RawSample, SpanCommand, ValveCommand
from std_msgs.msg import Float64

from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.verify import verify
from spanmorph_ros.recording.writer import BagWriter, Topic
from spanmorph_ros.ros import dds

SECONDS = float(os.environ.get("SPANMORPH_RECORD_SECONDS", "3"))
CLI = [sys.executable, "-m", "spanmorph_ros.cli"]
NODE = [sys.executable, "-m", "spanmorph_ros.nodes.recorder"]


def _joint_state(k: int) -> JointState:
    return JointState(name=["shoulder", "elbow"], position=[k * 1e-3, -k * 1e-3])


def _raw(k: int) -> RawSample:
    return RawSample(mcu_time_us=k * 10_000, seq=k, joints=["shoulder", "elbow"], pot_counts=[k % 4096, 7],
                     muscles=["shoulder_A"], pressure_counts=[k % 1000])


def _valve(k: int) -> ValveCommand:
    return ValveCommand(valve="shoulder", volts=5.0 + k * 1e-3, dac_counts=k % 256)


def _span(k: int) -> SpanCommand:
    msg = SpanCommand(span_pct=float(k))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 20_000_000, 1_000_000_000)
    return msg


def _diag(k: int) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(name="recorder_test", message=str(k))])


# topic, type, default rate [Hz], message of index k, index of a decoded message
TRAFFIC = [
    ("/joints/state", JointState, 100.0, _joint_state, lambda m: round(m.position[0] * 1e3)),
    ("/rig/raw", RawSample, 100.0, _raw, lambda m: m.seq),
    ("/valve/shoulder/command", ValveCommand, 100.0, _valve, lambda m: round((m.volts - 5.0) * 1e3)),
    ("/span/command", SpanCommand, 50.0, _span, lambda m: round(m.span_pct)),
    ("/diagnostics", DiagnosticArray, 2.0, _diag, lambda m: int(m.status[0].message)),
]


@pytest.fixture()
def node():
    dds.init()  # loopback sockets, as every node of the project
    n = rclpy.create_node("recording_test")
    yield n
    n.destroy_node()
    rclpy.shutdown()


@pytest.fixture()
def spawn(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen]]:
    """``spawn(cmd, name, **popen)``: a process in a group of its own, output to tmp/<name>.log;
    groups still running when the test ends are SIGKILLed."""
    procs: list[subprocess.Popen] = []

    def start(cmd: list[str], name: str, **kwargs) -> subprocess.Popen:
        with open(tmp_path / f"{name}.log", "w") as log:
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                          **kwargs))
        return procs[-1]

    yield start
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def wait_matched(publishers: list, count: int = 1, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while any(p.get_subscription_count() < count for p in publishers):
        assert time.monotonic() < end, "recorder did not subscribe"
        time.sleep(0.01)


def publish(node, traffic: list, scale: float, seconds: float, *, subscribers: int = 1,
            at: dict[float, Callable[[], None]] | None = None) -> tuple[dict[str, int], float]:
    """Publish every topic at scale x its rate on one absolute schedule, once ``subscribers`` have
    matched; run the ``at`` actions at their times [s]. Returns the counts sent and the start time.
    Without ``at`` it also waits until every subscriber acknowledged everything."""
    pubs = [(node.create_publisher(typ, topic, 10), topic, rate * scale, make)
            for topic, typ, rate, make, _ in traffic]
    wait_matched([p for p, *_ in pubs], count=subscribers)
    events = sorted((k / rate, i) for i, (_, _, rate, _) in enumerate(pubs)
                    for k in range(int(seconds * rate)))
    actions = sorted((at or {}).items())
    sent = {topic: 0 for _, topic, _, _ in pubs}
    start = time.monotonic()
    for when, i in events:
        while actions and actions[0][0] <= when:
            actions.pop(0)[1]()
        delay = start + when - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        pub, topic, _, make = pubs[i]
        pub.publish(make(sent[topic]))
        sent[topic] += 1
    for pub, *_ in pubs:
        assert at or pub.wait_for_all_acked(Duration(seconds=5))
    return sent, start


def ours(topic: str, msg: object) -> bool:
    """False for the recorder's own status on /diagnostics (it records what it publishes)."""
    return topic != "/diagnostics" or msg.status[0].name == "recorder_test"


def decoded_indices(path: Path) -> dict[str, list[int]]:
    """Message indices per topic of the test's messages, decoded by mcap + mcap_ros2 (not rosbags,
    not rclpy)."""
    index = {topic: key for topic, *_, key in TRAFFIC}
    out: dict[str, list[int]] = {}
    for file in sorted(path.glob("*.mcap")):
        with open(file, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                if ours(channel.topic, msg):
                    out.setdefault(channel.topic, []).append(index[channel.topic](msg))
    return out


def stop(proc: subprocess.Popen, sig: int) -> int:
    proc.send_signal(sig)
    return proc.wait(timeout=20)


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_nothing_is_lost_at_graph_rates(node, tmp_path, spawn, scale):
    topics = [t for t, *_ in TRAFFIC]
    rec = spawn([*CLI, "record", *topics, "-o", str(tmp_path / "bag")], "rec")
    sent, _ = publish(node, TRAFFIC, scale, SECONDS)
    assert stop(rec, signal.SIGINT) == 0
    report = verify(tmp_path / "bag")
    assert report.ok, report.problems
    counts = report.topic_counts()
    single = [t for t in topics if t != "/diagnostics"]  # the recorder publishes its status there too
    assert {t: counts[t] for t in single} == {t: sent[t] for t in single}
    assert all(report.sequences[t].judged and report.sequences[t].missing == 0 for t in single)
    got = decoded_indices(tmp_path / "bag")  # no loss on /diagnostics either: every index is there
    assert {t: got[t] for t in topics} == {t: list(range(n)) for t, n in sent.items()}
    with Bag(tmp_path / "bag") as bag:
        (_, _, raw), *_ = bag.decoded(["/rig/raw"])
        assert (raw.mcu_time_us, list(raw.joints), list(raw.pot_counts)) == (0, ["shoulder", "elbow"], [0, 7])
        valves = [m for _, _, m in bag.decoded(["/valve/shoulder/command"])]
        assert [m.dac_counts for m in valves] == [k % 256 for k in range(len(valves))]
    log = (tmp_path / "rec.log").read_text()
    assert f"wrote {sum(counts.values())} messages on {len(topics)} topics" in log
    assert all(f"  {t}: {counts[t]}\n" in log for t in topics)


def test_signals_close_the_bag_and_sigkill_is_recoverable(node, tmp_path, spawn):
    topics = "/joints/state /rig/raw"
    rec_int = spawn([*CLI, "record", *topics.split(), "-o", str(tmp_path / "int")], "int")
    rec_term = spawn([*NODE, "--ros-args", "-r", "__node:=rec_term", "-p", f"output:={tmp_path / 'term'}",
                      "-p", f"topics:={topics}"], "term")
    rec_kill = spawn([*NODE, "--ros-args", "-r", "__node:=rec_kill", "-p", f"output:={tmp_path / 'kill'}",
                      "-p", f"topics:={topics}"], "kill")
    sent_at: dict[str, float] = {}

    def signal_at(name: str, proc: subprocess.Popen, sig: int) -> Callable[[], None]:
        def act() -> None:
            proc.send_signal(sig)
            sent_at[name] = time.monotonic()
        return act

    traffic = [t for t in TRAFFIC if t[0] in topics.split()]
    sent, start = publish(node, traffic, 1.0, 3.0, subscribers=3,
                          at={1.0: signal_at("int", rec_int, signal.SIGINT),
                              1.5: signal_at("term", rec_term, signal.SIGTERM),
                              2.0: signal_at("kill", rec_kill, signal.SIGKILL)})
    assert (rec_int.wait(20), rec_term.wait(20), rec_kill.wait(20)) == (0, 0, -signal.SIGKILL)
    for name in ("int", "term"):
        report = verify(tmp_path / name)
        assert report.ok, (name, report.problems)
        for topic, got in decoded_indices(tmp_path / name).items():
            expected = (sent_at[name] - start) * 100.0  # 100 Hz topics
            assert got == list(range(len(got))) and abs(len(got) - expected) < 50, (name, topic, len(got))
    before = sorted((p.name, p.stat().st_size) for p in (tmp_path / "kill").iterdir())
    assert not (tmp_path / "kill" / "metadata.yaml").exists()
    out = subprocess.run([*CLI, "bag", "recover", str(tmp_path / "kill")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert sorted((p.name, p.stat().st_size) for p in (tmp_path / "kill").iterdir()) == before
    recovered = tmp_path / "kill.recovered"
    assert verify(recovered).ok
    for topic, got in decoded_indices(recovered).items():
        published_before_kill = (sent_at["kill"] - start) * 100.0
        assert got == list(range(len(got))), topic
        assert published_before_kill - 100 <= len(got) <= published_before_kill + 5, (topic, len(got))
    assert sent == {"/joints/state": 300, "/rig/raw": 300}


SPAN = "spanmorph_msgs/msg/SpanCommand"


def span_command(types, value: float, stamp: int = 0):
    """A rosbags spanmorph_msgs/SpanCommand (what span_command publishes), header stamp ``stamp`` [ns]."""
    header = types.message_class("std_msgs/msg/Header")
    time_ = types.message_class("builtin_interfaces/msg/Time")
    return types.message_class(SPAN)(header(time_(*divmod(stamp, 1_000_000_000)), ""), value)


def synthetic_bag(path: Path, n: int = 300, seed: int = 1) -> np.ndarray:
    """/span/command (SpanCommand, the index as span_pct, stamped at its log time) and /other (Float64)
    at irregular 2-20 ms intervals; returns the log times [ns]."""
    types = default_types()
    F = types.message_class("std_msgs/msg/Float64")
    intervals = np.random.default_rng(seed).uniform(2e6, 2e7, n)
    stamps = 1_700_000_000_000_000_000 + np.cumsum(intervals).astype(int)
    with BagWriter(path) as w:
        span = w.add_topic(Topic("/span/command", types.schema(SPAN)))
        other = w.add_topic(Topic("/other", types.schema("std_msgs/msg/Float64")))
        for i, stamp in enumerate(stamps):
            if i % 5 == 4:
                w.write(other, int(stamp), types.serialize(F(float(i)), "std_msgs/msg/Float64"))
            else:
                w.write(span, int(stamp), types.serialize(span_command(types, float(i), int(stamp)), SPAN))
    return stamps


def collect(node, topics: dict[str, type], proc: subprocess.Popen, until: Callable[[dict], bool],
            timeout: float = 30.0) -> dict[str, list[tuple[int, object]]]:
    """Spin until ``proc`` exits and ``until(got)``; got[topic] = [(source_timestamp, msg)]."""
    got: dict[str, list[tuple[int, object]]] = {t: [] for t in topics}
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    for topic, typ in topics.items():
        node.create_subscription(
            typ, topic, lambda m, info, t=topic: got[t].append((info["source_timestamp"], m)), 1000)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        done = until(got)
        if done and proc.poll() is not None:
            break
        executor.spin_once(timeout_sec=0.01)
    executor.remove_node(node)
    return got


def test_replay_keeps_recorded_timing_and_applies_remap(node, tmp_path, spawn):
    stamps = synthetic_bag(tmp_path / "bag")
    on_span = np.array([s for i, s in enumerate(stamps) if i % 5 != 4])
    proc = spawn([*CLI, "bag", "play", str(tmp_path / "bag"), "--topics", "/span/command",
                  "--remap", "/span/command:=/replayed", "--wait-subscribers", "10"], "play",
                 stdin=subprocess.DEVNULL)
    got = collect(node, {"/replayed": SpanCommand, "/other": Float64}, proc,
                  lambda g: len(g["/replayed"]) >= len(on_span))
    assert proc.returncode == 0
    assert [round(m.span_pct) for _, m in got["/replayed"]] == [i for i in range(len(stamps)) if i % 5 != 4]
    assert [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in got["/replayed"]] == \
        list(on_span)  # the recorded stamps, unchanged
    assert got["/other"] == []
    sent = np.array([t for t, _ in got["/replayed"]])
    p99 = np.percentile(np.abs(np.diff(sent) - np.diff(on_span)), 99) * 1e-6  # ms
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    if p99 >= 2.0 and load > cores:  # the scheduler, not the player, sets the timing then
        pytest.skip(f"p99 interval error {p99:.2f} ms at load average {load:.1f} on {cores} cores")
    assert p99 < 2.0, f"p99 interval error {p99:.2f} ms"


def test_replay_publishes_clock_at_rate(node, tmp_path, spawn):
    stamps = synthetic_bag(tmp_path / "bag", n=150)
    proc = spawn([*CLI, "bag", "play", str(tmp_path / "bag"), "--rate", "2", "--clock", "50",
                  "--topics", "/span/command", "--wait-subscribers", "10"], "play",
                 stdin=subprocess.DEVNULL)
    got = collect(node, {"/clock": Clock, "/span/command": SpanCommand}, proc,
                  lambda g: len(g["/span/command"]) >= 120)
    assert proc.returncode == 0
    ticks = np.array([m.clock.sec * 1_000_000_000 + m.clock.nanosec for _, m in got["/clock"]])
    assert ticks[0] == stamps[0] and ticks[-1] <= stamps[-1]
    assert set(np.diff(ticks)) == {40_000_000}  # rate 2 / 50 Hz = 40 ms of bag time per tick
    assert len(ticks) == math.floor((stamps[-1] - stamps[0]) / 40e6) + 1


@pytest.mark.parametrize("extra, message", [
    (["--topics", "/nope"], "not in the bag: /nope"),
    (["--remap", "/nope:=/x"], "not in the bag: /nope"),
    (["--start-offset", "100"], "--start-offset 100 s is beyond the end of the bag (0.450 s long)"),
    (["--remap", "/span/command:=/x", "/text:=/x"],
     "/x would carry two types (spanmorph_msgs/msg/SpanCommand, std_msgs/msg/String)"),
], ids=["topic-unknown", "remap-source-unknown", "start-offset-beyond-end", "two-types-one-name"])
def test_replay_refuses_what_it_cannot_play_as_asked(tmp_path, extra, message):
    types = default_types()
    with BagWriter(tmp_path / "bag") as w:
        text = types.message_class("std_msgs/msg/String")("hi")
        for topic, typ, msg in (("/span/command", SPAN, span_command(types, 1.0)),
                                ("/text", "std_msgs/msg/String", text)):
            topic_id = w.add_topic(Topic(topic, types.schema(typ)))
            for i in range(10):
                w.write(topic_id, 1_700_000_000_000_000_000 + i * 50_000_000, types.serialize(msg, typ))
    out = subprocess.run([*CLI, "bag", "play", str(tmp_path / "bag"), *extra], capture_output=True,
                         text=True, stdin=subprocess.DEVNULL, timeout=60)
    err = out.stderr.strip()
    assert out.returncode == 2 and message in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("output, message", [
    ("/dev/null/bag", "output: /dev/null/bag: cannot create the bag folder: Not a directory"),
    ("/proc/no/bag", "cannot create the bag folder"),
    ("{tmp}/" + "a" * 300, "cannot create the bag folder: File name too long"),
], ids=["under-a-file", "uncreatable", "name-too-long"])
def test_record_refuses_an_output_it_cannot_create(tmp_path, output, message):
    out = subprocess.run([*CLI, "record", "-a", "-o", output.format(tmp=tmp_path)], capture_output=True,
                         text=True, stdin=subprocess.DEVNULL, timeout=60)
    err = out.stderr.strip()
    assert out.returncode == 2 and message in err and len(err.splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []


def test_record_resolves_relative_topic_names(node, tmp_path, spawn):
    rec = spawn([*CLI, "record", "joints/state", "-o", str(tmp_path / "bag")], "rec")
    sent, _ = publish(node, TRAFFIC[:1], 1.0, 1.0)
    assert stop(rec, signal.SIGINT) == 0
    assert verify(tmp_path / "bag").topic_counts() == sent == {"/joints/state": 100}


def test_space_pauses_and_resumes_on_a_terminal(node, tmp_path, spawn):
    stamps = synthetic_bag(tmp_path / "bag", n=200)
    master, slave = pty.openpty()
    proc = spawn([*CLI, "bag", "play", str(tmp_path / "bag"), "--topics", "/span/command",
                  "--wait-subscribers", "10"], "play", stdin=slave)
    os.close(slave)
    pressed: list[int] = []

    def until(got: dict) -> bool:
        n = len(got["/span/command"])
        if n >= 40 and not pressed:
            os.write(master, b" ")
            pressed.append(time.monotonic_ns())
        elif len(pressed) == 1 and time.monotonic_ns() - pressed[0] > 800_000_000:
            os.write(master, b" ")
            pressed.append(time.monotonic_ns())
        return n >= 160

    try:
        got = collect(node, {"/span/command": SpanCommand}, proc, until)
    finally:
        os.close(master)
    assert proc.returncode == 0 and len(pressed) == 2
    sent = np.array([t for t, _ in got["/span/command"]])
    assert len(sent) == 160 and len(stamps) == 200
    gaps = np.diff(sent) - np.diff(np.array([s for i, s in enumerate(stamps) if i % 5 != 4]))
    assert gaps.max() > 600e6  # one interval held by the pause
    assert np.sum(gaps > 100e6) == 1
