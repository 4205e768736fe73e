"""PROTOCOL.md's reply rules ("Replies"), written from the document alone: the oracle the
firmware's replies are checked against in tests/test_rig_firmware.py."""

from __future__ import annotations

from ufsmm_sim.rig import protocol as p

# request type -> the payload length it must carry (HELLO_REQ: any, ignored)
PAYLOAD_LEN = {
    p.ARM: 0,
    p.DISARM: 0,
    p.SET_CURRENTS: 8,
    p.GET_STATUS: 0,
    p.CLEAR_FAULT: 0,
}


def expected_reply(msg_type: int, payload_len: int, *, latched: bool, armed: bool):
    """``(reply type, ACK code or None)`` the board owes a valid frame; first rule wins."""
    if msg_type != p.HELLO_REQ and msg_type not in PAYLOAD_LEN:
        return p.ACK, p.ACK_UNKNOWN_TYPE
    if msg_type == p.HELLO_REQ:
        return p.HELLO, None
    if payload_len != PAYLOAD_LEN[msg_type]:
        return p.ACK, p.ACK_BAD_LENGTH
    if msg_type == p.GET_STATUS:
        return p.STATUS, None
    if msg_type in (p.DISARM, p.CLEAR_FAULT):
        return p.ACK, p.ACK_OK
    if latched:
        return p.ACK, p.ACK_FAULT_LATCHED
    if msg_type == p.SET_CURRENTS and not armed:
        return p.ACK, p.ACK_NOT_ARMED
    return p.ACK, p.ACK_OK
