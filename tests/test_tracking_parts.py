"""Part detector on twin frames against the twin's truth (``parts_pose_m``).

Independent expectation: the twin places each part where ``reset(parts=...)`` says, and
``truth["parts_pose_m"]`` records it; the detector sees only pixels, the scene spec (names,
sizes, start poses, obstacles) and the tracked robot pose and deflection. A binary
(threshold) centroid of a 150 um part (~600 px) is unbiased to a few hundredths of a pixel on
a clean render; the numbers quoted below were measured on this twin.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.color import ColorTracker
from ufsmm_sim.tracking.parts import PartDetector

PARTS = (
    PartSpec("sq", "square", (150e-6,), pose=(1.0e-3, 0.8e-3, 0.2)),
    PartSpec("disk", "disk", (120e-6,), pose=(-1.2e-3, -0.5e-3, 0.0)),
    PartSpec("rect", "rectangle", (200e-6, 100e-6), pose=(-1.0e-3, 1.0e-3, 0.5)),
)


def _err_px(out, truth, name, px):
    return float(np.hypot(*(out[name][:2] - np.array(truth["parts_pose_m"][name][:2]))) / px)


@pytest.mark.parametrize("kind", ["clean", "default"])
def test_parts_alone(kind):
    """Three parts far from the robot: centroid error < 0.3 px (measured: <= 0.08 px clean,
    similar with the default effects); square/rectangle heading within 0.02 rad (mod 90
    deg: minAreaRect cannot tell a square's sides apart)."""
    scene = SceneSpec(parts=PARTS)
    sim = SimBackend(robot=2, scene=scene)
    sim.camera.effects = CameraEffects.clean() if kind == "clean" else CameraEffects()
    sim.reset(pose=(0.0, 0.0, 0.3))
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    f = sim.camera.grab()
    out = det.update(f, np.array(sim.state().robot_pose))
    px = sim.rig.camera.pixel_size_m
    for name in ("sq", "disk", "rect"):
        assert det.seen[name]
        e = _err_px(out, f.truth, name, px)
        print(f"{kind} {name}: {e:.3f} px")
        assert e < 0.3
    for name in ("sq", "rect"):
        d = math.remainder(out[name][2] - f.truth["parts_pose_m"][name][2], math.pi / 2)
        assert abs(d) < 0.02


@pytest.mark.parametrize("gain", [0.55, 0.7, 1.0])
def test_parts_under_a_dimmer_backlight(gain):
    """The same frame with all its light scaled by ``gain`` (a rig view as dim as Fig. 6a's,
    backlight ~160 of 255, is 0.67 of the twin's 240): the dark level follows the frame's
    backlight (``dark_level``), so the parts are found as well as at full light, centroid
    error < 0.3 px (a fixed level set for the twin's backlight takes a dim backlight for
    parts)."""
    scene = SceneSpec(parts=PARTS)
    sim = SimBackend(robot=2, scene=scene)
    sim.reset(pose=(0.0, 0.0, 0.3))
    f = sim.camera.grab()
    dim = dataclasses.replace(f, rgb=np.round(f.rgb * gain).astype(np.uint8))
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    out = det.update(dim, np.array(sim.state().robot_pose))
    px = sim.rig.camera.pixel_size_m
    for name in ("sq", "disk", "rect"):
        assert det.seen[name], (gain, name)
        assert _err_px(out, f.truth, name, px) < 0.3, (gain, name)


def _touching(rid, effects, margin_runs):
    """A 150 um square touching the probe front while the probe is pushed back (kinematic
    deflection, part placed flush with the deflected front); the tracked pose and deflection
    come from the colour tracker. Returns the part errors (um) with the tight mask and with
    the loose (no deflection) one."""
    scene = SceneSpec(parts=(PartSpec("a", "square", (150e-6,), pose=(1.5e-3, 1.2e-3, 0.0)),))
    sim = SimBackend(robot=rid, scene=scene)
    sim.camera.effects = effects
    g, lim = sim.robot.geometry, sim.robot.deflection_limit_m
    th = 0.4
    pose = (0.2e-3, -0.1e-3, th)
    sim.reset(pose=pose)
    tr = ColorTracker(rid, sim.rig.camera)
    for _ in range(5):
        tr.update(sim.camera.grab())
    tight, loose = [], []
    c, s = math.cos(th), math.sin(th)
    for dyf in margin_runs:
        dx, dy = 0.1 * lim[0] * (1 if dyf < -0.3 else -1), dyf * lim[1]
        lx, ly = dx + 30e-6, g.probe_front_y + dy + 75e-6 + 0.3e-6
        wp = (pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly, th)
        sim.reset(pose=pose, parts={"a": wp})
        sim.set_deflection((dx, dy))
        f = sim.camera.grab()
        r = tr.update(f)
        assert r.ok, r.reason
        rp = np.array([r.x_m, r.y_m, r.theta_rad])
        want = np.array(f.truth["parts_pose_m"]["a"][:2])
        for defl, errs in ((np.array([r.dx_um, r.dy_um]) * 1e-6, tight), (None, loose)):
            det = PartDetector(scene, sim.robot, sim.rig.camera)
            det.parts["a"] = np.array(wp) + [50e-6, 0.0, 0.0]  # last seen nearby
            out = det.update(f, rp, deflection_m=defl)
            errs.append(np.hypot(*(out["a"][:2] - want)) * 1e6 if det.seen["a"] else np.inf)
    return np.array(tight), np.array(loose)


@pytest.mark.parametrize("rid", [2, 5, 7])
def test_part_touching_pushed_probe(rid):
    """Bias of a part flush with the probe front, deflection 0 to -60% of the y stop.

    The loose mask (undeflected probe box + 20 um) cuts 20 um + |deflection| off the part:
    12 um bias at zero deflection and the part lost (< half its area) once pushed. The tight
    mask (probe outline at the tracked deflection + 0.5 px) cuts ~1 px: measured 1.2-4.2 um
    (clean and with noise), bound 5 um."""
    for eff in (CameraEffects.clean(), CameraEffects(motion_blur=False)):
        tight, loose = _touching(rid, eff, (0.0, -0.2, -0.4, -0.6))
        print(f"robot {rid}: tight {np.round(tight, 2)} um, loose {np.round(loose, 2)} um")
        assert np.all(tight < 5.0)
        assert loose[0] > 8.0 and np.all(np.isinf(loose[2:]))


def test_roi_frame_same_as_full():
    """An ROI render (``origin_px`` != 0) gives the same part poses as the full frame."""
    scene = SceneSpec(parts=PARTS)
    sim = SimBackend(robot=2, scene=scene)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.0, 0.0, 0.3))
    pose = np.array(sim.state().robot_pose)
    full = sim.camera.grab()
    c, r = (int(v) for v in full.truth["parts_px"]["sq"])
    roi = sim.camera.grab(roi=(c - 150, r - 120, 300, 240))
    a = PartDetector(scene, sim.robot, sim.rig.camera).update(full, pose)
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    b = det.update(roi, pose)
    assert det.seen["sq"] and not det.seen["disk"]  # only the square is in the window
    assert np.allclose(a["sq"][:2], b["sq"][:2], atol=0.01 * sim.rig.camera.pixel_size_m)
    assert _err_px(b, roi.truth, "sq", sim.rig.camera.pixel_size_m) < 0.3


def test_part_cut_by_the_window_edge_keeps_its_last_pose():
    """A window whose left edge cuts the 150 um square (24 px) anywhere from 8 px left to 8
    px right of its centre (6 seeded draws): the cut blob (a third to two thirds of the
    part, its centroid pulled inwards by 4-8 px) must not update the part; it keeps its
    last pose (the scene's) and is not marked seen. The same window shifted 30 px left
    (the part wholly inside) still finds it within 0.3 px of the truth."""
    scene = SceneSpec(parts=PARTS)
    sim = SimBackend(robot=2, scene=scene)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.0, 0.0, 0.3))
    pose = np.array(sim.state().robot_pose)
    px = sim.rig.camera.pixel_size_m
    c, r = (int(v) for v in sim.camera.grab().truth["parts_px"]["sq"])
    rng = np.random.default_rng(600)
    for dx in rng.integers(-8, 9, size=6):
        roi = sim.camera.grab(roi=(c + int(dx), r - 120, 300, 240))
        det = PartDetector(scene, sim.robot, sim.rig.camera)
        out = det.update(roi, pose)
        assert not det.seen["sq"], dx
        assert np.array_equal(out["sq"], np.array(PARTS[0].pose)), dx
    roi = sim.camera.grab(roi=(c - 30, r - 120, 300, 240))
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    out = det.update(roi, pose)
    assert det.seen["sq"] and _err_px(out, roi.truth, "sq", px) < 0.3


def test_part_near_obstacle():
    """A fixed obstacle of the part's own size is masked: the part 60 um beside it is found
    (< 0.3 px) even when its last position is nearer the obstacle than the part."""
    part = PartSpec("sq", "square", (150e-6,), pose=(1.0e-3, 0.5e-3, 0.0))
    obst = ObstacleSpec("wall", (150e-6, 150e-6), pose=(1.0e-3, 0.71e-3, 0.0))
    scene = SceneSpec(parts=(part,), obstacles=(obst,))
    sim = SimBackend(robot=2, scene=scene)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(-1e-3, -0.5e-3, 0.0))
    f = sim.camera.grab()
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    det.parts["sq"] = np.array([1.0e-3, 0.66e-3, 0.0])  # 50 um from the wall, 160 from the part
    out = det.update(f, np.array(sim.state().robot_pose))
    assert det.seen["sq"]
    assert _err_px(out, f.truth, "sq", sim.rig.camera.pixel_size_m) < 0.3
    # the wall alone (part moved away) is never reported as the part
    sim.reset(pose=(-1e-3, -0.5e-3, 0.0), parts={"sq": (-1.5e-3, 1.2e-3, 0.0)})
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    det.parts["sq"] = np.array([1.0e-3, 0.66e-3, 0.0])
    out = det.update(sim.camera.grab(), np.array(sim.state().robot_pose))
    assert not det.seen["sq"] and np.allclose(out["sq"], [1.0e-3, 0.66e-3, 0.0])


def test_matching_is_stable():
    """Two identical squares 300 um apart: a moves 60 um per frame towards b's start while b
    moves away, so each frame b's new blob is within ``max_jump_m`` of a's last position
    too: names follow the parts (nearest last position, each blob used once). A jump beyond
    ``max_jump_m`` is not followed (the part keeps its last pose); a NaN robot pose updates
    nothing."""
    a = PartSpec("a", "square", (120e-6,), pose=(-0.15e-3, 0.8e-3, 0.0))
    b = PartSpec("b", "square", (120e-6,), pose=(0.15e-3, 0.8e-3, 0.0))
    scene = SceneSpec(parts=(a, b))
    sim = SimBackend(robot=2, scene=scene)
    sim.camera.effects = CameraEffects.clean()
    det = PartDetector(scene, sim.robot, sim.rig.camera)
    robot = (0.0, -1.0e-3, 0.0)
    px = sim.rig.camera.pixel_size_m
    for k in range(1, 4):
        pa = (-0.15e-3 + 60e-6 * k, 0.8e-3, 0.0)
        pb = (0.15e-3, 0.8e-3 + 60e-6 * k, 0.0)
        sim.reset(pose=robot, parts={"a": pa, "b": pb})
        f = sim.camera.grab()
        out = det.update(f, np.array(robot))
        assert _err_px(out, f.truth, "a", px) < 0.3
        assert _err_px(out, f.truth, "b", px) < 0.3
    last_a = out["a"].copy()
    sim.reset(pose=robot, parts={"a": (-1.5e-3, 0.2e-3, 0.0), "b": pb})  # a jumps 1.6 mm
    out = det.update(sim.camera.grab(), np.array(robot))
    assert np.allclose(out["a"], last_a)
    out2 = det.update(sim.camera.grab(), np.full(3, np.nan))
    assert np.allclose(out2["b"], out["b"])
