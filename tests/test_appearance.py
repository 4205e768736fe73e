"""Twin frames against the rig's frame (issue 14, item 5).

Reference: the raw colour rig frame of the paper's Fig. 6c, in
``../shared/reference/fig6-trackers-on-rig-frames.png`` at the place
``tests/test_tracking_rig_frame.py`` documents (columns 2-129, rows 250-426). One function,
:func:`ufsmm_sim.appearance.frame_statistics`, measures both it and twin frames cut and
resampled to its scale (the robot's outer width sets the scale: the paper's W1 = 719-735 um,
the twin's 730; the spring's centroid sets the place): backlight level and gradient, spring
and fiducial contrast against the backlight, fiducial diameter. The fiducial compared is the
body fiducial, green on both. Each must lie within 15 % of the reference's (the issue's
bound). The reference image is read in place, never copied.

Measured (robot 2, default effects): the rig's robot is 78 px wide (9.36 um per px), the
twin's 118-119 sensor px (730 um / 6.17 um). Backlight 239 vs 237-239, gradient 1.00 vs
1.09-1.12 DN per 100 px (centred crop), spring contrast 0.52 vs 0.50, fiducial contrast 0.46
vs 0.46-0.49, silhouette edge sigma 0.85 vs 0.85-0.87 px (the camera's 1.2 px defocus; 0.52
at the 0.6 px of before); fiducial diameter at half contrast 8.1 px (76 um) vs 8.1-8.5 px for
the twin's d2 = 80 um disc (8.55 px at this scale). The diameter is measured at half
contrast because the classes' areas are not one measurement: each image's HSV boxes are
tuned to it (RIG_FIG6_HSV for the rig's, FIDUCIAL_HSV for the twin's), and the area inside a
box depends on where the box cuts the blurred rim. By class area the rig's fiducial is
7.5 px against the twin's 8.7-9.2 px (+17 to +22 %), which had been a strict xfail here.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ufsmm_sim.appearance import (
    _largest,
    _largest_pair,
    _mask,
    edge_sigma_px,
    frame_statistics,
    half_contrast_diameter,
    robot_width_px,
    twin_crop_like_reference,
)
from ufsmm_sim.catalog import PIXEL_SIZE_M
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.colours import FIDUCIAL_HSV, RIG_FIG6_HSV, SPRING_HSV

FIGURE = "reference/fig6-trackers-on-rig-frames.png"
CROP = (2, 250, 130, 427)  # col0, row0, col1, row1 (half-open), as test_tracking_rig_frame
TOL = 0.15
ROBOT = 2  # a pink (light red) spring, as the rig's


@pytest.fixture(scope="module")
def reference(shared_dir):
    path = shared_dir / FIGURE
    if not path.exists():
        pytest.skip(f"needs {path} (the paper's Fig. 6 rig frames)")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None and bgr.shape[:2] == (429, 526), path
    c0, r0, c1, r1 = CROP
    rgb = cv2.cvtColor(bgr[r0:r1, c0:c1], cv2.COLOR_BGR2RGB)
    return rgb, frame_statistics(rgb, RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])


def _twin_stats(ref_rgb, ref_stats, pose, seed):
    sim = SimBackend(robot=ROBOT, seed=seed)
    boxes = SPRING_HSV[sim.robot.spring_colour]
    crop = twin_crop_like_reference(sim, pose, ref_rgb.shape[:2], ref_stats, boxes)
    return frame_statistics(crop, boxes, FIDUCIAL_HSV["green"])


def _centred_pose(ref_rgb, ref):
    """The pose whose reference-like crop is centred on the optical axis (sensor centre):
    there the radial vignetting adds no plane to the backlight. The crop sits where the
    spring's centroid puts it, so one render at the origin says how far to move (image +x is
    world +x, image +row world -y, PIXEL_SIZE_M per sensor px)."""
    sim = SimBackend(robot=ROBOT, seed=0)
    boxes = SPRING_HSV[sim.robot.spring_colour]
    sim.reset(pose=(0.0, 0.0, 0.0))
    rgb = sim.camera.grab().rgb
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    col, row = np.argwhere(_largest_pair(_mask(hsv, boxes))).mean(axis=0)[::-1]
    scale = ref["robot_width"] / robot_width_px(rgb)  # ref px per sensor px
    h, w = ref_rgb.shape[:2]
    centre_col = col + ((w - 1) / 2 - ref["spring_centroid"][0]) / scale
    centre_row = row + ((h - 1) / 2 - ref["spring_centroid"][1]) / scale
    dc = (rgb.shape[1] - 1) / 2 - centre_col
    dr = (rgb.shape[0] - 1) / 2 - centre_row
    return (dc * PIXEL_SIZE_M, -dr * PIXEL_SIZE_M, 0.0)


def test_level_and_contrasts_within_15_percent(reference):
    """Backlight level, spring contrast and fiducial contrast of twin frames at random
    places in the central view (default effects, random noise seeds)."""
    ref_rgb, ref = reference
    rng = np.random.default_rng(5)
    for k in range(3):
        pose = (rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-1.0e-3, 1.0e-3), 0.0)
        twin = _twin_stats(ref_rgb, ref, pose, seed=k)
        for name in ("background", "spring_contrast", "fiducial_contrast"):
            assert abs(twin[name] / ref[name] - 1) <= TOL, (name, pose, twin[name], ref[name])


def test_backlight_gradient_within_15_percent(reference):
    """The backlight's plane over the crop, at the view centre: where the reference crop
    sat in its view is unknown, and at the centre the vignetting (radial) adds no gradient,
    so this compares the backlight ramp itself (magnitude, mean of three noise seeds, within
    15 %; direction within 20 degrees on each)."""
    ref_rgb, ref = reference
    pose = _centred_pose(ref_rgb, ref)
    # mean of three noise seeds: shot noise moves one crop's plane by ~8 % (0.08 DN / 100 px)
    runs = [_twin_stats(ref_rgb, ref, pose, seed=k) for k in range(3)]
    grad = float(np.mean([t["gradient"] for t in runs]))
    assert abs(grad / ref["gradient"] - 1) <= TOL, (grad, ref["gradient"])
    for t in runs:
        turn = (t["gradient_deg"] - ref["gradient_deg"] + 180) % 360 - 180
        assert abs(turn) <= 20, (t["gradient_deg"], ref["gradient_deg"])


def test_fiducial_diameter_within_15_percent(reference):
    """The fiducial's half-contrast diameter (the same measurement on both images, free of
    each image's HSV thresholds) of twin crops at random places in the central view, random
    noise seeds, against the reference's."""
    ref_rgb, ref = reference
    rng = np.random.default_rng(17)
    for k in range(3):
        pose = (rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-1.0e-3, 1.0e-3), 0.0)
        twin = _twin_stats(ref_rgb, ref, pose, seed=10 + k)
        ratio = twin["fiducial_diameter"] / ref["fiducial_diameter"]
        assert abs(ratio - 1) <= TOL, (pose, twin["fiducial_diameter"], ref["fiducial_diameter"])


def _blurred_disc(rng, diameter, sigma, colour, surround, n=96, ss=8):
    """A disc of ``diameter`` px (area-sampled, ``ss`` x ``ss`` per px) of ``colour`` at a
    random sub-pixel place near the centre, on a surround of two grey halves, blurred by a
    Gaussian of ``sigma`` px, with 2 DN of noise."""
    centre = rng.uniform(n / 2 - 0.5, n / 2 + 0.5, 2)
    yy, xx = (np.mgrid[0 : n * ss, 0 : n * ss] + 0.5) / ss
    cover = (np.hypot(yy - centre[0], xx - centre[1]) <= diameter / 2).astype(float)
    cover = cover.reshape(n, ss, n, ss).mean(axis=(1, 3))[..., None]
    bg = np.empty((n, n, 3))
    bg[:, : n // 2], bg[:, n // 2 :] = surround
    img = cv2.GaussianBlur(bg * (1 - cover) + np.asarray(colour) * cover, (0, 0), sigma)
    return np.clip(np.round(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)


def test_half_contrast_diameter_reads_blurred_discs():
    """Random discs (8-20 px, Gaussian blur 0.4-1.5 px, random colours of chroma >= 40 DN,
    on dark silicon, bright backlight or half of each), each found by a class mask cut at a
    random 20-80 % of its contrast: the half-contrast diameter is the drawn one less the
    half level's curvature shift (a blurred circle's half level lies s^2 / 2R inside it, s^2
    the blur's variance plus the pixel's own 1/12 px^2) within 0.25 px, whatever the mask's
    threshold (the masks' own equivalent diameters are off by -2.7 to +1.9 px here)."""
    rng = np.random.default_rng(23)
    done = 0
    while done < 60:
        d, sigma = rng.uniform(8, 20), rng.uniform(0.4, 1.5)
        colour = rng.uniform(30, 230, 3)
        chroma = colour - colour.mean()
        if np.linalg.norm(chroma) < 40:
            continue
        img = _blurred_disc(rng, d, sigma, colour, rng.choice([25.0, 230.0], 2))
        f = img.astype(float)
        proj = (f - f.mean(axis=2, keepdims=True)) @ (chroma / np.linalg.norm(chroma))
        mask = _largest(proj > rng.uniform(0.2, 0.8) * np.linalg.norm(chroma))
        got = half_contrast_diameter(img, mask)
        expected = d - (sigma**2 + 1 / 12) / (d / 2)
        assert abs(got - expected) <= 0.25, (d, sigma, colour, got, expected)
        done += 1


def test_half_contrast_diameter_of_twin_fiducials_is_the_drawn_one():
    """Both fiducials of twin frames (sensor scale, default effects) of four robots at
    random poses: the half-contrast diameter is the drawn d2 / PIXEL_SIZE_M (12.97 px) less
    the half level's curvature shift under the camera's defocus (as on the random discs
    above: 0.23 px at 1.2 px) within 0.25 px."""
    rng = np.random.default_rng(29)
    for robot in (1, 3, 6, 7):
        sim = SimBackend(robot=robot, seed=robot)
        drawn = sim.robot.geometry.fiducial_diameter / PIXEL_SIZE_M
        sigma = sim.camera.effects.defocus_sigma_px
        expected = drawn - (sigma**2 + 1 / 12) / (drawn / 2)
        for _ in range(2):
            xy = rng.uniform(-1.5e-3, 1.5e-3, 2)
            sim.reset(pose=(xy[0], xy[1], rng.uniform(-np.pi, np.pi)))
            rgb = sim.camera.grab().rgb
            hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
            for colour, boxes in FIDUCIAL_HSV.items():
                got = half_contrast_diameter(rgb, _largest(_mask(hsv, boxes)))
                assert abs(got - expected) <= 0.25, (robot, colour, got, expected)


def test_half_contrast_diameter_refuses_what_it_cannot_measure():
    grey = np.full((60, 60, 3), 200, np.uint8)
    mask = np.zeros((60, 60), bool)
    with pytest.raises(ValueError, match="empty"):
        half_contrast_diameter(grey, mask)
    mask[28:33, 28:33] = True
    with pytest.raises(ValueError, match="no colour"):
        half_contrast_diameter(grey, mask)
    mask[:] = False
    mask[0:5, 0:5] = True
    with pytest.raises(ValueError, match="edge"):
        half_contrast_diameter(grey, mask)


def test_silhouette_edges_as_soft_as_the_rig_frames(reference):
    """The robot's outer edges' Gaussian sigma (erf fits across near-vertical edge rows) of
    twin crops at random places in the central view against the reference's (0.85 px at its
    scale; the 0.6 px defocus of before gave the twin 0.52)."""
    ref_rgb, ref = reference
    rng = np.random.default_rng(31)
    for k in range(3):
        pose = (rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-1.0e-3, 1.0e-3), 0.0)
        twin = _twin_stats(ref_rgb, ref, pose, seed=20 + k)
        assert abs(twin["edge_sigma"] / ref["edge_sigma"] - 1) <= TOL, (pose, twin["edge_sigma"])


def test_edge_sigma_reads_blurred_edges():
    """Random dark bands with straight edges leaning 0-19 degrees (area-sampled), Gaussian
    blur 0.5-1.5 px, 2 DN noise: ``edge_sigma_px`` reads sqrt(sigma^2 + 1/12) (the blur and
    the pixel's own width) within 0.1 px."""
    rng = np.random.default_rng(37)
    ss, h, w = 8, 40, 80
    yy, xx = (np.mgrid[0 : h * ss, 0 : w * ss] + 0.5) / ss
    for _ in range(12):
        sigma, lean = rng.uniform(0.5, 1.5), np.tan(np.radians(rng.uniform(0, 19)))
        left = rng.uniform(18, 22) + lean * (yy - h / 2)
        right = rng.uniform(58, 62) - lean * (yy - h / 2)
        img = np.where((xx > left) & (xx < right), rng.uniform(15, 40), rng.uniform(200, 245))
        img = cv2.GaussianBlur(img.reshape(h, ss, w, ss).mean(axis=(1, 3)), (0, 0), sigma)
        img = np.clip(np.round(img + rng.normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)
        got = edge_sigma_px(np.dstack([img] * 3))
        assert abs(got - np.hypot(sigma, np.sqrt(1 / 12))) <= 0.1, (sigma, lean, got)


def test_robot_width_is_the_drawn_width():
    """robot_width_px on twin frames at random places in the view, against the drawn width:
    W1 = 730 um over PIXEL_SIZE_M is 118.3 px; the half-level edge of the defocused, noisy
    silhouette may move each side by up to half a pixel."""
    rng = np.random.default_rng(11)
    sim = SimBackend(robot=ROBOT, seed=3)
    for _ in range(3):
        sim.reset(pose=(rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), 0.0))
        width = robot_width_px(sim.camera.grab().rgb)
        assert abs(width - 730e-6 / PIXEL_SIZE_M) <= 1.0, width


def test_statistics_refuse_bad_frames():
    with pytest.raises(ValueError, match="uint8"):
        frame_statistics(np.zeros((10, 10)), RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])
    blank = np.full((60, 60, 3), 230, np.uint8)
    with pytest.raises(ValueError, match="not found"):
        frame_statistics(blank, RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])
