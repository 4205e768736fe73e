"""A minimal, synchronous protocol client for tests: sends exactly the frames a test asks
for (no heartbeat), so tests can be silent, corrupt frames, or poll."""

from __future__ import annotations

import time

import serial

from ufsmm_sim.rig import protocol as p


class RawLink:
    def __init__(self, port: str) -> None:
        self.ser = serial.serial_for_url(port, baudrate=115200, timeout=0.01)
        self.ser.reset_input_buffer()
        self.reader = p.FrameReader()
        self.seq = 0
        self.unsolicited: list[p.Message] = []

    def close(self) -> None:
        self.ser.close()

    def write(self, data: bytes) -> None:
        self.ser.write(data)

    def request(
        self, msg_type: int, payload: bytes = b"", timeout_s: float = 0.5
    ) -> p.Message | None:
        self.seq = self.seq % 255 + 1
        self.write(p.encode_frame(msg_type, self.seq, payload))
        return self.wait(self.seq, timeout_s)

    def wait(self, seq: int, timeout_s: float) -> p.Message | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.reader.feed(self.ser.read(max(1, self.ser.in_waiting))):
                if (
                    m.seq == seq
                    and m.type != p.HELLO
                    or (m.type == p.HELLO and seq != 0 and m.seq == seq)
                ):
                    return m
                self.unsolicited.append(m)
        return None

    def collect(self, timeout_s: float) -> list[p.Message]:
        """Every message that arrives within ``timeout_s`` (none is matched or dropped)."""
        out: list[p.Message] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            out += self.reader.feed(self.ser.read(max(1, self.ser.in_waiting)))
        return out

    def ack(self, msg_type: int, payload: bytes = b"") -> p.Ack:
        m = self.request(msg_type, payload)
        assert m is not None and m.type == p.ACK, f"no ACK to {p.MSG_NAMES[msg_type]}"
        return p.Ack.unpack(m.payload)

    def status(self) -> p.Status:
        m = self.request(p.GET_STATUS)
        assert m is not None and m.type == p.STATUS, "no STATUS"
        return p.Status.unpack(m.payload)

    def set(self, mA) -> p.Ack:
        return self.ack(p.SET_CURRENTS, p.pack_currents(mA))

    def clear_and_arm(self) -> None:
        assert self.ack(p.CLEAR_FAULT).code == p.ACK_OK
        assert self.ack(p.ARM).code == p.ACK_OK
