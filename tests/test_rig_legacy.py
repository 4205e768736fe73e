"""The original rig's board (driver="legacy"): byte-exact frames, the current -> PWM mapping,
the one-coil-per-axis limitation, and the board's 200 ms standby, against a Python emulator
of that board on a pty."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from ufsmm_sim.rig.legacy import (
    FRAME,
    PWM_MAX,
    LegacyBoardEmulator,
    currents_to_xy,
    xy_to_currents,
)


@pytest.fixture
def board():
    b = LegacyBoardEmulator()
    yield b
    b.close()


@pytest.mark.parametrize(
    ("currents", "xy", "wire"),
    [
        ([3.0, 0, 0, 0], (4095, 0), "ff0f0000"),  # +x: "right", full scale
        ([0, 3.0, 0, 0], (-4095, 0), "01f00000"),  # -x: "left"
        ([0, 0, 0, 1.5], (0, 2048), "00000008"),  # -y: "down" in the image (rows = dish -y)
        ([0, 0, 0.75, 0], (0, -1024), "000000fc"),  # +y: "up"
        ([0, 1.0, 0, 2.0], (-1365, 2730), "abfaaa0a"),
        ([0, 0, 0, 0], (0, 0), "00000000"),
    ],
)
def test_mapping_and_byte_exact_frames(currents, xy, wire):
    assert currents_to_xy(currents, 3.0) == xy  # count = round(4095 * I / 3.0 A)
    assert FRAME.pack(*xy).hex() == wire
    np.testing.assert_allclose(xy_to_currents(*xy, 3.0), currents, atol=3.0 / 4095)


def test_one_coil_per_axis_and_polarity_limits():
    with pytest.raises(ValueError, match="one coil per axis"):
        currents_to_xy([1.0, 0.5, 0, 0], 3.0)
    with pytest.raises(ValueError, match="one coil per axis"):
        currents_to_xy([0, 0, 0.1, 0.1], 3.0)
    with pytest.raises(ValueError, match="polarity"):
        currents_to_xy([-1.0, 0, 0, 0], 3.0)
    with pytest.raises(ValueError, match="full scale"):
        currents_to_xy([3.5, 0, 0, 0], 3.0)


def test_backend_streams_mapped_frames_and_zeroes_on_close(board):
    from ufsmm_sim.rig.backend import RigBackend

    rig = RigBackend(board.port, driver="legacy")
    try:
        rig.set_currents([0, 1.5, 0.75, 0])
        rig.step(0.6)  # 3 standby periods: the stream must keep the board out of standby
        with board.lock:
            assert board.pwm == {"right": 0, "left": 2048, "down": 0, "up": 1024}
            assert board.standby_events == 0 and not board.standby
            assert board.frames[-1] == FRAME.pack(-2048, -1024)
        np.testing.assert_allclose(rig.state().currents_A, [0, 1.5, 0.75, 0], atol=1e-3)
        with pytest.raises(ValueError, match="one coil per axis"):
            rig.set_currents([1.0, 1.0, 0, 0])
    finally:
        rig.close()
    time.sleep(0.05)
    with board.lock:
        assert board.frames[-1] == b"\x00\x00\x00\x00"
        assert board.pwm == dict.fromkeys(board.pwm, 0)
        assert len(board.rx) % 4 == 0  # never a partial frame: stream stays aligned


def test_legacy_board_standby_after_200ms(board):
    s = serial.serial_for_url(board.port, baudrate=115200)
    try:
        s.write(FRAME.pack(1000, -500))
        t_sent = time.monotonic()
        # the emulator thread polls every 5 ms; on a loaded host it may run late, so wait
        # for the frame to land rather than for a fixed time
        while time.monotonic() - t_sent < 2.0:
            with board.lock:
                if board.frames:
                    break
            time.sleep(0.005)
        with board.lock:
            assert board.pwm == {"right": 1000, "left": 0, "down": 0, "up": 500}
            t_frame = board.last_frame_t
        time.sleep(0.4)  # > 200 ms of silence
        with board.lock:
            assert board.standby and board.pwm == dict.fromkeys(board.pwm, 0)
            assert board.standby_events == 1
            assert board.last_frame_t == t_frame  # standby came from silence, not a frame
    finally:
        s.close()


def test_counts_round_halves_away_from_zero():
    # A full scale of 4095 A makes the count equal the current in A, so exact halves are
    # representable: 0.5 -> 1, 1.5 -> 2, 2.5 -> 3 (Python's round() would give 0, 2, 2).
    fs = float(PWM_MAX)
    for amps, count in [(0.5, 1), (1.5, 2), (2.5, 3), (4094.5, 4095), (0.49999999999999994, 0)]:
        assert currents_to_xy([amps, 0, 0, 0], fs) == (count, 0)
        assert currents_to_xy([0, amps, 0, 0], fs) == (-count, 0)  # the sign is the frame's
        assert currents_to_xy([0, 0, amps, 0], fs) == (0, -count)
        assert currents_to_xy([0, 0, 0, amps], fs) == (0, count)
    # random currents: the count is the nearest one, |count - 4095 I / I_fs| <= 1/2
    rng = np.random.default_rng(17)
    for amps in rng.uniform(0, 3.0, 200):
        x, _ = currents_to_xy([amps, 0, 0, 0], 3.0)
        assert abs(x - PWM_MAX * amps / 3.0) <= 0.5


def test_reset_reopens_the_port_and_realigns_a_shifted_stream(board):
    """One stray byte shifts every later 4-byte frame; RigBackend.reset() re-opens the port,
    which restarts the Due (drops its partial frame) and realigns the stream."""
    from ufsmm_sim.rig.backend import RigBackend

    want = {"right": 0, "left": 2048, "down": 0, "up": 1024}
    rig = RigBackend(board.port, driver="legacy")
    try:
        rig.set_currents([0, 1.5, 0.75, 0])
        rig.step(0.1)
        with board.lock:
            assert board.pwm == want
            boots = board.boots
        with rig.driver._lock:  # a glitch on the line: one extra byte between two frames
            rig.driver._port.write(b"\x01")
        rig.step(0.1)
        with board.lock:  # every frame since is read shifted by one byte
            assert board.pwm != want and len(board.rx) % 4 == 1, (board.boots, len(board.rx))
        rig.reset()
        rig.set_currents([0, 1.5, 0.75, 0])
        rig.step(0.1)
        with board.lock:
            assert board.boots == boots + 1  # the port was re-opened: the board restarted
            assert board.pwm == want
            assert board.frames[-1] == FRAME.pack(-2048, -1024)
    finally:
        rig.close()
