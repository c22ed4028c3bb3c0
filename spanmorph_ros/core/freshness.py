"""Input freshness: the one watchdog behind every safety path of the graph.

valve_driver (one input per valve: its commands), joint_pid (/joints/state and /joints/target) and
potentiometer_publisher (/rig/raw) each keep one :class:`Freshness`. An input is *fresh* from a
:meth:`Freshness.fresh` call until it is older than the timeout; :meth:`Freshness.expire` then
marks it stale once, and the node acts (centres the valve, reports ERROR) until the next fresh call.
Only a *usable* input may be recorded as fresh: a refused command, a malformed or non-finite
message must not keep a valve alive.

The clock rule: ages are measured on one monotonic *age source*, the callable given at
construction (integer nanoseconds). The nodes give the ROS steady clock (CLOCK_MONOTONIC), and run
their checks on timers of that clock, whatever ``use_sim_time`` says, so a graph on sim time whose
/clock stops or never starts still centres its valves. In the lockstep simulation (README,
"Lockstep") the plant advances only when commands arrive, so it does not move while it waits and
sim-time ages are the right ones: there the nodes record each message fresh *at its header stamp*
(``fresh(name, at=stamp)``) and their age source is the stamp of the sample in hand, which makes every
timeout a function of sim time alone, the same on a busy machine as on an idle one.

Times are integer nanoseconds, ages and the timeout seconds. Plain Python: never imports rclpy.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence

__all__ = ["Freshness", "State"]


class State(enum.Enum):
    """Freshness of one input."""

    WAITING = "waiting"
    """Never recorded fresh."""
    FRESH = "fresh"
    """Recorded fresh within the timeout (as of the latest :meth:`Freshness.expire`)."""
    STALE = "stale"
    """Older than the timeout at an :meth:`Freshness.expire` call, and not fresh since."""


class Freshness:
    """Tracks the age of the latest usable message of each named input, on one age source.

    Args:
        names: the inputs (e.g. valve names, topic names).
        timeout: age [s] beyond which an input is stale.
        now: the age source: monotonic time [ns] (see the module docstring for which one).
    """

    def __init__(self, names: Sequence[str], timeout: float, now: Callable[[], int]) -> None:
        self.names = tuple(names)
        self.now = now
        self.timeout = timeout
        self._last: dict[str, int | None] = dict.fromkeys(self.names)
        self._state = dict.fromkeys(self.names, State.WAITING)

    @property
    def timeout(self) -> float:
        """The timeout [s]."""
        return self._timeout_ns * 1e-9

    @timeout.setter
    def timeout(self, seconds: float) -> None:
        self._timeout_ns = round(seconds * 1e9)

    def fresh(self, name: str, at: int | None = None) -> bool:
        """Record a usable message of ``name`` at time ``at`` [ns] (default now); True if it became FRESH."""
        self._last[name] = self.now() if at is None else at
        changed = self._state[name] is not State.FRESH
        self._state[name] = State.FRESH
        return changed

    def expire(self) -> list[str]:
        """The FRESH inputs older than the timeout now, marked STALE (each is named once)."""
        now = self.now()
        stale = [n for n in self.names if self._state[n] is State.FRESH
                 and now - self._last[n] > self._timeout_ns]  # type: ignore[operator]
        for n in stale:
            self._state[n] = State.STALE
        return stale

    def state(self, name: str) -> State:
        """The state of ``name`` as of the latest :meth:`fresh` or :meth:`expire`."""
        return self._state[name]

    def age(self, name: str) -> float | None:
        """Age [s] of the latest usable message of ``name`` now, None before the first."""
        last = self._last[name]
        return None if last is None else (self.now() - last) * 1e-9
