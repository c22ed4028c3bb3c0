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

Write errors (a full disk, an I/O error): files are written unbuffered, one complete record group
per ``write``, so the end of the last complete write is known. On an ``OSError`` the writer
releases its space reserve (``reserve`` bytes held in ``.reserve`` in the bag folder), cuts the
open file back to that end, reads it back (intact chunks only) and ends it with the summary of
what it holds (or, without room for that, a footer alone), writes metadata.yaml with those counts
and raises :class:`BagWriteError`. The bag then holds exactly what metadata.yaml lists; later
writes raise the same error, flush and close do nothing.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Concatenate, ParamSpec, TypeVar

import yaml
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer
from rosbags.interfaces import Qos

from spanmorph_ros.recording.distro import ros_distro
from spanmorph_ros.recording.errors import BagExistsError, BagOutputError, BagWriteError
from spanmorph_ros.recording.qos import qos_dicts, qos_yaml
from spanmorph_ros.recording.scan import FileScan, scan_file
from spanmorph_ros.recording.typestore import Schema

__all__ = ["LIBRARY", "MCAP_METADATA", "METADATA", "METADATA_VERSION", "P", "RESERVE", "BagWriter",
           "FileStats", "Topic", "bag_information", "end_file"]

P = ParamSpec("P")
R = TypeVar("R")

METADATA = "metadata.yaml"
RESERVE = ".reserve"
"""Space reserve in the bag folder while it is written; released on a write error, removed at close."""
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


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class _File:
    """An unbuffered output file that knows where its last complete write ended [B].

    mcap's writer hands over whole records in every ``write``, so that end is a record boundary.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.good = 0

    def write(self, data: bytes) -> int:
        """Write all of ``data``; ``good`` moves only once it is all written."""
        _write_all(self.fd, data)
        self.good += len(data)
        return len(data)

    def tell(self) -> int:
        """Bytes completely written."""
        return self.good

    def flush(self) -> None:
        """Nothing is buffered: every write goes to the OS at once."""

    def close(self) -> None:
        """Close the file descriptor (idempotent)."""
        fd, self.fd = self.fd, -1
        if fd >= 0:
            os.close(fd)


def _ending(scan: FileScan | None, data_end: int) -> bytes:
    """DataEnd at byte ``data_end``, then the summary of what ``scan`` found (None: no summary),
    the footer and the magic: what mcap's ``Writer.finish`` writes."""
    builder = RecordBuilder()
    DataEnd(0).write(builder)
    head = builder.end()
    summary_start = data_end + len(head)
    offsets: list[SummaryOffset] = []
    if scan is not None:
        stats = Statistics(message_count=scan.message_count, schema_count=len(scan.schemas),
                           channel_count=len(scan.channels), attachment_count=0,
                           metadata_count=len(scan.metadata), chunk_count=len(scan.index),
                           message_start_time=scan.first, message_end_time=scan.last,
                           channel_message_counts=dict(scan.counts))
        for opcode, records in ((Opcode.SCHEMA, [scan.schemas[k] for k in sorted(scan.schemas)]),
                                (Opcode.CHANNEL, [scan.channels[k] for k in sorted(scan.channels)]),
                                (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, scan.index),
                                (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, scan.metadata)):
            start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(opcode, summary_start + start, builder.count - start))
        offsets_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
    summary = builder.end()
    at = (summary_start, offsets_start) if summary else (0, 0)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, *at), zlib.crc32(summary)) if summary else 0
    Footer(summary_start=at[0], summary_offset_start=at[1], summary_crc=crc).write(builder)
    return head + summary + builder.end() + MCAP0_MAGIC


def _append(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        _write_all(fd, data)
    finally:
        os.close(fd)


def end_file(path: Path, end: int) -> tuple[FileScan | None, bool]:
    """Cut ``path`` back to ``end`` [B] (a record boundary) and finish it as the writer would have.

    A last chunk without its message indexes is cut off (readers find messages by them), and so is
    a DataEnd found (a failed finish) with what follows it. The summary is rebuilt from what the
    file holds; without room for it the file ends with a footer alone (valid MCAP without index).
    Returns the scan of the file (None, and the file is removed, if not even its header is
    complete) and whether the summary was written.
    """
    os.truncate(path, end)
    scan = scan_file(path)
    if scan.index and not scan.index[-1].message_index_offsets:  # its indexes were not written
        os.truncate(path, scan.index[-1].chunk_start_offset)
        scan = scan_file(path)
    cut = scan.data_end or scan.good_end
    if not cut:
        path.unlink()
        return None, False
    os.truncate(path, cut)
    try:
        _append(path, _ending(scan, cut))
        return scan, True
    except OSError:
        os.truncate(path, cut)
        _append(path, _ending(None, cut))
        return scan, False


_Method = Callable[Concatenate["BagWriter", P], R]


def _closes_on_write_error(method: _Method[P, R]) -> _Method[P, R]:
    """Turn an ``OSError`` of ``method`` into closing the bag and :class:`BagWriteError`."""
    @functools.wraps(method)
    def guarded(self: BagWriter, *args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return method(self, *args, **kwargs)
        except OSError as exc:
            raise self._fail(exc) from None
    return guarded


@dataclass
class _OpenFile:
    stats: FileStats
    stream: _File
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
        reserve: disk space held in the bag folder until a write error or the close [B]; it makes
            room for ending the file and writing metadata.yaml on a full disk.

    Raises:
        BagExistsError: ``path`` exists.
        BagOutputError: the bag cannot be created there (nothing is left behind).
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 max_file_size: int = 0, max_file_duration: int = 0,
                 custom_data: dict[str, str] | None = None, reserve: int = 0) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r}: allowed {', '.join(_COMPRESSION)}")
        self._compression = _COMPRESSION[compression]
        self._chunk_size = chunk_size
        self._max_size = max_file_size
        self._max_duration = max_file_duration
        self._custom = dict(custom_data or {})
        self.topics: list[Topic] = []
        self.counts: list[int] = []
        self._counts_before: list[int] = []  # per topic, in the files before the open one
        self.files: list[FileStats] = []
        self._file: _OpenFile | None = None
        self._reserve: Path | None = None
        self.error: BagWriteError | None = None
        try:
            self.path.mkdir(parents=True)
        except FileExistsError:
            raise BagExistsError(f"{self.path} exists already; bags are never overwritten") from None
        except OSError as exc:
            raise BagOutputError(f"{self.path}: cannot create the bag folder: {exc.strerror}") from None
        try:
            if reserve:
                self._hold_reserve(reserve)
            self._open_file()
        except OSError as exc:
            if self._file is not None:
                self._file.stream.close()
            shutil.rmtree(self.path, ignore_errors=True)
            raise BagOutputError(f"{self.path}: cannot create the bag: {exc.strerror}") from None

    def _hold_reserve(self, size: int) -> None:
        self._reserve = self.path / RESERVE
        fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            os.posix_fallocate(fd, 0, size)
        finally:
            os.close(fd)

    def _release_reserve(self) -> None:
        reserve, self._reserve = self._reserve, None
        if reserve is not None:
            reserve.unlink(missing_ok=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self.files)}.mcap"
        stream = _File(self.path / name)  # closed in _close_file
        stats = FileStats(name)
        self.files.append(stats)
        self._counts_before = list(self.counts)
        # mcap's Writer annotates a full IO but calls only write, tell and flush, which _File has;
        # _File derives from no io class on purpose (a RawIOBase would get a BufferedWriter).
        mcap = Writer(stream, chunk_size=self._chunk_size,  # type: ignore[arg-type]
                      compression=self._compression)
        self._file = _OpenFile(stats, stream, mcap)
        self._file.mcap.start(profile="ros2", library=LIBRARY)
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

    def _current(self) -> _OpenFile:
        if self._file is None:
            raise self.error or ValueError(f"{self.path}: bag is closed")
        return self._file

    @_closes_on_write_error
    def add_topic(self, topic: Topic) -> int:
        """Register a topic; returns the id to pass to :meth:`write`."""
        self._current()
        self.topics.append(topic)
        self.counts.append(0)
        self._register(topic)
        return len(self.topics) - 1

    def write(self, topic_id: int, log_time: int, data: bytes, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialized message; times in ns since the epoch, ``sequence`` mod 2^32."""
        file = self._current()
        stats = file.stats
        if self._max_duration and stats.message_count and log_time - stats.start >= self._max_duration:
            self.split()
            file = self._current()
            stats = file.stats
        try:  # inline rather than _closes_on_write_error: this is the per-message path
            file.mcap.add_message(file.channels[topic_id], log_time, data,
                                  log_time if publish_time is None else publish_time, sequence & 0xFFFFFFFF)
        except OSError as exc:
            raise self._fail(exc) from None
        stats.add(log_time)
        self.counts[topic_id] += 1

    @_closes_on_write_error
    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS; split if the file is big enough."""
        if self._file is None:
            return
        self._file.mcap.flush()
        if self._max_size and self._file.stream.tell() >= self._max_size:
            self.split()

    @_closes_on_write_error
    def split(self) -> None:
        """Finish the current file and continue in a new one; metadata.yaml is rewritten."""
        self._current()
        self._close_file()
        self._open_file()
        self._write_metadata()

    @_closes_on_write_error
    def close(self) -> None:
        """Finish the last file and write metadata.yaml (idempotent; nothing to do after a write error)."""
        if self._file is None:
            return
        self._close_file()
        if self.files[-1].message_count == 0 and len(self.files) > 1:
            os.unlink(self.path / self.files.pop().name)
        self._write_metadata()
        self._release_reserve()

    def _fail(self, exc: OSError) -> BagWriteError:
        """End the open file where its last complete write ended, write metadata.yaml with what the
        files hold and return the error (also kept in :attr:`error`)."""
        if self.error is not None:
            return self.error
        self._release_reserve()  # room for the footer and metadata.yaml
        file, self._file = self._file, None
        reason = str(exc)
        indexed = True
        try:
            if file is not None:
                with contextlib.suppress(OSError):
                    file.stream.close()
                scan, indexed = end_file(file.stream.path, file.stream.good)
                self._count_file(file, scan)
            self._write_metadata()
        except OSError as late:
            self.error = BagWriteError(
                f"{self.path}: write error: {reason}; could not close the bag ({late}): run "
                f"`spanmorph bag recover {self.path}` where there is space", reason, closed=False)
        else:
            unindexed = "" if indexed else (f", its last file without index (no room; `spanmorph bag recover "
                                            f"{self.path}` where there is space rebuilds it)")
            self.error = BagWriteError(f"{self.path}: write error: {reason}; bag closed with "
                                       f"{sum(self.counts)} messages{unindexed}", reason, closed=True)
        return self.error

    def _count_file(self, file: _OpenFile, scan: FileScan | None) -> None:
        """Set the counts of the open file to what ``scan`` found in it (None: the file is gone)."""
        counts = self._counts_before + [0] * (len(self.topics) - len(self._counts_before))
        if scan is None:
            self.files.remove(file.stats)
        else:
            topic_of = {channel: topic_id for topic_id, channel in enumerate(file.channels)}
            for channel, n in scan.counts.items():
                counts[topic_of[channel]] += n
            stats = file.stats
            stats.message_count, stats.start, stats.end = scan.message_count, scan.first, scan.last
        self.counts = counts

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
        try:
            tmp.write_text(text)
            tmp.replace(self.path / METADATA)
        except OSError:
            tmp.unlink(missing_ok=True)
            raise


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
