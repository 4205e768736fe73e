"""The planner's geometry, checked against numbers worked out by hand.

The robot's outline (Fig. 2 reading, ``models/robot_geometry.yaml``): a 730 um wide frame from
y = -600 to 330 um (rear plate, rails and the spring window between them), a 45 um probe stem
and a 300 x 50 um T-bar whose front is at y = 600 um, all relative to the robot's origin;
the planner works about the drag centre (the footprint centroid) instead. Corridors are
checked with an independent test: robot outlines sampled every 20 um along each leg and
every degree of each turn, against the obstacles with the separating-axis test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim import convex as cv
from ufsmm_sim.catalog import load_robot
from ufsmm_sim.control.controller import heading_of, push_axis
from ufsmm_sim.control.planner import Footprint, NoRoute, Planner, PlannerSettings
from ufsmm_sim.control.pushing import NoPush, PartShape, PushSettings, plan_push
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.scene import PartSpec

VIEW = ((-3.9488e-3, 3.9488e-3), (-3.1590e-3, 3.1590e-3))  # 1280 x 1024 px of 6.17 um
UM = 1e-6


def box(cx, cy, w, h, th=0.0) -> np.ndarray:
    return cv.transform(
        np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]),
        (cx, cy, th),
    )


@pytest.fixture(scope="module")
def fp() -> Footprint:
    return Footprint.of_robot(load_robot(3))


def test_convex_primitives_by_hand():
    sq = box(0, 0, 1, 1)
    assert cv.separation(sq, sq + [1.5, 0]) == pytest.approx(0.5)
    assert cv.separation(sq, sq + [0.5, 0]) == pytest.approx(-0.5)
    assert not cv.overlap(sq, sq + [1.0, 0])  # touching is not overlapping
    assert cv.overlap(sq, sq + [1.2, 0], margin=0.3)
    assert cv.area(cv.minkowski_sum(sq, sq)) == pytest.approx(4.0)
    assert cv.area(cv.grow(sq, 0.1)) == pytest.approx(1.2**2)
    assert cv.point_distance(sq, (2.0, 0.0)) == pytest.approx(1.5)
    # an L of 3 x 1 plus 1 x 2: area 5, centroid (1.1, 1.1), two convex pieces
    ell = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    pieces = cv.convex_pieces(ell)
    assert len(pieces) == 2 and all(cv.is_convex(p) for p in pieces)
    assert sum(cv.area(p) for p in pieces) == pytest.approx(5.0)
    assert np.allclose(cv.centroid(ell), [1.1, 1.1])


@pytest.mark.parametrize("robot_id", [2, 3, 6])
def test_footprint_is_the_robots_outline(robot_id):
    """The body piece spans the frame's full width (730 um) from the rear plate's back to the
    rails' front (the spring window inside it), the T-bar is 300 x 50 um at the probe front,
    all read from the robot's layout (per robot since issue 13's physics: robot 3's frame is
    y = -625.3..407.5 um, its probe front 625.3 um)."""
    robot = load_robot(robot_id)
    g = robot.geometry
    fp = Footprint.of_robot(robot)
    dc = np.array(robot_shape(robot).drag_centre_m)
    assert fp.names[0] == "body"
    body = fp.pieces[0] + dc  # back in the robot frame
    assert np.allclose(body.min(0), [-g.width / 2, g.rear_plate_y[0]])
    assert np.allclose(body.max(0), [g.width / 2, g.rails_y[1]])
    assert g.width == pytest.approx(730e-6)
    bar = fp.pieces[fp.names.index("probe_bar")] + dc
    assert np.allclose(bar.min(0), [-150 * UM, g.probe_front_y - 50 * UM])
    assert np.allclose(bar.max(0), [150 * UM, g.probe_front_y])
    assert fp.front_m == pytest.approx(g.probe_front_y - dc[1])
    assert fp.probe_half_width_m == pytest.approx(150 * UM)
    # the farthest outline point from the drag centre: a T-bar corner or a rear corner
    far = max(
        math.hypot(150 * UM, g.probe_front_y - dc[1]),
        math.hypot(365 * UM, g.rear_plate_y[0] - dc[1]),
    )
    assert fp.radius_m == pytest.approx(far)
    if robot_id == 3:
        assert g.rear_plate_y[0] == pytest.approx(-625.3e-6, abs=0.1e-6)
        assert g.rails_y[1] == pytest.approx(407.5e-6, abs=0.1e-6)


def test_pose_blocker_at_the_probe_front(fp):
    """An obstacle 30 um ahead of the probe front is within the 40 um margin; 50 um ahead
    it is clear; with the robot's origin at 0 the front is at the layout's probe_front_y."""
    g = load_robot(3).geometry
    front, rear = g.probe_front_y, -g.rear_plate_y[0]
    pl = Planner(fp, VIEW)
    c = fp.centre_of((0.0, 0.0, 0.0))
    for gap, blocked in ((30e-6, True), (50e-6, False)):
        pl.set_obstacles({"post": box(0, front + gap + 50e-6, 100e-6, 100e-6)})
        assert (pl.pose_blocker(c, 0.0) == "post") is blocked
    # the view edge: the robot's rear kept 100 um inside the view
    y_edge = VIEW[1][0] + rear + 100e-6
    assert pl.pose_blocker(fp.centre_of((0.0, y_edge + 1e-6, 0.0)), 0.0) is None
    assert pl.pose_blocker(fp.centre_of((0.0, y_edge - 5e-6, 0.0)), 0.0) is not None


def test_turn_sweeps_the_disc_of_the_far_corner(fp):
    """Turning on the spot sweeps the disc of radius R (the T-bar corner's distance from the
    drag centre): an obstacle at R + 60 um is clear of any turn (margin 40 um + the sampling
    allowance of R x 1.5 deg = 22 um = 62: so use R + 70), one at R - 50 um in the swept
    direction blocks a quarter turn but not the robot at rest."""
    pl = Planner(fp, VIEW)
    R = fp.radius_m
    c = np.zeros(2)
    # at heading 0 the bar points +y; a quarter turn left (to +90 deg) sweeps through -x
    for r, blocks in ((R + 70e-6, False), (R - 50e-6, True)):
        a = math.radians(135)
        pl.set_obstacles({"pin": box(r * math.cos(a), r * math.sin(a), 10e-6, 10e-6)})
        assert pl.pose_blocker(c, 0.0) is None
        assert (pl.turn_blocker(c, 0.0, math.pi / 2) == "pin") is blocks


def _independent_clear(fp, obstacles, route, start, margin) -> bool:
    """Robot outlines every 20 um along each leg and every degree of each turn keep
    ``margin`` from every obstacle (separating axes)."""
    th_prev = start[2]
    poses = []
    for leg in route.legs:
        d = np.degrees(math.remainder(leg.heading - th_prev, 2 * math.pi))
        for k in range(int(abs(d)) + 1):
            poses.append((leg.start, th_prev + math.radians(math.copysign(k, d))))
        n = max(1, int(leg.length_m / 20e-6))
        for k in range(n + 1):
            poses.append((leg.start + (leg.end - leg.start) * k / n, leg.heading))
        th_prev = leg.heading
    for c, th in poses:
        for p in fp.at(c, th):
            for o in obstacles.values():
                if cv.separation(p, o) < margin - 1e-9:
                    return False
    return True


@pytest.mark.parametrize("extra_um, fits", [(90.0, True), (-20.0, False)])
def test_corridor_used_when_the_robot_fits_refused_when_not(fp, extra_um, fits):
    """Two blocks spanning the view leave a corridor along y. 730 um robot + 2 x 40 um
    margin + 90 um: one straight leg through it, clear by the independent check. 730 um +
    80 um - 20 um: narrower than the robot with its margin: refused at planning time,
    naming a block (there is no way around)."""
    gap = 730e-6 + 2 * 40e-6 + extra_um * 1e-6
    w = 4e-3
    obstacles = {
        "left": box(-gap / 2 - w / 2, 0, w, 0.6e-3),
        "right": box(gap / 2 + w / 2, 0, w, 0.6e-3),
    }
    pl = Planner(fp, VIEW)
    pl.set_obstacles(obstacles)
    start, goal = (0.0, -2.0e-3, 0.0), (0.0, 2.0e-3, 0.0)
    if fits:
        r = pl.route(start, goal)
        assert len(r.legs) == 1 and not r.searched
        assert abs(r.legs[0].heading) < 1e-9 and not r.legs[0].reverse
        assert _independent_clear(fp, obstacles, r, start, 40e-6)
    else:
        with pytest.raises(NoRoute) as exc:
            pl.route(start, goal)
        assert "no clear route" in str(exc.value) and "left" in str(exc.value)


def test_lattice_finds_the_corridor_from_across_the_room(fp):
    """Start facing -x far left of a 950 um corridor, goal beyond it facing -y: the direct
    and entry-point candidates fail; the lattice search goes through the corridor (the leg
    through it within 3 degrees of the corridor's axis), and every leg and turn passes the
    independent check."""
    gap = 950e-6
    w = 4e-3
    obstacles = {
        "left": box(-gap / 2 - w / 2, 0, w, 0.6e-3),
        "right": box(gap / 2 + w / 2, 0, w, 0.6e-3),
    }
    pl = Planner(fp, VIEW)
    pl.set_obstacles(obstacles)
    start, goal = (-2.5e-3, -2.0e-3, math.pi / 2), (2.5e-3, 2.0e-3, -math.pi / 2)
    r = pl.route(start, goal)
    assert r.searched
    through = [leg for leg in r.legs if (leg.start[1] < -0.3e-3 and leg.end[1] > 0.3e-3)]
    assert len(through) == 1
    d = through[0].end - through[0].start
    assert abs(math.degrees(math.atan2(d[0], d[1]))) < 3.0
    assert _independent_clear(fp, obstacles, r, start, 40e-6)
    assert np.allclose(r.legs[-1].end, goal[:2]) and r.final_heading == goal[2]


def test_route_goes_round_a_block_in_the_way(fp):
    """A 1.6 x 0.6 mm block between start and goal: the route is longer than the 4 mm
    straight line, and clear by the independent check."""
    obstacles = {"block": box(0, 0, 1.6e-3, 0.6e-3)}
    pl = Planner(fp, VIEW)
    pl.set_obstacles(obstacles)
    start, goal = (0.0, -2.0e-3, 0.0), (0.0, 2.0e-3, 0.0)
    r = pl.route(start, goal)
    assert r.length_m > 4.0e-3
    assert _independent_clear(fp, obstacles, r, start, 40e-6)


def test_goal_pose_in_an_obstacle_is_refused_with_its_name(fp):
    pl = Planner(fp, VIEW)
    pl.set_obstacles({"wall": box(0, 0, 1e-3, 0.2e-3)})
    with pytest.raises(NoRoute, match="not clear: the robot would come within 40 um of wall"):
        pl.route((0.0, -2e-3, 0.0), (0.0, 0.0, 0.0))


def test_straight_push_geometry_by_hand(fp):
    """A 150 um square at the origin pushed 1 mm along +y in open space: one centred push;
    the probe front touches the part's rear face (75 um behind its centre) at contact, and
    the approach pose stands the first lead-in (450 um) further back."""
    part = PartShape.of_spec(PartSpec("P", "square", (150e-6,), (0.0, 0.0, 0.0)))
    pl = Planner(fp, VIEW)
    pl.set_obstacles({"P": part.at((0.0, 0.0, 0.0))})
    segs = plan_push(pl, "P", part, (0.0, 0.0, 0.0), (0.0, 1e-3), {})
    assert len(segs) == 1
    s = segs[0]
    assert s.offset_m == 0 and s.final and s.heading == pytest.approx(0.0)
    assert s.contact_m == pytest.approx(75e-6)
    tip = s.centre_at(s.start, fp.front_m) + push_axis(0.0) * fp.front_m
    assert np.allclose(tip, [0.0, -75e-6])
    a = s.approach_centre(fp.front_m)
    assert np.allclose(a, s.centre_at(s.start, fp.front_m) - [0.0, 450e-6])


def test_push_into_a_pocket_narrower_than_the_robot_is_refused(fp):
    """A goal at the bottom of a 500 um wide, 900 um deep pocket: the 150 um part fits, the
    730 um robot cannot follow it in (nor push it there in two pushes): NoPush with the
    reason."""
    part = PartShape.of_spec(PartSpec("P", "square", (150e-6,), (0.0, -1.5e-3, 0.0)))
    pocket = {
        "left": box(-250e-6 - 100e-6, 0.45e-3, 200e-6, 900e-6),
        "right": box(250e-6 + 100e-6, 0.45e-3, 200e-6, 900e-6),
        "back": box(0.0, 0.95e-3, 900e-6, 100e-6),
    }
    pl = Planner(fp, VIEW)
    pl.set_obstacles({**pocket, "P": part.at((0.0, -1.5e-3, 0.0))})
    with pytest.raises(NoPush, match="no straight push reaches the goal"):
        plan_push(pl, "P", part, (0.0, -1.5e-3, 0.0), (0.0, 0.8e-3), pocket, PushSettings())


def test_corner_placement_takes_an_offset(fp):
    """A 300 x 150 um rectangle to a slot 30 um right of a post, pushed up: centred, the
    T-bar's left end passes the post 30 um away, below twice the 20 um push margin; the
    planner takes the smallest offset that leaves 40 um, 15 um to the right (45 um clear;
    the stable limit for this part is 0.25 x 150 um = 37.5 um). With the post 5 um closer
    it needs 30 um."""
    part = PartShape.of_spec(PartSpec("R", "rectangle", (300e-6, 150e-6), (0.0, -1.2e-3, 0.0)))
    goal = np.array([0.0, 0.5e-3])
    post = box(-150e-6 - 30e-6 - 75e-6, 0.7e-3, 150e-6, 500e-6)
    obstacles = {"post": post}
    pl = Planner(fp, VIEW, PlannerSettings())
    pl.set_obstacles({**obstacles, "R": part.at((0.0, -1.2e-3, 0.0))})
    segs = plan_push(pl, "R", part, (0.0, -1.2e-3, 0.0), goal, obstacles)
    assert len(segs) == 1 and segs[0].offset_m == pytest.approx(15e-6)
    assert heading_of(segs[0].direction) == pytest.approx(0.0)
    obstacles = {"post": post + [5e-6, 0.0]}
    pl.set_obstacles({**obstacles, "R": part.at((0.0, -1.2e-3, 0.0))})
    segs = plan_push(pl, "R", part, (0.0, -1.2e-3, 0.0), goal, obstacles)
    assert len(segs) == 1 and segs[0].offset_m == pytest.approx(30e-6)
