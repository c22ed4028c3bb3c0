"""The ROS glue: parameters declared from core specs, run-time validation, the node runner."""

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest
from harness import stop
from rclpy.node import Node
from rclpy.parameter import Parameter

from spanmorph_ros.core.config import param
from spanmorph_ros.ros.params import bind
from spanmorph_ros.ros.runner import SHUTDOWN_GRACE


@dataclass(frozen=True)
class Gains:
    kp: float = param(2.0, "proportional gain", unit="V/rad", lo=0.0, hi=100.0)
    mode: str = param("a", "mode", choices=("a", "b"))
    bits: int = param(8, "DAC bits", lo=1, hi=16)


@pytest.fixture()
def node(ros):
    n = Node("glue_test")
    yield n
    n.destroy_node()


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


NODE = """
import atexit, sys, time
from rclpy.node import Node
from spanmorph_ros.ros.runner import SHUTDOWN_GRACE, run

MODE = sys.argv[1]
STUCK = MODE in ("callback", "teardown")  # stuck in a callback or in the teardown; else a clean teardown

class Tested(Node):
    def __init__(self):
        super().__init__("stuck" if STUCK else "quick_teardown")
        self.create_timer(0.01, self.tick)

    def tick(self):
        print("up", flush=True)
        if MODE == "callback":
            time.sleep(60)

    def shutdown(self):
        if STUCK:
            time.sleep(60)

def slow_exit():
    print("exiting", flush=True)
    time.sleep(SHUTDOWN_GRACE + 1.0 if MODE == "slow" else 60.0)
    print("exited", flush=True)

if not STUCK:  # slow or hung: an exit that runs after run() returned, as the interpreter's and DDS' own
    atexit.register(slow_exit)
sys.exit(run(Tested, sys.argv[:1]))
"""
"""The node of the runner tests; its argument: callback, teardown (where it is stuck), slow or hung (its
exit after the teardown)."""


@contextmanager
def _up(script: str, arg: str) -> Iterator[subprocess.Popen[str]]:
    """The node ``script`` run with ``arg``, once it printed "up"; its group SIGKILLed at the end."""
    proc = subprocess.Popen([sys.executable, "-c", script, arg], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "up\n"
        yield proc
    finally:
        stop(proc, signal.SIGKILL, group=True)


@pytest.mark.parametrize("where", ["callback", "teardown"])
def test_a_stuck_node_prints_where_and_exits_1_before_the_supervisor_kills_it(where):
    with _up(NODE, where) as proc:
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20.0)
        elapsed = time.monotonic() - t0
    assert proc.returncode == 1
    assert SHUTDOWN_GRACE <= elapsed < 5.0  # 5 s: when Supervisor.stop SIGKILLs
    frame = {"callback": "in tick", "teardown": "in shutdown"}[where]
    assert "Timeout (" in err and frame in err, err  # faulthandler's dump names the stuck frame


def test_a_slow_exit_after_the_teardown_is_not_cut_by_the_stop_deadline():
    with _up(NODE, "slow") as proc:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20.0)
    assert proc.returncode == 0, err
    assert "Timeout (" not in err
    assert out.rstrip().endswith("exiting\nexited")  # the exit outlived SHUTDOWN_GRACE and ran to its end


def test_a_hung_exit_after_the_teardown_ends_at_the_next_sigterm():
    with _up(NODE, "hung") as proc:
        proc.send_signal(signal.SIGINT)
        while (line := proc.stdout.readline()) == "up\n":
            pass
        assert line == "exiting\n"
        proc.send_signal(signal.SIGINT)  # still ignored: a second Ctrl-C (terminal and launch) is harmless
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20.0)
    assert proc.returncode == -signal.SIGTERM
    assert "Timeout (" not in err


COMPOSED = """
import sys
from rclpy.node import Node
from spanmorph_ros.ros.runner import run_nodes

class Part(Node):
    def __init__(self, name, faulty):
        super().__init__(name)
        self.ticks, self.faulty = 0, faulty
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.ticks += 1
        if self.faulty and self.ticks == 5:
            raise RuntimeError("boom")

    def shutdown(self):
        print(f"shutdown {self.get_name()} after {self.ticks} ticks", flush=True)

sys.exit(run_nodes([lambda: Part("calm", False), lambda: Part("faulty", True), lambda: Part("last", False)],
                   sys.argv[:1]))
"""
"""Three nodes in one process on one executor (as rig_container runs the rig); the middle one raises."""


def test_a_composed_node_that_raises_stops_the_process_naming_it():
    done = subprocess.run([sys.executable, "-c", COMPOSED], capture_output=True, text=True, timeout=60.0,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "error: node /faulty raised RuntimeError: boom" in done.stderr
    assert "in tick" in done.stderr  # and its traceback
    hooks = [line.split()[1] for line in done.stdout.splitlines() if line.startswith("shutdown ")]
    assert hooks == ["last", "faulty", "calm"]  # every node torn down, the last built first
