"""The colour tracker over the whole sensing range (issue 14, item 6).

Every Table I robot, one random pose each, default camera effects, the spring deflected
kinematically to 0, 50, 90 and 100 % of its hard stop (range / K, the catalog's
``deflection_limit_m``) along +x, -x, +y and -y. Independent expectation: the twin's truth
record of the deflection in pixels. Targets of the force sensor (issue 4): pooled mean error
<= 0.1 px, p99 <= 0.3 px, and no frame lost: the per-robot geometry gives the probe its free
travel up to the hard stop on each axis (issue 14, item 3), so the probe fiducial stays in
view (measured: pooled mean 0.091 px, p99 0.26 px, 0 lost of 112).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.color import ColorTracker

FRACTIONS = (0.0, 0.5, 0.9, 1.0)
AXES = ((1, 0), (-1, 0), (0, 1), (0, -1))


@pytest.mark.slow
def test_every_robot_tracked_over_its_whole_range():
    rng = np.random.default_rng(11)
    pooled, lost = [], []
    for rid in range(1, 8):
        sim = SimBackend(robot=rid)
        sim.camera.effects = CameraEffects()
        px = sim.rig.camera.pixel_size_m
        lim = np.asarray(sim.robot.deflection_limit_m)
        pose = (rng.uniform(-2e-3, 2e-3), rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-np.pi, np.pi))
        sim.reset(pose=pose)
        tr = ColorTracker(rid, sim.rig.camera)
        for _ in range(tr.n_baseline):
            assert tr.update(sim.camera.grab()).reason.startswith("baseline")
        for frac in FRACTIONS:
            for axis in AXES:
                sim.set_deflection(np.array(axis) * frac * lim)
                f = sim.camera.grab()
                r = tr.update(f)
                if not r.ok:
                    lost.append((rid, frac, axis, r.reason))
                    continue
                t = np.asarray(f.truth["deflection_px"])
                pooled.append(math.hypot(r.dx_um * 1e-6 / px - t[0], r.dy_um * 1e-6 / px - t[1]))
    e = np.array(pooled)
    print(f"full range: {len(e)} frames, mean {e.mean():.3f} px, p99 {np.percentile(e, 99):.3f}")
    assert not lost, lost
    assert e.mean() <= 0.1
    assert np.percentile(e, 99) <= 0.3
