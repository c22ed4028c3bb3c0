"""``bag verify``: the checks of ``mcap doctor`` that matter for a recording, plus metadata.yaml and loss.

Per file: magic, header and footer present; every chunk complete, decompressible and matching its
CRC; the summary CRC; the summary's statistics (message count, per-channel counts, chunk count)
and chunk indexes agree with what the chunks hold; a file without summary (valid MCAP, but
readers must scan it, and rosbags then needs its messages in time order) is reported. Per bag:
metadata.yaml's version is one rosbag2 reads, and its per-topic and per-file message counts agree
with the files. A single file that does not start with the MCAP magic is not a bag
(:class:`~spanmorph_ros.recording.errors.BagFormatError`).

Loss: the recorder stores each message's publication sequence number (per publisher, +1 per
publish). On a topic with one publisher, a jump in that number between the first and the last
recorded message is a message the recording lost; it is reported as a problem. Topics whose
numbers repeat or go back (several publishers, a restarted publisher) or are all 0 (bags from
other recorders) are not judged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.records import Channel, Message, Schema
from mcap.writer import MCAP0_MAGIC

from spanmorph_ros.recording.errors import BagFormatError
from spanmorph_ros.recording.reader import one_line, resolve
from spanmorph_ros.recording.scan import FileScan, scan_file
from spanmorph_ros.recording.writer import METADATA, METADATA_VERSION

__all__ = ["Sequence", "VerifyReport", "check_file", "verify"]


@dataclass
class Sequence:
    """Publication sequence numbers seen on one topic."""

    first: int = 0
    last: int = 0
    count: int = 0
    missing: int = 0
    disordered: bool = False

    def add(self, seq: int) -> None:
        """Account for the next recorded message."""
        if self.count and seq <= self.last:
            self.disordered = True
        elif self.count:
            self.missing += seq - self.last - 1
        else:
            self.first = seq
        self.last = max(self.last, seq)
        self.count += 1

    @property
    def judged(self) -> bool:
        """True if the numbers can tell loss (one publisher, numbers present)."""
        return not self.disordered and self.first > 0


class _Sequences(dict[str, Sequence]):
    def __call__(self, channel: Channel, schema: Schema | None, message: Message) -> None:
        self.setdefault(channel.topic, Sequence()).add(message.sequence)


@dataclass
class VerifyReport:
    """Problems found (none: the bag is sound) and the counts the check read."""

    problems: list[str] = field(default_factory=list)
    files: list[FileScan] = field(default_factory=list)
    sequences: dict[str, Sequence] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True if no problem was found."""
        return not self.problems

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic over all files."""
        out: dict[str, int] = {}
        for scan in self.files:
            for topic, n in scan.topic_counts().items():
                out[topic] = out.get(topic, 0) + n
        return out


def check_file(scan: FileScan) -> list[str]:
    """The problems of one scanned file."""
    name = scan.path.name
    problems = [f"{name}: {scan.stopped}"] if scan.stopped else []
    problems += [f"{name}: {b}" for b in scan.bad_chunks]
    if scan.orphans:
        problems.append(f"{name}: {scan.orphans} messages on undefined channels")
    if scan.footer is None:
        return problems + [f"{name}: no footer (not closed)"]
    if not scan.footer.summary_start:
        return problems + [f"{name}: no summary (unindexed; `spanmorph bag recover` writes an indexed copy)"]
    if not scan.summary_crc_ok():
        problems.append(f"{name}: summary CRC mismatch")
    stats = scan.statistics
    if stats is None:
        return problems + [f"{name}: no statistics in the summary"]
    if stats.message_count != scan.message_count:
        problems.append(f"{name}: statistics say {stats.message_count} messages, "
                        f"chunks hold {scan.message_count}")
    for cid, n in sorted(stats.channel_message_counts.items()):
        if scan.counts.get(cid, 0) != n:
            topic = scan.channels[cid].topic if cid in scan.channels else f"channel {cid}"
            problems.append(f"{name}: {topic}: statistics say {n}, chunks hold {scan.counts.get(cid, 0)}")
    total = scan.chunks + len(scan.bad_chunks)
    if stats.chunk_count != total or scan.chunk_indexes != total:
        problems.append(f"{name}: {total} chunks, statistics say {stats.chunk_count}, "
                        f"{scan.chunk_indexes} chunk indexes")
    return problems


@dataclass(frozen=True)
class _Listed:
    version: int
    files: list[str]
    topics: dict[str, int]
    per_file: dict[str, int]
    total: int


def _listed(path: Path) -> _Listed:
    """What metadata.yaml claims."""
    try:
        meta = yaml.safe_load((path / METADATA).read_text())["rosbag2_bagfile_information"]
        return _Listed(int(meta["version"]), [Path(str(f)).name for f in meta["relative_file_paths"]],
                       {str(t["topic_metadata"]["name"]): int(t["message_count"])
                        for t in meta["topics_with_message_count"]},
                       {Path(str(f["path"])).name: int(f["message_count"]) for f in meta.get("files") or []},
                       int(meta["message_count"]))
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagFormatError(f"{path / METADATA}: unreadable: {type(exc).__name__}: {one_line(exc)}"
                             ) from None


def _loss(sequences: dict[str, Sequence]) -> list[str]:
    return [f"loss: {topic}: {s.missing} of {s.count + s.missing} messages missing "
            f"(publisher sequence {s.first}..{s.last})"
            for topic, s in sorted(sequences.items()) if s.judged and s.missing]


def verify(path: str | Path) -> VerifyReport:
    """Check a bag folder (with metadata.yaml) or one .mcap file."""
    path = resolve(path)
    sequences = _Sequences()
    report = VerifyReport(sequences=sequences)
    if path.is_file():
        with open(path, "rb") as f:
            if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
                raise BagFormatError(f"{path}: not an MCAP file (no MCAP magic at its start)")
        report.files.append(scan_file(path, sequences))
        report.problems += check_file(report.files[0]) + _loss(sequences)
        return report
    listed = _listed(path)
    if not 1 <= listed.version <= METADATA_VERSION:
        report.problems.append(f"{METADATA}: version {listed.version}: rosbag2 reads 1..{METADATA_VERSION}")
    for name in listed.files:
        if not (path / name).is_file():
            report.problems.append(f"{name}: listed in {METADATA} but missing")
            continue
        scan = scan_file(path / name, sequences)
        report.files.append(scan)
        report.problems += check_file(scan)
    report.problems += _loss(sequences)
    found = report.topic_counts()
    for topic in sorted(set(listed.topics) | set(found)):
        if listed.topics.get(topic, 0) != found.get(topic, 0):
            report.problems.append(f"{METADATA}: {topic}: says {listed.topics.get(topic, 0)}, files hold "
                                   f"{found.get(topic, 0)}")
    for scan in report.files:
        claimed = listed.per_file.get(scan.path.name, scan.message_count)
        if claimed != scan.message_count:
            report.problems.append(f"{METADATA}: {scan.path.name}: says {claimed}, "
                                   f"file holds {scan.message_count}")
    if listed.total != sum(found.values()):
        report.problems.append(f"{METADATA}: says {listed.total} messages, files hold {sum(found.values())}")
    return report
