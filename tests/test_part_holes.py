"""SU-8 parts drawn with through-holes, as the paper's Fig. 6a parts (issue 14, item 5).

Independent expectations: the holes are placed by ``PartSpec.holes_m`` (the twin's own truth
of where each hole is and how wide), so a rendered frame must show the backlight at each hole
(an enclosed bright region of the hole's area) and the part's dark silicon around it; the
holes are drawn only, so the compiled model's mass, inertia and contacts are those of the
same part without holes; the part detector fills holes, so it still finds the outline's
centroid (the twin's ``parts_pose_m``) to the accuracy of tests/test_tracking_parts.py.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.pixels import world_to_px
from ufsmm_sim.scene import PartSpec, SceneSpec, fig6a_part, polygon_centroid
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.parts import PartDetector, dark_level


def test_holes_are_checked():
    sq = dict(name="s", shape="square", size_m=(150e-6,))
    PartSpec(**sq, holes_m=((0.0, 0.0, 40e-6),))
    with pytest.raises(ConfigError, match="not wholly inside"):
        PartSpec(**sq, holes_m=((60e-6, 0.0, 40e-6),))  # reaches 5 um past the edge
    with pytest.raises(ConfigError, match="overlap"):
        PartSpec(**sq, holes_m=((-15e-6, 0.0, 40e-6), (15e-6, 0.0, 40e-6)))
    with pytest.raises(ConfigError, match="diameter > 0"):
        PartSpec(**sq, holes_m=((0.0, 0.0, -1e-6),))
    # the U's leg ends are collinear but apart: a simple polygon
    assert fig6a_part("u", "u").shape == "polygon"
    with pytest.raises(ConfigError, match="kind"):
        fig6a_part("v", "v")


def _without_holes(p: PartSpec) -> PartSpec:
    return PartSpec(p.name, p.shape, p.size_m, p.pose, p.thickness_m, p.density_kg_m3, p.vertices_m)


def test_holes_change_no_physics():
    """Same body masses and inertias, same collision geoms (count, type, size, place)."""
    parts = (fig6a_part("u", "u", (1.5e-3, 0.8e-3, 0.3)), fig6a_part("l", "l", (-1.6e-3, 1e-3, 1)))
    a = SimBackend(robot=2, scene=SceneSpec(parts=parts)).model
    b = SimBackend(robot=2, scene=SceneSpec(parts=tuple(map(_without_holes, parts)))).model
    assert np.array_equal(a.body_mass, b.body_mass)
    assert np.array_equal(a.body_inertia, b.body_inertia)
    ca, cb = a.geom_contype != 0, b.geom_contype != 0
    assert ca.sum() == cb.sum()
    for field in ("geom_type", "geom_size", "geom_pos", "geom_bodyid"):
        assert np.array_equal(getattr(a, field)[ca], getattr(b, field)[cb]), field
    assert a.ngeom == b.ngeom + 6  # three drawn holes per part


@pytest.mark.parametrize("kind", ["u", "l"])
def test_holes_are_drawn_where_placed(kind):
    """Each hole of a Fig. 6a part at a random pose is an enclosed bright region in the dark
    part, centred on its placed centre (within 0.5 px) with the placed area (within 15 %:
    a 5-6 Fig. 6a px hole is 17-20 sensor px across, so the edge pixels are ~20 % of it)."""
    rng = np.random.default_rng(3 if kind == "u" else 4)
    pose = (rng.uniform(0.8e-3, 1.6e-3), rng.uniform(-1e-3, 1e-3), rng.uniform(-np.pi, np.pi))
    part = fig6a_part(kind, "p", pose)
    sim = SimBackend(robot=2, scene=SceneSpec(parts=(part,)))
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(-1.5e-3, 0.0, 0.0))
    f = sim.camera.grab()
    grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
    px = sim.rig.camera.pixel_size_m
    dark = (grey < dark_level(grey)).astype(np.uint8)
    # enclosed bright regions: the dark mask's holes
    contours, hier = cv2.findContours(dark, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    inner = [c for c, h in zip(contours, hier[0], strict=True) if h[3] >= 0]
    found = []
    for c in inner:
        m = np.zeros_like(dark)
        cv2.drawContours(m, [c], -1, 1, thickness=-1)
        hole = (m > 0) & (dark == 0)
        ys, xs = np.nonzero(hole)
        if len(xs) > 20:
            found.append((np.array([xs.mean(), ys.mean()]), len(xs)))
    x, y, th = part.pose
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    # only those inside the part's outline (the robot's spring window is enclosed too)
    v = part.outline_m() - polygon_centroid(part.outline_m())
    outline = world_to_px(v @ rot.T + [x, y], sim.rig.camera).astype(np.float32)
    found = [h for h in found if cv2.pointPolygonTest(outline, tuple(map(float, h[0])), False) > 0]
    assert len(found) == len(part.holes_m), len(found)
    for hx, hy, hd in part.holes_m:
        want = world_to_px(rot @ [hx, hy] + [x, y], sim.rig.camera)
        centre, area = min(found, key=lambda h: np.hypot(*(h[0] - want)))
        assert np.hypot(*(centre - want)) < 0.5, (centre, want)
        assert abs(area / (math.pi * (hd / 2 / px) ** 2) - 1) < 0.15, area


@pytest.mark.parametrize("kind", ["clean", "default"])
def test_detector_finds_holed_parts(kind):
    """Fig. 6a parts (as measured, and at 150 um: scale 150/1180) at random poses: each seen,
    centroid error < 0.3 px, as tests/test_tracking_parts.py asks of solid parts."""
    rng = np.random.default_rng(21)
    for scale in (1.0, 150 / 1180):
        for _ in range(2):
            parts = (
                fig6a_part(
                    "u", "u", (rng.uniform(1.2, 1.8) * 1e-3, 0.9e-3, rng.uniform(-3, 3)), scale
                ),
                fig6a_part(
                    "l", "l", (rng.uniform(1.2, 1.8) * 1e-3, -1.1e-3, rng.uniform(-3, 3)), scale
                ),
            )
            scene = SceneSpec(parts=parts)
            sim = SimBackend(robot=2, scene=scene)
            sim.camera.effects = CameraEffects.clean() if kind == "clean" else CameraEffects()
            sim.reset(pose=(-1.0e-3, 0.0, 0.2))
            det = PartDetector(scene, sim.robot, sim.rig.camera)
            f = sim.camera.grab()
            out = det.update(f, np.array(sim.state().robot_pose))
            px = sim.rig.camera.pixel_size_m
            for name in ("u", "l"):
                assert det.seen[name], (scale, name)
                truth = np.array(f.truth["parts_pose_m"][name][:2])
                e = float(np.hypot(*(out[name][:2] - truth)) / px)
                print(f"{kind} scale {scale:.3f} {name}: {e:.3f} px")
                assert e < 0.3, (scale, name, e)
