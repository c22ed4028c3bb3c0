"""The rig graph over a serial line, as real processes: ``spanmorph mcu-emulator`` (the board and
the plant behind a pty) and ``spanmorph bringup --serial`` (valve_driver with the serial backend,
potentiometer_publisher, both joint_pid, inverse_kinematics, avian_mapping, span_command).

The emulator runs with ``--events``: its JSON events (hello, rx, watchdog, released, ...) and its
stdin (fault specs) let the tests inject faults and see what the board received. A probe node
publishes setpoints and reads /wing/measured, /rig/raw and /diagnostics. Every wait is bounded (a
wall-clock wait, not a tolerance); the closed-loop tolerance is the sim graph's (test_closed_loop.py,
where it is justified): within 1 % span, settled within 9 s of the board's clock after the setpoint.
Deadlines are judged on the board's clock (its event times and ``mcu_time_us``) and on header
stamps. The last test runs the backend in process against the emulator, to hold its I/O thread up.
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
from harness import Probe, Status, stop
from spanmorph_msgs.msg import RawSample, WingTarget
from std_msgs.msg import Float64

from spanmorph_ros.ros import dds
from spanmorph_ros.ros.convert import stamp_ns

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "rig_6bar_20_10.yaml"
TOLERANCE = 1.0  # [% span], as test_closed_loop.SPAN_TOL
SETTLE = 9.0  # [s], as test_closed_loop.SETTLE + 1 s
SETTLED_SAMPLES = 50  # consecutive /wing/measured inside the tolerance (0.5 s at 100 Hz)
CENTRE = [128, 128]
BACKEND = "valve_driver: backend"
"""The valve driver's backend status."""
SILENCE_FAULT = re.compile(r"link lost: no SAMPLE for \d+\.\d{3} s; valves centred; retrying \(attempt \d+\)")
"""The backend's ERROR status for a link fault that is a SAMPLE silence (a stall on either side)."""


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

    def stop(self) -> int | None:
        """:func:`harness.stop`: SIGINT, SIGKILL after 10 s; the exit code, None if it had to be killed."""
        return stop(self.proc, grace=10.0)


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

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.fault("quit")
        return super().stop()


class RigProbe(Probe):
    """The tester node (harness :class:`Probe`): setpoints out; /wing/measured, /rig/raw and the
    diagnostics in.

    Everything is kept with its header stamp (the valve driver's clock: a sample's stamp travels to
    /wing/measured), so the tests judge timing by stamps and by the board's clock (``mcu_time_us``)
    rather than by when this process got to read a message.
    """

    def __init__(self) -> None:
        super().__init__("serial_rig_probe", spin_timeout=0.01)
        self.measured: list[tuple[int, float]] = []  # (stamp ns, span_pct) of /wing/measured
        self.board_us: dict[int, int] = {}  # /rig/raw: stamp ns -> mcu_time_us (the board's clock)
        self.setpoint = self.publisher(Float64, "/span/setpoint", 10)
        self.subscribe(WingTarget, "/wing/measured", self._on_measured, 1000)
        self.subscribe(RawSample, "/rig/raw", self._on_raw, 1000)

    def _on_measured(self, msg: WingTarget) -> None:
        self.measured.append((stamp_ns(msg.header.stamp), msg.span_pct))

    def _on_raw(self, msg: RawSample) -> None:
        self.board_us[stamp_ns(msg.header.stamp)] = msg.mcu_time_us

    def backend(self) -> Status:
        """The valve driver's latest backend status (a wait for the first)."""
        self.wait_reported(BACKEND, timeout=10.0)
        return self.reported(BACKEND)[-1]

    def sessions_since(self, stamp: int) -> list[int]:
        """Stamps [ns] of the valve driver's first status in each session that began after ``stamp``."""
        seen, starts = None, []
        for status in self.reported(BACKEND):
            sessions = int(status.values["sessions"])
            if status.stamp > stamp and seen is not None and sessions > seen:
                starts.append(status.stamp)
            seen = sessions if seen is None else max(seen, sessions)
        return starts

    def track(self, span: float, timeout: float = 120.0) -> float:
        """Command ``span`` [%]; wait until /wing/measured has settled within TOLERANCE; returns the last.

        Settled: SETTLED_SAMPLES consecutive samples inside the tolerance, the last of them at most
        SETTLE of the board's clock after the first sample of the window. The window opens at the
        command, and again at the first status of each new session (a link fault recovered: the
        valves were centred meanwhile, tracking starts over). ``timeout`` is a wall-clock wait only.
        """
        self.wait_matched([self.setpoint], timeout=10.0, what="span_command")
        commanded = self.node.get_clock().now().nanoseconds
        self.setpoint.publish(Float64(data=span))
        verdict: dict[str, object] = {}

        def window() -> list[tuple[int, int, float]]:
            opened = max([commanded, *self.sessions_since(commanded)])
            board = self.board_us
            return [(at, board[at], m) for at, m in self.measured if at > opened and at in board]

        def judged() -> bool:
            samples = window()
            run = 0
            for at, board_us, m in samples:
                if board_us - samples[0][1] > SETTLE * 1e6:  # past SETTLE of board time, not settled:
                    verdict["late"] = samples  # late, unless a link fault came first, which a status
                    statuses = self.reported(BACKEND)  # after this sample tells
                    return bool(statuses) and statuses[-1].stamp > at and not self.faulted()
                run = run + 1 if abs(m - span) <= TOLERANCE else 0
                if run >= SETTLED_SAMPLES:
                    verdict["settled"] = m
                    return True
            return False
        self.spin_until(judged, timeout, what=f"span settled at {span} +- {TOLERANCE} % (or late)")
        if "settled" not in verdict:
            samples = verdict["late"]
            recent = [round(m, 2) for *_, m in samples[-SETTLED_SAMPLES:]]
            raise AssertionError(f"span not settled at {span} +- {TOLERANCE} % within {SETTLE:g} s of the "
                                 f"board's clock: {len(samples)} samples in the window, the last {recent}")
        return verdict["settled"]

    def faulted(self) -> bool:
        """The valve driver's latest backend status reports a link fault (no session)."""
        statuses = self.reported(BACKEND)
        return bool(statuses) and statuses[-1].level == 2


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
    probe = RigProbe()
    try:
        up = bringup.wait_line(lambda line: "up: /valve_driver (pid" in line, timeout=60.0)
        bringup.wait_line(lambda line: "all nodes up" in line, timeout=60.0)
        pid = int(re.search(r"pid (\d+)", up).group(1))
        probe.spin_until(lambda: probe.backend().level == 0, 60.0, what="the serial session")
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
    """Tracks over the link (within TOLERANCE, settled within SETTLE of the board's clock) with no
    rejected frame; every link fault meanwhile is a SAMPLE silence that the link recovered from.

    Faults are not ruled out, because a silence of ``serial.silence_timeout`` (200 ms) is a fault by
    design and a loaded two-core machine can hold the emulator's process up that long (measured
    beside two busy loops and other test runs: its loop held up to 0.4 s, 8 faults in 120 s; the
    board trips the same way when the driver is held up past its 200 ms watchdog). Those faults
    centre the valves and reconnect as designed (test_a_stall_..., test_an_unplug_...). Checked
    instead: each fault is such a silence ('no SAMPLE for ...'), each ended in a new session (faults
    <= reconnects: see ``recovered``; the link OK at the end), and tracking holds except across them
    (RigProbe.track opens its window again at each new session). A held-up host thread is no fault at all
    (test_a_host_io_thread_held_up_...). The counters are taken from the first status after the
    graph is up.
    """
    board, bringup, probe, pid = graph
    before = probe.wait_reported(BACKEND, time.monotonic(), timeout=30.0).values  # fresh, not the last seen
    since = time.monotonic()
    for span in (44.0, 56.0):  # inside the spans the calibrated twin can hold (40-59 %, docs/plant.md)
        assert probe.track(span) == pytest.approx(span, abs=TOLERANCE)
    last = probe.wait_reported(BACKEND, time.monotonic(), level=0, timeout=30.0)  # recovered, no WARN
    message, values = last.message, last.values
    assert message.startswith("board 0x454d5531 (protocol 1.0) on ")
    new = {key: int(values[key]) - int(before[key])
           for key in ("samples", "faults", "reconnects", "crc_errors", "framing_errors")}
    faults = {s.message for s in probe.reported(BACKEND, since, level=2)}
    assert new["samples"] > 0 and new["faults"] <= new["reconnects"], f"{new} {values}"
    assert (new["crc_errors"], new["framing_errors"]) == (0, 0), f"{new} {values}"
    assert all(SILENCE_FAULT.fullmatch(m) for m in faults), f"{faults} {values}"


def test_one_percent_corrupt_bytes_are_counted_and_the_loop_still_tracks(graph):
    board, bringup, probe, pid = graph
    before = probe.backend().values
    board.fault("corrupt=0.01")
    try:
        assert probe.track(45.0) == pytest.approx(45.0, abs=TOLERANCE)
        values = probe.wait_reported(BACKEND, time.monotonic(), timeout=30.0,
                                     where=lambda s: host_errors(s.values) >= host_errors(before) + 10
                                     and board_errors(s.values) > board_errors(before)).values  # both ways
        assert int(values["resyncs"]) > int(before["resyncs"])
    finally:
        board.fault("corrupt=0")
    assert alive(bringup, pid)


def recovered(probe: RigProbe, before: dict[str, str], since: float, values: dict[str, str]) -> list[str]:
    """Check that every link fault since ``before`` ended in a new session (by ``values``, a later
    status); returns the ERROR messages received after ``since`` [s, monotonic].

    A fault can take more than one session: a board held up past ``serial.hello_period`` (0.5 s)
    answers each repeated HELLO of the attempt, and each answer restarts its session (spec §8.2).
    """
    faults = int(values["faults"]) - int(before["faults"])
    reconnects = int(values["reconnects"]) - int(before["reconnects"])
    assert 1 <= faults <= reconnects and values["state"] == "running", f"{before} -> {values}"
    return [s.message for s in probe.reported(BACKEND, since, level=2)]


def test_a_stall_centres_on_the_first_frame_after_the_fault_and_control_resumes(graph):
    """A 500 ms stall of the board's serial I/O: the host judges the silence (at least
    ``serial.silence_timeout``, 0.2 s, and within the stall: the link is judged by what arrived),
    centres with its first frame after the fault, then a HELLO, and control resumes.

    Control resumes within 2 s of the stall's end on the board's clock: the host's HELLO waits in the
    port when the stall ends, so the bound leaves the scheduler of a loaded machine most of 2 s. The
    stall's fault is found by its centre frame (the last but one the board read after the stall);
    other faults meanwhile must be SAMPLE silences that the link recovered from.
    """
    board, bringup, probe, pid = graph
    before = probe.backend().values
    since = time.monotonic()
    board.fault("stall=500")
    stalled = board.wait_event("stall")
    end = board.wait_event("stall_end", after=stalled["t"])
    hello = board.wait_event("hello", after=end["t"])
    rx = [e for e in board.events() if e["event"] == "rx" and e["t"] >= end["t"]]  # ends with the HELLO
    assert [e["type"] for e in rx[-2:]] == ["SET_VALVES", "HELLO"] and rx[-2]["counts"] == CENTRE, rx
    centre = re.compile(rf"SET_VALVES \[128, 128\] seq {rx[-2]['seq']}, first frame after: no SAMPLE for "
                        r"(\d+\.\d{3}) s")
    values = probe.wait_reported(BACKEND, since, level=0, timeout=30.0,
                                 where=lambda s: centre.fullmatch(s.values["last_centre"]) is not None).values
    silence = float(centre.fullmatch(values["last_centre"]).group(1))
    assert 0.2 <= silence < 0.5, values["last_centre"]  # never early; judged during the stall
    errors = recovered(probe, before, since, values)
    assert all(SILENCE_FAULT.fullmatch(m) for m in errors), errors
    released = board.wait_event("released", after=hello["t"])
    assert released["t"] - end["t"] < 2.0  # control resumes
    assert probe.track(50.0) == pytest.approx(50.0, abs=TOLERANCE)
    assert alive(bringup, pid)


def test_an_unplug_then_replug_resumes_control_within_2_s_without_a_restart(graph):
    """The pty vanishes for 1 s: the host reports the port it cannot open, and once it is back the
    first frame the new board reads is the centre SET_VALVES, then the session resumes control.

    Within 2 s of the replug on the board's clock: the host retries the port at least every
    ``serial.backoff_max`` (1 s), and the handshake takes milliseconds, so the bound leaves the
    scheduler about 1 s. Other faults meanwhile must be SAMPLE silences that the link recovered from.
    """
    board, bringup, probe, pid = graph
    before = probe.backend().values
    since = time.monotonic()
    board.fault("unplug=1000")
    unplugged = board.wait_event("unplug")
    message = probe.wait_reported(BACKEND, since, level=2, timeout=30.0,
                                  where=lambda s: s.message.startswith("cannot open")).message
    assert "a centre SET_VALVES will be the first frame" in message
    replug = board.wait_event("port", after=unplugged["t"])
    first = board.wait_event("rx", after=replug["t"])
    assert first["index"] == 0 and first["type"] == "SET_VALVES" and first["counts"] == CENTRE
    hello = board.wait_event("hello", after=replug["t"])
    released = board.wait_event("released", after=hello["t"])
    assert released["t"] - replug["t"] < 2.0
    reopened = lambda s: "first frame after reopening" in s.values["last_centre"]
    values = probe.wait_reported(BACKEND, since, level=0, where=reopened, timeout=30.0).values
    assert values["last_centre"].startswith("SET_VALVES [128, 128] seq ")
    errors = recovered(probe, before, since, values)
    unplug = ("link lost: read error", "link lost: write error", "cannot flush", "cannot open")
    assert all(SILENCE_FAULT.fullmatch(m) or m.startswith(unplug) for m in errors), errors
    assert probe.track(44.0) == pytest.approx(44.0, abs=TOLERANCE)
    assert alive(bringup, pid)


def test_a_killed_valve_driver_leaves_the_board_to_centre_within_its_watchdog(graph):
    """SIGKILL of the driver: the board trips at its watchdog timeout after the host's last frame.

    The silence is the board's own timing (``silent_ms``, on the board's clock: the emulator runs its
    timers at their due times however late its thread gets to them), so it is exactly the 200 ms.
    """
    board, bringup, probe, pid = graph
    probe.setpoint.publish(Float64(data=70.0))
    last = board.events()[-1]["t"]  # the trip to judge comes after the kill
    os.kill(pid, signal.SIGKILL)
    trip = board.wait_event("watchdog", after=last, timeout=10.0)
    assert trip["counts"] == CENTRE and trip["timeout_ms"] == 200
    assert trip["silent_ms"] == 200.0
    bringup.wait_line(lambda line: "exited: /valve_driver with code -9" in line)


def test_bad_configuration_is_a_clear_error_and_a_retry_loop_never_a_crash(ros, tmp_path):
    config = CONFIG
    wrong_baud, old_firmware = Board(tmp_path / "b115200"), Board(tmp_path / "v2", "--protocol", "2.0")
    drivers = {name: Child([sys.executable, "-m", "spanmorph_ros.nodes.valve_driver", "--ros-args", "-r",
                            f"__node:={name}", "--params-file", str(config), "-p", "backend:=serial",
                            "-p", f"serial.port:={port}", *extra])
               for name, port, extra in [("vd_baud", wrong_baud.path, ["-p", "serial.baudrate:=250000"]),
                                         ("vd_version", old_firmware.path, [])]}
    probe = RigProbe()
    try:
        message = probe.wait_reported("vd_version: backend", time.monotonic(), level=2, timeout=30.0).message
        assert message.startswith("the board speaks protocol 2.0, host 1.0: no session; retrying (attempt")
        message = probe.wait_reported("vd_baud: backend", time.monotonic(), level=2, timeout=30.0,
                                      where=lambda s: "baud" in s.message).message
        assert re.fullmatch(rf"no valid frame from {wrong_baud.path} at 250000 baud in 2\.0 s \(\d+ bytes "
                            r"received, all rejected\): is serial.baudrate the board's rate\?; retrying "
                            r"\(attempt \d+\)", message), message
        probe.wait_reported("vd_version: backend", time.monotonic(), timeout=30.0,  # it keeps retrying
                            where=lambda s: int(re.search(r"attempt (\d+)\)$", s.message).group(1)) >= 3)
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


@pytest.mark.parametrize("composed", [False, True], ids=["separate", "composed"])
def test_bringup_serial_to_a_missing_port_stops_the_graph_and_exits_1(tmp_path, composed):
    port = tmp_path / "nonexistent"
    bringup = Child([sys.executable, "-m", "spanmorph_ros.cli", "bringup", "--serial", str(port),
                     "--config", str(CONFIG), *(["--composed"] if composed else [])])
    try:
        code = bringup.proc.wait(timeout=60.0)
    finally:
        bringup.stop()
    out = "\n".join(bringup.lines)
    assert code == 1, out
    assert f"error: cannot open {port} at 115200 baud: [Errno 2] could not open port" in out
    process = "rig_container" if composed else "valve_driver"
    assert f"exited while starting: {process}" in out or f"exited: /{process} with code 1" in out
    assert "all nodes up" not in out
    assert "not up after" not in out  # stopped on the exit, not after bringup's start-up timeout


def test_a_host_io_thread_held_up_after_its_read_judges_the_link_by_what_arrived(tmp_path, monkeypatch):
    """The backend's I/O thread held up for 300 ms just after a read that returned no whole frame (the
    GIL or the scheduler of a loaded machine), in process against the emulator on a pty.

    The board's samples of that time wait in the port and are read before the timers judge the link:
    no 'no SAMPLE' judgement is ever made while the board was writing samples (each judgement of a
    silence of X s at ``now`` has no SAMPLE written to the pty in the X s before ``now``), so this
    hold-up is no link fault. The board, to which the host was silent for 300 ms, trips its watchdog:
    that is the fail-safe working (the host did not feed it).
    """
    import serial

    from spanmorph_ros.backends.serial import LinkState, SerialBackend, SerialParams
    from spanmorph_ros.core.config import build
    from spanmorph_ros.core.plant.rig import Rig, load_plant_params
    from spanmorph_ros.mcu.emulator import Emulator

    armed, held = threading.Event(), threading.Event()

    class HeldUp(serial.Serial):
        def read(self, size: int = 1) -> bytes:
            data = super().read(size)
            if armed.is_set() and not held.is_set() and size == 1:  # nothing was waiting before it
                held.set()
                time.sleep(0.3)
            return data

    monkeypatch.setattr(serial, "Serial", HeldUp)
    plant = load_plant_params(CONFIG)
    emu = Emulator(Rig(plant, seed=3), link=tmp_path / "board")
    writes: list[float] = []  # monotonic time after each write of SAMPLEs to the pty
    emu_write = emu._write

    def write() -> None:
        n = len(emu.written)
        emu_write()
        if len(emu.written) != n:
            writes.append(time.monotonic())

    emu._write = write
    emu.start()
    backend = SerialBackend(build(SerialParams, {"port": str(tmp_path / "board")}), plant.dac, 100)
    judged: list[tuple[float, float]] = []  # (now, silence) of each 'no SAMPLE' judgement
    lost = backend._lost

    def judge(port, reason: str, now: float) -> None:
        if silence := re.fullmatch(r"no SAMPLE for ([\d.]+) s", reason):
            judged.append((now, float(silence.group(1))))
        lost(port, reason, now)

    backend._lost = judge
    backend.start(lambda: None)

    def poll_until(done: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + 30.0  # a wait, not a bound
        while not done():
            assert time.monotonic() < deadline, f"{what} not reached; {backend.health()}"
            backend.keepalive(0.1)  # as the driver's command check renews the feed lease
            backend.poll()
            time.sleep(0.005)
    try:
        poll_until(lambda: backend._state is LinkState.RUNNING, "a session")
        began = time.monotonic()
        armed.set()
        poll_until(held.is_set, "the held-up read")
        end = time.monotonic() + 0.6  # past the hold-up and one silence timeout
        poll_until(lambda: time.monotonic() > end, "the end")
    finally:
        backend.close()
        emu.stop()
    trips = [e for e in emu.events if e.kind == "watchdog" and began <= e.t <= end]
    wrong = [(now, silence) for now, silence in judged
             if any(now - silence + 0.0005 < w < now for w in writes)]
    assert not wrong, (wrong, backend.health().values)
    assert trips, emu.events[-5:]  # the host wrote nothing for 300 ms: the board centred
