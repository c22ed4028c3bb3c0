"""joint_pid: the PID of one actuated joint, /joints/{target,state} in, /valve/<joint>/command out.

One process per active joint (parameter ``joint``, read-only). Every /joints/state message runs
one :class:`~spanmorph_ros.core.pid.Pid` step with dt taken from consecutive state stamps (so it
runs on sim time and on bag replay alike) and publishes the valve command and the controller's
PidState, stamped with the feedback's stamp. The node is the one place a command is quantised:
the PID's output, clipped to the DAC span, is ``volts`` and its DAC code (the rig-wide ``dac``
section) ``dac_counts``, which the valve_driver applies as it is (its output is within half a DAC
step of ``volts``). The PID's centre is the rig-wide ``dac.valve_centre``.

Watchdog (:class:`~spanmorph_ros.core.freshness.Freshness`): the valve is centred
(``dac.valve_centre``, quantised) whenever the latest *usable* feedback or target is older than
``watchdog_timeout``; the PID is reset (no stale integral on recovery) and an ERROR diagnostic
raised; control and OK return with fresh data. Before the first feedback and target the valve is
centred too, with a WARN. The ages and the check timer (``watchdog_rate``) are on the steady clock
whatever ``use_sim_time`` says, so the centre command goes out within ``watchdog_timeout`` + one
check period of wall time also on sim time with a /clock that stops or never comes (the PID's dt
still comes from the stamps). On shutdown the centre is sent.

Usable inputs, the rest is refused with a WARN for ``ISSUE_HOLD`` s that names it (and never
refreshes the watchdog):

* a JointState is read whole or not at all (:func:`~spanmorph_ros.ros.convert.check_joint_state`:
  one position per name, velocity and effort empty or one per name, no repeated name); one
  without this joint is refused too;
* a target must be finite: a NaN or infinite one is refused and the last usable target stays in
  use until it goes stale (so a NaN-only stream ends in the centre and ERROR). A target outside
  the joint's limits (``geometry.shoulder_range`` / ``geometry.elbow_range``, the limits the IK
  works to, beyond its slack) is clamped to the limit, with a WARN naming the joint and the value:
  the choice of the IK's clamp policy, so a target just past a stop drives the joint to the stop
  instead of dropping control;
* non-finite feedback (a potentiometer reading outside the ADC range) still runs a PID step,
  which holds the last output (see the core; WARN with the fault count), but does not refresh the
  watchdog: the valve is centred once it lasts ``watchdog_timeout``.

With ``lockstep`` (:mod:`spanmorph_ros.core.lockstep`) every feedback stamped t is answered once,
with a command stamped t, and with the target of the previous feedback's tick
(:class:`~spanmorph_ros.core.lockstep.TargetPairing`): the answer waits until that target is in.
The watchdog then runs on the stamps (inputs fresh at their stamps, aged at the feedback's stamp)
and has no timer: nothing moves between two samples. A target stale by the stamps is answered
with the centre at once. A feedback stamp already answered (the driver's start-up handshake) gets
the same command again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import PidState, ValveCommand

from spanmorph_ros.core.config import ConfigError, param
from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.freshness import Freshness, State
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.core.kinematics import ANGLE_TOL, KinematicsParams
from spanmorph_ros.core.lockstep import TargetPairing
from spanmorph_ros.core.pid import Pid, PidParams, check_centre
from spanmorph_ros.ros.convert import JointLookupError, MalformedJointState, joint_position, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind, declare_choice, declare_lockstep
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import (
    JOINTS_STATE,
    JOINTS_TARGET,
    PID_STATE,
    PUBLISH_DEPTH,
    VALVE_COMMAND,
)

__all__ = ["ISSUE_HOLD", "NODE_CLASS", "STATUS", "JointPid", "WatchdogParams", "main"]

STATUS = "control"
"""Name of this node's diagnostic status (shown as ``<node name>: control``)."""
ISSUE_HOLD = 1.0
"""How long a refused or clamped input keeps the status at WARN (at least), naming it [s]."""


@dataclass(frozen=True)
class WatchdogParams:
    """Input-freshness watchdog (ROS parameters ``watchdog_timeout``, ``watchdog_rate``)."""

    timeout: float = param(0.1, "age of the latest usable feedback or target beyond which the valve is "
                           "centred (steady clock)", unit="s", lo=0.005, hi=10.0)
    rate: float = param(50.0, "rate of the freshness check (steady clock)", unit="Hz", lo=1.0, hi=1000.0)


class JointPid(Node):
    """The PID node of one joint; ``kwargs`` go to :class:`rclpy.node.Node` (e.g. parameter_overrides)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("joint_pid", **kwargs)
        self.joint = declare_choice(self, "joint", "", ACTIVE_JOINTS, "the joint this controller drives")
        pid = bind(self, PidParams, "pid.", self._retune).value
        self._dac = Dac(bind(self, DacParams, "dac.", self._set_dac).value)
        try:
            self._pid = Pid(pid, self._dac.params.valve_centre)
        except ConfigError as exc:
            raise ConfigError("dac.valve_centre", exc.problem,
                              f"parameters of node {self.get_name()}") from None
        self.add_on_set_parameters_callback(self._check_centre)
        self._watchdog = bind(self, WatchdogParams, "watchdog_", self._set_watchdog).value
        self._limits = self._joint_limits(bind(self, KinematicsParams, "geometry.", self._set_geometry).value)
        self._health = Health(self, hardware_id=self.joint)
        self._status: tuple[int, str] | None = None
        self._command_pub = self.create_publisher(ValveCommand, VALVE_COMMAND.format(joint=self.joint),
                                                  PUBLISH_DEPTH)
        self._state_pub = self.create_publisher(PidState, PID_STATE.format(joint=self.joint), PUBLISH_DEPTH)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._lockstep = declare_lockstep(self)
        self._stamp_now = 0  # lockstep: stamp [ns] of the feedback in hand, the watchdog's age source
        self._fresh = Freshness((JOINTS_STATE, JOINTS_TARGET), self._watchdog.timeout,
                                (lambda: self._stamp_now) if self._lockstep else self._now)
        self._target = math.nan  # the latest usable target [rad], clamped to the joint's limits
        self._issue: tuple[str, int] | None = None  # the latest refused or clamped input, steady ns
        self._prev_stamp: int | None = None  # stamp [ns] of the feedback of the last PID step
        self._safe = True  # valve centred by the watchdog (or not yet started)
        self._pairing = TargetPairing()  # lockstep: targets by stamp
        self._pending: tuple[JointState, float] | None = None  # lockstep: feedback waiting for its target
        self._answered: int | None = None  # lockstep: stamp [ns] of the last feedback answered
        self._last_command: ValveCommand | None = None
        self.create_subscription(JointState, JOINTS_TARGET, self._on_target, 10)
        self.create_subscription(JointState, JOINTS_STATE, self._on_state, 10)
        self._timer = None if self._lockstep else self._watchdog_timer(self._watchdog.rate)

    # --- parameter changes ----------------------------------------------------------------------

    def _retune(self, params: PidParams) -> None:
        self._pid.set_params(params)

    def _set_dac(self, params: DacParams) -> None:
        self._dac = Dac(params)
        self._pid.set_params(self._pid.params, params.valve_centre)

    def _check_centre(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse a change that leaves ``dac.valve_centre`` outside [``pid.u_min``, ``pid.u_max``]."""
        new = {p.name: p.value for p in params}
        pid = self._pid.params
        try:
            check_centre(new.get("dac.valve_centre", self._dac.params.valve_centre),
                         new.get("pid.u_min", pid.u_min), new.get("pid.u_max", pid.u_max))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=f"{exc.key}: {exc.problem}")
        return SetParametersResult(successful=True)

    def _watchdog_timer(self, rate: float) -> Any:
        return self.create_timer(1.0 / rate, self._check_inputs, clock=self._steady)

    def _set_watchdog(self, params: WatchdogParams) -> None:
        if params.rate != self._watchdog.rate and self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = self._watchdog_timer(params.rate)
        self._fresh.timeout = params.timeout
        self._watchdog = params

    def _set_geometry(self, params: KinematicsParams) -> None:
        self._limits = self._joint_limits(params)

    def _joint_limits(self, params: KinematicsParams) -> tuple[float, float]:
        """[min, max] of this joint [rad]: ``geometry.<joint>_range``."""
        return getattr(params, f"{self.joint}_range")

    # --- inputs ---------------------------------------------------------------------------------

    def _read(self, topic: str, msg: JointState) -> float | None:
        """This joint's position [rad] in ``msg``, or None (noted) if the message is refused."""
        try:
            return joint_position(msg, self.joint)
        except (MalformedJointState, JointLookupError) as exc:
            self._note(f"{topic} refused: {exc}")
            return None

    def _on_target(self, msg: JointState) -> None:
        target = self._read(JOINTS_TARGET, msg)
        if target is None:
            return
        if not math.isfinite(target):
            self._note(f"{JOINTS_TARGET} refused: {self.joint} target {target} rad is not finite")
            return
        lo, hi = self._limits
        if not lo - ANGLE_TOL <= target <= hi + ANGLE_TOL:
            clamped = min(max(target, lo), hi)
            self._note(f"{JOINTS_TARGET} {self.joint} target {target:.6g} rad ({math.degrees(target):.6g} "
                       f"deg) beyond its limits [{math.degrees(lo):g}, {math.degrees(hi):g}] deg: clamped to "
                       f"{math.degrees(clamped):g} deg")
            target = clamped
        if self._lockstep:
            stamp = stamp_ns(msg.header.stamp)
            self._pairing.add(stamp, target)
            self._fresh.fresh(JOINTS_TARGET, at=stamp)
            self._answer_pending()
            return
        self._target = target
        self._fresh.fresh(JOINTS_TARGET)

    def _on_state(self, msg: JointState) -> None:
        measurement = self._read(JOINTS_STATE, msg)
        if measurement is None:
            return
        if self._lockstep:
            if stamp_ns(msg.header.stamp) == self._answered and self._last_command is not None:
                self._command_pub.publish(self._last_command)
                return
            self._pending = (msg, measurement)
            self._answer_pending()
            return
        if math.isfinite(measurement):
            self._fresh.fresh(JOINTS_STATE)
        self._control(msg, measurement)

    def _answer_pending(self) -> None:
        """Lockstep: answer the waiting feedback once its target is in, or at once if targets went stale."""
        if self._pending is None:
            return
        msg, measurement = self._pending
        stamp = stamp_ns(msg.header.stamp)
        self._stamp_now = stamp
        target = self._pairing.pick(stamp if self._answered is None else self._answered)
        if target is None:
            self._fresh.expire()
            if self._fresh.state(JOINTS_TARGET) is not State.STALE:
                return  # not in yet: the plant waits for this answer
        else:
            self._target = target
        self._pending, self._answered = None, stamp
        if math.isfinite(measurement):
            self._fresh.fresh(JOINTS_STATE, at=stamp)
        self._control(msg, measurement)

    def _control(self, msg: JointState, measurement: float) -> None:
        """One PID step on feedback ``msg`` (or the centre, if the watchdog trips) and its outputs."""
        if self._watchdog_trips(msg.header.stamp):
            return
        stamp = stamp_ns(msg.header.stamp)
        prev, self._prev_stamp = self._prev_stamp, stamp
        dt = 0.0 if prev is None else (stamp - prev) * 1e-9
        if dt < 0.0:
            self.get_logger().warning(f"feedback stamp went back by {-dt:.3f} s; PID reset")
            self._pid.reset()
            dt = 0.0
        self._safe = False
        u = self._pid.update(self._target, measurement, dt)
        self._publish_command(u, msg.header.stamp)
        self._publish_state(msg, measurement)
        if self._pid.state.held:
            self._report(WARN, f"non-finite input, output held ({self._pid.fault_count} held updates): "
                         f"{self._pid.last_fault}")
        else:
            self._report(OK, "controlling")

    def _note(self, issue: str) -> None:
        """Remember a refused or clamped input: the status names it for ISSUE_HOLD s, at least WARN."""
        self._issue = (issue, self._now())
        if self._status is not None:
            self._report(*self._status)

    # --- watchdog -------------------------------------------------------------------------------

    def _check_inputs(self) -> None:
        """The watchdog timer's check (free-running mode): :meth:`_watchdog_trips` on the node clock."""
        self._watchdog_trips()

    def _watchdog_trips(self, feedback_stamp: Time | None = None) -> bool:
        """Centre the valve and report if an input is missing or stale; True if so.

        ``feedback_stamp``: the stamp of the feedback being answered (None: a check of the timer).
        """
        self._fresh.expire()
        timeout = self._watchdog.timeout
        problems = []
        level = OK
        for topic in (JOINTS_STATE, JOINTS_TARGET):
            state = self._fresh.state(topic)
            if state is State.WAITING:
                problems.append(f"waiting for {topic}")
                level = max(level, WARN)
            elif state is State.STALE:
                problems.append(f"{topic} stale for {self._fresh.age(topic):.3f} s (timeout {timeout:g} s)")
                level = ERROR
        if not problems:
            return False
        if not self._safe:
            self._pid.reset()
            self._prev_stamp = None
            self._safe = True
        self._publish_command(self._pid.u_center, feedback_stamp)
        self._report(level, "valve centred: " + "; ".join(problems))
        return True

    # --- outputs --------------------------------------------------------------------------------

    def _now(self) -> int:
        """Steady time [ns]: the watchdog's age source."""
        return self._steady.now().nanoseconds

    def _publish_command(self, volts: float, answers: Time | None = None) -> None:
        """Send ``volts`` [V] (clipped to the DAC span) with its DAC code (quantised here, once); stamped
        with the feedback it ``answers`` in lockstep, else with the node clock."""
        out, code = self._dac.encode(volts)
        msg = ValveCommand(valve=self.joint, volts=out, dac_counts=code)
        lockstep = self._lockstep and answers is not None
        msg.header.stamp = answers if lockstep else self.get_clock().now().to_msg()
        self._command_pub.publish(msg)
        self._last_command = msg

    def _publish_state(self, feedback: JointState, measurement: float) -> None:
        if not self._state_pub.get_subscription_count():
            return  # no reader (recorder, plot): spare the message
        s = self._pid.state
        msg = PidState(joint=self.joint, setpoint=self._target, measurement=measurement, error=s.error,
                       p_term=s.p, i_term=s.i, d_term=s.d, feedforward=s.feedforward, output=s.output,
                       saturated=s.saturated, held=s.held)
        msg.header.stamp = feedback.header.stamp
        self._state_pub.publish(msg)

    def _report(self, level: int, message: str) -> None:
        """Set the status ``level``, ``message``; at least WARN, naming it, ISSUE_HOLD s after an issue."""
        if self._status == (level, message) and self._issue is None:
            return
        self._status = (level, message)
        if self._issue is not None:
            issue, at = self._issue
            if self._now() - at <= ISSUE_HOLD * 1e9:
                level, message = max(level, WARN), f"{message}; {issue}"
            else:
                self._issue = None
        self._health.set(STATUS, level, message, {"joint": self.joint, "held_updates": self._pid.fault_count,
                                                  "watchdog_timeout": self._watchdog.timeout})

    def shutdown(self) -> None:
        """Send the valve to its centre if the ROS context is still up (called by the runner)."""
        if rclpy.ok(context=self.context):
            self._publish_command(self._pid.u_center)
            self._command_pub.wait_for_all_acked(Duration(seconds=0.5))


NODE_CLASS = JointPid
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def main() -> None:
    """Entry point: ``python -m spanmorph_ros.nodes.joint_pid --ros-args -p joint:=shoulder ...``."""
    raise SystemExit(run(lambda: JointPid()))


if __name__ == "__main__":
    main()
