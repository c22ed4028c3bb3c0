"""avian_mapping: ``/span/command`` -> ``/wing/target`` through the avian span mapping (eqs 18-19).

Each span command (spanmorph_msgs/SpanCommand, % of max span) becomes a spanmorph_msgs/WingTarget
with the command's stamp: the mapped span, tip target x3, y3 [m] and theta3 [rad] (capped at
``span_map.theta3_max`` in the linked IK modes), the IK mode ``geometry.ik_mode``, ``reachable``
(the mapping's domain check: the commanded span lay in the operating domain) and ``clamped`` (the
span was saturated to the domain, or theta3 capped). The node runs no IK: inverse_kinematics
solves each target once and reports whether the joints reach it (its ``ik`` diagnostics).
Commands that are not finite, or outside the domain with ``span_map.out_of_domain: error``, are
refused: nothing is published, the refusal is logged and ``/diagnostics`` shows ERROR.
Span-saturated targets are published with WARN.

Parameters: ``span_map.*`` (:class:`MappingParams`), ``geometry.*`` (:class:`KinematicsParams`; the
node reads ``ik_mode``).
"""

from __future__ import annotations

from typing import Any

from rclpy.node import Node
from spanmorph_msgs.msg import SpanCommand, WingTarget

from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, SpanDomainError, span_to_mode_tip
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import PUBLISH_DEPTH, SPAN_COMMAND, WING_TARGET

__all__ = ["NODE_CLASS", "AvianMapping", "main"]


class AvianMapping(Node):
    """The span -> tip target mapping node (see the module doc). ``kwargs`` go to :class:`Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("avian_mapping", **kwargs)
        self._health = Health(self)
        self._mapping = bind(self, MappingParams, "span_map.")
        self._geometry = bind(self, KinematicsParams, "geometry.")
        self._pub = self.create_publisher(WingTarget, WING_TARGET, PUBLISH_DEPTH)
        self.create_subscription(SpanCommand, SPAN_COMMAND, self._on_command, 10)

    def _on_command(self, msg: SpanCommand) -> None:
        ik_mode = self._geometry.value.ik_mode
        try:
            target = span_to_mode_tip(msg.span_pct, self._mapping.value, ik_mode)
        except SpanDomainError as exc:
            self.get_logger().error(f"span command refused: {exc}", throttle_duration_sec=1.0)
            self._health.set("mapping", ERROR, f"refused: {exc}", {"refused_pct": msg.span_pct})
            return
        out = WingTarget(span_pct=target.span_pct, x3=target.x3, y3=target.y3, theta3=target.theta3,
                         ik_mode=ik_mode, reachable=not target.clamped,
                         clamped=target.clamped or target.theta3_limited)
        out.header.stamp = msg.header.stamp
        self._pub.publish(out)
        values = {"command_pct": msg.span_pct, "span_pct": target.span_pct, "ik_mode": ik_mode}
        if target.clamped:
            self._health.set("mapping", WARN, "span saturated to the domain", values)
        else:
            self._health.set("mapping", OK, "mapping", values)


NODE_CLASS = AvianMapping
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def main() -> None:
    """Run the avian_mapping node until SIGINT/SIGTERM."""
    raise SystemExit(run(lambda: AvianMapping()))


if __name__ == "__main__":
    main()
