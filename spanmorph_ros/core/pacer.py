"""Pacing of a free-running simulation: how many plant steps are due on a wall-clock schedule.

valve_driver's sim backend without lockstep steps its plant on a schedule: one step of
``period_ns`` of simulated time per ``period_ns / factor`` of wall time (``factor`` simulated
seconds per wall second: ``sim.real_time_factor`` with /clock, else 1), counted from the start of
the schedule. The node wakes on a steady-clock timer of that wall period, asks :meth:`Pacer.due`
how many steps the schedule wants by now and takes them. A late wake-up is caught up, at most
``max_catch_up`` steps at once; a longer backlog is dropped and the schedule restarts from that
wake-up (the simulation then runs behind real time). A clock that goes back takes no steps until
it is past the schedule again.

Times are integer nanoseconds on one monotonic clock of the caller's choice (the node: the ROS
steady clock); the step period is integer nanoseconds of simulated time. Plain Python: never
imports rclpy.
"""

from __future__ import annotations

__all__ = ["MAX_CATCH_UP", "Pacer"]

MAX_CATCH_UP = 10
"""Default most steps one :meth:`Pacer.due` call hands out to catch up with the schedule; a larger
backlog is dropped (the simulation then runs behind real time)."""


class Pacer:
    """The steps due on a fixed wall-clock schedule, with a bounded catch-up.

    The schedule starts at :meth:`start`: ``(now, steps)``, the wall time [ns] and the steps taken
    then. At a later ``now`` the schedule wants ``round((now - start) * factor / period_ns)`` steps
    beyond those; :meth:`due` returns that minus the steps taken since, never below 0 and at most
    ``max_catch_up``. Steps handed out but not taken (the caller stopped early) stay due.

    Args:
        period_ns: simulated time of one step [ns], > 0.
        max_catch_up: most steps one :meth:`due` call hands out, >= 1.
    """

    def __init__(self, period_ns: int, max_catch_up: int = MAX_CATCH_UP) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns!r}")
        if max_catch_up < 1:
            raise ValueError(f"max_catch_up must be >= 1, got {max_catch_up!r}")
        self.period_ns = period_ns
        self.max_catch_up = max_catch_up
        self.factor = 1.0
        self._anchor = (0, 0)  # (wall ns, steps taken) at the start of the schedule

    @property
    def wall_period(self) -> float:
        """Wall time of one step [s]: ``period_ns`` / ``factor`` (the period of the caller's timer)."""
        return self.period_ns * 1e-9 / self.factor

    def start(self, now: int, steps: int, factor: float = 1.0) -> None:
        """(Re)start the schedule at ``now`` [ns] with ``steps`` taken so far, at ``factor`` simulated
        seconds per wall second (> 0); nothing of an earlier schedule stays due.

        Raises:
            ValueError: ``factor`` is not > 0.
        """
        if not factor > 0.0:
            raise ValueError(f"factor must be > 0, got {factor!r}")
        self.factor = factor
        self._anchor = (now, steps)

    def due(self, now: int, steps: int) -> int:
        """The steps to take at ``now`` [ns], ``steps`` having been taken so far (the caller's count).

        More than ``max_catch_up`` behind: ``max_catch_up``, and the schedule restarts at ``now`` as
        if they had been taken (the rest of the backlog is dropped).
        """
        wall0, steps0 = self._anchor
        due = round((now - wall0) * self.factor / self.period_ns) - (steps - steps0)
        if due > self.max_catch_up:
            due = self.max_catch_up
            self._anchor = (now, steps + due)
        return max(due, 0)
