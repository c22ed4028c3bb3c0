"""A recorded sweep read from a bag: one joint's valve command and angle resampled onto the dt grid."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spanmorph_ros.analysis.sweep.options import SweepError, SweepOptions
from spanmorph_ros.recording.errors import UnknownTopicError
from spanmorph_ros.recording.reader import Bag
from spanmorph_ros.ros.topics import JOINTS_STATE, VALVE_COMMAND

__all__ = ["Recording", "SweepTopics", "read_bag"]


@dataclass(frozen=True)
class SweepTopics:
    """Where a recorded sweep is: the valve command (``{joint}`` is filled in) and the joint state."""

    command: str = VALVE_COMMAND
    state: str = JOINTS_STATE


@dataclass(frozen=True, eq=False)
class Recording:
    """A recorded sweep of one joint on a uniform grid: ``u`` centred [V] held over period k, ``y``
    [rad] at its end (``t`` [s] from the first sample, the end times)."""

    joint: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    dt: float


def _stamp(msg: Any) -> int:
    """A message's header stamp [ns] (0 if unstamped)."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def read_bag(path: str | Path, joint: str, options: SweepOptions, topics: SweepTopics | None = None
             ) -> Recording:
    """Read one joint's command and angle from a bag and resample them onto a ``options.dt`` grid.

    Times are the header stamps if every message of both topics has one, else the log times. The
    command in effect at the start of each period is taken as held over it; the angle is linearly
    interpolated at the period's end.

    Raises:
        UnknownTopicError: a topic is missing, or the joint is not in the joint states.
        SweepError: too few messages to resample.
    """
    topics = topics or SweepTopics()
    command = topics.command.format(joint=joint)
    cmd_log, cmd_stamp, cmd_v, st_log, st_stamp, st_y = [], [], [], [], [], []
    with Bag(path) as bag:
        bag.check_topics([command, topics.state])
        for topic, log_time, msg in bag.decoded([command, topics.state]):
            if topic == command:
                cmd_log.append(log_time)
                cmd_stamp.append(_stamp(msg))
                cmd_v.append(float(msg.volts))
            elif joint in msg.name:
                st_log.append(log_time)
                st_stamp.append(_stamp(msg))
                st_y.append(float(msg.position[list(msg.name).index(joint)]))
        where = bag.path
    if not st_y:
        raise UnknownTopicError(f"{where}: {topics.state} has no position for joint {joint!r}")
    if len(cmd_v) < 2 or len(st_y) < 2:
        raise SweepError(f"{where}: too few messages to resample ({len(cmd_v)} on {command}, "
                         f"{len(st_y)} with {joint!r} on {topics.state})")
    stamped = all(cmd_stamp) and all(st_stamp)
    tc = np.array(cmd_stamp if stamped else cmd_log, dtype=np.int64)
    ts = np.array(st_stamp if stamped else st_log, dtype=np.int64)
    oc, os_ = np.argsort(tc, kind="stable"), np.argsort(ts, kind="stable")
    tc, vc, ts, ys = tc[oc], np.array(cmd_v)[oc], ts[os_], np.array(st_y)[os_]
    step = round(options.dt * 1e9)
    t0 = max(tc[0], ts[0] - step)  # the first period ends at the first angle
    n = min((tc[-1] - t0) // step + 1, (ts[-1] - t0) // step)
    if n < 2:
        raise SweepError(f"{where}: the command and the joint state overlap for less than two periods of "
                         f"{options.dt:g} s")
    starts = t0 + np.arange(n, dtype=np.int64) * step
    ends = starts + step
    u = vc[np.searchsorted(tc, starts, side="right") - 1] - options.u_centre
    y = np.interp((ends - t0) * 1e-9, (ts - t0) * 1e-9, ys)
    return Recording(joint, (ends - t0) * 1e-9, u, y, options.dt)
