"""Teleoperation console without a browser: the pure control logic, the access token, the
server-side watchdog driven by a scripted WebSocket client, and recording for replay.

Browser tests (real headless Chromium) are in ``test_teleop_browser.py``.
"""

from __future__ import annotations

import contextlib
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
        ws.send(json.dumps({"type": "take"}))
        # a page's 40 ms heartbeat, here 20 ms, until the coils are on (the first frames of a
        # session are the tracker's baseline; a loaded machine makes them slow)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and not np.any(server.backend_currents() != 0):
            _drive(ws, 0.0, 6.0)
            time.sleep(0.02)
        for _ in range(10):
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
        ws.send(json.dumps({"type": "take"}))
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


# ------------------------------------------------------------------- access and control
def _raw_http(port: int, request: bytes) -> bytes:
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(request)
        data = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return data
            data += chunk


def test_page_access_rules(server):
    """Host must name the server (DNS rebinding), GET only, the token moves to an HttpOnly
    cookie, and the page carries a content security policy that forbids framing."""
    port, tok = server.port, server.token
    ok = _raw_http(port, f"GET /?token={tok} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    head = ok.split(b"\r\n\r\n")[0].decode()
    assert head.startswith("HTTP/1.1 200")
    assert f"ufsmm_token={tok}; HttpOnly; SameSite=Strict" in head
    csp = next(h for h in head.split("\r\n") if h.startswith("Content-Security-Policy"))
    assert "frame-ancestors 'none'" in csp and "script-src 'sha256-" in csp
    assert "unsafe-inline" not in csp and "X-Frame-Options: DENY" in head
    # the cookie alone is enough (the page drops the token from its URL)
    ck = _raw_http(
        port,
        f"GET / HTTP/1.1\r\nHost: localhost:{port}\r\nCookie: ufsmm_token={tok}\r\n\r\n".encode(),
    )
    assert ck.startswith(b"HTTP/1.1 200")
    evil = _raw_http(
        port, f"GET /?token={tok} HTTP/1.1\r\nHost: evil.example:{port}\r\n\r\n".encode()
    )
    assert evil.startswith(b"HTTP/1.1 403")
    for method in ("POST", "OPTIONS", "PUT"):
        r = _raw_http(
            port,
            f"{method} /?token={tok} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode(),
        )
        assert r.startswith(b"HTTP/1.1 405"), (method, r[:80])


def test_at_most_four_pages(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from ufsmm_sim.teleop.server import MAX_CLIENTS

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    with contextlib.ExitStack() as stack:
        for _ in range(MAX_CLIENTS):
            stack.enter_context(connect(url, open_timeout=5))
        with pytest.raises(InvalidStatus) as exc, connect(url, open_timeout=5):
            pass
        assert exc.value.response.status_code == 503


def _tel(ws, timeout=5.0) -> dict:
    """The telemetry of a frame sent after this call (older queued frames are skipped)."""
    import struct

    t_call = time.time() * 1e3
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        msg = ws.recv(timeout=timeout)
        if isinstance(msg, bytes):
            (n,) = struct.unpack(">I", msg[:4])
            tel = json.loads(msg[4 : 4 + n])
            if tel["wall_ms"] >= t_call:
                return tel
    raise TimeoutError("no frame")


def test_one_driver_take_over_stop_and_threshold_from_a_viewer(server):
    """Two pages: only the one that took control drives; a viewer's held key never drives,
    not even when the driver leaves; STOP and the threshold from the viewer act at once and
    both pages show them; taking control is explicit."""
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    with connect(url, open_timeout=5) as a, connect(url, open_timeout=5) as b:
        a.recv(timeout=5), b.recv(timeout=5)
        a.send(json.dumps({"type": "take"}))
        assert _wait(lambda: _tel(a)["control"] is True, timeout=3)
        assert _tel(b)["control"] is False
        for _ in range(30):  # the viewer holds a key: ignored
            _drive(b, 0.0, 5.0)
            time.sleep(0.01)
        assert np.all(server.backend_currents() == 0)
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not np.any(server.backend_currents() != 0):
            _drive(a, 0.0, 5.0)
            time.sleep(0.02)
        assert np.any(server.backend_currents() != 0)
        # the viewer changes the threshold: applied and shown on both pages
        b.send(json.dumps({"type": "threshold", "uN": 4.5}))
        assert _wait(lambda: _tel(a)["threshold"] == 4.5 and _tel(b)["threshold"] == 4.5)
        # STOP from the viewer: coils off at once, shown to both, the driver cannot drive on
        b.send(json.dumps({"type": "stop"}))
        assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=0.5)
        for _ in range(10):
            _drive(a, 0.0, 5.0)
            time.sleep(0.02)
        assert np.all(server.backend_currents() == 0)
        ta, tb = _tel(a), _tel(b)
        assert ta["stopped"] and tb["stopped"] and tb["stopped_by"] == ta["stopped_by"]
        b.send(json.dumps({"type": "resume"}))  # resume is the driver's
        time.sleep(0.1)
        assert _tel(a)["stopped"]
        a.send(json.dumps({"type": "resume"}))
        assert _wait(lambda: not _tel(a)["stopped"])
        # the driver leaves while the viewer holds a key: nobody drives
        a.close()
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            _drive(b, 0.0, 5.0)
            time.sleep(0.02)
        assert np.all(server.backend_currents() == 0)
        assert _tel(b)["driver"] is None
        # until it takes control explicitly
        b.send(json.dumps({"type": "take"}))
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not np.any(server.backend_currents() != 0):
            _drive(b, 0.0, 5.0)
            time.sleep(0.02)
        assert np.any(server.backend_currents() != 0)
    server.state.threshold_uN = 3.0


@pytest.mark.slow
def test_watchdog_latency_has_margin(server):
    """The stated budget: a trip lands <= heartbeat timeout + poll + one command after the
    last heartbeat (120 + 10 + ~1 ms), under the 200 ms limit with >= 50 ms to spare. Measured
    over 10 silent-page trips; each must stay under 200 ms, the median under 150 ms."""
    from websockets.sync.client import connect

    cfg = server.console.cfg
    assert cfg.heartbeat_timeout_s + cfg.poll_s <= 0.2 - 0.05
    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    lat = []
    with connect(url, open_timeout=5) as ws:
        ws.recv(timeout=5)
        ws.send(json.dumps({"type": "take"}))
        for trial in range(15):
            if len(lat) >= 10:
                break
            # drive until the coils are on (a frame slower than the 120 ms stale-video limit
            # on a loaded machine is a trip of its own), a little longer, then go silent
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end and not np.any(server.backend_currents() != 0):
                _drive(ws, 0.0, 2.0 if trial % 2 else -2.0)
                time.sleep(0.02)
            for _ in range(5):
                _drive(ws, 0.0, 2.0 if trial % 2 else -2.0)
                time.sleep(0.02)
            n0 = len(server.zero_events)
            _wait(lambda n0=n0: len(server.zero_events) > n0, timeout=2)
            hb = [e for e in server.zero_events[n0:] if e[1] == "heartbeat lost"]
            if hb:
                lat.append(hb[0][0] - hb[0][2])
    assert len(lat) >= 8, lat
    print(f"\nwatchdog trip after the last heartbeat: median {1e3 * np.median(lat):.0f} ms, "
          f"max {1e3 * max(lat):.0f} ms over {len(lat)} trips")  # fmt: skip
    assert max(lat) < 0.2 and np.median(lat) < 0.15


@pytest.mark.slow
def test_twin_is_paced_to_wall_time(server):
    """Simulated time follows wall time, also when frames take longer than the camera period
    (a slow tracker, a loaded machine): the same key hold moves the robot the same way. With
    every frame's perception slowed by 20 ms (ticks of ~35-50 ms against a 25 ms period), the
    twin still advances 1 s per wall second within 10 % (it can catch up with frames of up to
    four camera periods)."""
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    perception = server.console.current.perception
    orig = perception.update

    def slow(frame):
        time.sleep(0.02)
        return orig(frame)

    with connect(url, open_timeout=5) as ws:
        ws.recv(timeout=5)
        for slowed in (False, True):
            if slowed:
                perception.update = slow
            try:
                time.sleep(0.5)  # settle
                s0, w0 = server.backend_state().t_s, time.monotonic()
                time.sleep(2.0)
                s1, w1 = server.backend_state().t_s, time.monotonic()
            finally:
                perception.update = orig
            rate = (s1 - s0) / (w1 - w0)
            print(f"\nsim / wall over 2 s ({'slowed' if slowed else 'normal'} frames): {rate:.3f}")
            assert rate == pytest.approx(1.0, abs=0.1)


def test_edge_guard_drops_only_the_outward_pull():
    """Near the border of the camera view a request that would pull the robot further out
    loses that component (the rest is applied: the operator can always come back)."""
    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.control.controller import Observation
    from ufsmm_sim.pixels import view_half_extent_m
    from ufsmm_sim.teleop.console import _pull_bounds
    from ufsmm_sim.teleop.operator import EDGE_NOTE, ConsoleOperator

    robot, rig = load_robot(3), load_rig()
    (x0, x1), (y0, y1) = _pull_bounds(robot, rig.camera)
    hx, hy = view_half_extent_m(rig.camera)
    g = robot.geometry
    assert x1 == pytest.approx(hx - math.hypot(g.width, g.height) / 2 - 0.1e-3)
    op = ConsoleOperator()
    op.bounds_m = ((x0, x1), (y0, y1))
    op.set_request(Request(4.0, 3.0))  # out through +x, and +y
    inside = op.act(Observation(0.0, True, np.array([0.0, 0.0, 0.0]), np.zeros(2)))
    assert np.allclose(inside.force_N, [4e-6, 3e-6]) and op.note == ""
    at_edge = op.act(Observation(0.0, True, np.array([x1 + 1e-5, 0.0, 0.0]), np.zeros(2)))
    assert np.allclose(at_edge.force_N, [0.0, 3e-6]) and op.note == EDGE_NOTE
    op.set_request(Request(-4.0, 0.0))  # back in: applied
    back = op.act(Observation(0.0, True, np.array([x1 + 1e-5, 0.0, 0.0]), np.zeros(2)))
    assert np.allclose(back.force_N, [-4e-6, 0.0])


def test_recentre_brings_a_lost_twin_back(server):
    """The way out of a robot driven off the view: 'recentre' puts the twin back at the view
    centre (parts stay), and tracking resumes."""
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{server.port}/ws?token={server.token}"
    con = server.console
    with connect(url, open_timeout=5) as ws:
        ws.recv(timeout=5)
        ws.send(json.dumps({"type": "take"}))
        _drive(ws, 0.0, 0.0)
        assert _wait(lambda: _tel(ws)["ok"] is True, timeout=10)  # past the baseline frames
        with con._blk:  # teleport the twin out of the camera's view (as if driven there)
            b = con.current.session.backend
            b.reset(pose=(5.5e-3, 0.0, 0.0))
        assert _wait(lambda: _tel(ws)["ok"] is False, timeout=5)
        assert "recentre" in _tel(ws)["hint"]
        ws.send(json.dumps({"type": "recentre"}))
        assert _wait(lambda: _tel(ws)["ok"] is True, timeout=10)
        x, y, _ = server.backend_state().robot_pose
        assert math.hypot(x, y) < 50e-6
