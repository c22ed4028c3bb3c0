"""The rig's node graph as data, and a supervisor that runs it as separate processes.

:func:`rig_graph` lists the nodes of one rig configuration (which executable, which node name,
which parameters). ``spanmorph bringup`` starts them with :class:`Supervisor`, the way
``ros2 launch`` would, and ``launch/rig.launch.py`` turns the same list into ``launch_ros``
actions on a ROS install, so the two can never disagree.

Every child runs ``python -m spanmorph_ros.nodes.<module> --ros-args ...`` in its own process
group. Stopping sends SIGINT to every group, waits, then SIGKILLs what is left (after a SIGUSR1,
on which the node prints its Python stacks): no orphans.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DEFAULT_DISCOVERY = "LOCALHOST"
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_CONFIG = "rig_6bar_20_10.yaml"
STACK_DUMP_WAIT = 0.2
"""Time a node that did not stop gets to print its stacks (SIGUSR1) before it is SIGKILLed [s]."""


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph.

    Args:
        module: module under ``spanmorph_ros.nodes`` that has ``main()`` (also the executable name).
        name: ROS node name (``__node`` remap), which selects its section of the params file.
        params: extra parameters, as ``name: "value"`` strings (YAML scalars).
    """

    module: str
    name: str
    params: Mapping[str, str] = field(default_factory=dict)

    def argv(self, config: Path | Sequence[Path], overlay: Path | None = None) -> list[str]:
        """The command line that runs this node with ``config`` (then ``overlay``) as params files.

        ``config`` is one params file or several, later ones overriding earlier ones (e.g. the rig
        YAML, then gains written by ``spanmorph tune``). rcl gives a params file precedence over
        ``-p`` rules, so per-node values go into an overlay file read last (see :func:`write_overlay`).
        """
        files = [config] if isinstance(config, (str, Path)) else list(config)
        args = [sys.executable, "-m", f"spanmorph_ros.nodes.{self.module}", "--ros-args",
                "-r", f"__node:={self.name}"]
        for path in [*files, *([overlay] if overlay is not None else [])]:
            args += ["--params-file", str(path)]
        return args


def write_overlay(path: Path, node: str, params: Mapping[str, str]) -> Path:
    """Write ``params`` (``name: "value"`` as on a ``-p`` command line) as a params file for ``node``."""
    values = {key: yaml.safe_load(value) if value.strip() else value for key, value in params.items()}
    path.write_text(yaml.safe_dump({node: {"ros__parameters": values}}, sort_keys=True))
    return path


def default_config() -> Path:
    """The default rig YAML: the installed share directory on a ROS install, else the repo's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("spanmorph_ros")) / "config" / DEFAULT_CONFIG
        if share.is_file():
            return share
    except (ImportError, LookupError, ValueError, OSError):
        pass
    return CONFIG_DIR / DEFAULT_CONFIG


def rig_graph(backend: str = "sim", serial_port: str | None = None) -> list[NodeSpec]:
    """The six kinds of node of the rig (PID once per active joint)."""
    driver = {"backend": backend}
    if serial_port:
        driver["serial.port"] = serial_port
    return [
        NodeSpec("valve_driver", "valve_driver", driver),
        NodeSpec("potentiometer_publisher", "potentiometer_publisher"),
        NodeSpec("joint_pid", "joint_pid_shoulder", {"joint": "shoulder"}),
        NodeSpec("joint_pid", "joint_pid_elbow", {"joint": "elbow"}),
        NodeSpec("inverse_kinematics", "inverse_kinematics"),
        NodeSpec("avian_mapping", "avian_mapping"),
        NodeSpec("span_command", "span_command"),
    ]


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

    def start(self, spec: NodeSpec, config: Path | Sequence[Path],
              extra_params: Mapping[str, str] | None = None, argv: Sequence[str] | None = None) -> Child:
        """Start one node (or an arbitrary ``argv``) in a new process group."""
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{spec.name}.log", "ab")
        params = {**spec.params, **(extra_params or {})}
        overlay = write_overlay(Path(self._overlays.name) / f"{spec.name}.yaml", spec.name, params) \
            if params else None
        command = list(argv) if argv else spec.argv(config, overlay)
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
