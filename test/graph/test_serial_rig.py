"""The rig graph over a serial line, as real processes: ``spanmorph mcu-emulator`` (the board and
the plant behind a pty) and ``spanmorph bringup --serial`` (valve_driver with the serial backend,
potentiometer_publisher, both joint_pid, inverse_kinematics, avian_mapping, span_command).

The emulator runs with ``--events``: its JSON events (hello, rx, watchdog, released, ...) and its
stdin (fault specs) let the tests inject faults and see what the board received. A probe node
publishes setpoints and reads /wing/measured and /diagnostics. Every wait is bounded; the closed-loop
tolerance is the sim graph's (test_closed_loop.py, where it is justified): within 1 % span, settled
within 9 s of the setpoint.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from spanmorph_msgs.msg import WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.ros import dds

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "rig_6bar_20_10.yaml"
TOLERANCE = 1.0  # [% span], as test_closed_loop.SPAN_TOL
SETTLE = 9.0  # [s], as test_closed_loop.SETTLE + 1 s
SETTLED_SAMPLES = 50  # consecutive /wing/measured inside the tolerance (0.5 s at 100 Hz)
CENTRE = [128, 128]


class Child:
    """A child process whose stdout lines are collected by a thread; waits are bounded."""

    def __init__(self, argv: list[str], stdin: bool = False) -> None:
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, stdin=subprocess.PIPE if stdin else subprocess.DEVNULL)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_line(self, match: Callable[[str], bool], since: int = 0, timeout: float = 20.0) -> str:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines[since:]:
                    if match(line):
                        return line
                left = deadline - time.monotonic()
                assert left > 0, f"no such line in time; last lines: {self.lines[-5:]}"
                self._cond.wait(left)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


class Board(Child):
    """``spanmorph mcu-emulator --events`` on a link; its events, and faults through its stdin."""

    def __init__(self, link: Path, *args: str) -> None:
        super().__init__([sys.executable, "-m", "spanmorph_ros.cli", "mcu-emulator", "--link", str(link),
                          "--events", *args], stdin=True)
        self.path = self.wait_line(lambda line: line.startswith("/dev/"), timeout=10.0)

    def events(self) -> list[dict]:
        with self._cond:
            return [json.loads(line) for line in self.lines[1:] if line.startswith("{")]

    def wait_event(self, kind: str, match: Callable[[dict], bool] | None = None, after: float = -1.0,
                   timeout: float = 10.0) -> dict:
        """The first event of ``kind`` (emulator time ``t`` > ``after``) matching ``match``."""
        line = self.wait_line(lambda raw: raw.startswith("{") and (e := json.loads(raw))["event"] == kind
                              and e["t"] > after and (match is None or match(e)), timeout=timeout)
        return json.loads(line)

    def fault(self, spec: str) -> None:
        self.proc.stdin.write(spec + "\n")
        self.proc.stdin.flush()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.fault("quit")
        return super().stop()


class Probe:
    """The tester node: setpoints out, /wing/measured and the valve driver's diagnostics in."""

    def __init__(self) -> None:
        self.node = Node("serial_rig_probe")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.measured: list[float] = []
        self.diags: dict[str, list[tuple[int, str, dict[str, str]]]] = {}
        self.setpoint = self.node.create_publisher(Float64, "/span/setpoint", 10)
        self.node.create_subscription(WingTarget, "/wing/measured",
                                      lambda m: self.measured.append(m.span_pct), 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            self.diags.setdefault(s.name, []).append((s.level[0], s.message, values))

    def spin_until(self, done: Callable[[], bool], timeout: float = 10.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"{what} not reached within {timeout:g} s"
            self.executor.spin_once(timeout_sec=0.01)

    def backend(self, node: str = "valve_driver") -> tuple[int, str, dict[str, str]]:
        """The latest backend status of ``node``."""
        self.spin_until(lambda: bool(self.diags.get(f"{node}: backend")), what=f"{node} backend diagnostics")
        return self.diags[f"{node}: backend"][-1]

    def wait_backend(self, match: Callable[[int, str, dict[str, str]], bool], node: str = "valve_driver",
                     timeout: float = 10.0) -> tuple[int, str, dict[str, str]]:
        name = f"{node}: backend"
        seen = len(self.diags.get(name, []))
        self.spin_until(lambda: any(match(*s) for s in self.diags.get(name, [])[seen:]), timeout,
                        f"{node} backend status")
        return next(s for s in self.diags[name][seen:] if match(*s))

    def track(self, span: float) -> float:
        """Command ``span`` [%]; wait until /wing/measured has settled within TOLERANCE; returns the last."""
        self.spin_until(lambda: self.setpoint.get_subscription_count() >= 1, what="span_command")
        self.setpoint.publish(Float64(data=span))
        start = len(self.measured)

        def settled() -> bool:
            recent = self.measured[start:][-SETTLED_SAMPLES:]
            return len(recent) == SETTLED_SAMPLES and all(abs(m - span) <= TOLERANCE for m in recent)
        try:
            self.spin_until(settled, SETTLE, f"span settled at {span} +- {TOLERANCE} %")
        except AssertionError as exc:
            recent = [round(m, 2) for m in self.measured[start:][-SETTLED_SAMPLES:]]
            raise AssertionError(f"{exc}: {len(self.measured) - start} samples since the command, "
                                 f"the last {recent}") from None
        return self.measured[-1]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="module")
def ros():
    dds.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture(scope="module")
def graph(ros, tmp_path_factory):
    """One emulated board and one brought-up graph for the ordered tests below."""
    tmp = tmp_path_factory.mktemp("serial_rig")
    link = tmp / "board"
    board = Board(link)
    bringup = Child([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--serial", str(link),
                     "--config", str(CONFIG)])
    probe = Probe()
    try:
        up = bringup.wait_line(lambda line: "up: /valve_driver (pid" in line)
        bringup.wait_line(lambda line: "all nodes up" in line)
        pid = int(re.search(r"pid (\d+)", up).group(1))
        probe.spin_until(lambda: probe.backend()[0] == 0, what="the serial session")
        yield board, bringup, probe, pid
    finally:
        probe.close()
        bringup.stop()
        board.stop()


def alive(bringup: Child, pid: int) -> bool:
    """The valve driver still runs as the same process (it was never restarted)."""
    if any("exited: /valve_driver" in line for line in bringup.lines):
        return False
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except ProcessLookupError:
        return False
    return True


def host_errors(values: dict[str, str]) -> int:
    """Frames the host rejected (CRC and framing), from the backend diagnostics."""
    return int(values["crc_errors"]) + int(values["framing_errors"])


def board_errors(values: dict[str, str]) -> int:
    """Frames the board rejected, from its latest STATUS as the backend reports it."""
    return int(values["board_rx_crc_errors"]) + int(values["board_rx_frame_errors"])


def test_closed_loop_over_serial_tracks_40_then_60_percent(graph):
    """Tracks over the link with no link fault and no rejected frame while the loop runs.

    The counters are taken from the first status after the graph is up: while eight processes start
    on two cores, the driver or the emulator can stall past the 200 ms link and board timeouts (seen
    in 2 of 8 runs on Jazzy, 0 of 8 on Kilted, at the start only), and the link then centres and
    reconnects as designed (test_a_stall_centres_..., test_an_unplug_then_replug_...).
    """
    board, bringup, probe, pid = graph
    before = probe.wait_backend(lambda level, message, values: True)[2]  # a fresh status, not the last seen
    for span in (40.0, 60.0):
        assert probe.track(span) == pytest.approx(span, abs=TOLERANCE)
    level, message, values = probe.backend()
    assert level == 0 and message.startswith("board 0x454d5531 (protocol 1.0) on ")
    new = {key: int(values[key]) - int(before[key]) for key in ("samples", "faults", "crc_errors")}
    assert new["samples"] > 0 and (new["faults"], new["crc_errors"]) == (0, 0), str(values)


def test_one_percent_corrupt_bytes_are_counted_and_the_loop_still_tracks(graph):
    board, bringup, probe, pid = graph
    before = probe.backend()[2]
    board.fault("corrupt=0.01")
    try:
        assert probe.track(45.0) == pytest.approx(45.0, abs=TOLERANCE)
        _, _, values = probe.wait_backend(lambda lv, m, v: host_errors(v) >= host_errors(before) + 10
                                          and board_errors(v) > board_errors(before))  # both directions
        assert int(values["resyncs"]) > int(before["resyncs"])
    finally:
        board.fault("corrupt=0")
    assert alive(bringup, pid)


def test_a_stall_centres_on_the_first_frame_after_the_fault_and_control_resumes(graph):
    board, bringup, probe, pid = graph
    before = probe.backend()[2]
    board.fault("stall=500")
    stalled = board.wait_event("stall")
    level, message, values = probe.wait_backend(lambda lv, m, v: lv == 2)
    assert message.startswith("link lost: no SAMPLE for 0.2")
    end = board.wait_event("stall_end", after=stalled["t"])
    _, _, values = probe.wait_backend(lambda lv, m, v: lv == 0 and v["sessions"] != before["sessions"])
    assert int(values["faults"]) == int(before["faults"]) + 1
    assert int(values["reconnects"]) == int(before["reconnects"]) + 1
    centre = re.fullmatch(r"SET_VALVES \[128, 128\] seq (\d+), first frame after: no SAMPLE for 0\.2\d+ s",
                          values["last_centre"])
    assert centre, values["last_centre"]
    rx = [e for e in board.events() if e["event"] == "rx" and e["t"] >= end["t"]]
    at = next(i for i, e in enumerate(rx) if e["seq"] == int(centre.group(1)))
    assert rx[at]["type"] == "SET_VALVES" and rx[at]["counts"] == CENTRE
    assert [e["type"] for e in rx[at + 1:]] == ["HELLO"]  # the centre, then the new session's HELLO
    hello = board.wait_event("hello", after=end["t"])
    released = board.wait_event("released", after=hello["t"])
    assert released["t"] - end["t"] < 2.0  # control resumes
    assert probe.track(50.0) == pytest.approx(50.0, abs=TOLERANCE)
    assert alive(bringup, pid)


def test_an_unplug_then_replug_resumes_control_within_2_s_without_a_restart(graph):
    board, bringup, probe, pid = graph
    before = probe.backend()[2]
    board.fault("unplug=1000")
    unplugged = board.wait_event("unplug")
    _, message, _ = probe.wait_backend(lambda lv, m, v: lv == 2 and m.startswith("cannot open"))
    assert "a centre SET_VALVES will be the first frame" in message
    replug = board.wait_event("port", after=unplugged["t"])
    first = board.wait_event("rx", after=replug["t"])
    assert first["index"] == 0 and first["type"] == "SET_VALVES" and first["counts"] == CENTRE
    hello = board.wait_event("hello", after=replug["t"])
    released = board.wait_event("released", after=hello["t"])
    assert released["t"] - replug["t"] < 2.0
    _, _, values = probe.wait_backend(lambda lv, m, v: lv == 0 and v["sessions"] != before["sessions"])
    assert int(values["reconnects"]) == int(before["reconnects"]) + 1
    assert values["last_centre"].startswith("SET_VALVES [128, 128] seq ")
    assert "first frame after reopening" in values["last_centre"]
    assert probe.track(40.0) == pytest.approx(40.0, abs=TOLERANCE)
    assert alive(bringup, pid)


def test_a_killed_valve_driver_leaves_the_board_to_centre_within_its_watchdog(graph):
    board, bringup, probe, pid = graph
    probe.setpoint.publish(Float64(data=70.0))
    moving = board.wait_event("released")
    os.kill(pid, signal.SIGKILL)
    trip = board.wait_event("watchdog", after=moving["t"], timeout=5.0)
    assert trip["counts"] == CENTRE and trip["timeout_ms"] == 200
    assert 200.0 <= trip["silent_ms"] < 250.0  # within the watchdog timeout, plus the board loop's latency
    bringup.wait_line(lambda line: "exited: /valve_driver with code -9" in line)


def test_bad_configuration_is_a_clear_error_and_a_retry_loop_never_a_crash(ros, tmp_path):
    config = CONFIG
    wrong_baud, old_firmware = Board(tmp_path / "b115200"), Board(tmp_path / "v2", "--protocol", "2.0")
    drivers = {name: Child([sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args", "-r",
                            f"__node:={name}", "--params-file", str(config), "-p", "backend:=serial",
                            "-p", f"serial.port:={port}", *extra])
               for name, port, extra in [("vd_baud", wrong_baud.path, ["-p", "serial.baudrate:=250000"]),
                                         ("vd_version", old_firmware.path, [])]}
    probe = Probe()
    try:
        _, message, _ = probe.wait_backend(lambda lv, m, v: lv == 2, node="vd_version")
        assert message.startswith("the board speaks protocol 2.0, host 1.0: no session; retrying (attempt")
        _, message, _ = probe.wait_backend(lambda lv, m, v: lv == 2 and "baud" in m, node="vd_baud")
        assert re.fullmatch(rf"no valid frame from {wrong_baud.path} at 250000 baud in 2\.0 s \(\d+ bytes "
                            r"received, all rejected\): is serial.baudrate the board's rate\?; retrying "
                            r"\(attempt \d+\)", message), message
        probe.wait_backend(lambda lv, m, v: int(re.search(r"attempt (\d+)\)$", m).group(1)) >= 3,
                           node="vd_version")  # it keeps retrying
        assert all(d.proc.poll() is None for d in drivers.values())  # none crashed
    finally:
        probe.close()
        codes = [d.stop() for d in drivers.values()]
        for b in (wrong_baud, old_firmware):
            b.stop()
    assert codes == [0, 0]
    refused = subprocess.run([sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args",
                              "--params-file", str(config), "-p", "backend:=serial",
                              "-p", "serial.baudrate:=9600"],
                             cwd=REPO, capture_output=True, text=True, timeout=30)
    assert refused.returncode == 2  # a baud rate that cannot carry the sample rate: refused at start
    assert refused.stderr.strip().endswith("error: serial.baudrate: 100 Hz needs more than 80% of 9600 baud "
                                           "(28 bytes per SAMPLE); at most 27 Hz")


@pytest.mark.parametrize("kind", ["missing", "not a tty"])
def test_a_port_that_cannot_be_opened_at_start_ends_the_driver_with_exit_1_and_one_line(tmp_path, kind):
    port = tmp_path / ("nonexistent" if kind == "missing" else "file")
    if kind == "not a tty":
        port.touch()
    proc = subprocess.run([sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args",
                           "--params-file", str(CONFIG), "-p", "backend:=serial",
                           "-p", f"serial.port:={port}"], cwd=REPO, capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: cannot open {port} at 115200 baud: "), proc.stderr


def test_bringup_serial_to_a_missing_port_stops_the_graph_and_exits_1(tmp_path):
    port = tmp_path / "nonexistent"
    bringup = Child([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--serial", str(port),
                     "--config", str(CONFIG)])
    try:
        code = bringup.proc.wait(timeout=60.0)
    finally:
        bringup.stop()
    out = "\n".join(bringup.lines)
    assert code == 1, out
    assert f"error: cannot open {port} at 115200 baud: [Errno 2] could not open port" in out
    assert "exited while starting: valve_driver" in out or "exited: /valve_driver with code 1" in out
    assert "all nodes up" not in out
