"""Single-key input for the player (space pauses and resumes), only when stdin is a terminal.

When stdin is not a tty (a pipe, /dev/null, a test harness) :meth:`Keys.wait` is a plain sleep
and no terminal mode is touched. On a tty the terminal is put in cbreak mode for the duration
and restored on exit, also after Ctrl-C.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from typing import IO, Any

__all__ = ["Keys"]


class Keys:
    """Context manager: ``wait(seconds)`` sleeps, returning early with any keys pressed."""

    def __init__(self, stream: IO[str] | None = None) -> None:
        self._stream = sys.stdin if stream is None else stream
        self._fd: int | None = None
        self._saved: list[Any] | None = None

    @property
    def interactive(self) -> bool:
        """True if keys are read (stdin is a terminal)."""
        return self._fd is not None

    def __enter__(self) -> Keys:
        try:
            fd = self._stream.fileno()
        except (AttributeError, ValueError, OSError):
            return self
        if os.isatty(fd):
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None and self._saved is not None:
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
        self._fd = None

    def wait(self, seconds: float | None) -> str:
        """Wait up to ``seconds`` (None: until a key); return the keys read ("" on timeout)."""
        if self._fd is None:
            if seconds is None:
                raise ValueError("waiting for a key needs an interactive terminal")
            if seconds > 0:
                time.sleep(seconds)
            return ""
        ready, _, _ = select.select([self._fd], [], [], None if seconds is None else max(seconds, 0.0))
        return os.read(self._fd, 64).decode(errors="replace") if ready else ""
