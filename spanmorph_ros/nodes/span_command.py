"""span_command: span setpoints and built-in profiles -> rate-limited ``/span/command`` at a fixed rate.

Every 1/``publish_rate`` s on the node clock (so ``use_sim_time`` works) the node evaluates the
running profile (``profile.*``, see :mod:`spanmorph_ros.core.profiles`), saturates it to the
``span_map`` domain and publishes it (spanmorph_msgs/SpanCommand, % of max span, stamped with the
tick's time) through the extension and retraction rate limiter (``max_extension_rate``,
``max_retraction_rate`` [%/s]). A profile starts at the first tick after it is set and the limiter
carries the command over, so no change makes the command jump.

With ``lockstep`` (:mod:`spanmorph_ros.core.lockstep`) the node ticks once per plant sample
instead (/rig/raw), at the sample's stamp, and ``publish_rate`` is not used: every step of the
simulated plant gets one command. A sample that repeats the last tick's stamp (the driver's
start-up handshake) publishes the same command again.

``/span/setpoint`` (std_msgs/Float64, %) switches the profile to ``hold`` at that value by setting
``profile.kind`` and ``profile.offset``, so the parameters always tell what runs. NaN, inf and
out-of-domain setpoints are refused (logged, ERROR on ``/diagnostics``) and the running profile is
kept; with ``span_map.out_of_domain: clamp`` an out-of-domain setpoint is saturated instead (WARN).
``/wing/area/setpoint`` (std_msgs/Float64, m^2 of the semi-span) and ``/wing/area/setpoint_pct``
(% of the fully extended area) do the same with the span whose pose has that area
(:mod:`spanmorph_ros.core.planform`, section ``wing_area``, with ``geometry`` and ``span_map``); an
area the span domain cannot reach, NaN or inf is refused the same way (ERROR, profile kept), and
so is every area where the planform has no inverse (an area that does not rise with the span, as
in the ``general_3r`` and ``paper_literal`` IK modes).
A ``profile.*`` change that would leave the domain, or names a missing or malformed CSV table,
is rejected with the reason. If the clock goes back (a simulation restarted), the profile restarts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from spanmorph_msgs.msg import RawSample
from spanmorph_msgs.msg import SpanCommand as SpanCommandMsg
from std_msgs.msg import Float64

from spanmorph_ros.config_files import config_dir
from spanmorph_ros.core.config import ConfigError, build, param, to_flat, unflatten
from spanmorph_ros.core.kinematics import KinematicsParams
from spanmorph_ros.core.mapping import MappingParams, SpanDomainError, domain_span
from spanmorph_ros.core.planform import AreaRangeError, Planform, PlanformParams, planform
from spanmorph_ros.core.profiles import ProfileParams, RateLimiter, RateLimits, SpanProfile, make_profile
from spanmorph_ros.ros.convert import stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind, declare_lockstep
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import (
    PUBLISH_DEPTH,
    RIG_RAW,
    SPAN_COMMAND,
    SPAN_SETPOINT,
    WING_AREA_SETPOINT,
    WING_AREA_SETPOINT_PCT,
)

__all__ = ["NODE_CLASS", "PROFILE_PREFIX", "SpanCommand", "SpanCommandParams", "main"]

PROFILE_PREFIX = "profile."


@dataclass(frozen=True)
class SpanCommandParams:
    """Node-level parameters of span_command (no prefix)."""

    publish_rate: float = param(50.0, "rate of /span/command on the node clock (not used with lockstep: "
                                "one command per plant sample, /rig/raw)", unit="Hz", lo=1.0, hi=1000.0)


def _seconds(later: Time, earlier: Time) -> float:
    return (later - earlier).nanoseconds * 1e-9


class SpanCommand(Node):
    """The span command generator (see the module doc). ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("span_command", **kwargs)
        self._health = Health(self)
        self._mapping = bind(self, MappingParams, "span_map.")
        self._geometry = bind(self, KinematicsParams, "geometry.")
        self._planform = bind(self, PlanformParams, "wing_area.")
        self._limits = bind(self, RateLimits, on_change=self._set_limits)
        self._params = bind(self, SpanCommandParams, on_change=self._set_rate)
        self._profile_params = bind(self, ProfileParams, PROFILE_PREFIX, on_change=self._start_profile)
        self.add_on_set_parameters_callback(self._check_profile)  # runs before the binding's own check
        self._profile = self._load(self._profile_params.value)
        self._started: Time | None = None  # set by the first tick of the profile
        self._last_tick: Time | None = None
        self._limiter = RateLimiter(self._limits.value, self._bounded(self._profile.at(0.0)))
        self._pub = self.create_publisher(SpanCommandMsg, SPAN_COMMAND, PUBLISH_DEPTH)
        self._last_msg: SpanCommandMsg | None = None
        self.create_subscription(Float64, SPAN_SETPOINT, self._on_setpoint, 10)
        self.create_subscription(Float64, WING_AREA_SETPOINT, self._on_area_m2, 10)
        self.create_subscription(Float64, WING_AREA_SETPOINT_PCT, self._on_area_pct, 10)
        self._timer = None
        if declare_lockstep(self):
            self.create_subscription(RawSample, RIG_RAW, self._on_sample, 10)
        else:
            self._timer = self.create_timer(1.0 / self._params.value.publish_rate,
                                            lambda: self._tick(self.get_clock().now()))
        self._health.set("setpoint", OK, "no setpoint refused")

    def _load(self, params: ProfileParams) -> SpanProfile:
        """The profile ``params`` describe, checked against the span domain (raises ProfileError)."""
        profile = make_profile(params, search=(config_dir(),))
        domain = self._mapping.value
        profile.require_within(domain.domain_lo, domain.domain_hi)
        return profile

    def _bounded(self, span_pct: float) -> float:
        domain = self._mapping.value
        return min(max(span_pct, domain.domain_lo), domain.domain_hi)

    def _check_profile(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name[len(PROFILE_PREFIX):]: p.value for p in params if p.name.startswith(PROFILE_PREFIX)}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            flat = {**to_flat(self._profile_params.value), **changes}
            self._load(build(ProfileParams, unflatten(flat), prefix=PROFILE_PREFIX))
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _start_profile(self, params: ProfileParams) -> None:
        self._profile = self._load(params)
        self._started = None
        self._health.set("setpoint", OK, "no setpoint refused since the last profile change")
        self.get_logger().info(f"profile {params.kind}: {to_flat(params)}")

    def _set_limits(self, limits: RateLimits) -> None:
        self._limiter.limits = limits

    def _set_rate(self, params: SpanCommandParams) -> None:
        if self._timer is not None:
            self._timer.timer_period_ns = round(1e9 / params.publish_rate)

    def _wing(self) -> Planform:
        """The planform of the current ``wing_area``, ``geometry`` and ``span_map`` (built once each)."""
        return planform(self._planform.value, self._geometry.value, self._mapping.value)

    def _on_area_m2(self, msg: Float64) -> None:
        self._on_area(msg.data, msg.data)

    def _on_area_pct(self, msg: Float64) -> None:
        self._on_area(self._wing().area_of_pct(msg.data), msg.data, "%")

    def _on_area(self, area: float, given: float, unit: str = "m^2") -> None:
        """An area setpoint [m^2] (``given`` in ``unit``): hold the span whose pose has it."""
        try:
            span = self._wing().span_of_area(area)
        except (AreaRangeError, ConfigError) as exc:
            kind = self._profile.params.kind
            self.get_logger().error(f"area setpoint {given:g} {unit} refused: {exc}; keeping the {kind} "
                                    "profile")
            self._health.set("setpoint", ERROR, f"refused: {exc}", {"refused_area": f"{given:g} {unit}",
                                                                   "profile": kind})
            return
        self._hold(span, f"area {given:g} {unit}: span {span:.3f} %")

    def _on_setpoint(self, msg: Float64) -> None:
        kind = self._profile.params.kind
        try:
            hold = domain_span(msg.data, self._mapping.value)
        except SpanDomainError as exc:
            self.get_logger().error(f"setpoint refused: {exc}; keeping the {kind} profile")
            self._health.set("setpoint", ERROR, f"refused: {exc}", {"refused_pct": msg.data, "profile": kind})
            return
        if self._hold(hold, f"setpoint {msg.data:g} %") and hold != msg.data:
            self.get_logger().warning(f"setpoint {msg.data:g} % saturated to {hold:g} %")
            self._health.set("setpoint", WARN, f"setpoint {msg.data:g} % saturated to the domain",
                             {"requested_pct": msg.data, "hold_pct": hold})

    def _hold(self, span: float, what: str) -> bool:
        """Switch the profile to ``hold`` at ``span`` [%] (``what`` names the request); whether it did."""
        result = self.set_parameters_atomically([Parameter(PROFILE_PREFIX + "kind", value="hold"),
                                                 Parameter(PROFILE_PREFIX + "offset", value=span)])
        if not result.successful:
            self.get_logger().error(f"{what} refused: {result.reason}")
            self._health.set("setpoint", ERROR, f"refused: {result.reason}", {"refused_pct": span})
        return bool(result.successful)

    def _on_sample(self, msg: RawSample) -> None:
        """Lockstep: one tick per plant sample, at its stamp; a repeated stamp repeats the command."""
        stamp = msg.header.stamp
        if self._last_msg is not None and stamp_ns(stamp) == stamp_ns(self._last_msg.header.stamp):
            self._pub.publish(self._last_msg)
            return
        self._tick(Time.from_msg(stamp, clock_type=self.get_clock().clock_type))

    def _tick(self, now: Time) -> None:
        """Evaluate the profile at ``now`` (node clock) and publish the rate-limited command."""
        dt = 0.0 if self._last_tick is None else _seconds(now, self._last_tick)
        if dt < 0.0:
            self.get_logger().warning(f"clock went back by {-dt:.3f} s; restarting the profile")
            self._started, dt = None, 0.0
        if self._started is None:
            self._started = now
        self._last_tick = now
        wanted = self._profile.at(_seconds(now, self._started))
        goal = self._bounded(wanted)
        command = self._limiter.step(goal, dt)
        out = SpanCommandMsg(span_pct=command)
        out.header.stamp = now.to_msg()
        self._pub.publish(out)
        self._last_msg = out
        values = {"profile": self._profile.params.kind, "profile_pct": wanted, "command_pct": command}
        if goal != wanted:
            self._health.set("command", WARN, "profile saturated at the span domain", values)
        else:
            self._health.set("command", OK, "rate limited" if command != goal else "tracking", values)


NODE_CLASS = SpanCommand
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def main() -> None:
    """Run the span_command node until SIGINT/SIGTERM."""
    raise SystemExit(run(lambda: SpanCommand()))


if __name__ == "__main__":
    main()
