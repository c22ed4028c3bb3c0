"""Replay a bag onto the graph: recorded bytes, recorded timing (ROS-facing; imports rclpy).

Each message is published at ``deadline = start_wall + (log_time - first_log_time) / rate`` on
:func:`time.monotonic_ns` (see :mod:`.schedule`), so timing errors never accumulate. Publishers
offer :func:`~spanmorph_ros.recording.qos.playback_qos` of the recorded profiles. With
``clock_hz`` the player publishes rosgraph_msgs/Clock carrying the bag time, ``clock_hz`` times per
wall second, so nodes with ``use_sim_time`` follow the replay (and stop while it is paused).
Space pauses and resumes when stdin is a terminal.

Start-up: messages published before a subscriber has matched are lost, as with any publisher.
Like ``ros2 bag play`` the player does not wait by default; ``delay`` sleeps a fixed time and
``wait_subscribers`` waits (up to that long) until every played topic has a subscriber.

Guard (:mod:`.guard`): before any publisher is created, a replay that would publish control topics
looks at the graph for up to :data:`GUARD_WAIT` for a running rig driver and is refused if it
finds one (unless ``allow_commands``); graph topics such as /diagnostics go to ``/replay/<name>``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from spanmorph_ros.recording.errors import PlaybackError
from spanmorph_ros.recording.guard import (
    DRIVER_NODE,
    DRIVER_TOPIC,
    GRAPH_TOPICS,
    control_names,
    published_names,
    refusal,
)
from spanmorph_ros.recording.options import PlayOptions
from spanmorph_ros.recording.qos import playback_qos
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.recording.ros import message_class, to_rclpy
from spanmorph_ros.recording.schedule import PlaybackClock
from spanmorph_ros.recording.terminal import Keys
from spanmorph_ros.ros.topics import CLOCK

__all__ = ["ACK_TIMEOUT", "GUARD_WAIT", "PAUSE_KEY", "UNNAMED", "PlayStats", "Player", "find_rig_drivers",
           "rig_drivers"]

PAUSE_KEY = " "
ACK_TIMEOUT = 2.0
"""Longest wait at the end for reliable subscribers to acknowledge the last messages [s]."""
GUARD_WAIT = 5.0
"""Longest look at the graph for a running rig driver before control topics are published [s].
A new participant usually sees the others within 0.1 s, but one that missed their answer waits for
their next announcement (Fast DDS: every 3 s); measured 0.04-3.0 s on loopback."""


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


@dataclass
class PlayStats:
    """Messages published per (recorded) topic name, over all loops."""

    published: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    clock_ticks: int = 0

    @property
    def total(self) -> int:
        """Messages published."""
        return sum(self.published.values())


UNNAMED = "_NODE_NAME_UNKNOWN_"
"""The node name rmw gives an endpoint before the graph knows its node."""


def _full_name(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def rig_drivers(node: Node) -> dict[str, list[str]]:
    """The rig drivers the graph shows now, by full node name ("" while unnamed), with what gives
    each away: its name valve_driver, its publisher of /rig/raw."""
    found: dict[str, list[str]] = {}
    for name, namespace in node.get_node_names_and_namespaces():
        if name == DRIVER_NODE:
            found.setdefault(_full_name(namespace, name), []).append(f"named {DRIVER_NODE}")
    for pub in node.get_publishers_info_by_topic(DRIVER_TOPIC):
        who = "" if pub.node_name == UNNAMED else _full_name(pub.node_namespace, pub.node_name)
        found.setdefault(who, []).append(f"publishes {DRIVER_TOPIC}")
    return found


def find_rig_drivers(node: Node, timeout: float) -> list[str]:
    """:func:`rig_drivers`, looked for up to ``timeout`` [s] (discovery takes time; a driver seen
    before its node's name is waited for within that time), as ``"/name (why)"``."""
    end = time.monotonic() + timeout
    while (not (found := rig_drivers(node)) or "" in found) and time.monotonic() < end:
        time.sleep(0.05)
    return [f"{who or 'an unnamed node'} ({' and '.join(why)})" for who, why in sorted(found.items())]


class Player:
    """Publishers for the played topics of ``bag`` on ``node``; :meth:`play` runs the replay.

    Raises, before anything is published:
        UnknownTopicError: topics or remap sources the bag does not have.
        PlaybackError: a start offset beyond the bag's end; two types on one published name;
            control topics while a rig driver runs (see :mod:`.guard`).
    """

    def __init__(self, node: Node, bag: Bag, options: PlayOptions,
                 log: Callable[[str], None] = _stderr) -> None:
        remaps = options.remaps()
        bag.check_topics(options.topics)
        bag.check_topics(remaps)
        self.bag = bag
        self.options = options
        self.log = log
        self.topics = list(options.topics) or sorted(bag.topics)
        self.names = published_names(self.topics, remaps)
        self._check(node)
        renamed = {t: n for t, n in self.names.items() if t in GRAPH_TOPICS and n != t}
        if renamed:
            first = next(iter(renamed))
            log("publishing " + ", ".join(f"{t} as {n}" for t, n in renamed.items())
                + f" (--remap {first}:={first} keeps a name)")
        self.publishers: dict[str, Any] = {}
        for name in self.topics:
            topic = bag.topics[name]
            qos = to_rclpy(playback_qos(topic.offered_qos, options.qos_depth))
            cls = message_class(topic.msgtype)
            self.publishers[name] = node.create_publisher(cls, self.names[name], qos)
        self.clock_publisher = node.create_publisher(Clock, CLOCK, 10) if options.clock_hz else None

    def _check(self, node: Node) -> None:
        bag, opts = self.bag, self.options
        if opts.start_offset and bag.start + round(opts.start_offset * 1e9) > bag.end:
            raise PlaybackError(f"{bag.path}: --start-offset {opts.start_offset:g} s is beyond the end of "
                                f"the bag ({(bag.end - bag.start) * 1e-9:.3f} s long)")
        types: dict[str, str] = {}
        for topic, name in self.names.items():
            msgtype = bag.topics[topic].msgtype
            if types.setdefault(name, msgtype) != msgtype:
                raise PlaybackError(f"{name} would carry two types ({types[name]}, {msgtype}): "
                                    "remap the topics to different names")
        control = control_names(self.names.values())
        if control and not opts.allow_commands and (drivers := find_rig_drivers(node, GUARD_WAIT)):
            raise PlaybackError(refusal(control, drivers, str(node.context.get_domain_id())))

    def unmatched(self) -> list[str]:
        """Played topics (recorded names) that have no subscriber yet."""
        return [name for name, pub in self.publishers.items() if pub.get_subscription_count() == 0]

    def wait_for_subscribers(self, timeout: float) -> list[str]:
        """Wait up to ``timeout`` [s] until every played topic has a subscriber; return those without."""
        end = time.monotonic() + timeout
        while (missing := self.unmatched()) and time.monotonic() < end:
            time.sleep(0.01)
        return missing

    def play(self, keys: Keys | None = None) -> PlayStats:
        """Replay (``loop``: until interrupted). Returns what was published."""
        keys = keys or Keys()  # not entered: a plain sleep that never touches the terminal
        opts = self.options
        stats = PlayStats()
        if opts.delay:
            time.sleep(opts.delay)
        if opts.wait_subscribers and (missing := self.wait_for_subscribers(opts.wait_subscribers)):
            self.log(f"no subscriber after {opts.wait_subscribers:g} s on: {', '.join(missing)}; "
                     "playing anyway")
        start = self.bag.start + round(opts.start_offset * 1e9)
        clock = PlaybackClock(start, opts.rate, time.monotonic_ns())
        step = round(opts.rate * 1e9 / opts.clock_hz) if opts.clock_hz else 0
        if keys.interactive:
            self.log("press space to pause/resume, Ctrl-C to stop")
        while True:
            tick = start
            for topic, stamp, data in self.bag.messages(self.topics, start=start):
                while step and tick <= stamp:
                    self._wait(clock, tick, keys)
                    self._publish_clock(tick, stats)
                    tick += step
                self._wait(clock, stamp, keys)
                self.publishers[topic].publish(data)
                stats.published[topic] = stats.published.get(topic, 0) + 1
            stats.loops += 1
            if not opts.loop or stats.total == 0:
                break
            clock.restart(start, time.monotonic_ns())
        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
        return stats

    def _publish_clock(self, bag_time: int, stats: PlayStats) -> None:
        assert self.clock_publisher is not None
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(bag_time, 1_000_000_000)
        self.clock_publisher.publish(msg)
        stats.clock_ticks += 1

    def _wait(self, clock: PlaybackClock, bag_time: int, keys: Keys) -> None:
        """Return when ``bag_time`` is due; handle the pause key meanwhile."""
        while True:
            if clock.paused:
                pressed = keys.wait(None)
            else:
                remaining = clock.deadline(bag_time) - time.monotonic_ns()
                if remaining <= 0:
                    return
                pressed = keys.wait(remaining * 1e-9)
            if PAUSE_KEY in pressed:
                now = time.monotonic_ns()
                if clock.paused:
                    clock.resume(now)
                    self.log("[playing]")
                else:
                    clock.pause(now)
                    at = (clock.bag_time(now) - self.bag.start) * 1e-9
                    self.log(f"[paused at {at:.3f} s; space resumes]")
