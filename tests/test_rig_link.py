"""The host driver's link to the real firmware (ATmega2560 ELF in simavr): ``socket://``
through a TCP bridge (a serial-to-network adapter), a slow link, ``spy://``, a successful
reconnect after a dropped connection and after a replugged board, the order of the last
frames (nothing after DISARM), and sequence numbers. Skipped, naming what is missing,
without avr-gcc/simavr.

Board-side facts are read from the board's own STATUS (its clock, its counters), so the
checks do not depend on host timing; the host side is checked through the driver's frame
log (``csv_log``), which records every frame written in write order.
"""

from __future__ import annotations

import csv
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tests.rig.bridge import PtyBridge
from ufsmm_sim.errors import SafetyError
from ufsmm_sim.rig import protocol as p
from ufsmm_sim.rig.emulator import FirmwareEmulator, missing_tools

MISSING = missing_tools()
# the emulated firmware is one of the brief's heavy parts: slow lane (CI runs it)
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)),
]


@pytest.fixture
def emu():
    e = FirmwareEmulator()
    e.start()
    yield e
    e.stop()


def tx_rows(log_path: Path) -> list[dict]:
    with open(log_path, newline="") as f:
        return [r for r in csv.DictReader(f) if r["dir"] == "tx"]


def wait_board_ms(drv, ms: int) -> p.Status:
    """Wait until ``ms`` of the board's own time have passed (the emulator may lag the
    wall clock on a loaded host; the board's clock is what its watchdog counts)."""
    t0 = drv.get_status().uptime_ms
    deadline = time.monotonic() + 20 * ms / 1000 + 5
    while time.monotonic() < deadline:
        st = drv.get_status()
        if st.uptime_ms - t0 >= ms:
            return st
        time.sleep(0.01)
    raise AssertionError(f"board clock did not advance {ms} ms")


def test_socket_url_drives_the_board_through_a_tcp_bridge(emu):
    from ufsmm_sim.rig.backend import RigBackend

    with PtyBridge(emu.port) as bridge, RigBackend(bridge.url) as rig:
        want = np.array([0.8, 0.0, -0.3, 0.1])
        rig.set_currents(want)
        wait_board_ms(rig.driver, 200)  # > 0.8 A / 20 A/s = 40 ms of ramp
        np.testing.assert_allclose(rig.state().currents_A, want, atol=1e-9)
        wait_board_ms(rig.driver, 500)  # the heartbeat alone keeps the watchdog fed
        st = rig.driver.get_status()
        assert st.faults == 0 and st.armed and bridge.connections == 1


def test_slow_link_keeps_driving(emu, tmp_path):
    """60 ms each way (120 ms round trip: a slow USB-serial adapter or a loaded host) is
    slower than any single reply timeout the first driver used (40 ms for a heartbeat)
    and still well inside the board's 200 ms watchdog: heartbeats sent every 20 ms arrive
    every 20 ms. The link must stay up, with no reconnect and no board fault."""
    from ufsmm_sim.rig.backend import RigBackend

    with PtyBridge(emu.port, delay_s=0.06) as bridge:
        rig = RigBackend(bridge.url, csv_log=tmp_path / "frames.csv")
        try:
            want = np.array([0.0, 1.2, 0.0, 0.4])
            rig.set_currents(want)
            wait_board_ms(rig.driver, 1500)
            np.testing.assert_allclose(rig.state().currents_A, want, atol=1e-9)
            st = rig.driver.get_status()
            assert st.faults == 0 and st.armed
            drv = rig.driver
            assert drv.reconnects == 0 and drv.heartbeats_sent >= 40
            assert drv.heartbeat_acks >= drv.heartbeats_sent - 10  # the last ones in flight
        finally:
            rig.close()
        assert bridge.connections == 1


@pytest.mark.parametrize("delay_s", [0.008, 0.06])
@pytest.mark.parametrize("how", ["close", "disarm"])
def test_nothing_is_sent_after_disarm(emu, tmp_path, how, delay_s):
    """While DISARM waits for its ACK (16 or 120 ms on these links) the first driver's
    heartbeat kept sending SET_CURRENTS: close() cleared the armed flag only after the reply,
    and a heartbeat past its armed check could follow disarm()'s DISARM. Now DISARM is the
    last frame until the next ARM, in every attempt.

    The bridge is a thread of this test process: on an overloaded machine it can stall for
    more than the board's 200 ms watchdog, which then trips although the driver kept its
    heartbeat (the driver's message says so). Such an attempt is checked for the order all the
    same and repeated (at most 3 attempts) for a run that completes."""
    from ufsmm_sim.rig.driver import CoilDriver

    completed = False
    for attempt in range(3):
        log_path = tmp_path / f"frames{attempt}.csv"
        with PtyBridge(emu.port, delay_s=delay_s) as bridge:
            drv = CoilDriver(bridge.url, csv_log=log_path)
            drv.open()
            try:
                drv.arm()
                drv.set_currents_mA((500, 0, 0, 0))
                time.sleep(0.3)
                if how == "disarm":
                    drv.disarm()
                    time.sleep(0.3)
                    drv.check()  # no heartbeat refused as NOT_ARMED: none was sent
                    assert not drv.get_status().armed
                completed = True
            except SafetyError as exc:
                assert "NOT_ARMED" not in str(exc), exc  # the first driver's symptom
                assert "WATCHDOG" in str(exc), exc  # only the link stalling is excused
            finally:
                drv.close()
        rows = tx_rows(log_path)
        first_disarm = next(i for i, r in enumerate(rows) if r["type"] == "DISARM")
        after = [r["type"] for r in rows[first_disarm:]]
        assert "SET_CURRENTS" not in after and "ARM" not in after, after
        if completed:
            assert rows[first_disarm - 1]["type"] == "SET_CURRENTS"  # heartbeats ran until then
            if how == "close":  # the zero setpoint went out before DISARM
                zero = p.pack_currents((0, 0, 0, 0)).hex()
                assert rows[first_disarm - 1]["payload_hex"] == zero
            break
    assert completed


def test_reconnect_after_the_connection_drops(emu):
    """The bridge drops the TCP connection (a pulled network cable) while the board keeps
    running: the driver reconnects, refuses to drive until re-armed, and the board shows
    that its watchdog zeroed the coils during the outage."""
    from ufsmm_sim.rig.backend import RigBackend

    with PtyBridge(emu.port) as bridge:
        rig = RigBackend(bridge.url, reconnect_wait_s=0.3)
        try:
            rig.set_currents([1.0, 0, 0, 0])
            wait_board_ms(rig.driver, 100)
            bridge.drop()
            deadline = time.monotonic() + 10
            while rig.driver.reconnects == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert rig.driver.reconnects == 1 and bridge.connections == 2
            with pytest.raises(SafetyError, match="re-established"):
                rig.set_currents([1.0, 0, 0, 0])
            st = rig.driver.get_status()  # the outage (>= 0.3 s) exceeded the 200 ms watchdog
            assert st.faults & p.FAULT_WATCHDOG and not st.armed
            assert st.measured_mA == (0, 0, 0, 0)
            rig.reset()  # clears the fault (logged) and re-arms
            rig.set_currents([0, 0.5, 0, 0])
            wait_board_ms(rig.driver, 100)
            np.testing.assert_allclose(rig.state().currents_A, [0, 0.5, 0, 0], atol=1e-9)
        finally:
            rig.close()


def test_reconnect_to_a_replugged_board_under_a_stable_name(tmp_path):
    """The board disappears (emulator killed: USB unplugged) and comes back under the same
    name (a udev-style symlink) with a fresh boot: the driver reopens it, the fault says so,
    and after reset() the board drives again with RESET cleared."""
    from ufsmm_sim.rig.backend import RigBackend

    link = str(tmp_path / "ufsmm-coil")
    first = FirmwareEmulator(link=link)
    first.start()
    second = FirmwareEmulator(link=link)
    rig = RigBackend(link, hello_grace_s=0.3, reconnect_tries=20, reconnect_wait_s=0.25)
    try:
        rig.set_currents([0, 0, 0.7, 0])
        first.kill()
        first.stop()
        second.start()
        deadline = time.monotonic() + 15
        while rig.driver.reconnects == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert rig.driver.reconnects == 1
        with pytest.raises(SafetyError, match="re-established"):
            rig.set_currents([0, 0, 0.7, 0])
        st = rig.driver.get_status()
        assert st.faults & p.FAULT_RESET and not st.armed  # a fresh boot: RESET latched
        rig.reset()
        rig.set_currents([0, 0, 0.7, 0])
        wait_board_ms(rig.driver, 100)
        st = rig.driver.get_status()
        assert st.measured_mA == (0, 0, 700, 0) and st.faults == 0
    finally:
        rig.close()
        first.stop()
        second.stop()


def test_spy_url_records_every_frame(emu, tmp_path):
    """pyserial's spy:// wraps the port and hex-dumps the traffic: the SET_CURRENTS frame the
    driver sent is in the TX dump, byte for byte, and the board's ACKs in the RX dump."""
    from ufsmm_sim.rig.driver import CoilDriver

    trace = tmp_path / "trace.txt"
    log_path = tmp_path / "frames.csv"
    with CoilDriver(f"spy://{emu.port}?file={trace}", csv_log=log_path) as drv:
        drv.arm()
        drv.set_currents_mA((250, -250, 0, 0))
    tx = bytearray()
    rx = bytearray()
    for line in trace.read_text().splitlines():
        # "000000.305 TX   0000  05 01 01 1F 3E 00 <padding to 16 bytes> ....>.": the hex
        # column is 49 characters wide (16 x "XX " and a gap after 8), then the ASCII column
        m = re.match(r"\S+ (TX|RX)\s+[0-9A-F]{4}  (.{49})", line)
        if m:
            hex_bytes = "".join(re.findall(r"[0-9A-F]{2}", m.group(2)))
            (tx if m.group(1) == "TX" else rx).extend(bytes.fromhex(hex_bytes))
    payload = p.pack_currents((250, -250, 0, 0))
    row = next(r for r in tx_rows(log_path) if r["payload_hex"] == payload.hex())
    frame = p.encode_frame(p.SET_CURRENTS, int(row["seq"]), payload)
    assert frame in bytes(tx)
    acks = [m for m in p.FrameReader().feed(bytes(rx)) if m.type == p.ACK]
    assert any(m.seq == int(row["seq"]) for m in acks)


def test_requests_never_use_seq_0_and_wrap_to_1(emu, tmp_path):
    """seq 0 is the board's boot HELLO (PROTOCOL.md): 600 requests wrap 255 -> 1."""
    from ufsmm_sim.rig.driver import CoilDriver

    log_path = tmp_path / "frames.csv"
    with CoilDriver(emu.port, csv_log=log_path) as drv:
        for _ in range(300):
            drv.get_status()
    seqs = [int(r["seq"]) for r in tx_rows(log_path) if "try" not in r["info"]]
    assert len(seqs) >= 300 and 0 not in seqs
    wraps = [i for i in range(1, len(seqs)) if seqs[i] < seqs[i - 1]]
    assert wraps and all(seqs[i - 1] == 255 and seqs[i] == 1 for i in wraps)
