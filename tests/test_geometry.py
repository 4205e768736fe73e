"""Per-robot geometry (issue 14 item 3): hard stops where Table I puts them, the exact
footprint, the render limit. Each test states the independent number it compares against."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from geometry_raster import raster_moments

from ufsmm_sim.catalog import _design, load_robot, robot_ids
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.geometry import layout, robot_shape

ROBOTS = robot_ids()
DIRECTIONS = [(0, 1), (0, -1), (1, -1)]  # (axis, sign) with a rigid stop: +-x, -y


def _case(robot_id: int, effector: str | None = None):
    robot = load_robot(robot_id)
    if effector is not None:
        robot = dataclasses.replace(robot, end_effector=effector)
    return robot


@pytest.mark.parametrize(
    "robot_id, effector", [(r, None) for r in ROBOTS] + [(3, "fork"), (3, "paddle")]
)
def test_footprint_moments_match_a_raster_of_the_outline(robot_id, effector):
    """Footprint of frame + spring + probe: the polygon union's area, centroid and polar
    moment equal a 0.5 um raster of the outline (tests/geometry_raster.py, rebuilt from the
    laid-out dimensions) within the raster's own error bound |dA| <= P p / 2 (and that bound
    times the largest radius for the centroid, times its square for the moment). The bound
    is tight enough to catch the first wave's two errors: the stem/disc/base overlap counted
    twice and the spring left out both exceed it."""
    robot = _case(robot_id, effector)
    shape = robot_shape(robot)
    area, cen, jpol, da = raster_moments(robot)
    corners = np.concatenate([p for p in shape.solid_polygons_m()])
    r_max = float(np.max(np.hypot(*(corners - cen).T)))
    assert shape.area_m2 == pytest.approx(area, abs=da)
    np.testing.assert_allclose(shape.centroid_m, cen, atol=2 * da * r_max / area)
    assert shape.polar_moment_m4 == pytest.approx(jpol, abs=2 * da * r_max**2)
    # the two errors the union removes are each larger than the bound
    pieces = sum(4 * b.half[0] * b.half[1] for b in (*shape.frame, *shape.probe, *shape.spring))
    overlap = pieces + math.pi * shape.probe_disc[2] ** 2 - shape.area_m2
    spring = sum(4 * b.half[0] * b.half[1] for b in shape.spring)
    assert overlap > 2 * da and spring > 10 * da


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_rigid_stops_lie_at_the_table_i_travel(robot_id):
    """Measured on the shapes (box/box and disc/box sweeps), the probe's free travel to the
    frame equals Table I's range / K on +x, -x and -y to 1e-12 m; +y has no rigid stop
    (models/robot_geometry.yaml: a catch would need a window >= d1/2 + 2 x travel wide)."""
    robot = load_robot(robot_id)
    shape = robot_shape(robot)
    lim = robot.range_N / robot.k_N_per_m
    for axis, sign in DIRECTIONS:
        assert shape.free_travel_m(axis, sign) == pytest.approx(lim[axis], abs=1e-12)
    assert math.isinf(shape.free_travel_m(1, 1))


@pytest.mark.parametrize("robot_id", ROBOTS)
def test_mjcf_joint_limit_is_where_probe_meets_frame(robot_id):
    """In the compiled MJCF (MuJoCo's own geom distances, independent of the layout code):
    the spring joints' limits are +-range / K, and driving the probe 0.1% short of a limit
    leaves it 0.1% of the travel clear of the frame, 0.1% past it overlaps the frame, on
    +x, -x and -y; at the +y limit it is still clear (no rigid +y stop)."""
    import mujoco

    from ufsmm_sim.catalog import load_rig
    from ufsmm_sim.model import build_model, compile_model

    robot = load_robot(robot_id)
    m = compile_model(build_model(robot, load_rig()))
    d = mujoco.MjData(m)
    lim = robot.range_N / robot.k_N_per_m

    def gid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    probe = [gid(n) for n in ("probe_base", "probe_stem", "probe_bar", "probe_disc")]
    frame = [gid(n) for n in ("frame_rear", "frame_rail_l", "frame_rail_r")]
    joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("spring_x", "spring_y")]
    for axis, j in enumerate(joints):
        np.testing.assert_allclose(m.jnt_range[j], [-lim[axis] * 1e3, lim[axis] * 1e3])

    def clearance(axis: int, defl_m: float) -> float:
        d.qpos[:] = 0
        d.qpos[m.jnt_qposadr[joints[axis]]] = defl_m * 1e3
        mujoco.mj_kinematics(m, d)
        return min(mujoco.mj_geomDistance(m, d, a, b, 1.0, None) for a in probe for b in frame)

    eps = 1e-3
    for axis, sign in DIRECTIONS:
        short = clearance(axis, sign * lim[axis] * (1 - eps)) / 1e3
        past = clearance(axis, sign * lim[axis] * (1 + eps)) / 1e3
        assert short == pytest.approx(eps * lim[axis], rel=0.02), (axis, sign)
        assert past < 0, (axis, sign)
    assert clearance(1, lim[1]) / 1e3 > 5e-6


def test_random_travels_lay_out_with_matching_stops():
    """Layouts for 40 travels drawn uniformly from x 20-145 um, y 50-225 um (Table I spans
    50-149 and 116-224) and a random end effector: the measured free travel equals the
    requested one on +-x and -y, and the probe fiducial stays ahead of the Ni body at full
    -y travel (it can never slide under it)."""
    rng = np.random.default_rng(14)
    design = _design()
    for _ in range(40):
        tx, ty = rng.uniform(20e-6, 145e-6), rng.uniform(50e-6, 225e-6)
        eff = str(rng.choice(sorted(design.end_effectors)))
        base = dataclasses.replace(load_robot(3), end_effector=eff)
        robot = dataclasses.replace(
            base, k_N_per_m=np.array([1.0, 1.0]), range_N=np.array([tx, ty])
        )
        g, shape = robot.geometry, robot_shape(robot)
        assert g.travel == pytest.approx((tx, ty), abs=1e-15)
        for axis, sign in DIRECTIONS:
            assert shape.free_travel_m(axis, sign) == pytest.approx((tx, ty)[axis], abs=1e-12)
        ni_front = g.ni_centre[1] + g.ni_height / 2
        assert g.probe_fiducial[1] - g.fiducial_diameter / 2 - ty > ni_front


def test_catalog_footprints_lie_in_the_papers_range():
    """Every Table I robot's outline (frame, spring, probe at rest) spans W1 x H1 with
    W1 in 719-735 um and H1 in 1144-1283 um (Fig. 2, FACTS); the outline's bounding box is
    exactly the laid-out W1 x H1."""
    for rid in ROBOTS:
        robot = load_robot(rid)
        pts = np.concatenate(robot_shape(robot).solid_polygons_m())
        w, h = np.ptp(pts[:, 0]), np.ptp(pts[:, 1])
        assert 719e-6 <= w <= 735e-6 and 1144e-6 <= h <= 1283e-6, (rid, w, h)
        assert (w, h) == pytest.approx((robot.geometry.width, robot.geometry.height), abs=1e-12)
        assert np.mean(pts[:, 1].max() + pts[:, 1].min()) == pytest.approx(0.0, abs=1e-12)


def test_geometry_follows_a_copy_with_other_stiffness_or_effector():
    """dataclasses.replace re-derives the layout: a recalibrated stiffness moves the stop
    faces to the new range / K, another end effector gets its own end-effector boxes."""
    robot = load_robot(2)
    soft = robot.with_stiffness(0.5, 0.4)
    lim = soft.range_N / soft.k_N_per_m
    shape = robot_shape(soft)
    assert shape.free_travel_m(0, 1) == pytest.approx(lim[0], abs=1e-12)
    assert shape.free_travel_m(1, -1) == pytest.approx(lim[1], abs=1e-12)
    fork = robot_shape(dataclasses.replace(robot, end_effector="fork"))
    assert {b.name for b in fork.probe} >= {"probe_prong_l", "probe_prong_r"}


def test_layout_refuses_a_travel_no_frame_can_stop():
    """An x travel leaving a probe base narrower than the probe disc cannot be stopped by the
    base's ends: a ConfigError says so, instead of a frame that lets the probe through."""
    with pytest.raises(ConfigError, match="no x stop fits"):
        layout(_design(), (250e-6, 100e-6), "t_bar")
    with pytest.raises(ConfigError, match="finite and > 0"):
        layout(_design(), (math.nan, 100e-6), "t_bar")


@pytest.mark.parametrize("robot_id", [2, 3, 7])
def test_probe_fiducial_fully_visible_at_every_stop(robot_id, tmp_path):
    """Rendered (clean camera), the probe fiducial shows the same number of red pixels at
    the -y stop and at both x stops as at rest, within 3% (the first wave's fiducial slid
    under the Ni body at ~60% of the y range and lost its pixels)."""
    import cv2

    from ufsmm_sim.camera import CameraEffects
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.tracking.colours import FIDUCIAL_HSV

    sim = SimBackend(robot=robot_id)
    sim.camera.effects = CameraEffects.clean()
    lim = sim.robot.deflection_limit_m

    def red_pixels(defl) -> int:
        sim.set_deflection(defl)
        hsv = cv2.cvtColor(sim.grab_frame((480, 352, 320, 320)).rgb, cv2.COLOR_RGB2HSV)
        mask = np.zeros(hsv.shape[:2], np.uint8)
        for lo, hi in FIDUCIAL_HSV["red"]:
            mask |= cv2.inRange(hsv, np.array(lo), np.array(hi))
        return int(np.count_nonzero(mask))

    rest = red_pixels((0.0, 0.0))
    nominal = math.pi * (sim.robot.geometry.fiducial_diameter / 2 / 6.17e-6) ** 2
    assert rest == pytest.approx(nominal, rel=0.15)
    for defl in ((0.0, -lim[1]), (lim[0], -lim[1]), (-lim[0], 0.0)):
        assert red_pixels(defl) == pytest.approx(rest, rel=0.03), defl
    sim.close()


def test_render_refuses_a_deflection_beyond_the_hard_stop(tmp_path, capsys):
    """``ufsmm-sim render`` exits 2 for a deflection past range / K on either axis, naming
    the limits (robot 3: 67.8 and 212.8 um), and renders one just inside them."""
    from ufsmm_sim.cli import main

    out = tmp_path / "f.png"
    for bad in ("0,-213", "68,0", "-68,-10"):
        assert main(["render", "--robot", "3", f"--deflection={bad}", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "67.8" in err and "212.8" in err and "hard stops" in err
        assert not out.exists()
    assert main(["render", "--robot", "3", "--deflection=-67,-212", "--out", str(out)]) == 0
    assert out.exists()


def test_geometry_module_imports_no_mujoco():
    """ufsmm_sim.geometry is the single source for the rig side too: importing it (and
    laying out a robot) loads neither MuJoCo nor OpenCV."""
    code = (
        "import sys, ufsmm_sim.geometry as g, ufsmm_sim.catalog as c; "
        "g.robot_shape(c.load_robot(3)); print('mujoco' in sys.modules, 'cv2' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
