"""The rig's microcontroller, emulated: the serial protocol on a pty, the simulated plant behind it.

:class:`Board` is the firmware's logic (``docs/serial_protocol.md``) without I/O or a clock of its
own: received bytes and the time go in, whole wire frames come out. Once per sample period it steps
the :class:`~spanmorph_ros.core.plant.rig.Rig` by the period, with the DAC counts of the last
accepted SET_VALVES held (applied as they are, :meth:`~spanmorph_ros.core.plant.rig.Rig.step_codes`,
with the rig's DAC: the rig-wide ``dac`` section; its ``valve_centre``'s code is the board's centre
count, sent in HELLO_ACK), and streams the ADC counts as SAMPLEs (board-clock microseconds,
``sample_seq``) while a session is open. It answers HELLO, CONFIGURE and bad frames as §4-§7 say,
runs the watchdog of §6 and sends STATUS on every flag change and at least once per second. The
plant runs whether or not a host is connected (it is the physics), with centred valves while the
board is unpowered.

:class:`Emulator` puts a Board on a pty (:func:`os.openpty`, slave in raw mode; optionally a stable
symlink to it) and runs it in one thread on the monotonic clock, in real time. Faults:
:class:`FaultParams` (bit flips both ways, garbage bytes, dropped and truncated board frames),
:meth:`Emulator.stall` (no serial I/O for a while; the board and the plant run on),
:meth:`Emulator.unplug` (the pty disappears, the board loses power, then it comes back on a new pty
and boots). A host that opens the pty at another baud rate than the board's receives garbage and
sends garbage, as with a real UART. Everything notable is reported as an :class:`Event`.

Plain Python (no rclpy); ``spanmorph mcu-emulator`` is the command line.
"""

from __future__ import annotations

import array
import errno
import fcntl
import os
import random
import select
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spanmorph_ros.core.config import ConfigError, build, param
from spanmorph_ros.core.plant.rig import BoardSample, PlantError, Rig
from spanmorph_ros.core.protocol import (
    DELIMITER,
    MAX_JOINTS,
    U16,
    U32,
    Ack,
    BadLengthError,
    Configure,
    CrcError,
    Direction,
    ForeignVersion,
    FrameDecoder,
    FrameError,
    Hello,
    HelloAck,
    LinkParams,
    Message,
    MsgType,
    Nack,
    NackCode,
    Sample,
    SetValves,
    Status,
    StatusFlag,
    UnknownTypeError,
    direction_of,
    encode,
    type_name,
)

__all__ = ["DEFAULTS", "GARBAGE_BURST", "LATE_LIMIT", "RX_LOG", "RX_REPORT", "STATUS_PERIOD", "Board",
           "BoardParams", "BoardState", "Emulator", "Event", "FaultParams", "Line", "tty_baud"]

DEFAULTS = LinkParams()
"""The configuration a board boots with and restores on HELLO (100 Hz, 200 ms; spec §4)."""
STATUS_PERIOD = 1.0
"""Longest time between two STATUS frames [s] (spec §5)."""
LATE_LIMIT = 0.1
"""A sample this far behind its schedule [s] is skipped (SAMPLE_OVERRUN) rather than caught up."""
RX_REPORT = 256
"""Most valid host frames reported one by one (``rx`` events) after a stall ends or the board boots;
the report ends with the first HELLO."""
RX_LOG = 4096
"""Valid host frames kept in :attr:`Emulator.rx_log`."""
GARBAGE_BURST = 16
"""Injected garbage comes in bursts of this many bytes (each costs the frame it runs into) [bytes]."""


@dataclass(frozen=True)
class BoardParams:
    """The emulated board: UART, firmware identity and transmit buffer."""

    baudrate: int = param(115200, "UART rate of the board (8N1); a host at another rate exchanges garbage "
                          "with it", unit="baud", lo=9600, hi=2_000_000)
    major: int = param(1, "protocol major version the firmware speaks (HELLO_ACK)", lo=0, hi=255)
    minor: int = param(0, "protocol minor version the firmware speaks (HELLO_ACK)", lo=0, hi=255)
    firmware_id: int = param(0x454D5531, "firmware build id reported in HELLO_ACK (default 'EMU1')",
                             lo=0, hi=U32)
    tx_buffer: int = param(256, "transmit buffer; a SAMPLE that does not fit is dropped (SAMPLE_OVERRUN)",
                           unit="bytes", lo=70, hi=1 << 20)
    seed: int = param(0, "seed of the plant's sensor noise and of the fault injection", lo=0, hi=2**31 - 1)


@dataclass(frozen=True)
class FaultParams:
    """Line faults injected by the emulator (all off by default)."""

    corrupt: float = param(0.0, "fraction of the bytes, in each direction, that get one bit flipped",
                           lo=0.0, hi=1.0)
    garbage_rate: float = param(0.0, "random bytes injected into the board -> host stream, in bursts of "
                                "16 before a frame", unit="bytes/s", lo=0.0, hi=1e5)
    drop: float = param(0.0, "fraction of board -> host frames lost whole", lo=0.0, hi=1.0)
    truncate: float = param(0.0, "fraction of board -> host frames cut short (their delimiter kept)",
                            lo=0.0, hi=1.0)


@dataclass(frozen=True)
class Event:
    """Something the emulated board did or suffered.

    Kinds and their ``data``: ``port`` (path), ``boot``, ``hello`` (host_id, major, minor, accepted),
    ``configure`` (sample_rate_hz, watchdog_ms, accepted), ``released`` (counts: a SET_VALVES took the
    valves out of centre), ``watchdog`` (silent_ms: the silence the board timed, timeout_ms, counts),
    ``nack`` (type, seq, code), ``rx`` (index, type, seq, counts, centre: each valid host frame after
    a boot or a stall, up to the first HELLO, at most :data:`RX_REPORT`), ``stall`` / ``stall_end``
    (ms, asked / actual),
    ``unplug`` (ms), ``baud`` (host, board), ``faults`` (the new :class:`FaultParams` fields),
    ``plant_fault`` (message).
    """

    t: float
    """Monotonic clock [s] (:func:`time.monotonic`)."""
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class BoardState:
    """A snapshot of the board and the plant behind it (for tests and tools)."""

    powered: bool
    connected: bool
    counts: tuple[int, ...]
    """DAC counts driven now, valve order."""
    centre_counts: tuple[int, ...]
    flags: StatusFlag
    sample_rate_hz: int
    watchdog_ms: int
    sample_seq: int
    """Samples sent in this session (the next SAMPLE's ``sample_seq``)."""
    rx_crc_errors: int
    rx_frame_errors: int
    watchdog_trips: int
    samples_dropped: int
    plant_time: float
    """Simulated time of the plant [s]."""
    angles: dict[str, float]
    """True joint angles [rad]."""


class Line:
    """The wire between board and host: bit flips, garbage, lost and truncated frames, baud mismatch.

    Args:
        faults: what to inject (replace :attr:`faults` to change it).
        rng: the random source (seeded by the caller for reproducible runs).
    """

    def __init__(self, faults: FaultParams, rng: random.Random) -> None:
        self.faults = faults
        self.garble = False
        """True while the host's baud rate differs from the board's: every byte arrives as garbage."""
        self._rng = rng
        self._garbage_due = 0.0  # fractional garbage bytes owed
        self._garbage_at: float | None = None

    def to_host(self, frame: bytes, now: float) -> bytes:
        """What the board puts on the wire for one frame sent at ``now`` [s]: garbage before it, and
        the frame dropped or truncated (the byte faults follow in transit, :meth:`wire`)."""
        f, rng = self.faults, self._rng
        out = self._garbage(now)
        if f.drop and rng.random() < f.drop:
            pass
        elif f.truncate and len(frame) > 2 and rng.random() < f.truncate:
            out += frame[:rng.randrange(1, len(frame) - 1)] + DELIMITER
        else:
            out += frame
        return out

    def wire(self, data: bytes) -> bytes:
        """Bytes in transit, either way: bit flips, or garbage while the baud rates differ."""
        if self.garble:
            return self._rng.randbytes(len(data))
        p = self.faults.corrupt
        if not p or not data:
            return data
        out = bytearray(data)
        rng = self._rng
        for i in range(len(out)):
            if rng.random() < p:
                out[i] ^= 1 << rng.randrange(8)
        return bytes(out)

    def _garbage(self, now: float) -> bytes:
        rate = self.faults.garbage_rate
        last, self._garbage_at = self._garbage_at, now
        if not rate or last is None:
            return b""
        self._garbage_due += rate * (now - last)
        if self._garbage_due < GARBAGE_BURST:
            return b""
        self._garbage_due -= GARBAGE_BURST
        return self._rng.randbytes(GARBAGE_BURST)


class Board:
    """The firmware's logic, I/O-free: see the module docstring and ``docs/serial_protocol.md``.

    Args:
        rig: the plant behind the board; its joints are the valves, in order.
        params: the board's settings.
        line: the wire its frames go out on (fault injection).
        emit: called with ``(kind, data)`` for every :class:`Event`.
        on_frame: called with ``(now, seq, message)`` for every valid host frame.

    Raises:
        ConfigError: the plant's pot and pressure ADCs differ in resolution (HELLO_ACK has one).
    """

    def __init__(self, rig: Rig, params: BoardParams, line: Line,
                 emit: Callable[[str, dict[str, Any]], None],
                 on_frame: Callable[[float, int, Message | ForeignVersion], None] | None = None) -> None:
        self.rig = rig
        self.params = params
        self._line = line
        self._emit = emit
        self._on_frame = on_frame
        sensors = rig.params.sensors
        if sensors.pot.adc_bits != sensors.pressure.adc_bits:
            raise ConfigError("plant.sensors", f"HELLO_ACK carries one adc_bits, but the pots have "
                              f"{sensors.pot.adc_bits} and the pressure transducers "
                              f"{sensors.pressure.adc_bits}")
        if len(rig.joint_names) > MAX_JOINTS:
            raise ConfigError("joints", f"at most {MAX_JOINTS} valves, got {len(rig.joint_names)}")
        self.adc_bits = sensors.pot.adc_bits
        self.centre_counts = (rig.dac.centre[1],) * len(rig.joint_names)
        self.tx: deque[list[Any]] = deque()
        """Frames waiting for the UART: ``[bytes not yet written, sample_seq or None, in transit]``."""
        self.tx_bytes = 0
        self.powered = False
        self.counts = self.centre_counts
        self._period = 1.0 / DEFAULTS.sample_rate_hz
        self._schedule: tuple[float, int] | None = None  # (anchor, k): next sample at anchor + k period
        self._last_raw: BoardSample | None = None
        self._plant_fault: str | None = None
        self._reset(0.0)

    def _reset(self, now: float) -> None:
        """Power-on state: valves centred, no session, default configuration, counters from zero."""
        self._t0 = now
        self.counts = self.centre_counts
        self.flags = StatusFlag.VALVES_CENTRED | (StatusFlag.ADC_FAULT if self._plant_fault else 0)
        self.connected = False
        self.rate_hz = DEFAULTS.sample_rate_hz
        self.watchdog_ms = round(DEFAULTS.watchdog_timeout * 1000)
        self.sample_seq = 0
        self.rx_crc_errors = self.rx_frame_errors = self.watchdog_trips = self.samples_dropped = 0
        self._seq = 0
        self._decoder = FrameDecoder(Direction.TO_BOARD)
        self._fed_at: float | None = None  # last valid host frame while the watchdog is armed
        self._next_status = now + STATUS_PERIOD
        self.tx.clear()
        self.tx_bytes = 0

    # --- power ----------------------------------------------------------------------------------

    def boot(self, now: float) -> None:
        """Power on (or reset) at ``now`` [s]: centred valves first, then a 0x00 and a STATUS (§5, §6.5)."""
        self._reset(now)
        self.powered = True
        if self._schedule is None:  # the sample timer starts at the first boot and runs from then on
            self._schedule = (now, 1)
        self._emit("boot", {})
        self.tx.append([DELIMITER, None, False])
        self.tx_bytes += 1
        self._send_status(now)

    def power_off(self) -> None:
        """Lose power: nothing is sent or received; the valves centre (hardware bias, spec §1)."""
        self.powered = False
        self.counts = self.centre_counts
        self.connected = False
        self._fed_at = None
        self.tx.clear()
        self.tx_bytes = 0

    # --- receiving ------------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """Handle host bytes that arrived at ``now`` [s] (ignored while unpowered)."""
        if not self.powered:
            return
        for item in self._decoder.feed(data):
            if isinstance(item, FrameError):
                self._reject(item, now)
                continue
            self._fed_at = now  # a valid host frame feeds the watchdog (§6.1)
            if self._on_frame is not None:
                self._on_frame(now, item.seq, item.msg)
            msg = item.msg
            if isinstance(msg, Hello):
                self._hello(now, msg.host_id, msg.major, msg.minor)
            elif isinstance(msg, ForeignVersion):
                self._hello(now, 0, msg.major, msg.minor)  # another major: its host_id is unreadable
            elif not self.connected:
                self._nack(now, msg.TYPE, item.seq, NackCode.NOT_CONNECTED)
            elif isinstance(msg, SetValves):
                self._set_valves(now, item.seq, msg.counts)
            elif isinstance(msg, Configure):
                self._configure(now, item.seq, msg)
            # HEARTBEAT: it fed the watchdog; nothing else to do

    def _reject(self, error: FrameError, now: float) -> None:
        if isinstance(error, CrcError):
            self.rx_crc_errors += 1
            return
        self.rx_frame_errors += 1
        if isinstance(error, (UnknownTypeError, BadLengthError)) and \
                direction_of(error.type_id) is Direction.TO_BOARD:
            self._fed_at = now  # CRC-valid host frames feed the watchdog even when NACKed (§6.1)
            code = NackCode.UNKNOWN_TYPE if isinstance(error, UnknownTypeError) else NackCode.BAD_LENGTH
            self._nack(now, error.type_id, error.seq, code)
        # COBS, too long, or a board -> host type (an echo): dropped silently (§7.4)

    def _hello(self, now: float, host_id: int, major: int, minor: int) -> None:
        accepted = major == self.params.major
        self.counts = self.centre_counts
        self.connected = accepted
        self.rate_hz = DEFAULTS.sample_rate_hz
        self.watchdog_ms = round(DEFAULTS.watchdog_timeout * 1000)
        self.sample_seq = 0
        self._send(now, HelloAck(host_id, self.params.firmware_id, len(self.counts), 2 * len(self.counts),
                                 self.adc_bits, self.centre_counts, self.params.major, self.params.minor))
        flags = self.flags | StatusFlag.VALVES_CENTRED
        self._set_flags(now, flags | StatusFlag.CONNECTED if accepted else flags & ~StatusFlag.CONNECTED)
        self._emit("hello", {"host_id": host_id, "major": major, "minor": minor, "accepted": accepted})

    def _set_valves(self, now: float, seq: int, counts: tuple[int, ...]) -> None:
        if len(counts) != len(self.centre_counts):
            self.rx_frame_errors += 1
            self._nack(now, MsgType.SET_VALVES, seq, NackCode.BAD_LENGTH)
            return
        released = bool(self.flags & StatusFlag.VALVES_CENTRED)
        self.counts = counts
        self._set_flags(now, self.flags & ~(StatusFlag.WATCHDOG_TRIPPED | StatusFlag.VALVES_CENTRED))
        if released:
            self._emit("released", {"counts": list(counts)})

    def _configure(self, now: float, seq: int, msg: Configure) -> None:
        try:
            build(LinkParams, {"baudrate": self.params.baudrate, "sample_rate_hz": msg.sample_rate_hz,
                               "watchdog_timeout": msg.watchdog_ms / 1000})
        except ConfigError:
            accepted = False
            self._nack(now, MsgType.CONFIGURE, seq, NackCode.OUT_OF_RANGE)
        else:
            accepted = True
            self.rate_hz, self.watchdog_ms = msg.sample_rate_hz, msg.watchdog_ms
            self._send(now, Ack(MsgType.CONFIGURE, seq))
        self._emit("configure", {"sample_rate_hz": msg.sample_rate_hz, "watchdog_ms": msg.watchdog_ms,
                                 "accepted": accepted})

    def _nack(self, now: float, type_id: int, seq: int, code: NackCode) -> None:
        self._send(now, Nack(type_id, seq, code))
        self._emit("nack", {"type": type_name(type_id), "seq": seq, "code": code.name})

    # --- timers ---------------------------------------------------------------------------------

    def next_deadline(self) -> float:
        """The monotonic time [s] of the next sample, watchdog expiry or STATUS."""
        deadline = min(self._due(), self._expiry())
        return min(deadline, self._next_status) if self.powered else deadline

    def service(self, now: float) -> None:
        """Run what is due by ``now`` [s]: the watchdog, the samples (plant steps), the periodic STATUS.

        Each runs at its own due time on the board's clock, in that order, as the firmware's timers
        would: a late call (the emulator's thread held up by the scheduler) trips the watchdog at
        its timeout, after the samples due before it (held counts) and before those due after it
        (centred), and reports the silence the board timed, not the thread's lateness.
        """
        while True:
            t = self._due()
            expiry = self._expiry()
            if expiry <= now and expiry <= t:
                self._trip(expiry)
                continue
            if now < t:
                break
            if now - t > LATE_LIMIT:  # far behind real time: skip the backlog, keep the plant consistent
                self._schedule = (now, 0)
                self._emit("overrun", {"late_ms": round((now - t) * 1000, 3)})
                if self.powered:
                    self._set_flags(now, self.flags | StatusFlag.SAMPLE_OVERRUN)
                continue
            period = self._period
            self._sample(t)
            anchor, k = self._schedule  # type: ignore[misc]
            self._schedule = (anchor, k + 1) if self._period == period else (t, 1)
        if self.powered and now >= self._next_status:
            self._send_status(now)

    def _expiry(self) -> float:
        """When the watchdog trips unless a valid host frame comes first [s] (inf: not armed)."""
        if not self.powered or self._fed_at is None:
            return float("inf")
        return self._fed_at + self.watchdog_ms / 1000

    def _due(self) -> float:
        """When the next sample is due [s] (sample times are anchor + k period: no drift)."""
        if self._schedule is None:
            return float("inf")
        anchor, k = self._schedule
        return anchor + k * self._period

    def _trip(self, at: float) -> None:
        """The watchdog expired at ``at`` [s] (its due time): centre, count, STATUS (spec §6.2)."""
        silent = at - self._fed_at  # type: ignore[operator]
        self._fed_at = None  # armed again by the next valid host frame
        self.counts = self.centre_counts
        self.watchdog_trips += 1
        self._set_flags(at, self.flags | StatusFlag.WATCHDOG_TRIPPED | StatusFlag.VALVES_CENTRED, force=True)
        self._emit("watchdog", {"silent_ms": round(silent * 1000, 3), "timeout_ms": self.watchdog_ms,
                                "counts": list(self.counts)})

    def _sample(self, t: float) -> None:
        """Step the plant one period to ``t`` with the held counts; stream its sample in a session."""
        if self._plant_fault is None:
            try:
                self._last_raw = self.rig.step_codes(*self.counts, dt=self._period)
            except PlantError as exc:
                self._plant_fault = str(exc)
                self._emit("plant_fault", {"message": self._plant_fault})
                if self.powered:
                    self._set_flags(t, self.flags | StatusFlag.ADC_FAULT)
        self._period = 1.0 / self.rate_hz  # a CONFIGURE applies from the next sample period (§4)
        raw = self._last_raw
        if not (self.powered and self.connected and raw is not None):
            return
        sample = Sample(round((t - self._t0) * 1e6) & U32, self.sample_seq & U32, raw.pot_counts,
                        raw.pressure_counts)
        if self._send(t, sample, sample_seq=self.sample_seq):
            self.sample_seq += 1
        else:  # the UART is backed up: drop the whole sample (§5)
            self.samples_dropped += 1
            self._set_flags(t, self.flags | StatusFlag.SAMPLE_OVERRUN)

    # --- sending --------------------------------------------------------------------------------

    def _set_flags(self, now: float, flags: StatusFlag, force: bool = False) -> None:
        if force or flags != self.flags:
            self.flags = StatusFlag(flags)
            self._send_status(now)

    def _send_status(self, now: float) -> None:
        status = Status(self.flags, self.rx_crc_errors & U16, self.rx_frame_errors & U16,
                        self.watchdog_trips & U16, self.samples_dropped & U16)
        if self._send(now, status):
            self.flags &= ~StatusFlag.SAMPLE_OVERRUN  # reported: cleared after this STATUS (§5)
        self._next_status = now + STATUS_PERIOD

    def _send(self, now: float, msg: Message, sample_seq: int | None = None) -> bool:
        """Queue one whole frame for the UART (``sample_seq`` marks a SAMPLE); False if it does not fit."""
        frame = encode(msg, self._seq)
        if self.tx_bytes + len(frame) > self.params.tx_buffer:
            return False
        self._seq = (self._seq + 1) & 0xFF
        wire = self._line.to_host(frame, now)
        self.tx.append([wire, sample_seq, False])
        self.tx_bytes += len(wire)
        return True

    def drain(self) -> bytes:
        """Take every queued frame at once, as an idle UART would send them."""
        out = b"".join(entry[0] for entry in self.tx)
        self.tx.clear()
        self.tx_bytes = 0
        return out

    def state(self) -> BoardState:
        """A snapshot of the board and the plant."""
        return BoardState(self.powered, self.connected, self.counts, self.centre_counts, self.flags,
                          self.rate_hz, self.watchdog_ms, self.sample_seq, self.rx_crc_errors,
                          self.rx_frame_errors, self.watchdog_trips, self.samples_dropped, self.rig.t,
                          self.rig.true_angles())


def _describe(seq: int, msg: Message | ForeignVersion, centre: tuple[int, ...]) -> dict[str, Any]:
    """The ``rx`` event fields of one valid host frame."""
    name = type_name(msg.type_id if isinstance(msg, ForeignVersion) else msg.TYPE)
    counts = list(msg.counts) if isinstance(msg, SetValves) else None
    return {"type": name, "seq": seq, "counts": counts, "centre": counts == list(centre)}


_TCGETS2 = 0x802C542A
"""Linux ioctl reading ``struct termios2``, whose c_ispeed / c_ospeed are ints 9 and 10."""
_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if n[0] == "B" and n[1:].isdigit()}


def tty_baud(fd: int) -> int:
    """The baud rate the tty ``fd`` is set to (by whoever set it last, e.g. the host) [baud]."""
    try:
        buf = array.array("i", [0] * 64)
        fcntl.ioctl(fd, _TCGETS2, buf)
        return buf[10]
    except OSError:
        return _SPEEDS.get(termios.tcgetattr(fd)[5], 0)


class Emulator:
    """A :class:`Board` on a pseudo-terminal, run in real time by one thread (see the module docstring).

    Args:
        rig: the plant.
        board: the board's settings.
        faults: line faults to inject from the start.
        link: a symlink to (re)create pointing at the current pty, removed while unplugged.
        on_event: called (from the emulator's thread) with every :class:`Event`.
    """

    def __init__(self, rig: Rig, board: BoardParams | None = None, faults: FaultParams | None = None,
                 link: str | Path | None = None, on_event: Callable[[Event], None] | None = None) -> None:
        params = board or BoardParams()
        self._rng = random.Random(params.seed)
        self.line = Line(faults or FaultParams(), self._rng)
        self._lock = threading.Condition(threading.RLock())
        self.board = Board(rig, params, self.line, self._emit, self._on_frame)
        self.link = Path(link) if link is not None else None
        self.events: list[Event] = []
        """Every event so far, oldest first."""
        self.rx_log: deque[tuple[float, int, Message | ForeignVersion]] = deque(maxlen=RX_LOG)
        """The latest valid host frames: (monotonic time [s], seq, message)."""
        self.written: deque[tuple[int, int]] = deque(maxlen=1 << 16)
        """SAMPLEs written to the pty: (sample_seq, :func:`time.time_ns` when its last byte was written)."""
        self._on_event = on_event
        self._master: int | None = None
        self._slave: int | None = None
        self.path: str | None = None
        """The current pty (None while unplugged or stopped)."""
        self._stall_until: float | None = None
        self._stall_from = 0.0
        self._replug_at: float | None = None
        self._unplug_for: float | None = None
        self._rx_report = 0
        self._host_baud = params.baudrate
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._running = False
        self._thread: threading.Thread | None = None

    # --- control (any thread) -------------------------------------------------------------------

    def start(self) -> str:
        """Open the pty, boot the board and run it in a background thread; returns the pty path."""
        with self._lock:
            self._plug(time.monotonic())
            self._running = True
            self._thread = threading.Thread(target=self._loop, name="mcu-emulator", daemon=True)
            self._thread.start()
            return self.path  # type: ignore[return-value]

    def stop(self) -> None:
        """Stop the thread and close the pty (and remove the link)."""
        with self._lock:
            self._running = False
            self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            self._unplug_pty()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1  # a later _wake() must not write to a reused descriptor

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def set_faults(self, faults: FaultParams) -> None:
        """Inject these line faults from now on."""
        with self._lock:
            self.line.faults = faults
            self._emit("faults", {k: getattr(faults, k) for k in faults.__dataclass_fields__})

    def stall(self, seconds: float) -> None:
        """Stop serial I/O (no reading, no writing) for ``seconds``; the board and the plant run on."""
        with self._lock:
            self._stall_from = time.monotonic()
            self._stall_until = self._stall_from + seconds
            self._emit("stall", {"ms": round(seconds * 1000)})
            self._wake()

    def unplug(self, seconds: float) -> None:
        """Make the pty disappear (the board loses power) and come back on a new pty after ``seconds``."""
        with self._lock:
            self._unplug_for = seconds  # done by the thread: it may be waiting on the pty right now
            self._wake()

    def reset(self) -> None:
        """Reset the board (as its reset button or a brown-out would) on the same pty: it boots again."""
        with self._lock:
            self._rx_report = RX_REPORT
            self.board.boot(time.monotonic())
            self._wake()

    def state(self) -> BoardState:
        """A snapshot of the board and the plant."""
        with self._lock:
            return self.board.state()

    def wait_for(self, kind: str, predicate: Callable[[Event], bool] | None = None, timeout: float = 5.0,
                 since: int = 0) -> Event:
        """The first event of ``kind`` (matching ``predicate``) at index ``since`` or later, waiting for it.

        Raises:
            TimeoutError: none within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                for event in self.events[since:]:
                    if event.kind == kind and (predicate is None or predicate(event)):
                        return event
                since = len(self.events)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {kind!r} event within {timeout:g} s")
                self._lock.wait(left)

    # --- the thread -----------------------------------------------------------------------------

    def _emit(self, kind: str, data: dict[str, Any]) -> None:
        event = Event(time.monotonic(), kind, data)
        self.events.append(event)
        self._lock.notify_all()
        if self._on_event is not None:
            self._on_event(event)

    def _on_frame(self, now: float, seq: int, msg: Message | ForeignVersion) -> None:
        self.rx_log.append((now, seq, msg))
        if self._rx_report:
            data = _describe(seq, msg, self.board.centre_counts)
            data["index"] = RX_REPORT - self._rx_report
            self._rx_report = 0 if isinstance(msg, (Hello, ForeignVersion)) else self._rx_report - 1
            self._emit("rx", data)

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\x01")
        except (BlockingIOError, OSError):
            pass  # already awake (pipe full) or stopping

    def _plug(self, now: float) -> None:
        """A new pty, the link pointed at it, the board booted."""
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        speed = next((k for k, v in _SPEEDS.items() if v == self.board.params.baudrate), None)
        if speed is not None:
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self._host_baud = tty_baud(slave)
        self.line.garble = False  # a new pty is at the board's rate
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.path)
            os.replace(tmp, self.link)
        self._emit("port", {"path": self.path})
        self._rx_report = RX_REPORT
        self.board.boot(now)
        # The boot frames go into the pty at once, so a host that :meth:`start` let open the port
        # opens after them (and its open flushes them). Left to the loop's first pass, they could go
        # out between a host's change of rate and the pass's check of it: clean at the wrong rate.
        self._write()

    def _unplug_pty(self) -> None:
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.path = None

    def _loop(self) -> None:
        while True:
            with self._lock:
                if not self._running:
                    return
                fds, writing, timeout = self._wait_for(time.monotonic())
            readable, _, _ = select.select(fds, writing, [], timeout)
            with self._lock:
                if not self._running:
                    return
                self._step(time.monotonic(), readable)

    def _pty(self) -> tuple[int, int] | None:
        """The pty's (master, slave) descriptors while the board is on the line (plugged, not stalled)."""
        if self._master is None or self._slave is None or self._stall_until is not None:
            return None
        return self._master, self._slave

    def _wait_for(self, now: float) -> tuple[list[int], list[int], float]:
        """What the thread waits on from ``now`` [s, monotonic]: the descriptors to read, those to
        write (queued frames), and the longest wait [s] (to the next deadline, at most 1 s)."""
        pty = self._pty()
        deadline = min(self.board.next_deadline(), self._stall_until or float("inf"),
                       self._replug_at or float("inf"))
        fds = [self._wake_r] + ([pty[0]] if pty else [])
        writing = [pty[0]] if pty and self.board.tx else []
        return fds, writing, max(0.0, min(deadline - now, 1.0))

    def _step(self, now: float, readable: list[int]) -> None:
        """After the wait, at ``now`` [s, monotonic]: the timers, then the board on the line."""
        if self._wake_r in readable:
            while _read(self._wake_r):
                pass
        self._timers(now)
        pty = self._pty()
        if pty is None:
            self.board.service(now)
            return
        master, slave = pty
        # Read whether or not select saw the pty readable: this thread may have been held up (the
        # scheduler, the GIL) between select and ``now``, and the host's frames of that time are
        # waiting; a UART would have received them, so they feed the watchdog before service()
        # judges it at ``now``.
        data = _read(master)
        # The rate is read after the bytes (a host sets its rate when it opens the port, before it
        # writes) and again just before the board's bytes go out: a rate read once per pass let a
        # host that opened in between exchange clean frames at the wrong rate.
        self._check_baud(slave)
        if data:
            self.board.receive(self.line.wire(data), now)
        self.board.service(now)
        self._check_baud(slave)
        self._write()

    def _timers(self, now: float) -> None:
        if self._unplug_for is not None:
            self._unplug_pty()
            self.board.power_off()
            self._replug_at = now + self._unplug_for
            self._emit("unplug", {"ms": round(self._unplug_for * 1000)})
            self._unplug_for = None
        if self._stall_until is not None and now >= self._stall_until:
            self._emit("stall_end", {"ms": round((now - self._stall_from) * 1000, 3)})
            self._stall_until = None
            self._rx_report = RX_REPORT
        if self._replug_at is not None and now >= self._replug_at:
            self._replug_at = None
            self._plug(now)

    def _check_baud(self, slave: int) -> None:
        """Read the rate the host set on the pty (before each transfer): another rate garbles the line."""
        baud = tty_baud(slave)
        if baud != self._host_baud:
            self._host_baud = baud
            self._emit("baud", {"host": baud, "board": self.board.params.baudrate})
        self.line.garble = baud != self.board.params.baudrate

    def _write(self) -> None:
        """Move whole queued frames into the pty as far as it takes them (the UART shifting out)."""
        tx = self.board.tx
        while tx:
            entry = tx[0]
            if not entry[2]:  # the byte faults hit it on the wire, as it goes out
                entry[0], entry[2] = self.line.wire(entry[0]), True
            try:
                n = os.write(self._master, entry[0])  # type: ignore[arg-type]
            except BlockingIOError:
                return
            self.board.tx_bytes -= n
            if n < len(entry[0]):
                entry[0] = entry[0][n:]
                return
            tx.popleft()
            if entry[1] is not None:
                self.written.append((entry[1], time.time_ns()))


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 4096)
    except BlockingIOError:
        return b""
    except OSError as exc:
        if exc.errno == errno.EIO:  # no slave open: nothing to read
            return b""
        raise
