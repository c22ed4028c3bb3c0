"""The process supervisor behind ``spanmorph bringup``: starts nodes, stops all of them, no orphans.

Each node runs the executable ``ros2 run`` would: ``<prefix>/lib/spanmorph_ros/<exe>`` under the
package prefix the ament index gives (a colcon install space, or the venv, which registers itself),
and ``python -m spanmorph_ros.nodes.<module>`` only when the package is not in the index. Every
child leads its own process group. Stopping sends SIGINT to every group, waits, then SIGKILLs what
is left (after a SIGUSR1, on which the node prints its Python stacks).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from spanmorph_ros.config_files import PACKAGE
from spanmorph_ros.graph.description import NodeSpec, parameter_values
from spanmorph_ros.ros.dds import DEFAULT_DISCOVERY, DISCOVERY_ENV

__all__ = ["STACK_DUMP_WAIT", "Child", "Supervisor", "executable", "node_argv", "ros_args", "ros_env",
           "write_overlay"]

STACK_DUMP_WAIT = 0.2
"""Time a node that did not stop gets to print its stacks (SIGUSR1) before it is SIGKILLed [s]."""


def executable(module: str) -> list[str]:
    """The command that runs node ``module``, resolved the way ``ros2 run spanmorph_ros <module>`` does.

    Raises:
        FileNotFoundError: the package is in the ament index but has no such executable.
    """
    try:
        from ament_index_python.packages import get_package_prefix

        prefix = Path(get_package_prefix(PACKAGE))
    except (ImportError, LookupError, OSError):  # not in the index (or no AMENT_PREFIX_PATH)
        return [sys.executable, "-m", f"spanmorph_ros.nodes.{module}"]
    path = prefix / "lib" / PACKAGE / module
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"no executable {path}: the ament index's {PACKAGE} lacks node {module}")
    return [str(path)]


def node_argv(spec: NodeSpec, config: Path | Sequence[Path], overlay: Path | None = None) -> list[str]:
    """The command line that runs ``spec`` with ``config`` (then ``overlay``) as params files.

    ``config`` is one params file or several, later ones overriding earlier ones (e.g. the rig
    YAML, then gains written by ``spanmorph tune``). rcl gives a params file precedence over
    ``-p`` rules, so per-node values go into an overlay file read last (see :func:`write_overlay`).
    """
    return [*executable(spec.module), *ros_args(spec, config, overlay)]


def ros_args(spec: NodeSpec, config: Path | Sequence[Path], overlay: Path | None = None) -> list[str]:
    """The ``--ros-args`` of ``spec``'s node: its name, then ``config`` and ``overlay`` as params files
    (a node's ``cli_args`` when it runs in a container)."""
    files = [config] if isinstance(config, (str, Path)) else list(config)
    args = ["--ros-args", "-r", f"__node:={spec.name}"]
    for path in [*files, *([overlay] if overlay is not None else [])]:
        args += ["--params-file", str(path)]
    return args


def write_overlay(path: Path, node: str, params: Mapping[str, str]) -> Path:
    """Write ``params`` (``name: "value"`` as on a ``-p`` command line) as a params file for ``node``."""
    path.write_text(yaml.safe_dump({node: {"ros__parameters": parameter_values(params)}}, sort_keys=True))
    return path


def ros_env(base: Mapping[str, str] | None = None, discovery: str | None = None) -> dict[str, str]:
    """The environment for children: discovery stays on loopback unless widened explicitly."""
    env = dict(os.environ if base is None else base)
    if discovery is not None:
        env[DISCOVERY_ENV] = discovery
    else:
        env.setdefault(DISCOVERY_ENV, DEFAULT_DISCOVERY)
    return env


@dataclass
class Child:
    """A running node process."""

    spec: NodeSpec
    proc: subprocess.Popen[bytes]


class Supervisor:
    """Starts node processes and stops all of them, within a deadline, leaving no orphans."""

    def __init__(self, env: Mapping[str, str] | None = None, log_dir: Path | None = None) -> None:
        self.env = ros_env(env)
        self.log_dir = log_dir
        self.children: list[Child] = []
        self._overlays = tempfile.TemporaryDirectory(prefix="spanmorph_params_")

    def command(self, spec: NodeSpec, config: Path | Sequence[Path],
                extra_params: Mapping[str, str] | None = None) -> list[str]:
        """The command line :meth:`start` runs for ``spec`` (writing its overlay of per-node parameters)."""
        params = {**spec.params, **(extra_params or {})}
        overlay = write_overlay(Path(self._overlays.name) / f"{spec.name}.yaml", spec.name, params) \
            if params else None
        return node_argv(spec, config, overlay)

    def start(self, spec: NodeSpec, config: Path | Sequence[Path],
              extra_params: Mapping[str, str] | None = None, argv: Sequence[str] | None = None) -> Child:
        """Start one node (or an arbitrary ``argv``) in a new process group."""
        command = list(argv) if argv else self.command(spec, config, extra_params)
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{spec.name}.log", "ab")
        proc = subprocess.Popen(command, env=self.env, stdin=subprocess.DEVNULL, stdout=out,
                                stderr=subprocess.STDOUT if out else None, start_new_session=True)
        if out is not None:
            out.close()
        child = Child(spec, proc)
        self.children.append(child)
        return child

    def dead(self) -> list[Child]:
        """Children that have exited."""
        return [c for c in self.children if c.proc.poll() is not None]

    def stop(self, child: Child, timeout: float = 5.0) -> int:
        """SIGINT one child's process group; SIGKILL it if it is not gone within ``timeout`` s."""
        return self._stop([child], timeout)[0]

    def stop_all(self, timeout: float = 5.0) -> dict[str, int]:
        """Stop every child (in reverse start order), all within ``timeout`` s in total.

        Returns each node's exit code by node name, in stop order; ``-signal.SIGKILL`` marks a node that
        had to be killed.
        """
        children = list(reversed(self.children))
        codes = dict(zip((c.spec.name for c in children), self._stop(children, timeout), strict=True))
        self.children.clear()
        self._overlays.cleanup()
        return codes

    def _stop(self, children: list[Child], timeout: float) -> list[int]:
        for c in children:
            if c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        codes = []
        for c in children:
            try:
                codes.append(c.proc.wait(max(0.0, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                try:  # a node's runner prints every thread's stack on SIGUSR1: its log says where it hung
                    os.kill(c.proc.pid, signal.SIGUSR1)
                    time.sleep(STACK_DUMP_WAIT)
                except ProcessLookupError:
                    pass
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                codes.append(c.proc.wait())
            if c in self.children:
                self.children.remove(c)
        return codes
