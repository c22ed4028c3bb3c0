"""rig_container: every node of the rig graph in this one process, on one single-threaded executor.

``spanmorph bringup --composed`` (launch: ``composed:=true``) runs it in place of the separate
processes. It takes the graph's own options (``--backend``, ``--lockstep``, ``--set``, ``--only``...:
those of bringup, from ``spanmorph_ros.graph.description``), builds the same graph and creates each
node with the command line its process would have had (its ``__node`` name, the params files and
its overlay of per-node values), so node names, topics, parameters, services and diagnostics are
those of the separate processes. The recorder is not composed: it records beside the container.

One executor spins them all (the EventsExecutor, or the SingleThreadedExecutor when a node needs
it: :func:`spanmorph_ros.ros.runner.executor_for`). SIGINT/SIGTERM stop every node as one process
stops (each ``shutdown()`` hook, last node first). A callback that raises stops the process, exit 1,
with the node's name and the traceback on stderr; invalid parameters exit 2; a backend that cannot
reach the rig exits 1 with one line, as valve_driver does.

    rig_container --backend sim --lockstep --set span_command:profile.kind:=sine
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from rclpy.node import Node

from spanmorph_ros.cli import add_option
from spanmorph_ros.graph.description import (
    CONTAINER,
    NOT_COMPOSED,
    Graph,
    GraphError,
    arguments,
    build_graph,
)
from spanmorph_ros.graph.supervisor import ros_args, write_overlay
from spanmorph_ros.nodes.valve_driver import exit_code
from spanmorph_ros.ros.dds import DISCOVERY_ENV
from spanmorph_ros.ros.runner import run_nodes

__all__ = ["graph_from", "main", "node_args", "node_makers"]


def _parser() -> argparse.ArgumentParser:
    """The container's options: the graph's arguments but :data:`NOT_COMPOSED`."""
    p = argparse.ArgumentParser(prog=CONTAINER, description=__doc__.splitlines()[0])
    for a in arguments():
        if a.name not in NOT_COMPOSED:
            add_option(p, a)
    return p


def graph_from(argv: Sequence[str]) -> Graph:
    """The graph the container runs for its options ``argv`` (argparse exits 2 on a bad option).

    Raises:
        GraphError: as :func:`~spanmorph_ros.graph.description.build_graph`.
    """
    namespace = _parser().parse_args(argv)
    return build_graph({a.name: getattr(namespace, a.name) for a in arguments()
                        if a.name not in NOT_COMPOSED})


def node_args(graph: Graph, overlays: Path) -> list[list[str]]:
    """Each node's ``--ros-args``, as its own process would have them (overlays written to ``overlays``)."""
    return [ros_args(spec, graph.params_files, write_overlay(overlays / f"{spec.name}.yaml", spec.name,
                                                             spec.params) if spec.params else None)
            for spec in graph.nodes]


def node_makers(graph: Graph, overlays: Path) -> list[Callable[[], Node]]:
    """One constructor per node of ``graph``, each with its process' ``--ros-args`` (:func:`node_args`)."""
    args = node_args(graph, overlays)
    return [_maker(spec.module, cli_args) for spec, cli_args in zip(graph.nodes, args, strict=True)]


def _maker(module: str, cli_args: list[str]) -> Callable[[], Node]:
    node_class = importlib.import_module(f"spanmorph_ros.nodes.{module}").NODE_CLASS
    return lambda: node_class(cli_args=cli_args, use_global_arguments=False)


def main(argv: Sequence[str] | None = None) -> None:
    """Parse the graph options (``--ros-args`` from ``ros2 run``/``launch`` are left to rclpy), run."""
    args = list(sys.argv[1:] if argv is None else argv)
    ours = args[:args.index("--ros-args")] if "--ros-args" in args else args
    try:
        graph = graph_from(ours)
    except GraphError as exc:
        print(f"{CONTAINER}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    os.environ[DISCOVERY_ENV] = graph.discovery_range
    with tempfile.TemporaryDirectory(prefix="spanmorph_params_") as overlays:
        makers = node_makers(graph, Path(overlays))
        code = exit_code(lambda: run_nodes(makers, [sys.argv[0], *args[len(ours):]]))
    raise SystemExit(code)


if __name__ == "__main__":
    main()
