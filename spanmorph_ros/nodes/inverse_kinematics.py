"""inverse_kinematics: ``/wing/target`` -> ``/joints/target`` (IK), ``/joints/state`` -> ``/wing/measured``.

IK: each spanmorph_msgs/WingTarget becomes a sensor_msgs/JointState (shoulder, elbow, wrist [rad],
the target's stamp) in the mode ``geometry.ik_mode``. An unreachable target is handled by
``unreachable_policy``:

* ``clamp`` (clamp-and-flag): the clamped solution (wrist projected onto the workspace, joints
  saturated to their limits) is published and ``/diagnostics`` shows WARN;
* ``hold`` (hold-last-and-error): the last good joint target is published again (nothing, if there
  is none yet) and ``/diagnostics`` shows ERROR.

A target that is not finite counts as unreachable under ``hold``; under ``clamp`` nothing is
published for it (ERROR). This is the one place the IK runs: avian_mapping maps span -> tip only.

FK (while ``/wing/measured`` has a reader, at most ``fk_rate`` times per second of the states'
stamps; 0: every state): each JointState on ``/joints/state`` (by joint name;
without a ``wrist`` entry the linked modes take wrist = elbow) gives the measured tip pose and span
(x3 / span_map.x_max) on ``/wing/measured`` (WingTarget with the state's header, reachable true,
clamped false). While ``/wing/area/measured`` has a reader, the same state also gives the area of
the measured pose there (std_msgs/Float64 [m^2], :mod:`spanmorph_ros.core.planform`, section
``wing_area``), in the same callback as /wing/measured, so the two share their receive times.

Parameters: ``unreachable_policy``, ``fk_rate``, ``geometry.*`` (:class:`KinematicsParams`), ``span_map.*``
(:class:`MappingParams`, for x_max), ``wing_area.*`` (:class:`PlanformParams`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.core.config import param
from spanmorph_ros.core.joints import ALL_JOINTS, with_wrist
from spanmorph_ros.core.kinematics import KinematicsParams, UnreachableError, forward, inverse
from spanmorph_ros.core.mapping import MappingParams, span_from_x3
from spanmorph_ros.core.planform import Planform, PlanformParams, planform
from spanmorph_ros.ros.convert import MalformedJointState, check_joint_state, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import (
    JOINTS_STATE,
    JOINTS_TARGET,
    PUBLISH_DEPTH,
    WING_AREA_MEASURED,
    WING_MEASURED,
    WING_TARGET,
)

__all__ = ["NODE_CLASS", "InverseKinematics", "InverseKinematicsParams", "main"]


@dataclass(frozen=True)
class InverseKinematicsParams:
    """Node-level parameters of inverse_kinematics (no prefix)."""

    unreachable_policy: str = param(
        "clamp", "unreachable target: publish the clamped solution (WARN) or hold the last good one (ERROR)",
        choices=("clamp", "hold"))
    fk_rate: float = param(0.0, "FK of /joints/state at most this often, by the states' stamps (0: every "
                           "state)", unit="Hz", lo=0.0, hi=10000.0)


class InverseKinematics(Node):
    """The IK and FK node (see the module doc). ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("inverse_kinematics", **kwargs)
        self._health = Health(self)
        self._params = bind(self, InverseKinematicsParams)
        self._geometry = bind(self, KinematicsParams, "geometry.")
        self._mapping = bind(self, MappingParams, "span_map.")
        self._planform = bind(self, PlanformParams, "wing_area.")
        self._wing()  # a table that does not cover the span domain fails the start
        self._last_good: JointState | None = None
        self._last_fk: int | None = None  # stamp [ns] of the latest state measured
        self._joints_pub = self.create_publisher(JointState, JOINTS_TARGET, PUBLISH_DEPTH)
        self._measured_pub = self.create_publisher(WingTarget, WING_MEASURED, PUBLISH_DEPTH)
        self._area_pub = self.create_publisher(Float64, WING_AREA_MEASURED, PUBLISH_DEPTH)
        self.create_subscription(WingTarget, WING_TARGET, self._on_target, 10)
        self.create_subscription(JointState, JOINTS_STATE, self._on_state, 10)

    def _wing(self) -> Planform:
        """The planform of the current ``wing_area``, ``geometry`` and ``span_map`` (built once each)."""
        return planform(self._planform.value, self._geometry.value, self._mapping.value)

    def _on_target(self, msg: WingTarget) -> None:
        policy = self._params.value.unreachable_policy
        geometry = self._geometry.value
        values = {"x3_m": msg.x3, "y3_m": msg.y3, "theta3_rad": msg.theta3, "ik_mode": geometry.ik_mode}
        try:
            solution = inverse(msg.x3, msg.y3, msg.theta3, geometry, clamp=policy == "clamp")
        except UnreachableError as exc:
            held = self._last_good if policy == "hold" else None
            action = "holding the last good joint target" if held is not None else "nothing published"
            self.get_logger().error(f"{exc}; {action}", throttle_duration_sec=1.0)
            self._health.set("ik", ERROR, f"unreachable: {exc}", values)
            if held is not None:
                held.header.stamp = msg.header.stamp
                self._joints_pub.publish(held)
            return
        out = JointState(name=list(ALL_JOINTS), position=list(solution.angles))
        out.header.stamp = msg.header.stamp
        self._joints_pub.publish(out)
        if solution.clamped:
            self.get_logger().warning(f"target (x3={msg.x3:.4f} m, y3={msg.y3:.4f} m) unreachable in "
                                   f"{geometry.ik_mode}: published the clamped solution",
                                   throttle_duration_sec=1.0)
            self._health.set("ik", WARN, f"unreachable target clamped in {geometry.ik_mode}", values)
            return
        self._last_good = out
        if msg.ik_mode and msg.ik_mode != geometry.ik_mode:
            self._health.set("ik", WARN, f"target was mapped for {msg.ik_mode}, IK runs {geometry.ik_mode}",
                             values)
        else:
            self._health.set("ik", OK, "solving", values)

    def _fk_due(self, stamp: int) -> bool:
        """Whether the state stamped ``stamp`` [ns] is measured under ``fk_rate``: one at least 3/4 of
        the FK period after the last one measured (so 50 Hz of 100 Hz states is every other one,
        despite stamp jitter), or stamped before it (a replay restarted)."""
        rate = self._params.value.fk_rate
        if rate <= 0.0 or self._last_fk is None:
            return True
        elapsed = stamp - self._last_fk
        return elapsed < 0 or elapsed >= 0.75e9 / rate

    def _on_state(self, msg: JointState) -> None:
        measured, area = self._measured_pub.get_subscription_count(), self._area_pub.get_subscription_count()
        if not measured and not area:
            return  # no reader of /wing/measured or the area: nothing to compute
        if not self._fk_due(stamp_ns(msg.header.stamp)):
            return
        geometry = self._geometry.value
        try:
            check_joint_state(msg)
        except MalformedJointState as exc:
            self._health.set("fk", WARN, f"/joints/state refused: {exc}", {"names": list(msg.name)})
            return
        angles = dict(zip(msg.name, msg.position, strict=True))
        if geometry.ik_mode != "general_3r":
            angles = with_wrist(angles)  # the linked wrist follows the elbow
        missing = [j for j in ALL_JOINTS if j not in angles]
        if missing:
            self._health.set("fk", WARN, f"/joints/state lacks {', '.join(missing)}",
                             {"names": list(msg.name)})
            return
        shoulder, elbow, wrist = (angles[j] for j in ALL_JOINTS)
        if not all(map(math.isfinite, (shoulder, elbow, wrist))):
            self._health.set("fk", WARN, "/joints/state has non-finite angles",
                             {"angles_rad": (shoulder, elbow, wrist)})
            return
        tip = forward(shoulder, elbow, wrist, geometry)
        out = WingTarget(span_pct=span_from_x3(tip.x3, self._mapping.value), x3=tip.x3, y3=tip.y3,
                         theta3=tip.theta3, ik_mode=geometry.ik_mode, reachable=True, clamped=False)
        out.header = msg.header
        if measured:
            self._measured_pub.publish(out)
        if area:
            self._area_pub.publish(Float64(data=self._wing().area((shoulder, elbow, wrist))))
        self._last_fk = stamp_ns(msg.header.stamp)
        self._health.set("fk", OK, "measuring", {"span_pct": out.span_pct})


NODE_CLASS = InverseKinematics
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def main() -> None:
    """Run the inverse_kinematics node until SIGINT/SIGTERM."""
    raise SystemExit(run(lambda: InverseKinematics()))


if __name__ == "__main__":
    main()
