"""The rig's joints and muscles: their names and order, and the passive wrist's rule.

The one home of these facts: nodes, backends, the plant, the emulator and the CLI import them from
here (docs/facts.md). The wing has three joints (Table 1): the shoulder and the elbow are each driven
by an antagonistic PAM pair; the wrist has no actuator or sensor and is linked to the elbow
(theta2 = theta1).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

ACTIVE_JOINTS = ("shoulder", "elbow")
"""Actuated joints (one PID, one valve, one potentiometer each), in command and sample order."""
WRIST = "wrist"
"""The passive joint."""
WRIST_FOLLOWS = "elbow"
"""The joint the wrist is linked to: theta2 = theta1."""
ALL_JOINTS = (*ACTIVE_JOINTS, WRIST)
"""Every joint of the wing, in kinematic order (the order of ``sensor_msgs/JointState`` here)."""
MUSCLES = ("A", "B")
"""Muscles of a pair: A pulls toward the joint's upper stop, B toward the lower one."""

__all__ = ["ACTIVE_JOINTS", "ALL_JOINTS", "MUSCLES", "WRIST", "WRIST_FOLLOWS", "muscle_names", "with_wrist"]


def muscle_names(joints: Iterable[str] = ACTIVE_JOINTS) -> tuple[str, ...]:
    """The muscles of ``joints``, named ``<joint>_<muscle>`` (``shoulder_A``, ...), in sample order."""
    return tuple(f"{j}_{m}" for j in joints for m in MUSCLES)


def with_wrist(angles: Mapping[str, float]) -> dict[str, float]:
    """``angles`` [rad] by joint name, with the wrist added (= the elbow) if the elbow is there."""
    out = dict(angles)
    if WRIST_FOLLOWS in out and WRIST not in out:
        out[WRIST] = out[WRIST_FOLLOWS]
    return out
