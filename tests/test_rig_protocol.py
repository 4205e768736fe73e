"""Wire protocol (hardware/PROTOCOL.md): the Python codec and the firmware's C codec against
the same golden vectors, hardware/protocol_vectors.json."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ufsmm_sim.rig import protocol as p

ROOT = Path(__file__).resolve().parents[1]
VECTORS = json.loads((ROOT / "hardware" / "protocol_vectors.json").read_text())


def test_crc16_check_value():
    # The published check value of CRC-16/CCITT-FALSE: an anchor independent of our code.
    assert p.crc16(b"123456789") == 0x29B1


@pytest.mark.parametrize("v", VECTORS["crc16"], ids=lambda v: v["data_hex"][:12] or "empty")
def test_crc16_vectors(v):
    assert p.crc16(bytes.fromhex(v["data_hex"])) == v["crc"]


@pytest.mark.parametrize("v", VECTORS["cobs"], ids=lambda v: v["decoded_hex"][:12] or "empty")
def test_cobs_vectors(v):
    dec, enc = bytes.fromhex(v["decoded_hex"]), bytes.fromhex(v["encoded_hex"])
    assert p.cobs_encode(dec) == enc
    assert p.cobs_decode(enc) == dec
    assert 0 not in enc


@pytest.mark.parametrize("v", VECTORS["frames"], ids=lambda v: v["name"])
def test_frame_vectors(v):
    payload = bytes.fromhex(v["payload_hex"])
    frame = bytes.fromhex(v["frame_hex"])
    assert p.encode_frame(v["type"], v["seq"], payload) == frame
    assert p.decode_frame(frame) == p.Message(v["type"], v["seq"], payload)


@pytest.mark.parametrize("v", VECTORS["invalid"], ids=lambda v: v["name"])
def test_invalid_vectors(v):
    with pytest.raises(p.ProtocolError) as info:
        p.decode_frame(bytes.fromhex(v["frame_hex"]))
    assert info.value.kind == v["error"]


def test_payload_roundtrips():
    by_name = {v["name"]: v for v in VECTORS["frames"]}
    hello = p.Hello.unpack(bytes.fromhex(by_name["hello"]["payload_hex"]))
    assert (hello.n_coils, hello.coil_limit_mA, hello.total_limit_mA) == (4, 3000, 8000)
    assert hello.pack().hex() == by_name["hello"]["payload_hex"]
    st = p.Status.unpack(bytes.fromhex(by_name["status"]["payload_hex"]))
    assert st.measured_mA == (1500, -1500, 0, 20) and st.armed
    assert p.fault_names(st.faults) == ["RESET", "CLAMPED"]
    cur = p.unpack_currents(bytes.fromhex(by_name["set_currents_mixed"]["payload_hex"]))
    assert cur == (1500, -1500, 256, -1)
    with pytest.raises(p.ProtocolError):
        p.Status.unpack(b"\x00" * 5)


def test_frame_reader_resyncs_after_garbage():
    r = p.FrameReader()
    good = p.encode_frame(p.ARM, 7)
    msgs = r.feed(b"\x13\x37garbage\x00" + good[:3])
    assert msgs == [] and r.bad_frames == 1
    msgs = r.feed(good[3:] + b"\x00\x00" + b"\xff" * 100 + b"\x00" + good)
    assert [m.seq for m in msgs] == [7, 7]
    assert r.bad_frames == 2  # the 100-byte run; empty frames between delimiters are idle


def test_c_codec_passes_the_same_vectors():
    """hardware/firmware/src/protocol.c (linked into the firmware) built with host gcc."""
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("host C unit test needs gcc and make (apt: build-essential)")
    out = subprocess.run(
        ["make", "-s", "-C", str(ROOT / "hardware" / "firmware"), "test"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 failures" in out.stdout
