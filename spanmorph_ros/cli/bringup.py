"""``spanmorph bringup``: start the whole rig graph as separate processes, like ``ros2 launch``.

Prints each node as it joins the ROS graph, reports any that exit, and on Ctrl-C (or after
``--duration``) stops every child within 5 s, leaving no orphans. DDS discovery stays on loopback
unless ``--discovery-range`` widens it.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from spanmorph_ros.cli import UsageError
from spanmorph_ros.graph import DISCOVERY_ENV, NodeSpec, Supervisor, default_config, rig_graph

UP_TIMEOUT = 20.0
"""Seconds to wait for every node to join the graph [s]."""
STOP_TIMEOUT = 5.0
"""Seconds from SIGINT until the nodes still running are SIGKILLed [s]."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bringup`` subcommand."""
    p = sub.add_parser("bringup", help="start the rig graph (sim or serial) as separate processes",
                       description=__doc__)
    backend = p.add_mutually_exclusive_group(required=True)
    backend.add_argument("--sim", action="store_true", help="simulated PAM rig behind the valve driver")
    backend.add_argument("--serial", metavar="PORT", help="real board (or mcu-emulator) on this tty")
    p.add_argument("--config", type=Path, default=None, help="rig params YAML (default: 6 bar 20/10 rig)")
    p.add_argument("--params", dest="extra_params", action="append", type=Path, default=[], metavar="FILE",
                   help="extra params file read after --config (e.g. gains from `spanmorph tune`)")
    p.add_argument("--record", action="store_true", help="record every topic to bags/<UTC timestamp>/")
    p.add_argument("--bag", type=Path, default=None, help="bag folder for --record (must not exist)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--sim-time", action="store_true",
                   help="valve driver publishes /clock; every node uses sim time")
    p.add_argument("--rate", type=float, default=1.0,
                   help="real-time factor of the simulation with --sim-time (default 1)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE:PARAM:=VALUE",
                   help="extra parameter for one node, e.g. span_command:profile.kind:=sine")
    p.add_argument("--discovery-range", default=None, choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"),
                   help=f"{DISCOVERY_ENV} for all nodes (default LOCALHOST: never leaves loopback)")
    p.add_argument("--log-dir", type=Path, default=None, help="write each node's output to DIR/<node>.log")
    p.set_defaults(func=run)


def parse_overrides(items: list[str]) -> dict[str, dict[str, str]]:
    """``["node:param:=value", ...]`` -> ``{node: {param: value}}``."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        param, sep2, value = rest.partition(":=")
        if not (sep and sep2 and node and param):
            raise UsageError(f"--set {item!r}: expected NODE:PARAM:=VALUE")
        out.setdefault(node, {})[param] = value
    return out


def graph_for(args: argparse.Namespace) -> list[NodeSpec]:
    """The node list for these arguments, with the recorder last if asked."""
    specs = rig_graph("serial" if args.serial else "sim", args.serial)
    if args.record:
        bag = args.bag or Path("bags") / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        if bag.exists():
            raise UsageError(f"bag folder {bag} already exists")
        specs.append(NodeSpec("recorder", "recorder", {"output": str(bag), "all_topics": "true"}))
    return specs


def node_params(spec: NodeSpec, args: argparse.Namespace,
                overrides: dict[str, dict[str, str]]) -> dict[str, str]:
    """Per-node ``-p`` parameters: sim time and the user's ``--set`` overrides."""
    params: dict[str, str] = {}
    if args.sim_time:
        params["use_sim_time"] = "true"
        if spec.module == "valve_driver":
            params.update({"sim.publish_clock": "true", "sim.real_time_factor": str(args.rate)})
    params.update(overrides.get(spec.name, {}))
    return params


def wait_up(sup: Supervisor, names: list[str], timeout: float) -> list[str]:
    """Print each node as it appears in the graph; return those that never did."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    observer = Node("spanmorph_bringup")
    t0 = time.monotonic()
    missing = list(names)
    try:
        while missing and time.monotonic() - t0 < timeout:
            rclpy.spin_once(observer, timeout_sec=0.1)
            present = {n for n, _ns in observer.get_node_names_and_namespaces()}
            for name in [n for n in missing if n in present]:
                child = next(c for c in sup.children if c.spec.name == name)
                print(f"[bringup] up: /{name} (pid {child.proc.pid}) after {time.monotonic() - t0:.1f} s",
                      flush=True)
                missing.remove(name)
            for child in sup.dead():
                if child.spec.name in missing:
                    print(f"[bringup] failed: /{child.spec.name} exited with code {child.proc.returncode}",
                          flush=True)
                    missing.remove(child.spec.name)
    finally:
        observer.destroy_node()
        rclpy.try_shutdown()
    return missing


def run(args: argparse.Namespace) -> int:
    """Start the graph, supervise it, stop it cleanly."""
    config = (args.config or default_config()).resolve()
    files = [config, *(p.resolve() for p in args.extra_params)]
    for path in files:
        if not path.is_file():
            raise UsageError(f"params file {path} does not exist")
    overrides = parse_overrides(args.overrides)
    specs = graph_for(args)
    unknown = set(overrides) - {s.name for s in specs}
    if unknown:
        raise UsageError(f"--set names unknown node(s) {', '.join(sorted(unknown))}")
    env = dict(os.environ)
    if args.discovery_range:
        env[DISCOVERY_ENV] = args.discovery_range
    sup = Supervisor(env, args.log_dir)
    print(f"[bringup] params {', '.join(map(str, files))}; {DISCOVERY_ENV}={sup.env[DISCOVERY_ENV]}",
          flush=True)
    failed = False
    reported: set[str] = set()  # nodes whose exit was already printed
    try:
        for spec in specs:
            sup.start(spec, files, node_params(spec, args, overrides))
            if spec.module == "recorder":
                print(f"[bringup] recording to {Path(spec.params['output']).resolve()}", flush=True)
        missing = wait_up(sup, [s.name for s in specs], UP_TIMEOUT)
        exited = [c.spec.name for c in sup.dead()]
        reported.update(exited)  # wait_up printed their exit
        if missing or exited:
            why = [f"not up after {UP_TIMEOUT:.0f} s: {', '.join(missing)}"] if missing else []
            why += [f"exited while starting: {', '.join(exited)}"] if exited else []
            print(f"[bringup] {'; '.join(why)}; stopping the graph", file=sys.stderr, flush=True)
            failed = True
            return 1
        print("[bringup] all nodes up; Ctrl-C stops the graph", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.2)
            exited = [c for c in sup.dead() if c.spec.name not in reported]
            for child in exited:
                reported.add(child.spec.name)
                print(f"[bringup] exited: /{child.spec.name} with code {child.proc.returncode}; "
                      "stopping the graph", flush=True)
            if exited:  # the graph is incomplete: stop it, as a launch file's on_exit=Shutdown would
                return 1
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        t0 = time.monotonic()
        codes = sup.stop_all(timeout=STOP_TIMEOUT)
        for name, code in codes.items():
            if code != 0 and name not in reported:
                why = f"still running {STOP_TIMEOUT:.0f} s after SIGINT: killed" if code == -signal.SIGKILL \
                    else f"stopped with code {code}"
                print(f"[bringup] /{name} {why}", file=sys.stderr, flush=True)
        if not failed:
            print(f"[bringup] stopped {len(codes)} nodes in {time.monotonic() - t0:.1f} s", flush=True)
