"""Host <-> microcontroller serial protocol: message types, frame codec, streaming decoder.

The wire format is specified in ``docs/serial_protocol.md``; this module is its reference
implementation, shared by the host driver and the MCU emulator. In short:

* frame on the wire: ``COBS(type u8 | seq u8 | payload | crc u16) + 0x00``, little-endian;
* ``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over type, seq and payload;
* payloads have exact layouts (one per message type), at most :data:`MAX_PAYLOAD` bytes,
  so a frame is at most :data:`MAX_FRAME` bytes including its delimiter.

Messages are frozen dataclasses in wire units (ADC and DAC counts, microseconds, ms, Hz):
construction checks every field against its wire range and raises :class:`FieldTypeError`
or :class:`FieldRangeError`. :func:`encode` builds a frame; :func:`decode` parses one and
raises a :class:`FrameError` subclass; :class:`FrameDecoder` parses a byte stream, never
raises on bad input, counts errors and resynchronises at the next delimiter.
The module is pure Python (no pyserial, no ROS).
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass
from typing import ClassVar

from spanmorph_ros.core.config import ConfigError, param

__all__ = ["BITS_PER_BYTE", "CRC_INIT", "CRC_SIZE", "DELIMITER", "HEADER_SIZE", "LINK_LOAD_LIMIT",
           "MAX_ENCODED", "MAX_FRAME", "MAX_JOINTS", "MAX_MUSCLES", "MAX_PAYLOAD", "PROTOCOL_VERSION", "Ack",
           "BadLengthError", "BoardMessage", "CobsError", "Configure", "CrcError", "Decoded", "DecoderStats",
           "Direction", "EncodeError", "FieldRangeError", "FieldTypeError", "ForeignVersion", "Frame",
           "FrameDecoder", "FrameError", "FrameTooLongError", "Heartbeat", "Hello", "HelloAck", "HostMessage",
           "LinkParams", "Message", "MsgType", "Nack", "NackCode", "ProtocolError", "Sample", "SetValves",
           "Status", "StatusFlag", "UnknownTypeError", "cobs_decode", "cobs_encode", "crc16_ccitt", "decode",
           "direction_of", "encode", "max_sample_rate", "sample_frame_size", "type_name", "unwrap"]

PROTOCOL_VERSION = (1, 0)
"""(major, minor) spoken by this codec. Majors must match; minors may differ."""

DELIMITER = b"\x00"
"""Frame delimiter. COBS guarantees it never occurs inside a frame."""

CRC_INIT = 0xFFFF
"""CRC-16/CCITT-FALSE initial value (polynomial 0x1021, no reflection, no final XOR)."""

MAX_PAYLOAD = 64
"""Largest payload of any message of protocol major 1 [bytes]."""

HEADER_SIZE = 2
"""type u8 + seq u8 [bytes]."""

CRC_SIZE = 2
"""CRC-16, little-endian [bytes]."""

MAX_ENCODED = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE + 1
"""Longest COBS-encoded frame without its delimiter [bytes] (COBS adds 1 byte up to 254)."""

MAX_FRAME = MAX_ENCODED + 1
"""Longest frame on the wire, delimiter included [bytes]."""

MAX_JOINTS = 8
"""Most joints (potentiometers) in a SAMPLE and most valves in SET_VALVES / HELLO_ACK."""

MAX_MUSCLES = 16
"""Most pressure channels in a SAMPLE."""

BITS_PER_BYTE = 10
"""UART 8N1: start bit + 8 data bits + stop bit."""

LINK_LOAD_LIMIT = 0.8
"""Largest fraction of the board -> host link capacity the SAMPLE stream may use."""

U8, U16, U32 = 0xFF, 0xFFFF, 0xFFFF_FFFF


class MsgType(enum.IntEnum):
    """Message type ids. Bit 7 set: board -> host; clear: host -> board."""

    HELLO = 0x01
    SET_VALVES = 0x02
    HEARTBEAT = 0x03
    CONFIGURE = 0x04
    HELLO_ACK = 0x81
    SAMPLE = 0x82
    STATUS = 0x83
    ACK = 0x84
    NACK = 0x85


class Direction(enum.Enum):
    """Which way a message travels; a :class:`FrameDecoder` may accept only one."""

    TO_BOARD = "to_board"
    TO_HOST = "to_host"


def direction_of(type_id: int) -> Direction:
    """Direction of a message type id (bit 7)."""
    return Direction.TO_HOST if type_id & 0x80 else Direction.TO_BOARD


class StatusFlag(enum.IntFlag):
    """STATUS fault/state bits. Unknown bits from a newer minor version are kept."""

    WATCHDOG_TRIPPED = 0x0001
    VALVES_CENTRED = 0x0002
    ADC_FAULT = 0x0004
    CONNECTED = 0x0008
    SAMPLE_OVERRUN = 0x0010


class NackCode(enum.IntEnum):
    """Why the board rejected a host frame (NACK ``code``)."""

    BAD_LENGTH = 1
    OUT_OF_RANGE = 2
    UNKNOWN_TYPE = 3
    NOT_CONNECTED = 4


# --- exceptions ---------------------------------------------------------------------------------

class ProtocolError(ValueError):
    """Base of every error raised by this module."""


class EncodeError(ProtocolError):
    """A message or frame cannot be built as asked (sending-side misuse)."""


class FieldTypeError(EncodeError, TypeError):
    """A message field has the wrong type (e.g. a float or bool where the wire needs an int)."""

    def __init__(self, message: str, field: str, value: object, expected: str) -> None:
        self.message, self.field, self.value = message, field, value
        super().__init__(f"{message}.{field}: expected {expected}, got {type(value).__name__} {value!r}")


class FieldRangeError(EncodeError):
    """A message field (or an array's length) lies outside what the wire format can carry."""

    def __init__(self, message: str, field: str, value: int, lo: int, hi: int, what: str = "") -> None:
        self.message, self.field, self.value, self.lo, self.hi = message, field, value, lo, hi
        super().__init__(f"{message}.{field}{what}: {value} is out of range; allowed [{lo}, {hi}]")


class FrameError(ProtocolError):
    """A received frame is invalid; the receiver drops it and carries on."""


class CobsError(FrameError):
    """Bytes that are not a valid COBS encoding."""


class CrcError(FrameError):
    """The CRC does not match, or the frame is too short to carry one."""


class FrameTooLongError(FrameError):
    """More than :data:`MAX_ENCODED` bytes arrived without a delimiter."""

    def __init__(self) -> None:
        super().__init__(f"frame exceeds {MAX_ENCODED} encoded bytes without a delimiter")


class UnknownTypeError(FrameError):
    """A frame with a valid CRC whose type id is unknown (or not sent in this direction)."""

    def __init__(self, type_id: int, seq: int, why: str = "unknown message type") -> None:
        self.type_id, self.seq = type_id, seq
        super().__init__(f"{why} 0x{type_id:02x} (seq {seq})")


class BadLengthError(FrameError):
    """A frame with a valid CRC whose payload does not fit its type's layout."""

    def __init__(self, type_id: int, seq: int, length: int, layout: str) -> None:
        self.type_id, self.seq, self.length = type_id, seq, length
        super().__init__(f"{type_name(type_id)} (seq {seq}): payload of {length} bytes, "
                         f"expected {layout}")


def type_name(type_id: int) -> str:
    """The name of message type ``type_id`` (``MsgType``), or ``type 0x..`` for an unknown one."""
    try:
        return MsgType(type_id).name
    except ValueError:
        return f"type 0x{type_id:02x}"


# --- CRC and COBS -------------------------------------------------------------------------------

def crc16_ccitt(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value for ``b"123456789"``: 0x29B1)."""
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` -> bytes without 0x00 (canonical encoding).

    Overhead: 1 byte, plus 1 per further 254 bytes. The delimiter is not appended.
    """
    out = bytearray()
    chunks = data.split(DELIMITER)
    last = len(chunks) - 1
    for i, chunk in enumerate(chunks):
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
            if not chunk and i == last:
                return bytes(out)
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Invert :func:`cobs_encode` (``data`` without delimiter); raise :class:`CobsError` if invalid."""
    n = len(data)
    if n == 0:
        raise CobsError("empty input is not a COBS encoding")
    if 0 in data:
        raise CobsError(f"zero byte at offset {data.index(0)} inside a COBS frame")
    out = bytearray()
    i = 0
    while i < n:
        code = data[i]
        end = i + code
        if end > n:
            raise CobsError(f"code byte {code} at offset {i} runs past the end ({n} bytes)")
        out += data[i + 1:end]
        if code != 0xFF and end < n:
            out.append(0)
        i = end
    return bytes(out)


# --- messages -----------------------------------------------------------------------------------

class _Message:
    """Base of the wire messages: field checks and ``TYPE`` id.

    Each message also defines ``_pack(self) -> bytes`` and ``_unpack(cls, payload)``, which
    returns the message (or a :class:`ForeignVersion`), or None if the length does not fit.
    """

    __slots__ = ()
    TYPE: ClassVar[MsgType]
    LAYOUT: ClassVar[str]
    """Expected payload length, for error messages."""
    _SCALARS: ClassVar[tuple[tuple[str, int], ...]] = ()
    """(field, max) of the unsigned scalar fields (min 0)."""
    _ARRAYS: ClassVar[tuple[tuple[str, int, int, int], ...]] = ()
    """(field, max element, min length, max length) of the tuple fields."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        for field, hi in self._SCALARS:
            _check_uint(name, field, getattr(self, field), hi)
        for field, hi, min_len, max_len in self._ARRAYS:
            values = getattr(self, field)
            if not isinstance(values, tuple):
                if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
                    raise FieldTypeError(name, field, values, "a sequence of int")
                values = tuple(values)
                object.__setattr__(self, field, values)
            if not min_len <= len(values) <= max_len:
                raise FieldRangeError(name, field, len(values), min_len, max_len, " length")
            if values and not (all(type(v) is int for v in values) and min(values) >= 0
                               and max(values) <= hi):
                for k, v in enumerate(values):
                    _check_uint(name, f"{field}[{k}]", v, hi)


def _check_uint(message: str, field: str, value: object, hi: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise FieldTypeError(message, field, value, "int")
    if not 0 <= value <= hi:
        raise FieldRangeError(message, field, value, 0, hi)


def _fixed(fmt: str) -> struct.Struct:
    return struct.Struct("<" + fmt)


_HELLO = _fixed("BBI")
_CONFIGURE = _fixed("HH")
_HELLO_ACK = _fixed("BBIIBBBB")
_SAMPLE_HEAD = _fixed("IIBB")
_STATUS = _fixed("HHHHH")
_ACK = _fixed("BB")
_NACK = _fixed("BBB")
_U16S = tuple(_fixed(f"{k}H") for k in range(MAX_JOINTS + MAX_MUSCLES + 1))


@dataclass(frozen=True, slots=True)
class ForeignVersion:
    """A HELLO or HELLO_ACK from a peer of another protocol major: only its version is readable.

    Decoded, never encoded. Bytes 0-1 of these two payloads are (major, minor) in every version.
    """

    type_id: int
    major: int
    minor: int


@dataclass(frozen=True, slots=True)
class Hello(_Message):
    """host -> board: open a session. Payload: major u8, minor u8, host_id u32 (6 bytes).

    The board answers HELLO_ACK, centres the valves and restores the default configuration.
    """

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    LAYOUT: ClassVar[str] = f"{_HELLO.size} bytes"
    _SCALARS: ClassVar = (("host_id", U32), ("major", U8), ("minor", U8))
    host_id: int
    """Chosen by the host per connection attempt; echoed in HELLO_ACK."""
    major: int = PROTOCOL_VERSION[0]
    minor: int = PROTOCOL_VERSION[1]

    def _pack(self) -> bytes:
        return _HELLO.pack(self.major, self.minor, self.host_id)

    @classmethod
    def _unpack(cls, payload: bytes) -> Hello | ForeignVersion | None:
        foreign = _foreign(cls.TYPE, payload)
        if foreign is not None or len(payload) != _HELLO.size:
            return foreign
        major, minor, host_id = _HELLO.unpack(payload)
        return cls(host_id, major, minor)


def _foreign(type_id: int, payload: bytes) -> ForeignVersion | None:
    if len(payload) >= 2 and payload[0] != PROTOCOL_VERSION[0]:
        return ForeignVersion(type_id, payload[0], payload[1])
    return None


@dataclass(frozen=True, slots=True)
class SetValves(_Message):
    """host -> board: drive the valves. Payload: n_valves u8, counts n_valves x u8 (1..8 valves)."""

    TYPE: ClassVar[MsgType] = MsgType.SET_VALVES
    LAYOUT: ClassVar[str] = f"1 + n_valves (1..{MAX_JOINTS}) bytes"
    _ARRAYS: ClassVar = (("counts", U8, 1, MAX_JOINTS),)
    counts: tuple[int, ...]
    """DAC counts 0..255, valve order = joint order (shoulder, elbow)."""

    def _pack(self) -> bytes:
        return bytes((len(self.counts), *self.counts))

    @classmethod
    def _unpack(cls, payload: bytes) -> SetValves | None:
        if not payload or not 1 <= payload[0] <= MAX_JOINTS or len(payload) != 1 + payload[0]:
            return None
        return cls(tuple(payload[1:]))


@dataclass(frozen=True, slots=True)
class Heartbeat(_Message):
    """host -> board: keep the board's watchdog alive without changing the valves. Empty payload."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    LAYOUT: ClassVar[str] = "0 bytes"

    def _pack(self) -> bytes:
        return b""

    @classmethod
    def _unpack(cls, payload: bytes) -> Heartbeat | None:
        return None if payload else cls()


@dataclass(frozen=True, slots=True)
class Configure(_Message):
    """host -> board: sample rate and watchdog timeout. Payload: u16 Hz, u16 ms (4 bytes).

    The board answers ACK, or NACK OUT_OF_RANGE (see the spec for the accepted ranges).
    """

    TYPE: ClassVar[MsgType] = MsgType.CONFIGURE
    LAYOUT: ClassVar[str] = f"{_CONFIGURE.size} bytes"
    _SCALARS: ClassVar = (("sample_rate_hz", U16), ("watchdog_ms", U16))
    sample_rate_hz: int
    watchdog_ms: int

    def _pack(self) -> bytes:
        return _CONFIGURE.pack(self.sample_rate_hz, self.watchdog_ms)

    @classmethod
    def _unpack(cls, payload: bytes) -> Configure | None:
        return cls(*_CONFIGURE.unpack(payload)) if len(payload) == _CONFIGURE.size else None


@dataclass(frozen=True, slots=True)
class HelloAck(_Message):
    """board -> host: answer to HELLO, describing the board (14 + n_valves bytes).

    Payload: major u8, minor u8, host_id u32 (echo), firmware_id u32, n_joints u8,
    n_muscles u8, adc_bits u8, n_valves u8, centre_counts n_valves x u8.
    """

    TYPE: ClassVar[MsgType] = MsgType.HELLO_ACK
    LAYOUT: ClassVar[str] = f"{_HELLO_ACK.size} + n_valves (1..{MAX_JOINTS}) bytes"
    _SCALARS: ClassVar = (("host_id", U32), ("firmware_id", U32), ("n_joints", U8),
                          ("n_muscles", U8), ("adc_bits", U8), ("major", U8), ("minor", U8))
    _ARRAYS: ClassVar = (("centre_counts", U8, 1, MAX_JOINTS),)
    host_id: int
    firmware_id: int
    """Firmware build identifier (e.g. the first 4 bytes of its git hash)."""
    n_joints: int
    n_muscles: int
    adc_bits: int
    centre_counts: tuple[int, ...]
    """Per valve: the DAC count the board drives for 5 V (neutral), also on watchdog trip."""
    major: int = PROTOCOL_VERSION[0]
    minor: int = PROTOCOL_VERSION[1]

    def _pack(self) -> bytes:
        head = _HELLO_ACK.pack(self.major, self.minor, self.host_id, self.firmware_id, self.n_joints,
                               self.n_muscles, self.adc_bits, len(self.centre_counts))
        return head + bytes(self.centre_counts)

    @classmethod
    def _unpack(cls, payload: bytes) -> HelloAck | ForeignVersion | None:
        foreign = _foreign(cls.TYPE, payload)
        if foreign is not None or len(payload) < _HELLO_ACK.size:
            return foreign
        major, minor, host_id, firmware_id, n_joints, n_muscles, adc_bits, n_valves = \
            _HELLO_ACK.unpack_from(payload)
        if not 1 <= n_valves <= MAX_JOINTS or len(payload) != _HELLO_ACK.size + n_valves:
            return None
        return cls(host_id, firmware_id, n_joints, n_muscles, adc_bits,
                   tuple(payload[_HELLO_ACK.size:]), major, minor)


@dataclass(frozen=True, slots=True)
class Sample(_Message):
    """board -> host: one sample of every ADC channel (10 + 2 (pots + pressures) bytes).

    Payload: timestamp_us u32, sample_seq u32, n_pots u8, n_pressures u8,
    pots n_pots x u16, pressures n_pressures x u16.
    """

    TYPE: ClassVar[MsgType] = MsgType.SAMPLE
    LAYOUT: ClassVar[str] = (f"{_SAMPLE_HEAD.size} + 2 (n_pots + n_pressures) bytes, "
                             f"n_pots <= {MAX_JOINTS}, n_pressures <= {MAX_MUSCLES}")
    _SCALARS: ClassVar = (("timestamp_us", U32), ("sample_seq", U32))
    _ARRAYS: ClassVar = (("pots", U16, 0, MAX_JOINTS), ("pressures", U16, 0, MAX_MUSCLES))
    timestamp_us: int
    """Board clock at the start of the conversions [us], wrapping at 2**32 (see :func:`unwrap`)."""
    sample_seq: int
    """Sample counter since HELLO, wrapping at 2**32; a gap means dropped samples."""
    pots: tuple[int, ...]
    """Joint potentiometer ADC counts, joint order (shoulder, elbow)."""
    pressures: tuple[int, ...]
    """Pressure ADC counts (shoulder_A, shoulder_B, elbow_A, elbow_B)."""

    def _pack(self) -> bytes:
        values = self.pots + self.pressures
        return (_SAMPLE_HEAD.pack(self.timestamp_us, self.sample_seq, len(self.pots), len(self.pressures))
                + _U16S[len(values)].pack(*values))

    @classmethod
    def _unpack(cls, payload: bytes) -> Sample | None:
        if len(payload) < _SAMPLE_HEAD.size:
            return None
        timestamp_us, sample_seq, n_pots, n_pressures = _SAMPLE_HEAD.unpack_from(payload)
        if (n_pots > MAX_JOINTS or n_pressures > MAX_MUSCLES
                or len(payload) != _SAMPLE_HEAD.size + 2 * (n_pots + n_pressures)):
            return None
        values = _U16S[n_pots + n_pressures].unpack_from(payload, _SAMPLE_HEAD.size)
        return cls(timestamp_us, sample_seq, values[:n_pots], values[n_pots:])


@dataclass(frozen=True, slots=True)
class Status(_Message):
    """board -> host: flags and u16 counters since boot, wrapping (10 bytes).

    Payload: flags u16, rx_crc_errors u16, rx_frame_errors u16, watchdog_trips u16,
    samples_dropped u16. Sent on every flag change and at least once per second.
    """

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    LAYOUT: ClassVar[str] = f"{_STATUS.size} bytes"
    _SCALARS: ClassVar = (("flags", U16), ("rx_crc_errors", U16), ("rx_frame_errors", U16),
                          ("watchdog_trips", U16), ("samples_dropped", U16))
    flags: StatusFlag
    rx_crc_errors: int
    """Host frames dropped for a CRC mismatch (or too short for a CRC)."""
    rx_frame_errors: int
    """Host frames dropped for COBS, length, too-long or unknown-type errors."""
    watchdog_trips: int
    samples_dropped: int
    """Samples not sent because the transmit buffer was full."""

    def _pack(self) -> bytes:
        return _STATUS.pack(self.flags, self.rx_crc_errors, self.rx_frame_errors, self.watchdog_trips,
                            self.samples_dropped)

    @classmethod
    def _unpack(cls, payload: bytes) -> Status | None:
        if len(payload) != _STATUS.size:
            return None
        flags, *counters = _STATUS.unpack(payload)
        return cls(StatusFlag(flags), *counters)


@dataclass(frozen=True, slots=True)
class Ack(_Message):
    """board -> host: a host frame was accepted. Payload: acked_type u8, acked_seq u8 (2 bytes)."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    LAYOUT: ClassVar[str] = f"{_ACK.size} bytes"
    _SCALARS: ClassVar = (("acked_type", U8), ("acked_seq", U8))
    acked_type: int
    acked_seq: int

    def _pack(self) -> bytes:
        return _ACK.pack(self.acked_type, self.acked_seq)

    @classmethod
    def _unpack(cls, payload: bytes) -> Ack | None:
        return cls(*_ACK.unpack(payload)) if len(payload) == _ACK.size else None


@dataclass(frozen=True, slots=True)
class Nack(_Message):
    """board -> host: a host frame was rejected. Payload: acked_type u8, acked_seq u8, code u8."""

    TYPE: ClassVar[MsgType] = MsgType.NACK
    LAYOUT: ClassVar[str] = f"{_NACK.size} bytes"
    _SCALARS: ClassVar = (("acked_type", U8), ("acked_seq", U8), ("code", U8))
    acked_type: int
    acked_seq: int
    code: int
    """A :class:`NackCode`; codes unknown to this version (newer minor) stay plain ints."""

    def _pack(self) -> bytes:
        return _NACK.pack(self.acked_type, self.acked_seq, self.code)

    @classmethod
    def _unpack(cls, payload: bytes) -> Nack | None:
        if len(payload) != _NACK.size:
            return None
        acked_type, acked_seq, code = _NACK.unpack(payload)
        return cls(acked_type, acked_seq, NackCode(code) if code in _NACK_CODES else code)


_NACK_CODES = frozenset(NackCode)

HostMessage = Hello | SetValves | Heartbeat | Configure
BoardMessage = HelloAck | Sample | Status | Ack | Nack
Message = HostMessage | BoardMessage

_CLASSES: tuple[type[Message], ...] = (Hello, SetValves, Heartbeat, Configure,
                                       HelloAck, Sample, Status, Ack, Nack)
_TABLES: dict[Direction | None, dict[int, type[Message]]] = {
    None: {cls.TYPE: cls for cls in _CLASSES},
    **{d: {cls.TYPE: cls for cls in _CLASSES if direction_of(cls.TYPE) is d} for d in Direction},
}


# --- frames -------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Frame:
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    msg: Message | ForeignVersion


def encode(msg: Message, seq: int) -> bytes:
    """Build the wire frame of ``msg`` with sequence number ``seq`` (0..255), delimiter included."""
    if not isinstance(msg, _CLASSES):
        raise EncodeError(f"cannot encode {type(msg).__name__}: not a protocol message")
    _check_uint("frame", "seq", seq, U8)
    body = bytes((msg.TYPE, seq)) + msg._pack()
    return cobs_encode(body + crc16_ccitt(body).to_bytes(CRC_SIZE, "little")) + DELIMITER



def decode(frame: bytes, direction: Direction | None = None) -> Frame:
    """Parse one frame (as from :func:`encode`; the trailing delimiter is optional).

    With ``direction``, types sent the other way are rejected as unknown.
    Raises a :class:`FrameError` subclass (COBS, CRC, too long, unknown type, bad length).
    """
    if frame.endswith(DELIMITER):
        frame = frame[:-1]
    if len(frame) > MAX_ENCODED:
        raise FrameTooLongError()
    return _parse(cobs_decode(frame), _TABLES[direction])


def _parse(raw: bytes, table: dict[int, type[Message]]) -> Frame:
    n = len(raw)
    if n < HEADER_SIZE + CRC_SIZE:
        raise CrcError(f"frame of {n} bytes is too short for header and CRC (4 bytes)")
    body = raw[:-CRC_SIZE]
    got = raw[-2] | raw[-1] << 8
    want = binascii.crc_hqx(body, CRC_INIT)
    if got != want:
        raise CrcError(f"CRC 0x{got:04x} received, 0x{want:04x} computed over {n - CRC_SIZE} bytes")
    type_id, seq = raw[0], raw[1]
    cls = table.get(type_id)
    if cls is None:
        why = "message type not sent this way" if type_id in _TABLES[None] else "unknown message type"
        raise UnknownTypeError(type_id, seq, why)
    msg = cls._unpack(body[HEADER_SIZE:])
    if msg is None:
        raise BadLengthError(type_id, seq, n - HEADER_SIZE - CRC_SIZE, cls.LAYOUT)
    return Frame(seq, msg)


@dataclass(frozen=True, slots=True)
class DecoderStats:
    """Counters of a :class:`FrameDecoder` since construction (a snapshot)."""

    frames_good: int = 0
    """Frames decoded (including :class:`ForeignVersion` frames)."""
    crc_errors: int = 0
    cobs_errors: int = 0
    too_long: int = 0
    unknown_type: int = 0
    """Valid frames of an unknown type or of the other direction (ignored)."""
    bad_length: int = 0
    resyncs: int = 0
    """Times a CRC-valid frame followed corrupt input (CRC, COBS or too-long errors)."""
    seq_gaps: int = 0
    """Sequence numbers skipped between consecutive CRC-valid frames (lost frames, mod 256)."""
    bytes_in: int = 0
    bytes_dropped: int = 0
    """Bytes of rejected frames, their delimiters included."""

    @property
    def errors(self) -> int:
        """All rejected frames."""
        return self.crc_errors + self.cobs_errors + self.too_long + self.unknown_type + self.bad_length


Decoded = Frame | FrameError
"""An item returned by :meth:`FrameDecoder.feed`: a frame, or the error that rejected one."""


class FrameDecoder:
    """Streaming decoder: bytes in, frames and errors out; never raises on bad input.

    Every delimiter returns the decoder to the state of a fresh one (apart from its counters),
    so a corrupt stretch costs the frames it touches and nothing after the next 0x00.
    """

    __slots__ = ("_table", "_buf", "_discarding", "_corrupt", "_last_seq", "_good", "_crc", "_cobs",
                 "_too_long", "_unknown", "_bad_length", "_resyncs", "_seq_gaps", "_bytes_in",
                 "_dropped")

    def __init__(self, direction: Direction | None = None) -> None:
        """``direction``: accept only messages travelling this way (None: every known type)."""
        self._table = _TABLES[direction]
        self._buf = bytearray()
        self._discarding = False
        self._corrupt = False
        self._last_seq: int | None = None
        self._good = self._crc = self._cobs = self._too_long = self._unknown = self._bad_length = 0
        self._resyncs = self._seq_gaps = self._bytes_in = self._dropped = 0

    @property
    def stats(self) -> DecoderStats:
        """Snapshot of the counters."""
        return DecoderStats(self._good, self._crc, self._cobs, self._too_long, self._unknown,
                            self._bad_length, self._resyncs, self._seq_gaps, self._bytes_in, self._dropped)

    @property
    def pending(self) -> int:
        """Bytes buffered of a frame whose delimiter has not arrived yet [bytes]."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget the partial frame and the last sequence number (e.g. after a reconnect); keep counters."""
        self._buf.clear()
        self._discarding = False
        self._last_seq = None

    def feed(self, data: bytes) -> list[Decoded]:
        """Consume received bytes; return the frames completed by them, and rejected frames' errors."""
        self._bytes_in += len(data)
        out: list[Decoded] = []
        *complete, tail = data.split(DELIMITER)
        if complete:
            if self._discarding:
                self._dropped += len(complete[0]) + 1
                self._discarding = False
                complete[0] = b""
            elif self._buf:
                complete[0] = bytes(self._buf) + complete[0]
                self._buf.clear()
            for segment in complete:
                if segment:
                    self._segment(segment, out)
        if tail:
            self._pending(tail, out)
        return out

    def _pending(self, tail: bytes, out: list[Decoded]) -> None:
        if self._discarding:
            self._dropped += len(tail)
            return
        self._buf += tail
        if len(self._buf) > MAX_ENCODED:
            self._dropped += len(self._buf)
            self._buf.clear()
            self._discarding = True
            self._too_long += 1
            self._corrupt = True
            out.append(FrameTooLongError())

    def _segment(self, segment: bytes, out: list[Decoded]) -> None:
        seq = None
        try:
            if len(segment) > MAX_ENCODED:
                raise FrameTooLongError()
            frame = _parse(cobs_decode(segment), self._table)
        except CrcError as exc:
            self._crc += 1
            error: FrameError = exc
        except CobsError as exc:
            self._cobs += 1
            error = exc
        except FrameTooLongError as exc:
            self._too_long += 1
            error = exc
        except UnknownTypeError as exc:
            self._unknown += 1
            error, seq = exc, exc.seq
        except BadLengthError as exc:
            self._bad_length += 1
            error, seq = exc, exc.seq
        else:
            self._good += 1
            self._valid(frame.seq)
            out.append(frame)
            return
        self._dropped += len(segment) + 1
        if seq is None:
            self._corrupt = True
        else:
            self._valid(seq)
        out.append(error)

    def _valid(self, seq: int) -> None:
        if self._last_seq is not None:
            self._seq_gaps += (seq - self._last_seq - 1) & U8
        self._last_seq = seq
        if self._corrupt:
            self._resyncs += 1
            self._corrupt = False


# --- helpers for the driver ---------------------------------------------------------------------

def unwrap(previous: int, raw: int, bits: int = 32) -> int:
    """Unwrap a counter of ``bits`` bits: the value congruent to ``raw`` nearest ``previous``.

    ``previous`` is the last unwrapped value (e.g. a SAMPLE ``timestamp_us``, which wraps every
    71.6 min); steps of less than half the range in either direction are recovered.
    """
    span = 1 << bits
    delta = (raw - previous) % span
    return previous + (delta - span if delta >= span >> 1 else delta)


def sample_frame_size(n_pots: int = 2, n_pressures: int = 4) -> int:
    """Bytes on the wire of one SAMPLE frame (default: the rig's 2 pots, 4 pressures) [bytes]."""
    return len(encode(Sample(0, 0, (0,) * n_pots, (0,) * n_pressures), 0))


def max_sample_rate(baudrate: int, n_pots: int = 2, n_pressures: int = 4,
                    load: float = LINK_LOAD_LIMIT) -> float:
    """Highest SAMPLE rate that uses at most ``load`` of a UART link at ``baudrate`` (8N1) [Hz]."""
    return load * baudrate / BITS_PER_BYTE / sample_frame_size(n_pots, n_pressures)


@dataclass(frozen=True)
class LinkParams:
    """Serial link settings the host requests with CONFIGURE (built from the valve driver's ``serial.*``
    parameters and its ``sample_rate``; no YAML section of its own)."""

    baudrate: int = param(115200, "UART baud rate (8N1)", unit="baud", lo=9600, hi=2_000_000)
    sample_rate_hz: int = param(100, "board sample rate requested with CONFIGURE", unit="Hz",
                                lo=1, hi=1000)
    watchdog_timeout: float = param(0.2, "board watchdog: centre the valves after this long "
                                         "without a valid host frame", unit="s", lo=0.01, hi=5.0)

    def validate(self) -> None:
        """The rig's SAMPLE stream must fit in :data:`LINK_LOAD_LIMIT` of the link."""
        limit = max_sample_rate(self.baudrate)
        if self.sample_rate_hz > limit:
            raise ConfigError("sample_rate_hz", f"{self.sample_rate_hz} Hz needs more than "
                              f"{LINK_LOAD_LIMIT:.0%} of {self.baudrate} baud "
                              f"({sample_frame_size()} bytes per SAMPLE); at most {limit:.0f} Hz")

    def configure(self) -> Configure:
        """The CONFIGURE message for these settings (watchdog rounded to whole ms)."""
        return Configure(self.sample_rate_hz, round(self.watchdog_timeout * 1000))
