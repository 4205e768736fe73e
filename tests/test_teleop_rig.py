"""The console on the rig backend: the project's firmware in simavr behind a pty and a replay
camera. In a module of its own, so no other console (a module-scoped twin) runs beside it and
starves the rig's frame-age safety check on a small machine."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("websockets", reason="teleop server needs 'websockets' (pip)")


def _drive(ws, fx, fy):
    ws.send(
        json.dumps(
            {"type": "hb", "fx": fx, "fy": fy, "video_age_ms": 10, "client_ms": time.time() * 1e3}
        )
    )


def _wait(pred, timeout=5.0, every=0.005):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(every)
    return False


def test_console_drives_the_emulated_board(tmp_path):
    """``teleop --backend rig`` end to end: the project's firmware in simavr behind a pty, a
    replay camera of twin frames; a heartbeat drive puts currents on the board, closing the
    page zeroes them. (Its first rig session used to raise ImportError.)"""
    from websockets.sync.client import connect

    from ufsmm_sim.commands.teleop import rig_factory
    from ufsmm_sim.rig.emulator import FirmwareEmulator, missing_tools
    from ufsmm_sim.session import SessionWriter
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.teleop.server import TeleopServer

    missing = missing_tools()
    if missing:
        pytest.skip("firmware emulator needs: " + ", ".join(missing))
    sim = SimBackend(robot=3, seed=1)
    sim.reset(pose=(0.0, 0.0, 0.0))
    with SessionWriter(tmp_path / "rec", sim=sim) as w:
        for _ in range(20):
            w.write(sim.grab_frame(), state=sim.state())
            sim.step(0.025)
    sim.close()
    emu = FirmwareEmulator()
    emu.start()
    backend = None
    try:
        factory, backend = rig_factory(emu.port, "ufsmm", str(tmp_path / "rec" / "frames"))
        srv = TeleopServer(factory, robot=3, threshold_uN=5.0, port=0)
        srv.start()
        try:
            url = f"ws://127.0.0.1:{srv.port}/ws?token={srv.token}"
            with connect(url, open_timeout=5) as ws:
                hello = json.loads(ws.recv(timeout=5))
                assert hello["kind"] == "rig"
                ws.send(json.dumps({"type": "take"}))
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline and not np.any(srv.backend_currents() != 0):
                    _drive(ws, 0.0, 3.0)
                    time.sleep(0.02)
                assert np.any(srv.backend_currents() != 0)
            assert _wait(lambda: np.all(srv.backend_currents() == 0), timeout=1.0)
            assert srv.error is None
        finally:
            srv.stop()
    finally:
        if backend is not None:
            backend.close()
        emu.stop()
