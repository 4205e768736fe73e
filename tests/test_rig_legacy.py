"""The original rig's board (driver="legacy"): byte-exact frames, the current -> PWM mapping,
the one-coil-per-axis limitation, and the board's 200 ms standby, against a Python emulator
of that board on a pty."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from ufsmm_sim.rig.legacy import FRAME, LegacyBoardEmulator, currents_to_xy, xy_to_currents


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
        time.sleep(0.05)
        with board.lock:
            assert board.pwm == {"right": 1000, "left": 0, "down": 0, "up": 500}
        time.sleep(0.4)  # > 200 ms of silence (generous: the emulator polls every 5 ms)
        with board.lock:
            assert board.standby and board.pwm == dict.fromkeys(board.pwm, 0)
    finally:
        s.close()
