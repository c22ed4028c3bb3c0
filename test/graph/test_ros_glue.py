"""The ROS glue: parameters declared from core specs, run-time validation, the node runner."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from spanmorph_ros.core.config import param
from spanmorph_ros.ros import dds
from spanmorph_ros.ros.params import bind
from spanmorph_ros.ros.runner import SHUTDOWN_GRACE


@dataclass(frozen=True)
class Gains:
    kp: float = param(2.0, "proportional gain", unit="V/rad", lo=0.0, hi=100.0)
    mode: str = param("a", "mode", choices=("a", "b"))
    bits: int = param(8, "DAC bits", lo=1, hi=16)


@pytest.fixture()
def node():
    dds.init()
    n = Node("glue_test")
    yield n
    n.destroy_node()
    rclpy.shutdown()


def test_declares_with_ranges_and_tracks_changes(node):
    seen = []
    binding = bind(node, Gains, prefix="pid.", on_change=seen.append)
    desc = node.describe_parameter("pid.kp")
    assert desc.floating_point_range[0].to_value == 100.0
    assert "V/rad" in desc.description
    assert node.describe_parameter("pid.bits").integer_range[0].from_value == 1
    ok = node.set_parameters([Parameter("pid.kp", value=5.0)])[0]
    assert ok.successful and binding.value.kp == 5.0 and seen[-1].kp == 5.0


def test_rejects_out_of_range_and_bad_choice(node):
    binding = bind(node, Gains, prefix="pid.")
    assert not node.set_parameters([Parameter("pid.kp", value=-1.0)])[0].successful
    res = node.set_parameters([Parameter("pid.mode", value="zzz")])[0]
    assert not res.successful and "one of a, b" in res.reason
    assert binding.value == Gains()


STUCK_NODE = """
import sys, time
from rclpy.node import Node
from spanmorph_ros.ros.runner import run

class Stuck(Node):
    def __init__(self):
        super().__init__("stuck")
        self.create_timer(0.01, self.tick)

    def tick(self):
        print("up", flush=True)
        if sys.argv[1] == "callback":
            time.sleep(60)

    def shutdown(self):
        time.sleep(60)

sys.exit(run(Stuck, sys.argv[:1]))
"""


def _start(script: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", script, *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.mark.parametrize("where", ["callback", "teardown"])
def test_a_stuck_node_prints_where_and_exits_1_before_the_supervisor_kills_it(where):
    proc = _start(STUCK_NODE, where)
    try:
        assert proc.stdout.readline() == "up\n"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20.0)
        elapsed = time.monotonic() - t0
    finally:
        _kill(proc)
    assert proc.returncode == 1
    assert SHUTDOWN_GRACE <= elapsed < 5.0  # 5 s: when Supervisor.stop SIGKILLs
    frame = {"callback": "in tick", "teardown": "in shutdown"}[where]
    assert "Timeout (" in err and frame in err, err  # faulthandler's dump names the stuck frame


SLOW_EXIT_NODE = """
import atexit, sys, time
from rclpy.node import Node
from spanmorph_ros.ros.runner import SHUTDOWN_GRACE, run

class Quick(Node):
    def __init__(self):
        super().__init__("quick_teardown")
        self.create_timer(0.01, self.tick)

    def tick(self):
        print("up", flush=True)

def slow_exit():
    print("exiting", flush=True)
    time.sleep(SHUTDOWN_GRACE + 1.0 if sys.argv[1] == "slow" else 60.0)
    print("exited", flush=True)

atexit.register(slow_exit)  # runs after run() returned, as the interpreter's and DDS' own exit
sys.exit(run(Quick, sys.argv[:1]))
"""


def test_a_slow_exit_after_the_teardown_is_not_cut_by_the_stop_deadline():
    proc = _start(SLOW_EXIT_NODE, "slow")
    try:
        assert proc.stdout.readline() == "up\n"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20.0)
    finally:
        _kill(proc)
    assert proc.returncode == 0, err
    assert "Timeout (" not in err
    assert out.rstrip().endswith("exiting\nexited")  # the exit outlived SHUTDOWN_GRACE and ran to its end


def test_a_hung_exit_after_the_teardown_ends_at_the_next_sigterm():
    proc = _start(SLOW_EXIT_NODE, "hung")
    try:
        assert proc.stdout.readline() == "up\n"
        proc.send_signal(signal.SIGINT)
        while (line := proc.stdout.readline()) == "up\n":
            pass
        assert line == "exiting\n"
        proc.send_signal(signal.SIGINT)  # still ignored: a second Ctrl-C (terminal and launch) is harmless
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20.0)
    finally:
        _kill(proc)
    assert proc.returncode == -signal.SIGTERM
    assert "Timeout (" not in err
