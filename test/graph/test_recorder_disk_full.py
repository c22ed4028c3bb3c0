"""A full disk: the recorder closes a valid bag, reports ERROR on /diagnostics and keeps running
(on_write_error keep_running, also under `spanmorph bringup --record`) or exits 1 (exit).

Each test records onto a 256 KiB tmpfs of its own (mounting needs root or CAP_SYS_ADMIN; the
tests are skipped with the reason otherwise), unmounted in the fixture's finalizer.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from harness import Probe, Status
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.recording.verify import verify
from spanmorph_ros.recording.writer import METADATA, RESERVE
from spanmorph_ros.ros.diagnostics import ERROR

CLI = [sys.executable, "-m", "spanmorph_ros.cli"]
NODE = [sys.executable, "-m", "spanmorph_ros.nodes.recorder"]
SMALL = ["--compression", "none", "--chunk-size", "4096", "--flush-period", "0.05",
         "--write-reserve", "32768"]
"""Uncompressed 4 KiB chunks flushed every 50 ms, 32 KiB reserve: the 256 KiB disk fills in a second."""
STATUS = "recorder: bag"
PAYLOAD = 2000  # bytes of random hex per message


@pytest.fixture()
def disk(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs, unmounted (lazily if still busy) when the test ends."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for the full-disk test: {done.stderr.strip() or done.returncode}")
    try:
        yield mnt
    finally:
        if subprocess.run(["umount", str(mnt)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(mnt)], check=True)


class FillProbe(Probe):
    """The test's node: fills /fill, and collects the recorder's statuses and /joints/state."""

    def __init__(self) -> None:
        super().__init__("disk_full_test", spin_timeout=0.002)
        self.pub = self.publisher(String, "/fill")
        self.states = self.record(JointState, "/joints/state")  # (monotonic receive time, message)
        self.sent = 0

    def errors(self) -> list[Status]:
        return self.reported(STATUS, level=ERROR)

    def _fill(self) -> None:
        if self.pub.get_subscription_count():
            self.pub.publish(String(data=f"{self.sent:08d}" + os.urandom(PAYLOAD // 2).hex()))
            self.sent += 1

    def run(self, until, timeout: float, fill: bool = True) -> None:
        """Spin (publishing ~500 /fill messages per second if ``fill``) until ``until()``."""
        self.spin_until(until, timeout, self._fill if fill else None, period=0.0)


@pytest.fixture()
def probe(ros) -> Iterator[FillProbe]:
    r = FillProbe()
    yield r
    r.close()


def assert_closed(bag: Path, topic: str = "/fill") -> int:
    """The bag has metadata.yaml, verifies, and its readers read every message metadata.yaml counts."""
    assert not (bag / RESERVE).exists()
    meta = yaml.safe_load((bag / METADATA).read_text())["rosbag2_bagfile_information"]
    report = verify(bag)
    assert report.ok, report.problems
    with Bag(bag) as b:
        read = sum(1 for _ in b.messages())
    listed = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert meta["message_count"] == read == sum(listed.values()) == sum(report.topic_counts().values()) > 0
    decoded = 0
    for file in sorted(bag.glob("*.mcap")):
        with open(file, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages():
                if channel.topic == topic:
                    assert int(msg.data[:8]) == decoded  # every message up to the error, in order
                decoded += 1
    assert decoded == read
    return read


def one_error_line(log: str) -> str:
    assert "Traceback" not in log, log
    (line,) = [ln for ln in log.splitlines() if "write error" in ln and "[ERROR]" in ln]
    return line


def test_a_full_disk_closes_the_bag_and_the_recorder_keeps_running(disk, spawn, probe, tmp_path):
    bag = disk / "bag"
    rec = spawn([*CLI, "record", "/fill", "-o", str(bag), *SMALL], "rec", stdin=subprocess.DEVNULL)
    probe.run(lambda: probe.errors(), timeout=60)
    message = probe.errors()[0].message
    assert str(bag) in message and "No space left on device" in message, message
    first = len(probe.errors())
    probe.run(lambda: len(probe.errors()) > first + 1, timeout=10, fill=False)  # still publishing its ERROR
    assert rec.poll() is None, "the recorder exited"
    recorded = assert_closed(bag)
    assert f"bag closed with {recorded} messages" in message
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=20) == 1  # the recording is incomplete
    line = one_error_line((tmp_path / "rec.log").read_text())
    assert "the node keeps running (on_write_error: keep_running)" in line and str(bag) in line


def test_on_write_error_exit_exits_1_with_a_valid_bag(disk, spawn, probe, tmp_path):
    bag = disk / "bag"
    params = [f"output:={bag}", "topics:=/fill", "compression:=none", "chunk_size:=4096",
              "flush_period:=0.05", "write_reserve:=32768", "on_write_error:=exit"]
    rec = spawn([*NODE, "--ros-args", *[a for p in params for a in ("-p", p)]], "rec",
                stdin=subprocess.DEVNULL)
    probe.run(lambda: rec.poll() is not None, timeout=60)
    assert rec.returncode == 1
    assert_closed(bag)
    assert "exiting (on_write_error: exit)" in one_error_line((tmp_path / "rec.log").read_text())


def test_bringup_record_keeps_the_rig_running_on_a_full_disk(disk, spawn, probe, tmp_path):
    bag = disk / "bag"
    # 18 topics: the summary repeats every schema, so the reserve is larger than with one topic
    small = [f"recorder:{k}:={v}" for k, v in (("compression", "none"), ("chunk_size", 4096),
                                               ("flush_period", 0.05), ("write_reserve", 131072))]
    bringup = spawn([*CLI, "bringup", "--sim", "--record", "--bag", str(bag), "--duration", "40",
                     *[a for s in small for a in ("--set", s)]], "bringup", stdin=subprocess.DEVNULL)
    probe.run(lambda: probe.errors() or bringup.poll() is not None, timeout=60, fill=False)
    assert bringup.poll() is None, (tmp_path / "bringup.log").read_text()
    failed_at = probe.errors()[0].rx
    # on a loaded machine the disk can fill before the last node is up: bringup still brings it up
    up = lambda: "all nodes up" in (tmp_path / "bringup.log").read_text()
    probe.run(lambda: time.monotonic() > failed_at + 3.0 and up(), timeout=60, fill=False)
    after = [t for t, _ in probe.states if t > failed_at + 1.0]
    assert len(after) > 100, f"/joints/state: {len(after)} messages in the 2 s after the recorder failed"
    assert bringup.poll() is None
    bringup.send_signal(signal.SIGINT)
    assert bringup.wait(timeout=30) == 0
    log = (tmp_path / "bringup.log").read_text()
    assert "all nodes up" in log and "exited" not in log, log
    assert "keeps running" in one_error_line(log)
    assert "/recorder stopped with code 1" in log
    assert_closed(bag, topic="")


def test_no_room_for_the_reserve_refuses_the_output(disk, tmp_path):
    out = subprocess.run([*CLI, "record", "-a", "-o", str(disk / "bag")], capture_output=True, text=True,
                         stdin=subprocess.DEVNULL, timeout=60)  # the default reserve, 8 MiB
    err = out.stderr.strip()
    assert out.returncode == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"{disk / 'bag'}: cannot create the bag: No space left on device" in err
    assert list(disk.iterdir()) == []
