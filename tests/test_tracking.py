"""Colour tracker on twin frames: accuracy against the twin's truth record and honest failure.

Independent expectation: the twin's ``truth`` (deflection set kinematically with
``set_deflection``, heading and origin from the reset pose) is the ground truth; the tracker
never sees it. Deflections are drawn within the hard stops, except that -y deflections are
kept above -95 um: beyond that the twin's probe disc slides under the Ni body / rear plate
(the catalog's y hard stops, 116-224 um, exceed the 115 um window gap of the twin geometry),
where the probe fiducial is hidden and the tracker must and does report ``ok=False``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.scene import PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.color import ColorTracker
from ufsmm_sim.tracking.reading import CSV_COLUMNS, ForceReading

NOISY = CameraEffects(
    motion_blur=True, vignetting=0.12, defocus_sigma_px=0.6, full_well_e=8000, read_noise_dn=1
)


def _run(rid, effects, rng, poses=5, per_pose=8):
    sim = SimBackend(robot=rid)
    cam = sim.camera
    cam.effects = effects
    px = sim.rig.camera.pixel_size_m
    errs, ferr, fails = [], [], []
    for _ in range(poses):
        pose = (rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-3.14, 3.14))
        sim.reset(pose=pose)
        tr = ColorTracker(rid, sim.rig.camera)
        for _ in range(5):
            r = tr.update(cam.grab())
            assert not r.ok and r.reason.startswith("baseline")
        lim = sim.robot.deflection_limit_m
        for _ in range(per_pose):
            d = rng.uniform(-0.95, 0.95, 2) * lim
            d[1] = max(d[1], -95e-6)
            sim.set_deflection(d)
            f = cam.grab()
            r = tr.update(f)
            if not r.ok:
                fails.append(r.reason)
                assert math.isnan(r.fx_uN) and math.isnan(r.fy_uN)
                continue
            t = np.array(f.truth["deflection_px"])
            errs.append(math.hypot(r.dx_um * 1e-6 / px - t[0], r.dy_um * 1e-6 / px - t[1]))
            ferr.append(np.abs(np.array(r.force_N) - f.truth["probe_force_N"]))
            assert abs(r.x_px - f.truth["robot_px"][0]) < 0.5
            assert abs(r.y_px - f.truth["robot_px"][1]) < 0.5
            assert abs(math.remainder(r.theta_rad - f.truth["theta_rad"], 2 * math.pi)) < 3e-3
    return np.array(errs), np.array(ferr), fails, sim.robot


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["clean", "noisy"])
def test_deflection_accuracy_all_robots(kind):
    """Clean: pooled mean <= 0.1 px, p99 <= 0.3 px (issue 4); per-robot mean <= 0.13 px.
    Noisy (blur, vignetting, shot + read noise): the same +20% (noise adds ~0.01 px)."""
    rng = np.random.default_rng(4)
    effects = CameraEffects.clean() if kind == "clean" else NOISY
    slack = 1.0 if kind == "clean" else 1.2
    pooled = []
    for rid in range(1, 8):
        e, fe, fails, robot = _run(rid, effects, rng)
        assert len(e) >= 30, fails
        pooled.append(e)
        print(f"robot {rid} {kind}: mean {e.mean():.3f} px  p99 {np.percentile(e, 99):.3f} px")
        assert e.mean() <= 0.13 * slack
        assert np.percentile(e, 99) <= 0.3 * slack
        # force: mean error per axis <= 1% of the sensing range
        assert np.all(fe.mean(axis=0) <= 0.01 * robot.range_N * slack)
    allp = np.concatenate(pooled)
    assert allp.mean() <= 0.1 * slack
    assert np.percentile(allp, 99) <= 0.3 * slack


def _baselined(rid=2, pose=(0.0, 0.0, 0.3), scene=None, effects=None):
    sim = SimBackend(robot=rid, scene=scene)
    sim.camera.effects = effects or CameraEffects.clean()
    sim.reset(pose=pose)
    tr = ColorTracker(rid, sim.rig.camera)
    for _ in range(5):
        tr.update(sim.camera.grab())
    return sim, tr


def _check_ok_force(r, f, robot):
    if r.ok:
        err = np.abs(np.array(r.force_N) - f.truth["probe_force_N"])
        assert np.all(err <= 3 * robot.resolution_N), (r, f.truth["probe_force_N"])


def test_sudden_rotations_never_wrong_force():
    """Jumps of 30-90 deg between frames: either the right force or ok=False."""
    rng = np.random.default_rng(7)
    sim, tr = _baselined()
    n_ok = 0
    th = 0.3
    for _ in range(12):
        th += rng.choice([-1, 1]) * rng.uniform(math.radians(30), math.radians(90))
        sim.reset(pose=(rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), th))
        sim.set_deflection(rng.uniform(-0.5, 0.5, 2) * sim.robot.deflection_limit_m)
        f = sim.camera.grab()
        r = tr.update(f)
        _check_ok_force(r, f, sim.robot)
        n_ok += r.ok
    # a jump out of the tracking window is lost for one frame, then re-acquired full-frame
    assert n_ok >= 4


def test_noise_vignetting_blur_never_wrong_force():
    """Heavy defocus, noise and vignetting, and a moving robot (motion blur)."""
    eff = CameraEffects(
        motion_blur=True,
        vignetting=0.3,
        defocus_sigma_px=1.2,
        full_well_e=3000,
        read_noise_dn=3,
    )
    sim, tr = _baselined(rid=5, effects=eff)
    rng = np.random.default_rng(3)
    for _ in range(10):
        sim.set_currents([0.8, 0.0, 0.3, 0.0])
        sim.step(0.025)
        d = rng.uniform(-0.5, 0.5, 2) * sim.robot.deflection_limit_m
        sim.set_deflection(d)
        f = sim.camera.grab()
        r = tr.update(f)
        _check_ok_force(r, f, sim.robot)


def test_part_over_probe_is_not_ok():
    """A part lying over the probe fiducial (thicker than the robot, so drawn on top) hides
    it: ok=False, no force. The baseline is recorded with the part far away."""
    pose = (0.0, 0.0, 0.0)
    part = PartSpec("p", "square", (150e-6,), pose=(2e-3, 1.5e-3, 0.0), thickness_m=200e-6)
    sim = SimBackend(robot=2, scene=SceneSpec(parts=(part,)))
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=pose)
    tr = ColorTracker(2, sim.rig.camera)
    for _ in range(5):
        tr.update(sim.camera.grab())
    fx, fy = sim.robot.geometry.probe_fiducial  # the part over it at these offsets
    for dx, dy, th in [(20e-6, 0.0, 0.3), (60e-6, 10e-6, 0.0), (0.0, -40e-6, 0.5)]:
        sim.reset(pose=pose, parts={"p": (fx + dx, fy + dy, th)})
        f = sim.camera.grab()
        r = tr.update(f)
        assert not r.ok and math.isnan(r.fy_uN), r
        assert "probe" in r.reason, r.reason


@pytest.mark.parametrize("x_m", [3.6e-3, 3.95e-3, -3.7e-3])
def test_robot_at_image_edge_is_not_ok(x_m):
    sim, tr = _baselined()
    sim.reset(pose=(x_m, 0.0, 0.3))
    f = sim.camera.grab()
    r = tr.update(f)
    assert not r.ok and math.isnan(r.fx_uN)
    # and it re-acquires after coming back
    sim.reset(pose=(0.0, 0.0, 0.3))
    sim.set_deflection((10e-6, 20e-6))
    f = sim.camera.grab()
    r = tr.update(f)
    assert r.ok, r.reason
    _check_ok_force(r, f, sim.robot)


def test_roi_frames_honour_origin():
    """A frame rendered as a sensor window gives the same reading as the full frame."""
    sim, tr = _baselined(pose=(0.4e-3, -0.3e-3, 1.0))
    sim.set_deflection((15e-6, -30e-6))
    full = sim.camera.grab()
    c, r0 = (int(v) for v in full.truth["robot_px"])
    roi = sim.camera.grab(roi=(c - 200, r0 - 200, 400, 400))
    a = tr.update(full)
    b = tr.update(roi)
    assert a.ok and b.ok
    assert abs(a.fx_uN - b.fx_uN) < 0.05 and abs(a.x_px - b.x_px) < 0.05


def test_reading_row_columns():
    r = ForceReading(frame_index=3, t_s=0.075, ok=False, reason="x")
    row = r.to_row()
    assert len(row) == len(CSV_COLUMNS)
    assert CSV_COLUMNS == (
        "frame",
        "t_s",
        "ok",
        "fx_uN",
        "fy_uN",
        "dx_um",
        "dy_um",
        "x_px",
        "y_px",
        "theta_deg",
        "quality",
    )
    assert row[2] == 0 and row[3] == "nan"
