"""Message definitions for bags: rosbags' typestore of the running distribution, grown on demand.

The typestore is the one of :func:`~spanmorph_ros.recording.distro.ros_distro` (Jazzy's on the
Jazzy wheels, Kilted's on Kilted; Jazzy's when rosbags has none for the distribution). The standard
interfaces (std, sensor, geometry, diagnostic, rosgraph, rcl_interfaces ...) come with
rosbags. Any other type ``pkg/msg/Name`` (spanmorph_msgs first of all) is parsed from
``<prefix>/share/pkg/msg/Name.msg`` under each ``AMENT_PREFIX_PATH`` entry and the interpreter
prefix, together with the types it depends on. spanmorph_msgs falls back to the repository's
``msg_defs/msg`` when it is not installed. Schemas are the rosbag2 ``ros2msg`` text: the type's
definition followed by each dependency after an ``=====`` / ``MSG: pkg/Name`` separator.
"""

from __future__ import annotations

import functools
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

from spanmorph_ros.recording.distro import ros_distro
from spanmorph_ros.recording.errors import UnknownTypeError

__all__ = ["REPO_MSG_DIR", "SPANMORPH_MSGS", "MessageTypes", "Schema", "default_types", "find_msg_file",
           "share_dirs", "store_for"]

SPANMORPH_MSGS = "spanmorph_msgs"
REPO_MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
"""spanmorph_msgs' sources in a source checkout (used when the package is not installed)."""


@dataclass(frozen=True)
class Schema:
    """What a bag stores about a message type."""

    name: str  # e.g. "sensor_msgs/msg/JointState"
    encoding: str  # "ros2msg"
    text: str  # definition with its dependencies
    type_hash: str  # "RIHS01_..."


def share_dirs() -> list[Path]:
    """``share`` folders searched for ``pkg/msg/Name.msg``: ``AMENT_PREFIX_PATH`` entries, then sys.prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in [*prefixes, sys.prefix]]


def find_msg_file(typename: str) -> Path | None:
    """The ``.msg`` file defining ``typename`` (``pkg/msg/Name``), or None if none is installed."""
    pkg, kind, name = _split(typename)
    if kind != "msg":
        return None
    for share in share_dirs():
        path = share / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    fallback = REPO_MSG_DIR / f"{name}.msg"
    return fallback if pkg == SPANMORPH_MSGS and fallback.is_file() else None


def _split(typename: str) -> tuple[str, str, str]:
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise UnknownTypeError(f"{typename!r} is not a message type name of the form pkg/msg/Name")
    return parts[0], parts[1], parts[2]


def _nested(desc: tuple[Any, Any]) -> list[str]:
    """Names of the message types a rosbags field description refers to."""
    kind, rest = desc
    if kind == Nodetype.NAME:
        return [rest]
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _nested(rest[0])
    return []


def store_for(distro: str) -> Stores:
    """rosbags' typestore for ``distro`` (``jazzy`` -> ROS2_JAZZY); ROS2_JAZZY if rosbags has none."""
    try:
        return Stores(f"ros2_{distro}")
    except ValueError:
        return Stores.ROS2_JAZZY


class MessageTypes:
    """A rosbags typestore that learns unknown types from installed ``.msg`` files.

    Args:
        distro: the distribution whose standard definitions to start from (default: the running one).
    """

    def __init__(self, distro: str | None = None) -> None:
        self.store = get_typestore(store_for(ros_distro() if distro is None else distro))

    def ensure(self, typename: str) -> None:
        """Make ``typename`` and its dependencies known; raises :class:`UnknownTypeError`."""
        if typename in self.store.fielddefs:
            return
        found: dict[str, Any] = {}
        todo = [typename]
        while todo:
            name = todo.pop()
            if name in found or name in self.store.fielddefs:
                continue
            path = find_msg_file(name)
            if path is None:
                where = ", ".join(str(d) for d in share_dirs())
                raise UnknownTypeError(f"no message definition for {name} (searched {where})")
            try:
                parsed = get_types_from_msg(path.read_text(), name)
            except TypesysError as exc:
                raise UnknownTypeError(f"{path}: cannot parse: {exc}") from None
            found.update(parsed)
            todo.extend(n for _, fields in parsed.values() for _, desc in fields for n in _nested(desc))
        self.store.register(found)

    def schema(self, typename: str) -> Schema:
        """The schema of ``typename`` as rosbag2 writes it (``ros2msg`` with dependencies)."""
        self.ensure(typename)
        text, _ = self.store.generate_msgdef(typename, ros_version=2)
        return Schema(typename, "ros2msg", text, self.store.hash_rihs01(typename))

    def deserialize(self, data: bytes | memoryview, typename: str) -> Any:
        """Decode CDR bytes into a rosbags message object."""
        self.ensure(typename)
        return self.store.deserialize_cdr(data, typename)

    def serialize(self, message: Any, typename: str) -> bytes:
        """Encode a rosbags message object as CDR bytes."""
        self.ensure(typename)
        return bytes(self.store.serialize_cdr(message, typename))

    def message_class(self, typename: str) -> Any:
        """The rosbags dataclass of ``typename`` (to build messages in tests and tools)."""
        self.ensure(typename)
        return self.store.types[typename]


@functools.cache
def default_types() -> MessageTypes:
    """The process-wide :class:`MessageTypes`."""
    return MessageTypes()
