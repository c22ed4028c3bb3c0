"""``bag recover``: rewrite what is intact in a killed (or damaged) recording into a new bag.

The input (a bag folder, with or without metadata.yaml, or one .mcap file) is only read. Every
complete chunk whose CRC matches is copied message by message (log time, publish time, sequence
and bytes unchanged) into a fresh bag whose summary, indexes and metadata.yaml are regenerated.
A recorder that closes a chunk every ``flush_period`` loses at most that much to a SIGKILL.
Input files map one to one onto output files.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message
from mcap.records import Schema as McapSchema
from rosbags.rosbag2.metadata import parse_qos

from spanmorph_ros.recording.errors import BagExistsError, BagFormatError, BagNotFoundError, BagWriteError
from spanmorph_ros.recording.scan import FileScan, scan_file
from spanmorph_ros.recording.typestore import Schema
from spanmorph_ros.recording.writer import BagWriter, Topic

__all__ = ["RecoverReport", "default_output", "input_files", "recover"]


@dataclass
class RecoverReport:
    """What was recovered; times in ns."""

    output: Path
    files: list[FileScan] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def message_count(self) -> int:
        """Messages written to the output."""
        return sum(self.counts.values())

    def lines(self) -> list[str]:
        """A human summary, one line per input file and per topic."""
        out = []
        for scan in self.files:
            what = scan.stopped or "complete"
            bad = f", {len(scan.bad_chunks)} damaged chunks skipped" if scan.bad_chunks else ""
            out.append(f"{scan.path.name}: {scan.message_count} messages in {scan.chunks} chunks "
                       f"({what}){bad}")
        out += [f"  {topic}: {n}" for topic, n in sorted(self.counts.items())]
        out.append(f"wrote {self.message_count} messages to {self.output}")
        return out


def _index(path: Path) -> int:
    match = re.search(r"_(\d+)$", path.stem)
    return int(match.group(1)) if match else 0


def input_files(path: Path) -> list[Path]:
    """The .mcap files of ``path`` in recording order (split index)."""
    if not os.path.exists(path):  # False also for a name too long to look up
        raise BagNotFoundError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagFormatError(f"{path}: not an .mcap file")
        return [path]
    files = sorted(path.glob("*.mcap"), key=lambda p: (_index(p), p.name))
    if not files:
        raise BagNotFoundError(f"{path}: no .mcap file to recover")
    return files


def default_output(path: Path) -> Path:
    """``NAME.recovered`` beside the input folder (or beside the .mcap file, named after its stem)."""
    base = path.stem if path.is_file() else path.name
    return path.parent / f"{base}.recovered"


class _Copier:
    """Maps (channel metadata, schema) of the input onto topics of the output bag."""

    def __init__(self, writer: BagWriter) -> None:
        self.writer = writer
        self._ids: dict[tuple[str, str, str, str], int] = {}

    def __call__(self, channel: Channel, schema: McapSchema | None, message: Message) -> None:
        name = schema.name if schema else ""
        qos = channel.metadata.get("offered_qos_profiles", "")
        key = (channel.topic, name, qos, channel.message_encoding)
        topic_id = self._ids.get(key)
        if topic_id is None:
            text = schema.data.decode() if schema else ""
            found = Schema(name, schema.encoding if schema else "", text,
                           channel.metadata.get("topic_type_hash", ""))
            topic_id = self.writer.add_topic(Topic(channel.topic, found, tuple(parse_qos(qos)),
                                                   channel.message_encoding))
            self._ids[key] = topic_id
        self.writer.write(topic_id, message.log_time, message.data, message.publish_time, message.sequence)


def recover(path: str | Path, output: str | Path | None = None, *,
            compression: str = "zstd") -> RecoverReport:
    """Recover ``path`` into ``output`` (default :func:`default_output`); the input is not modified.

    Raises:
        BagWriteError: writing the output failed (it is removed).
    """
    path = Path(path)
    files = input_files(path)
    out = Path(output) if output is not None else default_output(path)
    if os.path.lexists(out):
        raise BagExistsError(f"{out} exists already; choose another output with -o")
    if out.resolve() == path.resolve() or path.resolve() in out.resolve().parents:
        raise BagExistsError(f"{out}: the output must not be inside the input")
    report = RecoverReport(out)
    writer = BagWriter(out, compression=compression, custom_data={"recovered_from": str(path)})
    try:
        copier = _Copier(writer)
        for i, file in enumerate(files):
            if i:
                writer.split()
            report.files.append(scan_file(file, copier))
        writer.close()
    except BagWriteError as exc:
        shutil.rmtree(out, ignore_errors=True)
        raise BagWriteError(f"{out}: write error: {exc.reason}; the incomplete output was removed",
                            exc.reason, closed=False) from None
    except BaseException:
        writer.close()
        shutil.rmtree(out, ignore_errors=True)
        raise
    report.counts = writer.counts_by_topic()
    if report.message_count == 0:
        shutil.rmtree(out, ignore_errors=True)
        why = "; ".join(s.stopped or "no messages" for s in report.files)
        raise BagFormatError(f"{path}: nothing recoverable ({why})")
    return report

