"""A tolerant front-to-back pass over one MCAP file, chunk by chunk (no index needed).

Used by ``bag verify`` (CRC and count checks), ``bag recover`` (rewrite what is intact) and the
writer after a write error (the summary of what a file holds). A chunk counts only if it is
complete, decompresses and matches its CRC; its messages are handed over all at once, so a
truncated or damaged chunk contributes nothing. The pass also collects what a summary indexes:
the intact chunks of the data section with their message indexes, and the metadata records.
Reading stops at the footer, or at the first record that is cut short (a recording that was killed).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

__all__ = ["FileScan", "OnMessage", "scan_file"]

OnMessage = Callable[[Channel, Schema | None, Message], None]
_FOOTER_AND_MAGIC = 1 + 8 + 20 + 8


@dataclass
class FileScan:
    """What a pass over one file found. Times in ns; offsets in bytes."""

    path: Path
    size: int = 0
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)  # messages per channel id, intact data only
    chunks: int = 0  # intact chunks
    bad_chunks: list[str] = field(default_factory=list)
    orphans: int = 0  # messages naming a channel that was never defined
    statistics: Statistics | None = None
    chunk_indexes: int = 0
    footer: Footer | None = None
    stopped: str = ""  # why the pass ended before the footer ("" if it reached it)
    good_end: int = 0  # offset after the last complete record
    data_end: int = 0  # offset of the DataEnd record (0: none)
    index: list[ChunkIndex] = field(default_factory=list)  # the intact chunks of the data section
    metadata: list[MetadataIndex] = field(default_factory=list)  # metadata records of the data section
    message_count: int = 0  # messages in intact chunks
    first: int = 0
    last: int = 0

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic name."""
        out: dict[str, int] = {}
        for cid, n in self.counts.items():
            topic = self.channels[cid].topic
            out[topic] = out.get(topic, 0) + n
        return out

    def summary_crc_ok(self) -> bool:
        """True if the footer's summary CRC is absent (0) or matches the summary bytes."""
        if self.footer is None or not self.footer.summary_crc or not self.footer.summary_start:
            return True
        with open(self.path, "rb") as f:
            f.seek(self.footer.summary_start)
            covered = f.read(self.size - _FOOTER_AND_MAGIC + 1 + 8 + 16 - self.footer.summary_start)
        return zlib.crc32(covered) == self.footer.summary_crc


def scan_file(path: str | Path, on_message: OnMessage | None = None) -> FileScan:
    """Read ``path`` from the front; call ``on_message`` for every message of every intact chunk."""
    path = Path(path)
    scan = FileScan(path, size=path.stat().st_size)
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=max(scan.size, 1))
        records = reader.records
        current: ChunkIndex | None = None  # the intact chunk the message indexes that follow belong to
        while True:
            try:
                record = next(records, None)
            except (McapError, ValueError, struct.error) as exc:
                left = scan.size - scan.good_end
                if isinstance(exc, (EndOfFile, struct.error)):  # a short read inside a record
                    why = "not closed" if left == 0 else f"the last {left} bytes are an incomplete record"
                else:
                    why = f"unreadable from byte {scan.good_end} on ({left} bytes): {exc}"
                scan.stopped = why
                return scan
            if record is None:
                return scan
            start = scan.good_end
            scan.good_end = f.tell()
            if isinstance(record, MessageIndex) and current is not None:
                current.message_index_offsets[record.channel_id] = start
                chunk_end = current.chunk_start_offset + current.chunk_length
                current.message_index_length = scan.good_end - chunk_end
                continue
            current = None
            if isinstance(record, Chunk):
                current = _take_chunk(scan, record, start, scan.good_end - start, on_message)
            elif isinstance(record, DataEnd):
                scan.data_end = start
            elif isinstance(record, Metadata) and not scan.data_end:
                scan.metadata.append(MetadataIndex(start, scan.good_end - start, record.name))
            else:
                _take(scan, record, on_message)


def _take_chunk(scan: FileScan, chunk: Chunk, offset: int, length: int,
                on_message: OnMessage | None) -> ChunkIndex | None:
    """Take the messages of an intact chunk; return its index entry (None if it is damaged)."""
    try:
        inner = breakup_chunk(chunk, validate_crc=True)
    except (CRCValidationError, McapError, ValueError, RuntimeError, struct.error,
            zstandard.ZstdError) as exc:
        scan.bad_chunks.append(f"chunk at byte {offset}: {type(exc).__name__}: {exc}")
        return None
    scan.chunks += 1
    for record in inner:
        _take(scan, record, on_message)
    index = ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                       chunk_start_offset=offset, chunk_length=length, message_index_offsets={},
                       message_index_length=0, compression=chunk.compression, compressed_size=len(chunk.data),
                       uncompressed_size=chunk.uncompressed_size)
    if not scan.data_end:
        scan.index.append(index)
    return index


def _take(scan: FileScan, record: object, on_message: OnMessage | None) -> None:
    if isinstance(record, Message):
        channel = scan.channels.get(record.channel_id)
        if channel is None:
            scan.orphans += 1
            return
        scan.counts[record.channel_id] = scan.counts.get(record.channel_id, 0) + 1
        scan.message_count += 1
        if scan.message_count == 1 or record.log_time < scan.first:
            scan.first = record.log_time
        scan.last = max(scan.last, record.log_time)
        if on_message is not None:
            on_message(channel, scan.schemas.get(channel.schema_id), record)
    elif isinstance(record, Schema):
        scan.schemas.setdefault(record.id, record)
    elif isinstance(record, Channel):
        scan.channels.setdefault(record.id, record)
    elif isinstance(record, Statistics):
        scan.statistics = record
    elif isinstance(record, ChunkIndex):
        scan.chunk_indexes += 1
    elif isinstance(record, Footer):
        scan.footer = record
