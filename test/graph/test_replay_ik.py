"""Replaying /joints/state from a sim run into a fresh inverse_kinematics node reproduces the
recorded measured tip pose (/wing/measured), message for message (matched by header stamp)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import WingTarget

from spanmorph_ros.graph import NodeSpec, Supervisor, default_config, rig_graph
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros import dds

CONFIG = default_config()


def _pose(msg: WingTarget) -> tuple[float, float, float, float]:
    return (msg.span_pct, msg.x3, msg.y3, msg.theta3)


def _stamp(msg: WingTarget | JointState) -> tuple[int, int]:
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


def test_replayed_joint_states_reproduce_the_recorded_tip_pose(tmp_path):
    bag = tmp_path / "sim"
    sup = Supervisor()
    try:
        for spec in rig_graph("sim"):
            sup.start(spec, CONFIG, {"profile.kind": "sine"} if spec.name == "span_command" else None)
        topics = "/joints/state /wing/measured"
        sup.start(NodeSpec("recorder", "recorder", {"output": str(bag), "topics": topics}), CONFIG)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not sup.dead():
            time.sleep(0.1)
        assert not sup.dead()
    finally:
        sup.stop_all(5.0)
    with Bag(bag) as b:
        recorded = {_stamp(m): _pose(m) for _topic, _t, m in b.decoded(["/wing/measured"])}
        states = {_stamp(m) for _topic, _t, m in b.decoded(["/joints/state"])}
    # The recorder subscribes topic by topic, so a few tip poses at the start (or end) come from joint
    # states it did not record; only the poses whose source state is in the bag can be replayed.
    recorded = {k: v for k, v in recorded.items() if k in states}
    assert len(recorded) > 200

    # A fresh IK node on a domain of its own, fed only by the player.
    domain = (int(os.environ["ROS_DOMAIN_ID"]) + 50) % 100 + 1
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    replay = Supervisor(env)
    dds.init(domain_id=domain)
    node = Node("replay_listener")
    replayed: dict[tuple[int, int], tuple[float, float, float, float]] = {}
    sub = node.create_subscription(WingTarget, "/wing/measured",
                                   lambda m: replayed.__setitem__(_stamp(m), _pose(m)), 1000)
    try:
        replay.start(NodeSpec("inverse_kinematics", "inverse_kinematics"), CONFIG)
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
                                   "--topics", "/joints/state", "--wait-subscribers", "15"], env=env,
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        end = time.monotonic() + 30.0
        while player.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert player.wait(timeout=5.0) == 0
        drain = time.monotonic() + 1.0  # the last FK results are still on their way
        while time.monotonic() < drain and len(replayed) < len(recorded):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        replay.stop_all(5.0)
    common = recorded.keys() & replayed.keys()
    assert len(common) >= 0.99 * len(recorded)
    worst = max(max(abs(a - b) for a, b in zip(recorded[k], replayed[k], strict=True)) for k in common)
    assert worst <= 1e-9
