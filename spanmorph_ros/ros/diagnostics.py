"""Node health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray).

Each node owns one :class:`Health` with one or more named statuses. A status is published at a
period of the steady clock (1 Hz by default), whatever ``use_sim_time`` says, so a node on sim time
keeps reporting while /clock stops or never starts; and immediately whenever its level changes (or
a safety action asks for it), so a fault reaches rqt_robot_monitor, Foxglove or a test within one
message latency. The header stamp is the node clock (sim time on ``use_sim_time``), like every
other stamp of the node.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from spanmorph_ros.ros.topics import DIAGNOSTICS

__all__ = ["Health"]

OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""Diagnostic levels as ints (the message field itself is a byte)."""


class Health:
    """The diagnostic statuses of one node.

    Args:
        node: the publishing node.
        hardware_id: the ``hardware_id`` field (e.g. the joint or valve name).
        period: publishing period on the steady clock [s].
    """

    def __init__(self, node: Node, hardware_id: str = "", period: float = 1.0) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._statuses: dict[str, tuple[int, str, Mapping[str, Any]]] = {}  # built into messages when sent
        self._levels: dict[str, int] = {}
        self._timer = node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def set(self, name: str, level: int, message: str, values: Mapping[str, Any] | None = None,
            urgent: bool = False) -> None:
        """Set status ``name`` (shown as ``<node>: <name>``); sent now if ``urgent`` or its level changed."""
        full = f"{self._node.get_name()}: {name}"
        old = self._levels.get(full)
        self._statuses[full] = (level, message, dict(values or {}))
        self._levels[full] = level
        if urgent or old != level:
            self.publish()

    def level(self, name: str) -> int | None:
        """The current level of status ``name``, or None if it was never set."""
        return self._levels.get(f"{self._node.get_name()}: {name}")

    def publish(self) -> None:
        """Publish every status now."""
        if not self._statuses:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [self._status(name, *status) for name, status in self._statuses.items()]
        self._pub.publish(msg)

    def _status(self, name: str, level: int, message: str, values: Mapping[str, Any]) -> DiagnosticStatus:
        status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                                  hardware_id=self._hardware_id)
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        return status
