"""``spanmorph bringup``: start the rig graph, like ``ros2 launch``: a process per node, or composed.

Prints each node as it joins the ROS graph (the recorder, with ``--record``, before the rig's nodes
start, so the bag has the run from its first message), reports any that exit, and on Ctrl-C (or after
``--duration``) stops every child within 5 s, leaving no orphans. DDS discovery stays on loopback
unless ``--discovery-range`` widens it. The graph's options are those of ``launch/rig.launch.py``
(``--sim-time`` there is ``sim_time:=true``), from one description (``spanmorph_ros.graph``);
``--sim`` and ``--serial PORT`` are shorthands. With ``--lockstep`` (README, "Lockstep"),
``--duration`` counts sim seconds: the valve driver holds the plant there (``sim.end_time``) and
bringup stops the graph once /clock has reached it and the graph has had ``END_GRACE`` s to
deliver the last messages (to the recorder). With ``--record`` too, the plant is held before its
first step (``sim.lockstep_hold``) until the recorder has subscribed to every topic of the graph,
plus ``MATCH_GRACE`` s, so the bag holds the run from its first sample.

Every setting is checked before any node starts (``spanmorph_ros.graph.parameters``): a params
file's unknown node or key, a ``--set`` that names no node or parameter or whose value is not of
the parameter's type and range, a YAML error, a file without parameters, an option this graph
would not use: one line naming the file (or ``--set``), node and key and the closest valid name,
exit 2. What the files set and this graph does not use (another backend's or the recorder's
parameters) is printed as a note.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from spanmorph_ros.cli import SerialShorthand, UsageError, add_option, number, pathname
from spanmorph_ros.graph import Graph, GraphError, NodeSpec, Supervisor, build_graph
from spanmorph_ros.graph.description import CONTAINER, RECORDER, arguments
from spanmorph_ros.graph.supervisor import executable
from spanmorph_ros.ros.dds import DISCOVERY_ENV
from spanmorph_ros.ros.interrupt import deferred_interrupt, spin_once

if TYPE_CHECKING:
    from rclpy.client import Client
    from rclpy.node import Node

__all__ = ["END_GRACE", "MATCH_GRACE", "MIN_DURATION", "RUNNING_EXIT", "STARTING_EXIT", "STOP_TIMEOUT",
           "UP_TIMEOUT", "graph_for", "register", "release_when_recorded", "report_exits", "run",
           "start_graph", "stop_graph", "supervise", "wait_sim_time", "wait_up"]

UP_TIMEOUT = 20.0
"""Seconds to wait for every node to join the graph [s]."""
STOP_TIMEOUT = 5.0
"""Seconds from SIGINT until the nodes still running are SIGKILLed [s]."""
MATCH_GRACE = 0.5
"""Lockstep with --record: wall seconds between the recorder's last subscription and the release [s]."""
END_GRACE = 4.0
"""Lockstep: wall seconds between /clock reaching the end and the stop, for the last messages [s].

Longer than Fast DDS' 3 s heartbeat period. The likely cause this covers (not proven): a sample
that a busy reader's shared-memory port dropped (the recorder's) is resent only once the writer's
next heartbeat is answered, so every writer must outlive one heartbeat after the end. With 1 s, one run of
test_determinism lost the last 0.76 s of every topic of its bag (all topics cut at the same
sample, 1.1 s before the stop)."""
MIN_DURATION = 0.1
"""Shortest ``--duration`` [s] (0, negative and non-finite durations are refused)."""
STARTING_EXIT = "failed: /{name} exited with code {code}"
RUNNING_EXIT = "exited: /{name} with code {code}; stopping the graph"
"""How a node's exit is printed, while the graph starts and once it runs."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bringup`` subcommand: the graph's arguments (description.arguments) and bringup's own."""
    p = sub.add_parser("bringup", help="start the rig graph (sim or serial): a process per node, or composed",
                       description=__doc__)
    backend = p.add_mutually_exclusive_group()
    for a in arguments():
        add_option(backend if a.name == "backend" else p, a)
    backend.add_argument("--sim", dest="backend", action="store_const", const="sim",
                         default=argparse.SUPPRESS, help="shorthand for --backend sim")
    backend.add_argument("--serial", action=SerialShorthand, metavar="PORT", default=argparse.SUPPRESS,
                         help="shorthand for --backend serial --port PORT")
    p.add_argument("--duration", type=number(MIN_DURATION, unit="s"), default=None,
                   help=f"stop after this many seconds once every node is up (at least {MIN_DURATION:g}); "
                   "with --lockstep: sim seconds from the start of the simulation")
    p.add_argument("--log-dir", type=pathname, default=None, metavar="DIR",
                   help="write each node's output to DIR/<node>.log")
    p.set_defaults(func=run)


@contextlib.contextmanager
def _observer(name: str) -> Iterator[Node]:
    """A ROS node ``name`` of bringup's own (loopback DDS, no signal handlers), shut down on exit."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from spanmorph_ros.ros import dds

    dds.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = Node(name)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def wait_up(sup: Supervisor, names: list[str], timeout: float, reported: set[str],
            gated: set[str] | frozenset[str] = frozenset()) -> list[str]:
    """Print each node as it appears in the graph within ``timeout`` [s]; return those that never did.

    A node of ``gated`` (the valve driver) counts as up once it has also reported its backend on
    /diagnostics: its node joins the graph before the backend reaches the rig (a serial port that
    cannot be opened ends it then). A process that exits meanwhile is printed once and added to
    ``reported``; if it is the container of every node (composed), nothing is waited for any more.
    """
    from diagnostic_msgs.msg import DiagnosticArray

    reporting: set[str] = set()  # nodes whose backend status came: "<node>: backend"

    def on_diagnostics(msg: DiagnosticArray) -> None:
        reporting.update(s.name.partition(": ")[0] for s in msg.status if s.name.endswith(": backend"))

    with _observer("spanmorph_bringup") as observer:
        observer.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)
        t0 = time.monotonic()
        missing = list(names)
        while missing and time.monotonic() - t0 < timeout:
            spin_once(observer, timeout_sec=0.1)
            report_exits(sup, reported, STARTING_EXIT)
            if CONTAINER in reported:
                return []  # the process of every rig node exited (reported): none can come up
            present = {n for n, _ns in observer.get_node_names_and_namespaces()} - (gated - reporting)
            missing = _announce_up(sup, [n for n in missing if n not in reported], present, t0)
    return missing


def _announce_up(sup: Supervisor, missing: list[str], present: set[str], t0: float) -> list[str]:
    """Print each of ``missing`` that is ``present`` as up (``t0``: monotonic start [s]); return the rest."""
    for name in [n for n in missing if n in present]:
        child = next((c for c in sup.children if c.spec.name == name), sup.children[-1])  # or the container
        print(f"[bringup] up: /{name} (pid {child.proc.pid}) after {time.monotonic() - t0:.1f} s",
              flush=True)
    return [n for n in missing if n not in present]


def release_when_recorded(sup: Supervisor, reported: set[str]) -> bool:
    """Lockstep with --record: once the recorder subscribes to every topic, release the driver's hold.

    False if a node exited or the driver refused; waits at most UP_TIMEOUT for the subscriptions.
    """
    from rcl_interfaces.srv import SetParameters

    with _observer("spanmorph_bringup_release") as observer:
        client: Client = observer.create_client(SetParameters, "/valve_driver/set_parameters")
        t0 = time.monotonic()
        if not _wait_recorded(observer, sup, reported, t0):
            return False
        time.sleep(MATCH_GRACE)
        if not _release_hold(observer, client):
            return False
        print(f"[bringup] recorder subscribed; the plant starts after {time.monotonic() - t0:.1f} s",
              flush=True)
        return True


def _wait_recorded(observer: Node, sup: Supervisor, reported: set[str], t0: float) -> bool:
    """Spin until the recorder subscribes to every published topic or UP_TIMEOUT s after ``t0``
    (monotonic [s]) pass; False if a node exited first."""
    while time.monotonic() - t0 < UP_TIMEOUT:
        spin_once(observer, timeout_sec=0.1)
        if report_exits(sup, reported, RUNNING_EXIT):
            return False
        if _all_recorded(observer):
            break
    return True


def _all_recorded(observer: Node) -> bool:
    """Some topic is published (not hidden, not by the recorder) and the recorder subscribes to each."""
    from spanmorph_ros.recording.options import is_hidden

    published = [t for t, _ in observer.get_topic_names_and_types() if not is_hidden(t)
                 and any(i.node_name != RECORDER for i in observer.get_publishers_info_by_topic(t))]
    recorded = [t for t in published
                if any(i.node_name == RECORDER for i in observer.get_subscriptions_info_by_topic(t))]
    return bool(published) and recorded == published


def _release_hold(observer: Node, client: Client) -> bool:
    """Set the valve driver's ``sim.lockstep_hold`` false; False (printed) if it is unreachable or refuses."""
    import rclpy
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    release = Parameter("sim.lockstep_hold", value=False).to_parameter_msg()
    request = SetParameters.Request(parameters=[release])
    if not client.wait_for_service(timeout_sec=UP_TIMEOUT):
        print("[bringup] /valve_driver/set_parameters not available", file=sys.stderr, flush=True)
        return False
    future = client.call_async(request)
    with deferred_interrupt():
        rclpy.spin_until_future_complete(observer, future, timeout_sec=UP_TIMEOUT)
    result = future.result()
    if result is None or not result.results[0].successful:
        print(f"[bringup] the valve driver kept its hold: {result}", file=sys.stderr, flush=True)
        return False
    return True


def wait_sim_time(sup: Supervisor, end: float, reported: set[str]) -> bool:
    """Spin until /clock reaches ``end`` [s], then END_GRACE s more; False if a node exited first."""
    from rosgraph_msgs.msg import Clock

    sim = 0.0

    def on_clock(msg: Clock) -> None:
        nonlocal sim
        sim = msg.clock.sec + msg.clock.nanosec * 1e-9

    with _observer("spanmorph_bringup_clock") as observer:
        observer.create_subscription(Clock, "/clock", on_clock, 10)
        reached: float | None = None
        while reached is None or time.monotonic() - reached < END_GRACE:
            spin_once(observer, timeout_sec=0.1)
            if report_exits(sup, reported, RUNNING_EXIT):
                return False
            if reached is None and sim >= end - 1e-9:
                reached = time.monotonic()
                print(f"[bringup] sim time {sim:.3f} s reached; stopping the graph", flush=True)
        return True


def report_exits(sup: Supervisor, reported: set[str], template: str) -> list[str]:
    """Print each child that has exited and is not in ``reported`` yet, once, with its code; return them."""
    exited = [c for c in sup.dead() if c.spec.name not in reported]
    for child in exited:
        reported.add(child.spec.name)
        print("[bringup] " + template.format(name=child.spec.name, code=child.proc.returncode), flush=True)
    return [c.spec.name for c in exited]


def graph_for(args: argparse.Namespace) -> Graph:
    """The graph these options describe (with --lockstep, --duration becomes the driver's sim.end_time).

    Raises:
        UsageError: as :class:`~spanmorph_ros.graph.GraphError` says.
    """
    values = {a.name: getattr(args, a.name) for a in arguments()}
    if args.lockstep and args.duration is not None:
        values["set"] = [*values["set"], f"valve_driver:sim.end_time:={args.duration!r}"]
    if args.lockstep and args.record:
        values["set"] = ["valve_driver:sim.lockstep_hold:=true", *values["set"]]
    try:
        return build_graph(values)
    except GraphError as exc:
        raise UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Start the graph, supervise it, stop it cleanly."""
    graph = graph_for(args)
    sup = Supervisor({**os.environ, DISCOVERY_ENV: graph.discovery_range}, args.log_dir)
    print(f"[bringup] params {', '.join(map(str, graph.params_files))}; "
          f"{DISCOVERY_ENV}={sup.env[DISCOVERY_ENV]}", flush=True)
    for note in graph.notes:
        print(f"[bringup] note: {note}", flush=True)
    failed = False
    reported: set[str] = set()  # nodes whose exit was already printed
    try:
        if not start_graph(sup, graph, reported):
            failed = True
            return 1
        print("[bringup] all nodes up; Ctrl-C stops the graph", flush=True)
        return supervise(args, sup, reported)
    except KeyboardInterrupt:
        return 0
    finally:
        stop_graph(sup, reported, summary=not failed)


def start_graph(sup: Supervisor, graph: Graph, reported: set[str]) -> bool:
    """Start the recorder (when recording) and then the rig's nodes, waiting UP_TIMEOUT s for each set.

    False, printed, if a node did not join the graph or exited while starting.
    """
    missing = _start_recorder(sup, graph, reported)
    rig = [s for s in graph.nodes if s.module != RECORDER]
    if graph.container is not None:
        sup.start(NodeSpec(CONTAINER, CONTAINER), graph.params_files,
                  argv=[*executable(CONTAINER), *graph.container])
    else:
        for spec in rig:
            sup.start(spec, graph.params_files)
    missing += wait_up(sup, [s.name for s in rig], UP_TIMEOUT, reported,
                       {s.name for s in rig if s.module == "valve_driver"})
    report_exits(sup, reported, STARTING_EXIT)
    exited = sorted(reported)
    if missing or exited:
        why = [f"not up after {UP_TIMEOUT:.0f} s: {', '.join(missing)}"] if missing else []
        why += [f"exited while starting: {', '.join(exited)}"] if exited else []
        print(f"[bringup] {'; '.join(why)}; stopping the graph", file=sys.stderr, flush=True)
        return False
    return True


def _start_recorder(sup: Supervisor, graph: Graph, reported: set[str]) -> list[str]:
    """Start the recorder, if the graph records, before the rig (so the bag has it all).

    Returns its name if it did not join the graph within UP_TIMEOUT s, else nothing.
    """
    recorder = [s for s in graph.nodes if s.module == RECORDER]
    if not recorder or graph.bag is None:
        return []
    sup.start(recorder[0], graph.params_files)
    print(f"[bringup] recording to {graph.bag.resolve()}", flush=True)
    return wait_up(sup, [recorder[0].name], UP_TIMEOUT, reported)


def supervise(args: argparse.Namespace, sup: Supervisor, reported: set[str]) -> int:
    """Run the started graph until --duration (wall or, with --lockstep, sim seconds) or a node exits.

    With --lockstep --record the driver's hold is released first. Exit code 0, or 1 if a node exited.
    """
    if args.lockstep and args.record and not release_when_recorded(sup, reported):
        return 1
    if args.lockstep and args.duration is not None:
        return 0 if wait_sim_time(sup, args.duration, reported) else 1
    t_end = None if args.duration is None else time.monotonic() + args.duration
    while t_end is None or time.monotonic() < t_end:
        time.sleep(0.2)
        if report_exits(sup, reported, RUNNING_EXIT):  # incomplete: stop, as rig.launch.py does
            return 1
    return 0


def stop_graph(sup: Supervisor, reported: set[str], summary: bool) -> None:
    """Stop every child (SIGKILL after STOP_TIMEOUT s), print each unreported failure and, with
    ``summary``, how many processes stopped in how many seconds."""
    t0 = time.monotonic()
    codes = sup.stop_all(timeout=STOP_TIMEOUT)
    for name, code in codes.items():
        if code != 0 and name not in reported:
            how = f"still running {STOP_TIMEOUT:.0f} s after SIGINT: killed" if code == -signal.SIGKILL \
                else f"stopped with code {code}"
            print(f"[bringup] /{name} {how}", file=sys.stderr, flush=True)
    if summary:
        print(f"[bringup] stopped {len(codes)} processes in {time.monotonic() - t0:.1f} s", flush=True)
