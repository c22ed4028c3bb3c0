"""QoS choices of the recorder and the player, on rosbags' :class:`~rosbags.interfaces.Qos` (no rclpy).

Recording adapts to the publishers as rosbag2 does: reliable only if every publisher is reliable,
transient-local only if every publisher is. Playback offers what the recording saw: reliable (it
matches reliable and best-effort subscribers alike) and transient-local if any recorded publisher
was, so latched topics still reach late subscribers.
"""

from __future__ import annotations

from collections.abc import Sequence

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2.metadata import dump_qos_v9

__all__ = ["playback_qos", "qos_dicts", "qos_yaml", "subscription_qos"]

_UNSET = QosTime(0, 0)


def _profile(depth: int, reliability: QosReliability, durability: QosDurability) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, _UNSET, _UNSET,
               QosLiveliness.SYSTEM_DEFAULT, _UNSET, False)


def subscription_qos(offered: Sequence[Qos], depth: int) -> Qos:
    """The recorder's subscription profile for a topic whose publishers offer ``offered``."""
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return _profile(depth,
                    QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                    QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE)


def playback_qos(offered: Sequence[Qos], depth: int) -> Qos:
    """The player's publisher profile for a topic recorded with publisher profiles ``offered``."""
    latched = any(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return _profile(depth, QosReliability.RELIABLE,
                    QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE)


def qos_dicts(profiles: Sequence[Qos]) -> list[dict[str, object]]:
    """The profiles as rosbag2 metadata version 9 lists them in metadata.yaml."""
    return [dict(d) for d in dump_qos_v9(list(profiles))]


def qos_yaml(profiles: Sequence[Qos]) -> str:
    """The profiles as the ``offered_qos_profiles`` string of an MCAP channel (rosbag2 v9; ``[]`` if none)."""
    return yaml.safe_dump(qos_dicts(profiles), default_flow_style=False, sort_keys=False).strip()
