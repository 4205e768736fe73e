"""Teleoperation console without a browser: the pure control logic, the access token, the
server-side watchdog driven by a scripted WebSocket client, and recording for replay.

Browser tests (real headless Chromium) are in ``test_teleop_browser.py``.
"""

from __future__ import annotations

import csv
import json
import math
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from ufsmm_sim.teleop.control import Request, WatchdogConfig, watchdog_reason

websockets = pytest.importorskip("websockets", reason="teleop server needs 'websockets' (pip)")


# ------------------------------------------------------------------------------ pure logic
def test_request_parse_clips_magnitude_and_rejects_garbage():
    r = Request.parse(30, 40, max_uN=10)  # |(30, 40)| = 50 -> scaled to 10 along (0.6, 0.8)
    assert (r.fx_uN, r.fy_uN) == pytest.approx((6.0, 8.0))
    assert Request.parse(1, 2, max_uN=10) == Request(1.0, 2.0)
    for bad in [("x", 1), (math.nan, 0), (math.inf, 0), (None, 0)]:
        with pytest.raises(ValueError):
            Request.parse(*bad, max_uN=10)


def test_watchdog_reasons():
    cfg = WatchdogConfig()
    ok = dict(
        connected=True,
        last_heartbeat_s=9.95,
        last_frame_s=9.98,
        client_video_age_s=0.03,
        tracking_ok=True,
        stopped=False,
        cfg=cfg,
    )
    assert watchdog_reason(10.0, **ok) is None
    cases = {
        "stop": dict(stopped=True),
        "no client": dict(connected=False),
        "heartbeat lost": dict(last_heartbeat_s=10.0 - cfg.heartbeat_timeout_s - 0.001),
        "video stale (server)": dict(last_frame_s=10.0 - cfg.frame_timeout_s - 0.001),
        "video stale (page)": dict(client_video_age_s=cfg.client_video_timeout_s + 0.001),
        "tracking lost": dict(tracking_ok=False),
    }
    for want, change in cases.items():
        assert watchdog_reason(10.0, **{**ok, **change}) == want
    # the timeouts leave the 200 ms budget of issue 10 room for the poll and a rig command
    assert cfg.heartbeat_timeout_s + cfg.poll_s < 0.2 - 0.05


# ------------------------------------------------------------------------------- server
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from ufsmm_sim.commands.teleop import sim_factory
    from ufsmm_sim.scene import ObstacleSpec, SceneSpec
    from ufsmm_sim.teleop.server import TeleopServer

    scene = SceneSpec(obstacles=(ObstacleSpec("wall", (1.5e-3, 0.2e-3), (0.0, 0.8e-3, 0.0)),))
    rec = tmp_path_factory.mktemp("teleop") / "session"
    srv = TeleopServer(sim_factory(scene), robot=3, threshold_uN=3.0, port=0, record=rec)
    srv.start()
    yield srv
    srv.stop()


def _get(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_every_request_needs_the_token(server):
    base = f"http://127.0.0.1:{server.port}"
    assert server.host == "127.0.0.1"
    assert _get(f"{base}/") == 401
    assert _get(f"{base}/?token=wrong") == 403
    assert _get(f"{base}/ws") == 401
    assert _get(f"{base}/?token={server.token}") == 200
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    for q, code in (("", 401), ("?token=nope", 403)):
        with pytest.raises(InvalidStatus) as exc:
            connect(f"ws://127.0.0.1:{server.port}/ws{q}", open_timeout=5)
        assert exc.value.response.status_code == code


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


def test_watchdog_zeroes_when_heartbeats_stop_and_records_commands(server):
    """A client that drives and then goes silent (socket still open): the watchdog must zero
    the coils within 200 ms of the last heartbeat (its timeout is 120 ms + 10 ms poll)."""
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    with connect(url, open_timeout=5) as ws:
        hello = json.loads(ws.recv(timeout=5))
        assert hello["type"] == "hello" and hello["robot"] == 3
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:  # a page's 40 ms heartbeat, here 20 ms
            _drive(ws, 0.0, 6.0)
            time.sleep(0.02)
        assert np.any(server.backend_currents() != 0)
        n0 = len(server.zero_events)
        # the colour tracker can drop a frame as the robot starts (a "tracking lost" trip for
        # that frame, the coils come back on the next): wait for the heartbeat trip itself
        assert _wait(
            lambda: (
                any(e[1] == "heartbeat lost" for e in server.zero_events[n0:])
                or (
                    np.all(server.backend_currents() == 0)
                    and time.monotonic() - (server.last_heartbeat or 0) > 0.3
                )
            ),
            timeout=2,
        )
        hb = [e for e in server.zero_events[n0:] if e[1] == "heartbeat lost"]
        t_zero, why, last_hb = hb[0] if hb else server.zero_events[-1]
        assert why in ("heartbeat lost", "tracking lost")
        assert t_zero - last_hb < 0.2, f"coils zeroed {1e3 * (t_zero - last_hb):.0f} ms late"
        assert np.all(server.backend_currents() == 0)
    # recording: the applied requests went to commands.csv (t_s, fx_uN, fy_uN)
    path = server.record_dir
    time.sleep(0.1)  # a few more loop periods with the coils off
    with open(path / "commands.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t_s", "fx_uN", "fy_uN"]
    fy = np.array([float(r["fy_uN"]) for r in rows])
    t = np.array([float(r["t_s"]) for r in rows])
    assert np.all(np.diff(t) > 0)
    assert np.any(np.isclose(fy, 6.0)) and fy[-1] == 0.0
    assert (path / "meta.json").exists() and (path / "frames.csv").exists()


def test_stop_latches_until_resume(server):
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    with connect(url, open_timeout=5) as ws:
        ws.recv(timeout=5)
        _drive(ws, 0.0, 5.0)
        assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=2)
        ws.send(json.dumps({"type": "stop"}))
        assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=1)
        for _ in range(10):  # driving on is ignored while stopped
            _drive(ws, 0.0, 5.0)
            time.sleep(0.02)
        assert np.all(server.backend_currents() == 0)
        ws.send(json.dumps({"type": "resume"}))
        # after resume, driving works again: keep the heartbeat going (as the page does) until
        # the loop has applied a command; on a loaded 2-core machine that can take > 200 ms
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not np.any(server.backend_currents() != 0):
            _drive(ws, 0.0, 5.0)
            time.sleep(0.02)
        assert np.any(server.backend_currents() != 0)
    # closing the socket zeroes at once (not after the heartbeat timeout)
    assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=0.2)


def test_scene_file_round_trip(tmp_path):
    """--scenario goes through the project's scenario loader (um / degrees in the file, SI
    out); its errors name the file."""
    from ufsmm_sim.commands.teleop import load_scene_file
    from ufsmm_sim.errors import ConfigError

    f = tmp_path / "s.yaml"
    f.write_text(
        "schema_version: 1\nname: t\nrobot: 2\nthreshold_uN: 20\n"
        "start_pose: {x_um: 100, y_um: -200, theta_deg: 90}\n"
        "parts:\n  - {name: p, shape: square, size_um: [150], thickness_um: 70,"
        " pose: {x_um: 0, y_um: 1000, theta_deg: 0}}\n"
        "obstacles:\n  - {name: w, size_um: [1000, 200],"
        " pose: {x_um: 0, y_um: 2000, theta_deg: 0}}\n"
        "tasks:\n  - {push: p, to: {x_um: 0, y_um: 1500}}\n"
    )
    scene, extra = load_scene_file(f)
    assert scene.parts[0].size_m == pytest.approx((1.5e-4,))
    assert scene.obstacles[0].pose == pytest.approx((0, 2e-3, 0))
    assert extra["robot"] == 2 and extra["threshold_uN"] == pytest.approx(20)
    assert extra["start_pose"] == pytest.approx((1e-4, -2e-4, math.pi / 2))
    shipped, extra = load_scene_file("square_assembly.yaml")  # a shipped scenario by name
    assert len(shipped.parts) == 4 and extra["robot"] == 3
    f.write_text("schema_version: 1\nname: t\nrobot: 2\nthreshold_uN: 20\nbogus: 1\n")
    with pytest.raises(ConfigError, match="s.yaml"):
        load_scene_file(f)


def test_cli_prints_a_tokened_url_and_serves_it(tmp_path):
    """``ufsmm-sim teleop --port 0 --record DIR`` as a person runs it; Ctrl-C ends it cleanly."""
    import os
    import re
    import signal
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(repo)}
    rec = tmp_path / "rec"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ufsmm_sim.cli", "teleop", "--port", "0", "--record", str(rec)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=repo,
    )
    try:
        line = proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/\?token=[\w-]+)", line)
        assert m, line
        assert _get(m.group(1)) == 200
        assert _get(m.group(1).split("?")[0]) == 401
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert (rec / "commands.csv").exists() and (rec / "meta.json").exists()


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
