"""Message helpers: sensor_msgs/JointState by joint name, and header stamps as integer nanoseconds.

A JointState is read whole or not at all: :func:`check_joint_state` refuses one whose arrays do not
line up with its names (positions of another length, velocities or efforts non-empty and of
another length, a name given twice), and :func:`joint_position` reads only a message that passes.
"""

from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

__all__ = ["JointLookupError", "MalformedJointState", "check_joint_state", "joint_position", "joint_state",
           "ns_stamp", "stamp_ns"]

_NS = 1_000_000_000


class JointLookupError(ValueError):
    """A JointState does not carry the requested joint."""


class MalformedJointState(ValueError):
    """A JointState whose arrays do not line up with its names (it is refused whole)."""


def stamp_ns(stamp: Time) -> int:
    """A header stamp as integer nanoseconds (exact, unlike float seconds)."""
    return stamp.sec * _NS + stamp.nanosec


def ns_stamp(ns: int) -> Time:
    """Integer nanoseconds as a header stamp (the inverse of :func:`stamp_ns`)."""
    sec, nanosec = divmod(ns, _NS)
    return Time(sec=sec, nanosec=nanosec)


def joint_state(names: Sequence[str], positions: Sequence[float],
                velocities: Sequence[float] | None = None, stamp: Time | None = None) -> JointState:
    """Build a JointState: ``positions`` [rad], ``velocities`` [rad/s] index-aligned with ``names``.

    Raises:
        ValueError: the sequences differ in length.
    """
    if len(positions) != len(names) or (velocities is not None and len(velocities) != len(names)):
        raise ValueError(f"JointState for {list(names)}: {len(positions)} positions, "
                         f"{'no' if velocities is None else len(velocities)} velocities")
    msg = JointState(name=list(names), position=[float(p) for p in positions])
    if velocities is not None:
        msg.velocity = [float(v) for v in velocities]
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def check_joint_state(msg: JointState) -> None:
    """Refuse ``msg`` unless one position per name, velocity and effort each empty or one per name.

    Raises:
        MalformedJointState: the arrays do not line up with the names, or a name is repeated.
    """
    n = len(msg.name)
    problems = [f"{len(values)} {field} values" for field, values in
                (("position", msg.position), ("velocity", msg.velocity), ("effort", msg.effort))
                if len(values) != n and (field == "position" or len(values))]
    if len(set(msg.name)) != n:
        problems.append("repeated names")
    if problems:
        raise MalformedJointState(f"JointState with {n} names {list(msg.name)}: {', '.join(problems)}")


def joint_position(msg: JointState, name: str) -> float:
    """The position [rad] of joint ``name`` in ``msg``, a well-formed JointState.

    Raises:
        MalformedJointState: ``msg`` fails :func:`check_joint_state` (checked first: never read partly).
        JointLookupError: ``name`` is not in ``msg.name``.
    """
    check_joint_state(msg)
    try:
        i = msg.name.index(name)
    except ValueError:
        raise JointLookupError(f"joint {name!r} not in JointState names {list(msg.name)}") from None
    return float(msg.position[i])
