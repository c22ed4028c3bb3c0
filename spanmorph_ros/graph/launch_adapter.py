"""The translation behind ``launch/rig.launch.py``, as plain data so it runs (and is tested) without launch.

:func:`launch_arguments` gives the keyword arguments of each ``DeclareLaunchArgument``,
:func:`launch_nodes` those of each ``launch_ros.actions.Node`` for the launch strings given, and
:func:`on_node_exit` is every node's ``on_exit``: a node that fails while the launch is not shutting
down raises, which ``LaunchService`` (jazzy) turns into a shutdown of every other node and a return
code of 1. A ``Shutdown`` action would stop the graph too, but ``ros2 launch`` would then exit 0.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any, Protocol

from spanmorph_ros.config_files import PACKAGE
from spanmorph_ros.graph.description import (
    CONTAINER,
    RECORDER,
    arguments,
    build_graph,
    parameter_values,
    parse_launch,
)
from spanmorph_ros.ros.dds import DISCOVERY_ENV

__all__ = ["LIST_FORMAT", "NodeExited", "launch_arguments", "launch_nodes", "on_node_exit"]

LIST_FORMAT = " (a space-separated list, shell-quoted as needed)"
"""Appended to the description of the launch arguments that take several values."""


class NodeExited(RuntimeError):
    """A node of the launched graph exited while the graph was running."""


class _ProcessExited(Protocol):
    returncode: int
    process_name: str


class _Context(Protocol):
    is_shutdown: bool


def launch_arguments() -> list[dict[str, Any]]:
    """Keyword arguments of one ``DeclareLaunchArgument`` per graph argument, in order."""
    return [{"name": a.name, "default_value": a.default,
             "description": a.description + (LIST_FORMAT if a.kind == "list" else ""),
             "choices": list(a.launch_choices) if a.launch_choices else None} for a in arguments()]


def launch_nodes(values: Mapping[str, str]) -> list[dict[str, Any]]:
    """Keyword arguments of one ``launch_ros.actions.Node`` per node, for these launch strings by name.

    With ``composed``, the rig's nodes are one process, :data:`CONTAINER` with the graph's options
    (the recorder, when recording, stays a node of its own). Otherwise each node reads the params
    files, then its own parameters, typed as bringup's overlay types them:
    launch_ros writes this dict as given (it does not parse plain strings) to a params file read last,
    under the node's name because the namespace is given (without it, under ``/**``, which loses to
    the rig YAML's per-node sections whatever the order). Launch labels each process by its node
    name; every node stops the launch when it exits.

    The graph's notes (settings of the params files it does not use) go to stderr.

    Raises:
        GraphError: as :func:`~spanmorph_ros.graph.description.build_graph`.
    """
    graph = build_graph(parse_launch(values))
    for note in graph.notes:
        print(f"[rig.launch.py] note: {note}", file=sys.stderr)
    files = [str(p) for p in graph.params_files]
    env = {DISCOVERY_ENV: graph.discovery_range}
    nodes = [node for node in graph.nodes if graph.container is None or node.module == RECORDER]
    container = [] if graph.container is None else [
        {"package": PACKAGE, "executable": CONTAINER, "exec_name": CONTAINER,
         "arguments": list(graph.container), "additional_env": env, "output": "screen",
         "on_exit": on_node_exit}]
    return [*[{"package": PACKAGE, "executable": node.module, "name": node.name, "namespace": "/",
               "exec_name": node.name,
               "parameters": [*files, *([parameter_values(node.params)] if node.params else [])],
               "additional_env": env, "output": "screen", "on_exit": on_node_exit} for node in nodes],
            *container]


def on_node_exit(event: _ProcessExited, context: _Context) -> list[Any] | None:
    """A node's ``on_exit``: outside a launch shutdown, its exit ends the launch.

    A node exits 0 only when told to stop (SIGINT/SIGTERM not sent by launch: a terminal's Ctrl-C
    reaching the node first, or the whole group signalled while launch ignores SIGINT, as a script's
    background job does): then a ``Shutdown`` stops the rest and the launch exits 0. Any other code
    is a failure: the launch stops with exit 1.

    Raises:
        NodeExited: the node failed (naming the process and its exit code).
    """
    if context.is_shutdown:
        return None
    if event.returncode == 0:
        from launch.actions import Shutdown  # only ever called by launch

        return [Shutdown(reason=f"{event.process_name} stopped")]
    raise NodeExited(f"{event.process_name} exited with code {event.returncode}: stopping the graph")
