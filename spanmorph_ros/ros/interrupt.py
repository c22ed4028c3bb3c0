"""SIGINT and SIGTERM held off while rclpy's native code runs, for the command-line tools.

The ``spanmorph`` tools turn both signals into ``KeyboardInterrupt`` (:mod:`spanmorph_ros.cli`).
Raised while rclpy's C++ code is calling back into Python (a message conversion in a take or a
publish), that exception is lost: pybind11 reports a ``RuntimeError`` ("Unable to convert call
argument '0' to Python object") instead, and ``spanmorph calibrate pots`` exited 1, not 130, in CI.
Inside :func:`deferred_interrupt` the two signals only note themselves; each is delivered again to
the handler that was in place once the block ends, so a tool is interrupted between rclpy calls.
The nodes do not need this: :mod:`spanmorph_ros.ros.runner` never raises from a signal handler.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

__all__ = ["deferred_interrupt", "spin_once"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold SIGINT and SIGTERM for the block; re-raise each caught one at its end (main thread only)."""
    if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
        yield
        return
    caught: list[int] = []

    def note(signum: int, _frame: FrameType | None) -> None:
        caught.append(signum)

    previous = {signum: signal.signal(signum, note) for signum in _SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for number in dict.fromkeys(caught):
            signal.raise_signal(number)  # to the restored handler: KeyboardInterrupt raised here


def spin_once(node: Any, timeout_sec: float) -> None:
    """``rclpy.spin_once(node, timeout_sec=...)`` [s] with the interrupt held until it returns."""
    import rclpy

    with deferred_interrupt():
        rclpy.spin_once(node, timeout_sec=timeout_sec)
