"""Lockstep simulation: the plant steps only when the graph has answered its latest sample.

The contract (README, "Lockstep"): valve_driver (``sim.lockstep``) publishes the sample of step
k, stamped t_k (and /clock, every ``sim.lockstep_clock_period``). Every node runs on sim time.
span_command ticks once per sample, so the span command, the wing target and the joint target of
tick k all carry the stamp t_k. Each joint_pid answers the feedback stamped t_k with a ValveCommand
stamped t_k, computed with the target of the previous feedback's tick (:class:`TargetPairing`:
chosen by stamps alone, so the target chain and the feedback path may race without changing the
answer). The driver holds the plant at t_k until every active joint has answered (:class:`StepGate`), or until
``sim.lockstep_timeout`` of wall time has passed: it then steps on the commands it holds, and counts
a *stale step*. With no stale step, a run is a function of its parameters alone: the same on a busy
machine as on an idle one. At exit the driver prints its count as one line (:class:`Tally`, read back
from a log by :func:`parse_tally`).

Plain Python: never imports rclpy. Times are integer nanoseconds (header stamps).
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Mapping, Sequence
from typing import NamedTuple

__all__ = ["LOCKSTEP_DOC", "StepGate", "Tally", "TargetPairing", "parse_tally"]

LOCKSTEP_DOC = ("run in lockstep with the simulated plant (valve_driver sim.lockstep): timeouts by "
                "message stamps, span_command ticks on /rig/raw, joint_pid pairs targets by stamp "
                "(read-only)")
"""Description of the ``lockstep`` parameter of span_command, joint_pid and potentiometer_publisher."""

_TALLY_HEAD = re.compile(r"lockstep: \d+ steps to sim time ")
_TALLY = re.compile(r"lockstep: (\d+) steps to sim time (\d+\.\d{3}) s, (\d+) stale \(([^()]*)\)")
_MISSED = re.compile(r"(\S+) (\d+)")


class Tally(NamedTuple):
    """The valve driver's count of a lockstep run, printed at exit as one line (:meth:`line`)."""

    steps: int
    """Steps begun."""
    sim_time_s: float
    """Sim time [s] of the latest step (the line gives it to the ms)."""
    stale: int
    """Steps taken on the bound, before every joint had answered."""
    missed: Mapping[str, int]
    """Per joint, in joint order: the stale steps it had not answered."""

    def line(self) -> str:
        """The tally line, e.g. ``lockstep: 600 steps to sim time 6.000 s, 0 stale (shoulder 0, elbow 0)``."""
        missed = ", ".join(f"{joint} {count}" for joint, count in self.missed.items())
        return (f"lockstep: {self.steps} steps to sim time {self.sim_time_s:.3f} s, {self.stale} stale "
                f"({missed})")


def parse_tally(text: str) -> Tally | None:
    """The first tally line (:meth:`Tally.line`, after any prefix) in ``text`` (a log); None if there is none.

    Raises:
        ValueError: a line starts as a tally (``lockstep: N steps to sim time ``) but is not one.
    """
    for row in text.splitlines():
        head = _TALLY_HEAD.search(row)
        if head is None:
            continue
        found = _TALLY.fullmatch(row, head.start())
        pairs = [_MISSED.fullmatch(p) for p in found[4].split(", ") if found[4]] if found else [None]
        missed = {m[1]: int(m[2]) for m in pairs if m is not None}
        if found is None or len(missed) != len(pairs):
            raise ValueError(f"malformed lockstep tally line: {row!r}")
        return Tally(int(found[1]), float(found[2]), int(found[3]), missed)
    return None


class StepGate:
    """The valve driver's side: which active joints have answered the sample of the current step.

    Args:
        joints: the active joints (one PID each), every one of which answers every sample.
    """

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = tuple(joints)
        self.stamp: int | None = None
        """Stamp [ns] of the sample the gate waits on (None before the first :meth:`begin`)."""
        self.steps = 0
        """Steps begun."""
        self.stale_steps = 0
        """Steps taken on the bound, before every joint had answered."""
        self.missed = dict.fromkeys(self.joints, 0)
        """Per joint: the stale steps it had not answered."""
        self.answered_once = False
        """True once a step was answered by every joint (the graph is connected)."""
        self._waiting: set[str] = set()

    def begin(self, stamp: int) -> None:
        """A new sample, stamped ``stamp`` [ns], is out: wait for every joint's answer to it."""
        self.stamp = stamp
        self.steps += 1
        self._waiting = set(self.joints)

    def answer(self, joint: str, stamp: int) -> bool:
        """``joint`` sent a command stamped ``stamp``; True if every joint has now answered this step."""
        if stamp == self.stamp:
            self._waiting.discard(joint)
        if not self._waiting:
            self.answered_once = True
        return not self._waiting

    @property
    def ready(self) -> bool:
        """Every joint has answered the current step."""
        return not self._waiting

    @property
    def waiting(self) -> tuple[str, ...]:
        """The joints that have not answered the current step, in joint order."""
        return tuple(j for j in self.joints if j in self._waiting)

    def stale(self) -> tuple[str, ...]:
        """The bound expired: count a stale step; the joints that had not answered."""
        missing = self.waiting
        self.stale_steps += 1
        for joint in missing:
            self.missed[joint] += 1
        return missing

    def tally(self, sim_ns: int) -> Tally:
        """The run's count so far, at sim time ``sim_ns`` [ns] (the latest step's)."""
        return Tally(self.steps, sim_ns * 1e-9, self.stale_steps, dict(self.missed))


class TargetPairing:
    """joint_pid's side: the target each feedback is answered with, chosen by stamps alone.

    Feedback stamped t, whose previous answered feedback was stamped p (p = t for the first), is
    answered with the latest target stamped at or before p, as soon as a target stamped at or after
    p has arrived: targets arrive in stamp order, so from then on no earlier one can come, and the
    choice no longer depends on which message arrived first. Between a target's tick and its use
    there is one sample period, the time the target chain has to deliver it while the plant waits
    only on the feedback path.
    """

    def __init__(self) -> None:
        self._targets: deque[tuple[int, float]] = deque()

    def add(self, stamp: int, value: float) -> None:
        """A target [rad] stamped ``stamp`` [ns] arrived (stamps never decrease)."""
        self._targets.append((stamp, value))

    def pick(self, previous: int) -> float | None:
        """The target for a feedback whose previous answered one was stamped ``previous``; None: not yet.

        Targets older than the one picked are dropped. If every target held is later than
        ``previous`` (steps taken without waiting), the earliest is picked.
        """
        targets = self._targets
        if not targets or targets[-1][0] < previous:
            return None
        while len(targets) > 1 and targets[1][0] <= previous:
            targets.popleft()
        return targets[0][1]

    @property
    def latest(self) -> int | None:
        """Stamp [ns] of the latest target, None before the first."""
        return self._targets[-1][0] if self._targets else None
