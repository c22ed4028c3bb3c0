"""Read rosbag2 bags (a folder with metadata.yaml, or a single .mcap file) through rosbags.

Reading goes through rosbags' reader, an implementation independent of the ``mcap`` library the
writer uses, so every bag the project writes is checked by a second implementation each time it is
read. rosbags' failures (and any decoding error on a damaged file) become one-line
:class:`~spanmorph_ros.recording.errors.BagFormatError` messages.
"""

from __future__ import annotations

import datetime as dt
import functools
import os
import struct
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.interfaces import ConnectionExtRosbag2, Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from spanmorph_ros.recording.errors import BagFormatError, BagNotFoundError, UnknownTopicError
from spanmorph_ros.recording.typestore import MessageTypes, default_types
from spanmorph_ros.recording.writer import MCAP_METADATA, METADATA

__all__ = ["NO_RATE", "RATE_MIN_FRACTION", "RATE_MIN_MESSAGES", "RATE_MIN_SPAN", "RATE_RULE", "RECOVER_HINT",
           "Bag", "BagInfo", "TopicInfo", "TopicStats", "format_info", "info", "message_rate", "one_line",
           "resolve"]

T = TypeVar("T")
RECOVER_HINT = "run `spanmorph bag recover PATH` if a recording was killed"
_DAMAGE = (ReaderError, McapError, yaml.YAMLError, OSError, ValueError, KeyError, IndexError, struct.error,
           EOFError)


def resolve(path: str | Path) -> Path:
    """Check that ``path`` is a bag folder with metadata.yaml or an .mcap file; return it."""
    path = Path(path)
    if not os.path.exists(path):  # False also for a name too long to look up
        raise BagNotFoundError(f"{path}: no such file or folder")
    if path.is_dir():
        if not (path / METADATA).is_file():
            mcaps = sorted(p.name for p in path.glob("*.mcap"))
            found = f" (it holds {', '.join(mcaps)}; {RECOVER_HINT})" if mcaps else " and no .mcap file"
            raise BagNotFoundError(f"{path}: folder has no {METADATA}{found}")
    elif path.suffix != ".mcap":
        raise BagFormatError(f"{path}: not a bag (expected a bag folder or an .mcap file)")
    return path


def one_line(exc: BaseException) -> str:
    """``exc``'s message on one line (YAML errors span several)."""
    return " ".join(str(exc).split())


def _guard(path: Path, action: Callable[[], T]) -> T:
    try:
        return action()
    except _DAMAGE as exc:
        raise BagFormatError(f"{path}: unreadable bag: {one_line(exc)}".rstrip(".") + f" ({RECOVER_HINT})"
                             ) from None


def _mcap_distro(path: Path) -> str:
    with open(path, "rb") as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == MCAP_METADATA]
    if not records:
        return ""
    stored = yaml.safe_load(records[-1].metadata.get("serialized_metadata", "")) or {}
    return str(stored.get("ros_distro") or "")


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag: type, message count and the QoS its publishers offered."""

    name: str
    msgtype: str
    count: int
    offered_qos: tuple[Qos, ...]


class Bag:
    """An open bag; use as a context manager.

    Times are ns since the Unix epoch (the recorder logs receive times).
    """

    def __init__(self, path: str | Path, types: MessageTypes | None = None) -> None:
        self.path = resolve(path)
        self.types = types or default_types()
        self._reader = _guard(self.path, lambda: Reader(self.path))
        _guard(self.path, self._reader.open)
        conns = self._reader.connections
        self.topics: dict[str, TopicInfo] = {}
        for c in conns:
            assert isinstance(c.ext, ConnectionExtRosbag2)  # rosbags' rosbag2 Reader makes no other
            known = self.topics.get(c.topic)
            count = c.msgcount + (known.count if known else 0)
            self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, count, tuple(c.ext.offered_qos_profiles))

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the files."""
        if self._reader.is_open:
            self._reader.close()

    def storage_files(self) -> list[Path]:
        """The storage files, in order."""
        storage = self._reader.storage
        return [Path(s.path) for s in getattr(storage, "storages", [storage])]

    @property
    def ros_distro(self) -> str:
        """The distribution the bag was recorded with: metadata.yaml's ``ros_distro``, for a lone
        .mcap file the one in its ``rosbag2`` metadata record; "" if unknown."""
        if self.path.is_dir():
            return self._reader.ros_distro or ""
        return _guard(self.path, lambda: _mcap_distro(self.path))

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return self._reader.message_count

    @property
    def start(self) -> int:
        """Log time of the first message [ns] (0 for an empty bag)."""
        return self._reader.start_time if self.message_count else 0

    @property
    def end(self) -> int:
        """Log time of the last message [ns] (0 for an empty bag)."""
        return self._reader.end_time - 1 if self.message_count else 0

    def check_topics(self, names: Collection[str]) -> None:
        """Raise :class:`UnknownTopicError` naming every topic of ``names`` the bag lacks."""
        missing = [n for n in names if n not in self.topics]
        if missing:
            have = ", ".join(sorted(self.topics)) or "none"
            raise UnknownTopicError(f"{self.path}: not in the bag: {', '.join(missing)} (topics: {have})")

    def messages(self, topics: Collection[str] = (), start: int | None = None
                 ) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, log_time, cdr_bytes)`` in log-time order, from ``start`` [ns] on."""
        self.check_topics(topics)
        conns = [c for c in self._reader.connections if not topics or c.topic in topics]
        if not conns:
            return
        stream = _guard(self.path, lambda: self._reader.messages(conns, start=start))
        while True:
            item = _guard(self.path, lambda: next(stream, None))
            if item is None:
                return
            conn, stamp, data = item
            yield conn.topic, stamp, data

    def decoded(self, topics: Collection[str] = ()) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, log_time, message)`` with messages decoded by rosbags."""
        for topic, stamp, data in self.messages(topics):
            msgtype = self.topics[topic].msgtype
            yield topic, stamp, _guard(self.path, functools.partial(self.types.deserialize, data, msgtype))


RATE_MIN_MESSAGES = 10
RATE_MIN_SPAN = 1_000_000_000  # ns
RATE_MIN_FRACTION = 0.1  # of the bag's duration
NO_RATE = {"few": f"fewer than {RATE_MIN_MESSAGES} messages",
           "burst": f"spread over less than {RATE_MIN_SPAN * 1e-9:g} s or {RATE_MIN_FRACTION:.0%} of the bag"}
"""Why a topic has no rate, by the reason ``bag info`` prints."""
RATE_RULE = (f"A topic's rate is (messages - 1) / (last - first log time), shown when it has at least "
             f"{RATE_MIN_MESSAGES} messages spread over at least {RATE_MIN_SPAN * 1e-9:g} s and "
             f"{RATE_MIN_FRACTION:.0%} of the bag, else '-' and why: "
             + ", ".join(f"{k} ({v})" for k, v in NO_RATE.items()))


def message_rate(count: int, first: int, last: int, bag_span: int) -> tuple[float | None, str]:
    """A topic's mean message rate [Hz] by :data:`RATE_RULE`, or None and the :data:`NO_RATE` key.

    Args:
        count: messages on the topic.
        first, last: log times of its first and last message [ns].
        bag_span: time from the bag's first to its last message [ns].
    """
    if count < RATE_MIN_MESSAGES:
        return None, "few"
    span = last - first
    if span < max(RATE_MIN_SPAN, RATE_MIN_FRACTION * bag_span):
        return None, "burst"
    return (count - 1) / (span * 1e-9), ""


@dataclass(frozen=True)
class TopicStats:
    """Per-topic figures of ``bag info``; times in ns, rate in Hz (see :func:`message_rate`)."""

    name: str
    msgtype: str
    count: int
    first: int
    last: int
    rate: float | None
    no_rate: str  # the NO_RATE key when rate is None, else ""


@dataclass(frozen=True)
class BagInfo:
    """What ``spanmorph bag info`` prints."""

    path: Path
    ros_distro: str  # "" if unknown
    files: tuple[tuple[str, int], ...]  # (name, size in bytes)
    start: int  # ns
    end: int  # ns
    message_count: int
    topics: tuple[TopicStats, ...]

    @property
    def size(self) -> int:
        """Total size of the storage files [B]."""
        return sum(size for _, size in self.files)

    @property
    def duration(self) -> float:
        """Time from the first to the last message [s]."""
        return (self.end - self.start) * 1e-9


def info(path: str | Path) -> BagInfo:
    """Read a bag's figures; per-topic rates (:func:`message_rate`) come from a pass over the log times."""
    with Bag(path) as bag:
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        counted: dict[str, int] = {}
        for topic, stamp, _ in bag.messages():
            first.setdefault(topic, stamp)
            last[topic] = stamp
            counted[topic] = counted.get(topic, 0) + 1
        topics = []
        for name in sorted(bag.topics):
            n, t0, t1 = counted.get(name, 0), first.get(name, 0), last.get(name, 0)
            topics.append(TopicStats(name, bag.topics[name].msgtype, n, t0, t1,
                                     *message_rate(n, t0, t1, bag.end - bag.start)))
        files = bag.storage_files()
        return BagInfo(bag.path, bag.ros_distro, tuple((f.name, f.stat().st_size) for f in files), bag.start,
                       bag.end, sum(counted.values()), tuple(topics))


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError


def _stamp(ns: int) -> str:
    sec, frac = divmod(ns, 1_000_000_000)
    when = dt.datetime.fromtimestamp(sec, tz=dt.UTC)
    return f"{when:%Y-%m-%d %H:%M:%S}.{frac // 1_000_000:03d} UTC ({sec}.{frac:09d})"


def format_info(bag: BagInfo) -> str:
    """``bag info`` text, in the spirit of ``ros2 bag info`` (sizes in KiB/MiB, times in UTC)."""
    width = max((len(t.name) for t in bag.topics), default=0)
    tw = max((len(t.msgtype) for t in bag.topics), default=0)
    lines = [
        f"Path:       {bag.path}",
        "Files:      " + ", ".join(f"{name} ({_size(size)})" for name, size in bag.files),
        f"Size:       {_size(bag.size)}",
        "Storage:    mcap",
        f"ROS distro: {bag.ros_distro or '-'}",
        f"Duration:   {bag.duration:.3f} s",
        f"Start:      {_stamp(bag.start) if bag.message_count else '-'}",
        f"End:        {_stamp(bag.end) if bag.message_count else '-'}",
        f"Messages:   {bag.message_count}",
        f"Topics:     {len(bag.topics)}",
    ]
    lines += [f"  {t.name:<{width}}  {t.msgtype:<{tw}}  {t.count:>8d} msgs  "
              + (f"{t.rate:9.2f} Hz" if t.rate is not None else f"{'-':>9} {t.no_rate}")
              for t in bag.topics]
    missing = [k for k in NO_RATE if any(t.no_rate == k for t in bag.topics)]
    if missing:
        lines.append("Rate -:     " + "; ".join(f"{k}: {NO_RATE[k]}" for k in missing))
    return "\n".join(lines)
