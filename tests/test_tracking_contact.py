"""Colour tracker in contact: the probe pressing a fixed obstacle, SU-8 parts lying against the
frame's side rails and touching the probe front.

Independent expectation: the twin's ``truth`` (``probe_force_N`` from the simulated spring, or
from ``set_deflection``; heading from the simulated pose) is the ground truth; the tracker never
sees it. Contact is exactly when the force matters (the paper's control pushes against a fixed
object), so the tracker must stay ok while something dark touches the robot from outside:
ok on >= 95 % of the frames after the baseline, and on every ok frame the force within 3x the
robot's resolution per axis (a wrong force with ok=True is the worst failure). Before this
test the tracker lost 40 s of the shipped transport scenario while robot 2 pressed its probe
against the fixed block, and ~40 % of the frames below with a part against a rail.

The camera has its default effects (motion blur, vignetting, defocus, shot and read noise).
Pressing forces stay within what the twin can show: beyond a -95 um y deflection its probe
disc slides under the Ni body (see ``test_tracking.py``), which is an honest failure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.color import ColorTracker

FAR = (2.5e-3, 2.0e-3, 0.0)  # parked parts, out of the robot's way
FAR2 = (-2.5e-3, 2.0e-3, 0.0)
SQUARE = 150e-6


def _world(pose, lx, ly):
    """Robot-frame point (m) -> dish frame (m)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly)


def _force_err(r, f, robot):
    """|tracked - true| force per axis, in units of the robot's resolution."""
    return np.abs(np.array(r.force_N) - f.truth["probe_force_N"]) / np.array(robot.resolution_N)


def _check(r, f, robot):
    """On an ok frame: force within 3x resolution per axis, heading within 3 mrad."""
    if r.ok:
        e = _force_err(r, f, robot)
        assert np.all(e <= 3.0), (r, f.truth["probe_force_N"])
        assert abs(math.remainder(r.theta_rad - f.truth["theta_rad"], 2 * math.pi)) < 3e-3, r


def _miss(sim, tr):
    """A frame that misses the robot (a sensor window in the corner): the tracker loses it,
    so the next frame is a full-image search, the path that failed in contact before."""
    r = tr.update(sim.camera.grab(roi=(0, 0, 200, 200)))
    assert not r.ok and math.isnan(r.fy_uN)


def _baselined(sim, rid, pose):
    sim.camera.effects = CameraEffects()
    sim.reset(pose=pose)
    tr = ColorTracker(rid, sim.rig.camera)
    for _ in range(5):
        r = tr.update(sim.camera.grab())
        assert r.reason.startswith("baseline"), r.reason
    return tr


@pytest.mark.slow
@pytest.mark.parametrize(
    ("rid", "forces_uN", "pose", "width_um"),
    [
        # the transport scenario's block and approach (robot 2, heading 0)
        (2, (10.0, 30.0, 50.0), (-1.5e-3, -0.63e-3, 0.0), 500),
        # a wall wider than the robot, at a heading
        (2, (10.0, 30.0), (0.4e-3, 0.2e-3, 0.5), 1500),
        # robot 3 (range 0-10 uN): 1-4 uN, 20-85 um of deflection
        (3, (1.0, 2.5, 4.0), (-1.5e-3, -0.63e-3, 0.0), 500),
        (3, (1.0, 3.0), (0.3e-3, -0.2e-3, -0.7), 1500),
    ],
)
def test_probe_pressing_fixed_block(rid, forces_uN, pose, width_um):
    """The robot is pushed (a constant force at its drag centre, no torque) into a fixed block
    30 um ahead of the probe; each force is held 20 frames, and the tracker loses the robot
    twice per force (a frame that misses it) so that it re-acquires it in contact.
    Expectation: ok on >= 95 % of the frames after the baseline (the deliberate misses not
    counted), every ok force within 3x resolution and heading within 3 mrad, and the probe
    really pressed (the true force reaches 60 % of the largest push: the robot's floor
    friction takes the rest)."""
    robot_g = SimBackend(robot=rid).robot.geometry
    w = width_um * 1e-6
    cx, cy = _world(pose, 0.0, robot_g.probe_front_y + 30e-6 + 100e-6)
    block = ObstacleSpec("block", (w, 200e-6), (cx, cy, pose[2]))
    sim = SimBackend(robot=rid, scene=SceneSpec(obstacles=(block,)))
    tr = _baselined(sim, rid, pose)
    oks, fy = [], []
    for F in forces_uN:
        fw = _world((0.0, 0.0, pose[2]), 0.0, F * 1e-6)
        sim.apply_robot_force([fw[0], fw[1], 0.0], at_centroid=True)
        for i in range(20):
            sim.step(0.025)
            if i in (7, 15):
                _miss(sim, tr)
            f = sim.camera.grab()
            r = tr.update(f)
            oks.append(r.ok)
            fy.append(f.truth["probe_force_N"][1])
            _check(r, f, sim.robot)
    print(f"robot {rid}: ok {np.mean(oks):.3f}, max true fy {max(fy) * 1e6:.1f} uN")
    assert max(fy) >= 0.6 * forces_uN[-1] * 1e-6
    assert np.mean(oks) >= 0.95


def _kinematic_contacts(rid, at_rail: bool, at_front: bool, n: int = 10, seed: int = 0):
    """Random deflections (set kinematically) with a 150 um square flush against a side rail
    (anywhere along the 930 um side, either side) and/or flush against the deflected probe
    front; every third frame follows a miss (full-image search). Returns the ok flags."""
    rng = np.random.default_rng(seed)
    parts = (
        PartSpec("a", "square", (SQUARE,), pose=FAR),
        PartSpec("b", "square", (SQUARE,), pose=FAR2),
    )
    sim = SimBackend(robot=rid, scene=SceneSpec(parts=parts))
    g, lim = sim.robot.geometry, sim.robot.deflection_limit_m
    th = 0.4
    pose = (0.2e-3, -0.1e-3, th)
    tr = _baselined(sim, rid, pose)
    oks = []
    for i in range(n):
        d = np.array([rng.uniform(-0.6, 0.6) * lim[0], rng.uniform(-0.4, 0.8) * lim[1]])
        d[1] = max(d[1], -90e-6)
        side = 1 if i % 2 == 0 else -1
        y_rail = rng.uniform(g.rear_plate_y[0] + SQUARE / 2, g.rails_y[1] - SQUARE / 2)
        pa = FAR
        if at_rail:  # 0.3 um gap: touching, without the contact solver pushing it away
            pa = (*_world(pose, side * (g.width / 2 + SQUARE / 2 + 0.3e-6), y_rail), th)
        pb = FAR2
        if at_front:
            lx = d[0] + rng.uniform(-40e-6, 40e-6)
            ly = g.probe_front_y + d[1] + SQUARE / 2 + 0.3e-6
            pb = (*_world(pose, lx, ly), th)
        sim.reset(pose=pose, parts={"a": pa, "b": pb})
        sim.set_deflection(d)
        if i % 3 == 2:
            _miss(sim, tr)
        f = sim.camera.grab()
        r = tr.update(f)
        _check(r, f, sim.robot)
        oks.append(r.ok)
    return oks


@pytest.mark.parametrize("rid", [2, 3])
def test_part_lying_against_side_rail(rid):
    """A part lying against the frame's side rail (square assembly lost the robot there):
    ok on >= 95 % of the frames (measured: all), accurate on every ok frame."""
    oks = _kinematic_contacts(rid, at_rail=True, at_front=False)
    assert np.mean(oks) >= 0.95, oks


@pytest.mark.parametrize("rid", [2, 3])
def test_part_at_probe_front_and_rail(rid):
    """A part flush against the deflected probe front (as while pushing it), with a second
    part against a side rail: ok on >= 95 % of the frames, accurate on every ok frame."""
    oks = _kinematic_contacts(rid, at_rail=True, at_front=True, seed=1)
    assert np.mean(oks) >= 0.95, oks


def test_part_pushed_by_probe():
    """Robot 3 pushes a free 150 um square with its probe (constant force at the drag centre),
    the part starting 20 um ahead of the probe front, touching the rail's side line too.
    Expectation: ok on >= 95 % of the frames, every ok force within 3x resolution, and the
    part really pushed (it moves > 20 um)."""
    rid, th = 3, 0.3
    pose = (-0.3e-3, -0.5e-3, th)
    g = SimBackend(robot=rid).robot.geometry
    start = (*_world(pose, 60e-6, g.probe_front_y + 20e-6 + SQUARE / 2), th)
    sim = SimBackend(
        robot=rid, scene=SceneSpec(parts=(PartSpec("p", "square", (SQUARE,), pose=start),))
    )
    tr = _baselined(sim, rid, pose)
    fw = _world((0.0, 0.0, th), 0.0, 3e-6)
    sim.apply_robot_force([fw[0], fw[1], 0.0], at_centroid=True)
    oks = []
    for i in range(30):
        sim.step(0.025)
        if i == 20:
            _miss(sim, tr)
        f = sim.camera.grab()
        r = tr.update(f)
        _check(r, f, sim.robot)
        oks.append(r.ok)
    moved = np.hypot(*(sim.part_pose("p")[:2] - np.array(start[:2])))
    print(f"part moved {moved * 1e6:.0f} um, ok {np.mean(oks):.3f}")
    assert moved > 20e-6
    assert np.mean(oks) >= 0.95, oks


def test_part_on_frame_never_wrong_force():
    """A part thicker than the robot lying ON the rear plate or a rail (drawn on top: it
    occludes the frame, unlike one touching it from outside): the tracker may stay ok only
    with the right force, and must say not-ok when it covers a fiducial."""
    rid, pose = 2, (0.0, 0.0, 0.2)
    part = PartSpec("p", "square", (SQUARE,), pose=FAR, thickness_m=200e-6)
    sim = SimBackend(robot=rid, scene=SceneSpec(parts=(part,)))
    tr = _baselined(sim, rid, pose)
    g = sim.robot.geometry
    spots = [(-330e-6, -450e-6), (330e-6, 150e-6), (-330e-6, 100e-6), (0.0, -560e-6)]
    spots.append(g.body_fiducial)  # covers the body fiducial
    for k, (lx, ly) in enumerate(spots):
        sim.reset(pose=pose, parts={"p": (*_world(pose, lx, ly), pose[2] + 0.3)})
        sim.set_deflection((10e-6, 30e-6))
        f = sim.camera.grab()
        r = tr.update(f)
        _check(r, f, sim.robot)
        if k == len(spots) - 1:
            assert not r.ok and math.isnan(r.fx_uN), r
