"""valve_driver: /valve/<joint>/command in; /rig/raw, /rig/pressure/<muscle>, /rig/supply (and /clock) out.

The node adapts a backend (:mod:`spanmorph_ros.backends`; parameter ``backend``, read-only) to
ROS. Every valid ValveCommand is held until the next one, and the valve gets exactly its
``dac_counts`` (the board receives that code; the simulated plant applies it without rounding
again). Refused, with a WARN, and the valve keeps its last good command: ``volts`` NaN, infinite or
outside 0-10 V, ``dac_counts`` outside the DAC's range or more than half a DAC step from ``volts``
(the DAC is the rig-wide ``dac`` section, which both backends declare), and a ``valve`` field that
is not the topic's valve (another valve's name, or empty: a command applies only to the valve it
names).
Every sample becomes one spanmorph_msgs/RawSample on /rig/raw (ADC counts, ``mcu_time_us`` the
device clock, ``seq`` its sample counter) and one sensor_msgs/FluidPressure per muscle on
/rig/pressure/<muscle> (absolute Pa, decoded from the counts with ``calibration.pressure.*`` as
the hardware's readings would be; variance 0, unknown). A backend that knows the supply pressure
(the simulated rig: its nominal supply and ripple; the board has no supply transducer) also gives
/rig/supply (sensor_msgs/FluidPressure, absolute Pa), which ``spanmorph calibrate plant`` replays.

Timing with the sim backend: by default a steady-clock timer steps the plant every sample period
(real time) and samples are stamped with the node clock. With ``sim.publish_clock`` the node is
the clock of the graph: the timer runs every period / ``sim.real_time_factor``, each step
publishes /clock (sim time = plant time, from 0) and stamps its samples with that time; run every
node with ``use_sim_time``. With ``sim.lockstep`` too (:mod:`spanmorph_ros.core.lockstep`, README
"Lockstep") there is no schedule: the plant steps as soon as every active joint has answered the
latest sample (a ValveCommand stamped with the sample's stamp), or once ``sim.lockstep_timeout`` of
wall time has passed, a stale step (counted, WARN, printed at exit); command ages are then sim time
(a command is fresh at its stamp), so a PID that stops answering gets its valve centred after
``command_timeout`` of sim time. The first step is taken on the initial (centre) commands; until it
has been answered the driver publishes its /clock and sample again every ``HANDSHAKE_PERIOD`` (the
start-up handshake: nodes that join late see it, and none of it is a stale step).
``sim.lockstep_hold`` holds the plant until it is set false: before its first step, or where it is.
In lockstep /clock goes out every ``sim.lockstep_clock_period`` of sim time (and at the first and
the last step): the nodes take their timing from the stamps, and each /clock wakes every node.
``sim.end_time`` stops the stepping at that sim time: the plant holds, and /clock repeats that time
every ``END_CLOCK_PERIOD`` of wall time (as a paused Gazebo's does), so an observer that subscribes
late (bringup's ``--duration`` watch) still learns that the run has ended.

Safety: a valve whose last valid command is older than ``command_timeout`` is centred (the code of
``dac.valve_centre``)
with an ERROR diagnostic (published at once), and recovers with the next valid command (refused
commands do not count); before its first command a valve holds its initial (centre) command, with
a WARN. Command ages and the check (every sample period) are on the steady clock whatever
``use_sim_time`` or ``sim.publish_clock`` say (:mod:`spanmorph_ros.core.freshness`): the valves
are centred within ``command_timeout`` + one sample period of wall time, also on sim time with a
/clock that stops or never comes (``command_timeout`` is wall time: with ``sim.real_time_factor``
below 1 commands come less often and it must cover several slowed periods). Each check renews the
backend's feed lease (``command_timeout``): the board is fed only while the check runs. A backend
fault (e.g. the plant's pressure limit) centres the valves and reports ERROR; /clock keeps
running. ``shutdown()`` centres every valve and closes the backend. A serial port that does not
exist or cannot be opened at start ends the node with exit code 1 and one line naming the port
(``spanmorph bringup`` then stops the graph and exits 1); a port lost while running is a backend
fault: valves centred, reconnects with a backoff.

Diagnostics (``<node>: backend``, ``: sampling``, ``: valves``, refreshed every second of steady
time): the backend's own health, the sample rate (and real-time factor) measured on the steady
clock, and per valve its state, held command and refused commands.
"""

from __future__ import annotations

import functools
import importlib
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure
from spanmorph_msgs.msg import RawSample, ValveCommand

from spanmorph_ros.backends.base import BACKENDS, Backend, BackendStartError, HostTimedBackend
from spanmorph_ros.core.calibration import CountsOutOfRange, PressureParams, PressureSensor
from spanmorph_ros.core.config import ConfigError, iter_specs, param
from spanmorph_ros.core.freshness import Freshness, State
from spanmorph_ros.core.lockstep import StepGate
from spanmorph_ros.core.pacer import Pacer
from spanmorph_ros.core.plant.valve import InvalidCommand
from spanmorph_ros.ros.convert import ns_stamp, stamp_ns
from spanmorph_ros.ros.diagnostics import ERROR, OK, WARN, Health
from spanmorph_ros.ros.params import bind, declare_choice
from spanmorph_ros.ros.runner import run
from spanmorph_ros.ros.topics import CLOCK, PUBLISH_DEPTH, RIG_PRESSURE, RIG_RAW, RIG_SUPPLY, VALVE_COMMAND

__all__ = ["END_CLOCK_PERIOD", "HANDSHAKE_PERIOD", "NODE_CLASS", "REFRESH_PERIOD", "SLOW_FRACTION", "U32",
           "VALVE_STATES", "ClockParams", "DriverParams", "ValveDriver", "exit_code", "main"]

T = TypeVar("T")

STATUS_BACKEND, STATUS_SAMPLING, STATUS_VALVES = "backend", "sampling", "valves"
"""Names of this node's diagnostic statuses (shown as ``<node name>: <status>``)."""
HANDSHAKE_PERIOD = 0.1
"""Lockstep: period of the wall-clock check of the step bound, and of the start-up handshake [s]."""
END_CLOCK_PERIOD = 1.0
"""Wall time [s] between repeats of the end time on /clock while the plant holds at ``sim.end_time``."""
REFRESH_PERIOD = 1.0
"""Steady-clock period of the diagnostic refresh and of the rate measurement [s]."""
SLOW_FRACTION = 0.9
"""A measured sample rate below this fraction of the configured one reports WARN."""
U32 = 0xFFFF_FFFF
VALVE_STATES = {State.WAITING: "waiting", State.FRESH: "active", State.STALE: "centred"}
"""A valve's command freshness as its diagnostic ``<joint>.state`` value."""


@dataclass(frozen=True)
class DriverParams:
    """Sampling and command freshness (ROS parameters ``sample_rate``, ``command_timeout``)."""

    sample_rate: int = param(100, "sensor sample rate: the simulation's sample period, the rate asked of "
                             "the board (read-only)", unit="Hz", lo=1, hi=1000)
    command_timeout: float = param(0.1, "age of a valve's last valid command beyond which the valve is "
                                   "centred (dac.valve_centre), on the steady clock", unit="s", lo=0.001,
                                   hi=10.0)


@dataclass(frozen=True)
class ClockParams:
    """Sim time (ROS parameters ``sim.publish_clock``, ``sim.real_time_factor``; sim backend only)."""

    publish_clock: bool = param(False, "publish /clock and step the simulation in sim time; run every node "
                                "with use_sim_time (read-only)")
    real_time_factor: float = param(1.0, "simulated seconds per wall second with publish_clock (the "
                                    "achieved factor is in the sampling diagnostic); at least 0.25: "
                                    "slower, a sample period of wall time nears the safety timeouts, "
                                    "which run on the steady clock; not used in lockstep", lo=0.25, hi=100.0)
    lockstep: bool = param(False, "with publish_clock: step the plant only when every active joint has "
                           "answered the latest sample (README, Lockstep); every node then runs with "
                           "lockstep (read-only)")
    lockstep_timeout: float = param(1.0, "lockstep: wall time a step waits for the answers, then it steps "
                                    "on the commands held and counts a stale step", unit="s", lo=0.01,
                                    hi=600.0)
    lockstep_hold: bool = param(False, "lockstep: hold the plant (before its first step, or where it is) "
                                "until this is set false at run time; spanmorph bringup --record releases it "
                                "once the recorder has subscribed")
    lockstep_clock_period: float = param(0.05, "lockstep: /clock is published every this much sim time "
                                         "(and at the first and the last step); the graph's timing comes "
                                         "from the message stamps, and each /clock wakes every node",
                                         unit="s", lo=0.0, hi=10.0)
    end_time: float = param(0.0, "sim time at which the plant stops stepping and holds (0: never)", unit="s",
                            lo=0.0, hi=1e7)


class ValveDriver(Node):
    """The valve driver; ``kwargs`` go to :class:`rclpy.node.Node` (e.g. parameter_overrides)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("valve_driver", **kwargs)
        self._read_only = {"sample_rate", "sim.publish_clock", "sim.lockstep"}  # and the backend's (_declare)
        backend_name = declare_choice(self, "backend", "sim", tuple(BACKENDS), "the rig behind the driver: "
                                      "sim (simulated plant) or serial (the board)")
        self._params = bind(self, DriverParams, "", self._set_driver).value
        self._clock_params = bind(self, ClockParams, "sim.", self._set_clock).value
        self._pressure = PressureSensor("pressure", bind(self, PressureParams, "calibration.pressure.",
                                                         self._set_pressure).value)
        self.backend: Backend = self._load(backend_name).create(self._declare, self._params.sample_rate)
        self._sim = self.backend if isinstance(self.backend, HostTimedBackend) else None
        publish_clock = self._clock_params.publish_clock
        if publish_clock and self._sim is None:
            raise ConfigError("sim.publish_clock", f"needs a simulated backend; backend {backend_name!r} "
                              "runs on the rig's own clock", f"parameters of node {self.get_name()}")
        if self._clock_params.lockstep and not publish_clock:
            raise ConfigError("sim.lockstep", "needs sim.publish_clock: the plant's steps are the graph's "
                              "clock", f"parameters of node {self.get_name()}")
        self._lockstep = self._clock_params.lockstep
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._sim_ns = 0  # sim time [ns] with publish_clock: the plant time of the latest step
        self._watchdog = Freshness(self.backend.joints, self._params.command_timeout,
                                   (lambda: self._sim_ns) if self._lockstep
                                   else (lambda: self._steady.now().nanoseconds))
        self._gate = StepGate(self.backend.joints)
        self._step_began = 0  # lockstep: steady ns when the current step's sample went out
        self._end_logged = False
        self._out: list[tuple[Any, Any]] = []  # (publisher, message) of the latest step: the handshake's
        self._rejected = dict.fromkeys(self.backend.joints, 0)
        self._refusal: dict[str, str | None] = dict.fromkeys(self.backend.joints)  # latest, until a good one
        self._invalid_pressure = 0
        self._health = Health(self, hardware_id=backend_name)
        self._last_backend: tuple[int, str] | None = None
        self._raw_pub = self.create_publisher(RawSample, RIG_RAW, PUBLISH_DEPTH)
        self._pressure_pubs = [
            self.create_publisher(FluidPressure, RIG_PRESSURE.format(muscle=m), PUBLISH_DEPTH)
            for m in self.backend.muscles]
        self._supply_pub = self.create_publisher(FluidPressure, RIG_SUPPLY, PUBLISH_DEPTH)
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK, PUBLISH_DEPTH) if publish_clock else None
        for joint in self.backend.joints:
            self.create_subscription(ValveCommand, VALVE_COMMAND.format(joint=joint),
                                     functools.partial(self._on_command, joint), 10)
        self._samples = 0
        self._window = (self._steady.now().nanoseconds, 0, 0)  # (steady ns, samples, sim ns) at its start
        if self._sim is not None:  # it notifies from tick(), in this thread: its samples go out from _advance
            self.backend.start(self._report_backend)
        else:  # a thread of the backend's notifies: hand over to the executor
            self.backend.start(self.create_guard_condition(self._service).trigger)
        self._steps = 0  # host-timed backend: steps taken
        self._pacer = Pacer(self._sim.period_ns) if self._sim is not None else None  # their wall schedule
        self._step_timer = self._start_stepping()
        self.create_timer(REFRESH_PERIOD, self._refresh, clock=self._steady)
        self.add_on_set_parameters_callback(self._refuse_read_only)  # after declaring: rclpy calls it then
        self._report_valves()
        self._report_backend()

    # --- parameters -----------------------------------------------------------------------------

    def _load(self, name: str) -> Any:
        """The module of backend ``name`` (imported on demand: each pulls in its own dependencies)."""
        try:
            return importlib.import_module(BACKENDS[name])
        except ModuleNotFoundError as exc:
            if exc.name != BACKENDS[name]:
                raise
            raise ConfigError("backend", f"{name!r}: backend module {BACKENDS[name]} is not installed",
                              f"parameters of node {self.get_name()}") from None

    def _declare(self, cls: type[T], prefix: str) -> T:
        """Bind a backend's parameters (read-only while the driver runs); see backends.base.Declare."""
        self._read_only.update(prefix + name for name, *_ in iter_specs(cls))
        return bind(self, cls, prefix).value

    def _refuse_read_only(self, params: list[Parameter]) -> SetParametersResult:
        fixed = sorted(p.name for p in params if p.name in self._read_only)
        if fixed:
            return SetParametersResult(successful=False, reason=f"{', '.join(fixed)}: read-only while the "
                                       "driver runs (restart it with the new value)")
        return SetParametersResult(successful=True)

    def _set_driver(self, params: DriverParams) -> None:
        self._params = params
        self._watchdog.timeout = params.command_timeout
        self._report_valves()

    def _set_clock(self, params: ClockParams) -> None:
        self._clock_params = params
        self.destroy_timer(self._step_timer)
        self._step_timer = self._start_stepping()
        if self._lockstep and self._steps and self._gate.ready and not params.lockstep_hold:  # released
            self._lockstep_step()

    def _set_pressure(self, params: PressureParams) -> None:
        self._pressure = PressureSensor("pressure", params)

    def _start_stepping(self) -> Any:
        """(Re)start the steady timer of the sampling loop (and command check), fresh schedule from now."""
        if self._lockstep:
            if self._steps == 0 and not self._clock_params.lockstep_hold:
                self._lockstep_step()
            return self.create_timer(HANDSHAKE_PERIOD, self._lockstep_check, clock=self._steady)
        if self._pacer is not None:
            self._pacer.start(self._steady.now().nanoseconds, self._steps, self._factor())
            return self.create_timer(self._pacer.wall_period, self._step, clock=self._steady)
        return self.create_timer(1.0 / self._params.sample_rate, self._expire, clock=self._steady)

    def _factor(self) -> float:
        """Simulated seconds per wall second: ``sim.real_time_factor`` with /clock, else 1."""
        return self._clock_params.real_time_factor if self._clock_pub is not None else 1.0

    # --- commands -------------------------------------------------------------------------------

    def _stamp_ns(self) -> int:
        """Header stamp time [ns]: sim time when the driver publishes /clock, else the node clock."""
        return self._sim_ns if self._clock_pub else self.get_clock().now().nanoseconds

    def _on_command(self, joint: str, msg: ValveCommand) -> None:
        refusal = self._apply(joint, msg)
        if refusal is not None:
            self._rejected[joint] += 1
            first, self._refusal[joint] = self._refusal[joint] is None, refusal
            if first:
                self._report_valves()
            return
        stamp = stamp_ns(msg.header.stamp)
        changed = self._watchdog.fresh(joint, at=stamp if self._lockstep else None)
        if self._refusal[joint] is not None:
            self._refusal[joint] = None
            changed = True
        if changed:
            self._report_valves()
        if self._lockstep and self._gate.answer(joint, stamp) and not self._clock_params.lockstep_hold:
            self._lockstep_step()

    def _apply(self, joint: str, msg: ValveCommand) -> str | None:
        """Hold ``msg`` on the valve of ``joint``; the reason if it is refused, else None."""
        if msg.valve != joint:
            return (f"{VALVE_COMMAND.format(joint=joint)} carried a command for valve {msg.valve!r}, not "
                    f"{joint!r}: refused; the last good command is held")
        try:
            self.backend.command(joint, msg.volts, msg.dac_counts)
        except InvalidCommand as exc:
            return str(exc)
        return None

    # --- sampling -------------------------------------------------------------------------------

    def _step(self) -> None:
        """Take the host-timed backend's steps due by its wall schedule (:mod:`spanmorph_ros.core.pacer`: a
        backlog beyond the catch-up bound is dropped, the simulation then runs behind, reported as slow)."""
        assert self._pacer is not None  # this timer runs only with a host-timed backend
        for _ in range(self._pacer.due(self._steady.now().nanoseconds, self._steps)):
            if self._ended():
                return
            self._advance()

    def _ended(self) -> bool:
        """True once the plant is at ``sim.end_time`` (logged once): it steps no more."""
        end = self._clock_params.end_time
        if end <= 0.0 or self._sim_ns < round(end * 1e9):
            return False
        if not self._end_logged:
            self._end_logged = True
            self.get_logger().info(f"sim.end_time {end:g} s reached: the plant holds")
            if self._clock_pub is not None:
                self.create_timer(END_CLOCK_PERIOD, self._repeat_end_clock, clock=self._steady)
        return True

    def _repeat_end_clock(self) -> None:
        """Publish the end time on /clock again: late subscribers learn where the run stopped."""
        assert self._clock_pub is not None
        self._clock_pub.publish(ClockMsg(clock=ns_stamp(self._sim_ns)))

    def _advance(self) -> None:
        """Step the host-timed backend one period: watchdog check, plant step, /clock, samples."""
        sim = self._sim
        assert sim is not None
        self._expire()
        sim.tick()
        self._steps += 1
        self._out = []
        if self._clock_pub is not None:
            self._sim_ns += sim.period_ns
            if self._clock_due():
                msg = ClockMsg()
                msg.clock = ns_stamp(self._sim_ns)
                self._clock_pub.publish(msg)
                self._out.append((self._clock_pub, msg))
        self._publish_samples()

    def _clock_due(self) -> bool:
        """Whether this step publishes /clock: every step, in lockstep every ``sim.lockstep_clock_period``."""
        period = round(self._clock_params.lockstep_clock_period * 1e9)
        if not self._lockstep or period == 0 or self._steps == 1 or self._ended():
            return True
        assert self._sim is not None  # lockstep needs publish_clock, which needs the sim backend
        return self._sim_ns // period != (self._sim_ns - self._sim.period_ns) // period  # crossed a multiple

    def _lockstep_step(self) -> None:
        """Lockstep: take the next step and wait for the answers to its sample."""
        if self._ended():
            return
        self._advance()
        self._gate.begin(self._sim_ns)
        self._step_began = self._steady.now().nanoseconds

    def _lockstep_check(self) -> None:
        """Lockstep, every HANDSHAKE_PERIOD: repeat the first step's output, or take a stale step."""
        if self._gate.ready or self._ended():
            return
        if not self._gate.answered_once:
            for pub, msg in self._out:
                pub.publish(msg)
            return
        waited = (self._steady.now().nanoseconds - self._step_began) * 1e-9
        if waited >= self._clock_params.lockstep_timeout:
            missing = self._gate.stale()
            self.get_logger().warning(f"stale step at {self._sim_ns * 1e-9:.3f} s: no answer from "
                                      f"{', '.join(missing)} in {waited:.3f} s ({self._gate.stale_steps} "
                                      "stale steps)", throttle_duration_sec=1.0)
            self._lockstep_step()

    def _expire(self) -> None:
        """Centre the valves whose last valid command is older than ``command_timeout``; renew the feed."""
        stale = self._watchdog.expire()
        for joint in stale:
            self.backend.centre(joint)
        self.backend.keepalive(self._params.command_timeout)
        if stale:
            self._report_valves(urgent=True)

    def _service(self) -> None:
        """The backend notified: publish what it queued, report its health if that changed."""
        self._publish_samples()
        self._report_backend()

    def _publish_samples(self) -> None:
        samples = self.backend.poll()
        if not samples:
            return
        joints, muscles = list(self.backend.joints), list(self.backend.muscles)
        for s in samples:
            stamp = ns_stamp(self._stamp_ns())
            raw = RawSample(mcu_time_us=s.time_us, seq=s.seq & U32, joints=joints, pot_counts=s.pot_counts,
                            muscles=muscles, pressure_counts=s.pressure_counts)
            raw.header.stamp = stamp
            self._raw_pub.publish(raw)
            if self._lockstep:
                self._out.append((self._raw_pub, raw))
            for pub, counts in zip(self._pressure_pubs, s.pressure_counts, strict=True):
                try:
                    pa = self._pressure.pressure(counts)
                except CountsOutOfRange:
                    pa = math.nan
                    self._invalid_pressure += 1
                if not pub.get_subscription_count():
                    continue  # no reader: spare the message (a viewer that subscribes gets the next)
                msg = FluidPressure(fluid_pressure=pa, variance=0.0)
                msg.header.stamp = stamp
                pub.publish(msg)
                if self._lockstep:
                    self._out.append((pub, msg))
            if s.supply_pa is not None and self._supply_pub.get_subscription_count():
                supply = FluidPressure(fluid_pressure=s.supply_pa, variance=0.0)
                supply.header.stamp = stamp
                self._supply_pub.publish(supply)
                if self._lockstep:
                    self._out.append((self._supply_pub, supply))
        self._samples += len(samples)

    # --- diagnostics ----------------------------------------------------------------------------

    def _refresh(self) -> None:
        """Once per REFRESH_PERIOD of steady time: every status with fresh values."""
        self._report_backend(force=True)
        self._report_valves()
        self._report_sampling()

    def _report_backend(self, force: bool = False) -> None:
        h = self.backend.health()
        if force or self._last_backend != (h.level, h.message):
            self._last_backend = (int(h.level), h.message)
            self._health.set(STATUS_BACKEND, int(h.level), h.message, h.values)

    def _report_sampling(self) -> None:
        now = self._steady.now().nanoseconds
        t0, n0, sim0 = self._window
        self._window = (now, self._samples, self._sim_ns)
        wall = (now - t0) * 1e-9
        rate = (self._samples - n0) / wall
        factor = self._factor()
        expected = self._params.sample_rate * factor
        values = {"rate_hz": f"{rate:.1f}", "expected_hz": f"{expected:g}", "samples": self._samples,
                  "invalid_pressure_readings": self._invalid_pressure}
        achieved = ""
        if self._clock_pub is not None:
            values["sim_time_s"] = f"{self._sim_ns * 1e-9:.3f}"
            values["real_time_factor"] = f"{(self._sim_ns - sim0) * 1e-9 / wall:.2f}"
            achieved = f", {values['real_time_factor']}x real time (asked {factor:g}x)"
        if self._lockstep:
            self._report_lockstep(values)
        elif rate == 0.0:
            self._health.set(STATUS_SAMPLING, ERROR, f"no samples for {wall:.1f} s", values)
        elif rate < SLOW_FRACTION * expected:
            self._health.set(STATUS_SAMPLING, WARN, f"slow: {rate:.1f} Hz of {expected:g} Hz{achieved}",
                             values)
        else:
            self._health.set(STATUS_SAMPLING, OK, f"{rate:.1f} Hz{achieved}", values)

    def _report_lockstep(self, values: dict[str, object]) -> None:
        """The sampling status in lockstep: steps, stale steps (WARN), the handshake (WARN)."""
        gate = self._gate
        values.update({"lockstep_steps": gate.steps, "stale_steps": gate.stale_steps,
                       **{f"{j}.stale_steps": n for j, n in gate.missed.items()}})
        speed = f"{values['real_time_factor']}x real time"
        if self._ended():
            self._health.set(STATUS_SAMPLING, OK, f"lockstep: at sim.end_time, holding; {gate.stale_steps} "
                             "stale steps", values)
        elif self._clock_params.lockstep_hold:
            self._health.set(STATUS_SAMPLING, OK, "lockstep: held (sim.lockstep_hold)", values)
        elif not gate.answered_once:
            self._health.set(STATUS_SAMPLING, WARN, "lockstep: waiting for the first answers (from "
                             f"{', '.join(gate.waiting)}); the plant holds", values)
        elif gate.stale_steps:
            self._health.set(STATUS_SAMPLING, WARN, f"lockstep: {speed}; {gate.stale_steps} stale steps "
                             "(not answered within sim.lockstep_timeout)", values)
        else:
            self._health.set(STATUS_SAMPLING, OK, f"lockstep: {speed}, 0 stale steps", values)

    def _report_valves(self, urgent: bool = False) -> None:
        """Set the valves status; published at once if its level changed or ``urgent`` (a valve centred)."""
        level = OK
        parts = []
        values: dict[str, object] = {"command_timeout_s": f"{self._watchdog.timeout:g}"}
        for joint, held in zip(self.backend.joints, self.backend.held, strict=True):
            state = self._watchdog.state(joint)
            age = self._watchdog.age(joint)
            if state is State.WAITING:
                level = max(level, WARN)
                parts.append(f"{joint}: waiting for {VALVE_COMMAND.format(joint=joint)}, "
                             f"holding {held:.3f} V")
            elif state is State.STALE:
                level = ERROR
                parts.append(f"{joint}: centred, no valid command for {age:.3f} s "
                             f"(timeout {self._watchdog.timeout:g} s)")
            else:
                parts.append(f"{joint}: {held:.3f} V")
            refusal = self._refusal[joint]
            if refusal is not None:
                level = max(level, WARN)
                parts.append(refusal)
            values.update({f"{joint}.state": VALVE_STATES[state], f"{joint}.command_v": f"{held:.4f}",
                           f"{joint}.rejected": self._rejected[joint],
                           f"{joint}.command_age_s": "-" if age is None else f"{age:.3f}"})
        self._health.set(STATUS_VALVES, level, "; ".join(parts), values, urgent)

    def shutdown(self) -> None:
        """Centre every valve and close the backend (called by the runner); lockstep: print the tally."""
        if self._lockstep:
            print(f"[valve_driver] {self._gate.tally(self._sim_ns).line()}", file=sys.stderr, flush=True)
        self.backend.centre()
        self.backend.close()


NODE_CLASS = ValveDriver
"""The node this module runs (``rig_container`` builds it with its process' ``--ros-args``)."""


def exit_code(start: Callable[[], int]) -> int:
    """The exit code of ``start()`` (a runner running the driver); 1, with one line, when the backend
    cannot reach the rig at start (see the module doc)."""
    try:
        return start()
    except BackendStartError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


def main() -> None:
    """Entry point: ``python -m spanmorph_ros.nodes.valve_driver --ros-args --params-file <rig.yaml>``."""
    raise SystemExit(exit_code(lambda: run(lambda: ValveDriver())))


if __name__ == "__main__":
    main()
