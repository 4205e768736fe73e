"""Which face of a part a flat probe may push (issue 13: parts that left their push line).

Quasi-static pushing with a flat pusher (Mason's rule for a line contact): the part stays
flush and travels with the pusher while the line of pushing through its centre of friction
(the area centroid, uniform pressure on the floor) meets the contact segment; otherwise it
turns about the segment's end until another edge of its convex hull lies flush. A
rectangle's sides all hold its centre; an L-part's hull has one edge that does not (the end
of the shorter-reaching leg) and one that spans the notch (contact at its two corners, which
does hold it). The planner (``ufsmm_sim.control.pushing``) turns the part flush on the hull
edge the probe meets (:func:`aligned_heading`) and refuses a face that does not hold the
centre by a margin (:func:`face_blocker`); these tests state both against the twin's contact
physics and against geometry computed here independently (shapely).

L-parts are drawn from the generator's range (arms 180-300 um, width 70 um to half the
shorter arm, ``ufsmm_sim.layouts``), seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.test_pushing import ALIGN_STIFFNESS_N_M_RAD, SAMPLE_S, apparent_weight_N
from ufsmm_sim import convex as cv
from ufsmm_sim.control.controller import heading_of
from ufsmm_sim.control.planner import Footprint
from ufsmm_sim.control.pushing import PartShape, aligned_heading, face_blocker
from ufsmm_sim.scene import PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend

STABLE_FRACTION = 0.25  # the planner's default PushSettings.stable_fraction


def l_part(rng) -> np.ndarray:
    """An L-part's outline (6, 2), m, centred on its area centroid (generator's range)."""
    a, b = rng.uniform(180, 300, 2)
    t = rng.uniform(70, max(70.0, min(a, b) / 2))
    v = np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], dtype=float) * 1e-6
    return v - cv.centroid(v)


def shape_of(v: np.ndarray) -> PartShape:
    return PartShape.of_spec(
        PartSpec("p", "polygon", (), (0.0, 0.0, 0.0), vertices_m=tuple(map(tuple, v)))
    )


def push_on_edge(v: np.ndarray, edge: int, robot: int = 3, length_m: float = 1e-3):
    """Push the L-part ``v`` 1 mm at 1 mm/s along world +y with the hull edge ``edge`` flush
    on the T-bar, centred on the probe's line, the robot's heading held (as in
    tests/test_pushing.py: a constant force at the footprint centroid sized from the drag law,
    an aligning torque instead of the coils). Returns (shape, flush heading, part's sideways
    drift from the probe's line in m, part's turn in rad)."""
    shape = shape_of(v)
    phi = -math.pi / 2 - float(shape.normal_angles[edge])  # that edge's normal along -y
    probe = SimBackend(robot=robot)
    front = probe.robot.geometry.probe_front_y
    probe_half = Footprint.of_robot(probe.robot).probe_half_width_m
    probe.close()
    y0 = front + shape.support(phi, (0.0, -1.0)) + 5e-6
    part = PartSpec("p", "polygon", (), (0.0, y0, phi), vertices_m=tuple(map(tuple, v)))
    sim = SimBackend(robot=robot, scene=SceneSpec(parts=(part,)))
    sim.reset(pose=(0.0, 0.0, 0.0))
    speed = 1e-3
    c = sim.info.robot_drag_N_s_m + sim.info.part_drag_N_s_m["p"]
    force = c * speed + sim.rig.substrate.friction * apparent_weight_N(sim)
    for _ in range(int(round(length_m / speed / SAMPLE_S))):
        err = math.remainder(sim.robot_pose()[2], 2 * math.pi)
        sim.apply_robot_force(
            (0.0, force), at_centroid=True, torque_z_Nm=-ALIGN_STIFFNESS_N_M_RAD * err
        )
        sim.step(SAMPLE_S)
    x, _, th = sim.part_pose("p")
    drift = x - sim.robot_pose()[0]
    sim.close()
    return shape, phi, probe_half, drift, math.remainder(th - phi, 2 * math.pi)


def test_l_part_faces_the_planner_accepts_hold_and_the_others_turn():
    """Every hull edge of six random L-parts pushed flush and centred, robot 3: an edge
    :func:`face_blocker` accepts keeps the part on the line (sideways drift < 10 um, turn
    < 2 deg over 1 mm); an edge whose contact segment does not reach the centre's line at
    all turns it (> 10 deg or > 20 um; measured 36-90 deg, 30-150 um). Edges that hold the
    centre by less than the planner's margin are refused but not asserted either way (a
    straight, unsteered push on them held in the twin; the margin is for the steering)."""
    rng = np.random.default_rng(13)
    accepted = turned = 0
    for _ in range(6):
        v = l_part(rng)
        for e in range(len(shape_of(v).outline)):
            shape, phi, probe_half, drift, turn = push_on_edge(v, e)
            a, b = shape.rear_face(phi, (0.0, 1.0))
            why = face_blocker(shape, phi, (0.0, 1.0), 0.0, probe_half, STABLE_FRACTION)
            if why is None:
                accepted += 1
                assert abs(drift) < 10e-6 and abs(turn) < math.radians(2), (e, a, b, drift, turn)
            elif a > 0 or b < 0:
                turned += 1
                assert abs(turn) > math.radians(10) or abs(drift) > 20e-6, (e, a, b, drift, turn)
    assert accepted >= 18 and turned >= 3, (accepted, turned)


def test_rear_face_is_the_contact_segment_of_the_hull():
    """The face the probe meets, computed independently: the part of the L's hull (shapely)
    within 1 nm of its rearmost extent along the push, projected on the push's right
    normal, for random L-parts, headings and push directions (the part turned flush by
    :func:`aligned_heading`)."""
    from shapely.affinity import rotate
    from shapely.geometry import Polygon, box

    rng = np.random.default_rng(7)
    for _ in range(200):
        v = l_part(rng)
        shape = shape_of(v)
        h = float(rng.uniform(-math.pi, math.pi))
        th = aligned_heading(shape, float(rng.uniform(-math.pi, math.pi)), h)
        u = np.array([-math.sin(h), math.cos(h)])
        # the hull in the push's frame: x along the right normal n, y along u
        hull = rotate(Polygon(v).convex_hull, th, origin=(0, 0), use_radians=True)
        frame = rotate(hull, -(heading_of(u)), origin=(0, 0), use_radians=True)
        y0 = frame.bounds[1]
        strip = frame.intersection(box(-1, y0 - 1, 1, y0 + 1e-9))
        x0, _, x1, _ = strip.bounds
        a, b = shape.rear_face(th, u)
        # n = (u_y, -u_x) is the frame's +x after the rotation by -heading: the same axis
        assert (a, b) == pytest.approx((x0, x1), abs=0.01e-6), (h, th)


def test_aligned_heading_lays_a_hull_edge_flush():
    """For random rectangles and L-parts at random headings and pushes, the flush heading
    puts one hull edge's outward normal exactly against the push (to 1e-9 rad), turning the
    part by at most half the largest angle between neighbouring edge normals; for a
    rectangle it is the push heading plus the multiple of 90 deg nearest the part's heading
    (the rule the planner used before)."""
    rng = np.random.default_rng(3)
    for k in range(400):
        if k % 2:
            v = l_part(rng)
        else:
            w, hh = rng.uniform(75e-6, 150e-6, 2)
            v = np.array([[-w, -hh], [w, -hh], [w, hh], [-w, hh]])
        shape = shape_of(v)
        th0, h = rng.uniform(-2 * math.pi, 2 * math.pi, 2)
        th = aligned_heading(shape, float(th0), float(h))
        back = h - math.pi / 2
        gaps = [abs(math.remainder(back - a - th, 2 * math.pi)) for a in shape.normal_angles]
        assert min(gaps) < 1e-9
        ang = np.sort(np.mod(shape.normal_angles, 2 * math.pi))
        widest = float(np.max(np.diff(np.append(ang, ang[0] + 2 * math.pi))))
        assert abs(th - th0) <= widest / 2 + 1e-9
        if k % 2 == 0:
            q = math.pi / 2
            assert th == pytest.approx(h + q * round((th0 - h) / q), abs=1e-12)
