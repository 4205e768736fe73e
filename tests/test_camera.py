"""Camera twin: exact pixel scale, the rig's colours, ROI consistency, seeded effects, and
lossless session replay.

Expectations are independent of the renderer: the world -> pixel map of the module
docstring (orthographic, 6.17 um/px, origin at the image centre, rows along -y), the twin's
material colours converted to OpenCV HSV by hand, and the recorded frames themselves.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects, px_to_world, world_to_px
from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.colours import FIDUCIAL_HSV, SPRING_HSV


def in_boxes(hsv_pixels: np.ndarray, boxes) -> np.ndarray:
    ok = np.zeros(len(hsv_pixels), bool)
    for lo, hi in boxes:
        ok |= np.all((hsv_pixels >= lo) & (hsv_pixels <= hi), axis=1)
    return ok


def test_world_to_px_round_trip_and_convention():
    cam = load_rig().camera
    assert world_to_px([0.0, 0.0], cam).tolist() == [639.5, 511.5]
    # +x is image right, +y is image up (smaller row)
    np.testing.assert_allclose(world_to_px([6.17e-6, 6.17e-6], cam), [640.5, 510.5])
    pts = np.random.default_rng(0).uniform(-3e-3, 3e-3, (50, 2))
    np.testing.assert_allclose(
        px_to_world(world_to_px(pts, cam, (100, 40)), cam, (100, 40)), pts, atol=1e-12
    )


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (1.3e-3, -0.7e-3, 0.6), (-2.1e-3, 1.2e-3, -2.0)])
def test_rendered_fiducials_land_where_the_mapping_says(pose):
    """The centroid of each rendered fiducial disc (clean frame, colour-thresholded, float
    moments) is within 0.5 px of world_to_px of its known dish position."""
    sim = SimBackend(robot=2)
    sim.reset(pose=pose)
    sim.camera.effects = CameraEffects.clean()
    frame = sim.grab_frame()
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    g = sim.robot.geometry
    for name, local in (("green", g.body_fiducial), ("red", g.probe_fiducial)):
        mask = np.zeros(hsv.shape[:2], np.uint8)
        for lo, hi in FIDUCIAL_HSV[name]:
            mask |= cv2.inRange(hsv, np.array(lo), np.array(hi))
        m = cv2.moments(mask, binaryImage=True)
        assert m["m00"] > 50, name
        centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        world = [x + c * local[0] - s * local[1], y + s * local[0] + c * local[1]]
        expected = world_to_px(world, sim.rig.camera)
        assert np.hypot(*(centroid - expected)) < 0.5, (name, centroid, expected)


@pytest.mark.parametrize("robot_id", range(1, 8))
def test_colours_fall_in_the_tracker_ranges(robot_id):
    """Every Table I robot: the rendered spring pixels fall in the tracker's class for its
    colour, the fiducials in theirs, and the backlit background in none of them (default
    effects: vignetting, defocus, noise)."""
    sim = SimBackend(robot=robot_id, seed=robot_id)
    sim.reset(pose=(0.5e-3, 0.3e-3, 0.4))
    frame = sim.grab_frame()
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    truth = frame.truth
    spring_boxes = SPRING_HSV[sim.robot.spring_colour]
    # sample the spring's beams at known geometry: centres of the outermost beams
    g = sim.robot.geometry
    x, y, th = truth["robot_pose_m"]
    c, s = math.cos(th), math.sin(th)
    x_beam = g.width / 2 - g.rail_width - g.spring_beam_width / 2
    for sx in (-1, 1):
        lx, ly = sx * x_beam, g.spring_y_centre
        px = world_to_px([x + c * lx - s * ly, y + s * lx + c * ly], sim.rig.camera)
        patch = hsv[int(px[1]) - 1 : int(px[1]) + 2, int(px[0]) - 1 : int(px[0]) + 2].reshape(-1, 3)
        assert in_boxes(patch, spring_boxes).mean() >= 0.8, (sim.robot.spring_colour, patch)
    for key, colour in (("fiducial_body_px", "green"), ("fiducial_probe_px", "red")):
        cx, cy = (int(round(v)) for v in truth[key])
        patch = hsv[cy - 1 : cy + 2, cx - 1 : cx + 2].reshape(-1, 3)
        assert in_boxes(patch, FIDUCIAL_HSV[colour]).all(), (colour, patch)
    background = hsv[::40, ::40].reshape(-1, 3)
    background = background[background[:, 2] > 120]  # the dish, not dark bodies
    for boxes in [*SPRING_HSV.values(), *FIDUCIAL_HSV.values()]:
        assert in_boxes(background, boxes).mean() < 0.001


def test_roi_matches_the_same_window_of_a_full_frame():
    """An ROI render equals the window cut from a full frame: mean absolute difference
    < 1 grey level away from the window edges (defocus blurs across the edge)."""
    sim = SimBackend(robot=3)
    sim.reset(pose=(0.2e-3, -0.4e-3, 0.7))
    sim.camera.effects = CameraEffects(motion_blur=False, full_well_e=0, read_noise_dn=0)
    full = sim.camera.grab().rgb.astype(float)
    roi = (560, 480, 256, 192)
    win = sim.camera.grab(roi)
    assert win.origin_px == (560, 480) and win.rgb.shape == (192, 256, 3)
    cut = full[480 : 480 + 192, 560 : 560 + 256]
    inner = (slice(4, -4), slice(4, -4))
    assert np.abs(win.rgb.astype(float)[inner] - cut[inner]).mean() < 1.0


def test_effects_are_seeded_and_switchable():
    def frame(seed, **eff):
        sim = SimBackend(robot=3, seed=seed)
        sim.camera.set_effects(**eff)
        return sim.grab_frame().rgb.astype(int)

    a, b, c = frame(1), frame(1), frame(2)
    np.testing.assert_array_equal(a, b)
    noise = np.abs(a - c)
    assert noise.mean() > 0.5  # different seed, different sensor noise
    quiet = frame(1, full_well_e=0.0, read_noise_dn=0.0, defocus_sigma_px=0.0)
    assert (
        np.abs(frame(2, full_well_e=0.0, read_noise_dn=0.0, defocus_sigma_px=0.0) - quiet).max()
        == 0
    )
    # vignetting 0.3: brightness 1 - 0.3 r^2 with r^2 = 0.98 at pixel (5, 5) -> 0.706 of the
    # centre's (no defocus/noise here; the bare dish there)
    vig = frame(1, full_well_e=0.0, read_noise_dn=0.0, defocus_sigma_px=0.0, vignetting=0.3)
    r2 = ((5 - 639.5) ** 2 + (5 - 511.5) ** 2) / (640**2 + 512**2)
    assert vig[5, 5].mean() / vig[300, 300].mean() == pytest.approx(
        (1 - 0.3 * r2) / (1 - 0.3 * ((300 - 639.5) ** 2 + (300 - 511.5) ** 2) / (640**2 + 512**2)),
        abs=0.01,
    )


def test_motion_blur_smears_a_moving_robot():
    """A robot moving at ~10 mm/s (the rig's top speed) during a 4 ms exposure moves ~6 px:
    its dark edge along the motion is spread over several pixels, sharp when blur is off.
    The robot is driven by an external force at its drag centre of drag x 10 mm/s (no coil
    gives 10 mm/s at the dish centre: the coils are sized so nothing exceeds 12 mm/s)."""
    from ufsmm_sim.geometry import film_drag_N_s_m

    sim = SimBackend(robot=2)
    sim.reset(pose=(0.0, -1e-3, 0.0))
    sim.apply_robot_force([0.0, film_drag_N_s_m(sim.robot, sim.rig) * 10e-3], at_centroid=True)
    sim.step(0.1)
    assert np.hypot(*sim.state().robot_vel[:2]) > 8e-3
    sim.camera.effects = CameraEffects(
        vignetting=0, defocus_sigma_px=0, full_well_e=0, read_noise_dn=0
    )
    blurred = sim.camera.grab().rgb[..., 1].astype(float)
    sim.camera.set_effects(motion_blur=False)
    sharp = sim.camera.grab().rgb[..., 1].astype(float)
    # count intermediate grey levels (edge pixels) in a column through the robot
    col = int(round(sim.camera.truth()["robot_px"][0]))
    mid = lambda img: int(np.sum((img[:, col] > 40) & (img[:, col] < 160)))  # noqa: E731
    assert mid(blurred) >= mid(sharp) + 6


def test_recorded_session_replays_with_identical_pixels(tmp_path):
    """twin --record writes lossless PNGs: reading the folder back gives the very pixels
    the tracker saw (and frames.csv has one row per frame)."""
    from ufsmm_sim.session import SessionReader, SessionWriter
    from ufsmm_sim.tracking.sources import ImageFolderSource

    sim = SimBackend(robot=3, seed=4)
    sim.set_currents([0.0, 0.0, 1.0, 0.0])
    frames = []
    with SessionWriter(tmp_path / "s", sim=sim) as w:
        w.write(None, state=sim.state())  # a strided row without an image is skipped
        sim.step(0.025)
        for _ in range(4):
            f = sim.grab_frame()
            frames.append(f.rgb)
            w.write(f, state=sim.state())
            sim.step(0.025)
    source = list(ImageFolderSource(tmp_path / "s" / "frames"))
    back = [f.rgb for f in source]
    assert len(back) == 4
    # timestamps come from the session's frames.csv one folder up (not index / fps)
    np.testing.assert_allclose([f.t_s for f in source], [0.025, 0.05, 0.075, 0.1], atol=1e-9)
    for a, b in zip(frames, back, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(SessionReader(tmp_path / "s")) == 5  # rows, incl. the one without an image


# ------------------------------------------------------------------ the spring that bends
def _spring_pieces(robot, deflection):
    """The drawn spring at ``deflection`` (robot frame, m) as shapely polygons by role:
    ``fixed`` (bonded to the frame), ``probe`` (carried by the probe) and ``driven`` (the
    bent U-turns), from :mod:`ufsmm_sim.spring_drawing`'s description."""
    from shapely.affinity import rotate, translate
    from shapely.geometry import Polygon, box

    from ufsmm_sim.geometry import robot_shape
    from ufsmm_sim.spring_drawing import spring_drawing

    dr = spring_drawing(robot_shape(robot).spring_meander)
    dx, dy = deflection

    def turned(b, a):
        c = b.centre[:2]
        return rotate(Polygon(b.corners_xy()), a, origin=c, use_radians=True)

    fixed = [turned(b, a) for b, a in zip(dr.fixed, dr.fixed_angles, strict=True)]
    probe = [
        translate(turned(b, a), dx, dy) for b, a in zip(dr.probe, dr.probe_angles, strict=True)
    ]
    cen, ang, half = dr.driven(deflection)
    driven = [
        translate(rotate(box(-h[0], -h[1], h[0], h[1]), a, origin=(0, 0), use_radians=True), *c)
        for c, a, h in zip(cen, ang, half, strict=True)
    ]
    return fixed, probe, driven


def _to_px(poly, pose, cam):
    """A robot-frame polygon -> image-pixel vertex array (k, 2)."""
    from ufsmm_sim.geometry import to_dish

    return world_to_px(to_dish(pose, np.asarray(poly.exterior.coords)), cam)


def _raster(polys, pose, cam, shape):
    """Pixels whose centres lie inside the union of robot-frame ``polys`` (bool image)."""
    from shapely import contains_xy
    from shapely.ops import unary_union

    from ufsmm_sim.geometry import to_robot

    u = unary_union([p for p in polys if not p.is_empty])
    m = np.zeros(shape, bool)
    if u.is_empty:
        return m
    corners = np.concatenate([_to_px(g, pose, cam) for g in getattr(u, "geoms", [u])])
    c0, r0 = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0)
    c1, r1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + 1, (shape[1], shape[0]))
    cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    local = to_robot(pose, px_to_world(np.c_[cc.ravel(), rr.ravel()].astype(float), cam))
    m[r0:r1, c0:c1] = contains_xy(u, local[:, 0], local[:, 1]).reshape(cc.shape)
    return m


def test_spring_mesh_outlines_are_the_drawn_pieces():
    """The one mesh the camera draws the spring with (``SpringDrawing.corners``, moved by
    numpy) against the pieces built independently with shapely (rotated about their centres,
    the probe's moved by the deflection): the same outlines to 1e-12 m, for random robots
    and deflections within the stops, counter-clockwise (the top faces face the camera)."""
    from shapely.geometry import Polygon

    from ufsmm_sim.geometry import robot_shape
    from ufsmm_sim.spring_drawing import spring_drawing

    rng = np.random.default_rng(1814)
    for rid in rng.choice(np.arange(1, 8), 3, replace=False):
        robot = load_robot(int(rid))
        dr = spring_drawing(robot_shape(robot).spring_meander)
        d = rng.uniform(-1, 1, 2) * np.asarray(robot.deflection_limit_m)
        fixed, probe, driven = _spring_pieces(robot, d)
        want = [*fixed, *probe, *driven]
        got = dr.corners(d)
        assert got.shape == (dr.n_pieces, 4, 2) == (len(want), 4, 2)
        for poly, quad in zip(want, got, strict=True):
            q = Polygon(quad)
            assert q.exterior.is_ccw
            assert poly.symmetric_difference(q).area < 1e-18, (rid, poly, quad)


def test_spring_bends_with_the_deflection():
    """Issue 14 item 4. Random robots, poses and deflections (full travel on each axis and
    one random deflection within the stops), clean frames. The rendered spring (its HSV
    class) is two continuous pieces (one meander per side), and it is, to 0.5 % of its
    pixels, the set of pixel centres inside the exact outline of the drawn meander at that
    deflection (shapely union of the moved and bent pieces of ufsmm_sim.spring_drawing), so
    nothing covers it; the pieces bonded to the frame fill their rest outline and the corners
    and arms at the probe end fill their outline moved by the deflection (>= 97 %); no
    spring pixel lies on the probe's disc (which carries the fiducial); back at rest the
    spring's pixels are those of the first rest frame."""
    from shapely.geometry import Point
    from shapely.ops import unary_union

    rng = np.random.default_rng(14)
    cam = load_rig().camera
    px = cam.pixel_size_m
    for rid in rng.choice(np.arange(1, 8), 3, replace=False):
        sim = SimBackend(robot=int(rid))
        sim.camera.effects = CameraEffects.clean()
        pose = (rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-np.pi, np.pi))
        sim.reset(pose=pose)
        lim = np.asarray(sim.robot.deflection_limit_m)
        boxes = SPRING_HSV[sim.robot.spring_colour]
        g = sim.robot.geometry

        def spring_mask(sim=sim, boxes=boxes):
            hsv = cv2.cvtColor(sim.grab_frame().rgb, cv2.COLOR_RGB2HSV)
            return in_boxes(hsv.reshape(-1, 3), boxes).reshape(hsv.shape[:2])

        sim.set_deflection((0.0, 0.0))
        rest = spring_mask()
        shape = rest.shape
        draws = [np.array(a) * lim for a in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        draws.append(rng.uniform(-1, 1, 2) * lim)
        for d in draws:
            sim.set_deflection(d)
            m = spring_mask()
            n, _ = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
            assert n - 1 == 2, (rid, d, n - 1)
            fixed, probe, driven = _spring_pieces(sim.robot, d)
            # the rendered spring is the drawn meander: the pixels whose centres lie inside
            # the exact outline of its moved and bent pieces (so nothing covers it either)
            drawn = _raster([*fixed, *probe, *driven], pose, cam, shape)
            assert (m ^ drawn).sum() <= 0.005 * drawn.sum(), (rid, d, (m ^ drawn).sum())
            for region in (unary_union(fixed), unary_union(probe)):
                inner = _raster([region.buffer(-px)], pose, cam, shape)
                assert m[inner].mean() >= 0.97, (rid, d, m[inner].mean())
            disc = Point(g.probe_fiducial[0] + d[0], g.probe_fiducial[1] + d[1]).buffer(
                g.probe_disc_diameter / 2 - px
            )
            assert not m[_raster([disc], pose, cam, shape)].any(), (rid, d)
        sim.set_deflection((0.0, 0.0))
        np.testing.assert_array_equal(spring_mask(), rest)


@pytest.mark.parametrize("robot_id", range(1, 8))
def test_drawn_spring_at_rest_is_the_geometry_meander(robot_id):
    """At zero deflection the drawn pieces (bonded, probe-borne and the U-turn pieces) are
    the rounded meander of ufsmm_sim.geometry: their union's outline lies within 0.5 um
    (a twelfth of a pixel) of the centreline buffered by d1 / 2 (shapely, flat ends), and it
    is that meander: three legs per side at the pitch (x3 - d1) / 2 = 90 um, the outer one
    flush with the rail, the turns' apexes on the band's front and rear edges
    (y_c +- l2 / 2), all in the spring window and >= 5 um (the layout's clearance) from
    the probe disc; every driven piece is what the model was built with."""
    from shapely.geometry import LineString, Point
    from shapely.ops import unary_union

    from ufsmm_sim.catalog import load_robot
    from ufsmm_sim.geometry import robot_shape
    from ufsmm_sim.spring_drawing import spring_drawing

    robot = load_robot(robot_id)
    g = robot.geometry
    meander = robot_shape(robot).spring_meander
    hw = g.spring_beam_width / 2
    drawn = unary_union([p for group in _spring_pieces(robot, (0.0, 0.0)) for p in group])
    for side, sx in ((0, -1), (1, 1)):
        line = meander.centreline(side)
        ideal = LineString(line).buffer(hw, cap_style="flat", join_style="round")
        half = [p for p in getattr(drawn, "geoms", [drawn]) if p.centroid.x * sx > 0]
        assert len(half) == 1, (robot_id, side, len(half))
        assert half[0].hausdorff_distance(ideal) <= 0.5e-6, (robot_id, side)
        # the rule, from the layout's numbers: legs (vertical tangents at mid-depth)
        pitch = (g.spring_meander_width - g.spring_beam_width) / 2
        assert math.isclose(pitch, 90e-6, rel_tol=1e-9)
        legs_x = np.array([g.window_half_width - hw - k * pitch for k in range(3)])
        mid = np.isclose(line[:, 1], g.spring_y_centre, atol=1e-12)
        np.testing.assert_allclose(np.sort(np.abs(line[mid, 0]))[::-1][:3], legs_x, atol=1e-12)
        bounds = ideal.bounds  # x0, y0, x1, y1 (the drawing: within 0.5 um of it)
        assert bounds[1] >= g.spring_y_centre - g.spring_beam_length / 2 - 1e-12
        assert bounds[3] <= g.spring_y_centre + g.spring_beam_length / 2 + 1e-12
        assert max(abs(bounds[0]), abs(bounds[2])) <= g.window_half_width + 1e-12
        disc = Point(*g.probe_fiducial).buffer(g.probe_disc_diameter / 2, 256)
        assert half[0].distance(disc) >= 5e-6 - 1e-9, (robot_id, half[0].distance(disc))
    dr = spring_drawing(meander)
    cen, ang, half_sizes = dr.driven((0.0, 0.0))
    rest = np.array([[b.centre[0], b.centre[1], b.half[0], b.half[1]] for b in dr.driven_rest])
    np.testing.assert_allclose(np.c_[cen, half_sizes], rest, atol=1e-12)
    np.testing.assert_allclose(ang, dr.driven_rest_angles, atol=1e-12)


def _direct(cam):
    """Context for a frame drawn the direct way (the backlight drawn as the floor plane)."""
    import contextlib

    @contextlib.contextmanager
    def ctx():
        cam._absorbance_scene = lambda scene: None
        try:
            yield
        finally:
            del cam._absorbance_scene

    return ctx()


def test_absorbance_render_equals_the_drawn_backlight():
    """Issue 18 item 4: the camera draws the scene in absorbance (B - c on black) and
    returns B - render instead of filling the window with the floor (ufsmm_sim.camera,
    "Speed"). Rendering is linear in colour, so on random robots, poses and deflections,
    point-sampled frames equal the direct drawing exactly, and multisampled and
    motion-blurred frames (coverage blends) within one grey level; also with parts and
    obstacles (the shipped scenarios' scenes)."""
    from ufsmm_sim.scenario import build_backend
    from ufsmm_sim.scenario_spec import load_scenario

    rng = np.random.default_rng(18)
    sims = []
    for rid in rng.choice(np.arange(1, 8), 3, replace=False):
        sim = SimBackend(robot=int(rid))
        pose = (rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-np.pi, np.pi))
        sim.reset(pose=pose)
        sim.set_deflection(rng.uniform(-1, 1, 2) * np.asarray(sim.robot.deflection_limit_m))
        sims.append(sim)
    for name in ("obstacle_assembly", "square_assembly"):
        sims.append(build_backend(load_scenario(f"scenarios/{name}.yaml"), seed=0))
    for sim in sims:
        cam = sim.camera
        for eff, tol in (
            (CameraEffects.clean(), 0),
            (replace(CameraEffects.clean(), antialias_samples=4), 1),
        ):
            cam.effects = eff
            fast = cam.grab().rgb.astype(int)
            with _direct(cam):
                direct = cam.grab().rgb.astype(int)
            diff = np.abs(fast - direct)
            assert diff.max() <= tol, (sim.robot.id, eff.antialias_samples, diff.max())
            assert diff.mean() < 1e-3
    # motion blur: sub-exposure renders averaged the same way
    sim = sims[0]
    from ufsmm_sim.geometry import film_drag_N_s_m

    sim.apply_robot_force([film_drag_N_s_m(sim.robot, sim.rig) * 10e-3, 0.0], at_centroid=True)
    sim.step(0.1)
    sim.camera.effects = replace(CameraEffects.clean(), motion_blur=True)
    fast = sim.camera.grab().rgb.astype(int)
    with _direct(sim.camera):
        direct = sim.camera.grab().rgb.astype(int)
    assert np.abs(fast - direct).max() <= 1


@pytest.mark.parametrize("full_well_e, read_noise_dn", [(8000.0, 1.0), (2000.0, 3.0)])
def test_sensor_noise_follows_the_shot_and_read_noise_model(full_well_e, read_noise_dn):
    """Noise of a frame about its noise-free render, at the backlight (240) and on the
    silicon (18): variance = DN * 255 / full_well + read_noise^2 (Poisson-Gaussian sensor
    model) + 1/12 (rounding to 8 bits) within 3 % (the variance of ~10^5 samples is known to
    0.5 %), mean within 0.05 DN (the noise is unbiased)."""
    sim = SimBackend(robot=2, seed=5)
    sim.reset(pose=(0.0, 0.0, 0.3))
    quiet = CameraEffects(
        motion_blur=False, vignetting=0.0, defocus_sigma_px=0.0, full_well_e=0.0,
        read_noise_dn=0.0, backlight_ramp=0.0,
    )  # fmt: skip
    sim.camera.effects = quiet
    clean = sim.camera.grab().rgb.astype(float)
    sim.camera.effects = replace(quiet, full_well_e=full_well_e, read_noise_dn=read_noise_dn)
    noisy = np.concatenate([sim.camera.grab().rgb.astype(float)[None] for _ in range(3)])
    for level in (240.0, 18.0):
        inside = cv2.erode((clean[..., 1] == level).astype(np.uint8), np.ones((5, 5))) > 0
        assert inside.sum() > 2000, level
        resid = (noisy - clean)[:, inside, :].ravel()
        expected = level * 255.0 / full_well_e + read_noise_dn**2 + 1.0 / 12.0
        assert resid.var() == pytest.approx(expected, rel=0.03), (level, resid.var(), expected)
        assert abs(resid.mean()) < 0.05, (level, resid.mean())


def test_drawn_meander_at_full_travel_stays_in_its_window():
    """Every Table I robot at every corner and axis end of its hard stops (no render: the
    drawn pieces of ufsmm_sim.spring_drawing as shapely boxes): the meander stays one
    continuous piece per side, inside the rails' inner faces (|x| <= W1 / 2 - x2), ahead of
    the rear plate's ledge, at least the layout's 5 um clearance from the moved probe disc,
    and clear of the body fiducial; only the bonded pieces enter the 25 um strip along the
    rails that the trackers take as rigid (geometry.RIGID_INSET_FROM_RAILS_M)."""
    import itertools

    from shapely.geometry import Point
    from shapely.ops import unary_union

    from ufsmm_sim.catalog import load_robot
    from ufsmm_sim.geometry import RIGID_INSET_FROM_RAILS_M

    for rid in range(1, 8):
        robot = load_robot(rid)
        g = robot.geometry
        lim = np.asarray(robot.deflection_limit_m)
        for sx, sy in itertools.product((-1, 0, 1), repeat=2):
            d = lim * (sx, sy)
            fixed, probe, driven = _spring_pieces(robot, d)
            u = unary_union([*fixed, *probe, *driven])
            assert len(getattr(u, "geoms", [u])) == 2, (rid, d)
            x0, y0, x1, y1 = u.bounds
            assert max(-x0, x1) <= g.window_half_width + 1e-9, (rid, d, x0, x1)
            assert y0 >= g.rear_plate_y[1], (rid, d)
            disc = Point(g.probe_fiducial[0] + d[0], g.probe_fiducial[1] + d[1])
            assert u.distance(disc.buffer(g.probe_disc_diameter / 2, 256)) >= 5e-6 - 1e-9
            assert u.distance(Point(*g.body_fiducial).buffer(g.fiducial_diameter / 2)) > 0
            # the pieces that moved (the bonded flank of the outer turns stays at rest)
            rest = _spring_pieces(robot, (0.0, 0.0))[2]
            moved = [p for p, q in zip(driven, rest, strict=True) if not p.equals_exact(q, 1e-12)]
            inner = g.window_half_width - RIGID_INSET_FROM_RAILS_M
            for p in moved:
                bx0, _, bx1, _ = p.bounds
                assert max(-bx0, bx1) <= inner + 1e-9, (rid, d, p.bounds)
