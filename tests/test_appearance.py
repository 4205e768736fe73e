"""Twin frames against the rig's frame (issue 14, item 5).

Reference: the raw colour rig frame of the paper's Fig. 6c, in
``../shared/reference/fig6-trackers-on-rig-frames.png`` at the place
``tests/test_tracking_rig_frame.py`` documents (columns 2-129, rows 250-426). One function,
:func:`ufsmm_sim.appearance.frame_statistics`, measures both it and twin frames cut and
resampled to its scale (the spring's span sets the scale, its centroid the place): backlight
level and gradient, spring and fiducial contrast against the backlight, fiducial diameter.
The fiducial compared is the body fiducial, green on both. Each must lie within 15 % of the
reference's (the issue's bound). The reference image is read in place, never copied.

Measured (robot 2, default effects): backlight 239 vs 240, gradient 1.00 vs 0.96 DN per
100 px, spring contrast 0.52 vs 0.47, fiducial contrast 0.46 vs 0.50; fiducial diameter
7.5 vs 12.3 px, which the camera model cannot change (the geometry's reading of d2 = 80 um;
at the spring's scale the rig's fiducial is ~52 um): a strict xfail below.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ufsmm_sim.appearance import frame_statistics, twin_crop_like_reference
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
    # mean of three noise seeds: shot noise moves one crop's plane by ~8 % (0.08 DN / 100 px)
    runs = [_twin_stats(ref_rgb, ref, (0.0, 0.0, 0.0), seed=k) for k in range(3)]
    grad = float(np.mean([t["gradient"] for t in runs]))
    assert abs(grad / ref["gradient"] - 1) <= TOL, (grad, ref["gradient"])
    for t in runs:
        turn = (t["gradient_deg"] - ref["gradient_deg"] + 180) % 360 - 180
        assert abs(turn) <= 20, (t["gradient_deg"], ref["gradient_deg"])


@pytest.mark.xfail(
    strict=True,
    reason="issue 14 item 5: the twin's fiducial is drawn at the geometry's d2 = 80 um "
    "(models/robot_geometry.yaml): 12.3 px at the reference's scale against the rig's 7.5 px "
    "(~52 um at the spring's scale); the camera model cannot change a drawn size",
)
def test_fiducial_diameter_within_15_percent(reference):
    ref_rgb, ref = reference
    twin = _twin_stats(ref_rgb, ref, (0.3e-3, 0.2e-3, 0.0), seed=2)
    assert abs(twin["fiducial_diameter"] / ref["fiducial_diameter"] - 1) <= TOL


def test_statistics_refuse_bad_frames():
    with pytest.raises(ValueError, match="uint8"):
        frame_statistics(np.zeros((10, 10)), RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])
    blank = np.full((60, 60, 3), 230, np.uint8)
    with pytest.raises(ValueError, match="not found"):
        frame_statistics(blank, RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])
