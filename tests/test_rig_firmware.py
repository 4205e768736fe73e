"""End-to-end tests of the real firmware (hardware/firmware, ATmega2560 ELF) running in simavr
behind a pty, driven over pyserial. Skipped, naming what is missing, without avr-gcc/simavr.

Timing checks use the board's own uptime (simulated time, 1 ms tick) wherever the protocol
lets us, so they are exact and independent of host load; the only wall-clock checks are the
protocol-mandated watchdog (200 ms) with generous margins.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import termios
import textwrap
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from ufsmm_sim.errors import SafetyError
from ufsmm_sim.rig import protocol as p
from ufsmm_sim.rig.emulator import FirmwareEmulator, missing_tools

MISSING = missing_tools()
# the emulated firmware is one of the brief's heavy parts: slow lane (CI runs it)
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)),
]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def emu():
    e = FirmwareEmulator()
    e.start()
    yield e
    e.stop()


@pytest.fixture
def raw(emu):
    from tests.rig.rawlink import RawLink

    link = RawLink(emu.port)
    yield link
    link.close()


def test_handshake_reports_limits_and_boots_faulted(emu):
    from ufsmm_sim.rig.driver import CoilDriver

    with CoilDriver(emu.port) as drv:
        h = drv.hello
        assert h.protocol_version == p.PROTOCOL_VERSION and h.n_coils == 4
        assert (h.coil_limit_mA, h.total_limit_mA, h.watchdog_ms) == (3000, 8000, 200)
        assert h.slew_mA_per_s == 20000
        st = drv.get_status()
        # Outputs disabled at reset: disarmed, zero, RESET latched until CLEAR_FAULT.
        assert not st.armed and st.measured_mA == (0, 0, 0, 0)
        assert st.faults & p.FAULT_RESET


def test_arm_refused_until_reset_fault_cleared(raw):
    assert raw.ack(p.ARM).code == p.ACK_FAULT_LATCHED
    assert raw.set([100, 0, 0, 0]).code == p.ACK_FAULT_LATCHED
    raw.clear_and_arm()
    assert raw.status().armed


def test_set_currents_and_read_back(emu):
    from ufsmm_sim.rig.backend import RigBackend

    with RigBackend(emu.port) as rig:
        want = np.array([1.0, -0.5, 0.25, 0.0])
        rig.set_currents(want)
        rig.step(0.3)  # > 1.0 A / 20 A/s = 50 ms of ramp
        s = rig.state()
        np.testing.assert_allclose(s.currents_A, want, atol=1e-9)
        assert np.isnan(s.robot_pose).all() and s.t_s > 0.29
        rig.step(0.5)  # heartbeat alone keeps the 200 ms watchdog fed
        np.testing.assert_allclose(rig.state().currents_A, want, atol=1e-9)
        assert rig.driver.get_status().faults == 0


def test_host_refuses_out_of_limit_requests(emu):
    from ufsmm_sim.rig.backend import RigBackend

    with RigBackend(emu.port) as rig:
        with pytest.raises(ValueError, match="exceeds its limit"):
            rig.set_currents([3.5, 0, 0, 0])
        with pytest.raises(ValueError, match="supply limit"):
            rig.set_currents([3.0, -3.0, 3.0, 0])
        with pytest.raises(ValueError, match="finite"):
            rig.set_currents([np.nan, 0, 0, 0])
        assert rig.driver.get_status().faults & p.FLAG_CLAMPED == 0  # nothing reached the board


def test_firmware_clamps_per_coil_and_total(raw):
    raw.clear_and_arm()
    assert raw.set([5000, -4000, 3000, 3000]).code == p.ACK_CLAMPED
    for _ in range(20):  # ramp: 3000 mA at 20 mA/ms, keep feeding the watchdog
        time.sleep(0.03)
        raw.set([5000, -4000, 3000, 3000])
    st = raw.status()
    # per coil -> (3000, -3000, 3000, 3000), sum 12000 > 8000 -> scaled by 8000/12000.
    assert st.measured_mA == (2000, -2000, 2000, 2000)
    assert st.faults & p.FLAG_CLAMPED and st.armed
    assert raw.set([1000, 0, 0, 0]).code == p.ACK_OK


def test_slew_limit_in_board_time(raw):
    raw.clear_and_arm()
    # start from full reverse, so the ramp to full forward spans 6000 mA = 300 ms of board
    # time: enough STATUS samples inside it even when a loaded host polls slowly
    while raw.status().measured_mA[0] != -3000:
        raw.set([-3000, 3000, 0, 0])
    ack = raw.set([3000, -3000, 0, 0])
    samples = []
    for _ in range(200):
        st = raw.status()
        samples.append((st.uptime_ms, st.measured_mA[0], st.measured_mA[1]))
        raw.set([3000, -3000, 0, 0])
        if st.measured_mA[0] == 3000:
            break
    # STATUS reads uptime and currents atomically; the ramp is exactly 20 mA per 1 ms tick,
    # starting at the tick after the command (ack uptime is that ms or 1 ms later).
    ramp = [(t, a, b) for t, a, b in samples if -3000 < a < 3000]
    assert len(ramp) >= 3, samples
    for t, a, b in ramp:
        assert b == -a
        assert abs(a - (-3000 + 20 * (t - ack.uptime_ms))) <= 20, (t, a, ack.uptime_ms)
    t_full = next(t for t, a, _ in samples if a == 3000)
    assert t_full >= ack.uptime_ms + 299  # 6000 mA / 20 mA/ms = 300 ms


def test_watchdog_trips_after_200ms_and_stays_latched(raw):
    raw.clear_and_arm()
    ack = raw.set([600, 0, 0, -600])
    t_last = time.monotonic()
    seen = []
    while time.monotonic() - t_last < 1.5:
        st = raw.status()  # GET_STATUS does not feed the watchdog
        seen.append(st)
        if st.faults & p.FAULT_WATCHDOG:
            break
        time.sleep(0.01)
    wall = time.monotonic() - t_last
    tripped = seen[-1]
    assert tripped.faults & p.FAULT_WATCHDOG and not tripped.armed
    # Board time: trips at the first tick with more than 200 ms since the command.
    assert tripped.uptime_ms >= ack.uptime_ms + 200
    ok = [s for s in seen if not s.faults & p.FAULT_WATCHDOG]
    assert ok and ok[-1].uptime_ms <= ack.uptime_ms + 201
    # Wall clock: the emulator is paced to real time; 0.18 s lower bound (pacing slack),
    # 1.0 s upper bound (a loaded CI host may lag, the sim never runs ahead).
    assert 0.18 <= wall <= 1.0, wall
    time.sleep(0.1)  # ramped to zero (600 mA / 20 mA/ms = 30 ms)
    st = raw.status()
    assert st.measured_mA == (0, 0, 0, 0)
    # Latched: commands and ARM refused until CLEAR_FAULT, however long we wait.
    assert raw.set([100, 0, 0, 0]).code == p.ACK_FAULT_LATCHED
    time.sleep(0.3)
    assert raw.ack(p.ARM).code == p.ACK_FAULT_LATCHED
    assert raw.status().faults & p.FAULT_WATCHDOG
    raw.clear_and_arm()
    assert raw.set([100, 0, 0, 0]).code == p.ACK_OK


def test_corrupted_and_truncated_frames_rejected(raw):
    base = raw.status().bad_frames
    good = p.encode_frame(p.GET_STATUS, 77)
    flipped = bytearray(p.encode_frame(p.SET_CURRENTS, 78, p.pack_currents([3000, 0, 0, 0])))
    flipped[4] ^= 0x10
    raw.write(b"\x01\x02\x03garbage\x00")  # noise
    raw.write(bytes(flipped))  # CRC error
    raw.write(good[:-3] + b"\x00")  # truncated
    raw.write(b"\x55" * 200 + b"\x00")  # over-long run
    assert raw.wait(78, 0.2) is None and raw.wait(77, 0.1) is None  # no reply to bad frames
    st = raw.status()
    assert st.bad_frames - base == 4
    assert st.faults & p.FLAG_BAD_FRAME and st.measured_mA == (0, 0, 0, 0)
    assert raw.ack(0x42).code == p.ACK_UNKNOWN_TYPE
    assert raw.ack(p.SET_CURRENTS, b"\x00\x01").code == p.ACK_BAD_LENGTH


def test_payload_is_ignored_by_hello_req_and_refused_by_get_status(raw):
    # HELLO_REQ is answered whatever it carries (every firmware must identify itself to
    # every host); every other request with the wrong payload length answers BAD_LENGTH.
    m = raw.request(p.HELLO_REQ, bytes(range(1, 33)))
    assert m is not None and m.type == p.HELLO and m.seq == raw.seq
    assert p.Hello.unpack(m.payload).n_coils == 4
    m = raw.request(p.GET_STATUS, b"\x00")
    assert m is not None and m.type == p.ACK
    ack = p.Ack.unpack(m.payload)
    assert (ack.acked_type, ack.code) == (p.GET_STATUS, p.ACK_BAD_LENGTH)


def test_longest_frame_is_parsed_and_one_byte_more_is_dropped(raw):
    base = raw.status().bad_frames
    longest = p.encode_frame(p.SET_CURRENTS, 90, bytes(range(1, 33)))  # 32-byte payload
    assert len(longest) == p.MAX_ENCODED + 1 == 38
    raw.write(longest)
    m = raw.wait(90, 0.5)  # parsed (then refused: SET_CURRENTS carries 8 bytes)
    assert m is not None and p.Ack.unpack(m.payload).code == p.ACK_BAD_LENGTH
    # 33 payload bytes, valid COBS and CRC: 38 encoded bytes, dropped without a reply
    body = bytes([p.SET_CURRENTS, 91]) + bytes(range(1, 34))
    too_long = p.cobs_encode(body + p.crc16(body).to_bytes(2, "little")) + b"\x00"
    assert len(too_long) == 39
    raw.write(too_long)
    assert raw.wait(91, 0.3) is None
    st = raw.status()  # back in step at the next delimiter
    assert st.bad_frames - base == 1 and st.faults & p.FLAG_BAD_FRAME
    # the Python codec draws the same line
    assert p.decode_frame(longest).payload == bytes(range(1, 33))
    with pytest.raises(p.ProtocolError) as info:
        p.decode_frame(too_long)
    assert info.value.kind == "too_long"


def test_boot_hello_has_seq_0_which_hosts_never_use():
    e = FirmwareEmulator()
    port = e.start()
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
    try:
        # TCSANOW: the default TCSAFLUSH discards input already queued, i.e. the boot HELLO
        # whenever the firmware booted before this line ran (the test failed ~1 in 5 on a
        # quiet machine); the emulator's pty is raw already (hardware/emulator/ufsmm_emu.c)
        tty.setraw(fd, termios.TCSANOW)
        reader = p.FrameReader()

        def collect(timeout_s):
            out, end = [], time.monotonic() + timeout_s
            while time.monotonic() < end:
                if select.select([fd], [], [], 0.01)[0]:
                    out += reader.feed(os.read(fd, 256))
            return out

        boot = collect(0.5)  # sent at reset, before anyone opened the port: still buffered
        assert [(m.type, m.seq) for m in boot] == [(p.HELLO, 0)]
        assert p.Hello.unpack(boot[0].payload).firmware_version == (1, 1, 0)
        # the board does not check seq: a request with seq 0 gets a HELLO with seq 0, which
        # a host could not tell from a reboot. Hence hosts number requests 1..255.
        os.write(fd, p.encode_frame(p.HELLO_REQ, 0) + p.encode_frame(p.HELLO_REQ, 7))
        assert [(m.type, m.seq) for m in collect(0.3)] == [(p.HELLO, 0), (p.HELLO, 7)]
    finally:
        os.close(fd)
        e.stop()


REQUEST_TYPES = [0x00, p.HELLO_REQ, p.ARM, p.DISARM, p.SET_CURRENTS, p.GET_STATUS]
REQUEST_TYPES += [p.CLEAR_FAULT, 0x07, 0x42, 0x7F, p.HELLO, p.ACK, p.STATUS, 0xFF]
PAYLOAD_LENGTHS = [0, 1, 7, 8, 9, 32]


def _enter(raw, state: str) -> None:
    """Put the board in ``state``: a latched fault (its watchdog), disarmed, or armed."""
    raw.clear_and_arm()
    if state == "latched":
        t0 = time.monotonic()
        while not raw.status().faults & p.FAULT_WATCHDOG:  # GET_STATUS does not feed it
            assert time.monotonic() - t0 < 10
            time.sleep(0.01)
    elif state == "disarmed":
        assert raw.ack(p.DISARM).code == p.ACK_OK


@pytest.mark.parametrize("state", ["latched", "disarmed", "armed"])
def test_replies_follow_the_documented_rules(raw, state):
    """Every request type (known, unknown, board -> host) with payloads of 0-32 bytes, in
    each board state, against tests/rig/board_model.py (PROTOCOL.md's rules, first match
    wins: BAD_LENGTH before FAULT_LATCHED before NOT_ARMED). A refused request changes
    nothing; a valid frame never counts as a bad one."""
    from tests.rig.board_model import expected_reply

    rng = np.random.default_rng(3)
    _enter(raw, state)
    before = raw.status()
    latched, armed = bool(before.latched), before.armed
    acting = []  # requests that change the state: checked one by one below
    for t in REQUEST_TYPES:
        for n in PAYLOAD_LENGTHS:
            want = expected_reply(t, n, latched=latched, armed=armed)
            if want[1] == p.ACK_OK:
                acting.append((t, n, want))
                continue
            if state == "armed":
                raw.set([0, 0, 0, 0])  # feed the watchdog (a refused request does not)
            payload = bytes(rng.integers(0, 256, n, dtype=np.uint8))
            m = raw.request(t, payload)
            assert m is not None, (hex(t), n)
            got = (m.type, p.Ack.unpack(m.payload).code if m.type == p.ACK else None)
            assert got == want, (hex(t), n, got, want)
            if m.type == p.ACK:
                assert p.Ack.unpack(m.payload).acked_type == t
            st = raw.status()
            if state == "armed" and st.faults & p.FAULT_WATCHDOG and st.cmd_age_ms > 200:
                # this host went silent for longer than the watchdog (a loaded machine): the
                # trip is the watchdog's, not the request's doing (that would leave the age
                # below 200); start the state again
                _enter(raw, state)
                continue
            assert (st.latched, st.armed) == (before.latched, before.armed), (hex(t), n)
    assert raw.status().bad_frames == before.bad_frames
    for t, n, want in acting:
        _enter(raw, state)
        payload = bytes(n)  # SET_CURRENTS of zeros: OK, not CLAMPED
        m = raw.request(t, payload)
        assert m is not None and (m.type, p.Ack.unpack(m.payload).code) == want, (hex(t), n)
        st = raw.status()
        if t == p.ARM:
            assert st.armed
        elif t == p.DISARM:
            assert not st.armed
        elif t == p.CLEAR_FAULT:
            assert st.faults == 0
    # what the oracle let through as OK, per state (a check on the oracle itself)
    accepted = {
        "latched": {p.DISARM, p.CLEAR_FAULT},
        "disarmed": {p.DISARM, p.CLEAR_FAULT, p.ARM},
        "armed": {p.DISARM, p.CLEAR_FAULT, p.ARM, p.SET_CURRENTS},
    }
    assert {t for t, _, _ in acting} == accepted[state]


def test_watchdog_trips_when_more_than_200ms_of_board_time_pass(raw):
    """STATUS reads the command age and the fault bits in one atomic block, so every sample
    must satisfy: WATCHDOG latched <=> cmd_age_ms > 200 (the board tolerates 200 ms and
    trips at the first tick past it). Polled until samples on both sides of the line were
    seen close to it (a loaded host polls slowly: up to 5 rounds)."""
    near_ok = near_trip = False
    samples = []
    for _ in range(5):
        raw.clear_and_arm()
        raw.set([400, 0, 0, 0])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3:
            st = raw.status()
            samples.append(st)
            if st.cmd_age_ms > 260:
                break
        near_ok |= any(180 <= s.cmd_age_ms <= 200 for s in samples)
        near_trip |= any(201 <= s.cmd_age_ms <= 220 for s in samples)
        if near_ok and near_trip:
            break
    for st in samples:
        tripped = bool(st.faults & p.FAULT_WATCHDOG)
        assert tripped == (st.cmd_age_ms > 200), (st.cmd_age_ms, p.fault_names(st.faults))
        assert st.armed == (not tripped)
    assert near_ok and near_trip, sorted({s.cmd_age_ms for s in samples})


def test_second_exclusive_open_refused(emu):
    from ufsmm_sim.rig.driver import CoilDriver, LinkError

    with CoilDriver(emu.port):
        second = CoilDriver(emu.port)
        with pytest.raises(LinkError, match="cannot open"):
            second.open()
        second.close()


def test_killed_emulator_raises_clear_error(emu):
    from ufsmm_sim.rig.backend import RigBackend
    from ufsmm_sim.rig.driver import LinkError

    rig = RigBackend(emu.port, reconnect_tries=2, reconnect_wait_s=0.1)
    try:
        rig.set_currents([0.5, 0, 0, 0])
        emu.kill()
        with pytest.raises(LinkError, match="could not reopen"):
            for _ in range(300):
                rig.step(0.01)
    finally:
        rig.close()


SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    from ufsmm_sim.rig.backend import RigBackend
    mode, port = sys.argv[1], sys.argv[2]
    rig = RigBackend(port)
    rig.set_currents([1.0, 0.0, 0.5, 0.0])
    rig.step(0.2)
    print("SET", flush=True)
    if mode == "exit":
        sys.exit(0)
    if mode == "raise":
        raise RuntimeError("controller bug")
    if mode == "sigterm":
        with rig.signals_zero_coils():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
    if mode == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    """
)


@pytest.mark.parametrize("mode", ["exit", "raise", "sigterm", "kill"])
def test_host_exit_leaves_currents_zero(emu, mode):
    from tests.rig.rawlink import RawLink

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode, emu.port],
        capture_output=True,
        text=True,
        timeout=30,
        env=env,
    )
    assert "SET" in out.stdout, out.stderr
    link = RawLink(emu.port)
    try:
        # The host is gone by now. Wait 260 ms of BOARD time (watchdog 200 ms + 1 A ramp
        # 50 ms, with margin): on a loaded machine the emulator can lag the wall clock.
        st = t0 = link.status()
        while st.uptime_ms < t0.uptime_ms + 260:
            time.sleep(0.01)
            st = link.status()
    finally:
        link.close()
    assert st.measured_mA == (0, 0, 0, 0) and not st.armed
    if mode == "kill":  # nobody zeroed it: the board's watchdog did
        assert st.faults & p.FAULT_WATCHDOG
    else:  # the host zeroed and disarmed cleanly
        assert not st.faults & p.FAULT_WATCHDOG


# The CLI is driven through the rig module's own register(): ufsmm_sim.cli imports every
# subcommand module, and those of other work in progress may be absent on this branch.
RIG_MAIN = (
    "import argparse, sys\n"
    "from ufsmm_sim.commands import rig\n"
    "ap = argparse.ArgumentParser(prog='ufsmm-sim')\n"
    "rig.register(ap.add_subparsers(dest='command'))\n"
    "a = ap.parse_args(sys.argv[1:])\n"
    "sys.exit(a.func(a))\n"
)


def main(argv):
    import argparse

    from ufsmm_sim.commands import rig

    ap = argparse.ArgumentParser(prog="ufsmm-sim")
    rig.register(ap.add_subparsers(dest="command"))
    a = ap.parse_args(argv)
    return a.func(a)


def test_cli_rig_check_against_emulated_firmware(emu, capsys):
    assert main(["rig", "check", "--port", emu.port]) == 0
    out = capsys.readouterr().out
    assert "LIMITS 3000 mA/coil, 8000 mA total" in out and out.count(" ok") == 4
    assert main(["rig", "check", "--port", "/dev/nonexistent-ufsmm"]) == 1


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def _exited(pid: int) -> bool:
    """Gone, or a zombie (exited, waiting for whoever adopted it to reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _start_cli_emulator(*args: str) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", RIG_MAIN, "rig", "emulate", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    line = proc.stdout.readline()
    assert line.startswith("PORT /dev/pts/"), line + proc.stderr.read()
    return proc, line.split()[1]


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_cli_rig_emulate_stops_its_simavr_process_on_a_signal(tmp_path, sig):
    import signal

    from tests.rig.rawlink import RawLink

    link_path = tmp_path / "coil"
    proc, port = _start_cli_emulator("--link", str(link_path))
    try:
        (harness,) = _children(proc.pid)
        assert "ufsmm_emu" in Path(f"/proc/{harness}/cmdline").read_text()
        link = RawLink(str(link_path))  # the stable name points at the pty
        try:
            assert link.status().faults & p.FAULT_RESET
        finally:
            link.close()
    finally:
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert f"stopped ({sig})" in out
    assert not Path(f"/proc/{harness}").exists()  # exited and reaped, not orphaned
    assert not os.path.lexists(link_path)


def test_killed_cli_leaves_no_simavr_process():
    """SIGKILL cannot be handled: the harness notices that its parent is gone and exits."""
    import signal

    proc, port = _start_cli_emulator()
    (harness,) = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=10)
    deadline = time.monotonic() + 5
    while not _exited(harness) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _exited(harness)


def test_cli_rig_emulate_legacy_stops_on_sigterm(tmp_path):
    import signal

    link_path = tmp_path / "legacy"
    proc, port = _start_cli_emulator("--driver", "legacy", "--link", str(link_path))
    assert os.path.realpath(link_path) == port
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "stopped (SIGTERM)" in out, err
    assert not os.path.lexists(link_path)


def test_supervisor_trip_zeroes_board(emu):
    from ufsmm_sim.errors import SafetyError
    from ufsmm_sim.rig.backend import RigBackend

    with RigBackend(emu.port) as rig:
        rig.set_currents([0.4, 0, 0, 0])
        rig.step(0.1)
        with pytest.raises(SafetyError, match="workspace"):
            rig.supervisor.report_pose(0.02, 0.0)
        time.sleep(0.1)
        st = rig.driver.get_status()
        assert st.measured_mA == (0, 0, 0, 0) and not st.armed
        with pytest.raises(SafetyError):
            rig.set_currents([0.1, 0, 0, 0])
        rig.reset()  # re-arms
        rig.set_currents([0.1, 0, 0, 0])


@pytest.mark.slow
def test_i2t_fault_trips_at_the_rating_and_zeroes_the_coil(emu):
    """3 A held on one coil (rating 2 A continuous): the board's I^2 mean follows a first-order
    filter, avg += (I^2 - avg) / 2^13 per 1 ms tick (time constant 8.2 s), and the fault
    latches when avg exceeds (2 A)^2: for a step to 3 A, ln(5/9) / ln(1 - 2^-13) = 4815 ms;
    the 150 ms ramp (20 A/s) delivers a third of the I^2 of 150 ms at 3 A, so ~100 ms later.
    The expectation is that recurrence in floating point;
    the firmware's integer shift only lags it (by < 2^13 mA^2 in avg: < 1 permille, < 7 ms in
    the trip time), never leads it. Sampled in board time."""
    from ufsmm_sim.rig.backend import RigBackend

    n = 6000
    current = np.minimum(20.0 * np.arange(1, n + 1), 3000.0)  # ramp: 20 mA per tick
    avg = np.empty(n)
    a = 0.0
    for k in range(n):
        a += (current[k] ** 2 - a) / 8192.0
        avg[k] = a
    k_trip = int(np.argmax(avg > 2000.0**2))
    assert abs(k_trip - (4815 + 100)) <= 2  # the closed form above
    with RigBackend(emu.port) as rig:
        drv = rig.driver
        t_cmd = drv.set_currents_mA((3000, 0, 0, 0)).uptime_ms
        samples = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            st = drv.get_status()
            samples.append(st)
            if st.faults & p.FAULT_I2T:
                break
            if st.uptime_ms < t_cmd + k_trip - 150:
                time.sleep(0.05)  # poll fast only near the expected trip
        with pytest.raises(SafetyError):  # the driver noticed: its heartbeat was refused
            for _ in range(100):
                rig.step(0.01)
        end = drv.get_status()
        while end.measured_mA[0] != 0 and time.monotonic() < deadline:
            end = drv.get_status()
    trip, last_ok = samples[-1], samples[-2]
    assert trip.faults & p.FAULT_I2T and not trip.armed
    assert end.measured_mA == (0, 0, 0, 0)
    for st in samples[:-1]:
        k = st.uptime_ms - t_cmd - 1  # tick 1 after the command applies 20 mA
        if k >= 0:
            assert -3 <= st.i2t_permille[0] - avg[k] / 4000.0 <= 1, (st.uptime_ms, st)
    t_trip = t_cmd + 1 + k_trip
    assert trip.uptime_ms >= t_trip - 2  # never early
    assert last_ok.uptime_ms <= t_trip + 8  # at most the integer filter's lag late
