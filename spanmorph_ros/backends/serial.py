"""The rig's board on a serial line behind the valve_driver (pyserial; ``docs/serial_protocol.md``).

One I/O thread owns the port. It opens it, sends 0x00 and HELLO (every ``hello_period``) until the
HELLO_ACK that echoes this attempt's ``host_id``, checks the board's version and layout, sends
CONFIGURE if the sample rate or watchdog differ from the board's defaults and waits for its ACK
(100 ms, 3 retries), and then runs the session: every SAMPLE becomes one
:class:`~spanmorph_ros.backends.base.AdcSample` (queued, then ``notify``), a changed held command is
sent as SET_VALVES at once (exactly the ValveCommand's ``dac_counts``, checked against its volts
with the ``dac.*`` parameters, the rig-wide section joint_pid quantises with, except that the code
of ``dac.valve_centre``, the centre, goes out as the board's own centre count from its HELLO_ACK),
and a HEARTBEAT goes out when nothing else did for ``heartbeat_period``, but only within the node's
feed lease (:meth:`SerialBackend.keepalive`): a driver whose executor stalls stops feeding the board
and the board's watchdog centres the valves.

The port is opened by :meth:`SerialBackend.start`, in the caller's thread: a port that does not exist
or cannot be opened then raises :class:`~spanmorph_ros.backends.base.BackendStartError` (the driver
exits 1). Once started, faults never raise and never stop the thread; each one is reported by
:meth:`SerialBackend.health` (ERROR, with the reason) and retried:

* the port cannot be reopened (unplugged device, locked by another process): retried with a backoff
  doubling from ``backoff_initial`` to ``backoff_max``;
* a read or write error (unplug), no SAMPLE for ``silence_timeout`` (stall), NACK NOT_CONNECTED (the
  board reset), no ACK to CONFIGURE: the link is lost. The valves are centred: a centre SET_VALVES
  is the first frame written after the fault, at once on a port that still takes writes, else as the
  first frame after reopening it. Then a new session (after a read or write error, on a reopened port);
* no HELLO_ACK within ``handshake_timeout``: the port is closed and reopened (the message says whether
  bytes arrived and all were rejected, which points at a wrong baud rate);
* the board speaks another protocol major, has another layout, or refuses CONFIGURE: no session (no
  SET_VALVES at all); HELLO is retried with the backoff, so a reflashed board is picked up.

Shutdown (:meth:`SerialBackend.close`) writes a centre SET_VALVES before closing the port. The
samples are the sim backend's :class:`~spanmorph_ros.backends.base.AdcSample`: ``seq`` counts on
across sessions (the board restarts ``sample_seq`` at each HELLO), ``time_us`` is the board clock
unwrapped within a session. Health values carry the frame counters (good, CRC, framing, resyncs,
lost), sessions and reconnects, faults and the centre frames sent, the board's STATUS counters,
and the latency from a frame's arrival to its hand-over to the node (median, p99).

Parameters (declared by :func:`create`): ``serial.*`` (:class:`SerialParams`) and ``dac.*``
(:class:`~spanmorph_ros.core.dac.DacParams`).
"""

from __future__ import annotations

import enum
import random
import termios
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import serial

from spanmorph_ros.backends.base import (
    AdcSample,
    Backend,
    BackendHealth,
    BackendStartError,
    Declare,
    Level,
)
from spanmorph_ros.core.config import ConfigError, build, param
from spanmorph_ros.core.dac import Dac, DacParams
from spanmorph_ros.core.joints import ACTIVE_JOINTS, muscle_names
from spanmorph_ros.core.protocol import (
    DELIMITER,
    PROTOCOL_VERSION,
    U32,
    Ack,
    BadLengthError,
    Configure,
    Direction,
    ForeignVersion,
    Frame,
    FrameDecoder,
    FrameError,
    Heartbeat,
    Hello,
    HelloAck,
    LinkParams,
    Message,
    MsgType,
    Nack,
    NackCode,
    SetValves,
    Status,
    StatusFlag,
    encode,
    type_name,
    unwrap,
)
from spanmorph_ros.core.protocol import Sample as SampleFrame

__all__ = ["CLOSE_TIMEOUT", "CONFIGURE_ATTEMPTS", "CONFIGURE_TIMEOUT", "DEFAULT_CONFIGURE", "IO_ERRORS",
           "LATENCY_WINDOW", "RECENT", "SILENCE_PERIODS", "LinkState", "SerialBackend", "SerialParams",
           "create"]

DEFAULT_CONFIGURE = LinkParams().configure()
"""The board's configuration after HELLO (spec §4): CONFIGURE is sent only to change it."""
CONFIGURE_TIMEOUT = 0.1
"""Wait for the ACK of a CONFIGURE before sending it again [s] (spec §7.2)."""
CONFIGURE_ATTEMPTS = 4
"""CONFIGURE frames sent (the first and 3 retries) before the link counts as lost (spec §7.2)."""
SILENCE_PERIODS = 5
"""``silence_timeout`` must cover at least this many sample periods (spec §7.2)."""
RECENT = 1.0
"""Frame errors, or a trip of the board's watchdog, within this time [s] make a running link WARN."""
LATENCY_WINDOW = 1000
"""Samples whose arrival-to-poll latency the health percentiles cover."""
CLOSE_TIMEOUT = 2.0
"""Longest wait for the I/O thread in :meth:`SerialBackend.close` [s]."""
IO_ERRORS = (serial.SerialException, OSError, termios.error)
"""What pyserial raises when the device fails or vanishes (termios.error is no OSError)."""


@dataclass(frozen=True)
class SerialParams:
    """The serial link to the board (ROS parameters ``serial.*``, read-only while the driver runs)."""

    port: str = param("/dev/ttyACM0", "serial device of the board (or an mcu-emulator pty or --link)")
    baudrate: int = param(115200, "UART rate (8N1); must be the board's", unit="baud", lo=9600, hi=2_000_000)
    read_timeout: float = param(0.01, "longest a read of the I/O thread blocks; bounds the timers' "
                                "resolution", unit="s", lo=0.001, hi=0.5)
    write_timeout: float = param(0.1, "a write blocked this long means the link is lost", unit="s",
                                 lo=0.001, hi=5.0)
    silence_timeout: float = param(0.2, "no SAMPLE this long in a session: the link is lost (at least 5 "
                                   "sample periods)", unit="s", lo=0.005, hi=10.0)
    hello_period: float = param(0.5, "HELLO repeat while waiting for the HELLO_ACK", unit="s",
                                lo=0.01, hi=10.0)
    handshake_timeout: float = param(2.0, "no HELLO_ACK this long after opening: close and reopen the port",
                                     unit="s", lo=0.05, hi=60.0)
    backoff_initial: float = param(0.1, "first wait before reopening the port or retrying a refused session",
                                   unit="s", lo=0.01, hi=60.0)
    backoff_max: float = param(1.0, "longest wait between attempts (the wait doubles from backoff_initial)",
                               unit="s", lo=0.01, hi=300.0)
    heartbeat_period: float = param(0.05, "HEARTBEAT when no other frame went to the board for this long; "
                                    "at most watchdog_timeout / 4", unit="s", lo=0.001, hi=1.25)
    watchdog_timeout: float = param(0.2, "board watchdog, sent with CONFIGURE: the board centres the valves "
                                    "after this long without a valid host frame", unit="s", lo=0.01, hi=5.0)

    def validate(self) -> None:
        """Check the orderings between fields."""
        if self.backoff_initial > self.backoff_max:
            raise ConfigError("backoff_initial", f"{self.backoff_initial:g} s exceeds backoff_max "
                              f"{self.backoff_max:g} s")
        if self.heartbeat_period > self.watchdog_timeout / 4:
            raise ConfigError("heartbeat_period", f"{self.heartbeat_period:g} s exceeds watchdog_timeout "
                              f"/ 4 = {self.watchdog_timeout / 4:g} s (spec §6)")
        if self.hello_period > self.handshake_timeout:
            raise ConfigError("hello_period", f"{self.hello_period:g} s exceeds handshake_timeout "
                              f"{self.handshake_timeout:g} s: no HELLO would be repeated")


class LinkState(enum.Enum):
    """Where the I/O thread is."""

    OPENING = "opening"
    """The port is not open (first attempt, or retrying with backoff)."""
    HANDSHAKE = "handshake"
    """HELLO sent; waiting for its HELLO_ACK."""
    REFUSED = "refused"
    """The board answered but no session is possible (version, layout, CONFIGURE refused); retrying."""
    CONFIGURING = "configuring"
    """CONFIGURE sent; waiting for its ACK."""
    RUNNING = "running"
    """The session is open: samples in, valve commands out."""
    CLOSED = "closed"


class _LinkLost(Exception):
    """The port failed (I/O error) or the session is beyond repair: close it and reopen."""


class _NoPort(Exception):
    """The port cannot be opened; the message says why."""


class SerialBackend(Backend):
    """The board on a serial line (see the module docstring). Build it with :func:`create`.

    Args:
        params: the link settings.
        dac: the valve DAC: checks a command's code against its volts; counts -> the volts reported.
        sample_rate: the SAMPLE rate to ask of the board [Hz].
    """

    def __init__(self, params: SerialParams, dac: DacParams, sample_rate: int) -> None:
        converter = Dac(dac)
        self._centre = (converter.centre[1],) * len(ACTIVE_JOINTS)  # until a HELLO_ACK tells
        super().__init__(ACTIVE_JOINTS, muscle_names(), converter, [dac.valve_centre] * len(ACTIVE_JOINTS))
        self.params = params
        self._configure = Configure(sample_rate, round(params.watchdog_timeout * 1000))
        self._applied = tuple(self.dac.volts(c) for c in self._centre)
        self._queue: deque[tuple[int, AdcSample]] = deque()  # (arrival monotonic ns, sample)
        self._queued = False  # a notify for queued samples is outstanding (poll() clears it)
        self._latency: deque[int] = deque(maxlen=LATENCY_WINDOW)
        self._latency_cache: tuple[float, str, str] = (0.0, "-", "-")  # (computed at, p50, p99)
        self._notify: Callable[[], None] = lambda: None
        self._decoder = FrameDecoder(Direction.TO_HOST)
        self._rng = random.Random()
        self._stop = threading.Event()
        self._port_lock = threading.Lock()  # guards _port against cancel_read() racing close()
        self._port: serial.Serial | None = None
        self._thread: threading.Thread | None = None
        self._dirty = False  # a held command changed since the last SET_VALVES
        # link state: written by the I/O thread, read by health()
        self._state = LinkState.OPENING
        self._problem: str | None = None
        self._attempts = 0
        self._backoff = params.backoff_initial
        self._board: HelloAck | None = None
        self._board_status: Status | None = None
        self._host_id = 0
        self._tx_seq = self._rng.randrange(256)  # "the host starts anywhere" (spec §2)
        self._last_tx = 0.0
        self._lease_until = 0.0  # monotonic [s] until which the node vouches for the held commands
        self._next_hello = 0.0
        self._give_up = 0.0
        self._configure_seq = 0
        self._configure_sent = 0
        self._configure_at = 0.0
        self._opened = (0.0, 0, 0)  # (time, bytes_in, frames_good) when the handshake began
        self._last_sample = 0.0
        self._raw_seq: int | None = None  # the board's sample_seq of the latest sample this session
        self._time_us: int | None = None
        self._seq = 0  # the latest AdcSample.seq handed out
        self._error_at = self._trip_at = -RECENT
        self._centre_due = False  # a fault wants a centre SET_VALVES as the next frame written
        self._counters = dict.fromkeys(("samples", "samples_lost", "sessions", "faults", "centre_sent",
                                        "nacks", "stale_hello_acks", "layout_errors", "frames_sent",
                                        "board_trips_seen"), 0)
        self._notes = {"last_fault": "-", "last_centre": "-", "last_nack": "-", "last_bad_length": "-"}

    # --- the node's side (executor thread) ------------------------------------------------------

    def start(self, notify: Callable[[], None]) -> None:
        """Open the port and start the I/O thread; ``notify()`` is called from it on samples or health.

        Raises:
            BackendStartError: the port does not exist or cannot be opened (the message names it).
        """
        try:
            port = self._open()
        except _NoPort as exc:
            self._state = LinkState.CLOSED
            raise BackendStartError(str(exc)) from None
        self._notify = notify
        self._thread = threading.Thread(target=self._run, args=(port,), name="serial-backend", daemon=True)
        self._thread.start()

    def keepalive(self, seconds: float) -> None:
        """Let the I/O thread feed the board (HEARTBEAT) for ``seconds`` [s] from now."""
        self._lease_until = time.monotonic() + seconds

    def _apply(self, index: int) -> None:
        if not self._dirty:
            self._dirty = True
            self._wake()

    def poll(self) -> list[AdcSample]:
        """The samples received since the last call, oldest first."""
        self._queued = False  # before draining: a sample queued after this gets its own notify
        out = []
        now = time.monotonic_ns()
        queue = self._queue
        while queue:
            arrival, sample = queue.popleft()
            self._latency.append(now - arrival)
            out.append(sample)
        return out

    def close(self) -> None:
        """Stop the I/O thread: it writes a centre SET_VALVES, then closes the port.

        ``notify`` is dropped first: the node destroys what it triggers (a guard condition) right
        after, and a trigger from this thread racing that destruction crashes rcl (SIGSEGV in
        ``rcl_trigger_guard_condition``, ros2/rclpy#215), also when the join below times out.
        """
        self._notify = lambda: None
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(CLOSE_TIMEOUT)
        self._state = LinkState.CLOSED

    def health(self) -> BackendHealth:
        """ERROR with the reason while there is no session, WARN for a degraded one, else OK."""
        p = self.params
        values = self._values()
        state, board, problem = self._state, self._board, self._problem
        if state is LinkState.CLOSED:
            return BackendHealth(Level.WARN, f"closed {p.port}", values)
        if problem is not None:  # set before the notify of a fault, cleared when a session opens
            return BackendHealth(Level.ERROR, f"{problem}; retrying (attempt {self._attempts})", values)
        if state is LinkState.RUNNING and board is not None:
            text = (f"board 0x{board.firmware_id:08x} (protocol {board.major}.{board.minor}) on {p.port} at "
                    f"{p.baudrate} baud, {self._configure.sample_rate_hz} Hz")
            level, notes = Level.OK, []
            flags = self._board_status.flags if self._board_status is not None else StatusFlag(0)
            if flags & StatusFlag.ADC_FAULT:
                level = Level.ERROR
                notes.append("the board reports an ADC fault")
            if time.monotonic() - self._trip_at < RECENT:
                level = max(level, Level.WARN)
                notes.append("the board's watchdog tripped: valves centred by the board")
            if time.monotonic() - self._error_at < RECENT:
                level = max(level, Level.WARN)
                notes.append("corrupt frames on the link")
            return BackendHealth(level, "; ".join([text, *notes]), values)
        return BackendHealth(Level.WARN, f"connecting to {p.port} at {p.baudrate} baud", values)

    def _values(self) -> dict[str, object]:
        stats, board, status = self._decoder.stats, self._board, self._board_status
        counters = self._counters
        values: dict[str, object] = {
            "port": self.params.port, "baudrate": self.params.baudrate, "state": self._state.value,
            "board_firmware": "-" if board is None else f"0x{board.firmware_id:08x}",
            "board_protocol": "-" if board is None else f"{board.major}.{board.minor}",
            "sample_rate_hz": self._configure.sample_rate_hz, "watchdog_ms": self._configure.watchdog_ms,
            "frames_good": stats.frames_good, "crc_errors": stats.crc_errors,
            "framing_errors": stats.cobs_errors + stats.too_long, "bad_length": stats.bad_length,
            "unknown_type": stats.unknown_type, "resyncs": stats.resyncs, "frames_lost": stats.seq_gaps,
            "bytes_in": stats.bytes_in, "bytes_dropped": stats.bytes_dropped,
            **counters, "reconnects": max(0, counters["sessions"] - 1), **self._notes,
            "board_flags": "-" if status is None else f"0x{int(status.flags):04x}",
        }
        if status is not None:
            values.update(board_rx_crc_errors=status.rx_crc_errors,
                          board_rx_frame_errors=status.rx_frame_errors,
                          board_watchdog_trips=status.watchdog_trips,
                          board_samples_dropped=status.samples_dropped)
        values["latency_p50_ms"], values["latency_p99_ms"] = self._latency_percentiles()
        return values

    def _latency_percentiles(self) -> tuple[str, str]:
        """Median and p99 of the arrival-to-poll latency [ms], recomputed at most once a second."""
        now = time.monotonic()
        at, p50, p99 = self._latency_cache
        if now - at >= 1.0 and self._latency:
            ordered = sorted(self._latency)
            p50 = f"{ordered[len(ordered) // 2] * 1e-6:.3f}"
            p99 = f"{ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))] * 1e-6:.3f}"
            self._latency_cache = (now, p50, p99)
        return p50, p99

    def _wake(self) -> None:
        """Interrupt the I/O thread's blocking read (it then sends what is due)."""
        with self._port_lock:
            if self._port is not None:
                try:
                    self._port.cancel_read()
                except IO_ERRORS:
                    pass  # closing: the thread is leaving the read anyway

    # --- the I/O thread -------------------------------------------------------------------------

    def _run(self, port: serial.Serial | None) -> None:
        """The I/O thread, from the port :meth:`start` opened."""
        while not self._stop.is_set():
            if port is None:
                try:
                    port = self._open()
                except _NoPort as exc:
                    self._report(str(exc))
            if port is not None:
                try:
                    self._session(port)
                except _LinkLost as exc:
                    self._fault(str(exc))
                except Exception as exc:  # the link thread must outlive any fault, even a bug
                    self._fault(f"I/O thread error {exc!r}")
                finally:
                    with self._port_lock:
                        self._port = None
                    try:
                        port.close()
                    except IO_ERRORS:
                        pass
                    port = None
            if not self._stop.is_set():
                self._stop.wait(self._backoff)
                self._backoff = min(2 * self._backoff, self.params.backoff_max)

    def _open(self) -> serial.Serial:
        """Open the port.

        Raises:
            _NoPort: it cannot be opened (the message names port, baud rate and reason).
        """
        p = self.params
        self._state = LinkState.OPENING
        try:
            port = serial.Serial(p.port, p.baudrate, timeout=p.read_timeout, write_timeout=p.write_timeout,
                                 exclusive=True)
        except (*IO_ERRORS, ValueError) as exc:
            pending = "; a centre SET_VALVES will be the first frame" if self._centre_due else ""
            raise _NoPort(f"cannot open {p.port} at {p.baudrate} baud: {exc}{pending}") from None
        with self._port_lock:
            self._port = port
        return port

    def _session(self, port: serial.Serial) -> None:
        try:
            port.reset_input_buffer()  # stale bytes of an earlier session
        except IO_ERRORS as exc:
            raise _LinkLost(f"cannot flush {self.params.port}: {exc}") from None
        self._decoder.reset()
        self._write(port, DELIMITER)  # flush the board's partial frame (spec §2)
        if self._centre_due:
            self._send_centre(port, f"first frame after reopening (fault: {self._notes['last_fault']})")
        self._handshake(time.monotonic())
        while not self._stop.is_set():
            # The timers judge the link at ``now``, and only after every byte that arrived before
            # ``now`` has been read: a stall of this thread (the GIL held elsewhere, the scheduler)
            # before, inside or after the blocking read leaves the board's samples in the buffer,
            # and the board was not silent. So the time is taken after the blocking read and what
            # arrived meanwhile is read before the timers run.
            try:
                data = port.read(port.in_waiting or 1)
                now = time.monotonic()
                waiting = port.in_waiting
                if waiting:
                    data += port.read(waiting)
            except IO_ERRORS as exc:
                raise _LinkLost(f"read error on {self.params.port}: {exc}") from None
            if data:
                for item in self._decoder.feed(data):
                    self._handle(port, item, now)
            self._timers(port, now)
        self._send_centre(port, "shutdown")
        try:
            port.flush()
        except IO_ERRORS:
            pass  # closing anyway

    def _handshake(self, now: float) -> None:
        """Begin a session attempt: a fresh host_id, HELLO now and every hello_period."""
        self._host_id = self._rng.getrandbits(32)
        self._state = LinkState.HANDSHAKE
        self._next_hello = now
        self._give_up = now + self.params.handshake_timeout
        stats = self._decoder.stats
        self._opened = (now, stats.bytes_in, stats.frames_good)
        self._raw_seq = self._time_us = None

    def _timers(self, port: serial.Serial, now: float) -> None:
        """Do what is due at ``now`` [s, monotonic]: HELLO, the silence check, CONFIGURE retries,
        a changed command's SET_VALVES, HEARTBEAT."""
        if self._state in (LinkState.REFUSED, LinkState.HANDSHAKE):
            self._hello_timers(port, now)
            return
        if now - self._last_sample > self.params.silence_timeout:
            self._lost(port, f"no SAMPLE for {now - self._last_sample:.3f} s", now)
            return
        if self._state is LinkState.CONFIGURING:
            if now >= self._configure_at + CONFIGURE_TIMEOUT:
                if self._configure_sent >= CONFIGURE_ATTEMPTS:
                    raise _LinkLost(f"no ACK to CONFIGURE after {CONFIGURE_ATTEMPTS} attempts")
                self._send_configure(port, now)
        elif self._dirty:  # RUNNING: a changed command goes out before anything else
            self._dirty = False
            counts = self._counts()
            self._send(port, SetValves(counts))
            self._applied = tuple(self.dac.volts(c) for c in counts)
        elif now - self._last_tx >= self.params.heartbeat_period and now < self._lease_until:
            self._send(port, Heartbeat())

    def _hello_timers(self, port: serial.Serial, now: float) -> None:
        """Before a session, at ``now`` [s, monotonic]: a refused session is retried after its
        backoff; HELLO goes out every ``hello_period`` until ``handshake_timeout`` gives up."""
        if self._state is LinkState.REFUSED:
            if now < self._next_hello:
                return
            self._handshake(now)  # retry the refused session with a fresh attempt
        if now >= self._give_up:
            raise _LinkLost(self._no_answer(now))
        if now >= self._next_hello:
            self._send(port, Hello(self._host_id))
            self._next_hello = now + self.params.hello_period

    def _no_answer(self, now: float) -> str:
        t0, bytes0, good0 = self._opened
        stats = self._decoder.stats
        got, good = stats.bytes_in - bytes0, stats.frames_good - good0
        p = self.params
        where = f"{p.port} at {p.baudrate} baud in {now - t0:.1f} s"
        if got and not good:
            return (f"no valid frame from {where} ({got} bytes received, all rejected): is "
                    f"serial.baudrate the board's rate?")
        if got:
            return f"no HELLO_ACK from {where} ({good} other valid frames): is the board busy or resetting?"
        return f"no answer from {where}: is the board powered and running its firmware?"

    # --- frames in ------------------------------------------------------------------------------

    def _handle(self, port: serial.Serial, item: Frame | FrameError, now: float) -> None:
        if isinstance(item, FrameError):
            self._error_at = now
            if isinstance(item, BadLengthError) and self._notes["last_bad_length"] == "-":
                self._notes["last_bad_length"] = str(item)  # points at firmware: keep the first one
            return
        msg = item.msg
        if isinstance(msg, SampleFrame):
            self._on_sample(msg, now)
        elif isinstance(msg, (HelloAck, ForeignVersion)):
            self._on_hello_ack(port, msg, now)
        elif isinstance(msg, Status):
            self._on_status(msg, now)
        elif isinstance(msg, Ack):
            if (self._state is LinkState.CONFIGURING and msg.acked_type == MsgType.CONFIGURE
                    and msg.acked_seq == self._configure_seq):
                self._running(now)
        elif isinstance(msg, Nack):
            self._on_nack(port, msg, now)

    def _on_sample(self, msg: SampleFrame, now: float) -> None:
        if self._state not in (LinkState.CONFIGURING, LinkState.RUNNING):
            return  # from before this session's HELLO_ACK
        if len(msg.pots) != len(self.joints) or len(msg.pressures) != len(self.muscles):
            self._counters["layout_errors"] += 1
            return
        gap = 0 if self._raw_seq is None else (msg.sample_seq - self._raw_seq - 1) & U32
        self._raw_seq = msg.sample_seq
        self._counters["samples_lost"] += gap
        self._seq += 1 + gap
        self._time_us = msg.timestamp_us if self._time_us is None else unwrap(self._time_us, msg.timestamp_us)
        self._queue.append((time.monotonic_ns(), AdcSample(self._seq, self._time_us, msg.pots, msg.pressures,
                                                        self._applied)))
        self._counters["samples"] += 1
        self._last_sample = now
        if not self._queued:  # one notify per batch: the node drains the whole queue each time
            self._queued = True
            self._notify()

    def _on_status(self, msg: Status, now: float) -> None:
        previous, self._board_status = self._board_status, msg
        if (self._state is LinkState.RUNNING and previous is not None
                and msg.watchdog_trips != previous.watchdog_trips):
            self._trip_at = now  # in the session: the host fell silent for the board's watchdog timeout
            self._counters["board_trips_seen"] += 1

    def _on_hello_ack(self, port: serial.Serial, msg: HelloAck | ForeignVersion, now: float) -> None:
        if isinstance(msg, ForeignVersion):
            host = f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}"
            self._refuse(f"the board speaks protocol {msg.major}.{msg.minor}, host {host}: no session", now)
            return
        if msg.host_id != self._host_id:
            self._counters["stale_hello_acks"] += 1  # answers an earlier attempt's HELLO
            return
        layout = (len(self.joints), len(self.muscles), len(self.joints))
        if (msg.n_joints, msg.n_muscles, len(msg.centre_counts)) != layout:
            self._refuse(f"the board has {msg.n_joints} joints, {msg.n_muscles} pressure channels and "
                         f"{len(msg.centre_counts)} valves; the host drives {layout[0]} joints "
                         f"({', '.join(self.joints)}) with {layout[1]} muscles: no session", now)
            return
        self._board = msg
        self._centre = msg.centre_counts
        self._last_sample = now
        if self._configure == DEFAULT_CONFIGURE:
            self._running(now)
        else:
            self._configure_sent = 0
            self._send_configure(port, now)

    def _on_nack(self, port: serial.Serial, msg: Nack, now: float) -> None:
        self._counters["nacks"] += 1
        code = msg.code.name if isinstance(msg.code, NackCode) else str(msg.code)
        self._notes["last_nack"] = f"{type_name(msg.acked_type)} seq {msg.acked_seq}: {code}"
        if self._state not in (LinkState.CONFIGURING, LinkState.RUNNING):
            return  # e.g. the centre SET_VALVES sent before HELLO to a board that has reset
        if msg.code == NackCode.NOT_CONNECTED:
            self._lost(port, "the board lost the session (NACK NOT_CONNECTED): it has reset", now)
        elif msg.code == NackCode.OUT_OF_RANGE and msg.acked_type == MsgType.CONFIGURE:
            c = self._configure
            self._refuse(f"the board refused CONFIGURE {c.sample_rate_hz} Hz, watchdog {c.watchdog_ms} ms "
                         "(NACK OUT_OF_RANGE): no session", now)

    # --- state changes --------------------------------------------------------------------------

    def _running(self, now: float) -> None:
        self._state = LinkState.RUNNING
        self._problem = None
        self._attempts = 0
        self._backoff = self.params.backoff_initial
        self._counters["sessions"] += 1
        self._last_sample = now
        self._dirty = self._counts() != self._centre  # the HELLO centred the board's valves
        self._notify()

    def _refuse(self, problem: str, now: float) -> None:
        """No session with this board for now: HELLO again after the backoff."""
        self._state = LinkState.REFUSED
        self._next_hello = now + self._backoff
        self._backoff = min(2 * self._backoff, self.params.backoff_max)
        self._report(problem)

    def _lost(self, port: serial.Serial, reason: str, now: float) -> None:
        """The session died on a port that still works: centre at once, then a new session."""
        self._fault(reason)
        self._send_centre(port, f"first frame after: {reason}")
        self._handshake(now)

    def _fault(self, reason: str) -> None:
        """The port or the session failed; a lost session wants the valves centred first."""
        if self._state not in (LinkState.CONFIGURING, LinkState.RUNNING):
            self._report(reason)  # no session yet: nothing to centre beyond what may be pending
            return
        self._counters["faults"] += 1
        self._notes["last_fault"] = reason
        self._centre_due = True
        self.centre()  # the held commands are the centre now (nothing else goes out before it)
        self._report(f"link lost: {reason}; valves centred")

    def _report(self, problem: str) -> None:
        """A failed attempt: ``problem`` is the reason, until a session opens."""
        self._problem = problem
        self._attempts += 1
        self._notify()

    # --- frames out -----------------------------------------------------------------------------

    def _counts(self) -> tuple[int, ...]:
        """The held codes as SET_VALVES sends them: the centre's code (``dac.valve_centre``) becomes
        the board's own centre count, every other code goes out as it is."""
        host = self.dac.centre[1]
        return tuple(board if c == host else c for c, board in zip(self._codes, self._centre, strict=True))

    def _send_centre(self, port: serial.Serial, why: str) -> None:
        seq = self._send(port, SetValves(self._centre))
        self._centre_due = False
        self._applied = tuple(self.dac.volts(c) for c in self._centre)
        self._counters["centre_sent"] += 1
        self._notes["last_centre"] = f"SET_VALVES {list(self._centre)} seq {seq}, {why}"

    def _send_configure(self, port: serial.Serial, now: float) -> None:
        self._state = LinkState.CONFIGURING
        self._configure_seq = self._send(port, self._configure)
        self._configure_sent += 1
        self._configure_at = now

    def _send(self, port: serial.Serial, msg: Message) -> int:
        """Write one frame; returns its seq."""
        seq = self._tx_seq
        self._write(port, encode(msg, seq))
        self._tx_seq = (seq + 1) & 0xFF
        self._counters["frames_sent"] += 1
        return seq

    def _write(self, port: serial.Serial, data: bytes) -> None:
        try:
            port.write(data)
        except IO_ERRORS as exc:
            raise _LinkLost(f"write error on {self.params.port}: {exc}") from None
        self._last_tx = time.monotonic()


def create(declare: Declare, sample_rate: int) -> SerialBackend:
    """Declare ``serial.*`` and ``dac.*`` and build the backend (see :mod:`.base`); the port opens on start.

    Raises:
        ConfigError: the baud rate cannot carry ``sample_rate`` (80 % link budget, spec §9), or
            ``serial.silence_timeout`` is under 5 sample periods.
    """
    params = declare(SerialParams, "serial.")
    dac = declare(DacParams, "dac.")
    try:
        build(LinkParams, {"baudrate": params.baudrate, "sample_rate_hz": sample_rate,
                           "watchdog_timeout": params.watchdog_timeout})
    except ConfigError as exc:
        raise ConfigError("serial.baudrate", exc.problem) from None
    shortest = SILENCE_PERIODS / sample_rate
    if params.silence_timeout < shortest:
        raise ConfigError("serial.silence_timeout", f"{params.silence_timeout:g} s is under "
                          f"{SILENCE_PERIODS} sample periods at {sample_rate} Hz; allowed at least "
                          f"{shortest:g} s")
    return SerialBackend(params, dac, sample_rate)
