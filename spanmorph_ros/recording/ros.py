"""ROS-facing adapters of the recording package: message classes and QoS conversion (imports rclpy).

rclpy's QoS enums carry the rmw values, and so do rosbags', so conversion is by value.
"""

from __future__ import annotations

import importlib
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from spanmorph_ros.recording.errors import UnknownTypeError

__all__ = ["from_rclpy", "message_class", "to_rclpy"]

_NS = 1_000_000_000


def message_class(typename: str) -> Any:
    """The generated Python class of ``pkg/msg/Name``; raises :class:`UnknownTypeError`."""
    pkg, kind, name = (typename.split("/") + ["", "", ""])[:3]
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError, ValueError):
        raise UnknownTypeError(f"no Python message class for {typename} (is its package installed?)"
                               ) from None


def _time(d: Duration) -> QosTime:
    ns = d.nanoseconds
    return QosTime(ns // _NS, ns % _NS)


def _duration(t: QosTime) -> Duration:
    return Duration(seconds=t.sec, nanoseconds=t.nsec)


def _enum(cls: Any, value: int, unknown: Any) -> Any:
    try:
        return cls(int(value))
    except ValueError:
        return unknown


def from_rclpy(profile: QoSProfile) -> Qos:
    """An rclpy profile as a rosbags :class:`Qos` (what the bag stores)."""
    return Qos(_enum(QosHistory, profile.history, QosHistory.UNKNOWN), profile.depth,
               _enum(QosReliability, profile.reliability, QosReliability.UNKNOWN),
               _enum(QosDurability, profile.durability, QosDurability.UNKNOWN),
               _time(profile.deadline), _time(profile.lifespan),
               _enum(QosLiveliness, profile.liveliness, QosLiveliness.UNKNOWN),
               _time(profile.liveliness_lease_duration), profile.avoid_ros_namespace_conventions)


def to_rclpy(qos: Qos) -> QoSProfile:
    """A rosbags :class:`Qos` as an rclpy profile (durations of 0 mean rmw defaults)."""
    return QoSProfile(history=HistoryPolicy(qos.history.value), depth=max(qos.depth, 1),
                      reliability=ReliabilityPolicy(qos.reliability.value),
                      durability=DurabilityPolicy(qos.durability.value),
                      deadline=_duration(qos.deadline), lifespan=_duration(qos.lifespan),
                      liveliness=LivelinessPolicy(qos.liveliness.value),
                      liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
                      avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)
