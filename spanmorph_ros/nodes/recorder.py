"""Recorder node: writes the serialized messages of selected topics into a rosbag2/MCAP bag.

Subscriptions are raw (the CDR bytes as they arrived are stored verbatim), with the QoS adapted to
the publishers and a deep queue (``qos_depth``). The graph is polled every ``discovery_period`` (on
the steady clock, also on sim time: a /clock that is held must not stop it), so topics that appear
later are recorded too (a topic is subscribed once it has a publisher).
Log time = receive time, publish time = the publisher's source timestamp, sequence = the
publication sequence number. Every ``flush_period`` the open chunk is closed and handed to the OS,
which bounds what a SIGKILL loses; ``spanmorph bag recover`` restores the rest.

Throughput: a message callback writes the message and then takes what else is queued on that
subscription (up to ``BATCH``), directly as the executor would, which avoids most of the
executor's per-message cost.

Shutdown: SIGINT/SIGTERM only set the runner's stop flag, so they never interrupt a write; the
messages received before the stop and still queued are written (taken straight from the
subscriptions, as the executor takes them); the bag is closed and the per-topic counts are logged.

Write errors (a full disk, an I/O error): the writer closes the bag with what the storage holds
(:mod:`spanmorph_ros.recording.writer`); the node drops its subscriptions and timers, sets its
``/diagnostics`` status ``recorder: bag`` to ERROR (the error and the bag), logs one line and,
with ``on_write_error`` ``keep_running`` (default), stays up without recording, so a graph that
stops when a node exits (``spanmorph bringup --record``) keeps the rig running; its exit code is
then 1 when it is stopped. With ``exit`` it stops at once with exit code 1.
Parameters are those of :class:`~spanmorph_ros.recording.options.RecordOptions`, read at start.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from spanmorph_ros.core.config import ConfigError
from spanmorph_ros.recording.errors import BagError, BagWriteError, UnknownTypeError
from spanmorph_ros.recording.options import RecordOptions
from spanmorph_ros.recording.qos import subscription_qos
from spanmorph_ros.recording.ros import from_rclpy, message_class, to_rclpy
from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic
from spanmorph_ros.ros.diagnostics import ERROR, OK, Health
from spanmorph_ros.ros.params import bind
from spanmorph_ros.ros.runner import run

__all__ = ["BATCH", "STATUS", "Recorder", "default_output", "main", "run_recorder"]

BATCH = 64
"""A message callback also takes up to this many more queued messages of its topic: the
executor's per-callback cost is several times the cost of writing one message."""
STATUS = "bag"
"""The recorder's diagnostic status (``recorder: bag``)."""


def default_output(now: dt.datetime | None = None) -> Path:
    """``bags/rosbag2_YYYY_MM_DD-HH_MM_SS`` (local time), as ``ros2 bag record`` names bags."""
    return Path("bags") / f"rosbag2_{(now or dt.datetime.now()):%Y_%m_%d-%H_%M_%S}"


class Recorder(Node):
    """The ``recorder`` node; ``defaults`` replaces the parameter defaults (``spanmorph record``).

    ``exit_code`` is 1 once a write error stopped the recording, else 0.
    """

    def __init__(self, defaults: RecordOptions | None = None) -> None:
        super().__init__("recorder")
        opts = bind(self, RecordOptions, defaults=defaults).value
        named = " ".join(self.resolve_topic_name(t) for t in opts.topic_list())  # relative -> absolute
        self.options = opts = dataclasses.replace(opts, topics=named)
        self.path = Path(opts.output) if opts.output else default_output()
        self.exit_code = 0
        try:
            self.writer = BagWriter(self.path, compression=opts.compression, chunk_size=opts.chunk_size,
                                    max_file_size=opts.max_bag_size,
                                    max_file_duration=round(opts.max_bag_duration * 1e9),
                                    custom_data={"recorder": "spanmorph_ros"}, reserve=opts.write_reserve)
        except BagError as exc:
            raise ConfigError("output", str(exc)) from None
        self.health = Health(self, hardware_id=str(self.path))
        self._subs: dict[str, tuple[int, Any]] = {}
        self._skipped: set[str] = set()
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # on sim time too: a held /clock must not stop them
        self._own_timers = [  # not _timers: rclpy's Node keeps its own list under that name
            self.create_timer(opts.discovery_period, lambda: self._guarded(self._discover), clock=steady),
            self.create_timer(opts.flush_period, lambda: self._guarded(self._flush), clock=steady)]
        self.get_logger().info(f"recording to {self.path}")
        self._guarded(self._discover)

    def _status(self) -> dict[str, object]:
        return {"bag": self.path, "messages": sum(self.writer.counts), "topics": len(self.writer.topics)}

    def _flush(self) -> None:
        self.writer.flush()
        self.health.set(STATUS, OK, f"recording to {self.path}", self._status())

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name not in self._subs and name not in self._skipped and self.options.wants(name):
                self._subscribe(name, types)

    def _subscribe(self, name: str, types: list[str]) -> None:
        publishers = self.get_publishers_info_by_topic(name)
        if not publishers:
            return
        msgtype = types[0]
        if len(types) > 1:
            self.get_logger().warning(f"{name} carries several types {types}; recording {msgtype}")
        try:
            cls = message_class(msgtype)
            schema = default_types().schema(msgtype)
        except UnknownTypeError as exc:
            self.get_logger().error(f"not recording {name}: {exc}")
            self._skipped.add(name)
            return
        offered = tuple(from_rclpy(p.qos_profile) for p in publishers)
        topic_id = self.writer.add_topic(Topic(name, schema, offered))
        qos = to_rclpy(subscription_qos(offered, self.options.qos_depth))
        # rclpy calls a two-argument callback with (message, message info) too, but annotates only
        # Callable[[MsgType], None]: no type of this callback satisfies it.
        sub = self.create_subscription(cls, name, self._callback(name), qos,  # type: ignore[arg-type]
                                       raw=True)
        self._subs[name] = (topic_id, sub)
        self.get_logger().info(f"recording {name} [{msgtype}]")

    def _write(self, topic_id: int, raw: bytes, info: dict[str, Any]) -> None:
        self.writer.write(topic_id, info["received_timestamp"], raw, info["source_timestamp"],
                          info.get("publication_sequence_number") or 0)

    def _take(self, topic_id: int, sub: Any, limit: int, cutoff: int | None = None) -> None:
        """Write up to ``limit`` queued messages of ``sub`` (received up to ``cutoff`` [ns])."""
        with sub.handle:
            for _ in range(limit):
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None or (cutoff is not None and taken[1]["received_timestamp"] > cutoff):
                    return
                self._write(topic_id, *taken)

    def _record(self, name: str, raw: bytes, info: dict[str, Any]) -> None:
        topic_id, sub = self._subs[name]
        self._write(topic_id, raw, info)
        self._take(topic_id, sub, BATCH)

    def _callback(self, name: str) -> Callable[[bytes, dict[str, Any]], None]:
        return lambda raw, info: self._guarded(lambda: self._record(name, raw, info))

    def _guarded(self, action: Callable[[], None]) -> None:
        """Run ``action``; a write error stops the recording (:meth:`_stop_recording`)."""
        try:
            action()
        except BagWriteError as exc:
            self._stop_recording(exc)

    def _stop_recording(self, exc: BagWriteError) -> None:
        """After a write error (the writer closed the bag): no more subscriptions or timers, ERROR
        status, one log line; exit now with ``on_write_error`` ``exit``."""
        for _, sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        for timer in self._own_timers:
            self.destroy_timer(timer)
        self._own_timers.clear()
        self.exit_code = 1
        exiting = self.options.on_write_error == "exit"
        self.health.set(STATUS, ERROR, f"not recording: {exc}", {**self._status(), "error": exc.reason})
        then = "exiting (on_write_error: exit)" if exiting else \
            "recording stopped, the node keeps running (on_write_error: keep_running)"
        self.get_logger().error(f"{exc}; {then}")
        if exiting:
            self.context.try_shutdown()

    def _drain(self, cutoff: int) -> None:
        """Write the queued messages received up to ``cutoff`` [ns since the epoch]."""
        if self.context.ok():
            for topic_id, sub in self._subs.values():
                self._take(topic_id, sub, sys.maxsize, cutoff)

    def shutdown(self) -> None:
        """Drain, close the bag and log what was written per topic."""
        for timer in self._own_timers:
            timer.cancel()
        self._guarded(lambda: self._drain(time.time_ns()))
        self._guarded(self.writer.close)
        counts = self.writer.counts_by_topic()
        lines = [f"wrote {sum(counts.values())} messages on {len(counts)} topics to {self.path}"
                 + (f" (stopped by a write error: {self.writer.error.reason})" if self.writer.error else "")]
        lines += [f"  {topic}: {n}" for topic, n in sorted(counts.items())]
        self.get_logger().info("\n".join(lines))


def run_recorder(defaults: RecordOptions | None = None, args: Sequence[str] | None = None) -> int:
    """Run a :class:`Recorder` with the node runner; the exit code is the runner's, or 1 after a
    write error."""
    made: list[Recorder] = []

    def make() -> Recorder:
        made.append(Recorder(defaults))
        return made[0]

    code = run(make, args, events=False)  # raw subscriptions with message info: not on the EventsExecutor
    return code or (made[0].exit_code if made else 0)


def main() -> None:
    """Console script ``recorder``."""
    sys.exit(run_recorder())


if __name__ == "__main__":
    main()
