"""Recording and replay on a real graph: recorder processes, SIGINT/SIGTERM/SIGKILL, the player.

Set SPANMORPH_RECORD_SECONDS to publish longer than the default 3 s per rate.

The traffic is published with the graph's publisher depth (``PUBLISH_DEPTH``). What the tests
judge does not depend on the machine's load: what reached the recorder (acknowledged, or in the
bag) against what it wrote, the recorder's CPU time against the traffic's duration, and the
player's timing by its messages' source stamps.
"""

import math
import os
import pty
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from harness import stop, wait_matched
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
from spanmorph_ros.ros.topics import PUBLISH_DEPTH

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
def node(ros):
    n = rclpy.create_node("recording_test")
    yield n
    n.destroy_node()


def publish(node, traffic: list, scale: float, seconds: float, *, subscribers: int = 1,
            at: dict[float, Callable[[list, dict[str, int]], None]] | None = None, acked: bool = True,
            recorded: Callable[[], int] | None = None, window: int = 0,
            times: dict[str, list[int]] | None = None) -> tuple[dict[str, int], float]:
    """Publish every topic at scale x its rate on one absolute schedule, with the graph's publisher
    depth, once ``subscribers`` have matched; run the ``at`` actions at their times [s] (each is
    given the publishers and the counts sent so far). With ``recorded`` (the messages in the bag so
    far), at most ``window`` messages are ever sent and not yet in the bag: the schedule waits for
    the recorder, so no queue can overflow however the machine schedules it. ``times`` gets each
    message's publication time (``time.time_ns()``) per topic. Returns the counts sent and the start
    time. With ``acked`` it also waits until every subscriber acknowledged everything."""
    pubs = [(node.create_publisher(typ, topic, PUBLISH_DEPTH), topic, rate * scale, make)
            for topic, typ, rate, make, _ in traffic]
    wait_matched([p for p, *_ in pubs], count=subscribers, what="recorder subscriptions")
    events = sorted((k / rate, i) for i, (_, _, rate, _) in enumerate(pubs)
                    for k in range(int(seconds * rate)))
    actions = sorted((at or {}).items())
    sent = {topic: 0 for _, topic, _, _ in pubs}
    total = in_bag = 0
    start = time.monotonic()
    for when, i in events:
        while actions and actions[0][0] <= when:
            actions.pop(0)[1]([p for p, *_ in pubs], dict(sent))
        delay = start + when - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if recorded is not None and total - in_bag >= window:
            deadline = time.monotonic() + 60.0  # a wait for the recorder, not a bound
            while total - (in_bag := recorded()) >= window:
                assert time.monotonic() < deadline, f"{in_bag} of {total} messages in the bag"
                time.sleep(0.002)
        pub, topic, _, make = pubs[i]
        if times is not None:
            times.setdefault(topic, []).append(time.time_ns())
        pub.publish(make(sent[topic]))
        sent[topic] += 1
        total += 1
    for pub, *_ in pubs:
        assert not acked or pub.wait_for_all_acked(Duration(seconds=30))
    return sent, start


class McapTail:
    """The messages of an MCAP file being written, counted from the message index records that
    follow each chunk (complete records only; opcode 0x07: channel id u16, then the records' length
    u32, 16 bytes per message)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 8  # after the magic
        self.count = 0

    def messages(self) -> int:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return 0
        at = 0
        while len(data) - at >= 9:
            opcode, length = data[at], int.from_bytes(data[at + 1:at + 9], "little")
            if len(data) - at - 9 < length:
                break  # being written
            if opcode == 0x07:
                self.count += int.from_bytes(data[at + 11:at + 15], "little") // 16
            at += 9 + length
        self.offset += at
        return self.count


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


WINDOW = 500
"""Most messages sent and not yet in the bag: half the recorder's queue (``qos_depth`` 1000 per
topic) and of the publishers' history (``PUBLISH_DEPTH``), so neither can overflow."""


@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_nothing_is_lost_at_graph_rates(node, tmp_path, spawn, scale):
    """Every message of the graph's traffic at 1x and 10x its rates is recorded: counts, sequence
    numbers without a gap, every decoded index.

    On a loaded two-core machine the recorder can be given less CPU than the traffic needs, and a
    backlog beyond its queue (1000 messages per topic, 1 s of a 1 kHz topic) is lost by KEEP_LAST:
    measured beside two busy loops and other test runs, 105-540 of 3000 per 1 kHz topic, with the
    recorder's receive lag at 0.6-1.3 s. So the test keeps at most WINDOW messages unrecorded (the
    schedule waits for the bag, flushed every 0.05 s so that it shows the recorder's progress):
    whatever reaches the recorder must be in the bag. On a quiet machine the window never binds.
    How fast the recorder is, is a benchmark's figure (``bench/recorder.py``: zero loss up to 30 000
    msg/s), not this test's: its CPU time per message is not load-independent (measured here: 1.5 s
    for 3 s of the 10x traffic on a quiet machine, 3.2 s during a suite run).
    """
    topics = [t for t, *_ in TRAFFIC]
    rec = spawn([*CLI, "record", *topics, "-o", str(tmp_path / "bag"), "--flush-period", "0.05"], "rec")
    tail = McapTail(tmp_path / "bag" / "bag_0.mcap")
    sent, _ = publish(node, TRAFFIC, scale, SECONDS, recorded=tail.messages, window=WINDOW)
    deadline = time.monotonic() + 60.0  # a wait
    while tail.messages() < sum(sent.values()):
        assert time.monotonic() < deadline, f"{tail.count} of {sum(sent.values())} messages in the bag"
        time.sleep(0.01)
    assert stop(rec, signal.SIGINT, grace=20.0) == 0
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


def log_times(path: Path) -> dict[str, list[int]]:
    """Log times [ns since the epoch: the recorder's receive times] per topic of a bag folder."""
    out: dict[str, list[int]] = {}
    for file in sorted(path.glob("*.mcap")):
        with open(file, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages():
                out.setdefault(channel.topic, []).append(message.log_time)
    return out


def test_signals_close_the_bag_and_sigkill_is_recoverable(node, tmp_path, spawn):
    """SIGINT and SIGTERM close a valid bag: a gap-free prefix of the traffic up to the signal;
    SIGKILL leaves files that ``bag recover`` turns into a valid bag, without touching them, losing
    only what came shortly before the kill.

    Judged by stamps, not by the schedule (which a loaded machine delays): every message published
    more than 0.5 s before SIGINT / SIGTERM is in the bag, and the last one in it was received (its
    log time) less than 0.5 s after the signal (delivery at 100 Hz takes milliseconds; the runner
    looks at its stop flag every 50 ms); after SIGKILL, the first message not recovered was
    published at most 1.0 s before the kill (flush_period 0.5 s, and as much again for the flush
    timer on a loaded machine; docs/recording.md measured 0.19-0.46 s lost).
    """
    topics = "/joints/state /rig/raw"
    rec_int = spawn([*CLI, "record", *topics.split(), "-o", str(tmp_path / "int")], "int")
    rec_term = spawn([*NODE, "--ros-args", "-r", "__node:=rec_term", "-p", f"output:={tmp_path / 'term'}",
                      "-p", f"topics:={topics}"], "term")
    rec_kill = spawn([*NODE, "--ros-args", "-r", "__node:=rec_kill", "-p", f"output:={tmp_path / 'kill'}",
                      "-p", f"topics:={topics}"], "kill")
    signalled: dict[str, int] = {}  # time.time_ns() when the signal went

    def signal_at(name: str, proc: subprocess.Popen, sig: int) -> Callable[[list, dict[str, int]], None]:
        def act(pubs: list, sent: dict[str, int]) -> None:
            proc.send_signal(sig)
            signalled[name] = time.time_ns()
        return act

    traffic = [t for t in TRAFFIC if t[0] in topics.split()]
    published: dict[str, list[int]] = {}
    sent, _ = publish(node, traffic, 1.0, 3.0, subscribers=3, acked=False, times=published,
                      at={1.0: signal_at("int", rec_int, signal.SIGINT),
                          1.5: signal_at("term", rec_term, signal.SIGTERM),
                          2.0: signal_at("kill", rec_kill, signal.SIGKILL)})
    assert (rec_int.wait(20), rec_term.wait(20), rec_kill.wait(20)) == (0, 0, -signal.SIGKILL)
    for name in ("int", "term"):
        report = verify(tmp_path / name)
        assert report.ok, (name, report.problems)
        for topic, got in decoded_indices(tmp_path / name).items():
            before = sum(t < signalled[name] - 500_000_000 for t in published[topic])
            assert got == list(range(len(got))) and len(got) >= before, (name, topic, len(got), before)
        last = max(max(times) for times in log_times(tmp_path / name).values())
        assert (last - signalled[name]) * 1e-9 < 0.5, (name, (last - signalled[name]) * 1e-9)
    before = sorted((p.name, p.stat().st_size) for p in (tmp_path / "kill").iterdir())
    assert not (tmp_path / "kill" / "metadata.yaml").exists()
    out = subprocess.run([*CLI, "bag", "recover", str(tmp_path / "kill")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert sorted((p.name, p.stat().st_size) for p in (tmp_path / "kill").iterdir()) == before
    recovered = tmp_path / "kill.recovered"
    assert verify(recovered).ok
    got = decoded_indices(recovered)
    assert set(got) == set(topics.split())
    for topic, indices in got.items():
        killed = sum(t < signalled["kill"] for t in published[topic])  # published before the kill
        assert indices == list(range(len(indices))) and len(indices) <= killed, (topic, len(indices), killed)
        if len(indices) < killed:
            lost = (signalled["kill"] - published[topic][len(indices)]) * 1e-9  # the first one lost
            assert lost <= 1.0, (topic, lost)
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
    """The player publishes the recorded messages (stamps unchanged) under the remapped name, on the
    recorded timing: each message at its own log time's offset, so timing errors never add up.

    Judged by the messages' source stamps (when the player published them), by a measure the
    machine's load does not move: the earliest lateness among the last quarter of the messages
    equals that among the first quarter within 2 ms. The player's deadlines come from the log
    times, so a late wake-up delays that message only; a player sleeping from one message to the
    next would add up its overshoots (tens of ms over 240 messages on a quiet machine). The
    interval error itself (p99 0.4-0.9 ms quiet, docs/recording.md) is the scheduler's and is not
    judged here.
    """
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
    late = (sent - sent[0]) - (on_span - on_span[0])  # [ns] each message's lateness, from the first's
    quarter = len(late) // 4
    drift = (late[-quarter:].min() - late[:quarter].min()) * 1e-6  # [ms]
    p99 = np.percentile(np.abs(np.diff(sent) - np.diff(on_span)), 99) * 1e-6  # [ms] for the message
    assert abs(drift) < 2.0, f"the replay drifted {drift:.2f} ms over {len(sent)} messages (p99 interval " \
                             f"error {p99:.2f} ms)"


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
    assert stop(rec, signal.SIGINT, grace=20.0) == 0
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
