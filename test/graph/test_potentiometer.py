"""potentiometer_publisher in the graph: counts -> rad, wrist = elbow, one output per input, health.

The node runs in this process with a tester node on one SingleThreadedExecutor, except for the rate
test, which runs it as a real process, as bringup does. Discovery is awaited by matched counts.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence

import pytest
from harness import Probe, Status, stop
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import RawSample

from spanmorph_ros.nodes.potentiometer_publisher import STATUS, PotentiometerPublisher
from spanmorph_ros.ros.convert import ns_stamp, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN

NAME = "potentiometer_publisher"
RAD_PER_COUNT = math.pi / 1023


class PotProbe(Probe):
    """A tester node that publishes /rig/raw and records /joints/state and our diagnostics."""

    def __init__(self, node: Node | None) -> None:
        super().__init__("pot_tester", *([] if node is None else [node]))
        self.raw_pub = self.publisher(RawSample, "/rig/raw", 200)
        self.states: list[JointState] = []
        self.seq = 0
        self.subscribe(JointState, "/joints/state", self.states.append, 200)
        # in-process: wait for both ends of every connection; with a start of the node
        self.wait_matched(subscriptions=[s for n in (self.node, *self.nodes) for s in n.subscriptions],
                          timeout=60.0, what="potentiometer_publisher")

    @property
    def diags(self) -> list[Status]:
        """Our node's statuses, oldest first."""
        return self.reported(f"{NAME}: {STATUS}")

    def feed_until(self, done: Callable[[], bool], timeout: float = 20.0, feed: Sequence[int] = (),
                   joints: Sequence[str] = ("shoulder", "elbow")) -> None:
        """Spin until ``done()``; meanwhile publish raw counts ``feed`` of ``joints`` at 100 Hz."""
        self.spin_until(done, timeout, lambda: self.publish(feed, joints=joints), what="potentiometer state")

    def publish(self, counts: Sequence[int], stamp_ns_: int | None = None,
                joints: Sequence[str] = ("shoulder", "elbow")) -> int:
        """Publish one raw sample; return its stamp [ns]."""
        ns = self.node.get_clock().now().nanoseconds if stamp_ns_ is None else stamp_ns_
        msg = RawSample(joints=list(joints), pot_counts=list(counts), seq=self.seq)
        msg.header.stamp = ns_stamp(ns)
        self.seq += 1
        self.raw_pub.publish(msg)
        return ns

    def level(self) -> int | None:
        return self.diags[-1].level if self.diags else None


def make_probe(**params: object) -> tuple[PotProbe, PotentiometerPublisher]:
    node = PotentiometerPublisher(parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    return PotProbe(node), node


@pytest.fixture()
def unfiltered(ros):
    probe, node = make_probe(**{"filter.velocity_tau": 0.0})
    yield probe
    probe.close()
    node.destroy_node()


def test_counts_become_radians_with_the_wrist_equal_to_the_elbow(unfiltered):
    probe = unfiltered
    t0 = probe.publish([256, 512])
    probe.spin_until(lambda: len(probe.states) == 1)
    s = probe.states[0]
    assert s.name == ["shoulder", "elbow", "wrist"]
    assert list(s.position) == pytest.approx([256 * RAD_PER_COUNT, 512 * RAD_PER_COUNT, 512 * RAD_PER_COUNT],
                                             rel=1e-15)
    assert list(s.velocity) == [0.0, 0.0, 0.0]
    assert stamp_ns(s.header.stamp) == t0
    probe.publish([246, 532], t0 + 10_000_000)  # 10 ms later
    probe.spin_until(lambda: len(probe.states) == 2)
    s = probe.states[1]
    assert list(s.position) == pytest.approx([246 * RAD_PER_COUNT, 532 * RAD_PER_COUNT, 532 * RAD_PER_COUNT])
    assert list(s.velocity) == pytest.approx([-1000 * RAD_PER_COUNT, 2000 * RAD_PER_COUNT,
                                              2000 * RAD_PER_COUNT])  # 10 and 20 counts in 10 ms
    assert s.position[2] == s.position[1] and s.velocity[2] == s.velocity[1]


def test_calibration_parameters_apply(ros):
    probe, node = make_probe(**{"calibration.shoulder.offset_counts": 1000.0, "calibration.shoulder.sign": -1,
                            "calibration.shoulder.counts_per_rad": 300.0,
                            "calibration.elbow.counts_per_rad": 300.0,
                            "calibration.elbow.offset_counts": 12.0})
    try:
        probe.publish([700, 312])
        probe.spin_until(lambda: len(probe.states) == 1)
        assert list(probe.states[0].position) == pytest.approx([1.0, 1.0, 1.0])
        assert not node.set_parameters([Parameter("calibration.elbow.sign", value=0)])[0].successful
        assert node.set_parameters([Parameter("calibration.elbow.offset_counts", value=312.0)])[0].successful
        probe.publish([700, 312])
        probe.spin_until(lambda: len(probe.states) == 2)
        assert list(probe.states[1].position) == pytest.approx([1.0, 0.0, 0.0])
    finally:
        probe.close()
        node.destroy_node()


def test_reading_outside_the_adc_range_is_nan_and_warns(unfiltered):
    probe = unfiltered
    probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
    probe.publish([1024, 200])
    probe.spin_until(lambda: probe.level() == WARN and math.isnan(probe.states[-1].position[0]))
    assert probe.states[-1].position[1] == pytest.approx(200 * RAD_PER_COUNT)
    last = probe.diags[-1]
    assert "shoulder: ADC reading 1024 outside 0..1023" in last.message
    assert last.values["invalid_readings"] == "1"


def test_rail_reading_warns(ros):
    probe, node = make_probe(**{"calibration.rail_margin_counts": 5})
    try:
        probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
        probe.feed_until(lambda: probe.level() == WARN, feed=[100, 1020])
        assert "elbow: reading 1020 at an ADC rail" in probe.diags[-1].message
        assert probe.states[-1].position[1] == pytest.approx(1020 * RAD_PER_COUNT)  # still published
    finally:
        probe.close()
        node.destroy_node()


def test_an_angle_beyond_the_end_stops_warns_and_is_still_published(ros):
    # elbow stops 30-40 deg, margin 2 deg: 200 counts is 35.2 deg, 240 counts 42.2 deg (2.2 deg beyond)
    probe, node = make_probe(**{"end_stops.elbow": [math.radians(30.0), math.radians(40.0)],
                                "end_stops.margin": math.radians(2.0)})
    try:
        probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
        probe.feed_until(lambda: probe.level() == WARN, feed=[100, 240])
        message = probe.diags[-1].message
        assert message.startswith("elbow: 42.2 deg is 0.2 deg beyond the end stops")
        assert "calibrate pots" in message
        assert probe.diags[-1].values["beyond_stops"] != "0"
        assert probe.states[-1].position[1] == pytest.approx(240 * RAD_PER_COUNT)  # still published
    finally:
        probe.close()
        node.destroy_node()


def test_samples_stopping_raise_error_and_resuming_clears_it(ros):
    probe, node = make_probe(**{"raw_rate_window": 0.2})
    try:
        probe.spin_until(lambda: probe.level() == WARN)
        assert probe.diags[-1].message == "waiting for /rig/raw"
        probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
        probe.spin_until(lambda: probe.level() == ERROR)
        message = probe.diags[-1].message
        assert "no /rig/raw sample for" in message and "timeout 0.1 s" in message
        probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
        assert probe.diags[-1].message.endswith(" Hz")
    finally:
        probe.close()
        node.destroy_node()


MALFORMED_RAW = {"2 joints, 1 count": (("shoulder", "elbow"), [100]),
                 "1 joint, 2 counts": (("shoulder",), [100, 200]), "no joints, 2 counts": ((), [100, 200])}


@pytest.mark.parametrize("case", MALFORMED_RAW.keys())
def test_a_malformed_sample_is_refused_whole_and_a_stream_of_them_is_no_sample(unfiltered, case):
    probe = unfiltered
    joints, counts = MALFORMED_RAW[case]
    probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])
    n = len(probe.states)
    probe.feed_until(lambda: probe.level() == ERROR, feed=counts, joints=joints)  # only malformed ones now
    message = probe.diags[-1].message
    assert message.startswith("no /rig/raw sample for")
    assert message.endswith(f"; malformed sample: {len(joints)} joints, {len(counts)} counts; refused")
    assert len(probe.states) <= n + 1  # nothing published for them (one good sample may have been in flight)
    probe.feed_until(lambda: probe.level() == OK, feed=[100, 200])


def test_unknown_joint_warns_and_is_skipped(unfiltered):
    probe = unfiltered
    # fed until it reports: after one sample, a status checked more than raw_timeout later (a loaded
    # machine holding up this process, which runs the node too) is the ERROR "no sample", not the WARN
    warned = lambda: probe.states and probe.level() == WARN and "waiting" not in probe.diags[-1].message
    probe.feed_until(warned, feed=[100, 200, 300], joints=("shoulder", "elbow", "tail"))
    assert probe.states[-1].name == ["shoulder", "elbow", "wrist"]
    assert probe.diags[-1].message == "joint 'tail' has no calibration; skipped"


def test_process_publishes_one_state_per_raw_sample_at_100_hz(ros):
    """A real process: 300 raw samples on a 100 Hz schedule give 300 states, in order, stamped as the
    samples, with their positions; the node's rate diagnostic shows the rate it was fed.

    Two things keep this independent of the machine's load. The node's /rig/raw queue holds 10
    samples (a control-loop subscriber keeps a shallow queue: a node held up longer than that drops
    the oldest, by design), so at most 8 samples are ever unanswered: on a quiet machine that never
    slows the schedule, on a loaded one it keeps the queue from overflowing. And the rate is judged
    against what was sent: each status stamped while the feed ran, with a rate window (1 s) inside
    the feed, shows more than half the rate of the samples sent in that window (more than 50 Hz of
    100 Hz on a quiet machine).
    """
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.nodes.potentiometer_publisher",
                             "--ros-args", "-r", f"__node:={NAME}"], start_new_session=True)
    probe = None
    try:
        probe = PotProbe(None)
        probe.feed_until(lambda: probe.states, timeout=60.0, feed=[0, 0])  # until the node hears us
        probe.spin_until(lambda: any(d.level == OK for d in probe.diags), timeout=20.0)  # then stale: no feed
        sent: list[int] = []

        def counted() -> list[JointState]:  # the states of the samples below, not of the warm-up
            return [s for s in probe.states if sent and stamp_ns(s.header.stamp) >= sent[0]]

        t_next = time.monotonic()
        deadline = t_next + 60.0  # a wait: 3 s on a quiet machine
        for k in range(300):
            while time.monotonic() < t_next or len(counted()) < k - 8:
                assert time.monotonic() < deadline, f"{len(counted())} states for {k} samples"
                probe.executor.spin_once(timeout_sec=max(0.0, min(0.005, t_next - time.monotonic())))
            sent.append(probe.publish([300 + k, 600 - k]))
            t_next += 0.01
        probe.spin_until(lambda: len(counted()) >= len(sent), timeout=20.0)
        assert [stamp_ns(s.header.stamp) for s in counted()] == sent
        assert [s.position[0] for s in counted()] == pytest.approx([(300 + k) * RAD_PER_COUNT
                                                                    for k in range(300)])
        window = 1.0  # [s] the node's rate_window (default)
        probe.spin_until(lambda: probe.diags and probe.diags[-1].stamp > sent[-1], timeout=20.0)
        judged = [(d.stamp, float(d.values["rate_hz"])) for d in probe.diags
                  if sent[0] + (window + 0.05) * 1e9 <= d.stamp <= sent[-1]]
        assert judged, "no status while the feed ran"
        for at, rate in judged:
            fed = sum(at - window * 1e9 <= t <= at for t in sent) / window  # [Hz] sent in its window
            assert rate > 0.5 * fed, (rate, fed)
        assert stop(proc, signal.SIGINT, grace=20.0) == 0
    finally:
        stop(proc, signal.SIGKILL)
        if probe is not None:
            probe.close()
