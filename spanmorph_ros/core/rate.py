"""Message rate over a sliding window: the rate the nodes report on /diagnostics.

Plain Python: never imports rclpy. Times are integer nanoseconds on one clock of the caller's
choice (the nodes use the steady clock), rates hertz.
"""

from __future__ import annotations

from collections import deque

__all__ = ["RateMeter"]


class RateMeter:
    """Arrivals within the last ``window`` seconds, and their rate.

    The rate is (n - 1) / (last - first) over the n arrivals in the window: the mean rate between
    them, 0.0 with fewer than two.

    Args:
        window: length of the window [s], > 0.
    """

    def __init__(self, window: float) -> None:
        self.window_ns = 0
        self.window = window
        self._arrivals: deque[int] = deque()

    @property
    def window(self) -> float:
        """Length of the window [s]; may be changed at run time."""
        return self.window_ns * 1e-9

    @window.setter
    def window(self, seconds: float) -> None:
        if not seconds > 0.0:
            raise ValueError(f"window must be > 0 s, got {seconds!r}")
        self.window_ns = int(seconds * 1e9)

    def arrive(self, now: int) -> None:
        """One arrival at ``now`` [ns] (never before the previous one)."""
        self._arrivals.append(now)

    def rate(self, now: int) -> float:
        """The rate [Hz] of the arrivals no older than the window at ``now`` [ns]; older ones are dropped."""
        arrivals = self._arrivals
        while arrivals and now - arrivals[0] > self.window_ns:
            arrivals.popleft()
        if len(arrivals) < 2 or arrivals[-1] == arrivals[0]:
            return 0.0
        return (len(arrivals) - 1) / ((arrivals[-1] - arrivals[0]) * 1e-9)
