"""What a replay may publish into a live graph (pure; the graph lookup is in :mod:`.player`).

**Control topics** are the ones the rig's nodes act on, from the set-point down to the valves and
the feedback the controllers close their loops on (names from :mod:`spanmorph_ros.ros.topics`):
``/span/*`` (span_command, avian_mapping), ``/wing/target`` (inverse_kinematics),
``/joints/target`` and ``/joints/state`` (joint_pid), ``/rig/raw`` (potentiometer_publisher) and
``/valve/*`` (valve_driver). A replayed message on any of them moves a live rig. The player
refuses to publish them while a rig driver is running (a node named ``valve_driver``, or any
publisher of ``/rig/raw``), unless asked to (``allow_commands``), or they are remapped to other
names or left out of the played topics. The check is on the published names, after remapping.

**Graph topics** (``/diagnostics``, ``/rosout``, ``/parameter_events``) describe the graph that was
recorded; replayed under their own names they would mix old statuses and logs into the live ones.
They are published under ``/replay/<name>`` unless a remap names them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from spanmorph_ros.ros.topics import (
    DIAGNOSTICS,
    JOINTS_STATE,
    JOINTS_TARGET,
    RIG_RAW,
    SPAN_COMMAND,
    SPAN_SETPOINT,
    VALVE_COMMAND,
    WING_TARGET,
)

__all__ = ["CONTROL_PREFIXES", "CONTROL_TOPICS", "DRIVER_NODE", "DRIVER_TOPIC", "GRAPH_TOPICS",
           "REPLAY_NAMESPACE", "control_names", "is_control", "published_names", "refusal"]

DRIVER_NODE = "valve_driver"
"""A node of this name (any namespace) is a live rig."""
DRIVER_TOPIC = RIG_RAW
"""Any publisher of this topic is a live rig."""
CONTROL_TOPICS = frozenset({SPAN_SETPOINT, SPAN_COMMAND, WING_TARGET, JOINTS_TARGET, JOINTS_STATE, RIG_RAW})
CONTROL_PREFIXES = (SPAN_COMMAND.rsplit("/", 1)[0] + "/", VALVE_COMMAND.split("{", 1)[0])
"""``/span/`` and ``/valve/``: every topic under them is a control topic."""
REPLAY_NAMESPACE = "/replay"
GRAPH_TOPICS = (DIAGNOSTICS, "/rosout", "/parameter_events")


def is_control(topic: str) -> bool:
    """True if the rig's nodes act on messages published on ``topic``."""
    return topic in CONTROL_TOPICS or topic.startswith(CONTROL_PREFIXES)


def published_names(topics: Iterable[str], remaps: Mapping[str, str]) -> dict[str, str]:
    """The name each recorded topic is published under: its remap, ``/replay/<name>`` for a graph
    topic, else its own name."""
    return {t: remaps.get(t, REPLAY_NAMESPACE + t if t in GRAPH_TOPICS else t) for t in topics}


def control_names(names: Iterable[str]) -> list[str]:
    """The control topics among the published ``names``, sorted."""
    return sorted({n for n in names if is_control(n)})


def refusal(control: Iterable[str], drivers: Iterable[str], domain: str) -> str:
    """The one-line reason a replay of ``control`` topics is refused while ``drivers`` run."""
    return (f"refusing to publish control topics ({', '.join(control)}) while a rig is running in "
            f"ROS_DOMAIN_ID {domain}: found {', '.join(drivers)}; pass --allow-commands, --remap them "
            "to other names, or leave them out of --topics")
