"""Geometry checks of a scenario, before anything runs (called at the end of loading).

A scenario whose part lies outside the dish, whose goal sits inside an obstacle or whose
parts start on top of each other would otherwise run until its time limit. Each check names
the file, line, key and value (through the loader's ``fail``) and says what is allowed:

* every part (its outline at its pose), every obstacle and the robot (its outline at the
  start pose) lies inside the dish and inside the camera's view (the tracker and the part
  detector must see them);
* every push goal keeps the part inside the view and the dish at any heading (its
  circumscribed disc: a push leaves it at whatever heading), not inside an obstacle (its
  inscribed disc clear of every obstacle: no heading would fit; parts are assembled against
  obstacles, so touching, within :data:`TOUCH_M`, is allowed), and apart from the other push
  goals by at least the sum of the parts' inscribed radii;
* every press target lies inside the view;
* no two parts overlap, and no part overlaps an obstacle or the robot at its start; the robot
  does not start on an obstacle.

Outlines are exact (an L-part is checked as its convex pieces). Only numpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ufsmm_sim import convex as cv

TOUCH_M = 3e-6
"""Overlap below this counts as touching (allowed between a goal and an obstacle)."""


def part_pieces(spec, pose=None) -> list[np.ndarray]:
    """A part's outline (centred on its area centroid) as convex pieces in the dish frame."""
    v = cv.ccw(np.asarray(spec.outline_m(), dtype=float))
    v = v - cv.centroid(v)
    pose = spec.pose if pose is None else pose
    return [cv.transform(p, pose) for p in cv.convex_pieces(v)]


def obstacle_outline(o) -> np.ndarray:
    """An obstacle's box in the dish frame (4, 2)."""
    w, h = o.size_m[0] / 2, o.size_m[1] / 2
    return cv.transform(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]), o.pose)


def robot_pieces(robot, pose) -> list[np.ndarray]:
    """The robot's outline (frame with the spring window, probe boxes) at an origin pose."""
    from ufsmm_sim.control.planner import Footprint

    fp = Footprint.of_robot(robot)
    return fp.at(fp.centre_of(pose), float(pose[2]))


def _overlap(a: list[np.ndarray], b: list[np.ndarray], allow: float) -> bool:
    return any(cv.separation(p, q) < -allow for p in a for q in b)


def _um(xy) -> str:
    return f"({xy[0] * 1e6:.0f}, {xy[1] * 1e6:.0f}) um"


def check_geometry(sc, fail: Callable[[tuple, str], None]) -> None:
    """Check a loaded :class:`~ufsmm_sim.scenario_spec.Scenario`; ``fail(key_path, msg)``
    raises the loader's :class:`~ufsmm_sim.errors.ConfigError` (file:line: key: msg)."""
    from ufsmm_sim.pixels import view_half_extent_m

    hx, hy = view_half_extent_m(sc.rig_config.camera)
    r_dish = sc.rig_config.dish.radius_m
    allowed_view = (
        f"allowed: inside the camera view, |x| <= {hx * 1e6:.0f} um and |y| <= {hy * 1e6:.0f} um"
    )

    def where(polys, what: str, key, value) -> None:
        pts = np.concatenate(polys)
        far = pts[np.argmax(np.hypot(*pts.T))]
        if float(np.hypot(*far)) > r_dish:
            fail(
                key,
                f"value {value} is not allowed: {what} reaches {_um(far)}, outside the dish "
                f"(radius {r_dish * 1e6:.0f} um); allowed: inside the dish and the camera view",
            )
        out = pts[(np.abs(pts[:, 0]) > hx) | (np.abs(pts[:, 1]) > hy)]
        if len(out):
            fail(key, f"value {value} is not allowed: {what} reaches {_um(out[0])}; {allowed_view}")

    def pose_value(pose) -> str:
        return (
            f"{{x_um: {pose[0] * 1e6:g}, y_um: {pose[1] * 1e6:g}, "
            f"theta_deg: {math.degrees(pose[2]):g}}}"
        )

    robot = robot_pieces(sc.robot_config, sc.start_pose)
    where(robot, "the robot's outline", ("start_pose",), pose_value(sc.start_pose))
    parts = {}
    for i, p in enumerate(sc.scene.parts):
        parts[p.name] = part_pieces(p)
        where(parts[p.name], f"part {p.name}'s outline", ("parts", i, "pose"), pose_value(p.pose))
    obstacles = {}
    for i, o in enumerate(sc.scene.obstacles):
        obstacles[o.name] = [obstacle_outline(o)]
        where(obstacles[o.name], f"obstacle {o.name}", ("obstacles", i, "pose"), pose_value(o.pose))
    for o in sc.scene.obstacles:
        if _overlap(robot, obstacles[o.name], 0.0):
            fail(
                ("start_pose",),
                f"value {pose_value(sc.start_pose)} is not allowed: the robot starts on obstacle "
                f"{o.name}; allowed: a start pose clear of every obstacle",
            )
    names = [p.name for p in sc.scene.parts]
    for i, p in enumerate(sc.scene.parts):
        key = ("parts", i, "pose")
        if _overlap(parts[p.name], robot, 0.0):
            fail(
                key,
                f"value {pose_value(p.pose)} is not allowed: part {p.name} overlaps the robot at "
                f"its start pose; allowed: parts clear of the robot's outline",
            )
        for o, poly in obstacles.items():
            if _overlap(parts[p.name], poly, TOUCH_M):
                fail(
                    key,
                    f"value {pose_value(p.pose)} is not allowed: part {p.name} overlaps obstacle "
                    f"{o}; allowed: parts clear of obstacles (touching is allowed)",
                )
        for q in names[i + 1 :]:
            if _overlap(parts[p.name], parts[q], TOUCH_M):
                fail(
                    key,
                    f"value {pose_value(p.pose)} is not allowed: part {p.name} overlaps part {q}; "
                    "allowed: parts that do not overlap (touching is allowed)",
                )
    goals: dict[str, tuple[int, np.ndarray, float]] = {}
    by_name = {p.name: p for p in sc.scene.parts}
    for i, t in enumerate(sc.tasks):
        key = ("tasks", i, "to") if t.kind == "push" else ("tasks", i, "press")
        value = f"{{x_um: {t.goal_m[0] * 1e6:g}, y_um: {t.goal_m[1] * 1e6:g}}}"
        if t.kind == "press":
            if abs(t.goal_m[0]) > hx or abs(t.goal_m[1]) > hy:
                fail(
                    key,
                    f"value {value} is not allowed: the press target is outside the view; "
                    + allowed_view,
                )
            continue
        spec = by_name[t.part]
        g = np.asarray(t.goal_m, dtype=float)
        r_out, r_in = _radii(spec)
        # a part ends at whatever heading its push leaves it: at the goal it must be in
        # sight at any heading (its circumscribed disc), and its inscribed disc must be clear
        where([_disc(g, r_out)], f"part {t.part} at this goal (any heading)", key, value)
        for o, poly in obstacles.items():
            inside = bool(cv.contains(poly[0], g[None])[0])
            if inside or (r_in > 0 and _overlap([_disc(g, r_in, inside=True)], poly, TOUCH_M)):
                fail(
                    key,
                    f"value {value} is not allowed: part {t.part} at this goal lies inside "
                    f"obstacle {o}; allowed: goals whose part fits beside every obstacle (the "
                    f"part's inscribed disc, radius {r_in * 1e6:.0f} um, clear of it)",
                )
        for q, (j, gq, rq) in goals.items():
            if q != t.part and float(np.hypot(*(g - gq))) < r_in + rq - TOUCH_M:
                fail(
                    key,
                    f"value {value} is not allowed: part {t.part} at this goal overlaps part {q} "
                    f"at its goal (task {j + 1}); allowed: goals at least the sum of the parts' "
                    f"inscribed radii apart ({(r_in + rq) * 1e6:.0f} um)",
                )
        goals[t.part] = (i, g, r_in)


def _radii(spec) -> tuple[float, float]:
    """Circumscribed and inscribed radius of a part about its area centroid (the inscribed
    one 0 when the centroid lies outside the part, as it can for an L)."""
    v = cv.ccw(np.asarray(spec.outline_m(), dtype=float))
    v = v - cv.centroid(v)
    r_out = float(np.max(np.hypot(*v.T)))
    inside = any(cv.contains(p, np.zeros((1, 2)))[0] for p in cv.convex_pieces(v))
    if not inside:
        return r_out, 0.0
    a, b = v, np.roll(v, -1, 0)
    ab = b - a
    t = np.clip(np.sum(-a * ab, 1) / np.sum(ab * ab, 1), 0, 1)
    q = a + t[:, None] * ab
    return r_out, float(np.min(np.hypot(*q.T)))


def _disc(c, r: float, inside: bool = False) -> np.ndarray:
    """A 24-gon around the circle of radius ``r`` (inside it with ``inside``)."""
    a = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    rr = r if inside else r / math.cos(math.pi / 24)
    return np.asarray(c) + rr * np.stack([np.cos(a), np.sin(a)], 1)
