"""Continuing a two-push plan from where the first push really left the part (issue 13).

The mechanism behind the refused re-plans of the acceptance slice (seeds 300-306): a goal
against a block face reached by a second push at a slant (10 degrees off the face's normal;
``against_obstacle`` seed 300 had a face at 69 degrees, the push at 45). The planned second push already ends short of the goal,
where the part's corner first touches the face (:func:`_cut_end`, up to half the
tolerance). The first push leaves the part a few um off the point the second was planned
from; re-aimed from there at the goal, the corner meets the face further short, beyond the
slack, and the fresh plan is refused. The planned line itself is still clear.

Draws (seeded): the part's miss sideways of the planned line uniform in +-12 um (the largest
measured on the failing layouts was 8.4 um; the continuation accepts up to
``CONTINUE_MAX_MISS_M`` = 30 um), its stop along the line uniform in -25..-5 um (the first
push ends 15 um short of the intermediate point by design), its heading within +-1 degree of
the aligned one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim import convex as cv
from ufsmm_sim.catalog import load_robot
from ufsmm_sim.control.controller import heading_of
from ufsmm_sim.control.planner import Footprint, Planner
from ufsmm_sim.control.pushing import (
    CONTINUE_MAX_MISS_M,
    PART_TOUCH_M,
    PartShape,
    PushSettings,
    aligned_heading,
    continuation_segment,
    straight_candidates,
)
from ufsmm_sim.scene import PartSpec

VIEW = ((-3.9488e-3, 3.9488e-3), (-3.1590e-3, 3.1590e-3))
SIDE_M = 200e-6
TOL_M = 48e-6
N_DRAWS = 24


PUSH_ANGLE_RAD = math.radians(80.0)
"""The second push's direction from +x: 10 degrees off the face's normal."""
PAST_TOUCH_M = 24e-6
"""The goal lies this far past the part's first touch of the face along the push (a goal
drawn for the part square to the face): the planned push ends ~21 um short of it (slack
24 um, half the tolerance), as in ``against_obstacle`` seed 300 (21 um)."""


def _scene():
    """A 200 um square to a goal against the lower face (y = 0) of a 1.2 mm x 200 um block,
    pushed at :data:`PUSH_ANGLE_RAD` from an intermediate point 100 um before the goal (the
    square turned flush with the probe)."""
    fp = Footprint.of_robot(load_robot(3))
    shape = PartShape.of_spec(PartSpec("P", "square", (SIDE_M,), (0.0, 0.0, 0.0)))
    block = np.array([[-600e-6, 0.0], [600e-6, 0.0], [600e-6, 200e-6], [-600e-6, 200e-6]])
    u = np.array([math.cos(PUSH_ANGLE_RAD), math.sin(PUSH_ANGLE_RAD)])
    h = heading_of(u)
    th_q = aligned_heading(shape, 0.0, h)
    # the square at th_q touches y = 0 with its centre at y = -(its extent along +y)
    touch = np.array([0.0, -float(shape.at((0.0, 0.0, th_q))[:, 1].max())])
    goal = touch + u * PAST_TOUCH_M
    q = goal - u * 100e-6
    planner = Planner(fp, VIEW)
    planner.set_obstacles({"block": block, "P": shape.at((q[0], q[1], th_q))})
    planned, why = straight_candidates(
        planner,
        "P",
        shape,
        (q[0], q[1], th_q),
        goal,
        True,
        {"block": block},
        PushSettings(),
        1,
        0.5 * TOL_M,
    )
    assert planned, why
    return fp, shape, block, u, h, th_q, goal, q, planner, planned[0]


def test_planned_second_push_ends_where_the_part_first_touches():
    """The set-up, by hand: the planned push from q is the straight line to the goal, cut
    where the part's top vertex (rising at sin 80 deg per unit pushed) is 3 um (the touch
    allowance) into the face: 24 - 3 / sin 80 = 20.95 um short of the goal."""
    fp, shape, block, u, h, th_q, goal, q, pl, seg = _scene()
    expected = PAST_TOUCH_M - PART_TOUCH_M / math.sin(PUSH_ANGLE_RAD)
    assert float(np.hypot(*(goal - seg.end))) == pytest.approx(expected, abs=0.05e-6)
    assert heading_of(seg.direction) == pytest.approx(h, abs=1e-9)


def test_a_few_um_miss_refuses_the_fresh_plan_but_continues_the_planned_line():
    """For every draw the continuation keeps the planned line (same heading, same end), stands
    the robot exactly where the plan did (its drag centre on the planned robot line) and
    lets the part's sweep overlap the block by at most 3 um + the miss (measured here with
    the separating-axis test). The fresh straight plan from the same pose, re-aimed at the
    goal, is refused for every draw with the part 8 um or more to the side where the re-aim
    turns its leading vertex into the face (the mechanism of the slice's refusals: 8.0 and
    8.4 um measured); the count is printed."""
    fp, shape, block, u, h, th_q, goal, q, pl, planned = _scene()
    n = np.array([u[1], -u[0]])
    settings = PushSettings()
    others = {"block": block}
    rng = np.random.default_rng(1313)
    refused = deep = 0
    for _ in range(N_DRAWS):
        miss = rng.uniform(-12e-6, 12e-6)
        along = rng.uniform(-25e-6, -5e-6)
        th = th_q + math.radians(rng.uniform(-1.0, 1.0))
        p = q + u * along + n * miss
        pose = (p[0], p[1], th)
        pl.set_obstacles({"block": block, "P": shape.at(pose)})
        fresh, why_fresh = straight_candidates(
            pl, "P", shape, pose, goal, True, others, settings, 1, 0.5 * TOL_M
        )
        refused += not fresh
        if miss <= -8e-6:
            deep += 1
            assert not fresh and "run into block" in why_fresh, f"miss {miss * 1e6:.1f} um"
        seg, why = continuation_segment(pl, planned, shape, pose, others, settings)
        assert seg is not None, f"miss {miss * 1e6:.1f} um, along {along * 1e6:.1f} um: {why}"
        assert np.allclose(seg.end, planned.end, atol=1e-12)
        assert heading_of(seg.direction) == pytest.approx(h, abs=1e-9)
        # the part's start projected on the line
        assert np.allclose(seg.start, q + u * along, atol=1e-12)
        # the robot where the plan put it: on the planned robot line
        c = seg.centre_at(seg.start, fp.front_m)
        c_planned = planned.centre_at(planned.start, fp.front_m)
        assert abs(float((c - c_planned) @ n)) < 1e-12
        # the part's own sweep: from its detected outline to the planned end
        end_outline = shape.at((*planned.end, aligned_heading(shape, th, h)))
        swept = cv.hull(np.concatenate([shape.at(pose), end_outline]))
        assert cv.separation(swept, block) >= -(PART_TOUCH_M + abs(miss)) - 1e-9
    print(f"fresh plan refused in {refused}/{N_DRAWS} draws ({deep} with miss <= -8 um)")
    assert deep >= 3  # the draw covers the refused side


def test_a_miss_beyond_the_limit_is_left_to_a_fresh_plan():
    """A part 5-25 um beyond CONTINUE_MAX_MISS_M (30 um) off the planned line is not
    continued: the reason names the miss."""
    fp, shape, block, u, h, th_q, goal, q, pl, planned = _scene()
    n = np.array([u[1], -u[0]])
    rng = np.random.default_rng(7)
    for _ in range(6):
        miss = rng.choice([-1.0, 1.0]) * rng.uniform(5e-6, 25e-6) + 0.0
        miss = math.copysign(CONTINUE_MAX_MISS_M + abs(miss), miss)
        p = q + n * miss - u * 15e-6
        pose = (p[0], p[1], th_q)
        pl.set_obstacles({"block": block, "P": shape.at(pose)})
        seg, why = continuation_segment(pl, planned, shape, pose, {"block": block}, PushSettings())
        assert seg is None and "off the planned line" in why


def test_a_square_push_into_a_face_is_continued_after_a_larger_miss():
    """The second push square to the block's face (generated against_obstacle 801: the first
    push ended 24 um off the second line, all fresh plans were refused, and the task failed
    107 um from its goal). Misses of 15-25 um either side, with the part 0-20 um along the
    line, are continued on the planned line to the planned end: kept at its miss the part
    would end beside the goal along the face, no deeper into it. (A neighbour near enough
    to the goal for that sideways end to touch it lies inside the robot's own sweep, which
    the robot's check refuses first: the frame is 730 um wide.)"""
    fp = Footprint.of_robot(load_robot(3))
    shape = PartShape.of_spec(PartSpec("P", "square", (SIDE_M,), (0.0, 0.0, 0.0)))
    block = np.array([[-600e-6, 0.0], [600e-6, 0.0], [600e-6, 200e-6], [-600e-6, 200e-6]])
    u = np.array([0.0, 1.0])  # square to the face y = 0
    goal = np.array([0.0, -SIDE_M / 2])
    q = goal - u * 200e-6
    pl = Planner(fp, VIEW)
    settings = PushSettings()
    others = {"block": block}
    pl.set_obstacles({**others, "P": shape.at((*q, 0.0))})
    planned, why = straight_candidates(
        pl, "P", shape, (q[0], q[1], 0.0), goal, True, others, settings, 1, 0.5 * TOL_M
    )
    assert planned, why
    n = planned[0].normal
    rng = np.random.default_rng(24)
    for _ in range(12):
        miss = rng.choice([-1.0, 1.0]) * rng.uniform(15e-6, 25e-6)
        pose = (*(q + n * miss + u * rng.uniform(0.0, 20e-6)), 0.0)
        pl.set_obstacles({**others, "P": shape.at(pose)})
        seg, why = continuation_segment(pl, planned[0], shape, pose, others, settings)
        assert seg is not None, (miss, why)
        assert np.allclose(seg.end, planned[0].end, atol=1e-12)
        assert heading_of(seg.direction) == pytest.approx(planned[0].heading, abs=1e-9)
