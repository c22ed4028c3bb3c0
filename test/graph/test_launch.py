"""`ros2 launch spanmorph_ros rig.launch.py` supervises the graph as `spanmorph bringup` does: a bad
argument is refused, a node that fails stops every other node and the launch exits non-zero, Ctrl-C
(or a node stopped cleanly from outside) stops the graph with exit 0.

Needs the real ROS 2 command line with launch_ros (a ROS install; not on PyPI) and the package in the
ament index; skipped otherwise.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import rclpy

if shutil.which("ros2") is None or importlib.util.find_spec("ros2launch") is None:
    pytest.skip("no `ros2 launch` here (ros2cli and launch_ros are not on PyPI; a ROS install has them)",
                allow_module_level=True)

RIG = ["valve_driver", "potentiometer_publisher", "joint_pid_shoulder", "joint_pid_elbow",
       "inverse_kinematics", "avian_mapping", "span_command"]
"""The node names of the rig graph, without the recorder."""


def _session(sid: int) -> list[int]:
    """Live processes of session ``sid`` (the launch and every node it started)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


class Launch:
    """``ros2 launch spanmorph_ros rig.launch.py ARGS`` in its own session, its output collected."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(["ros2", "launch", "spanmorph_ros", "rig.launch.py", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, start_new_session=True)
        self.lines: list[str] = []
        self._pump = threading.Thread(target=self._read, daemon=True)
        self._pump.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait(self, timeout: float) -> int:
        code = self.proc.wait(timeout)
        self._pump.join(5.0)
        return code

    def ended(self, timeout: float, after: str) -> int:
        """Its exit code; fails the test if it still runs ``timeout`` s ``after`` what it says."""
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the launch still runs {timeout:g} s after {after}:\n" + self.output())

    def assert_stopped_cleanly(self, code: int) -> None:
        """Exit 0, nothing of the session left, every node of :data:`RIG` finished cleanly."""
        assert code == 0, self.output()
        assert not self.leftovers(), self.output()
        assert len(re.findall(r"process has finished cleanly", self.output())) == len(RIG), self.output()

    def leftovers(self) -> list[int]:
        return _session(self.proc.pid)

    def kill(self) -> None:
        """Kill whatever of the session is left (the finalizer)."""
        for pid in self.leftovers():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(5.0)


def _wait_up(run: Launch, timeout: float) -> bool:
    """Wait until every node of :data:`RIG` is in the ROS graph (each has set up its signal handling)."""
    observer = rclpy.create_node("test_launch_observer")
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and run.proc.poll() is None:
            rclpy.spin_once(observer, timeout_sec=0.1)
            if set(RIG) <= {name for name, _ns in observer.get_node_names_and_namespaces()}:
                return True
        return False
    finally:
        observer.destroy_node()


@pytest.fixture()
def launch():
    started: list[Launch] = []

    def start(*args: str) -> Launch:
        started.append(Launch(*args))
        return started[-1]

    yield start
    for one in started:
        one.kill()


def test_a_backend_outside_the_choices_is_refused(launch):
    run = launch("backend:=bogus")
    assert run.wait(60.0) != 0, run.output()
    assert re.search(r"backend.*bogus.*not valid.*\['sim', 'serial'\]", run.output()), run.output()
    assert "process started" not in run.output()


def test_ctrl_c_stops_the_launched_graph_with_exit_0(launch, ros):
    run = launch("backend:=sim")
    assert _wait_up(run, 60.0), run.output()
    time.sleep(1.0)  # let the graph run
    assert len(run.leftovers()) == len(RIG) + 1, run.output()  # the launch and its nodes
    run.proc.send_signal(signal.SIGINT)
    run.assert_stopped_cleanly(run.ended(20.0, "SIGINT"))


@pytest.mark.parametrize(("argument", "line"), [
    ("set:=joint_pid_shoulder:pid.kpp:=3",
     "set joint_pid_shoulder:pid.kpp:=3: pid.kpp is not a parameter of joint_pid_shoulder; closest: pid.kp"),
    ("set:=joint_pid_shoulder:pid.kp:=abc",
     "set joint_pid_shoulder:pid.kp:=abc: pid.kp: expected a number, got 'abc'"),
    ("set:=joint_pid_shoulder:pid.kp:=-1",
     "set joint_pid_shoulder:pid.kp:=-1: pid.kp: -1.0 is out of range; allowed [0, 1000] V/rad"),
    ("rate:=2", "rate: 2 applies only with sim_time"),
])
def test_a_setting_no_node_would_take_is_refused_before_any_node_starts(launch, argument, line):
    run = launch(argument)
    assert run.wait(60.0) != 0, run.output()
    assert line in run.output(), run.output()
    assert "process started" not in run.output()


def test_a_node_that_exits_ends_the_whole_launch_with_a_non_zero_status(launch):
    run = launch("set:=joint_pid_shoulder:pid.u_min:=8")  # in range, but above u_max: the node refuses it
    code = run.ended(60.0, "starting a node that exits")
    assert code == 1, run.output()
    assert re.search(r"pid\.u_min: must be below u_max", run.output()), run.output()
    exited = r"joint_pid_shoulder-\d+ exited with code 2: stopping the graph"
    assert re.search(exited, run.output()), run.output()
    assert len(re.findall(r"sending signal 'SIGINT'", run.output())) == len(RIG) - 1, run.output()  # the rest
    assert not run.leftovers(), run.output()


def test_a_node_stopped_from_outside_stops_the_graph_with_exit_0(launch, ros):
    run = launch()  # a SIGINT that reaches a node, not launch (a terminal Ctrl-C may reach the nodes first)
    assert _wait_up(run, 60.0), run.output()
    pid = int(re.search(r"\[span_command-\d+\]: process started with pid \[(\d+)\]", run.output()).group(1))
    os.kill(pid, signal.SIGINT)
    run.assert_stopped_cleanly(run.ended(20.0, "span_command stopped"))
