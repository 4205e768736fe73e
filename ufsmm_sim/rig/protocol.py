"""The ufsmm coil-driver wire protocol (``hardware/PROTOCOL.md``) in pure Python.

A frame on the wire is ``COBS(type, seq, payload..., crc16_le) + b"\\x00"``; the CRC is
CRC-16/CCITT-FALSE over ``type, seq, payload``. Currents travel as signed integer mA.
The C implementation shared by the firmware and its host unit test is
``hardware/firmware/src/protocol.c``; both are checked against
``hardware/protocol_vectors.json``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 32
MAX_RAW = 2 + MAX_PAYLOAD + 2
"""Longest decoded frame, bytes: type, seq, 32 payload bytes, CRC."""
MAX_ENCODED = MAX_RAW + 1
"""Longest COBS-encoded frame without its 0x00 delimiter (37 bytes): COBS adds exactly one
byte to a block of fewer than 255 bytes. On the wire, with the delimiter, 38 bytes."""

# Message types (host -> board below 0x80, board -> host from 0x80).
HELLO_REQ = 0x01
ARM = 0x02
DISARM = 0x03
SET_CURRENTS = 0x04
GET_STATUS = 0x05
CLEAR_FAULT = 0x06
HELLO = 0x81
ACK = 0x82
STATUS = 0x85

MSG_NAMES = {
    HELLO_REQ: "HELLO_REQ",
    ARM: "ARM",
    DISARM: "DISARM",
    SET_CURRENTS: "SET_CURRENTS",
    GET_STATUS: "GET_STATUS",
    CLEAR_FAULT: "CLEAR_FAULT",
    HELLO: "HELLO",
    ACK: "ACK",
    STATUS: "STATUS",
}

# ACK codes.
ACK_OK = 0
ACK_CLAMPED = 1
ACK_NOT_ARMED = 2
ACK_FAULT_LATCHED = 3
ACK_BAD_LENGTH = 4
ACK_UNKNOWN_TYPE = 5
ACK_NAMES = {
    ACK_OK: "OK",
    ACK_CLAMPED: "CLAMPED",
    ACK_NOT_ARMED: "NOT_ARMED",
    ACK_FAULT_LATCHED: "FAULT_LATCHED",
    ACK_BAD_LENGTH: "BAD_LENGTH",
    ACK_UNKNOWN_TYPE: "UNKNOWN_TYPE",
}

# Fault bits; the low byte latches (disarms, refuses ARM until CLEAR_FAULT).
FAULT_WATCHDOG = 1 << 0
FAULT_RESET = 1 << 1
FAULT_HW_WDT = 1 << 2
FAULT_BROWNOUT = 1 << 3
FAULT_I2T = 1 << 4
FLAG_CLAMPED = 1 << 8
FLAG_BAD_FRAME = 1 << 9
FAULT_LATCH_MASK = 0x00FF
FAULT_NAMES = {
    FAULT_WATCHDOG: "WATCHDOG",
    FAULT_RESET: "RESET",
    FAULT_HW_WDT: "HW_WDT",
    FAULT_BROWNOUT: "BROWNOUT",
    FAULT_I2T: "I2T",
    FLAG_CLAMPED: "CLAMPED",
    FLAG_BAD_FRAME: "BAD_FRAME",
}


class ProtocolError(ValueError):
    """A frame that fails COBS, length or CRC checks, or a payload of the wrong size.

    ``kind`` is one of ``"empty"``, ``"cobs"``, ``"short"``, ``"crc"``, ``"too_long"``,
    ``"payload"`` (the classes of ``protocol_vectors.json``'s invalid frames).
    """

    def __init__(self, message: str, kind: str = "payload") -> None:
        super().__init__(message)
        self.kind = kind


def fault_names(bits: int) -> list[str]:
    """Names of the set bits of a STATUS ``faults`` word (unknown bits as ``BITn``)."""
    out = []
    for b in range(16):
        if bits & (1 << b):
            out.append(FAULT_NAMES.get(1 << b, f"BIT{b}"))
    return out


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing; the result contains no 0x00 (delimiter not added)."""
    out = bytearray(b"\x00")
    code_idx, code = 0, 1
    for i, byte in enumerate(data):
        if byte == 0:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
        else:
            out.append(byte)
            code += 1
            # A full block (254 data bytes) closes; a new one opens only if data follows,
            # which gives the canonical encoding (no trailing 0x01 after a final full block).
            if code == 0xFF and i + 1 < len(data):
                out[code_idx] = code
                code_idx, code = len(out), 1
                out.append(0)
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode` (input without delimiter); ProtocolError if malformed."""
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        i += 1
        if code == 0:
            raise ProtocolError("COBS: zero byte inside a frame", "cobs")
        block = data[i : i + code - 1]
        if len(block) != code - 1 or 0 in block:
            raise ProtocolError("COBS: truncated block", "cobs")
        out += block
        i += code - 1
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


@dataclass(frozen=True)
class Message:
    """One decoded frame: message ``type``, sequence number ``seq`` (0-255), raw ``payload``."""

    type: int
    seq: int
    payload: bytes = b""

    @property
    def name(self) -> str:
        return MSG_NAMES.get(self.type, f"0x{self.type:02X}")


def encode_frame(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """Full wire frame for one message, including the trailing 0x00 delimiter."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    raw = bytes([msg_type & 0xFF, seq & 0xFF]) + bytes(payload)
    raw += struct.pack("<H", crc16(raw))
    return cobs_encode(raw) + b"\x00"


def decode_frame(encoded: bytes) -> Message:
    """Decode one frame given with or without its trailing delimiter."""
    if encoded.endswith(b"\x00"):
        encoded = encoded[:-1]
    if not encoded:
        raise ProtocolError("empty frame", "empty")
    if len(encoded) > MAX_ENCODED:
        raise ProtocolError(
            f"frame of {len(encoded)} encoded bytes is too long (at most {MAX_ENCODED})",
            "too_long",
        )
    raw = cobs_decode(encoded)
    if len(raw) < 4:
        raise ProtocolError(f"frame of {len(raw)} bytes is shorter than header + CRC", "short")
    (crc,) = struct.unpack("<H", raw[-2:])
    if crc16(raw[:-2]) != crc:
        raise ProtocolError("CRC mismatch", "crc")
    return Message(raw[0], raw[1], raw[2:-2])


class FrameReader:
    """Incremental decoder: feed bytes, get complete messages; bad frames are counted.

    Like the firmware, it buffers at most ``MAX_ENCODED`` bytes of a frame; a longer run
    before the next delimiter is one bad frame ("too_long").
    """

    def __init__(self, max_len: int = MAX_ENCODED) -> None:
        self._buf = bytearray()
        self._max_len = max_len
        self._overflow = False
        self.bad_frames = 0
        self.last_error: str | None = None

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        for byte in data:
            if byte != 0:
                if len(self._buf) < self._max_len:
                    self._buf.append(byte)
                else:
                    self._overflow = True
                continue
            if self._overflow:
                self.bad_frames += 1
                self.last_error = "frame too long"
            elif self._buf:
                try:
                    out.append(decode_frame(bytes(self._buf)))
                except ProtocolError as exc:
                    self.bad_frames += 1
                    self.last_error = str(exc)
            self._buf.clear()
            self._overflow = False
        return out


# ---- payloads ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Hello:
    """Board identity and the limits it enforces (SI-free: integers as on the wire)."""

    protocol_version: int
    firmware_version: tuple[int, int, int]
    n_coils: int
    coil_limit_mA: int
    total_limit_mA: int
    slew_mA_per_s: int
    watchdog_ms: int
    reset_cause: int
    pwm_fullscale_mA: int

    FORMAT = "<BBBBBHHIHBH"

    @classmethod
    def unpack(cls, payload: bytes) -> Hello:
        _check_len("HELLO", payload, struct.calcsize(cls.FORMAT))
        v = struct.unpack(cls.FORMAT, payload)
        return cls(v[0], (v[1], v[2], v[3]), *v[4:])

    def pack(self) -> bytes:
        return struct.pack(
            self.FORMAT,
            self.protocol_version,
            *self.firmware_version,
            self.n_coils,
            self.coil_limit_mA,
            self.total_limit_mA,
            self.slew_mA_per_s,
            self.watchdog_ms,
            self.reset_cause,
            self.pwm_fullscale_mA,
        )


@dataclass(frozen=True)
class Ack:
    acked_type: int
    code: int
    uptime_ms: int

    FORMAT = "<BBI"

    @classmethod
    def unpack(cls, payload: bytes) -> Ack:
        _check_len("ACK", payload, struct.calcsize(cls.FORMAT))
        return cls(*struct.unpack(cls.FORMAT, payload))

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, self.acked_type, self.code, self.uptime_ms)

    @property
    def code_name(self) -> str:
        return ACK_NAMES.get(self.code, str(self.code))


@dataclass(frozen=True)
class Status:
    """Board status. ``measured_mA`` is the applied (slew-limited) setpoint, see PROTOCOL.md."""

    measured_mA: tuple[int, int, int, int]
    i2t_permille: tuple[int, int, int, int]
    faults: int
    armed: bool
    uptime_ms: int
    bad_frames: int
    cmd_age_ms: int

    FORMAT = "<4h4HHBIHH"

    @classmethod
    def unpack(cls, payload: bytes) -> Status:
        _check_len("STATUS", payload, struct.calcsize(cls.FORMAT))
        v = struct.unpack(cls.FORMAT, payload)
        return cls(tuple(v[0:4]), tuple(v[4:8]), v[8], bool(v[9]), v[10], v[11], v[12])

    def pack(self) -> bytes:
        return struct.pack(
            self.FORMAT,
            *self.measured_mA,
            *self.i2t_permille,
            self.faults,
            int(self.armed),
            self.uptime_ms,
            self.bad_frames,
            self.cmd_age_ms,
        )

    @property
    def latched(self) -> int:
        return self.faults & FAULT_LATCH_MASK


def round_half_away(x: float) -> int:
    """Nearest integer, halves away from zero (2.5 -> 3, -0.5 -> -1), the host's rule for
    every A -> integer conversion (PROTOCOL.md, "Host-side rounding").

    Python's ``round`` and NumPy's ``round`` send halves to the even neighbour (0.5 -> 0,
    1.5 -> 2), which makes equal steps of current unequal steps of command. Exact for every
    float: ``a - floor(a)`` loses nothing (``floor(a + 0.5)`` would round 0.49999999999999994
    up).
    """
    if not math.isfinite(x):
        raise ValueError(f"cannot round {x} to an integer")
    a = abs(x)
    n = math.floor(a)
    if a - n >= 0.5:
        n += 1
    return int(-n if x < 0 else n)


def amps_to_mA(currents_A) -> tuple[int, ...]:
    """Coil currents, A -> integer mA for SET_CURRENTS (nearest mA, halves away from zero)."""
    return tuple(round_half_away(float(a) * 1000.0) for a in currents_A)


def pack_currents(currents_mA) -> bytes:
    """SET_CURRENTS payload: four little-endian int16 mA (order +x, -x, +y, -y)."""
    vals = [int(v) for v in currents_mA]
    if len(vals) != 4:
        raise ValueError(f"need 4 currents, got {len(vals)}")
    for v in vals:
        if not -32768 <= v <= 32767:
            raise ValueError(f"current {v} mA does not fit int16")
    return struct.pack("<4h", *vals)


def unpack_currents(payload: bytes) -> tuple[int, int, int, int]:
    _check_len("SET_CURRENTS", payload, 8)
    return struct.unpack("<4h", payload)


def _check_len(what: str, payload: bytes, n: int) -> None:
    if len(payload) != n:
        raise ProtocolError(f"{what} payload is {len(payload)} bytes, expected {n}")
