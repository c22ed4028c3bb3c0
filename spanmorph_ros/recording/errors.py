"""Typed errors of the recording package; each message is one line that names the path or topic."""

from __future__ import annotations

__all__ = ["BagError", "BagExistsError", "BagFormatError", "BagNotFoundError", "BagOutputError",
           "BagWriteError", "PlaybackError", "UnknownTopicError", "UnknownTypeError"]


class BagError(Exception):
    """Base class: a bag cannot be written, read or replayed as asked."""


class BagNotFoundError(BagError):
    """The path does not exist, or a folder holds no metadata.yaml / .mcap file."""


class BagExistsError(BagError):
    """The output path exists already; bags are never overwritten."""


class BagOutputError(BagError):
    """The output bag cannot be created there (a bad path, a file in the way, no space)."""


class BagWriteError(BagError):
    """Writing failed after the bag was opened (a full disk, an I/O error).

    ``reason`` is the OS error; ``closed`` says whether what was written before is closed and
    listed in metadata.yaml.
    """

    def __init__(self, message: str, reason: str, closed: bool) -> None:
        super().__init__(message)
        self.reason = reason
        self.closed = closed


class BagFormatError(BagError):
    """A file is not a readable rosbag2/MCAP bag (corrupt, truncated, wrong format)."""


class UnknownTopicError(BagError):
    """A topic named on the command line is not in the bag."""


class UnknownTypeError(BagError):
    """No message definition is known for a message type."""


class PlaybackError(BagError):
    """A replay is refused as asked (a start beyond the end, control topics into a live rig, ...)."""
