"""Feature tracker (the paper's SIFT/SURF baseline) on twin frames, against the twin's truth.

Independent expectation: ``truth["deflection_px"]`` (set kinematically) and
``truth["robot_px"]``. SSD matching with a parabola vertex has a pixel-locking bias of up
to ~0.1-0.2 px (up to 0.4-0.5 px on a start-up near a multiple of 90 deg, where every edge of
the point-sampled render sits at one sub-pixel phase), and the rectification (bilinear warp
by a fitted rigid motion) adds ~0.1 px, so the baseline is expected at about a tenth of a
pixel on average and a few tenths at worst, about the colour tracker's mean and a few
times its worst. Measured with this test's draw size (robots 2/5/7, 6 start-ups x 8
deflections each), seeds 1-5 and 11: per-robot mean 0.075-0.138 px, max 0.57 px clean;
mean 0.040-0.112 px, max 0.66 px with noise and defocus; 0 of 1728 frames lost (with 3
start-ups, seeds 1-8 and 11: means 0.058-0.189 / 0.033-0.171 px, 0 of 1296 lost). The
paper quantised to 1 px.
"""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.commands import track
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.feature import FeatureTracker

POSES, PER_POSE = 6, 8
"""Start-ups (random pose) per robot, and deflected frames per start-up, of the accuracy
test. A start-up's reading errors are correlated (a pose near a multiple of 90 deg puts
every edge of the point-sampled render at one sub-pixel phase: up to 0.4 px of one-signed
pixel locking on all its frames), so the per-robot mean's spread is set by the number of
start-ups: with 3 of them a robot 7 mean moved 0.08-0.19 px between draws."""


def _run(rid, effects, rng, poses=POSES, per_pose=PER_POSE):
    sim = SimBackend(robot=rid)
    sim.camera.effects = effects
    px = sim.rig.camera.pixel_size_m
    errs, fails = [], []
    for _ in range(poses):
        pose = (rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-3.14, 3.14))
        sim.reset(pose=pose)
        tr = FeatureTracker(rid, sim.rig.camera)
        for _ in range(5):
            r = tr.update(sim.camera.grab())
            assert not r.ok and r.reason.startswith("baseline"), r.reason
        lim = sim.robot.deflection_limit_m
        for _ in range(per_pose):
            d = rng.uniform(-0.95, 0.95, 2) * lim
            d[1] = max(d[1], -95e-6)  # as tests/test_tracking.py: the twin's window gap
            sim.set_deflection(d)
            f = sim.camera.grab()
            r = tr.update(f)
            if not r.ok:  # honest failure (e.g. too few inliers under noise): NaN force
                assert math.isnan(r.fx_uN) and r.reason, r
                fails.append(r.reason)
                continue
            t = np.array(f.truth["deflection_px"])
            errs.append(math.hypot(r.dx_um * 1e-6 / px - t[0], r.dy_um * 1e-6 / px - t[1]))
            # pose from the keypoint similarity only (measured up to 1.0 px); the force does not
            # depend on it (probe - body in the rectified frame)
            assert abs(r.x_px - f.truth["robot_px"][0]) < 2.0
            assert abs(r.y_px - f.truth["robot_px"][1]) < 2.0
            assert abs(math.remainder(r.theta_rad - f.truth["theta_rad"], 2 * math.pi)) < 0.01
            # sign as the colour tracker: f = -K d
            assert math.isclose(r.fy_uN, -sim.robot.k_N_per_m[1] * r.dy_um, rel_tol=1e-5)
    return np.array(errs), fails


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["clean", "noisy"])
def test_feature_tracker_accuracy(kind):
    """Bounds (justified by the module docstring): clean mean <= 0.3 px and max <= 0.75 px;
    with noise + defocus mean <= 0.4 px and max <= 1.0 px. Honest failures (too few RANSAC
    inliers) at most 8 % of the frames, pooled over the three robots: none in 1728 frames of
    other draws; before the moving region was painted out of the keypoint descriptors
    (``ufsmm_sim.tracking.feature``) ~2 % clean and ~5 % noisy, in bursts of up to 6 of a
    start-up's 8 frames on robot 2, which 72 frames could not bound at 8 %."""
    rng = np.random.default_rng(11)
    eff = CameraEffects.clean() if kind == "clean" else CameraEffects(motion_blur=False)
    mean_max, worst_max = (0.3, 0.75) if kind == "clean" else (0.4, 1.0)
    pooled, fails = [], []
    for rid in (2, 5, 7):
        e, f = _run(rid, eff, rng)
        print(f"feature robot {rid} {kind}: mean {e.mean():.3f} px  max {e.max():.3f} px")
        assert e.mean() <= mean_max and e.max() <= worst_max
        pooled.append(e)
        fails += f
    n = 3 * POSES * PER_POSE
    assert len(fails) <= 0.08 * n, fails
    print(
        f"feature pooled {kind}: mean {np.concatenate(pooled).mean():.3f} px, "
        f"{len(fails)} of {n} lost"
    )


def test_feature_tracker_fails_honestly():
    """No robot in the frame: too few keypoints/matches, ok=False, NaN force; the robot at
    the image edge: ok=False."""
    sim = SimBackend(robot=2)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.0, 0.0, 0.3))
    tr = FeatureTracker(2, sim.rig.camera)
    for _ in range(5):
        tr.update(sim.camera.grab())
    assert tr.calibrated
    sim.reset(pose=(3.95e-3, 0.0, 0.3))  # mostly outside the 7.9 mm wide field
    r = tr.update(sim.camera.grab())
    assert not r.ok and math.isnan(r.fx_uN), r
    blank = sim.camera.grab()
    blank = type(blank)(rgb=np.full_like(blank.rgb, 200), t_s=1.0, index=99)
    r = tr.update(blank)
    assert not r.ok and math.isnan(r.fy_uN) and "keypoint" in r.reason, r.reason
    # re-acquires (full-frame search) when the robot is back
    sim.reset(pose=(0.2e-3, 0.1e-3, 0.3))
    sim.set_deflection((10e-6, -20e-6))
    f = sim.camera.grab()
    r = tr.update(f)
    assert r.ok, r.reason
    assert abs(r.dy_um - f.truth["deflection_m"][1] * 1e6) < 0.5 * 6.17


def test_cli_feature_tracker(tmp_path):
    import cv2

    sim = SimBackend(robot=2)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.2e-3, -0.1e-3, 0.5))
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(7):
        if i >= 5:
            sim.set_deflection((0.0, -10e-6 * (i - 4)))
        f = sim.camera.grab()
        cv2.imwrite(str(folder / f"f{i:03d}.png"), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    parser = argparse.ArgumentParser()
    track.register(parser.add_subparsers())
    out = tmp_path / "forces.csv"
    args = parser.parse_args(
        ["track", str(folder), "--robot", "2", "--tracker", "feature", "--out", str(out)]
    )
    assert args.func(args) == 0
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    assert [r[2] for r in rows[1:]] == ["0"] * 5 + ["1"] * 2
    dy = [float(r[6]) for r in rows[6:]]
    assert np.allclose(dy, [-10.0, -20.0], atol=0.5 * 6.17)
