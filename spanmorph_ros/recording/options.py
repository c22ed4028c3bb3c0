"""Options of the recorder node and of the player (validated parameter dataclasses).

Topic lists of the recorder are single strings (names separated by spaces or commas) because a
ROS parameter declared with an empty list default gets the byte-array type and then refuses a
list of strings from the command line or a params file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from spanmorph_ros.core.config import ConfigError, param

__all__ = ["COMPRESSIONS", "WRITE_ERROR_POLICIES", "PlayOptions", "RecordOptions", "check_topic_name",
           "is_hidden", "is_topic_name", "split_names"]

COMPRESSIONS = ("zstd", "lz4", "none")
WRITE_ERROR_POLICIES = ("keep_running", "exit")
_TOPIC_NAME = re.compile(r"(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*|~")


def split_names(text: str) -> tuple[str, ...]:
    """Split ``"a b,c"`` into ``("a", "b", "c")``."""
    return tuple(t for t in re.split(r"[\s,]+", text) if t)


def is_hidden(topic: str) -> bool:
    """True for hidden topics: a name component starts with an underscore (ROS convention)."""
    return any(part.startswith("_") for part in topic.split("/"))


def is_topic_name(name: str) -> bool:
    """True for a valid ROS 2 topic name without substitutions: absolute, relative or private
    (``~/``); tokens of letters, digits and underscores, none starting with a digit."""
    return _TOPIC_NAME.fullmatch(name) is not None


def check_topic_name(key: str, name: str) -> None:
    """Raise :class:`ConfigError` for ``key`` unless ``name`` :func:`is_topic_name`."""
    if not is_topic_name(name):
        raise ConfigError(key, f"{name!r} is not a valid ROS topic name (tokens of letters, digits and _ "
                               "separated by /, none starting with a digit)")


def _check_regex(key: str, pattern: str) -> None:
    try:
        re.compile(pattern)
    except re.error as exc:
        raise ConfigError(key, f"not a valid regular expression: {exc}") from None


@dataclass(frozen=True)
class RecordOptions:
    """What the recorder records and how it writes (node ``recorder``; ``spanmorph record``)."""

    output: str = param("", "bag folder to create (never overwritten); empty: bags/rosbag2_<date>-<time>")
    topics: str = param("", "topics to record, separated by spaces or commas")
    all_topics: bool = param(False, "record every topic (hidden ones only with include_hidden)")
    regex: str = param("", "also record topics matching this regular expression (search)")
    exclude: str = param("", "never record topics matching this regular expression (search)")
    include_hidden: bool = param(False, "let all_topics/regex select hidden topics (a part starting '_')")
    compression: str = param("zstd", "MCAP chunk compression", choices=COMPRESSIONS)
    chunk_size: int = param(1 << 20, "a chunk is closed when it holds this many bytes", unit="B",
                            lo=4096, hi=1 << 28)
    flush_period: float = param(0.5, "the open chunk is closed and flushed to the OS this often "
                                "(bounds what a SIGKILL loses)", unit="s", lo=0.05, hi=60.0)
    max_bag_size: int = param(0, "start a new file when a file reaches this size; 0: never", unit="B",
                              lo=0, hi=1 << 50)
    max_bag_duration: float = param(0.0, "start a new file after this much recorded time; 0: never",
                                    unit="s", lo=0.0, hi=1e7)
    qos_depth: int = param(1000, "subscription queue depth (KEEP_LAST)", lo=1, hi=100000)
    discovery_period: float = param(0.2, "graph poll period for topics that appear later", unit="s",
                                    lo=0.01, hi=60.0)
    on_write_error: str = param("keep_running", "after a write error (full disk, I/O error) the bag is "
                                "closed; keep_running: the node stays up without recording (ERROR on "
                                "/diagnostics, exit code 1 when stopped); exit: it exits with code 1",
                                choices=WRITE_ERROR_POLICIES)
    write_reserve: int = param(8 << 20, "disk space held in the bag folder (.reserve) and released on a "
                               "write error, to make room for closing the bag (the last file's summary "
                               "and metadata.yaml)", unit="B", lo=0, hi=1 << 30)

    def validate(self) -> None:
        """At least one selection; valid topic names; regular expressions must compile."""
        if not (self.topic_list() or self.all_topics or self.regex):
            raise ConfigError("topics", "nothing selected: give topics, all_topics or regex")
        for name in self.topic_list():
            check_topic_name("topics", name)
        _check_regex("regex", self.regex)
        _check_regex("exclude", self.exclude)

    def topic_list(self) -> tuple[str, ...]:
        """The explicitly named topics."""
        return split_names(self.topics)

    def wants(self, topic: str) -> bool:
        """Whether ``topic`` is to be recorded (exclude wins; named topics are taken even if hidden)."""
        if self.exclude and re.search(self.exclude, topic):
            return False
        if topic in self.topic_list():
            return True
        if is_hidden(topic) and not self.include_hidden:
            return False
        return self.all_topics or bool(self.regex and re.search(self.regex, topic))


@dataclass(frozen=True)
class PlayOptions:
    """How ``spanmorph bag play`` replays a bag."""

    rate: float = param(1.0, "playback speed factor", lo=0.01, hi=100.0)
    loop: bool = param(False, "start again after the last message")
    topics: tuple[str, ...] = param((), "topics to play; empty: all")
    start_offset: float = param(0.0, "skip this much recorded time at the start", unit="s", lo=0.0, hi=1e7)
    remap: tuple[str, ...] = param((), "topic renames as old:=new")
    clock_hz: float = param(0.0, "publish /clock at this rate (wall time); 0: no clock", unit="Hz",
                            lo=0.0, hi=1000.0)
    delay: float = param(0.0, "sleep this long after creating publishers", unit="s", lo=0.0, hi=3600.0)
    wait_subscribers: float = param(0.0, "wait up to this long for every topic to have a subscriber",
                                    unit="s", lo=0.0, hi=3600.0)
    qos_depth: int = param(100, "publisher queue depth (KEEP_LAST)", lo=1, hi=100000)
    allow_commands: bool = param(False, "publish control topics even while a rig driver is running")

    def validate(self) -> None:
        """Remaps must read ``old:=new`` with valid names, each ``old`` once."""
        seen: set[str] = set()
        for i, item in enumerate(self.remap):
            old, sep, new = item.partition(":=")
            if not (sep and old and new):
                raise ConfigError(f"remap[{i}]", f"{item!r} is not of the form old:=new")
            check_topic_name(f"remap[{i}]", new)
            if old in seen:
                raise ConfigError(f"remap[{i}]", f"{old} is remapped twice")
            seen.add(old)

    def remaps(self) -> dict[str, str]:
        """The remaps as ``{old: new}``."""
        return dict(item.split(":=", 1) for item in self.remap)
