"""The serial backend without ROS, against the MCU emulator over a real pty.

Each test runs the backend the way the valve_driver does: its I/O thread talks to the emulator, and
the test thread polls samples, reads health and renews the feed lease (as the node's command check
does). Waits are bounded polls of observable state.
"""

from __future__ import annotations

import shutil
import subprocess
import threading
import time
from itertools import pairwise
from pathlib import Path

import pytest
import serial

from spanmorph_ros.backends.base import BACKENDS, BackendStartError, Level
from spanmorph_ros.backends.serial import LinkState, SerialBackend, SerialParams, create
from spanmorph_ros.core.config import ConfigError, build
from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.plant.rig import Rig, load_plant_params
from spanmorph_ros.core.plant.valve import InvalidCommand
from spanmorph_ros.core.protocol import Heartbeat, Hello, SetValves
from spanmorph_ros.mcu.emulator import LATE_LIMIT, BoardParams, Emulator, FaultParams

CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig_6bar_20_10.yaml"
PLANT = load_plant_params(CONFIG)
DAC_PARAMS = PLANT.dac  # the rig-wide dac section: 8 bits over 3-7 V, the plant's and the host's
DAC = Dac(DAC_PARAMS)
CENTRE = (128, 128)
REPO = Path(__file__).resolve().parents[2]
LEASE = 0.1  # [s] the feed lease the valve_driver renews after each command check (its command_timeout)


class Driver:
    """A backend on ``port``, polled by the test thread as the node's executor would."""

    def __init__(self, port: Path, sample_rate: int = 100, **values: object) -> None:
        params = build(SerialParams, {"port": str(port), **values})
        self.backend = SerialBackend(params, DAC_PARAMS, sample_rate)
        self.samples: list = []
        self.health: list[tuple[Level, str]] = []  # every change of (level, message)
        self.backend.start(lambda: None)

    def until(self, done, timeout: float = 5.0, feed: dict[str, float] | None = None,
              lease: bool = True) -> None:
        """Poll until ``done()``; meanwhile command ``feed`` [V] and renew the feed lease on every poll."""
        deadline = time.monotonic() + timeout
        while True:
            for joint, volts in (feed or {}).items():
                self.backend.command(joint, *DAC.encode(volts))
            if lease:
                self.backend.keepalive(LEASE)
            self.samples += self.backend.poll()
            h = self.backend.health()
            if not self.health or self.health[-1] != (h.level, h.message):
                self.health.append((h.level, h.message))
            if done():
                return
            assert time.monotonic() < deadline, f"not reached in time; health: {self.health[-3:]}"
            time.sleep(0.005)

    def value(self, key: str) -> object:
        return self.backend.health().values[key]

    def running(self, sessions: int = 1) -> bool:
        return self.backend._state is LinkState.RUNNING and self.value("sessions") == sessions


@pytest.fixture()
def rig(tmp_path):
    """Start emulators and drivers; stop the drivers first, then the emulators."""
    made: list = []

    class Make:
        link = tmp_path / "board"

        @staticmethod
        def emulator(board: BoardParams | None = None, faults: FaultParams | None = None) -> Emulator:
            emu = Emulator(Rig(PLANT, seed=4), board, faults, link=Make.link)
            emu.start()
            made.append(emu)
            return emu

        @staticmethod
        def driver(**values: object) -> Driver:
            driver = Driver(Make.link, **values)
            made.insert(0, driver.backend)
            return driver

    yield Make
    for thing in made:
        if isinstance(thing, SerialBackend):
            thing.centre()
            thing.close()
        else:
            thing.stop()


def rx_after(emu: Emulator, kind: str) -> list[dict]:
    """The ``rx`` events after the latest event of ``kind`` (a stall end, a boot)."""
    start = max(i for i, e in enumerate(emu.events) if e.kind == kind)
    return [e.data for e in emu.events[start:] if e.kind == "rx"]


def test_create_declares_serial_and_dac_and_refuses_what_the_link_cannot_carry():
    assert BACKENDS["serial"] == "spanmorph_ros.backends.serial"

    def declare_with(values: dict):
        declared = []

        def declare(cls, prefix):
            declared.append((cls, prefix))
            return build(cls, values.get(prefix, {}))
        return declare, declared

    declare, declared = declare_with({"dac.": {"u_lo": 3.0, "u_hi": 7.0}})
    backend = create(declare, 100)
    assert declared == [(SerialParams, "serial."), (DacParams, "dac.")]
    assert backend.joints == ("shoulder", "elbow")
    assert backend.muscles == ("shoulder_A", "shoulder_B", "elbow_A", "elbow_B")
    assert backend.held == (5.0, 5.0)
    with pytest.raises(ConfigError, match=r"serial.baudrate: 1000 Hz needs more than 80% of 115200 baud "
                                          r"\(28 bytes per SAMPLE\); at most 329 Hz"):
        create(declare_with({})[0], 1000)
    with pytest.raises(ConfigError, match=r"serial.silence_timeout: 0.2 s is under 5 sample periods at 10 "
                                          r"Hz; allowed at least 0.5 s"):
        create(declare_with({})[0], 10)
    with pytest.raises(ConfigError, match=r"heartbeat_period: 0.1 s exceeds watchdog_timeout / 4 = 0.05 s"):
        create(declare_with({"serial.": {"heartbeat_period": 0.1}})[0], 100)


def test_samples_stream_and_commands_reach_the_board_as_dac_counts(rig):
    emu = rig.emulator()
    driver = rig.driver()
    driver.until(lambda: len(driver.samples) >= 50)
    samples = driver.samples
    assert [s.seq for s in samples] == list(range(1, len(samples) + 1))
    # one period of board time apart, except where the board skipped a backlog it fell behind by more
    # than LATE_LIMIT (its thread held up: one "overrun" event and SAMPLE_OVERRUN each; 439 ms once,
    # on a 2-core host beside two busy loops and a type check)
    gaps = [b.time_us - a.time_us for a, b in zip(samples, samples[1:], strict=False)]
    skips = [g for g in gaps if g != 10_000]
    assert len(skips) <= sum(e.kind == "overrun" for e in emu.events)
    assert all(g >= 10_000 + LATE_LIMIT * 1e6 for g in skips), skips
    assert all(len(s.pot_counts) == 2 and len(s.pressure_counts) == 4 for s in samples)
    health = driver.backend.health()
    assert health.level is Level.OK
    assert health.message == f"board 0x454d5531 (protocol 1.0) on {rig.link} at 115200 baud, 100 Hz"
    assert emu.state().watchdog_trips == 0  # 0.5 s idle on the board's clock: the HEARTBEATs fed it
    assert any(isinstance(m, Heartbeat) for _, _, m in emu.rx_log)
    driver.backend.command("shoulder", *DAC.encode(6.0))
    driver.backend.command("elbow", *DAC.encode(4.0))
    driver.until(lambda: emu.state().counts == (DAC.code(6.0), DAC.code(4.0)) == (191, 64))
    driver.backend.centre("elbow")  # the node does this on a stale command
    driver.until(lambda: emu.state().counts == (191, 128))
    driver.until(lambda: bool(driver.samples)  # none may have come yet on a loaded machine
                 and driver.samples[-1].applied_v == (DAC.volts(191), DAC.volts(128)))
    values = driver.backend.health().values
    assert (values["sessions"], values["faults"], values["crc_errors"], values["centre_sent"]) == (1, 0, 0, 0)
    assert float(values["latency_p99_ms"]) >= float(values["latency_p50_ms"]) > 0.0


def test_the_board_gets_exactly_the_commands_code_and_a_mismatch_is_refused(rig):
    emu = rig.emulator()
    driver = rig.driver()
    driver.until(lambda: driver.running())
    tie = DAC.volts(150) + DAC.step / 2  # the host would round this to 151: the code given is sent
    driver.backend.command("shoulder", tie, 150)
    driver.until(lambda: emu.state().counts == (150, 128))
    with pytest.raises(InvalidCommand, match="dac_counts 160 is .* not 5.0000 V"):
        driver.backend.command("elbow", 5.0, 160)
    driver.until(lambda: bool(driver.samples)  # none may have come yet on a loaded machine
                 and driver.samples[-1].applied_v == (DAC.volts(150), DAC.volts(128)))
    assert emu.state().counts == (150, 128) and driver.backend.held_codes == (150, 128)


def test_a_non_default_rate_and_watchdog_are_configured(rig):
    emu = rig.emulator()
    driver = Driver(rig.link, sample_rate=200, watchdog_timeout=0.1, heartbeat_period=0.025)
    try:
        driver.until(lambda: len(driver.samples) >= 40)
        configure = emu.wait_for("configure")
        assert configure.data == {"sample_rate_hz": 200, "watchdog_ms": 100, "accepted": True}
        state = emu.state()
        assert (state.sample_rate_hz, state.watchdog_ms) == (200, 100)
        stamps = [s.time_us for s in driver.samples[-20:]]
        gaps = [b - a for a, b in pairwise(stamps)]  # [us]
        # 200 Hz, never faster; an emulator thread held up past LATE_LIMIT skips samples (a longer gap)
        assert min(gaps) == 5000 and gaps.count(5000) > len(gaps) / 2, gaps
        assert driver.backend.health().message.endswith("at 115200 baud, 200 Hz")
    finally:
        driver.backend.close()


def test_corrupt_bytes_are_counted_and_the_samples_keep_coming(rig):
    rig.emulator(faults=FaultParams(corrupt=0.01))
    driver = rig.driver()
    driver.until(lambda: len(driver.samples) >= 100
                 and driver.value("crc_errors") + driver.value("framing_errors") >= 5, timeout=10.0)
    values = driver.backend.health().values
    assert values["resyncs"] >= 5 and values["frames_lost"] >= 5
    seqs = [s.seq for s in driver.samples]
    assert seqs == sorted(set(seqs))  # lost samples leave gaps, never repeats
    assert seqs[-1] - seqs[0] + 1 == len(seqs) + values["samples_lost"]
    assert (Level.WARN, f"board 0x454d5531 (protocol 1.0) on {rig.link} at 115200 baud, 100 Hz; corrupt "
            "frames on the link") in driver.health


def test_a_stall_centres_first_then_opens_a_new_session(rig):
    emu = rig.emulator()
    driver = rig.driver()
    feed = {"shoulder": 6.0, "elbow": 4.5}
    driver.until(lambda: driver.running() and emu.state().counts == (191, 96), feed=feed)
    emu.stall(0.5)
    driver.until(lambda: driver.running(sessions=2), feed=feed)
    errors = [m for level, m in driver.health if level is Level.ERROR]
    assert errors and errors[0].startswith("link lost: no SAMPLE for 0.2")
    values = driver.backend.health().values
    assert (values["faults"], values["centre_sent"], values["reconnects"]) == (1, 1, 1)
    centre_seq = int(values["last_centre"].split(" seq ")[1].split(",")[0])
    assert values["last_centre"].startswith("SET_VALVES [128, 128] seq ")
    assert ", first frame after: no SAMPLE for 0.2" in values["last_centre"]
    rx = rx_after(emu, "stall_end")
    at = next(i for i, f in enumerate(rx) if f["seq"] == centre_seq)
    assert rx[at]["type"] == "SET_VALVES" and rx[at]["centre"]
    assert [f["type"] for f in rx[at + 1:]] == ["HELLO"]  # nothing else between the centre and the HELLO
    # before it, only what was sent before the fault: commands, or a HEARTBEAT if a poll came late
    assert all(f["type"] in ("SET_VALVES", "HEARTBEAT") and not f["centre"] for f in rx[:at]), rx[:at]
    assert emu.wait_for("watchdog").data["timeout_ms"] == 200  # the board centred itself meanwhile
    driver.until(lambda: emu.state().counts == (191, 96), feed=feed)  # control resumes


def test_an_unplug_reopens_the_link_and_the_first_frame_is_a_centre(rig):
    emu = rig.emulator()
    driver = rig.driver()
    feed = {"shoulder": 6.0}
    driver.until(lambda: driver.running() and emu.state().counts == (191, 128) and driver.samples, feed=feed)
    last_seq = driver.samples[-1].seq
    emu.unplug(0.5)
    driver.until(lambda: driver.running(sessions=2), feed=feed)
    errors = [m for level, m in driver.health if level is Level.ERROR]
    assert any(m.startswith(f"cannot open {rig.link} at 115200 baud: [Errno 2]") and
               "a centre SET_VALVES will be the first frame" in m for m in errors)
    rx = rx_after(emu, "boot")
    assert rx[0]["type"] == "SET_VALVES" and rx[0]["centre"]  # NACKed NOT_CONNECTED: the board rebooted
    assert rx[1]["type"] == "HELLO"
    values = driver.backend.health().values
    assert values["faults"] == 1 and values["reconnects"] == 1
    assert "first frame after reopening" in values["last_centre"]
    driver.until(lambda: emu.state().counts == (191, 128) and driver.samples[-1].seq > last_seq + 5,
                 feed=feed)
    seqs = [s.seq for s in driver.samples]
    assert seqs == sorted(set(seqs))  # seq counts on across sessions


def test_a_board_reset_is_a_lost_session_and_recovers(rig):
    emu = rig.emulator()
    driver = rig.driver()
    feed = {"elbow": 6.5}
    driver.until(lambda: driver.running() and emu.state().counts == (128, 223), feed=feed)
    emu.reset()
    driver.until(lambda: driver.running(sessions=2), feed=feed)
    assert driver.value("last_fault") == "the board lost the session (NACK NOT_CONNECTED): it has reset"
    assert driver.value("last_nack").endswith(": NOT_CONNECTED")
    driver.until(lambda: emu.state().counts == (128, 223), feed=feed)


@pytest.mark.parametrize("port, reason", [
    ("missing", "[Errno 2] could not open port"),
    ("regular file", "Could not configure port: (25, 'Inappropriate ioctl for device')"),
    ("locked", "[Errno 11] Could not exclusively lock port"),
])
def test_a_port_that_cannot_be_opened_at_start_raises_one_line_naming_it(rig, tmp_path, port, reason):
    path = {"missing": tmp_path / "nonexistent", "regular file": tmp_path / "file", "locked": rig.link}[port]
    holder = None
    if port == "regular file":
        path.touch()
    elif port == "locked":
        rig.emulator()
        holder = serial.Serial(str(path), 115200, exclusive=True)  # another process has the board
    try:
        backend = SerialBackend(build(SerialParams, {"port": str(path)}), DAC_PARAMS, 100)
        with pytest.raises(BackendStartError) as err:
            backend.start(lambda: None)
    finally:
        if holder is not None:
            holder.close()
    message = str(err.value)
    assert message.startswith(f"cannot open {path} at 115200 baud: {reason}") and "\n" not in message
    assert backend._thread is None and backend.health().message == f"closed {path}"


def test_a_port_lost_while_running_is_retried_until_it_is_back(rig):
    emu = rig.emulator()
    driver = rig.driver(backoff_max=0.2)
    driver.until(driver.running)
    emu.unplug(1.5)
    driver.until(lambda: driver.backend._attempts >= 3)  # the port is gone: retried, never raised
    level, message = driver.health[-1]
    assert level is Level.ERROR
    assert message.startswith(f"cannot open {rig.link} at 115200 baud: [Errno 2] could not open port")
    assert message.endswith(f"; retrying (attempt {driver.backend._attempts})")
    driver.until(lambda: driver.running(sessions=2))
    assert driver.backend.health().level is Level.OK


def test_the_board_is_fed_only_within_the_nodes_lease(rig):
    emu = rig.emulator()
    driver = rig.driver()
    driver.until(lambda: driver.running() and emu.state().counts == (191, 128), feed={"shoulder": 6.0})
    assert emu.state().watchdog_trips == 0
    stopped = time.monotonic()  # the node's check stops renewing the lease (a stalled executor)
    driver.until(lambda: emu.state().watchdog_trips == 1, timeout=2.0, lease=False)
    trip = emu.wait_for("watchdog")
    assert trip.data["counts"] == list(CENTRE) and 200.0 <= trip.data["silent_ms"] < 250.0
    fed = [(t, type(m).__name__) for t, _, m in emu.rx_log if stopped < t < trip.t]
    assert all(t - stopped < LEASE + 0.05 for t, _ in fed), fed  # within the lease (+ the pty's latency)
    # When the trip then comes is the board's 200 ms watchdog, timed on the board's clock in
    # test_mcu_emulator: here its event is stamped by the emulator's thread, late by any hold-up.
    driver.until(lambda: emu.state().counts == (191, 128), feed={"shoulder": 6.0})  # released again
    assert emu.state().watchdog_trips == 1


def test_another_protocol_major_is_refused_and_no_valve_command_is_sent(rig):
    emu = rig.emulator(BoardParams(major=2, minor=7))
    driver = rig.driver(backoff_initial=0.05, backoff_max=0.1)
    driver.until(lambda: sum(isinstance(m, Hello) for _, _, m in emu.rx_log) >= 3, feed={"shoulder": 7.0})
    assert (Level.ERROR, "the board speaks protocol 2.7, host 1.0: no session; retrying (attempt 1)") \
        in driver.health
    assert {type(m) for _, _, m in emu.rx_log} == {Hello}  # never a SET_VALVES or HEARTBEAT
    assert driver.samples == []


def test_a_wrong_baud_rate_is_reported_as_such(rig):
    rig.emulator()
    driver = rig.driver(baudrate=250000, handshake_timeout=1.5, backoff_initial=0.05, backoff_max=0.05)
    driver.until(lambda: driver.health[-1][1].startswith("no "), timeout=5.0)
    message = driver.health[-1][1]
    assert message.startswith(f"no valid frame from {rig.link} at 250000 baud in 1.5 s (")
    assert message.endswith("all rejected): is serial.baudrate the board's rate?; retrying (attempt "
                            f"{driver.backend._attempts})")
    assert driver.value("faults") == 0 and driver.value("centre_sent") == 0  # no session was lost


def test_close_sends_a_centre_last_and_stops_the_thread(rig):
    emu = rig.emulator()
    driver = Driver(rig.link)
    driver.until(lambda: emu.state().counts == (223, 128), feed={"shoulder": 6.5})
    driver.backend.centre()
    driver.backend.close()
    assert not driver.backend._thread.is_alive()
    deadline = time.monotonic() + 2.0
    while not emu.rx_log or emu.rx_log[-1][2] != SetValves(CENTRE):
        assert time.monotonic() < deadline, emu.rx_log[-1]
        time.sleep(0.005)
    assert emu.state().counts == CENTRE
    assert driver.backend.health().message == f"closed {rig.link}"


def test_once_closed_the_backend_never_notifies_the_node(rig):
    """The node destroys its guard condition after close(); a late report of an I/O thread still
    inside a read (join timed out) must not trigger it (SIGSEGV in rcl, seen once as exit -11)."""
    rig.emulator()
    calls = []
    backend = SerialBackend(build(SerialParams, {"port": str(rig.link)}), DAC_PARAMS, 100)
    backend.start(lambda: calls.append(time.monotonic()))
    deadline = time.monotonic() + 5.0
    while backend._state is not LinkState.RUNNING:
        assert time.monotonic() < deadline
        time.sleep(0.005)
    assert calls  # the session's start and its samples notified
    backend.close()
    closed = len(calls)
    backend._report("a read that returned after the join timed out")  # the I/O thread's path to notify
    backend._fault("the port went while closing")
    assert len(calls) == closed


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="needs a C compiler")
def test_the_reference_firmware_core_on_a_pty_speaks_with_the_backend(tmp_path):
    build = tmp_path / "firmware"
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "host", "test", f"BUILD={build}"], check=True,
                   capture_output=True)
    board = subprocess.Popen([build / "board_host"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    valves: list[str] = []  # the board's stderr: "valves S E" on every change

    def read() -> None:
        for line in board.stderr:
            valves.append(line.strip())
    threading.Thread(target=read, daemon=True).start()
    try:
        port = Path(board.stdout.readline().strip())
        driver = Driver(port, sample_rate=200, watchdog_timeout=0.1, heartbeat_period=0.025)
        driver.until(lambda: len(driver.samples) >= 20)
        health = driver.backend.health()
        assert health.message == f"board 0x484f5354 (protocol 1.0) on {port} at 115200 baud, 200 Hz"
        stamps = [s.time_us for s in driver.samples[-10:]]
        assert {b - a for a, b in zip(stamps, stamps[1:], strict=False)} == {5000}  # CONFIGUREd to 200 Hz
        driver.until(lambda: driver.samples[-1].pot_counts == (4 * DAC.code(6.0), 512),
                     feed={"shoulder": 6.0})  # the host firmware reads back 4 x each valve count
        values = driver.backend.health().values
        assert (values["crc_errors"], values["nacks"], values["faults"]) == (0, 0, 0)
        assert valves[-1] == f"valves {DAC.code(6.0)} 128"
        driver.backend.close()
        driver.until(lambda: valves[-1] == "valves 128 128", timeout=2.0)  # the shutdown centre arrived
    finally:
        board.terminate()
        board.wait(timeout=5.0)
