"""Write a rosbag2 bag: a folder with ``metadata.yaml`` (version 9) and one or more ``.mcap`` files.

The MCAP files are written with the ``mcap`` library rather than rosbags' writer, because a
recorder needs what that writer lacks: chunks closed on demand (so a SIGKILL loses at most one
flush period), chunk CRCs, publish times beside log times, a choice of zstd/lz4/no compression and
file splitting. The layout is rosbag2's: profile ``ros2``, schemas ``ros2msg`` with dependencies,
messages ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, files named
``<folder>_<i>.mcap``, a metadata.yaml that rosbags and ``ros2 bag info`` read, and in each file
a ``rosbag2`` metadata record holding the same metadata (``serialized_metadata``), written when
the file is opened and again when it is finished, as Jazzy's rosbag2 MCAP plugin does.
Timestamps are integers in ns since the Unix epoch.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import yaml
from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos

from spanmorph_ros.recording.distro import ros_distro
from spanmorph_ros.recording.errors import BagExistsError
from spanmorph_ros.recording.qos import qos_dicts, qos_yaml
from spanmorph_ros.recording.typestore import Schema

METADATA = "metadata.yaml"
METADATA_VERSION = 9
"""The metadata version rosbag2 writes and reads on Jazzy (``BagMetadata::version`` in
rosbag2_storage/bag_metadata.hpp, jazzy branch); also the newest rosbags reads."""
MCAP_METADATA = "rosbag2"  # name of the metadata record; its key is "serialized_metadata"
LIBRARY = "spanmorph_ros"
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when there: 5x faster
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True)
class Topic:
    """One recorded topic: its name, schema and the QoS profiles its publishers offered."""

    name: str
    schema: Schema
    offered_qos: tuple[Qos, ...] = ()
    serialization_format: str = "cdr"

    def channel_metadata(self) -> dict[str, str]:
        """The MCAP channel metadata rosbag2 writes."""
        return {"offered_qos_profiles": qos_yaml(self.offered_qos), "topic_type_hash": self.schema.type_hash}


@dataclass
class FileStats:
    """Message count and log-time range of one file [ns]."""

    name: str
    message_count: int = 0
    start: int = 0
    end: int = 0

    def add(self, log_time: int) -> None:
        """Account for one message logged at ``log_time`` [ns]."""
        if self.message_count == 0 or log_time < self.start:
            self.start = log_time
        self.end = max(self.end, log_time)
        self.message_count += 1


@dataclass
class _OpenFile:
    stats: FileStats
    stream: BinaryIO
    mcap: Writer
    channels: list[int] = field(default_factory=list)
    schema_ids: dict[str, int] = field(default_factory=dict)


class BagWriter:
    """A rosbag2 bag being written. Use as a context manager or call :meth:`close`.

    Args:
        path: the bag folder to create (must not exist).
        compression: MCAP chunk compression, ``zstd``, ``lz4`` or ``none``.
        chunk_size: a chunk is closed when it holds this many bytes [B].
        max_file_size: start a new file when a file reaches this size (checked at each
            :meth:`flush`) [B]; 0: never.
        max_file_duration: start a new file when a message is this much later than the
            file's first message [ns]; 0: never.
        custom_data: string pairs for metadata.yaml's ``custom_data``.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 max_file_size: int = 0, max_file_duration: int = 0,
                 custom_data: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"{self.path} exists already; bags are never overwritten")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r}: allowed {', '.join(_COMPRESSION)}")
        self.path.mkdir(parents=True)
        self._compression = _COMPRESSION[compression]
        self._chunk_size = chunk_size
        self._max_size = max_file_size
        self._max_duration = max_file_duration
        self._custom = dict(custom_data or {})
        self.topics: list[Topic] = []
        self.counts: list[int] = []
        self.files: list[FileStats] = []
        self._file: _OpenFile | None = None
        self._open_file()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}.mcap"
        stream = open(self.path / name, "xb")  # closed in _close_file
        writer = Writer(stream, chunk_size=self._chunk_size, compression=self._compression)
        writer.start(profile="ros2", library=LIBRARY)
        stats = FileStats(name)
        self.files.append(stats)
        self._file = _OpenFile(stats, stream, writer)
        self._add_mcap_metadata()
        for topic in self.topics:
            self._register(topic)

    def _add_mcap_metadata(self) -> None:
        assert self._file is not None
        self._file.mcap.add_metadata(MCAP_METADATA, {"serialized_metadata": _yaml(self._info())})

    def _register(self, topic: Topic) -> None:
        file = self._file
        assert file is not None
        schema = topic.schema
        if schema.name not in file.schema_ids:
            file.schema_ids[schema.name] = file.mcap.register_schema(schema.name, schema.encoding,
                                                                     schema.text.encode())
        file.channels.append(file.mcap.register_channel(
            topic.name, topic.serialization_format, file.schema_ids[schema.name], topic.channel_metadata()))

    def _close_file(self) -> None:
        if self._file is None:
            return
        self._file.mcap.flush()
        self._add_mcap_metadata()
        self._file.mcap.finish()
        self._file.stream.close()
        self._file = None

    def add_topic(self, topic: Topic) -> int:
        """Register a topic; returns the id to pass to :meth:`write`."""
        if self._file is None:
            raise ValueError(f"{self.path}: bag is closed")
        self.topics.append(topic)
        self.counts.append(0)
        self._register(topic)
        return len(self.topics) - 1

    def write(self, topic_id: int, log_time: int, data: bytes, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialized message; times in ns since the epoch, ``sequence`` mod 2^32."""
        file = self._file
        if file is None:
            raise ValueError(f"{self.path}: bag is closed")
        stats = file.stats
        if self._max_duration and stats.message_count and log_time - stats.start >= self._max_duration:
            self.split()
            file = self._file
            assert file is not None
            stats = file.stats
        file.mcap.add_message(file.channels[topic_id], log_time, data,
                              log_time if publish_time is None else publish_time, sequence & 0xFFFFFFFF)
        stats.add(log_time)
        self.counts[topic_id] += 1

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS; split if the file is big enough."""
        if self._file is None:
            return
        self._file.mcap.flush()
        if self._max_size and self._file.stream.tell() >= self._max_size:
            self.split()

    def split(self) -> None:
        """Finish the current file and continue in a new one; metadata.yaml is rewritten."""
        self._close_file()
        self._open_file()
        self._write_metadata()

    def close(self) -> None:
        """Finish the last file and write metadata.yaml (idempotent)."""
        if self._file is None:
            return
        self._close_file()
        if self.files[-1].message_count == 0 and len(self.files) > 1:
            os.unlink(self.path / self.files.pop().name)
        self._write_metadata()

    def counts_by_topic(self) -> dict[str, int]:
        """Messages written per topic name."""
        out: dict[str, int] = {}
        for topic, n in zip(self.topics, self.counts, strict=True):
            out[topic.name] = out.get(topic.name, 0) + n
        return out

    def _info(self) -> dict[str, object]:
        return bag_information(self.topics, self.counts, self.files, self._custom)

    def _write_metadata(self) -> None:
        text = _yaml({"rosbag2_bagfile_information": self._info()})
        tmp = self.path / (METADATA + ".tmp")
        tmp.write_text(text)
        tmp.replace(self.path / METADATA)


def _yaml(data: object) -> str:
    return yaml.dump(data, Dumper=_DUMPER, default_flow_style=False, sort_keys=False)


def _span(files: Sequence[FileStats]) -> tuple[int, int]:
    used = [f for f in files if f.message_count]
    if not used:
        return 0, 0
    start = min(f.start for f in used)
    return start, max(f.end for f in used) - start


def bag_information(topics: Sequence[Topic], counts: Sequence[int], files: Sequence[FileStats],
                    custom_data: dict[str, str] | None = None) -> dict[str, object]:
    """rosbag2's ``BagMetadata`` (version :data:`METADATA_VERSION`, storage ``mcap``): the fields
    and their order as Jazzy's rosbag2_storage/yaml.hpp encodes them."""
    start, duration = _span(files)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.schema.name,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": qos_dicts(t.offered_qos),
                                "type_description_hash": t.schema.type_hash},
             "message_count": n}
            for t, n in zip(topics, counts, strict=True)],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.name for f in files],
        "files": [{"path": f.name,
                   "starting_time": {"nanoseconds_since_epoch": f.start},
                   "duration": {"nanoseconds": f.end - f.start},
                   "message_count": f.message_count} for f in files],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ros_distro(),
    }
