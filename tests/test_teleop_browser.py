"""The teleoperation console in a real headless Chromium (Debian's chromium, driven by
Playwright's sync API; Playwright never downloads a browser here): one page driving, two pages
(take-over, STOP from a viewer), real-time pacing of a key hold, the page's own policy (token
out of the URL, its CSP, the layout at 1280 x 800), and the scenario runner's H.264 video
playing in the browser.

Needs: ``pip install playwright`` (the Python package only) and ``/usr/bin/chromium`` (or
``UFSMM_CHROMIUM``); skips naming whichever is missing.

Scene: robot 3 (Ky = 0.047 N/m, y range 10 uN) at the dish centre facing dish +y, a fixed wall
0.2 mm thick centred 0.8 mm ahead. Driving "up" with an 8 uN request pushes the probe into the
wall; the spring then carries the request less friction (~7 uN, twin check in
``tests/test_physics.py``-style numbers), well above the 3 uN threshold, so the readout turns
red. The force shown is the colour tracker's (``ufsmm_sim.tracking.color``).
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

# browser tests are one of the brief's heavy parts: slow lane (CI runs them)
pytestmark = pytest.mark.slow

pytest.importorskip("websockets", reason="teleop server needs the 'websockets' package (pip)")
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="browser tests need the 'playwright' package (pip)"
)

CHROMIUM = os.environ.get("UFSMM_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM):
    pytest.skip(
        f"browser tests need Chromium ({CHROMIUM} missing; apt install chromium)",
        allow_module_level=True,
    )

SOURCE = "colour tracker"
GREEN, RED = "rgb(22, 163, 74)", "rgb(220, 38, 38)"
THRESHOLD_UN = 3.0
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def server():
    from ufsmm_sim.commands.teleop import sim_factory
    from ufsmm_sim.scene import ObstacleSpec, SceneSpec
    from ufsmm_sim.teleop.server import TeleopServer

    scene = SceneSpec(obstacles=(ObstacleSpec("wall", (1.5e-3, 0.2e-3), (0.0, 0.8e-3, 0.0)),))
    srv = TeleopServer(sim_factory(scene), robot=3, threshold_uN=THRESHOLD_UN, port=0)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def pw():
    with sync_api.sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def context(pw, tmp_path_factory):
    profile = tmp_path_factory.mktemp("chromium-profile")  # fresh --user-data-dir
    # the test reads the page's state with string expressions (eval), which the page's own
    # content security policy forbids: this context bypasses it (the policy itself is tested
    # without the bypass in test_page_runs_under_its_csp)
    ctx = pw.chromium.launch_persistent_context(
        str(profile), executable_path=CHROMIUM, headless=True, args=ARGS, bypass_csp=True
    )
    yield ctx
    ctx.close()


def _wait(pred, timeout=5.0, every=0.005) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(every)
    return False


@pytest.fixture
def page(server, context):
    """A fresh twin (robot back at the start) and a page showing its frames."""
    gen = server.generation
    server.restart()
    assert _wait(lambda: server.generation > gen, timeout=20)
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(server.url)
    pg.wait_for_function("window.teleop.frames >= 5 && window.teleop.tel.ok", timeout=20000)
    pg.locator("#take").click()  # drive from this page
    pg.wait_for_function("window.teleop.tel.control === true", timeout=5000)
    pg.locator("#mag").fill("8")  # request magnitude, uN
    pg.locator("body").click(position={"x": 5, "y": 5})  # keyboard focus on the page
    yield pg
    if not pg.is_closed():
        pg.close()
    assert not errors, errors


def _color(pg, sel: str) -> str:
    return pg.evaluate(f"getComputedStyle(document.querySelector('{sel}')).color")


def test_frames_arrive_and_readout_labels_its_source(server, page):
    n0 = page.evaluate("window.teleop.frames")
    time.sleep(0.5)
    n1 = page.evaluate("window.teleop.frames")
    assert n1 - n0 >= 5, "frames stopped arriving"
    tel = page.evaluate("window.teleop.tel")
    assert tel["source"] == SOURCE and tel["control"] is True and tel["status"] == "twin"
    assert SOURCE in page.locator("#forcesrc").inner_text()
    assert page.locator("#tracking").inner_text() == "tracking: ok"
    # the canvas got the 384 x 384 ROI frames and is not blank
    size = page.evaluate(
        "[document.getElementById('video').width, document.getElementById('video').height]"
    )
    assert size == [384, 384]
    assert _color(page, "#fy") == GREEN


def test_keys_move_robot_push_turns_readout_red_stop_zeroes(server, page):
    y0 = server.backend_state().robot_pose[1]
    page.keyboard.down("ArrowUp")
    assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=2)
    # the robot moves along dish +y (towards the wall) in the twin's state
    assert _wait(lambda: server.backend_state().robot_pose[1] - y0 > 100e-6, timeout=3)
    # probe against the wall: the readout (tracked force) passes the threshold and turns red
    page.wait_for_function(
        f"window.teleop.tel.ok && window.teleop.tel.fy > {THRESHOLD_UN}", timeout=5000
    )
    tel = page.evaluate("window.teleop.tel")
    assert tel["source"] == SOURCE
    print(f"\nteleop loop while pushing ({SOURCE}): {tel['fps']} fps, {tel['loop_ms']} ms/iter")
    page.wait_for_function(
        f"getComputedStyle(document.getElementById('fy')).color === '{RED}'", timeout=2000
    )
    # the verdict is on the threshold's axis (here |F|), so both readouts turn red together
    assert _color(page, "#fx") == RED
    # STOP zeroes the coils, and keeps them zero while the key is pressed again
    page.locator("#stop").click()
    assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=1)
    page.keyboard.down("ArrowUp")
    time.sleep(0.3)
    assert np.all(server.backend_currents() == 0)
    assert page.evaluate("window.teleop.tel.stopped") is True
    page.keyboard.up("ArrowUp")
    page.locator("#resume").click()
    page.wait_for_function("window.teleop.tel.stopped === false", timeout=2000)
    # released: the spring relaxes, the readout goes back to green
    page.wait_for_function(
        f"getComputedStyle(document.getElementById('fy')).color === '{GREEN}'", timeout=5000
    )


def test_closing_the_page_zeroes_coils_within_200_ms(server, page):
    page.keyboard.down("ArrowLeft")
    assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=2)
    # driving steadily (the tracker can drop a frame as the robot starts to turn, which
    # zeroes the coils for that frame: that is the tracking-lost trip, not the close)
    x0 = server.backend_state().robot_pose[0]
    assert _wait(lambda: server.backend_state().robot_pose[0] - x0 < -100e-6, timeout=3)
    assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=1)
    n0 = len(server.zero_events)
    t0 = time.monotonic()
    page.close()
    assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=1)
    t_zero, why, _ = server.zero_events[n0]
    # Clock starts before Playwright even sends the close command, so this includes the
    # browser's tab teardown; the server's part (socket close -> coils off) is a few ms.
    # Chromium hides the page before closing it, and the page's visibilitychange handler
    # sends a zero request first ("zero request"); otherwise the socket close does it ("page
    # closed"). The socket-close path alone is tested in test_teleop.py, the watchdog below.
    # "tracking lost" only if a dropped frame happened to land in these few ms: the coils
    # were zero then and the closed page cannot turn them back on (checked below)
    assert why in ("zero request", "page closed", "no client", "heartbeat lost", "tracking lost")
    assert t_zero - t0 < 0.2, f"coils zeroed {1e3 * (t_zero - t0):.0f} ms after closing"
    time.sleep(0.3)
    assert np.all(server.backend_currents() == 0)


def test_frozen_page_trips_the_heartbeat_watchdog(server, page):
    """A page that hangs (socket open, no heartbeats): coils off within 200 ms of the last
    heartbeat the server saw (timeout 120 ms + 10 ms poll)."""
    page.keyboard.down("ArrowUp")
    assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=2)
    n0 = len(server.zero_events)
    # the page stops talking with its socket open (a hung page; without burning a core in a
    # busy loop, which on a 2-core machine would starve the server it is testing)
    page.evaluate("WebSocket.prototype.send = function () {}")
    assert _wait(lambda: len(server.zero_events) > n0, timeout=2)
    t_zero, why, t_hb = server.zero_events[n0]
    assert why == "heartbeat lost"
    assert t_zero - t_hb < 0.2, f"coils zeroed {1e3 * (t_zero - t_hb):.0f} ms after the last beat"
    assert np.all(server.backend_currents() == 0)
    page.keyboard.up("ArrowUp")


def _new_page(server, context):
    pg = context.new_page()
    pg.goto(server.url)
    pg.wait_for_function("window.teleop.frames >= 3", timeout=20000)
    return pg


def test_two_pages_take_over_and_stop_from_the_viewer(server, page, context):
    """The driver drives; a second page watches: its held key does nothing, its STOP stops
    (shown on both pages), taking control is one explicit click and the first page becomes a
    viewer; when the driver closes, the viewer's held key does not take over."""
    viewer = _new_page(server, context)
    try:
        assert "view only" in viewer.locator("#control").inner_text()
        assert viewer.locator("#take").is_visible()
        viewer.locator("body").click(position={"x": 5, "y": 5})
        viewer.keyboard.down("ArrowUp")  # a viewer's key: ignored
        time.sleep(0.4)
        assert np.all(server.backend_currents() == 0)
        viewer.keyboard.up("ArrowUp")
        page.keyboard.down("ArrowUp")  # the driver's key drives
        assert _wait(lambda: np.any(server.backend_currents() != 0), timeout=3)
        viewer.locator("#stop").click()  # STOP from the viewer acts at once ...
        assert _wait(lambda: np.all(server.backend_currents() == 0), timeout=0.5)
        for pg in (page, viewer):  # ... and both pages show it
            pg.wait_for_function("window.teleop.tel.stopped === true", timeout=2000)
            assert pg.locator("#control").inner_text() == "STOPPED"
        page.keyboard.up("ArrowUp")
        page.locator("#resume").click()
        page.wait_for_function("window.teleop.tel.stopped === false", timeout=2000)
        # take-over: explicit, and the first page becomes a viewer
        viewer.locator("#take").click()
        viewer.wait_for_function("window.teleop.tel.control === true", timeout=3000)
        page.wait_for_function("window.teleop.tel.control === false", timeout=3000)
        page.keyboard.down("ArrowUp")
        time.sleep(0.3)
        assert np.all(server.backend_currents() == 0)
        page.keyboard.up("ArrowUp")
        # the threshold set on one page is shown on the other
        viewer.locator("#threshold").fill("4.5")
        viewer.locator("#threshold").dispatch_event("change")
        page.wait_for_function("window.teleop.tel.threshold === 4.5", timeout=2000)
        assert page.locator("#threshold").input_value() == "4.5"
        # the driver (now the second page) closes while the first page holds a key: nobody drives
        page.locator("body").click(position={"x": 5, "y": 5})
        page.keyboard.down("ArrowUp")
        viewer.close()
        time.sleep(0.6)
        assert np.all(server.backend_currents() == 0)
        assert "nobody drives" in page.locator("#control").inner_text()
        page.keyboard.up("ArrowUp")
    finally:
        server.state.threshold_uN = THRESHOLD_UN
        if not viewer.is_closed():
            viewer.close()


def test_key_hold_moves_the_robot_in_wall_time(server, page):
    """Real-time pacing: a 0.6 s key hold advances the twin by 0.6 s of simulated time
    (within 0.1 s), so the distance a hold moves the robot does not depend on the frame rate."""
    page.locator("#mag").fill("3")
    s0 = server.backend_state().t_s
    t0 = time.monotonic()
    page.keyboard.down("ArrowDown")  # away from the wall
    time.sleep(0.6)
    page.keyboard.up("ArrowDown")
    s1, t1 = server.backend_state().t_s, time.monotonic()
    assert (s1 - s0) == pytest.approx(t1 - t0, abs=0.1)
    tel = page.evaluate("window.teleop.tel")
    assert tel["realtime"] is None or tel["realtime"] > 0.9
    assert page.locator("#pace").inner_text() == "sim: real time"


def test_page_hygiene(server, page):
    """The token leaves the address bar; numbers never read -0.00; the plot's scale follows
    sub-uN forces; at 1280 x 800 the whole video and the key help are in view."""
    assert "token" not in page.url
    assert page.evaluate("fmt(-0.001)") == "0.00" and page.evaluate("fmt(-1.234)") == "-1.23"
    assert page.evaluate("fmt(-0.3, 0)") == "0" and page.evaluate("fmt(-2.6, 0)") == "-3"
    # a 0.3 uN push under a 3 uN threshold fills a third of the plot (the first wave's scale
    # never went below 1.5 x the threshold, 4.5 uN, so it was a flat line)
    assert page.evaluate("plotScale(0.3, 3)") == pytest.approx(0.9)
    assert page.evaluate("plotScale(12, 3)") == pytest.approx(13.8)
    page.set_viewport_size({"width": 1280, "height": 800})
    time.sleep(0.3)
    box = page.locator("#video").bounding_box()
    help_box = page.locator("#left .small").bounding_box()
    assert box["y"] + box["height"] <= 800 and help_box["y"] + help_box["height"] <= 800
    assert page.locator("#stop").bounding_box()["y"] < 800


def test_page_runs_under_its_csp(server, pw, tmp_path_factory):
    """Without the test harness's CSP bypass: the page's inline script and style run under
    its own policy (they are allowed by hash) and frames arrive."""
    profile = tmp_path_factory.mktemp("chromium-csp")
    ctx = pw.chromium.launch_persistent_context(
        str(profile), executable_path=CHROMIUM, headless=True, args=ARGS
    )
    try:
        pg = ctx.new_page()
        violations = []
        pg.on(
            "console", lambda m: violations.append(m.text) if "Content Security" in m.text else None
        )
        pg.goto(server.url)
        pg.wait_for_selector("#link.good", timeout=20000)  # the script ran and connected
        pg.wait_for_selector("#tracking.good", timeout=20000)  # frames with telemetry
        assert not violations, violations
    finally:
        ctx.close()


def test_scenario_video_plays_in_chromium(tmp_path, context):
    """The scenario runner's video.mp4 (H.264, yuv420p) decodes in the browser."""
    import http.server
    import threading

    from ufsmm_sim.video import H264Writer  # the scenario runner's VideoSink writes with it

    rgb = np.zeros((64, 80, 3), np.uint8)
    with H264Writer(tmp_path / "v.mp4", 40.0, (80, 64)) as w:
        for i in range(40):
            rgb[:] = (i * 6, 100, 255 - i * 6)
            w.write(rgb)
    (tmp_path / "index.html").write_text('<video id="v" src="v.mp4" muted></video>')

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **kw):
            super().__init__(*a, directory=str(tmp_path), **kw)

        def log_message(self, *a):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    pg = context.new_page()
    try:
        pg.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        pg.wait_for_function("document.getElementById('v').readyState >= 2", timeout=10000)
        dims = pg.evaluate("[v.videoWidth, v.videoHeight, v.duration]")
        assert dims[0] == 80 and dims[1] == 64 and dims[2] == pytest.approx(1.0, abs=0.05)
    finally:
        pg.close()
        httpd.shutdown()
        httpd.server_close()
