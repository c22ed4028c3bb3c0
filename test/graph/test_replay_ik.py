"""Replaying /joints/state from a sim run into a fresh inverse_kinematics node reproduces the
recorded measured tip pose (/wing/measured), message for message (matched by header stamp); and
what the IK node computed in that run is checked by another route than its own: the forward
kinematics of the recorded joint targets (/joints/target), written here with complex numbers
from the Table 1 lengths, puts the tip on the recorded tip targets (/wing/target) within 1e-9 m,
inside the Table 1 joint limits with the wrist linked to the elbow (coupled_xy); the same FK of
the recorded joint states gives the recorded measured poses.

The sim run is the rig graph in lockstep (build_graph's lockstep parameters, the sine span profile,
``sim.end_time`` 3 s), so what is recorded is known exactly: one joint state and one tip pose per
plant step, stamped 10 ms ... 3 s of sim time, whatever the machine's load. The plant holds at its
first step until both PIDs have answered it; the PIDs start once the recorder is subscribed to both
topics, so the bag holds every step from the first. The replay (`spanmorph bag play`, not in
lockstep) runs once that graph is stopped, on /replay/... names (player remap, IK remaps) in the
test's own ROS domain, from a copy of the joint states logged at their stamps (one per step): at
a fifth of the sim's pace that is an even 20 Hz, so the IK's 10-deep subscription holds 0.5 s of
them. The recording itself logs them in the lockstep graph's bursts (up to 20 in 0.1 s of the
replay, 4x the mean); replayed as logged, a burst overran that subscription and a quiet CI run lost
59 of the 300 poses. At 50 Hz, a loaded run lost steps 2-7: the IK's first answer took some 0.3 s,
and the ten newest samples were kept.
"""

from __future__ import annotations

import cmath
import math
import signal
import subprocess
import sys

import pytest
import rclpy
from harness import Probe, stop
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import WingTarget

from spanmorph_ros.config_files import default_config
from spanmorph_ros.core.lockstep import Tally, parse_tally
from spanmorph_ros.graph import NodeSpec, Supervisor, build_graph
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic
from spanmorph_ros.ros import dds

DURATION_NS = 3_000_000_000  # sim time of the run
STEP_NS = 10_000_000  # the valve driver's sample period (rig YAML sample_rate 100 Hz)
TOPICS = ("/joints/state", "/wing/measured")
REPLAYED_STATE, REPLAYED_POSE = "/replay/joints/state", "/replay/wing/measured"
"""The replay's names of TOPICS."""
IK_TOPICS = ("/wing/target", "/joints/target")
"""Recorded too: the IK's input and output in the sim run."""
A1, A2, A3 = 0.240, 0.270, 0.190
"""Table 1 link lengths [m] (the rig YAML's geometry)."""
TIP_TOL = 1e-9
"""[m]: coupled_xy places the tip exactly; the IK round-trip bound of test/unit/test_kinematics.py."""
ANGLE_TOL = 1e-6
"""[rad]: the slack core.kinematics allows on a joint limit."""
REPLAY_PACE = 0.2
"""Sim seconds per wall second of the replay (20 joint states per second)."""
END_GRACE = 1.0  # [s] of wall time for the recorder to receive the last step's messages
SPIN = 0.05  # [s] one spin of the test's node waits at most this long


def _pose(msg: WingTarget) -> tuple[float, float, float, float]:
    return (msg.span_pct, msg.x3, msg.y3, msg.theta3)


def _stamp(msg: WingTarget | JointState) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _fk(shoulder: float, elbow: float, wrist: float) -> complex:
    """Tip position x3 + i y3 [m]: the absolute link angles are theta0, theta0 - theta1, and that + theta2."""
    return (A1 * cmath.exp(1j * shoulder) + A2 * cmath.exp(1j * (shoulder - elbow))
            + A3 * cmath.exp(1j * (shoulder - elbow + wrist)))


def _joints(msg: JointState) -> tuple[float, float, float]:
    by_name = dict(zip(msg.name, msg.position, strict=True))
    return by_name["shoulder"], by_name["elbow"], by_name.get("wrist", by_name["elbow"])


def _record(tmp_path) -> None:
    """The lockstep sim run, recording TOPICS and IK_TOPICS into tmp_path/sim; every node stopped after."""
    graph = build_graph({"backend": "sim", "lockstep": True,
                         "set": ["span_command:profile.kind:=sine",
                                 f"valve_driver:sim.end_time:={DURATION_NS * 1e-9!r}"]})
    pids = [s for s in graph.nodes if s.module == "joint_pid"]
    sup = Supervisor(log_dir=tmp_path / "logs")
    dds.init()
    probe = Probe("replay_probe", diagnostics=False, spin_timeout=SPIN)
    heard: set[int] = set()
    probe.subscribe(WingTarget, TOPICS[1], lambda m: heard.add(_stamp(m)), 1000)

    def recorded_topics() -> set[str]:
        return {t for t in (*TOPICS, *IK_TOPICS)
                if any(i.node_name == "recorder" for i in probe.node.get_subscriptions_info_by_topic(t))}

    try:
        for spec in graph.nodes:
            if spec not in pids:
                sup.start(spec, graph.params_files)
        recorder = {"output": str(tmp_path / "sim"), "topics": " ".join((*TOPICS, *IK_TOPICS)),
                    "use_sim_time": "true"}
        sup.start(NodeSpec("recorder", "recorder", recorder), graph.params_files)
        probe.spin_until(lambda: recorded_topics() == {*TOPICS, *IK_TOPICS} or bool(sup.dead()), timeout=30.0,
                         what="the recorder subscribed to every topic")
        assert not sup.dead()
        assert not heard - {STEP_NS}, "the plant stepped before the PIDs were up"
        for spec in pids:
            sup.start(spec, graph.params_files)
        probe.spin_until(lambda: DURATION_NS in heard or bool(sup.dead()), timeout=60.0,
                         what="the pose of the last step")
        probe.spin_for(END_GRACE)
        assert not sup.dead()
    finally:
        probe.close()
        rclpy.try_shutdown()
        codes = sup.stop_all(5.0)
    assert codes["recorder"] == 0, codes
    driver = parse_tally((tmp_path / "logs" / "valve_driver.log").read_text())
    assert driver is not None, "no lockstep line from the valve driver"
    steps, sim_time_s = DURATION_NS // STEP_NS, round(DURATION_NS * 1e-9, 3)
    assert driver == Tally(steps, sim_time_s, 0, {"shoulder": 0, "elbow": 0}), driver.line()


def _check_ik_by_fk(tips: dict[int, WingTarget], joints: dict[int, JointState], steps: list[int]) -> None:
    """FK of each recorded joint target reaches the recorded tip target of its stamp, within the limits."""
    assert sorted(joints) == steps and set(joints) <= set(tips)
    worst = 0.0
    for stamp, msg in joints.items():
        shoulder, elbow, wrist = _joints(msg)
        target = tips[stamp]
        assert (target.ik_mode, target.clamped) == ("coupled_xy", False), stamp
        assert -ANGLE_TOL <= shoulder <= math.pi / 2 + ANGLE_TOL, stamp  # Table 1: 0-90 deg
        assert -ANGLE_TOL <= elbow <= math.pi + ANGLE_TOL, stamp  # Table 1: 0-180 deg
        assert wrist == elbow  # coupled_xy: the wrist is linked to the elbow
        worst = max(worst, abs(_fk(shoulder, elbow, wrist) - complex(target.x3, target.y3)))
    assert worst <= TIP_TOL


def _retime(bag: Bag, out, start: int) -> None:
    """The bag's joint states, one per stamp (the last of the start-up repeats), logged at ``start``
    plus their stamp [ns]: played back they come evenly spaced, at the sim's pace times the rate."""
    types = default_types()
    typename = bag.topics[TOPICS[0]].msgtype
    by_stamp = {_stamp(types.deserialize(data, typename)): data
                for _t, _log, data in bag.messages([TOPICS[0]])}
    with BagWriter(out) as w:
        topic = w.add_topic(Topic(TOPICS[0], types.schema(typename)))
        for stamp in sorted(by_stamp):
            w.write(topic, start + stamp, by_stamp[stamp])


def test_replayed_joint_states_reproduce_the_recorded_tip_pose(tmp_path, spawn):
    _record(tmp_path)
    bag = tmp_path / "sim"
    with Bag(bag) as b:
        recorded = {_stamp(m): _pose(m) for _topic, _t, m in b.decoded([TOPICS[1]])}
        logged = [(_stamp(m), t) for _topic, t, m in b.decoded([TOPICS[0]])]  # (stamp, log time) [ns]
        measured_by = {_stamp(m): _joints(m) for _topic, _t, m in b.decoded([TOPICS[0]])}
        tips = {_stamp(m): m for _topic, _t, m in b.decoded([IK_TOPICS[0]])}
        joint_targets = {_stamp(m): m for _topic, _t, m in b.decoded([IK_TOPICS[1]])}
        bag_start = b.start
        _retime(b, tmp_path / "retimed", bag_start)
    states = {stamp for stamp, _t in logged}
    steps = list(range(STEP_NS, DURATION_NS + 1, STEP_NS))  # one per plant step, 300
    assert sorted(states) == steps
    assert sorted(recorded) == steps
    _check_ik_by_fk(tips, joint_targets, steps)
    for stamp, (span, x3, y3, _theta3) in recorded.items():  # the FK direction, by the same route
        assert abs(_fk(*measured_by[stamp]) - complex(x3, y3)) <= TIP_TOL
        assert span == pytest.approx(x3 / 0.700 * 100.0, abs=1e-9)  # X_max = 700 mm

    # A fresh IK node, fed only by the player: on names of their own (the recording graph is stopped,
    # and the test stays in its ROS domain).
    ik = NodeSpec("inverse_kinematics", "inverse_kinematics")
    replay = Supervisor(log_dir=tmp_path / "replay_logs")
    dds.init()
    listener = Probe("replay_listener", diagnostics=False, spin_timeout=SPIN)
    replayed: dict[int, tuple[float, float, float, float]] = {}
    sub = listener.subscribe(WingTarget, REPLAYED_POSE,
                             lambda m: replayed.__setitem__(_stamp(m), _pose(m)), 1000)
    player = None
    try:
        replay.start(ik, default_config(), argv=[*replay.command(ik, default_config()),
                                                 "-r", f"{TOPICS[0]}:={REPLAYED_STATE}",
                                                 "-r", f"{TOPICS[1]}:={REPLAYED_POSE}"])
        # the IK's output must reach us before the first replayed input
        listener.wait_matched(subscriptions=[sub], timeout=15.0, what="the replay's IK")
        # Discovery is not symmetric: the IK's writer may match this reader a little after this reader
        # sees it, and what it publishes before that is lost. Give both sides time to match.
        listener.spin_for(1.0)
        player = spawn([sys.executable, "-m", "spanmorph_ros.cli", "bag", "play", str(tmp_path / "retimed"),
                        "--topics", TOPICS[0], "--remap", f"{TOPICS[0]}:={REPLAYED_STATE}",
                        "--rate", f"{REPLAY_PACE:g}", "--wait-subscribers", "15"],
                       "player", stdin=subprocess.DEVNULL)
        listener.poll(lambda: player.poll() is not None, 30.0 + DURATION_NS * 1e-9 / REPLAY_PACE)
        assert player.wait(timeout=5.0) == 0, (tmp_path / "player.log").read_text()[-2000:]
        # the last FK results are still on their way
        listener.poll(lambda: len(replayed) >= len(recorded), 1.0)
    finally:
        if player is not None:
            stop(player, signal.SIGKILL, group=True)
        listener.close()
        rclpy.shutdown()
        replay.stop_all(5.0)
    common = recorded.keys() & replayed.keys()
    missing = sorted(k // STEP_NS for k in recorded.keys() - replayed.keys())
    assert len(common) >= 0.99 * len(recorded), f"steps without a replayed pose: {missing}"
    worst = max(max(abs(a - b) for a, b in zip(recorded[k], replayed[k], strict=True)) for k in common)
    assert worst <= 1e-9
