"""Issue 13 follow-up: turns driven the way the planner checked them, escapes from a start
within the margin of a neighbour, and no repeated identical refusals.

* **Turn direction** (square layout seed 943): the actuator turns the short way from the
  *tracked* heading to the commanded one. A planned turn of nearly half a circle, started a
  few degrees off the planned heading (the leg's steer leaves up to 20 degrees), went the
  other way round, an arc nobody checked, and swung the outline out of the camera's view.
  :func:`turn_waypoint` leads the robot along the planned arc; the expectation is analytic:
  a robot starting ``e`` off the planned start of a turn ``d`` rotates exactly ``d - e``
  (continuously, one way), where commanding the end heading rotates ``wrap(d - e)``.
* **Escape** (row layout seed 940): a push that drifted sideways left the robot's frame
  25 um from a placed part, its axis tilted towards it: every straight exit along the
  heading grazes it (backing up by ``s`` closes the gap by ``s sin(tilt)``), and turns were
  refused while within the margin, so every push plan was refused identically. The planner
  now allows, as a fallback, a first turn that touches nothing.
* **Identical refusals**: a plan refused again from the same pose for the same reason fails
  the task at once, with that said, instead of using up the attempts in 0.1 s.

Independent checks: robot outlines sampled every degree of each turn (in the direction the
route says was checked) and every 20 um along each leg, against the obstacles (separating
axes) and the view's edges.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim import convex as cv
from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.control.autopilot import Autopilot, AutopilotSettings, PushTask
from ufsmm_sim.control.controller import Observation, push_axis, wrap
from ufsmm_sim.control.planner import (
    TURN_WAYPOINT_RAD,
    Footprint,
    NoRoute,
    Planner,
    Route,
    turn_waypoint,
)
from ufsmm_sim.control.pushing import PartShape
from ufsmm_sim.pixels import view_half_extent_m

UM = 1e-6
MAX_TURN_RAD = math.radians(35)  # the actuator's rate limit per call (ActuationConfig)


def box(cx, cy, w, h, th=0.0) -> np.ndarray:
    return cv.transform(
        np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]),
        (cx, cy, th),
    )


def the_view() -> tuple[tuple[float, float], tuple[float, float]]:
    """The default rig camera's view at the dish, from its config (as Autopilot.for_scenario
    takes it): 1280 x 1024 px of 6.17 um."""
    hx, hy = view_half_extent_m(load_rig().camera)
    assert (hx, hy) == pytest.approx((1280 * 6.17e-6 / 2, 1024 * 6.17e-6 / 2))
    return ((-hx, hx), (-hy, hy))


def actuate(th: float, cmd: float) -> float:
    """The actuator's heading law, idealised (the body reaches the commanded heading): a step
    of at most MAX_TURN_RAD the short way from the tracked heading ``th`` to ``cmd``."""
    return th + max(-MAX_TURN_RAD, min(MAX_TURN_RAD, wrap(cmd - th)))


def drive_turn(th: float, target: float, command) -> float:
    """Total continuous rotation (rad) of a robot at ``th`` turned until within 0.1 deg of
    ``target`` by ``command(th) -> heading``; asserts it is one-way (monotone)."""
    total, last_sign = 0.0, 0.0
    for _ in range(200):
        if abs(wrap(target - th)) < math.radians(0.1):
            return total
        step = actuate(th, command(th)) - th
        if step != 0.0:
            s = math.copysign(1.0, step)
            assert last_sign in (0.0, s), "the turn reversed"
            last_sign = s
        total += step
        th += step
    raise AssertionError("the turn did not end")


def test_turn_waypoint_drives_the_planned_arc_analytically():
    """2000 random turns: planned start heading h0 in [-pi, pi), planned turn d (the
    planner's shorter arc) in (-pi, pi], actual start heading h0 + e with e in +-20 deg (the
    leg's steer limit is 0.35 rad). Expectation: with turn_waypoint the robot rotates
    exactly d - e, one way; commanding the end heading rotates wrap(d - e), which has the
    other sign exactly when |d - e| > pi (those draws exist: the bug's mechanism)."""
    rng = np.random.default_rng(13_943)
    flipped = 0
    for _ in range(2000):
        h0 = rng.uniform(-math.pi, math.pi)
        d = wrap(rng.uniform(-math.pi, math.pi))
        e = rng.uniform(-math.radians(20), math.radians(20))
        target = h0 + d
        total = drive_turn(h0 + e, target, lambda th, g=target, d=d: turn_waypoint(th, g, d))
        assert total == pytest.approx(d - e, abs=math.radians(0.1))
        naive = drive_turn(h0 + e, target, lambda th, g=target: g)
        assert naive == pytest.approx(wrap(d - e), abs=math.radians(0.1))
        if abs(d - e) > math.pi + math.radians(0.2):
            flipped += 1
            assert math.copysign(1, naive) != math.copysign(1, d)
    assert flipped > 20


@pytest.mark.parametrize("past_deg", [5.0, 30.0, 44.0])
def test_turn_waypoint_brings_an_overshoot_back_the_short_way(past_deg):
    """A robot up to 45 deg past the end of a planned +120 deg turn is turned back the
    short way (-past), not sent on round the circle; otherwise at most 60 deg ahead."""
    target, d = 1.0, math.radians(120)
    th = target + math.radians(past_deg)
    total = drive_turn(th, target, lambda h: turn_waypoint(h, target, d))
    assert total == pytest.approx(-math.radians(past_deg), abs=math.radians(0.1))
    assert turn_waypoint(target - d, target, d) == pytest.approx(target - d + TURN_WAYPOINT_RAD)


def _arc_and_leg_poses(route: Route, start):
    """Drag-centre poses every degree of each planned turn (the way planned_turns says was
    checked) and every 20 um along each leg; the final turn included."""
    poses = []
    turns = route.planned_turns()
    th, c = start[2], np.asarray(start[:2], float)
    for leg, d in zip(route.legs, turns, strict=False):
        n = max(1, math.ceil(abs(math.degrees(d))))
        poses += [(leg.start, th + d * k / n) for k in range(n + 1)]
        m = max(1, int(leg.length_m / 20e-6))
        poses += [(leg.start + (leg.end - leg.start) * k / m, leg.heading) for k in range(m + 1)]
        th, c = leg.heading, leg.end
    d = turns[-1]
    n = max(1, math.ceil(abs(math.degrees(d))))
    poses += [(c, th + d * k / n) for k in range(n + 1)]
    return poses


def _in_view(fp: Footprint, c, th, view, margin) -> bool:
    (x0, x1), (y0, y1) = view
    v = np.concatenate(fp.at(c, th))
    return bool(
        v[:, 0].min() >= x0 + margin
        and v[:, 0].max() <= x1 - margin
        and v[:, 1].min() >= y0 + margin
        and v[:, 1].max() <= y1 - margin
    )


@pytest.mark.slow
def test_random_routes_keep_the_whole_robot_in_view_along_the_planned_turns():
    """Random scenes (3-6 boxes of 150-300 um, random poses), random robots of Table I,
    random clear start and goal poses, half of them within 1.2 mm of the view's edge (where
    a turn's direction decides whether the outline leaves the view): every planned turn,
    swept the way Route.planned_turns gives, and every leg keeps the whole outline inside
    the rig camera's view by the planner's view margin (100 um; 1 um allowance for
    sampling a turn every degree: R (1 - cos 0.5 deg) < 0.1 um)."""
    rng = np.random.default_rng(20261217)
    view = the_view()
    (x0, x1), (y0, y1) = view
    routes = big_turns = 0
    for trial in range(30):
        fp = Footprint.of_robot(load_robot(int(rng.choice([2, 3, 5, 6, 7]))))
        pl = Planner(fp, view)
        obst = {
            f"P{i}": box(
                rng.uniform(x0 + 0.5e-3, x1 - 0.5e-3),
                rng.uniform(y0 + 0.5e-3, y1 - 0.5e-3),
                rng.uniform(150e-6, 300e-6),
                rng.uniform(150e-6, 300e-6),
                rng.uniform(0, math.pi),
            )
            for i in range(int(rng.integers(3, 7)))
        }
        pl.set_obstacles(obst)

        def clear_pose(near_edge: bool, fp=fp, pl=pl):
            for _ in range(500):
                if near_edge:
                    side = rng.integers(4)
                    a = rng.uniform(0.0, 1.2e-3) + fp.radius_m * 0.6
                    xs = (x0 + a, x1 - a, rng.uniform(x0, x1), rng.uniform(x0, x1))
                    ys = (rng.uniform(y0, y1), rng.uniform(y0, y1), y0 + a, y1 - a)
                    p = np.array([xs[side], ys[side]])
                else:
                    p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
                th = rng.uniform(-math.pi, math.pi)
                if pl.pose_blocker(p, th) is None:
                    return (float(p[0]), float(p[1]), th)
            return None

        start, goal = clear_pose(trial % 2 == 0), clear_pose(trial % 2 == 1)
        if start is None or goal is None:
            continue
        try:
            r = pl.route(start, goal)
        except NoRoute:
            continue
        routes += 1
        big_turns += sum(abs(d) > math.radians(150) for d in r.planned_turns())
        for c, th in _arc_and_leg_poses(r, start):
            assert _in_view(fp, c, th, view, 100e-6 - 1e-6), (trial, c, math.degrees(th))
            for p in fp.at(c, th):
                for o in obst.values():
                    # turns: the planner's 3-degree samples keep the margin plus R x 1.5 deg
                    # / 2 of allowance, so the degree samples keep at least the margin
                    assert cv.separation(p, o) >= 40e-6 - 2e-6 - 1e-9, (trial, c)
    assert routes >= 15
    assert big_turns >= 1  # near-half-circle turns are among the draws


def _wedged(
    fp: Footprint, tilt: float, gap: float, width: float, ahead: float = 120e-6, side: float = 0.0
):
    """The robot (drag centre at the origin) heading 90 deg + tilt: probe towards -x, its
    frame's top edge rising towards the rear (+x) at ``tilt``. A part of side ``width``
    beyond its rear, its lower-left corner at half the edge's rise above the rear-top
    corner (inside the band the tilted frame sweeps backing out, above the one a level
    frame sweeps), ``gap`` from the frame; a second part 150 um above the front half; the
    part just pushed ``ahead`` of the probe (negative: detected that far into it), ``side``
    towards the frame's top edge from the probe's centre line. Returns (planner, start, obstacles)."""
    th = math.pi / 2 + tilt
    start = (0.0, 0.0, th)
    pl = Planner(fp, the_view())
    body = fp.at(start[:2], th)
    back = -push_axis(th)
    up = np.array([-back[1], back[0]])
    corner = body[0][np.argmax(body[0] @ (back + up))]
    obst = {}

    def rear(dx):
        lo = corner + np.array([dx, 0.5 * dx * math.tan(tilt)])
        return box(lo[0] + width / 2, lo[1] + width / 2, width, width)

    def sep(o):
        return min(cv.separation(p, o) for p in body)

    lo, hi = 0.0, 2e-3  # the corner's offset along x by bisection: gap from the frame
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if sep(rear(mid)) < gap else (lo, mid)
    obst["rear"] = rear(hi)
    lo, hi = 0.0, 1.5e-3
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if sep(box(-0.3e-3, mid, width, width)) < 150e-6 else (lo, mid)
    obst["front"] = box(-0.3e-3, hi, width, width)
    tip = push_axis(th) * (fp.front_m + ahead + width / 2) + side * np.array([-back[1], back[0]])
    obst["pushed"] = box(tip[0], tip[1], width, width, tilt)
    pl.set_obstacles(obst)
    return pl, start, obst


@pytest.mark.parametrize("ahead_um", [(60.0, 120.0)])
def test_escape_from_beside_a_part_by_a_first_turn(ahead_um):
    """Random tilts (4-10 deg), gaps to the part behind (8-35 um, within the 40 um margin),
    part sizes (150-300 um), robots 3 and 7, and the pushed part 60-120 um ahead of the
    probe. (Closer, flush against the bar, a square part leaves no turn at all: a 7 degree
    turn advances the bar's corner 13-19 um, within touch or deeper; then the planner
    refuses, as for a boxed-in start. The touching case is the recorded one below.) Premise, checked: the part behind lies in
    the band the frame sweeps backing straight out, so backing up overlaps it within 0.6 mm,
    and forwards the pushed part is within one 150 um exit step: no straight exit along the
    heading exists (the planner refused every plan here before). The planner finds a route
    whose first turn and first leg touch nothing new and go no deeper into what the start
    touches, and whose every later pose keeps the 40 um margin from all (independent check,
    every degree and 20 um)."""
    rng = np.random.default_rng(940 + int(ahead_um[0]))
    for _ in range(4):
        fp = Footprint.of_robot(load_robot(int(rng.choice([3, 7]))))
        tilt = math.radians(rng.uniform(4, 10))
        gap = rng.uniform(8e-6, 35e-6)
        width = rng.uniform(150e-6, 300e-6)
        ahead = rng.uniform(*ahead_um) * UM
        pl, start, obst = _wedged(fp, tilt, gap, width, ahead)
        back = -push_axis(start[2])
        seps = [
            min(cv.separation(p, obst["rear"]) for p in fp.at(back * s, start[2]))
            for s in np.arange(0.0, 0.6e-3, 10e-6)
        ]
        assert seps[0] == pytest.approx(gap, abs=0.1e-6) and min(seps) < 0
        sep0 = {
            k: min(cv.separation(p, o) for p in fp.at(start[:2], start[2])) for k, o in obst.items()
        }
        goal = (-1.0e-3, -2.0e-3, rng.uniform(-math.pi, math.pi))
        r = pl.route(start, goal)
        turns = r.planned_turns()
        assert r.searched and turns[0] != 0.0
        poses = _arc_and_leg_poses(r, start)
        n_first = max(1, math.ceil(abs(math.degrees(turns[0])))) + 1
        n_first += max(1, int(r.legs[0].length_m / 20e-6)) + 1
        for k, (c, th) in enumerate(poses):
            pieces = fp.at(c, th)
            for name, o in obst.items():
                sep = min(cv.separation(p, o) for p in pieces)
                if k == 0:
                    continue
                if k < n_first and sep0[name] < 40e-6:
                    # 7 um: the planner samples the turn every degree with R x 0.5 deg of
                    # allowance; these samples fall between its own
                    assert sep >= min(sep0[name], 0.0) - 7e-6, (k, name, sep, sep0[name])
                elif k < n_first:
                    assert sep >= 40e-6 - 7e-6, (k, name, sep)
                else:
                    assert sep >= 40e-6 - 2e-6, (k, name, sep)


ROW_940_AT_57_S = {
    # the planner's obstacles (convex hulls, um; A a triangle planned as its disc) and the
    # tracked robot pose when every push plan for C was refused in row layout seed 940
    "pose": (-31.969e-6, -772.027e-6, 1.703743777),
    "A": [[454.7, -222.5], [458.7, -252.2], [470.1, -280.0], [488.4, -303.8], [512.2, -322.0],
          [539.9, -333.5], [569.7, -337.4], [599.4, -333.5], [627.2, -322.0], [651.0, -303.8],
          [669.2, -280.0], [680.7, -252.2], [684.6, -222.5], [680.7, -192.7], [669.2, -165.0],
          [651.0, -141.2], [627.2, -122.9], [599.4, -111.5], [569.7, -107.5], [539.9, -111.5],
          [512.2, -122.9], [488.4, -141.2], [470.1, -165.0], [458.7, -192.7]],
    "B": [[-93.9, -258.8], [118.0, -345.2], [204.4, -133.3], [-7.5, -47.0]],
    "C": [[-862.3, -923.5], [-828.2, -1128.1], [-543.3, -1080.6], [-557.7, -994.2],
          [-775.9, -909.1]],
    "D": [[-2361.3, -696.3], [-2172.3, -786.7], [-2081.9, -597.7], [-2270.9, -507.3]],
}  # fmt: skip


def test_recorded_wedged_start_of_row_940_escapes_without_going_deeper():
    """The recorded state (robot 7): the frame 25 um from A and 38 um from B (placed), the
    pushed part C detected 9.9 um into the probe bar. Every plan was refused (all straight
    exits graze A's disc; no turn while within the margin). Now a route to the refused push
    start exists, its first turn and leg touch neither A nor B and go no deeper into C, and
    every later pose keeps the 40 um margin (independent check)."""
    fp = Footprint.of_robot(load_robot(7))
    obst = {k: np.array(v) * UM for k, v in ROW_940_AT_57_S.items() if k != "pose"}
    pl = Planner(fp, the_view())
    pl.set_obstacles(obst)
    pose = ROW_940_AT_57_S["pose"]
    start = (*fp.centre_of(pose), pose[2])
    sep0 = {
        k: min(cv.separation(p, o) for p in fp.at(start[:2], start[2])) for k, o in obst.items()
    }
    assert sep0["A"] == pytest.approx(25.4e-6, abs=0.3e-6)
    assert sep0["C"] == pytest.approx(-9.9e-6, abs=0.3e-6)
    r = pl.route(start, (-1135e-6, -2253e-6, math.radians(-19)))
    turns = r.planned_turns()
    assert r.searched and turns[0] != 0.0
    poses = _arc_and_leg_poses(r, start)
    n_first = max(1, math.ceil(abs(math.degrees(turns[0])))) + 1
    n_first += max(1, int(r.legs[0].length_m / 20e-6)) + 1
    for k, (c, th) in enumerate(poses[1:], start=1):
        pieces = fp.at(c, th)
        for name, o in obst.items():
            sep = min(cv.separation(p, o) for p in pieces)
            if k < n_first and sep0[name] < 40e-6:
                assert sep >= min(sep0[name], 0.0) - 7e-6, (k, name, sep)
            else:
                assert sep >= 40e-6 - 7e-6, (k, name, sep)


def test_boxed_in_start_is_refused_with_the_reason():
    """Walls 20 um from the frame on all four sides: no turn and no exit; the refusal names
    what the robot starts within the margin of."""
    fp = Footprint.of_robot(load_robot(3))
    pl = Planner(fp, the_view())
    v = np.concatenate(fp.at((0.0, 0.0), 0.0))
    (xa, ya), (xb, yb) = v.min(0), v.max(0)
    g, t = 20e-6, 100e-6
    pl.set_obstacles(
        {
            "W": box(xa - g - t / 2, 0, t, 3e-3),
            "E": box(xb + g + t / 2, 0, t, 3e-3),
            "S": box(0, ya - g - t / 2, 3e-3, t),
            "N": box(0, yb + g + t / 2, 3e-3, t),
        }
    )
    with pytest.raises(NoRoute, match="the robot starts within the margin of E .*N .*S .*W"):
        pl.route((0.0, 0.0, 0.0), (2.0e-3, 2.0e-3, 0.0))


@pytest.mark.slow
def test_the_same_refusal_from_the_same_pose_fails_at_once():
    """A boxed-in robot that cannot move (its observations stay put): the first refusal
    backs off (blocked, no motion), the second, identical one from the same pose fails the
    task with that said: 2 attempts, not the budget of 4."""
    fp = Footprint.of_robot(load_robot(3))
    v = np.concatenate(fp.at((0.0, 0.0), 0.0))
    (xa, ya), (xb, yb) = v.min(0), v.max(0)
    g, t = 20e-6, 100e-6
    walls = {
        "W": box(xa - g - t / 2, 0, t, 3e-3),
        "E": box(xb + g + t / 2, 0, t, 3e-3),
        "S": box(0, ya - g - t / 2, 3e-3, t),
        "N": box(0, yb + g + t / 2, 3e-3, t),
    }
    part = PartShape("P", box(0, 0, 200e-6, 200e-6))
    ap = Autopilot(
        [PushTask("P", (-2.0e-3, -2.5e-3), 50e-6)],
        fp,
        {"P": part},
        {"P": (2.0e-3, -2.0e-3, 0.0)},
        walls,
        the_view(),
        AutopilotSettings(),
    )
    pose = np.array([*fp.origin_of((0.0, 0.0), 0.0), 0.0])
    t = 0.0
    while not ap.done and t < 20.0:
        ap.act(Observation(t, True, pose, np.zeros(2), {"P": np.array([2.0e-3, -2.0e-3, 0.0])}))
        t += 0.025
    assert ap.done
    assert ap.attempts == [2]
    (why,) = ap.failure_reasons
    assert "the same refusal again from the same robot pose" in why
    assert "starts within the margin of" in why
