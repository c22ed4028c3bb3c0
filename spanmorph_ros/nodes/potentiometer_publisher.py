"""potentiometer_publisher: /rig/raw ADC counts in, calibrated /joints/state out.

Every RawSample gives one sensor_msgs/JointState with the raw header stamp: position [rad] and
velocity [rad/s] of each calibrated joint (:mod:`spanmorph_ros.core.calibration`), and the
passive wrist, linked to the elbow (theta2 = theta1), as a third joint equal to the elbow. A
reading outside the ADC range is published as NaN (the PID then holds its output).

Diagnostics (status ``<node>: potentiometers``): OK with the measured sample rate; WARN while
waiting for the first sample, and for ``raw_rate_window`` after a reading at an ADC rail,
outside the ADC range, of an uncalibrated joint, of an angle further than ``end_stops.margin``
beyond the joint's end stops (``end_stops``, :mod:`spanmorph_ros.core.end_stops`: a slipped or
mis-set potentiometer; the angle is still published) or a malformed sample (as many counts as joint
names, else refused whole: nothing is published for it); ERROR when no well-formed sample arrived
for ``raw_timeout``. Sample ages, the rate and the check timer are on the steady clock whatever
``use_sim_time`` says (:mod:`spanmorph_ros.core.freshness`), so the ERROR comes within
``raw_timeout`` + one check period also on sim time without /clock; with ``lockstep``
(:mod:`spanmorph_ros.core.lockstep`) they are on sim time: a sample is fresh at its stamp, aged
on the node clock, since the plant does not move while it waits. A sample that repeats the last
one (same ``seq`` and stamp: the lockstep driver's start-up handshake) gets the same JointState
again. SPAU pressures are not converted here (the valve driver publishes FluidPressure).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import RawSample

from spanmorph_ros.core.calibration import (
    AngleFilter,
    CountsOutOfRange,
    FilterParams,
    Potentiometer,
    PotentiometerParams,
)
from spanmorph_ros.core.config import param
from spanmorph_ros.core.end_stops import EndStopParams
from spanmorph_ros.core.freshness import Freshness, State
from spanmorph_ros.core.joints import ACTIVE_JOINTS, WRIST, WRIST_FOLLOWS
from spanmorph_ros.core.rate import RateMeter
from spanmorph_ros.ros.convert import joint_state, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind, declare_lockstep
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import JOINTS_STATE, PUBLISH_DEPTH, RIG_RAW

__all__ = ["NODE_CLASS", "STATUS", "MonitorParams", "PotentiometerPublisher", "main"]

STATUS = "potentiometers"
"""Name of this node's diagnostic status (shown as ``<node name>: potentiometers``)."""


@dataclass(frozen=True)
class MonitorParams:
    """Health of the raw sample stream (ROS parameters ``raw_timeout`` ...)."""

    timeout: float = param(0.1, "age of the latest well-formed raw sample beyond which ERROR is reported "
                           "(steady clock)", unit="s", lo=0.005, hi=60.0)
    check_rate: float = param(20.0, "rate of the freshness check (steady clock)", unit="Hz", lo=1.0,
                              hi=1000.0)
    rate_window: float = param(1.0, "window of the sample-rate measurement, and how long a reading "
                               "problem keeps the WARN", unit="s", lo=0.1, hi=60.0)


class PotentiometerPublisher(Node):
    """Calibrates raw potentiometer counts; ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("potentiometer_publisher", **kwargs)
        self._pots = self._potentiometers(bind(self, PotentiometerParams, "calibration.",
                                               self._set_calibration).value)
        self._filter_params = bind(self, FilterParams, "filter.", self._set_filter).value
        self._stops = bind(self, EndStopParams, "end_stops.", self._set_stops).value
        self._filters = {name: AngleFilter(self._filter_params) for name in self._pots}
        self._monitor = bind(self, MonitorParams, "raw_", self._set_monitor).value
        self._health = Health(self, hardware_id="potentiometers")
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._lockstep = declare_lockstep(self)
        self._fresh = Freshness((RIG_RAW,), self._monitor.timeout,
                                (lambda: self.get_clock().now().nanoseconds) if self._lockstep else self._now)
        self._last: tuple[int, int, JointState] | None = None  # (seq, stamp ns, state) of the last sample
        self._rate = RateMeter(self._monitor.rate_window)  # /rig/raw arrivals, on the steady clock
        self._epoch: int | None = None  # stamp [ns] of the first sample, the filters' time origin
        self._issue: str | None = None  # the latest reading problem and when it happened
        self._issue_at = 0
        self._counts = {"samples": 0, "rail_readings": 0, "invalid_readings": 0, "beyond_stops": 0}
        self._pub = self.create_publisher(JointState, JOINTS_STATE, PUBLISH_DEPTH)
        self.create_subscription(RawSample, RIG_RAW, self._on_raw, 10)
        self._timer = self.create_timer(1.0 / self._monitor.check_rate, self._check, clock=self._steady)

    @staticmethod
    def _potentiometers(params: PotentiometerParams) -> dict[str, Potentiometer]:
        return {name: Potentiometer(name, getattr(params, name), params) for name in ACTIVE_JOINTS}

    # --- parameter changes ----------------------------------------------------------------------

    def _set_calibration(self, params: PotentiometerParams) -> None:
        self._pots = self._potentiometers(params)

    def _set_stops(self, params: EndStopParams) -> None:
        self._stops = params

    def _set_filter(self, params: FilterParams) -> None:
        self._filters = {name: AngleFilter(params) for name in self._pots}

    def _set_monitor(self, params: MonitorParams) -> None:
        if params.check_rate != self._monitor.check_rate:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / params.check_rate, self._check, clock=self._steady)
        self._fresh.timeout = params.timeout
        self._rate.window = params.rate_window
        self._monitor = params

    # --- samples --------------------------------------------------------------------------------

    def _on_raw(self, msg: RawSample) -> None:
        now = self._now()
        self._rate.arrive(now)
        self._counts["samples"] += 1
        if len(msg.joints) != len(msg.pot_counts):
            self._note(now, f"malformed sample: {len(msg.joints)} joints, {len(msg.pot_counts)} counts; "
                       "refused")
            return
        stamp = stamp_ns(msg.header.stamp)
        self._fresh.fresh(RIG_RAW, at=stamp if self._lockstep else None)
        if self._last is not None and self._last[:2] == (msg.seq, stamp):
            self._pub.publish(self._last[2])
            return
        if self._epoch is None:
            self._epoch = stamp
        t = (stamp - self._epoch) * 1e-9  # relative to the first sample: float seconds keep ns
        names: list[str] = []
        positions: list[float] = []
        velocities: list[float] = []
        for name, counts in zip(msg.joints, msg.pot_counts, strict=True):
            pot = self._pots.get(name)
            if pot is None or name in names:
                self._note(now, f"joint {name!r} {'repeated' if pot else 'has no calibration'}; skipped")
                continue
            try:
                angle = pot.angle(counts)
            except CountsOutOfRange as exc:
                angle = math.nan
                self._counts["invalid_readings"] += 1
                self._note(now, str(exc))
            else:
                if pot.at_rail(counts):
                    self._counts["rail_readings"] += 1
                    self._note(now, f"{name}: reading {counts} at an ADC rail")
                beyond = self._stops.beyond(name, angle)
                if beyond:
                    self._counts["beyond_stops"] += 1
                    self._note(now, f"{name}: {math.degrees(angle):.1f} deg is {math.degrees(beyond):.1f} "
                               "deg beyond the end stops and their margin (end_stops): recalibrate "
                               "(spanmorph calibrate pots)")
            position, velocity = self._filters[name].update(angle, t)
            names.append(name)
            positions.append(position)
            velocities.append(velocity)
        if WRIST_FOLLOWS in names:
            i = names.index(WRIST_FOLLOWS)
            names.append(WRIST)
            positions.append(positions[i])
            velocities.append(velocities[i])
        state = joint_state(names, positions, velocities, msg.header.stamp)
        self._pub.publish(state)
        self._last = (msg.seq, stamp, state)

    def _note(self, now: int, issue: str) -> None:
        self._issue, self._issue_at = issue, now

    # --- health ---------------------------------------------------------------------------------

    def _check(self) -> None:
        now = self._now()
        window = self._rate.window_ns
        rate = self._rate.rate(now)
        values = {"rate_hz": f"{rate:.1f}", **self._counts}
        self._fresh.expire()
        state = self._fresh.state(RIG_RAW)
        recent = self._issue if self._issue is not None and now - self._issue_at <= window else None
        issue = f"; {recent}" if recent is not None else ""
        if state is State.WAITING:
            self._health.set(STATUS, WARN, f"waiting for {RIG_RAW}{issue}", values)
        elif state is State.STALE:
            self._health.set(STATUS, ERROR, f"no {RIG_RAW} sample for {self._fresh.age(RIG_RAW):.3f} s "
                             f"(timeout {self._monitor.timeout:g} s){issue}", values)
        elif recent is not None:
            self._health.set(STATUS, WARN, recent, values)
        else:
            self._health.set(STATUS, OK, f"{rate:.1f} Hz", values)

    def _now(self) -> int:
        """Steady time [ns]: the age source of the raw freshness and the rate."""
        return self._steady.now().nanoseconds


NODE_CLASS = PotentiometerPublisher
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def main() -> None:
    """Entry point: ``python -m spanmorph_ros.nodes.potentiometer_publisher --ros-args ...``."""
    raise SystemExit(run(lambda: PotentiometerPublisher()))


if __name__ == "__main__":
    main()
