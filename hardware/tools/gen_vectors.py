"""Regenerate hardware/protocol_vectors.json from ufsmm_sim.rig.protocol.

The frame vectors are produced by the Python codec, so they pin the wire format against
regressions on either side (C and Python) rather than prove it; the independent anchors are
the CRC check value of "123456789" (0x29B1, the published CRC-16/CCITT-FALSE check) and the
COBS examples of Cheshire & Baker / Wikipedia, which both tests also check.

Usage: python hardware/tools/gen_vectors.py > hardware/protocol_vectors.json
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from ufsmm_sim.rig import protocol as p  # noqa: E402


def main() -> None:
    crc = [
        {"data_hex": b"123456789".hex(), "crc": 0x29B1, "note": "published check value"},
        {"data_hex": "", "crc": 0xFFFF, "note": "init value"},
        {"data_hex": "0201", "crc": p.crc16(b"\x02\x01")},
    ]
    cobs_cases = [
        ("00", "0101"),
        ("0000", "010101"),
        ("001100", "01021101"),
        ("00110000", "0102110101"),
        ("11220033", "0311220233"),
        ("11223344", "0511223344"),
        ("11000000", "02110101" + "01"),
        ("", "01"),
        (bytes(range(1, 255)).hex(), "ff" + bytes(range(1, 255)).hex()),
        (bytes(range(0, 255)).hex(), "01ff" + bytes(range(1, 255)).hex()),
        (bytes(range(1, 256)).hex(), "ff" + bytes(range(1, 255)).hex() + "02ff"),
    ]
    cobs = []
    for dec, enc in cobs_cases:
        got = p.cobs_encode(bytes.fromhex(dec)).hex()
        assert got == enc, (dec, got, enc)
        cobs.append({"decoded_hex": dec, "encoded_hex": got})

    hello = p.Hello(1, (1, 0, 0), 4, 3000, 8000, 20000, 200, 1, 5000).pack()
    status = p.Status(
        (1500, -1500, 0, 20), (12, 12, 0, 0), p.FAULT_RESET | p.FLAG_CLAMPED, True, 123456, 3, 17
    ).pack()
    frames_spec = [
        ("hello_req", p.HELLO_REQ, 0, b""),
        ("arm", p.ARM, 1, b""),
        ("disarm", p.DISARM, 2, b""),
        ("set_currents_zero", p.SET_CURRENTS, 3, p.pack_currents([0, 0, 0, 0])),
        ("set_currents_mixed", p.SET_CURRENTS, 4, p.pack_currents([1500, -1500, 256, -1])),
        ("set_currents_limits", p.SET_CURRENTS, 255, p.pack_currents([32767, -32768, 3000, -3000])),
        ("get_status", p.GET_STATUS, 5, b""),
        ("clear_fault", p.CLEAR_FAULT, 0, b""),
        ("hello", p.HELLO, 0, hello),
        ("ack_ok", p.ACK, 4, p.Ack(p.SET_CURRENTS, p.ACK_OK, 1000).pack()),
        ("ack_clamped", p.ACK, 255, p.Ack(p.SET_CURRENTS, p.ACK_CLAMPED, 0x01020304).pack()),
        ("status", p.STATUS, 5, status),
        # the longest frame: 32 payload bytes (zeros included) -> 36 raw, 37 encoded + 0x00
        ("longest", 0x42, 200, bytes(range(32))),
    ]
    frames = [
        {
            "name": n,
            "type": t,
            "seq": s,
            "payload_hex": pl.hex(),
            "frame_hex": p.encode_frame(t, s, pl).hex(),
        }
        for n, t, s, pl in frames_spec
    ]
    assert len(bytes.fromhex(frames[-1]["frame_hex"])) == p.MAX_ENCODED + 1 == 38
    raw33 = bytes([0x42, 201]) + bytes(range(1, 34))
    one_too_long = p.cobs_encode(raw33 + struct.pack("<H", p.crc16(raw33))) + b"\x00"
    assert len(one_too_long) == 39
    good = bytes.fromhex(frames[4]["frame_hex"])
    bad_crc = bytearray(good)
    bad_crc[3] ^= 0x01
    invalid = [
        {"name": "crc_flipped_bit", "frame_hex": bytes(bad_crc).hex(), "error": "crc"},
        {"name": "truncated", "frame_hex": good[:-4].hex() + "00", "error": "cobs"},
        {"name": "too_short", "frame_hex": "03020100", "error": "short"},
        {"name": "empty", "frame_hex": "00", "error": "empty"},
        {"name": "cobs_overrun", "frame_hex": "0a0102", "error": "cobs"},
        {"name": "too_long", "frame_hex": "ff" * 40 + "00", "error": "too_long"},
        # one byte past the longest frame: a 33-byte payload with a valid CRC and valid COBS
        # (38 encoded bytes) is still dropped, by length
        {"name": "one_byte_too_long", "frame_hex": one_too_long.hex(), "error": "too_long"},
    ]
    doc = {
        "description": "Golden vectors of hardware/PROTOCOL.md. frame_hex includes the 0x00 "
        "delimiter. Checked by tests/test_rig_protocol.py and hardware/firmware/test/"
        "test_protocol.c. Regenerate: python hardware/tools/gen_vectors.py",
        "protocol_version": p.PROTOCOL_VERSION,
        "crc16": crc,
        "cobs": cobs,
        "frames": frames,
        "invalid": invalid,
    }
    json.dump(doc, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
