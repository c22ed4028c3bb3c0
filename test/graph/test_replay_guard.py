"""`spanmorph bag play` into a live graph: control topics are refused while a rig driver runs,
unless allowed, remapped or left out; /diagnostics from the bag goes to /replay/diagnostics."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from harness import Probe, stop
from rclpy.node import Node
from sensor_msgs.msg import JointState
from spanmorph_msgs.msg import RawSample, WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.recording.typestore import default_types
from spanmorph_ros.recording.writer import BagWriter, Topic

CLI = [sys.executable, "-m", "spanmorph_ros.cli", "bag", "play"]
N = 20  # messages per topic in the bag
TOPICS = {"/joints/target": JointState, "/span/setpoint": Float64, "/wing/measured": WingTarget,
          "/diagnostics": DiagnosticArray, "/replay/joints/target": JointState,
          "/replay/span/setpoint": Float64, "/replay/diagnostics": DiagnosticArray}
"""What the test subscribes to: the bag's names and the names they are replayed under."""
T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """/joints/target, /span/setpoint, /wing/measured and /diagnostics, N each, 10 ms apart."""
    path = tmp_path_factory.mktemp("guard") / "bag"
    types = default_types()
    c = types.message_class
    js, f64, wt, da = ("sensor_msgs/msg/JointState", "std_msgs/msg/Float64", "spanmorph_msgs/msg/WingTarget",
                       "diagnostic_msgs/msg/DiagnosticArray")

    def header(i: int) -> object:
        return c("std_msgs/msg/Header")(c("builtin_interfaces/msg/Time")(0, i), "")

    none = np.array([], dtype=float)
    samples = {
        "/joints/target": (js, lambda i: c(js)(header(i), ["shoulder"], np.array([0.1 * i]), none, none)),
        "/span/setpoint": (f64, lambda i: c(f64)(50.0 + i)),
        "/wing/measured": (wt, lambda i: c(wt)(header(i), 50.0, 0.1, 0.2, 0.3, "coupled_xy", True, False)),
        "/diagnostics": (da, lambda i: c(da)(header(i), [
            c("diagnostic_msgs/msg/DiagnosticStatus")(2, "recorded: status", str(i), "", [])])),
    }
    with BagWriter(path) as w:
        ids = {t: w.add_topic(Topic(t, types.schema(typ))) for t, (typ, _) in samples.items()}
        for i in range(N):
            for k, (t, (typ, make)) in enumerate(samples.items()):
                w.write(ids[t], T0 + i * 10_000_000 + k, types.serialize(make(i), typ))
    return path


class Graph(Probe):
    """The test's side of the domain: an optional fake driver and subscribers that count."""

    def __init__(self) -> None:
        super().__init__("replay_guard_test", diagnostics=False, spin_timeout=0.01)
        self.got: dict[str, list] = {}
        for topic, typ in TOPICS.items():
            self.got[topic] = []
            self.subscribe(typ, topic, self.got[topic].append)
        self.drivers: list[Node] = []

    def driver(self, name: str, publishes_raw: bool) -> None:
        """A stand-in for the rig driver: a node ``name``, publishing /rig/raw if asked."""
        node = Node(name)
        if publishes_raw:
            node.create_publisher(RawSample, "/rig/raw", 10)
        self.drivers.append(node)

    def play(self, bag: Path, *args: str, timeout: float = 40.0) -> subprocess.CompletedProcess:
        """Run the player to its end while spinning; returns its exit code and output."""
        proc = subprocess.Popen([*CLI, str(bag), *args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            self.spin_until(lambda: proc.poll() is not None, timeout, what="the player's end")
            self.spin_for(0.3)  # the last messages are still on their way
            out, err = proc.communicate()
        finally:
            stop(proc, signal.SIGKILL, group=True)
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)

    def counts(self) -> dict[str, int]:
        return {t: len(m) for t, m in self.got.items()}

    def close(self) -> None:
        super().close()
        for node in self.drivers:
            node.destroy_node()


@pytest.fixture()
def graph(ros) -> Iterator[Graph]:
    g = Graph()
    yield g
    g.close()


NOTHING = dict.fromkeys(TOPICS, 0)


@pytest.mark.parametrize("name, publishes_raw", [("valve_driver", True), ("valve_driver", False),
                                                 ("sim_board", True)])
def test_play_refuses_control_topics_while_a_driver_runs(bag, graph, name, publishes_raw):
    graph.driver(name, publishes_raw)
    done = graph.play(bag, "--wait-subscribers", "5")
    err = done.stderr.strip()
    assert done.returncode == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"/{name}" in err and "/joints/target, /span/setpoint" in err and "--allow-commands" in err, err
    assert "/wing/measured" not in err and "/diagnostics" not in err
    assert graph.counts() == NOTHING


@pytest.mark.parametrize("args, played", [
    (["--allow-commands"], {"/joints/target": N, "/span/setpoint": N}),
    (["--remap", "/joints/target:=/replay/joints/target", "/span/setpoint:=/replay/span/setpoint"],
     {"/replay/joints/target": N, "/replay/span/setpoint": N}),
    (["--topics", "/wing/measured", "/diagnostics"], {}),
], ids=["allow-commands", "remapped", "left-out"])
def test_play_with_a_driver_when_asked_remapped_or_left_out(bag, graph, args, played):
    graph.driver("valve_driver", True)
    done = graph.play(bag, *args, "--wait-subscribers", "5")
    assert done.returncode == 0, done.stderr
    assert graph.counts() == {**NOTHING, "/wing/measured": N, "/replay/diagnostics": N, **played}


def test_play_without_a_driver_keeps_diagnostics_off_the_live_topic(bag, graph):
    done = graph.play(bag, "--wait-subscribers", "5")
    assert done.returncode == 0, done.stderr
    assert graph.counts() == {**NOTHING, "/joints/target": N, "/span/setpoint": N, "/wing/measured": N,
                              "/replay/diagnostics": N}
    assert "publishing /diagnostics as /replay/diagnostics" in done.stderr
    assert [m.status[0].name for m in graph.got["/replay/diagnostics"]] == ["recorded: status"] * N


def test_a_remap_puts_diagnostics_back_on_the_live_topic(bag, graph):
    done = graph.play(bag, "--topics", "/diagnostics", "--remap", "/diagnostics:=/diagnostics",
                      "--wait-subscribers", "5")
    assert done.returncode == 0, done.stderr
    assert graph.counts() == {**NOTHING, "/diagnostics": N}
