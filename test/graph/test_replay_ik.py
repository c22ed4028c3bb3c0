"""Replaying /joints/state from a sim run into a fresh inverse_kinematics node reproduces the
recorded measured tip pose (/wing/measured), message for message (matched by header stamp).

The sim run is the rig graph in lockstep (build_graph's lockstep parameters, the sine span profile,
``sim.end_time`` 3 s), so what is recorded is known exactly: one joint state and one tip pose per
plant step, stamped 10 ms ... 3 s of sim time, whatever the machine's load. The plant holds at its
first step until both PIDs have answered it; the PIDs start once the recorder is subscribed to both
topics, so the bag holds every step from the first. The replay (`spanmorph bag play`, not in
lockstep) runs once that graph is stopped, at half the sim's pace from the last start-up repeat of
the first step, on /replay/... names (player remap, IK remaps) in the test's own ROS domain.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

import rclpy
from harness import spin_until
from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import WingTarget

from spanmorph_ros.config_files import default_config
from spanmorph_ros.graph import NodeSpec, Supervisor, build_graph
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros import dds

DURATION_NS = 3_000_000_000  # sim time of the run
STEP_NS = 10_000_000  # the valve driver's sample period (rig YAML sample_rate 100 Hz)
TOPICS = ("/joints/state", "/wing/measured")
REPLAYED_STATE, REPLAYED_POSE = "/replay/joints/state", "/replay/wing/measured"
"""The replay's names of TOPICS."""
REPLAY_PACE = 0.5
"""Sim seconds per wall second of the replay (50 joint states per second)."""
END_GRACE = 1.0  # [s] of wall time for the recorder to receive the last step's messages
LOCKSTEP = re.compile(r"lockstep: (\d+) steps to sim time ([\d.]+) s, (\d+) stale")


def _pose(msg: WingTarget) -> tuple[float, float, float, float]:
    return (msg.span_pct, msg.x3, msg.y3, msg.theta3)


def _stamp(msg: WingTarget | JointState) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _record(tmp_path) -> None:
    """The lockstep sim run, recording TOPICS into tmp_path/sim; every node stopped on return."""
    graph = build_graph({"backend": "sim", "lockstep": True,
                         "set": ["span_command:profile.kind:=sine",
                                 f"valve_driver:sim.end_time:={DURATION_NS * 1e-9!r}"]})
    pids = [s for s in graph.nodes if s.module == "joint_pid"]
    sup = Supervisor(log_dir=tmp_path / "logs")
    dds.init()
    node = Node("replay_probe")
    heard: set[int] = set()
    node.create_subscription(WingTarget, TOPICS[1], lambda m: heard.add(_stamp(m)), 1000)

    def recorded_topics() -> set[str]:
        return {t for t in TOPICS
                if any(i.node_name == "recorder" for i in node.get_subscriptions_info_by_topic(t))}

    try:
        for spec in graph.nodes:
            if spec not in pids:
                sup.start(spec, graph.params_files)
        recorder = {"output": str(tmp_path / "sim"), "topics": " ".join(TOPICS), "use_sim_time": "true"}
        sup.start(NodeSpec("recorder", "recorder", recorder), graph.params_files)
        spin_until(lambda: rclpy.spin_once(node, timeout_sec=0.05),
                   lambda: recorded_topics() == set(TOPICS) or bool(sup.dead()), timeout=30.0)
        assert not sup.dead()
        assert not heard - {STEP_NS}, "the plant stepped before the PIDs were up"
        for spec in pids:
            sup.start(spec, graph.params_files)
        spin_until(lambda: rclpy.spin_once(node, timeout_sec=0.05),
                   lambda: DURATION_NS in heard or bool(sup.dead()), timeout=60.0)
        end = time.monotonic() + END_GRACE
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert not sup.dead()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        codes = sup.stop_all(5.0)
    assert codes["recorder"] == 0, codes
    driver = LOCKSTEP.search((tmp_path / "logs" / "valve_driver.log").read_text())
    assert driver is not None, "no lockstep line from the valve driver"
    assert driver.groups() == (str(DURATION_NS // STEP_NS), f"{DURATION_NS * 1e-9:.3f}", "0"), driver[0]


def test_replayed_joint_states_reproduce_the_recorded_tip_pose(tmp_path):
    _record(tmp_path)
    bag = tmp_path / "sim"
    with Bag(bag) as b:
        recorded = {_stamp(m): _pose(m) for _topic, _t, m in b.decoded([TOPICS[1]])}
        logged = [(_stamp(m), t) for _topic, t, m in b.decoded([TOPICS[0]])]  # (stamp, log time) [ns]
        bag_start = b.start
    states = {stamp for stamp, _t in logged}
    steps = list(range(STEP_NS, DURATION_NS + 1, STEP_NS))  # one per plant step, 300
    assert sorted(states) == steps
    assert sorted(recorded) == steps
    # Replayed from the last repeat of the first step (the start-up handshake repeats it), at half the
    # sim's pace: the bag was recorded as fast as the lockstep graph ran, in bursts.
    first = max(t for stamp, t in logged if stamp == STEP_NS)
    last = max(t for stamp, t in logged if stamp == DURATION_NS)
    offset = f"{(first - bag_start) // 1000 * 1e-6:.6f}"  # [s], rounded down: the first message is played
    rate = f"{(last - first) / (DURATION_NS - STEP_NS) * REPLAY_PACE:.6g}"

    # A fresh IK node, fed only by the player: on names of their own (the recording graph is stopped,
    # and the test stays in its ROS domain).
    ik = NodeSpec("inverse_kinematics", "inverse_kinematics")
    replay = Supervisor(log_dir=tmp_path / "replay_logs")
    dds.init()
    node = Node("replay_listener")
    replayed: dict[int, tuple[float, float, float, float]] = {}
    sub = node.create_subscription(WingTarget, REPLAYED_POSE,
                                   lambda m: replayed.__setitem__(_stamp(m), _pose(m)), 1000)
    player = None
    try:
        replay.start(ik, default_config(), argv=[*replay.command(ik, default_config()),
                                                 "-r", f"{TOPICS[0]}:={REPLAYED_STATE}",
                                                 "-r", f"{TOPICS[1]}:={REPLAYED_POSE}"])
        end = time.monotonic() + 15.0  # the IK's output must reach us before the first replayed input
        while sub.get_publisher_count() < 1 and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert sub.get_publisher_count() >= 1
        # Discovery is not symmetric: the IK's writer may match this reader a little after this reader
        # sees it, and what it publishes before that is lost. Give both sides time to match.
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        player = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "bag", "play", str(bag),
                                   "--topics", TOPICS[0], "--remap", f"{TOPICS[0]}:={REPLAYED_STATE}",
                                   "--start-offset", offset, "--rate", rate, "--wait-subscribers", "15"],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        end = time.monotonic() + 30.0 + DURATION_NS * 1e-9 / REPLAY_PACE
        while player.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert player.wait(timeout=5.0) == 0
        drain = time.monotonic() + 1.0  # the last FK results are still on their way
        while time.monotonic() < drain and len(replayed) < len(recorded):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if player is not None and player.poll() is None:
            player.kill()
            player.wait()
        node.destroy_node()
        rclpy.shutdown()
        replay.stop_all(5.0)
    common = recorded.keys() & replayed.keys()
    missing = sorted(k // STEP_NS for k in recorded.keys() - replayed.keys())
    assert len(common) >= 0.99 * len(recorded), f"steps without a replayed pose: {missing}"
    worst = max(max(abs(a - b) for a, b in zip(recorded[k], replayed[k], strict=True)) for k in common)
    assert worst <= 1e-9
