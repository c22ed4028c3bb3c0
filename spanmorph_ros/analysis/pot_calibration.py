"""Potentiometer calibration through the live graph: each joint driven to its end stops, open loop.

:func:`calibrate_pots` starts the graph's ``valve_driver`` (sim or serial backend) and
``potentiometer_publisher`` as processes, with the parameters ``build_graph`` gives them (bringup's
checks), and then, from this process, commands every active valve at ``rate``:

1. the centre (``dac.valve_centre``) until raw samples flow and the driver has subscribed;
2. a ramp at ``ramp_rate`` to ``dac.u_lo`` on the calibrated joints, held until their counts settle
   (the mean over the last ``window`` within ``settle_tolerance`` of the mean over the window
   before, after ``min_hold`` at least): the counts of that last window are the lower stop;
3. a ramp to ``dac.u_hi``, every count on the way kept (the travel), held until settled: the upper
   stop;
4. a ramp back to the centre; then, also after an error or Ctrl-C, the centre on every valve for
   ``centre_hold`` before the graph is stopped (the valve driver centres a valve whose commands
   stop, on its own, as well).

A joint not calibrated is held at the centre. ``u_hi`` drives a joint toward its upper stop (muscle
A, docs/plant.md); on a rig plumbed the other way the counts come out reversed, which
:func:`~spanmorph_ros.core.end_stops.derive` refuses. The angles ``potentiometer_publisher`` read at
each stop (/joints/state, with the calibration the graph ran with) are kept beside the counts, so
the report shows the old calibration's error at the stops.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spanmorph_ros.core.calibration import PotentiometerParams, PotParams
from spanmorph_ros.core.config import WILDCARD, build, parse_value, read_params_file, unflatten
from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.end_stops import EndStopParams, StopChecks, StopReading, derive, reading
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.graph import Graph, Supervisor
from spanmorph_ros.ros.dds import DISCOVERY_ENV
from spanmorph_ros.ros.interrupt import deferred_interrupt
from spanmorph_ros.ros.topics import JOINTS_STATE, RIG_RAW, VALVE_COMMAND

__all__ = ["NODES", "JointCalibration", "PotCalibrationError", "PotRunOptions", "calibrate_pots",
           "node_values", "range_error"]

NODES = ("valve_driver", "potentiometer_publisher")
"""The rig nodes the calibration runs (``only`` of the graph)."""


class PotCalibrationError(RuntimeError):
    """The live graph could not run the calibration (not connected, a node exited, no settling)."""


@dataclass(frozen=True)
class PotRunOptions:
    """How the valves are driven and when a joint is at rest (wall clock)."""

    rate: float = 50.0
    """Valve commands per second [Hz]; well above 1 / the driver's ``command_timeout``."""
    ramp_rate: float = 1.0
    """Slope of the ramps [V/s]: the joints move slowly into their stops."""
    window: float = 1.0
    """Length of the windows the settling is judged on, and of the reading [s]."""
    settle_tolerance: float = 0.3
    """Largest change of the window mean that counts as at rest [counts]."""
    min_hold: float = 2.0
    """Shortest hold at a stop [s]."""
    settle_timeout: float = 30.0
    """Longest hold at a stop before the joint is reported as not settling [s]."""
    up_timeout: float = 20.0
    """Longest wait for the graph to connect [s]."""
    centre_hold: float = 0.5
    """Centre commands sent at the end, before the graph is stopped [s]."""
    stop_timeout: float = 5.0
    """Longest wait for the nodes to stop after SIGINT (then SIGKILL) [s]."""


@dataclass(frozen=True)
class JointCalibration:
    """One joint's calibration from its end stops."""

    joint: str
    stops: tuple[float, float]
    """The angles [rad] of the lower and upper stop (``end_stops.<joint>``)."""
    stops_assumed: bool
    """No ``end_stops.<joint>`` was given: the stops are Table 1's joint limits."""
    lower: StopReading
    upper: StopReading
    before: PotParams
    """The calibration the graph ran with."""
    after: PotParams
    read_before: tuple[float, float]
    """Angles [rad] potentiometer_publisher published at rest at each stop, with ``before``."""


def node_values(graph: Graph, node: str) -> dict[str, Any]:
    """The parameters ``node`` starts with in ``graph``, nested by their dots: its sections of the
    params files in order (``/**`` first in each), then the graph's own values for it (``--set``).

    Raises:
        ConfigError: a params file cannot be read (the graph has checked them).
    """
    flat: dict[str, Any] = {}
    for path in graph.params_files:
        sections = read_params_file(path)
        for name in (WILDCARD, node, "/" + node):
            flat.update(sections.get(name, {}))
    spec = next(n for n in graph.nodes if n.name == node)
    flat.update({k: parse_value(v) for k, v in spec.params.items()})
    return unflatten(flat)


def range_error(true: PotParams, found: PotParams, stops: tuple[float, float], points: int = 101) -> float:
    """Largest error [rad] over the stops' range of angles read with ``found`` off a ``true`` potentiometer
    (counts unrounded)."""
    lo, hi = stops
    worst = 0.0
    for k in range(points):
        angle = lo + (hi - lo) * k / (points - 1)
        counts = true.offset_counts + true.sign * true.counts_per_rad * angle
        worst = max(worst, abs(found.sign * (counts - found.offset_counts) / found.counts_per_rad - angle))
    return worst


def calibrate_pots(graph: Graph, joints: Sequence[str], log_dir: Path | None = None,
                   options: PotRunOptions | None = None, checks: StopChecks | None = None,
                   say: Callable[[str], None] | None = None) -> list[JointCalibration]:
    """Drive ``joints`` to both end stops through ``graph``'s valve driver and read their calibration.

    ``graph`` is one of :data:`NODES` only (``build_graph`` with ``only``); ``say`` gets a line per
    phase. The valves are centred when this returns or raises, KeyboardInterrupt included.

    Raises:
        PotCalibrationError: the graph did not connect, a node exited, a joint did not settle.
        PotCheckError: a joint's readings admit no calibration (core.end_stops).
        ConfigError: the graph's potentiometer_publisher or ``dac`` parameters are invalid.
    """
    options = options or PotRunOptions()
    say = say or (lambda _line: None)
    pot_values = node_values(graph, "potentiometer_publisher")
    adc = build(PotentiometerParams, pot_values.get("calibration", {}), prefix="calibration.")
    stops = build(EndStopParams, pot_values.get("end_stops", {}), prefix="end_stops.")
    given = pot_values.get("end_stops", {})
    dac = Dac(build(DacParams, node_values(graph, "valve_driver").get("dac", {}), prefix="dac."))
    for j in joints:
        lo, hi = (math.degrees(a) for a in getattr(stops, j))
        say(f"{j}: end stops {lo:.2f}-{hi:.2f} deg " + (f"(end_stops.{j})" if j in given else
            f"ASSUMED: no end_stops.{j} in the params, so Table 1's joint limits; measure the joint's "
            "rest angles when fully driven and set them, for a true calibration"))
    sup = Supervisor({**os.environ, DISCOVERY_ENV: graph.discovery_range}, log_dir)
    try:
        for spec in graph.nodes:
            sup.start(spec, graph.params_files)
        with _Link(sup, dac, options) as link:
            try:
                link.connect()
                say("graph connected: valves centred")
                lower = link.stop(joints, dac.params.u_lo, "lower", say)
                travel_from = len(link.raw)
                upper = link.stop(joints, dac.params.u_hi, "upper", say)
                travel = {j: [c[j] for _t, c in list(link.raw)[travel_from:] if j in c] for j in joints}
                link.ramp(joints, dac.params.u_hi, dac.params.valve_centre)
            finally:
                link.centre()
    finally:
        sup.stop_all(timeout=options.stop_timeout)
    results = []
    for j in joints:
        before = getattr(adc, j)
        after = derive(j, lower[j][0], upper[j][0], travel[j], getattr(stops, j), adc, before.sign, checks)
        results.append(JointCalibration(j, getattr(stops, j), j not in given, lower[j][0], upper[j][0],
                                        before, after, (lower[j][1], upper[j][1])))
    return results


class _Link:
    """This process' node on the graph: valve commands out at ``rate``, raw counts and angles in."""

    def __init__(self, sup: Supervisor, dac: Dac, options: PotRunOptions) -> None:
        self._sup, self._dac, self._options = sup, dac, options
        self._volts = dict.fromkeys(ACTIVE_JOINTS, dac.params.valve_centre)
        self.raw: deque[tuple[float, dict[str, int]]] = deque()  # (receive time [s], counts by joint)
        self.angles: deque[tuple[float, dict[str, float]]] = deque()  # (receive time [s], angle by joint)

    def __enter__(self) -> _Link:
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from spanmorph_msgs.msg import RawSample, ValveCommand

        from spanmorph_ros.ros import dds

        self._rclpy = rclpy
        self._message = ValveCommand
        dds.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        self._node = Node("spanmorph_calibrate_pots")
        self._pubs = {j: self._node.create_publisher(ValveCommand, VALVE_COMMAND.format(joint=j), 10)
                      for j in ACTIVE_JOINTS}
        self._node.create_subscription(RawSample, RIG_RAW, self._on_raw, 100)
        self._node.create_subscription(JointState, JOINTS_STATE, self._on_state, 100)
        self._next = time.monotonic()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._node.destroy_node()
        self._rclpy.try_shutdown()

    def _on_raw(self, msg: Any) -> None:
        self.raw.append((time.monotonic(), dict(zip(msg.joints, msg.pot_counts, strict=False))))

    def _on_state(self, msg: Any) -> None:
        self.angles.append((time.monotonic(), dict(zip(msg.name, msg.position, strict=False))))

    def tick(self) -> None:
        """Publish the held commands on every valve, then spin until the next tick; checks the graph."""
        with deferred_interrupt():  # a KeyboardInterrupt inside rclpy would come out as a RuntimeError
            for j, command in self._volts.items():
                volts, code = self._dac.encode(command)
                self._pubs[j].publish(self._message(valve=j, volts=volts, dac_counts=code))
            self._next += 1.0 / self._options.rate
            while (wait := self._next - time.monotonic()) > 0:
                self._rclpy.spin_once(self._node, timeout_sec=wait)
        if self._next < time.monotonic() - 1.0:  # far behind (a loaded machine): no burst to catch up
            self._next = time.monotonic()
        exited = [f"/{c.spec.name} (exit code {c.proc.returncode})" for c in self._sup.dead()]
        if exited:
            raise PotCalibrationError(f"{', '.join(exited)} exited during the calibration")

    def connect(self) -> None:
        """Centre commands until raw samples and joint states flow and the driver has subscribed."""
        deadline = time.monotonic() + self._options.up_timeout
        subscribed = lambda: all(p.get_subscription_count() for p in self._pubs.values())
        while not (self.raw and self.angles and subscribed()):
            if time.monotonic() > deadline:
                flowing = lambda q: "flowing" if q else "silent"
                raise PotCalibrationError(
                    f"graph not connected after {self._options.up_timeout:g} s: "
                    f"{RIG_RAW} {flowing(self.raw)}, "
                    f"{JOINTS_STATE} {flowing(self.angles)}, the valve driver "
                    f"{'subscribed' if subscribed() else 'not subscribed'} to the commands")
            self.tick()

    def ramp(self, joints: Sequence[str], start: float, end: float) -> None:
        """Move ``joints``' commands from ``start`` to ``end`` [V] at ``ramp_rate``."""
        steps = max(1, math.ceil(abs(end - start) / self._options.ramp_rate * self._options.rate))
        for k in range(1, steps + 1):
            for j in joints:
                self._volts[j] = start + (end - start) * k / steps
            self.tick()

    def stop(self, joints: Sequence[str], volts: float, name: str, say: Callable[[str], None]
             ) -> dict[str, tuple[StopReading, float]]:
        """Ramp ``joints`` to ``volts`` and hold until at rest; (reading, mean published angle) by joint."""
        start = self._volts[joints[0]]
        say(f"driving {', '.join(joints)} to the {name} stop ({volts:g} V)")
        self.ramp(joints, start, volts)
        t0 = time.monotonic()
        w = self._options.window
        while True:
            self.tick()
            now = time.monotonic()
            if now - t0 < max(self._options.min_hold, 2 * w):
                continue
            moving = {j: shift for j in joints
                      if (shift := self._shift(j, now, w)) is None or shift > self._options.settle_tolerance}
            if not moving:
                break
            if now - t0 > self._options.settle_timeout:
                shown = ", ".join(f"{j} ({'no counts' if s is None else f'{s:.1f} counts/{w:g} s'})"
                                  for j, s in moving.items())
                raise PotCalibrationError(f"not at rest at the {name} stop after "
                                          f"{self._options.settle_timeout:g} s: {shown}")
        now = time.monotonic()
        out = {}
        for j in joints:
            counts = [c[j] for t, c in self.raw if t >= now - w and j in c]
            angles = [a[j] for t, a in self.angles if t >= now - w and j in a and math.isfinite(a[j])]
            out[j] = (reading(counts), statistics.fmean(angles) if angles else math.nan)
            say(f"  {j}: {out[j][0].mean:.1f} counts (std {out[j][0].std:.2f}) at the {name} stop")
        return out

    def _shift(self, joint: str, now: float, w: float) -> float | None:
        """|mean of the last window - mean of the one before| [counts]; None without counts in both."""
        last = [c[joint] for t, c in self.raw if t >= now - w and joint in c]
        before = [c[joint] for t, c in self.raw if now - 2 * w <= t < now - w and joint in c]
        if not last or not before:
            return None
        return abs(statistics.fmean(last) - statistics.fmean(before))

    def centre(self) -> None:
        """The centre on every valve for ``centre_hold``."""
        self._volts = dict.fromkeys(ACTIVE_JOINTS, self._dac.params.valve_centre)
        for _ in range(max(1, round(self._options.centre_hold * self._options.rate))):
            try:
                self.tick()
            except PotCalibrationError:
                return  # a node exited: the valve driver's own timeout centres, if it still runs
