"""The player's clock: recorded log times mapped onto an absolute wall-clock schedule.

``deadline(t) = origin_wall + (t - origin_bag) / rate``. Every message is due at a deadline
computed from its own log time, never from the previous sleep, so timing errors do not
accumulate. Pausing holds the bag time; resuming moves the origin by the time spent paused.
All times are integers in ns (wall: :func:`time.monotonic_ns`; bag: the recorded log times).
"""

from __future__ import annotations

__all__ = ["PlaybackClock"]


class PlaybackClock:
    """Maps bag time onto monotonic wall time at a fixed ``rate`` (> 0), with pause/resume."""

    def __init__(self, bag_start: int, rate: float, now: int) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate!r}")
        self.rate = rate
        self._origin_bag = bag_start
        self._origin_wall = now
        self._paused_at: int | None = None

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self._paused_at is not None

    def deadline(self, bag_time: int) -> int:
        """Wall time [ns] at which the message logged at ``bag_time`` is due (while playing)."""
        return self._origin_wall + round((bag_time - self._origin_bag) / self.rate)

    def bag_time(self, now: int) -> int:
        """The bag time [ns] being played at wall time ``now`` (held while paused)."""
        at = self._paused_at if self._paused_at is not None else now
        return self._origin_bag + round((at - self._origin_wall) * self.rate)

    def pause(self, now: int) -> None:
        """Hold the bag time at its value at ``now`` (no effect if paused)."""
        if self._paused_at is None:
            self._paused_at = now

    def resume(self, now: int) -> None:
        """Continue from the held bag time (no effect if playing)."""
        if self._paused_at is not None:
            self._origin_wall += now - self._paused_at
            self._paused_at = None

    def restart(self, bag_start: int, now: int) -> None:
        """Start the schedule again: ``bag_start`` is due at ``now`` (for --loop)."""
        self._origin_bag = bag_start
        self._origin_wall = now
        if self._paused_at is not None:
            self._paused_at = now
