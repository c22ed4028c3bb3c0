"""The frequency-response sweep of paper §II.A.2 run through the live ROS graph, open loop.

For each swept joint in turn, :func:`run_live_sweep` starts ``valve_driver`` (sim or serial
backend), ``potentiometer_publisher`` and a ``recorder`` (the joint's valve command and
/joints/state into ``<out>/bag_<joint>``) as processes, as bringup does; no PID, no
span_command. It then publishes ``u = offset + amplitude sin(w t)`` [V] on
``/valve/<joint>/command`` every ``dt`` (50 Hz as the paper), each frequency of
:func:`~spanmorph_ros.analysis.sweep.plan` from phase 0 for its settle + analysed cycles, while
every other valve is held at the centre (``dac.valve_centre``); then stops the graph (the
recorder closes the bag on SIGINT). The bag is analysed by
:func:`~spanmorph_ros.analysis.sweep.analyse_bag`. ``volts`` is the DAC output (the command
quantised once with the rig YAML's ``dac`` section), ``dac_counts`` its code; the centre held on
the other valves is ``dac.valve_centre`` with its code (:attr:`~spanmorph_ros.core.dac.Dac.centre`).
A new graph per joint also restarts the simulated plant from its initial state, like the offline
sweep's runs.

Timing with the sim backend: lockstep (:mod:`spanmorph_ros.core.lockstep`; the graph's nodes get
the parameters ``build_graph`` gives with ``lockstep``). This process takes the place of the
PIDs: it answers every /joints/state sample stamped t with a command on every active valve
stamped t, and the driver steps the plant only once both are in, so the sweep does not depend on
the machine's load. The plant's first step (0 to one sample period P, ``sample_rate`` of the
driver) is taken on the centre, and the driver holds it there until the graph is connected; then
sweep sample n holds over sim time [P + n dt, P + (n + 1) dt) exactly (``dt`` a multiple of P;
otherwise from the first step at or after that time), and the driver stops the plant at the end
of the last one (``sim.end_time``), the joint state at its end recorded. Nothing is late; the
driver prints its stale steps (answers that did not come within ``sim.lockstep_timeout``, none
expected) at exit in ``<out>/logs/valve_driver.log``.

Timing with the serial backend (or ``lockstep=False``): real time. Commands are published on a
fixed schedule of the node clock and stamped with their scheduled time (the stamps are exactly
``dt`` apart, so resampling the bag onto the ``dt`` grid never picks a neighbouring command because
of publication jitter); a command published more than ``dt / 2`` after its scheduled time is
counted as late.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spanmorph_ros.analysis.sweep import SweepError, SweepOptions, plan
from spanmorph_ros.core.config import param, read_ros_params
from spanmorph_ros.core.dac import Dac, load_dac_params
from spanmorph_ros.core.joints import ACTIVE_JOINTS
from spanmorph_ros.graph import GraphError, NodeSpec, Supervisor, build_graph, rig_graph
from spanmorph_ros.ros.interrupt import spin_once
from spanmorph_ros.ros.topics import JOINTS_STATE, VALVE_COMMAND

__all__ = ["LIVE_NODES", "LiveOptions", "LiveRun", "LiveSweepError", "graph_specs", "load_dac",
           "run_live_sweep", "sample_period_ns", "schedule", "sweep_span_ns"]

LIVE_NODES = ("valve_driver", "potentiometer_publisher")
"""The rig nodes an open-loop sweep needs (modules of :func:`~spanmorph_ros.graph.rig_graph`)."""


class LiveSweepError(SweepError):
    """The live graph could not run the sweep (a node not up or exited, a bag folder exists)."""


@dataclass(frozen=True)
class LiveOptions:
    """How the live sweep drives the graph."""

    up_timeout: float = param(20.0, "longest wait for the nodes to start and the topics to connect; in "
                              "lockstep also for the next sample", unit="s", lo=1.0, hi=300.0)
    stop_timeout: float = param(5.0, "longest wait for the nodes to stop after SIGINT (then SIGKILL)",
                                unit="s", lo=0.5, hi=60.0)
    connect_margin: float = param(0.5, "extra wait once the topics are matched (the recorder's "
                                  "subscriptions to complete)", unit="s", lo=0.0, hi=10.0)
    tail: float = param(0.2, "real time: time the graph runs on after the last sweep command (the other "
                        "valves still held), so that the joint state covers that command's period", unit="s",
                        lo=0.0, hi=10.0)
    end_grace: float = param(1.0, "lockstep: wall time the graph runs on once the last joint state is "
                             "in, for the recorder to receive it", unit="s", lo=0.0, hi=10.0)
    progress_period: float = param(0.5, "period of the progress reports", unit="s", lo=0.02, hi=60.0)


@dataclass(frozen=True)
class LiveRun:
    """What one joint's live sweep produced: its bag, samples published, late ones, graph exit codes."""

    joint: str
    bag: Path
    samples: int
    late: int
    exit_codes: dict[str, int]
    lockstep: bool = False
    """The graph ran in lockstep with the simulated plant."""


def schedule(options: SweepOptions) -> list[tuple[float, int]]:
    """``(omega [rad/s], samples)`` per frequency: whole settle + analysed cycles at ``dt``, as a sim run."""
    return [(r.omega, max(1, round((r.settle_cycles + r.cycles) * 2 * math.pi / r.omega / options.dt)))
            for r in plan(options)]


def load_dac(config: Path) -> Dac:
    """The host's DAC (the rig YAML's ``dac`` section under ``/**``).

    Raises:
        ConfigError: the section is invalid (naming the file and key).
    """
    return Dac(load_dac_params(config))


def sample_period_ns(config: Path) -> int:
    """The valve driver's sample period [ns]: its ``sample_rate`` in ``config`` (or the default)."""
    from spanmorph_ros.graph.parameters import NODE_PARAMETERS

    default = NODE_PARAMETERS["valve_driver"].params("sim")["sample_rate"].default
    return round(1e9 / int(read_ros_params(config, "valve_driver").get("sample_rate", default)))


def sweep_span_ns(options: SweepOptions, period_ns: int) -> tuple[int, int]:
    """Lockstep: ``(first, end)`` sim times [ns] of the sweep: its first sample's start (the plant's
    first step, one sample period), the end of its last sample (the driver's ``sim.end_time``)."""
    total = sum(n for _, n in schedule(options))
    return period_ns, period_ns + total * round(options.dt * 1e9)


def graph_specs(joint: str, bag: Path, backend: str, port: str | None, lockstep: bool = False,
                config: Path | None = None, end_time: float = 0.0) -> list[NodeSpec]:
    """The open-loop graph of one joint's sweep: driver, potentiometers, recorder of ``joint``.

    With ``lockstep`` (sim only) the nodes get the parameters of ``build_graph``'s lockstep graph
    (``config`` checked as bringup checks it) and the driver stops at ``end_time`` [s].

    Raises:
        LiveSweepError: lockstep with a backend other than sim, or ``config`` is not valid for the graph.
    """
    recorder = {"output": str(bag), "topics": f"{VALVE_COMMAND.format(joint=joint)} {JOINTS_STATE}"}
    if not lockstep:
        specs = [s for s in rig_graph(backend, port) if s.module in LIVE_NODES]
        return [*specs, NodeSpec("recorder", "recorder", recorder)]
    values: dict[str, object] = {"backend": backend, "lockstep": True,
                                 "set": [f"valve_driver:sim.end_time:={end_time!r}"]}
    if config is not None:
        values["config"] = config
    try:
        graph = build_graph(values)
    except GraphError as exc:
        raise LiveSweepError(f"lockstep sweep graph: {exc}") from None
    specs = [s for s in graph.nodes if s.module in LIVE_NODES]
    return [*specs, NodeSpec("recorder", "recorder", {**recorder, "use_sim_time": "true"})]


def run_live_sweep(joints: Sequence[str], options: SweepOptions, out: Path, config: Path,
                   backend: str = "sim", port: str | None = None, live: LiveOptions | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   lockstep: bool | None = None) -> list[LiveRun]:
    """Sweep each joint in turn through a fresh live graph; one bag per joint under ``out``.

    With the sim backend the plant runs at ``options.supply`` and ``options.seed``, in lockstep
    unless ``lockstep`` is False; on the serial backend (real time) the supply is whatever the rig's
    regulator gives. ``progress(done, total)`` counts published samples over all joints.

    Raises:
        LiveSweepError: a bag folder exists, a node did not come up or exited during the sweep, the
            lockstep graph stalled, lockstep asked of the serial backend.
        NyquistError / InsufficientDataError: from :func:`~spanmorph_ros.analysis.sweep.plan`.
    """
    live = live or LiveOptions()
    lockstep = _resolve_lockstep(backend, lockstep)
    steps = schedule(options)
    bags = _bag_folders(joints, out)
    dac = load_dac(config)
    extra = _plant_overrides(options) if backend == "sim" else {}
    first, end = sweep_span_ns(options, sample_period_ns(config)) if lockstep else (0, 0)
    per_joint = sum(n for _, n in steps)
    runs = []
    for i, joint in enumerate(joints):
        specs = graph_specs(joint, bags[joint], backend, port, lockstep, config, end * 1e-9)
        sup = Supervisor(log_dir=out / "logs")
        report = _overall_progress(progress, i * per_joint, len(joints) * per_joint)
        try:
            for spec in specs:
                sup.start(spec, config, extra if spec.module == "valve_driver" else None)
            if lockstep:
                samples, late = _drive_lockstep(sup, joint, options, steps, dac, live, report, first, end)
            else:
                samples, late = _drive(sup, joint, options, steps, dac, live, report)
        finally:
            codes = sup.stop_all(timeout=live.stop_timeout)
        _check_recorder(codes, bags[joint], out)
        runs.append(LiveRun(joint, bags[joint], samples, late, codes, lockstep))
    return runs


def _resolve_lockstep(backend: str, lockstep: bool | None) -> bool:
    """Whether to run in lockstep: by default with the sim backend; refused with any other.

    Raises:
        LiveSweepError: lockstep asked of a backend other than sim.
    """
    lockstep = backend == "sim" if lockstep is None else lockstep
    if lockstep and backend != "sim":
        raise LiveSweepError(f"lockstep: the simulated plant only; backend {backend} runs on its own clock")
    return lockstep


def _bag_folders(joints: Sequence[str], out: Path) -> dict[str, Path]:
    """The bag folder of each joint under ``out``, none of which may exist yet.

    Raises:
        LiveSweepError: a bag folder exists.
    """
    bags = {j: out / f"bag_{j}" for j in joints}
    for bag in bags.values():
        if bag.exists():
            raise LiveSweepError(f"bag folder {bag} already exists; choose another --out")
    return bags


def _plant_overrides(options: SweepOptions) -> dict[str, str]:
    """The sim valve driver's parameters the sweep sets: supply pressure [Pa] and sensor-noise seed."""
    return {"plant.supply_pressure": repr(options.supply), "sim.seed": str(options.seed)}


def _overall_progress(progress: Callable[[int, int], None] | None, base: int, total: int
                      ) -> Callable[[int, int], None] | None:
    """One joint's progress ``(done, _)`` [samples] reported as ``progress(base + done, total)``, over all
    joints."""
    if progress is None:
        return None
    return lambda done, _n: progress(base + done, total)


def _check_recorder(codes: dict[str, int], bag: Path, out: Path) -> None:
    """Raise :class:`LiveSweepError` unless the recorder of ``bag`` exited with 0 (its log under ``out``)."""
    recorder = codes.get("recorder")
    if recorder != 0:
        raise LiveSweepError(f"the recorder exited with code {recorder}; {bag} may be incomplete "
                             f"(see {out / 'logs' / 'recorder.log'})")


def _connect(sup: Supervisor, node: Any, joint: str, live: LiveOptions) -> dict[str, Any]:
    """The valve command publishers, once the graph is connected (joint states flowing, the driver and
    the recorder subscribed) and ``connect_margin`` has passed."""
    from sensor_msgs.msg import JointState
    from spanmorph_msgs.msg import ValveCommand

    pubs = {j: node.create_publisher(ValveCommand, VALVE_COMMAND.format(joint=j), 10) for j in ACTIVE_JOINTS}
    seen: list[bool] = []
    sub = node.create_subscription(JointState, JOINTS_STATE, lambda _m: seen.append(True), 10)
    deadline = time.monotonic() + live.up_timeout
    want = {j: 2 if j == joint else 1 for j in ACTIVE_JOINTS}  # driver (+ recorder on the swept one)
    while not (seen and node.count_subscribers(JOINTS_STATE) >= 2
               and all(p.get_subscription_count() >= want[j] for j, p in pubs.items())):
        _check_alive(sup)
        if time.monotonic() > deadline:
            counts = ", ".join(f"{VALVE_COMMAND.format(joint=j)}: {p.get_subscription_count()}"
                               for j, p in pubs.items())
            raise LiveSweepError(f"graph not connected after {live.up_timeout:g} s (subscribers "
                                 f"{counts}; {JOINTS_STATE} {'flowing' if seen else 'silent'}, "
                                 f"{node.count_subscribers(JOINTS_STATE)} subscribers)")
        spin_once(node, timeout_sec=0.05)
    node.destroy_subscription(sub)
    time.sleep(live.connect_margin)
    return pubs


class _ScheduledSender:
    """Real time: one joint's sweep commands published on a fixed schedule of ``node``'s clock.

    Each :meth:`send` waits for the next scheduled time (every ``dt`` from one ``dt`` after the
    sender was made) and publishes there its command on ``joint`` and the centre
    (``dac.valve_centre``) on every other active valve, all stamped with the scheduled time, so the
    stamps are exactly ``dt`` apart whatever the publication jitter. A command sent more than
    ``dt / 2`` after its scheduled time counts in :attr:`late`.

    Args:
        node: the rclpy node whose clock schedules (and stamps) the commands.
        pubs: the ValveCommand publisher of each active joint.
        joint: the swept joint.
        dac: the host's DAC (the centre held on the other valves).
        dt: the schedule's period [s].
    """

    def __init__(self, node: Any, pubs: dict[str, Any], joint: str, dac: Dac, dt: float) -> None:
        from spanmorph_msgs.msg import ValveCommand

        self.late = 0
        """Sweep commands sent more than ``dt / 2`` after their scheduled time."""
        self._clock = node.get_clock()
        self._pubs = pubs
        self._joint = joint
        self._step = round(dt * 1e9)  # [ns]
        centre_v, centre = dac.centre
        self._held = {j: ValveCommand(valve=j, volts=centre_v, dac_counts=centre)
                      for j in ACTIVE_JOINTS if j != joint}
        self._next = self._clock.now().nanoseconds + self._step  # the next scheduled time [ns]

    def send(self, command: Any | None) -> None:
        """At the next scheduled time: ``command`` (a ValveCommand, if any) on the swept joint, the
        centre on the others."""
        from spanmorph_ros.ros.convert import ns_stamp

        wait = self._next - self._clock.now().nanoseconds
        if wait > 0:
            time.sleep(wait * 1e-9)
        elif -wait > self._step // 2 and command is not None:
            self.late += 1
        stamp = ns_stamp(self._next)
        for j, msg in [*([(self._joint, command)] if command is not None else []), *self._held.items()]:
            msg.header.stamp = stamp
            self._pubs[j].publish(msg)
        self._next += self._step


def _drive(sup: Supervisor, joint: str, options: SweepOptions, steps: list[tuple[float, int]], dac: Dac,
           live: LiveOptions, progress: Callable[[int, int], None] | None) -> tuple[int, int]:
    """Real time: wait for the graph, then publish the sweep on ``joint`` and the centre on the others
    (a :class:`_ScheduledSender`); ``(samples published, late ones)``."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from spanmorph_msgs.msg import ValveCommand

    from spanmorph_ros.ros import dds

    dds.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = Node("sysid_sweep")
    try:
        sender = _ScheduledSender(node, _connect(sup, node, joint, live), joint, dac, options.dt)
        per_report = max(1, round(live.progress_period / options.dt))
        total = sum(n for _, n in steps)
        done = 0
        for omega, n in steps:
            for k in range(n):
                code = dac.code(options.offset + options.amplitude * math.sin(omega * k * options.dt))
                sender.send(ValveCommand(valve=joint, volts=dac.volts(code), dac_counts=code))
                done += 1
                if done % per_report == 0 or done == total:
                    _check_alive(sup)
                    if progress is not None:
                        progress(done, total)
        for _ in range(math.ceil(live.tail / options.dt)):
            sender.send(None)
        return done, sender.late
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


class _LockstepAnswerer:
    """Lockstep: answers each joint state stamped t in [first, end) with the sweep sample of t.

    The answer is the sample of t on ``joint`` and the centre (``dac.valve_centre``) on every other
    active valve, all stamped t: what the PIDs would send, so the plant steps as soon as it is in.

    Args:
        pubs: the ValveCommand publisher of each active joint.
        joint: the swept joint.
        codes: the sweep's DAC code of each sample, every ``step`` ns from ``first``.
        dac: the host's DAC.
        step: the sample period [ns].
        first: stamp [ns] of the first sample answered with the sweep.
        end: stamp [ns] after the sweep's last sample.
        progress: called with (samples answered, total) every ``per_report`` samples and at the end.
        per_report: samples between progress reports.
    """

    def __init__(self, pubs: dict[str, Any], joint: str, codes: Sequence[int], dac: Dac, step: int,
                 first: int, end: int, progress: Callable[[int, int], None] | None, per_report: int) -> None:
        from spanmorph_msgs.msg import ValveCommand

        self.latest = -1
        """Stamp [ns] of the latest joint state (-1 before the first)."""
        self.done = 0
        """Sweep samples answered (each on every plant step inside it)."""
        self._pubs = pubs
        self._sweep = [ValveCommand(valve=joint, volts=dac.volts(c), dac_counts=c) for c in codes]
        centre_v, centre = dac.centre
        self._held = [ValveCommand(valve=j, volts=centre_v, dac_counts=centre)
                      for j in ACTIVE_JOINTS if j != joint]
        self._step, self._first, self._end = step, first, end
        self._progress, self._per_report = progress, per_report

    def answer(self, state: Any) -> None:
        """A JointState arrived: publish the answer to its stamp, if it is inside the sweep."""
        from spanmorph_ros.ros.convert import ns_stamp, stamp_ns

        t = stamp_ns(state.header.stamp)
        self.latest = max(self.latest, t)
        if not self._first <= t < self._end:
            return
        n = (t - self._first) // self._step
        stamp = ns_stamp(t)
        for msg in (self._sweep[n], *self._held):
            msg.header.stamp = stamp
            self._pubs[msg.valve].publish(msg)
        if n + 1 > self.done:
            self.done = n + 1
            total = len(self._sweep)
            if self._progress is not None and (self.done % self._per_report == 0 or self.done == total):
                self._progress(self.done, total)


def _drive_lockstep(sup: Supervisor, joint: str, options: SweepOptions, steps: list[tuple[float, int]],
                    dac: Dac, live: LiveOptions, progress: Callable[[int, int], None] | None, first: int,
                    end: int) -> tuple[int, int]:
    """Lockstep: wait for the graph, then answer each joint state stamped t in [first, end) with the
    sweep sample of t on ``joint`` and the centre on the others (a :class:`_LockstepAnswerer`);
    return once the joint state at ``end`` is in and ``end_grace`` has passed."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    from spanmorph_ros.ros import dds

    dds.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = Node("sysid_sweep")
    try:
        pubs = _connect(sup, node, joint, live)
        codes = [dac.code(options.offset + options.amplitude * math.sin(omega * k * options.dt))
                 for omega, n in steps for k in range(n)]
        answerer = _LockstepAnswerer(pubs, joint, codes, dac, round(options.dt * 1e9), first, end, progress,
                                     max(1, round(live.progress_period / options.dt)))
        node.create_subscription(JointState, JOINTS_STATE, answerer.answer, 10)
        moved = time.monotonic()
        seen = answerer.latest
        while answerer.latest < end:
            spin_once(node, timeout_sec=0.05)
            _check_alive(sup)
            now = time.monotonic()
            if answerer.latest != seen:
                seen, moved = answerer.latest, now
            elif now - moved > live.up_timeout:
                raise LiveSweepError(f"lockstep: no new joint state for {live.up_timeout:g} s at sim time "
                                     f"{max(answerer.latest, 0) * 1e-9:.3f} s (sweep to {end * 1e-9:.3f} s)"
                                     + (f" (see {sup.log_dir})" if sup.log_dir else ""))
        grace = time.monotonic() + live.end_grace
        while time.monotonic() < grace:
            spin_once(node, timeout_sec=0.05)
        _check_alive(sup)
        return answerer.done, 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _check_alive(sup: Supervisor) -> None:
    """Raise :class:`LiveSweepError` naming every node of ``sup`` that has exited."""
    dead = sup.dead()
    if dead:
        what = "; ".join(f"node {c.spec.name} exited with code {c.proc.returncode}" for c in dead)
        raise LiveSweepError(what + (f" (see {sup.log_dir})" if sup.log_dir else ""))
