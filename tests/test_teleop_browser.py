"""The teleoperation console in a real headless Chromium (Debian's chromium, driven by
Playwright's sync API; Playwright never downloads a browser here).

Needs: ``pip install playwright`` (the Python package only) and ``/usr/bin/chromium`` (or
``UFSMM_CHROMIUM``); skips naming whichever is missing.

Scene: robot 3 (Ky = 0.047 N/m, y range 10 uN) at the dish centre facing dish +y, a fixed wall
0.2 mm thick centred 0.8 mm ahead. Driving "up" with an 8 uN request pushes the probe into the
wall; the spring then carries the request less friction (~7 uN, twin check in
``tests/test_physics.py``-style numbers), well above the 3 uN threshold, so the readout turns
red. The force shown is the colour tracker's (``ufsmm_sim.tracking.color``, the default source);
without the tracker module it would be the twin's spring force labelled "truth (no tracker)";
the tests check which one the page shows.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import time

import numpy as np
import pytest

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

HAS_TRACKER = importlib.util.find_spec("ufsmm_sim.tracking.color") is not None
SOURCE = "colour tracker" if HAS_TRACKER else "truth (no tracker)"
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
def context(tmp_path_factory):
    profile = tmp_path_factory.mktemp("chromium-profile")  # fresh --user-data-dir
    with sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=ARGS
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
    page.evaluate("setTimeout(() => { const t = Date.now(); while (Date.now() - t < 800) {} }, 0)")
    assert _wait(lambda: len(server.zero_events) > n0, timeout=2)
    t_zero, why, t_hb = server.zero_events[n0]
    assert why == "heartbeat lost"
    assert t_zero - t_hb < 0.2, f"coils zeroed {1e3 * (t_zero - t_hb):.0f} ms after the last beat"
    assert np.all(server.backend_currents() == 0)
    page.keyboard.up("ArrowUp")
