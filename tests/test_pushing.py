"""Planar pushing physics (issue 13 item 1): long pushes at any speed and direction keep the
part flat on the floor, outside the robot, and the floor friction isotropic.

The robot is driven by a constant force along its +y axis at the footprint centroid, sized
for the target speed from the film drag law (F = (c_robot + c_part) v + mu W'), and held on
its heading by a torque of the field's aligning stiffness (~2e-8 N m/rad at 20 mT for the
Fig. 2 Ni body) instead of the coils, so the test isolates the contact model. The part is
the paper's SU-8 square (150 x 150 x 70 um, Fig. 8a), 5 um ahead of the T-bar, centred on
it or off centre along the bar.

Push directions are drawn uniformly from [0, 2 pi) and their part offsets along the bar
uniformly from +-100 um (seeded), besides the centred axial (0 deg) and diagonal (45 deg)
pushes the isotropy check compares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from ufsmm_sim.geometry import robot_shape, to_robot
from ufsmm_sim.scene import PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend

G = 9.81
ALIGN_STIFFNESS_N_M_RAD = 2e-8
"""Heading hold standing in for the field: mu0 V H^2 (1/N_y - 1/N_x) for the 300 x 555 x
100 um Ni body (Aharoni's N_x = 0.233, N_y = 0.122) at 20 mT is 2.1e-8 N m/rad."""
PART_SIDE_M = 150e-6
SAMPLE_S = 0.01
SPEEDS_MM_S = (0.1, 0.3, 1.0, 3.0, 10.0)


@dataclass
class PushResult:
    speed_target: float  # m/s
    direction_rad: float  # world angle of the push
    offset_m: float  # part centre off the bar's centre
    speed: float  # measured mean robot speed along the push over its last 80%, m/s
    force_N: float  # the constant force applied
    part_advance_m: float  # part displacement along the push
    part_height_max_m: float  # |height of the part's base above the floor|, max over the push
    part_tilt_max_rad: float
    robot_height_range_m: tuple[float, float]
    deepest_contact_m: float  # deepest penetration of any contact with the part (MuJoCo), >= 0
    inside_outline: int  # samples where the part, shrunk by 2 um, overlaps the robot's outline


def apparent_weight_N(sim: SimBackend) -> float:
    m = sim.model
    w = 0.0
    for name in ("robot", "probe"):
        b = sim._mj.mj_name2id(m, sim._mj.mjtObj.mjOBJ_BODY, name)
        w += m.body_mass[b] * 1e-6 * (1 - m.body_gravcomp[b]) * G
    return w


def push(
    robot_id: int,
    speed_m_s: float,
    direction_rad: float,
    length_m: float = 5e-3,
    offset_m: float = 0.0,
) -> PushResult:
    """Push the SU-8 square ``length_m`` along world direction ``direction_rad`` at about
    ``speed_m_s``, the part ``offset_m`` off the bar's centre (towards robot -x); sample the
    part and the robot every 10 ms."""
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    u = np.array([math.cos(direction_rad), math.sin(direction_rad)])
    theta = direction_rad - math.pi / 2  # robot +y along u
    probe_sim = SimBackend(robot=robot_id)
    front = probe_sim.robot.geometry.probe_front_y
    start = -u * length_m / 2
    across = np.array([-u[1], u[0]])  # robot -x
    part_xy = start + u * (front + PART_SIDE_M / 2 + 5e-6) + across * offset_m
    scene = SceneSpec(parts=(PartSpec("p", "square", (PART_SIDE_M,), (*part_xy, theta)),))
    sim = SimBackend(robot=robot_id, scene=scene)
    sim.reset(pose=(*start, theta))
    shape = robot_shape(sim.robot)
    c = sim.info.robot_drag_N_s_m + sim.info.part_drag_N_s_m["p"]
    force = c * speed_m_s + sim.rig.substrate.friction * apparent_weight_N(sim)
    m, d = sim.model, sim.data
    part_body = sim._mj.mj_name2id(m, sim._mj.mjtObj.mjOBJ_BODY, "part_p")
    n = int(math.ceil(length_m / speed_m_s / SAMPLE_S))
    h = np.zeros(n)
    tilt = np.zeros(n)
    rz = np.zeros(n)
    xs = np.zeros(n)
    deepest = 0.0
    inside = 0
    half = PART_SIDE_M / 2
    square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    for i in range(n):
        x, y, th = sim.robot_pose()
        err = math.remainder(th - theta, 2 * math.pi)
        sim.apply_robot_force(
            force * u, at_centroid=True, torque_z_Nm=-ALIGN_STIFFNESS_N_M_RAD * err
        )
        sim.step(SAMPLE_S)
        st = sim.state()
        h[i], tilt[i], rz[i] = sim.part_height("p"), sim.part_tilt("p"), sim.robot_height()
        xs[i] = float(st.robot_pose[:2] @ u)
        for k in range(d.ncon):
            con = d.contact[k]
            if part_body in (m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]):
                deepest = max(deepest, -con.dist / 1e3)
        # independent overlap check: the part's outline vs the robot's solid outline
        px, py, pth = sim.part_pose("p")
        cp, sp = math.cos(pth), math.sin(pth)
        corners = square @ np.array([[cp, sp], [-sp, cp]]) + [px, py]
        part_local = Polygon(to_robot(st.robot_pose, corners)).buffer(-2e-6)
        outline = unary_union([Polygon(q) for q in shape.solid_polygons_m(st.deflection_m)])
        inside += int(part_local.intersects(outline))
    k0 = n // 5
    speed = float(np.polyfit(np.arange(k0, n) * SAMPLE_S, xs[k0:], 1)[0])
    advance = float((sim.part_pose("p")[:2] - part_xy) @ u)
    sim.close()
    probe_sim.close()
    return PushResult(
        speed_target=speed_m_s,
        direction_rad=direction_rad,
        offset_m=offset_m,
        speed=speed,
        force_N=force,
        part_advance_m=advance,
        part_height_max_m=float(np.abs(h).max()),
        part_tilt_max_rad=float(tilt.max()),
        robot_height_range_m=(float(rz.min()), float(rz.max())),
        deepest_contact_m=deepest,
        inside_outline=inside,
    )


def directions(seed: int, k: int = 2) -> list[tuple[float, float]]:
    """(direction, part offset) pairs: 0 and 45 deg centred (the isotropy pair), then ``k``
    directions uniform in [0, 2 pi) with offsets uniform in +-100 um."""
    rng = np.random.default_rng(seed)
    drawn = zip(rng.uniform(0, 2 * math.pi, k), rng.uniform(-100e-6, 100e-6, k), strict=True)
    return [(0.0, 0.0), (math.pi / 4, 0.0), *((float(a), float(o)) for a, o in drawn)]


def check(r: PushResult, length_m: float) -> None:
    """The claims of issue 13 item 1 on one push."""
    assert r.part_height_max_m <= 2e-6, r  # on the floor
    assert r.part_tilt_max_rad < math.radians(1), r  # flat
    assert -2e-6 <= r.robot_height_range_m[0] and r.robot_height_range_m[1] <= 2e-6, r
    assert r.inside_outline == 0, r  # never inside the robot
    assert r.deepest_contact_m < 2e-6, r
    # the probe neither passed the part nor lost it: it went the whole way in front
    assert r.part_advance_m > 0.95 * length_m, r


@pytest.mark.parametrize("speed_mm_s", [0.3, 3.0])
def test_robot_floor_friction_is_coulomb_and_isotropic(speed_mm_s):
    """The robot alone, pushed through its footprint centroid with the force the drag law
    needs for the speed plus mu W' (its apparent weight in water, from the compiled masses
    and buoyancy), heading held: the friction it feels, F - c v from the measured speed, is
    mu W' within 5% along 0 deg, 45 deg and two random directions (elliptic cones; at
    0.3 mm/s friction is ~46% of the force, at 3 mm/s ~8%)."""
    v = speed_mm_s * 1e-3
    sim = SimBackend(robot=3)
    mu_w = sim.rig.substrate.friction * apparent_weight_N(sim)
    c = sim.info.robot_drag_N_s_m
    seconds = min(0.5, 1e-3 / v)
    for a, _ in directions(seed=3):
        u = np.array([math.cos(a), math.sin(a)])
        sim.reset(pose=(0.0, 0.0, a - math.pi / 2))
        xs = []
        for _ in range(int(round(seconds / SAMPLE_S))):
            err = math.remainder(sim.robot_pose()[2] - (a - math.pi / 2), 2 * math.pi)
            sim.apply_robot_force(
                (c * v + mu_w) * u, at_centroid=True, torque_z_Nm=-ALIGN_STIFFNESS_N_M_RAD * err
            )
            sim.step(SAMPLE_S)
            xs.append(float(sim.drag_centre_position() @ u))
        k0 = len(xs) // 5
        vm = float(np.polyfit(np.arange(k0, len(xs)) * SAMPLE_S, xs[k0:], 1)[0])
        assert (c * v + mu_w - c * vm) == pytest.approx(mu_w, rel=0.05), (a, vm)


def test_push_at_1mm_s_axial_and_diagonal():
    """Fast lane: 2 mm at 1 mm/s along 0 and 45 deg: part flat, outside the robot, pushed
    the whole way, and the same force gives the same speed on both within 5% (isotropic
    floor friction: elliptic cones; friction is ~20% of this robot's force at 1 mm/s)."""
    rs = [push(3, 1e-3, a, 2e-3) for a in (0.0, math.pi / 4)]
    for r in rs:
        check(r, 2e-3)
    assert rs[1].speed == pytest.approx(rs[0].speed, rel=0.05)
    assert rs[0].speed == pytest.approx(1e-3, rel=0.15)


@pytest.mark.slow
@pytest.mark.parametrize("speed_mm_s", SPEEDS_MM_S)
def test_five_mm_pushes_any_speed_any_direction(speed_mm_s):
    """5 mm pushes at 0.1-10 mm/s along 0 deg, 45 deg (part centred) and two random
    directions (part off centre by up to 100 um) with robot 3, the square assembly's: the
    part's base stays within 2 um of the floor and its tilt
    below 1 deg, the robot's base within 2 um, no contact with the part sinks 2 um, the part
    shrunk by 2 um never overlaps the robot's outline (frame, spring envelope, probe at its
    deflection), the part advances the whole push (the probe neither passes under nor over
    it), and every direction's speed under the same force is within 5% of the axial one."""
    v = speed_mm_s * 1e-3
    rs = [push(3, v, a, offset_m=o) for a, o in directions(seed=int(speed_mm_s * 10))]
    for r in rs:
        check(r, 5e-3)
    for r in rs[1:]:
        assert r.speed == pytest.approx(rs[0].speed, rel=0.05), (r.direction_rad, r.speed)
    assert rs[0].speed == pytest.approx(v, rel=0.15)


@pytest.mark.parametrize("robot_id", [3, 6])
def test_parts_cannot_enter_the_spring_window(robot_id):
    """Parts met by the frame, the spring and the stem instead of the T-bar's face: three
    SU-8 squares just ahead of the rails' ends beside the T-bar (|x| = 230-250 um, where the
    first wave's spring had no collision shape and parts slipped into the window), and, where
    the T-bar's travel room is taller than a part (robot 3, not 6), one under the T-bar's
    wing beside the stem, with the robot driven 1 mm forward at 1 mm/s. None
    shrunk by 2 um ever overlaps the robot's outline (frame, spring envelope, probe at its
    deflection) and no part's centre enters the window between the rails."""
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    probe = SimBackend(robot=robot_id)
    g = probe.robot.geometry
    probe.close()
    front = g.rails_y[1] + PART_SIDE_M / 2 + 5e-6
    spots = [(230e-6, front), (-230e-6, front + 200e-6), (250e-6, front + 400e-6)]
    pocket = g.probe_front_y - g.probe_depth - g.spring_region_y[1]  # the T-bar's travel room
    if pocket > PART_SIDE_M + 10e-6:  # a part fits under the T-bar's wing, beside the stem
        spots.append((100e-6, g.spring_region_y[1] + PART_SIDE_M / 2 + 5e-6))
    scene = SceneSpec(
        parts=tuple(
            PartSpec(f"p{i}", "square", (PART_SIDE_M,), (x, y, 0.0))
            for i, (x, y) in enumerate(spots)
        )
    )
    sim = SimBackend(robot=robot_id, scene=scene)
    sim.reset(pose=(0.0, 0.0, 0.0))
    shape = robot_shape(sim.robot)
    c = sim.info.robot_drag_N_s_m + sum(sim.info.part_drag_N_s_m.values())
    force = c * 1e-3 + sim.rig.substrate.friction * apparent_weight_N(sim)
    half = PART_SIDE_M / 2
    square = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    xi = g.window_half_width
    for _ in range(100):
        err = math.remainder(sim.robot_pose()[2], 2 * math.pi)
        sim.apply_robot_force(
            (0.0, force), at_centroid=True, torque_z_Nm=-ALIGN_STIFFNESS_N_M_RAD * err
        )
        sim.step(SAMPLE_S)
        st = sim.state()
        outline = unary_union([Polygon(q) for q in shape.solid_polygons_m(st.deflection_m)])
        for p in st.parts:
            cp, sp = math.cos(p.pose[2]), math.sin(p.pose[2])
            local = to_robot(st.robot_pose, square @ np.array([[cp, sp], [-sp, cp]]) + p.pose[:2])
            assert not Polygon(local).buffer(-2e-6).intersects(outline), (p.name, st.t_s)
            cx, cy = to_robot(st.robot_pose, p.pose[:2])
            assert not (abs(cx) < xi and g.rear_plate_y[1] < cy < g.rails_y[1]), (p.name, cx, cy)
    moved = [
        np.hypot(*(p.pose[:2] - np.array(s))) for p, s in zip(sim.state().parts, spots, strict=True)
    ]
    assert max(moved) > 0.5e-3  # the robot did drive into them
    sim.close()
