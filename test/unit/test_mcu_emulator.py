"""The MCU emulator without ROS: the board's logic on a fake clock, then the emulator over a real pty.

Board tests drive :class:`Board` with explicit times, so every number (timestamps, watchdog instant,
counters) is exact. Pty tests talk to a running :class:`Emulator` through pyserial, as the host does;
they wait for events or frames with bounded waits.
"""

from __future__ import annotations

import dataclasses
import json
import math
import queue
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.plant.rig import Rig, load_plant_params
from spanmorph_ros.core.protocol import (
    Ack,
    Configure,
    Direction,
    ForeignVersion,
    Frame,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloAck,
    Nack,
    NackCode,
    Sample,
    SetValves,
    Status,
    StatusFlag,
    cobs_encode,
    crc16_ccitt,
    encode,
)
from spanmorph_ros.mcu.emulator import Board, BoardParams, Emulator, FaultParams, Line

CONFIG = Path(__file__).resolve().parents[2] / "config" / "rig_6bar_20_10.yaml"
PLANT = load_plant_params(CONFIG)
DAC = Dac(PLANT.dac)  # the rig-wide dac section: 8 bits over 3-7 V, for both valves
CENTRE = (128, 128)  # DAC.code(5.0)
REPO = Path(__file__).resolve().parents[2]


class Host:
    """The host end of a :class:`Board` on a fake clock: frames in, decoded messages out."""

    def __init__(self, params: BoardParams | None = None, faults: FaultParams | None = None) -> None:
        self.events: list[tuple[str, dict]] = []
        line = Line(faults or FaultParams(), random.Random(0))
        self.board = Board(Rig(PLANT, seed=1), params or BoardParams(tx_buffer=1 << 16), line,
                           lambda kind, data: self.events.append((kind, data)))
        self.decoder = FrameDecoder(Direction.TO_HOST)
        self.seq = 0

    def send(self, msg, now: float) -> int:
        seq = self.seq
        self.board.receive(encode(msg, seq), now)
        self.seq = (seq + 1) & 0xFF
        return seq

    def run(self, until: float) -> None:
        """Service the board at each of its deadlines up to ``until`` [s]."""
        while (t := self.board.next_deadline()) <= until:
            self.board.service(t)

    def take(self) -> list:
        return [f.msg for f in self.decoder.feed(self.board.drain()) if isinstance(f, Frame)]

    def connect(self, now: float = 0.0) -> HelloAck:
        self.board.boot(now)
        self.send(Hello(0xC0FFEE), now)
        return next(m for m in self.take() if isinstance(m, HelloAck))


def of(kind: type, messages: list) -> list:
    return [m for m in messages if isinstance(m, kind)]


# --- the board's logic, on a fake clock ------------------------------------------------------------

def test_boot_handshake_and_samples_at_the_rate_with_board_timestamps():
    host = Host()
    host.board.boot(0.0)
    first = host.decoder.feed(host.board.drain())
    assert [f.msg for f in first] == [Status(StatusFlag.VALVES_CENTRED, 0, 0, 0, 0)]  # a 0x00, then STATUS
    host.run(0.1)
    assert of(Sample, host.take()) == []  # no session, no stream (the plant runs all the same)
    host.send(Hello(0x12345678), 0.1)
    ack, status = host.take()
    assert ack == HelloAck(0x12345678, 0x454D5531, 2, 4, 10, CENTRE)
    assert status.flags == StatusFlag.VALVES_CENTRED | StatusFlag.CONNECTED
    host.run(0.2 + 1e-9)
    samples = of(Sample, host.take())
    assert [s.sample_seq for s in samples] == list(range(10))
    assert [s.timestamp_us for s in samples] == [110_000 + 10_000 * k for k in range(10)]
    assert all(len(s.pots) == 2 and len(s.pressures) == 4 for s in samples)
    assert host.board.rig.t == pytest.approx(0.2, abs=1e-9)
    assert ("hello", {"host_id": 0x12345678, "major": 1, "minor": 0, "accepted": True}) in host.events


def test_the_board_dac_and_centre_are_the_rig_wide_dac_section():
    dac = DacParams(u_lo=2.0, u_hi=8.0, valve_centre=5.5)
    events: list = []
    board = Board(Rig(dataclasses.replace(PLANT, dac=dac), seed=1), BoardParams(tx_buffer=1 << 16),
                  Line(FaultParams(), random.Random(0)), lambda kind, data: events.append((kind, data)))
    centre = Dac(dac).code(5.5)
    assert centre == 149 and board.centre_counts == (centre, centre) == board.counts
    board.boot(0.0)
    while (t := board.next_deadline()) <= 0.05:
        board.service(t)
    assert board.rig.t > 0.0
    assert [j.applied_v for j in board.rig.state.joints] == [Dac(dac).volts(centre)] * 2


def test_set_valves_moves_the_plant_through_the_plant_dac():
    moved, held = Host(), Host()
    for h in (moved, held):
        h.connect()
    moved.send(SetValves((200, 60)), 0.0)
    for k in range(1, 6):  # 0.5 s, the watchdog fed every 0.1 s
        for h in (moved, held):
            h.run(k / 10)
            h.send(Heartbeat(), k / 10)
    assert moved.board.counts == (200, 60)
    state = moved.board.rig.state
    assert [j.applied_v for j in state.joints] == [DAC.volts(200), DAC.volts(60)]
    assert DAC.volts(200) == pytest.approx(3.0 + 200 * 4.0 / 255)
    before, after = held.board.rig.true_angles(), moved.board.rig.true_angles()
    assert after["shoulder"] > before["shoulder"] + 0.05  # above centre feeds muscle A: up
    assert after["elbow"] < before["elbow"] - 0.05
    assert ("released", {"counts": [200, 60]}) in moved.events


def test_watchdog_centres_at_exactly_its_timeout_and_only_set_valves_releases():
    host = Host()
    host.connect()
    host.run(1.0)  # the HELLO armed the watchdog: it tripped at 0.2 s (already centred)
    assert host.board.watchdog_trips == 1
    host.send(SetValves((180, 90)), 1.0)
    host.run(1.199)
    assert host.board.counts == (180, 90)
    host.take()
    host.board.service(1.2)
    assert host.board.counts == CENTRE
    status = of(Status, host.take())[-1]
    assert status.flags == StatusFlag.WATCHDOG_TRIPPED | StatusFlag.VALVES_CENTRED | StatusFlag.CONNECTED
    assert status.watchdog_trips == 2
    assert ("watchdog", {"silent_ms": 200.0, "timeout_ms": 200, "counts": [128, 128]}) in host.events
    host.send(Heartbeat(), 1.3)  # feeds the watchdog, does not release the valves
    host.run(1.45)
    assert host.board.counts == CENTRE and host.board.watchdog_trips == 2
    host.send(SetValves((150, 100)), 1.45)
    assert host.board.counts == (150, 100)
    assert of(Status, host.take())[-1].flags == StatusFlag.CONNECTED
    host.run(1.6499)
    assert host.board.counts == (150, 100)  # fed at 1.45: trips at 1.65
    host.board.service(1.65)
    assert host.board.counts == CENTRE and host.board.watchdog_trips == 3


def test_a_late_service_runs_the_watchdog_at_its_own_time_between_the_samples():
    """The emulator's thread can be held up (the scheduler of a loaded machine): a service() that comes
    30 ms after the watchdog's timeout still trips it at the timeout on the board's clock, as the
    firmware's timer would. The samples due before the trip step the plant with the held counts,
    those due from the trip on with the centre, and the event reports the 200 ms the board timed."""
    host = Host()
    host.connect()
    host.send(SetValves((200, 60)), 0.0)  # fed at 0: the watchdog is due at 0.2 s
    host.run(0.15 + 1e-9)  # the samples up to 0.15 s
    steps: list[tuple[int, ...]] = []
    real_step = host.board.rig.step_codes

    def step_codes(*codes: int, dt: float):
        steps.append(codes)
        return real_step(*codes, dt=dt)

    host.board.rig.step_codes = step_codes
    host.board.service(0.23 + 1e-9)  # late: the samples of 0.16..0.23 s and the trip at 0.2 s
    assert steps == [(200, 60)] * 4 + [CENTRE] * 4  # 0.16..0.19 s held, 0.20..0.23 s centred
    assert host.board.watchdog_trips == 1 and host.board.counts == CENTRE
    assert ("watchdog", {"silent_ms": 200.0, "timeout_ms": 200, "counts": [128, 128]}) in host.events


def test_configure_sets_rate_and_watchdog_and_refuses_what_the_link_cannot_carry():
    host = Host()
    host.connect()
    seq = host.send(Configure(200, 125), 0.0)
    assert of(Ack, host.take()) == [Ack(0x04, seq)]
    host.run(0.1 + 1e-9)
    stamps = [s.timestamp_us for s in of(Sample, host.take())]
    assert {b - a for a, b in zip(stamps, stamps[1:], strict=False)} == {5000}  # 200 Hz from the 2nd period
    host.send(SetValves((140, 140)), 0.25)
    host.board.service(0.3749)
    assert host.board.counts == (140, 140)
    host.board.service(0.375)
    assert host.board.counts == CENTRE  # the 125 ms watchdog
    for bad in (Configure(1000, 200), Configure(100, 0), Configure(0, 200), Configure(100, 6000)):
        seq = host.send(bad, 0.4)
        assert of(Nack, host.take()) == [Nack(0x04, seq, NackCode.OUT_OF_RANGE)]
    assert (host.board.rate_hz, host.board.watchdog_ms) == (200, 125)
    fast = Host(BoardParams(baudrate=1_000_000, tx_buffer=1 << 16))
    fast.connect()
    fast.send(Configure(1000, 200), 0.0)
    assert of(Ack, fast.take()) and fast.board.rate_hz == 1000


def test_bad_frames_are_counted_nacked_or_dropped_as_the_spec_says():
    host = Host()
    host.board.boot(0.0)
    host.take()
    seq = host.send(SetValves((1, 2)), 0.0)
    assert of(Nack, host.take()) == [Nack(0x02, seq, NackCode.NOT_CONNECTED)]
    host.connect()
    seq = host.send(SetValves((1, 2, 3)), 0.0)
    assert of(Nack, host.take()) == [Nack(0x02, seq, NackCode.BAD_LENGTH)]

    def raw(body: bytes) -> bytes:
        return cobs_encode(body + crc16_ccitt(body).to_bytes(2, "little")) + b"\x00"

    host.board.receive(raw(bytes((0x05, 7))), 0.0)  # an unknown host type, CRC valid
    assert of(Nack, host.take()) == [Nack(0x05, 7, NackCode.UNKNOWN_TYPE)]
    host.send(SetValves((170, 170)), 0.0)
    host.board.receive(encode(Status(StatusFlag(0), 0, 0, 0, 0), 3), 0.15)  # an echo: does not feed it
    bad = bytearray(encode(Heartbeat(), 4))
    bad[2] ^= 0x10
    host.board.receive(bytes(bad), 0.15)  # a CRC error: does not feed it either
    host.board.service(0.2)
    assert host.board.counts == CENTRE
    assert (host.board.rx_crc_errors, host.board.rx_frame_errors) == (1, 3)  # bad length, unknown, echo
    assert of(Nack, host.take()) == []


def test_another_major_gets_its_own_version_back_and_no_session():
    host = Host(BoardParams(major=2, minor=3, tx_buffer=1 << 16))
    host.board.boot(0.0)
    host.take()
    host.send(Hello(42), 0.0)
    frames = host.decoder.feed(host.board.drain())
    assert [f.msg for f in frames] == [ForeignVersion(0x81, 2, 3)]  # what the 1.0 host can read of it
    assert not host.board.connected and not host.board.flags & StatusFlag.CONNECTED
    seq = host.send(SetValves((200, 200)), 0.0)
    host.run(0.5)
    out = host.take()
    assert of(Nack, out) == [Nack(0x02, seq, NackCode.NOT_CONNECTED)] and of(Sample, out) == []
    assert host.board.counts == CENTRE


def test_a_full_transmit_buffer_drops_whole_samples_and_reports_the_overrun():
    host = Host(BoardParams(tx_buffer=70))
    host.connect()
    host.run(0.3)  # nobody drains the UART
    assert host.board.tx_bytes <= 70
    assert host.board.samples_dropped >= 20 and host.board.flags & StatusFlag.SAMPLE_OVERRUN
    frames = host.decoder.feed(host.board.drain())
    assert all(isinstance(f, Frame) for f in frames)  # never a partial frame
    statuses: list = []
    while len(statuses) < 2:  # the UART drains again: the next STATUS reports the overrun, then it clears
        host.board.service(host.board.next_deadline())
        statuses += of(Status, host.take())
    assert statuses[0].flags & StatusFlag.SAMPLE_OVERRUN and not statuses[1].flags & StatusFlag.SAMPLE_OVERRUN
    assert statuses[0].samples_dropped == host.board.samples_dropped >= 20


GARBAGE_HOST = Host()
"""One board for every example (booting it resets it; building the plant each time is slow)."""


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_never_raises_and_the_board_still_answers_after_a_delimiter(garbage):
    host = GARBAGE_HOST
    host.decoder = FrameDecoder(Direction.TO_HOST)
    host.board.boot(0.0)
    host.board.receive(garbage, 0.0)
    host.board.receive(b"\x00" + encode(Hello(7), 0), 0.0)
    assert HelloAck(7, 0x454D5531, 2, 4, 10, CENTRE) in host.take()
    assert host.board.connected


def test_line_faults_flip_bits_drop_truncate_and_garble():
    frame = encode(Sample(1, 2, (3, 4), (5, 6, 7, 8)), 9)
    line = Line(FaultParams(corrupt=1.0), random.Random(1))
    assert line.to_host(frame, 0.0) == frame  # bit flips happen on the wire
    flipped = line.wire(frame)
    assert [bin(a ^ b).count("1") for a, b in zip(frame, flipped, strict=True)] == [1] * len(frame)
    assert Line(FaultParams(drop=1.0), random.Random(1)).to_host(frame, 0.0) == b""
    cut = Line(FaultParams(truncate=1.0), random.Random(1)).to_host(frame, 0.0)
    assert cut.endswith(b"\x00") and len(cut) < len(frame) and frame.startswith(cut[:-1])
    garbage = Line(FaultParams(garbage_rate=1024.0), random.Random(1))
    sizes = [len(garbage.to_host(frame, k / 256)) - len(frame) for k in range(21)]  # 4 bytes due per frame
    assert sizes == [16 if k and k % 4 == 0 else 0 for k in range(21)]  # a burst of 16 every 4th frame
    line = Line(FaultParams(), random.Random(1))
    line.garble = True
    assert line.wire(frame) != frame and len(line.wire(frame)) == len(frame)


# --- the emulator over a real pty --------------------------------------------------------------------

class Port:
    """pyserial on the emulator's pty, with a decoder and bounded waits."""

    def __init__(self, path: str, baud: int = 115200) -> None:
        self.serial = serial.Serial(path, baud, timeout=0.01)
        self.serial.reset_input_buffer()
        self.decoder = FrameDecoder(Direction.TO_HOST)
        self.seq = 0
        self.heard: list = []

    def send(self, msg) -> None:
        self.serial.write(encode(msg, self.seq))
        self.seq = (self.seq + 1) & 0xFF

    def until(self, done, timeout: float = 10.0) -> list:
        deadline = time.monotonic() + timeout
        while not done(self.heard):
            assert time.monotonic() < deadline, "not heard in time"
            self.heard += [f.msg for f in self.decoder.feed(self.serial.read(self.serial.in_waiting or 1))
                           if isinstance(f, Frame)]
        return self.heard

    def next(self) -> None:
        """Wait for one more frame (a SAMPLE comes every period)."""
        count = len(self.heard)
        self.until(lambda h: len(h) > count)

    def close(self) -> None:
        self.serial.close()


@pytest.fixture()
def emulator(tmp_path):
    emu = Emulator(Rig(PLANT, seed=2), link=tmp_path / "rig")
    emu.start()
    yield emu
    emu.stop()


def test_over_a_pty_handshake_then_samples_at_the_rate(emulator):
    port = Port(emulator.path)
    port.send(Hello(99))
    heard = port.until(lambda h: len(of(Sample, h)) >= 30)
    assert of(HelloAck, heard)[0].host_id == 99
    samples = of(Sample, heard)
    assert [s.sample_seq for s in samples] == list(range(len(samples)))
    stamps = [s.timestamp_us for s in samples]
    assert {b - a for a, b in zip(stamps, stamps[1:], strict=False)} == {10_000}
    port.close()


def test_over_a_pty_set_valves_moves_the_plant_and_silence_trips_the_watchdog(emulator):
    port = Port(str(emulator.link))
    port.send(Hello(1))
    port.until(lambda h: bool(of(HelloAck, h)))
    start = emulator.state().angles["shoulder"]
    sent, deadline = 0, time.monotonic() + 30.0
    while sent < 30 or emulator.state().angles["shoulder"] <= start + 0.02:  # 0.3 s of commands, then silence
        assert time.monotonic() < deadline, "the plant did not move"
        port.send(SetValves((230, 128)))
        sent += 1
        port.next()
    since = len(emulator.events)
    trip = emulator.wait_for("watchdog", since=since, timeout=10.0)
    assert trip.data["silent_ms"] == 200.0  # at the timeout on the board's clock, however late the thread ran
    assert trip.data["counts"] == list(CENTRE) and emulator.state().counts == CENTRE
    status = port.until(lambda h: any(isinstance(m, Status) and m.flags & StatusFlag.WATCHDOG_TRIPPED
                                      for m in h))
    assert of(Status, status)[-1].flags & StatusFlag.VALVES_CENTRED
    port.close()


def test_over_a_pty_faults_never_stop_the_emulator(emulator):
    port = Port(emulator.path)
    port.send(Hello(5))
    port.until(lambda h: bool(of(HelloAck, h)))
    emulator.set_faults(FaultParams(corrupt=0.05, garbage_rate=300.0, drop=0.1, truncate=0.1))
    noise = random.Random(3)

    def served() -> bool:  # both directions rejected and delivered frames
        stats, state = port.decoder.stats, emulator.state()
        return (stats.crc_errors + stats.cobs_errors + stats.too_long > 10 and stats.frames_good > 10
                and state.rx_crc_errors + state.rx_frame_errors > 10)
    deadline = time.monotonic() + 30.0  # a wait: about 1 s on a quiet machine
    while not served():
        assert time.monotonic() < deadline, (port.decoder.stats, emulator.state())
        port.serial.write(noise.randbytes(20))  # garbage from the host too
        port.send(SetValves((129, 127)))
        port.next()
    emulator.set_faults(FaultParams())
    port.serial.write(b"\x00")
    port.send(Hello(6))
    port.until(lambda h: any(isinstance(m, HelloAck) and m.host_id == 6 for m in h))
    port.close()


def test_over_a_pty_host_frames_that_came_while_the_emulator_was_held_up_feed_its_watchdog(tmp_path,
                                                                                            monkeypatch):
    """The emulator's thread held up for 300 ms just after its select returned on a timer (the
    scheduler of a loaded machine), while the host fed the board every 20 ms: the HEARTBEATs that
    wait in the pty are read before the watchdog is judged, as a UART would have received them, so
    the board does not trip on a host that was never silent."""
    import spanmorph_ros.mcu.emulator as module

    emu = Emulator(Rig(PLANT, seed=2), link=tmp_path / "rig")
    held = threading.Event()
    armed = threading.Event()
    real = module.select

    class HeldUp:
        @staticmethod
        def select(r, w, x, timeout):
            out = real.select(r, w, x, timeout)
            if armed.is_set() and not held.is_set() and emu._master not in out[0]:
                held.set()  # woken by a timer with nothing from the host yet, then held up
                time.sleep(0.3)
            return out

    monkeypatch.setattr(module, "select", HeldUp)
    emu.start()
    try:
        port = Port(emu.path)
        since = len(emu.events)
        port.send(Hello(7))  # feeds the watchdog, as every valid host frame
        sends = [time.monotonic()]
        port.until(lambda h: bool(of(HelloAck, h)))
        armed.set()
        deadline = time.monotonic() + 30.0
        fed_until = None
        while fed_until is None or time.monotonic() < fed_until:
            assert time.monotonic() < deadline, "the emulator's select was never held up"
            port.send(Heartbeat())
            sends.append(time.monotonic())
            time.sleep(0.02)
            if held.is_set() and fed_until is None:
                fed_until = time.monotonic() + 0.6  # past the held-up select and a watchdog timeout
        port.close()
    finally:
        emu.stop()
    # A trip is right only after a host silence of the timeout (this test thread, too, can be held up
    # on a loaded machine): a gap of 200 ms between two HEARTBEATs that began before the trip.
    gaps = list(zip(sends, sends[1:] + [math.inf], strict=True))
    trips = [e for e in emu.events[since:] if e.kind == "watchdog"]
    assert all(any(a <= trip.t and b - a >= 0.2 for a, b in gaps) for trip in trips), (trips, sends)


def test_unplug_removes_the_pty_and_the_board_boots_on_a_new_one(emulator):
    port = Port(str(emulator.link))
    port.send(Hello(1))
    port.until(lambda h: len(of(Sample, h)) >= 5)
    since = len(emulator.events)
    emulator.unplug(0.3)
    emulator.wait_for("unplug", since=since)
    assert not emulator.link.exists()
    with pytest.raises(serial.SerialException):
        for _ in range(100):
            port.serial.write(b"\x00")
            port.serial.read(1)
    new = emulator.wait_for("port", since=since, timeout=2.0).data["path"]
    assert emulator.link.resolve() == Path(new)
    state = emulator.state()
    assert state.powered and not state.connected and state.sample_seq == 0 and state.counts == CENTRE
    again = Port(str(emulator.link))
    again.send(Hello(2))
    assert of(Sample, again.until(lambda h: bool(of(Sample, h))))[0].sample_seq == 0
    again.close()


def test_a_host_at_another_baud_rate_gets_garbage(emulator):
    wrong = Port(emulator.path, 250000)
    assert emulator.wait_for("baud").data == {"host": 250000, "board": 115200}
    rejected = lambda: emulator.state().rx_crc_errors + emulator.state().rx_frame_errors
    # the board's garbage ends a frame where it holds a 0x00 (1 byte in 256): 20 kB make 78 on average
    sent, deadline = 0, time.monotonic() + 30.0
    while rejected() < 5:
        assert time.monotonic() < deadline, f"{rejected()} frames rejected after {sent} bytes"
        if sent < 20_000:
            wrong.send(Hello(3))
            sent += len(encode(Hello(3), 0))
        wrong.serial.read(64)  # paces the HELLOs by the read timeout
    assert not emulator.state().connected
    assert not any(isinstance(msg, Hello) for _, _, msg in emulator.rx_log)  # it never understood one
    wrong.close()
    right = Port(emulator.path, 115200)
    emulator.wait_for("baud", lambda e: e.data["host"] == 115200)
    right.serial.write(b"\x00")  # ends the garbage the board still holds (spec §2)
    right.send(Hello(4))
    right.until(lambda h: bool(of(HelloAck, h)))
    right.close()


def test_the_cli_prints_the_pty_then_events_and_takes_faults_on_stdin(tmp_path):
    link = tmp_path / "board"
    proc = subprocess.Popen([sys.executable, "-m", "spanmorph_ros.cli", "mcu-emulator", "--link", str(link),
                             "--events", "--protocol", "2.1", "--fault", "stall=100@0.2"],
                            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    try:
        path = lines.get(timeout=10.0).strip()
        assert path.startswith("/dev/pts/") and link.resolve() == Path(path)
        port = Port(path)
        port.send(Hello(8))
        events: list[dict] = []

        def until(kinds: set[str]) -> None:
            while not kinds <= {e["event"] for e in events}:
                events.append(json.loads(lines.get(timeout=5.0)))
        until({"hello"})
        proc.stdin.write("drop=0.5\nunplug=50\n")
        proc.stdin.flush()
        until({"stall_end", "port"})
        kinds = [e["event"] for e in events]
        assert {"boot", "hello", "stall", "faults", "unplug"} <= set(kinds)
        assert kinds.index("unplug") < kinds.index("port")
        assert next(e for e in events if e["event"] == "hello")["accepted"] is False  # 1.0 host, 2.1 board
        assert next(e for e in events if e["event"] == "faults")["drop"] == 0.5
        port.close()
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        assert proc.wait(timeout=5.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not link.exists()
    bad = subprocess.run([sys.executable, "-m", "spanmorph_ros.cli", "mcu-emulator", "--fault", "melt=1"],
                         cwd=REPO, capture_output=True, text=True)
    assert bad.returncode == 2 and "expected NAME=VALUE" in bad.stderr
