"""Colour tracker in motion: drives at the robot's top speed with the camera twin's motion
blur, and occlusion of moving fiducials (issue 14, item 6).

Independent expectation: the twin's ``truth`` record (mid-exposure pose, the deflection set
kinematically, ``probe_force_N``); the tracker never sees it.

The drive (:func:`_drive`, documented range): robot and seed drawn per drive; start pose
x in +/-1.5 mm, y in +/-1.2 mm, heading uniform; 5 baseline frames at rest, then 2 s (80
frames at 40 Hz) through random waypoints in |x| <= 2.5 mm, |y| <= 1.8 mm. An external force
at the robot's centre of mass points at the current waypoint; its size is servoed each frame
to the segment's speed, alternately the top speed (12 mm/s: the coils are being sized so
that no robot exceeds it in the view) and one drawn in 6-12 mm/s. Because the force acts at
the centre of mass, not at the drag centre, the robot turns to line the two up: every
waypoint is a sharp corner (the velocity turns within a frame) followed by a fast turn
(measured up to ~7.5 rad/s). The spring deflection is set each frame (as a push would hold
it) along a path towards a target drawn per segment within +/-50 % of the hard stops (-y
kept above -95 um, as ``test_tracking.py``). The camera frames a 320 px sensor window on the
robot (the camera's choice, as the console's view; the tracker only sees the frame), with
default effects: motion blur (~8 px at 12 mm/s over the 4 ms exposure), vignetting,
defocus, shot and read noise.

Before issue 14 about half of such frames were rejected as "probe fiducial merged (area
x1.3-1.9)": the fiducial weighting took dark disc pixels for fiducial under blur. The
blur-invariant mass of :mod:`ufsmm_sim.tracking.blobs` and the blur-eroded footprint of
:mod:`ufsmm_sim.tracking.gates` fix that; the window around both the last and the predicted
pose (and a same-frame search when a fiducial is not in it) keeps sharp corners tracked.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.geometry import film_drag_N_s_m
from ufsmm_sim.pixels import square_roi
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.color import ColorTracker

TOP_SPEED_M_S = 12e-3
FRAME_S = 0.025
N_FRAMES = 80  # 2 s
ROI_PX = 320


def _grab(sim):
    """A frame of the sensor window centred on the robot (the camera framing)."""
    centre = sim.camera.truth()["robot_px"]
    return sim.camera.grab(roi=square_roi(centre, ROI_PX, sim.rig.camera, grid_px=16))


def _drive(rid: int, seed: int, effects: CameraEffects, paint=None):
    """One drive (see the module docstring). ``paint(i, frame) -> frame`` may alter the
    image of frame ``i`` (occluders). Returns per-frame records."""
    rng = np.random.default_rng(seed)
    sim = SimBackend(robot=rid, seed=seed)
    sim.camera.effects = effects
    cam, robot = sim.rig.camera, sim.robot
    lim = robot.deflection_limit_m
    pose = (rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-1.2e-3, 1.2e-3), rng.uniform(-np.pi, np.pi))
    sim.reset(pose=pose)
    tr = ColorTracker(rid, cam)
    for _ in range(tr.n_baseline):
        assert tr.update(_grab(sim)).reason.startswith("baseline")

    def waypoint(frm=(pose[0], pose[1])):
        # at least 1.5 mm away: a segment then lasts >= ~5 frames at the top speed (a waypoint
        # drawn next to the robot ended its top-speed segment after one or two frames)
        while True:
            w = np.array([rng.uniform(-2.5e-3, 2.5e-3), rng.uniform(-1.8e-3, 1.8e-3)])
            if np.hypot(*(w - frm)) >= 1.5e-3:
                return w

    def defl_target():
        d = rng.uniform(-0.5, 0.5, 2) * lim
        return np.array([d[0], max(d[1], -95e-6)])

    wpt, segment = waypoint(), 0
    speed = TOP_SPEED_M_S
    d, d_goal = np.zeros(2), defl_target()
    # the film drag at the top speed (drag is linear in speed; friction is small beside it);
    # servoed below
    force = film_drag_N_s_m(robot, sim.rig) * TOP_SPEED_M_S
    out = []
    for i in range(N_FRAMES):
        x, y, _ = sim.robot_pose()
        if np.hypot(*(wpt - (x, y))) < 0.6e-3:
            wpt, segment = waypoint((x, y)), segment + 1
            speed = TOP_SPEED_M_S if segment % 2 == 0 else rng.uniform(6e-3, TOP_SPEED_M_S)
            d_goal = defl_target()
        psi = math.atan2(wpt[1] - y, wpt[0] - x)
        sim.apply_robot_force([force * math.cos(psi), force * math.sin(psi), 0.0])
        sim.step(FRAME_S)
        v = float(np.hypot(*sim.state().robot_vel[:2]))
        if v > 1e-4:  # drag is linear in speed: scale the force towards the target speed
            force *= float(np.clip(speed / v, 0.7, 1.4)) ** 0.7
        d = d + np.clip(d_goal - d, -0.2 * lim, 0.2 * lim)
        sim.set_deflection(d)
        f = _grab(sim)
        if paint is not None:
            f = paint(i, f)
        r = tr.update(f)
        truth_d = np.array(f.truth["deflection_px"])
        rec = {
            "ok": r.ok,
            "reason": r.reason,
            "speed": v,
            "omega": float(sim.state().robot_vel[2]),
            "frame": i,
        }
        if r.ok:
            px = cam.pixel_size_m
            rec["err_px"] = math.hypot(
                r.dx_um * 1e-6 / px - truth_d[0], r.dy_um * 1e-6 / px - truth_d[1]
            )
            rec["force_res"] = float(
                np.max(np.abs(np.array(r.force_N) - f.truth["probe_force_N"]) / robot.resolution_N)
            )
        out.append(rec)
    return out, robot


def _summary(recs):
    e = np.array([r["err_px"] for r in recs if r["ok"]])
    return {
        "lost": sum(not r["ok"] for r in recs),
        "reasons": sorted({r["reason"] for r in recs if not r["ok"]}),
        "worst_force_res": max((r["force_res"] for r in recs if r["ok"]), default=0.0),
        "err": e,
        "speed": np.array([r["speed"] for r in recs]),
        "omega": np.array([r["omega"] for r in recs]),
    }


def _check_drive(s):
    # the drive really went at the top speed and turned fast
    assert np.mean(s["speed"] >= 0.95 * TOP_SPEED_M_S) >= 0.25, np.median(s["speed"])
    assert np.max(np.abs(s["omega"])) >= 4.0, np.max(np.abs(s["omega"]))
    assert s["lost"] == 0, s["reasons"]
    # no confident wrong force: every ok force within 3x the robot's resolution per axis
    assert s["worst_force_res"] <= 3.0


@pytest.mark.slow
def test_top_speed_drive_holds_track():
    """Two drives (robots drawn), default effects: 0 lost frames of 160, every force within
    3x resolution, and the p99 target (0.3 px) pooled over the drives. Measured over all 7
    robots with the same drive: 0 lost of 560, worst force error 0.27x resolution, pooled
    mean 0.102 px and p99 0.25 px (0.28x, 0.114 and 0.24 at the 0.6 px defocus). The mean target (0.1 px) holds only with multisampled
    renders (:func:`test_top_speed_drive_accuracy_all_robots` says why)."""
    rng = np.random.default_rng(14)
    errs = []
    for rid in rng.choice(np.arange(1, 8), size=2, replace=False):
        recs, _ = _drive(int(rid), int(rng.integers(1 << 16)), CameraEffects())
        s = _summary(recs)
        print(
            f"robot {rid}: lost {s['lost']}, worst force {s['worst_force_res']:.2f} x res, "
            f"err mean {s['err'].mean():.3f} p99 {np.percentile(s['err'], 99):.3f} px, "
            f"speed median {np.median(s['speed']) * 1e3:.1f} mm/s, "
            f"|omega| max {np.abs(s['omega']).max():.1f} rad/s"
        )
        _check_drive(s)
        errs.append(s["err"])
    assert np.percentile(np.concatenate(errs), 99) <= 0.3


@pytest.mark.slow
def test_top_speed_drive_accuracy_all_robots():
    """All 7 robots, one drive each, default effects with 4x multisampled renders: 0 lost,
    no confident wrong force, and the sensor targets pooled over the robots: deflection
    error mean <= 0.1 px, p99 <= 0.3 px (measured 0.079 / 0.156 px at the 1.2 px
    defocus; 0.064 / 0.14 at 0.6).

    Why multisampling: a sensor integrates light over each pixel's area, the twin's render
    samples one point per pixel. A still fiducial's centroid then carries ~0.05 px of
    aliasing that depends on its sub-pixel place; blur averages it out of the moving frames
    (fiducials measured to 0.02 px there), but the baseline, recorded at rest, keeps it, and
    every moving frame's deflection inherits it (pooled mean 0.114 px without
    multisampling, 0.064 px with it)."""
    eff = dataclasses.replace(CameraEffects(), antialias_samples=4)
    pooled = []
    for rid in range(1, 8):
        recs, _ = _drive(rid, 100 + rid, eff)
        s = _summary(recs)
        print(f"robot {rid}: lost {s['lost']}, err mean {s['err'].mean():.3f} px")
        _check_drive(s)
        pooled.append(s["err"])
    e = np.concatenate(pooled)
    print(f"pooled: mean {e.mean():.3f} px, p99 {np.percentile(e, 99):.3f} px")
    assert e.mean() <= 0.1
    assert np.percentile(e, 99) <= 0.3


def _painted(i: int) -> bool:
    """Frames that get an occluder: every 4th from frame 8 on."""
    return i >= 8 and i % 4 == 0


def _occluder(kind: str, rng):
    """``paint(i, frame)``: :func:`_painted` frames get an occluder drawn on the image at
    the fiducial's true place (something over the moving robot: a part or an obstacle seen
    on top). ``kind``: "probe" / "body" (a dark disc of the fiducial's size at the twin's part
    grey, 0.9-1.1 radii off the fiducial in a random direction: 34-45 % of it covered, so
    the mass gate must catch it), "probe_all" (the whole fiducial covered)."""
    r_px = 40e-6 / 6.17e-6  # the fiducial radius (80 um diameter)
    grey = int(0.16 * 255)  # the twin's SU-8 part (ufsmm_sim.model.PART_RGBA)

    def paint(i, f):
        if not _painted(i):
            return f
        which = "body" if kind == "body" else "probe"
        c = np.array(f.truth[f"fiducial_{which}_px"]) - f.origin_px
        if kind == "probe_all":
            rad, off = 1.6 * r_px, np.zeros(2)
        else:  # a disc of the fiducial's size, 0.9-1.1 radii off: 34-45 % covered
            a = rng.uniform(-np.pi, np.pi)
            rad, off = r_px, rng.uniform(0.9, 1.1) * r_px * np.array([math.cos(a), math.sin(a)])
        img = f.rgb.copy()
        cc = tuple(int(round(v * 16)) for v in c + off)
        cv2.circle(img, cc, int(round(rad * 16)), (grey, grey, grey + 5), -1, cv2.LINE_AA, 4)
        return dataclasses.replace(f, rgb=img)

    return paint


@pytest.mark.slow
@pytest.mark.parametrize(("rid", "kind"), [(2, "probe"), (3, "body"), (5, "probe_all")])
def test_occluded_fiducial_in_motion_rejected(rid, kind):
    """During a top-speed drive, a fiducial half covered (or wholly) by something on top is
    rejected on every such frame (ok=False, NaN force), while every other frame of the
    drive stays ok with the right force: the gates reject occlusion, not blur."""
    rng = np.random.default_rng(rid)
    recs, _ = _drive(rid, 200 + rid, CameraEffects(), paint=_occluder(kind, rng))
    painted = [r for r in recs if _painted(r["frame"])]
    clean = [r for r in recs if not _painted(r["frame"])]
    assert len(painted) >= 15
    print(sorted({r["reason"] for r in painted}))
    assert not any(r["ok"] for r in painted), [r["reason"] for r in painted if r["ok"]]
    assert all("fiducial" in r["reason"] for r in painted)
    # the frame after an occluded one is searched afresh; all clean frames stay ok
    assert all(r["ok"] for r in clean), [r["reason"] for r in clean if not r["ok"]]
    assert max(r["force_res"] for r in clean) <= 3.0
