"""The colour tracker's parts, each against an independent expectation.

- layout: the robot in pixels equals the geometry file's numbers over the pixel size;
- blobs: colour unmixing is exact on linear mixtures; a fiducial's mass and centroid do not
  change under motion blur (synthetic discs, blurred by supersampled line integration);
- track: constant-velocity prediction and the image velocity of a turning robot (against a
  finite difference of the pixel mapping);
- gates: the documented bounds;
- coarse search: finds the fiducials on random twin frames;
- the paper's pipeline: within the paper's 1 px tracking accuracy on twin frames.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.pixels import robot_vec_to_px
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.blobs import coarse_pairs, measure
from ufsmm_sim.tracking.color import ColorTracker
from ufsmm_sim.tracking.colours import tracker_classes
from ufsmm_sim.tracking.gates import (
    FIDUCIAL_MASS_RANGE,
    deflection_gate,
    fiducial_gate,
    rigid_gate,
)
from ufsmm_sim.tracking.layout import CORE_SHRINK_PX, robot_layout
from ufsmm_sim.tracking.paper import PaperColorTracker
from ufsmm_sim.tracking.segment import segment
from ufsmm_sim.tracking.track import PoseTrack, footprint_window
from ufsmm_sim.tracking.unmix import MAX_FRACTION_GAIN, FiducialColours, learn_colours

CAM = load_rig().camera
PX = CAM.pixel_size_m


@pytest.mark.parametrize("rid", [1, 4, 7])
def test_layout_is_the_geometry_in_pixels(rid):
    """Fiducials, footprint, hard stops and the outer edges are the geometry file's
    numbers (``models/robot_geometry.yaml``) divided by the 6.17 um pixel."""
    robot = load_robot(rid)
    g, lay = robot.geometry, robot_layout(robot, CAM)
    assert np.allclose(lay.body_fiducial, np.array(g.body_fiducial) / PX)
    assert np.allclose(lay.u_nominal, (np.array(g.probe_fiducial) - g.body_fiducial) / PX)
    assert math.isclose(lay.fiducial_radius, g.fiducial_diameter / 2 / PX)
    assert np.allclose(lay.half_extent, (g.width / 2 / PX, g.height / 2 / PX))
    assert np.allclose(lay.deflection_limit, robot.range_N / robot.k_N_per_m / PX)
    left, right, rear = lay.outer_edges
    # sides: the rear plate and the rails, flush, from the rear edge to the rails' top
    for e, x in ((left, -g.width / 2), (right, g.width / 2)):
        assert np.allclose(e.start, (x / PX, g.rear_plate_y[0] / PX))
        assert np.allclose(e.end, (x / PX, g.rails_y[1] / PX))
    assert np.allclose(rear.start, (-g.width / 2 / PX, g.rear_plate_y[0] / PX))
    assert np.allclose(rear.end, (g.width / 2 / PX, g.rear_plate_y[0] / PX))
    assert [tuple(e.normal) for e in lay.outer_edges] == [(-1, 0), (1, 0), (0, -1)]
    # the darkness footprint: the frame boxes and the Ni body, each shrunk on every side
    shape = robot_shape(robot)
    for core, box in zip(lay.rigid_core, (*shape.frame, shape.ni), strict=True):
        w, h = core.max(axis=0) - core.min(axis=0)
        assert math.isclose(w, 2 * box.half[0] / PX - 2 * CORE_SHRINK_PX)
        assert math.isclose(h, 2 * box.half[1] / PX - 2 * CORE_SHRINK_PX)


def test_unmixing_is_exact_on_linear_mixtures():
    """A pixel mixing the fiducial, dark, background and spring colours in any proportions,
    under any illumination gain, unmixes to its fiducial share (to float32 precision)."""
    rng = np.random.default_rng(0)
    F, D = np.array([204.0, 61, 5]), np.array([18.0, 18, 20])
    B, S = np.array([199.0, 199, 199]), np.array([199.0, 92, 115])
    col = FiducialColours(F, D, [B, S])
    assert len(col.others) == 2 and np.linalg.norm(col.n) <= MAX_FRACTION_GAIN
    a = rng.dirichlet(np.ones(4), size=500)  # (n, 4) shares summing to 1
    gain = 0.88
    pix = gain * (a @ np.stack([F, D, B, S]))
    img = pix.reshape(20, 25, 3).astype(np.float32)
    got = col.fraction(img, gain).ravel()
    assert np.max(np.abs(got - a[:, 0])) < 1e-4
    # a colour that would make the fiducial share noisy (3 DN from the fiducial's own: 1 DN
    # of noise would move the share by >= 1/3) is dropped from the mixture
    col2 = FiducialColours(F, D, [B, F + (3.0, 0.0, 0.0)])
    assert len(col2.others) == 1 and np.linalg.norm(col2.n) <= MAX_FRACTION_GAIN
    with pytest.raises(ValueError, match="nothing to measure"):
        FiducialColours(D + 3, D)


def _scene(centre, blur, ss=8, size=48):
    """A 13 px (80 um) fiducial on its dark 21 px probe disc on the backlight with a spring
    arm beside it, integrated over each pixel (``ss`` x ``ss`` samples) and over a linear
    motion of vector ``blur`` px (exposure centred on ``centre``). Returns RGB uint8."""
    F, D = np.array([204.0, 61, 5]), np.array([18.0, 18, 20])
    B, S = np.array([199.0, 199, 199]), np.array([199.0, 92, 115])
    n_t = 9
    acc = np.zeros((size, size, 3))
    g = (np.arange(size * ss) + 0.5) / ss - 0.5
    yy, xx = np.meshgrid(g, g, indexing="ij")
    for k in range(n_t):
        c = np.asarray(centre) + blur * ((k + 0.5) / n_t - 0.5)
        img = np.broadcast_to(B, (size * ss, size * ss, 3)).copy()
        img[(np.abs(yy - c[1] - 3) < 3.5) & (np.abs(xx - c[0]) < 22)] = S  # spring arm
        r2 = (xx - c[0]) ** 2 + (yy - c[1]) ** 2
        img[r2 <= 10.5**2] = D
        img[r2 <= (40 / 6.17) ** 2] = F
        acc += img.reshape(size, ss, size, ss, 3).mean(axis=(1, 3))
    return np.clip(np.round(acc / n_t), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("length", [0.0, 4.0, 8.0, 10.0])
def test_fiducial_mass_and_centroid_blur_invariant(length):
    """A fiducial blurred by up to 10 px (12 mm/s is 8 px over the 4 ms exposure) keeps
    its mass (area, pi r^2 = 132 px^2) within 2 % and its centroid within 0.03 px of the
    mid-exposure centre, with the blur predicted (tracking) or not (search). Colours are
    learnt on the still disc, as at baseline."""
    rng = np.random.default_rng(int(length))
    classes = tracker_classes("light_red")
    still = _scene((24.3, 23.8), np.zeros(2))
    comp0 = segment(still, classes["probe"], "open") > 0
    # the background and spring are within reach of the blur: join the mixture
    col = learn_colours(still, comp0, [np.array([199.0, 199, 199]), np.array([199.0, 92, 115])])
    area = math.pi * (40 / 6.17) ** 2
    for _ in range(3):
        c = np.array([24.0, 24.0]) + rng.uniform(-0.5, 0.5, 2)
        a = rng.uniform(-np.pi, np.pi)
        blur = length * np.array([math.cos(a), math.sin(a)])
        img = _scene(c, blur)
        comp = segment(img, classes["probe"], "open") > 0
        for pred, grow in ((blur, 1), (None, 3)):
            blob = measure(img, comp, col, 1.0, pred, grow)
            assert abs(blob.mass / area - 1) < 0.02, (length, blob.mass / area)
            assert np.hypot(*(blob.xy - c)) < 0.03, (length, blob.xy - c)
        # the moments show the blur beyond the still disc's: var along it grows by L^2 / 12
        still_spread = measure(still, comp0, col, 1.0, None, 3).spread
        assert abs(np.hypot(*blob.blur(still_spread)) - length) < 1.0


def test_pose_track_and_image_velocity():
    """Constant-velocity prediction; the image velocity of a point on a turning robot
    against a finite difference of the robot-frame -> image mapping."""
    tr = PoseTrack()
    assert tr.predict(0.0) is None and tr.motion() is None
    tr.push(0.0, (100.0, 200.0), 0.3)
    tr.push(0.025, (104.0, 197.0), 0.3 + 2 * math.pi + 0.05)  # unwrapped against the last
    m = tr.motion()
    assert np.allclose(m.velocity, (160.0, -120.0)) and math.isclose(m.omega, 2.0)
    p = tr.predict(0.05)
    assert np.allclose(p.origin, (108.0, 194.0)) and math.isclose(p.theta, 0.4)
    local = np.array([30.0, -50.0])
    h = 1e-6
    q0 = tr.last.to_image(local)
    q1 = tr.last.origin + m.velocity * h + robot_vec_to_px(local, tr.last.theta + m.omega * h)
    assert np.allclose(m.at(tr.last.origin, q0), (q1 - q0) / h, atol=1e-3)
    # the window holds both the last and the predicted pose's footprints
    win = footprint_window([tr.last, p], np.array([60.0, 97.0]), 2.0, (0, 0), (1280, 1024))
    for pose in (tr.last, p):
        corners = pose.to_image(np.array([(-60, -97), (60, -97), (60, 97), (-60, 97)]))
        assert np.all(corners >= (win[0], win[1])) and np.all(corners <= (win[2], win[3]))


def test_gate_bounds():
    lo, hi = FIDUCIAL_MASS_RANGE
    assert fiducial_gate("probe", 100.0, 100.0) == (None, 1.0)
    assert "occluded" in fiducial_gate("probe", 0.99 * lo * 100, 100.0)[0]
    assert "merged" in fiducial_gate("body", 1.01 * hi * 100, 100.0)[0]
    assert fiducial_gate("body", 0.9 * 100, 100.0)[0] is None
    assert "occluded" in rigid_gate(0.9, 1.0)[0] and rigid_gate(0.95, 1.0)[0] is None
    lim = np.array([10.0, 20.0])
    assert deflection_gate(np.array([11.9, -21.9]), lim) is None
    assert "hard stop" in deflection_gate(np.array([12.1, 0.0]), lim)


def test_coarse_pairs_find_the_fiducials():
    """On random twin frames (default effects), the coarse search's first pair lies within
    3 px of the true fiducials (the near search then has a 14 px gate)."""
    rng = np.random.default_rng(5)
    for rid in (3, 6):
        sim = SimBackend(robot=rid)
        sim.camera.effects = CameraEffects()
        tr = ColorTracker(rid, CAM)
        for _ in range(3):
            sim.reset(pose=(rng.uniform(-3e-3, 3e-3), rng.uniform(-2e-3, 2e-3), rng.uniform(-3, 3)))
            sim.set_deflection(rng.uniform(-0.5, 0.5, 2) * sim.robot.deflection_limit_m)
            f = sim.camera.grab()
            pairs = coarse_pairs(f.rgb, tr.hsv["body"], tr.hsv["probe"], tr._probe_distance())
            b, p = pairs[0]
            assert np.hypot(*(b - f.truth["fiducial_body_px"])) < 3.0
            assert np.hypot(*(p - f.truth["fiducial_probe_px"])) < 3.0


def _paper_pipeline_errors(rng: np.random.Generator, scale) -> list[float]:
    """Deflection errors (px) of the paper's pipeline on robots 2 and 6, two random poses
    each, four deflections per pose uniform in +-``scale`` (per axis) of the hard stops,
    default effects; every heading within 10 mrad."""
    errs = []
    for rid in (2, 6):
        sim = SimBackend(robot=rid)
        sim.camera.effects = CameraEffects()
        lim = np.asarray(sim.robot.deflection_limit_m)
        for _ in range(2):
            pose = (rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), rng.uniform(-3, 3))
            sim.reset(pose=pose)
            tr = PaperColorTracker(rid, CAM)
            for _ in range(5):
                assert not tr.update(sim.camera.grab()).ok
            for _ in range(4):
                sim.set_deflection(rng.uniform(-1, 1, 2) * np.asarray(scale) * lim)
                f = sim.camera.grab()
                r = tr.update(f)
                t = np.array(f.truth["deflection_px"])
                errs.append(math.hypot(r.dx_um * 1e-6 / PX - t[0], r.dy_um * 1e-6 / PX - t[1]))
                assert abs(math.remainder(r.theta_rad - pose[2], 2 * math.pi)) < 0.01
    return errs


@pytest.mark.xfail(
    strict=True,
    reason="issue 14 item 5: the paper's PCA heading follows the drawn spring's own "
    "deformation. With the rounded three-legs-per-side meander (ufsmm_sim.spring_drawing) a "
    "pure x or pure y deflection no longer tilts the mask's major axis (0.0 and 0.6 mrad at "
    "half range, robot 2), but a combined one does, through the dx * dy cross moment of the "
    "moving loops (25 mrad at (0.5, 0.5) of robot 2's range, shapely moments): on this test's "
    "draws the heading is off by 10-25 mrad and the deflection by 1.0-2.8 px (seeds 2-4 at the "
    "0.6 px defocus; at 1.2 px seed 2 alone reads 0.91 px max and seed 3 is off by more than "
    "the 10 mrad heading gate). On the paper's own accuracy case (y pushes, |dx| <= 5 % of "
    "range) it holds: max 0.47-0.64 px",
)
def test_paper_pipeline_within_one_pixel():
    """The paper's pipeline (full-frame dilate/erode, HSV, thresholds, PCA on the spring)
    measures the deflection within 1 px (its resolution is defined by a 1 px tracking
    accuracy) on random poses and deflections, default effects; measured mean ~0.2 px.
    Three seeds' draws (24 deflections): one draw of 8 can miss the combined deflections
    that tilt the heading."""
    errs = [
        e for seed in (2, 3, 4) for e in _paper_pipeline_errors(np.random.default_rng(seed), 0.5)
    ]
    print(f"paper pipeline: mean {np.mean(errs):.3f} px, max {np.max(errs):.3f} px")
    assert np.max(errs) <= 1.0


def test_paper_pipeline_within_one_pixel_on_y_pushes():
    """The paper's accuracy case (FACTS: y-force pushes, x forces negligible): its pipeline
    (full-frame dilate/erode, HSV, PCA heading of the spring mask) within 1 px on random
    poses, the y deflection anywhere in +-range / K and |dx| <= 5 % of the x range, default
    effects. The combined deflections of the xfail above tilt the mask's axis through the
    dx * dy cross moment; with dx this small the tilt stays under the 10 mrad gate
    (measured: mean 0.23 px, max 0.42 px; 0.47-0.64 px max on other draws)."""
    errs = _paper_pipeline_errors(np.random.default_rng(2), (0.05, 1.0))
    print(f"paper pipeline, y pushes: mean {np.mean(errs):.3f} px, max {np.max(errs):.3f} px")
    assert np.max(errs) <= 1.0


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="morph"):
        segment(np.zeros((4, 4, 3), np.uint8), [((0, 0, 0), (1, 1, 1))], "dilate")
    with pytest.raises(ValueError, match="unknown HSV classes"):
        ColorTracker(2, CAM, hsv={"probes": []})
    with pytest.raises(ValueError, match="n_baseline"):
        ColorTracker(2, CAM, n_baseline=0)
    with pytest.raises(ValueError, match="roi_scale"):
        ColorTracker(2, CAM, roi_scale=0.5)
    with pytest.raises(ValueError, match="spring colour"):
        tracker_classes("green")


def test_line_kernel_matches_blur():
    """The structuring element of a blur vector is a line of that length and direction."""
    from ufsmm_sim.tracking.imageops import line_kernel

    assert line_kernel(np.array([0.5, 0.2])) is None
    k = line_kernel(np.array([8.0, 0.0]))
    assert k.shape == (9, 9) and k.sum() == 9 and k[4].sum() == 9
    k = line_kernel(np.array([6.0, 6.0]))
    ys, xs = np.nonzero(k)
    assert np.all(xs == ys)  # the diagonal
    m = cv2.dilate(np.pad(np.ones((1, 1), np.uint8), 10), line_kernel(np.array([0.0, 10.0])))
    assert m[:, 10].sum() == 11 and m.sum() == 11


def test_footprint_darkness_counts_the_whole_rigid_footprint():
    """Something lighter than silicon lying on the Ni body lowers the footprint darkness as
    much as the same patch on the bare rear plate (the Ni body overlaps the rear plate; an
    even-odd polygon fill once left it out), and a patch outside the footprint not at all."""
    from ufsmm_sim.tracking.gates import rigid_darkness

    robot = load_robot(2)
    lay = robot_layout(robot, CAM)
    theta, origin = 0.3, np.array([200.0, 200.0])
    img = np.full((400, 400), 200, np.uint8)
    for core in lay.rigid_core:
        pts = origin + robot_vec_to_px(core, theta)
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 18, shift=4)
    body = origin + robot_vec_to_px(lay.body_fiducial, theta)
    probe = origin + robot_vec_to_px(lay.probe_fiducial, theta)

    def darkness_with_patch(local_um):
        im = img.copy()
        c = origin + robot_vec_to_px(np.array(local_um) * 1e-6 / PX, theta)
        cv2.rectangle(im, tuple(int(v) - 12 for v in c), tuple(int(v) + 12 for v in c), 60, -1)
        return rigid_darkness(im, lay, origin, theta, body, probe, 200.0)

    d0 = rigid_darkness(img, lay, origin, theta, body, probe, 200.0)
    ni = robot.geometry.ni_centre
    d_ni = darkness_with_patch((ni[0] * 1e6, ni[1] * 1e6))  # Ni centre, over the rear plate
    d_plate = darkness_with_patch((-250.0, -450.0))  # rear plate beside the Ni body
    d_out = darkness_with_patch((-600.0, 0.0))  # outside the robot
    assert d0 > 0.98 and d_out == d0
    drop_ni, drop_plate = d0 - d_ni, d0 - d_plate
    assert drop_plate > 0.01  # 625 px at 23 % of full darkness over ~11 000 px
    assert abs(drop_ni / drop_plate - 1) < 0.1, (drop_ni, drop_plate)
