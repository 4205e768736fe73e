"""Generated assembly layouts: ``ufsmm-sim generate KIND --seed S`` writes a scenario file.

Every layout is an ordinary scenario (it replays with ``ufsmm-sim scenario FILE``), drawn at
random from the ranges below with ``numpy.random.default_rng((seed, kind index))``, so a
(kind, seed) pair always gives the same file. A draw is kept only if it passes the same
geometry checks as any loaded scenario (:mod:`ufsmm_sim.scenario_checks`) and a planner
feasibility check (:func:`plan_check`: for every task in order, a push plan and a route to
it exist for the robot's real outline, with the earlier parts at their goals, grown by
:data:`PLACEMENT_SLACK_M`); otherwise it is redrawn (up to :data:`MAX_TRIES`). Infeasible
layouts are never written.

Kinds (:data:`KINDS`)
---------------------
``row``               2-5 scattered parts pushed into a straight row (centre spacing: the
                      parts' extent + 120-250 um), random position and direction.
``square``            4 parts into the corners of a square of side 450-700 um (Fig. 8a).
``l_shape``           3 parts into an L: a corner part and one on each arm, 400-650 um away.
``against_obstacle``  1-3 parts pushed against the faces of a fixed block (0.8-1.8 mm x
                      120-250 um, random pose), 3-15 um clear of the face once flush (Fig. 8b).
``through_gap``       one part pushed through the gap between two blocks; the gap is
                      850-1300 um wide (the robot is 730 um wide), the blocks 300-700 um deep.
``transport``         one part carried 2-4 mm into a dock (3-15 um clear of its face), after
                      1-3 control presses on a block (force 0.5-1.5 x the threshold) half the
                      time (Fig. 7).

Every kind adds 0-2 *distractor* parts that stay where they are, up to 6 parts in all.

Parts (SU-8, 70 um thick, density 1190 kg/m^3, the paper's shapes): squares of side
150-300 um (35%), rectangles 150-300 x 150-300 um with sides at least 40 um apart (30%),
equilateral triangles of side 180-300 um (15%), L-parts with arms 180-300 um long and
70 um to half the shorter arm wide (20%); headings uniform in [0, 360) degrees; tolerance
40-60 um.

Robot and threshold (Table I): a robot 1-7 uniformly; threshold uniform between
max(0.15 x range_y, 3 x resolution_y, 1.5 uN) and 0.5 x range_y, rounded to 0.5 uN (the
paper used 3 uN on robot 3, 10 and 20 uN on robot 2); the threshold's axis ``y`` with
probability 0.3, else ``magnitude``. Speeds: travel 1000-2000 um/s, push 300-1000 um/s.
The robot starts at a random clear pose and heading. Time limit: 30 s + 30 s per task.

Everything is placed inside ``|x| <= 2.9 mm``, ``|y| <= 2.2 mm`` (the camera sees
+-3.95 x +-3.16 mm; the robot needs room behind a part to push it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ufsmm_sim import convex as cv

KINDS = ("row", "square", "l_shape", "against_obstacle", "through_gap", "transport")
MAX_TRIES = 300
REGION_M = (2.9e-3, 2.2e-3)
"""Half extents of the region parts, goals and obstacles are drawn in, m."""
MIN_GAP_M = 120e-6
"""Smallest gap between any two things drawn (parts, goals, obstacles, the robot): the part
detector cannot separate touching silhouettes, and the robot needs room."""
MAX_PARTS = 6
PLACEMENT_SLACK_M = 30e-6
"""The feasibility check grows every placed part's outline by this much (placement error
~20 um plus a few degrees of heading) before planning the later pushes."""

DETECTION_SLACK_M = 20e-6
"""The feasibility check's routes keep this much more clearance than the autopilot's
(``PlannerSettings.margin_m``): the generator plans with the parts' true poses, the autopilot
with detected ones (2-25 um off). A layout whose only route passed with a few um to spare on
the truth had none on the detections (against_obstacle 802: no route to the first push's
start, 4 attempts, failed at 2 s)."""


class LayoutError(RuntimeError):
    """No feasible layout was found for a kind and seed within :data:`MAX_TRIES` draws."""


@dataclass
class _Part:
    name: str
    shape: str
    outline: np.ndarray  # centred on the area centroid, m (non-convex for an L)
    size_um: list | None = None
    vertices_um: list | None = None
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def pieces(self, pose=None) -> list[np.ndarray]:
        pose = self.pose if pose is None else pose
        return [cv.transform(p, pose) for p in cv.convex_pieces(self.outline)]

    def support(self, theta: float, d) -> float:
        v = cv.transform(self.outline, (0.0, 0.0, theta))
        return float(np.max(v @ np.asarray(d, dtype=float)))


@dataclass
class _Draw:
    kind: str
    rng: np.random.Generator
    parts: list[_Part] = field(default_factory=list)
    obstacles: list[dict] = field(default_factory=list)
    tasks: list[dict] = field(default_factory=list)
    taken: list[list[np.ndarray]] = field(default_factory=list)  # polygons placed so far


def _box(w: float, h: float, pose) -> np.ndarray:
    return cv.transform(
        np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]), pose
    )


def _draw_part(rng: np.random.Generator, name: str) -> _Part:
    u = rng.random()
    if u < 0.35:
        a = rng.uniform(150, 300)
        h = a / 2 * 1e-6
        return _Part(
            name, "square", np.array([[-h, -h], [h, -h], [h, h], [-h, h]]), [round(float(a), 1)]
        )
    if u < 0.65:
        while True:
            w, h = rng.uniform(150, 300, 2)
            if abs(w - h) >= 40:
                break
        x, y = w / 2 * 1e-6, h / 2 * 1e-6
        return _Part(
            name,
            "rectangle",
            np.array([[-x, -y], [x, -y], [x, y], [-x, y]]),
            [round(float(w), 1), round(float(h), 1)],
        )
    if u < 0.80:
        s = rng.uniform(180, 300)
        r = s / math.sqrt(3)
        t = np.radians([90, 210, 330])
        v = r * np.stack([np.cos(t), np.sin(t)], 1)
    else:
        a, b = rng.uniform(180, 300, 2)
        t = rng.uniform(70, max(70.0, min(a, b) / 2))
        v = np.array([[0, 0], [a, 0], [a, t], [t, t], [t, b], [0, b]], dtype=float)
    v = v - cv.centroid(v)
    v = np.round(v, 1)
    v = v - cv.centroid(v)  # rounding moves the centroid by < 0.1 um; re-centre exactly
    return _Part(
        name, "polygon", v * 1e-6, vertices_um=[[round(float(p), 3) for p in q] for q in v]
    )


def _clear(polys: list[np.ndarray], taken: list[list[np.ndarray]], gap: float) -> bool:
    (hx, hy) = REGION_M
    pts = np.concatenate(polys)
    if np.any(np.abs(pts[:, 0]) > hx) or np.any(np.abs(pts[:, 1]) > hy):
        return False
    return all(cv.separation(p, q) >= gap for t in taken for p in polys for q in t)


def _disc(centre, r: float) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    return np.asarray(centre) + (r / math.cos(math.pi / 16)) * np.stack([np.cos(a), np.sin(a)], 1)


def _radius(p: _Part) -> float:
    return float(np.max(np.hypot(*p.outline.T)))


def _place(d: _Draw, part: _Part, tries: int = 200) -> bool:
    """Put ``part`` at a random clear pose; False if none was found."""
    hx, hy = REGION_M
    for _ in range(tries):
        pose = (
            d.rng.uniform(-hx, hx),
            d.rng.uniform(-hy, hy),
            d.rng.uniform(0, 2 * math.pi),
        )
        polys = part.pieces(pose)
        if _clear(polys, d.taken, MIN_GAP_M):
            part.pose = pose
            d.taken.append(polys)
            return True
    return False


def _arrangement(d: _Draw, n: int, goals_for) -> bool:
    """``n`` drawn parts, their goals ``goals_for(spacing)`` (spacing: at least the largest
    two circumradii plus the gap, so flush parts at any heading stay apart), placed at random
    clear poses, push tasks in order."""
    parts = [_draw_part(d.rng, chr(ord("A") + len(d.parts) + k)) for k in range(n)]
    r = max(_radius(p) for p in parts)
    goals = goals_for(2 * r + MIN_GAP_M)
    tol = round(float(d.rng.uniform(40, 60)))
    for p, g in zip(parts, goals, strict=True):
        disc = _disc(g, _radius(p))
        if not _clear([disc], d.taken, MIN_GAP_M):
            return False
        d.taken.append([disc])
    for p, g in zip(parts, goals, strict=True):
        if not _place(d, p):
            return False
        d.parts.append(p)
        d.tasks.append({"push": p.name, "to": g, "tolerance_um": tol})
    return True


def _centre(d: _Draw) -> np.ndarray:
    return np.array([d.rng.uniform(-1.5e-3, 1.5e-3), d.rng.uniform(-1.0e-3, 1.0e-3)])


def _kind_row(d: _Draw) -> bool:
    n = int(d.rng.integers(2, 6))
    phi = d.rng.uniform(0, math.pi)
    u = np.array([math.cos(phi), math.sin(phi)])
    c = _centre(d)
    extra = d.rng.uniform(0, 130e-6)

    def goals(sp):
        return [c + (i - (n - 1) / 2) * (sp + extra) * u for i in range(n)]

    return _arrangement(d, n, goals)


def _kind_square(d: _Draw) -> bool:
    side = d.rng.uniform(450, 700) * 1e-6
    phi = d.rng.uniform(0, math.pi / 2)
    c = _centre(d)

    def goals(sp):
        s = max(side, sp) / 2
        e1 = np.array([math.cos(phi), math.sin(phi)]) * s
        e2 = np.array([-math.sin(phi), math.cos(phi)]) * s
        return [c + e1 + e2, c - e1 + e2, c + e1 - e2, c - e1 - e2]

    return _arrangement(d, 4, goals)


def _kind_l(d: _Draw) -> bool:
    arm = d.rng.uniform(400, 650) * 1e-6
    phi = d.rng.uniform(0, 2 * math.pi)
    c = _centre(d)

    def goals(sp):
        a = max(arm, sp)
        e1 = np.array([math.cos(phi), math.sin(phi)])
        e2 = np.array([-math.sin(phi), math.cos(phi)])
        return [c, c + a * e1, c + a * e2]

    return _arrangement(d, 3, goals)


def _block(d: _Draw, name: str, w: float, h: float, pose) -> bool:
    poly = _box(w, h, pose)
    if not _clear([poly], d.taken, MIN_GAP_M):
        return False
    d.taken.append([poly])
    d.obstacles.append(
        {
            "name": name,
            "size_um": [round(float(w) * 1e6, 1), round(float(h) * 1e6, 1)],
            "pose": pose,
            "poly": poly,
        }
    )
    return True


def _against(d: _Draw, part: _Part, block: dict, side: float, along: float) -> np.ndarray | None:
    """A goal for ``part`` against a face of ``block`` (``side`` +-1 picks the long face,
    ``along`` in [-1, 1] the place along it), 3-15 um clear once flush with the face."""
    w, h = (v * 1e-6 for v in block["size_um"])
    x, y, th = block["pose"]
    n = np.array([-math.sin(th), math.cos(th)]) * side
    t = np.array([math.cos(th), math.sin(th)])
    # flush: the part's heading aligned with the face (the push arrives along -n)
    face_heading = th
    depth = part.support(face_heading, -n)
    half = max(part.support(face_heading, t), part.support(face_heading, -t))
    room = w / 2 - half - 30e-6
    if room <= 0:
        return None
    gap = d.rng.uniform(3, 15) * 1e-6
    return np.array([x, y]) + n * (h / 2 + depth + gap) + t * along * room


def _flush_goal(d: _Draw, p: _Part, g, block: dict) -> bool:
    """Reserve ``p`` flush at goal ``g`` against ``block``: clear of everything else by the
    gap, of the block itself by the face gap only."""
    polys = p.pieces((g[0], g[1], block["pose"][2]))
    others = [t for t in d.taken if not (len(t) == 1 and t[0] is block["poly"])]
    if not _clear(polys, others, MIN_GAP_M):
        return False
    if any(cv.separation(q, block["poly"]) < 1e-6 for q in polys):
        return False
    d.taken.append(polys)
    return True


def _kind_against(d: _Draw) -> bool:
    w, h = d.rng.uniform(800, 1800) * 1e-6, d.rng.uniform(120, 250) * 1e-6
    hx, hy = REGION_M
    pose = (
        d.rng.uniform(-hx + w / 2, hx - w / 2),
        d.rng.uniform(-hy + 0.8e-3, hy - 0.8e-3),
        d.rng.uniform(0, math.pi),
    )
    if not _block(d, "block", w, h, pose):
        return False
    block = d.obstacles[-1]
    n = int(d.rng.integers(1, 4))
    side = 1.0 if d.rng.random() < 0.5 else -1.0
    slots = np.linspace(-1, 1, n) if n > 1 else np.array([d.rng.uniform(-1, 1)])
    tol = round(float(d.rng.uniform(40, 60)))
    parts = []
    for k in range(n):
        p = _draw_part(d.rng, chr(ord("A") + len(d.parts) + k))
        g = _against(d, p, block, side, float(slots[k]))
        if g is None or not _flush_goal(d, p, g, block):
            return False
        parts.append((p, g))
    for p, g in parts:
        if not _place(d, p):
            return False
        d.parts.append(p)
        d.tasks.append({"push": p.name, "to": g, "tolerance_um": tol})
    return True


def _kind_gap(d: _Draw) -> bool:
    gap = d.rng.uniform(850, 1300) * 1e-6
    depth = d.rng.uniform(300, 700) * 1e-6
    wide = d.rng.uniform(600, 1400) * 1e-6
    phi = d.rng.uniform(-0.6, 0.6) + (0.0 if d.rng.random() < 0.5 else math.pi / 2)
    a = np.array([math.cos(phi), math.sin(phi)])  # the gap's axis (push direction)
    n = np.array([-a[1], a[0]])
    c = np.array([d.rng.uniform(-0.6e-3, 0.6e-3), d.rng.uniform(-0.5e-3, 0.5e-3)])
    for k, s in enumerate((-1, 1)):
        cc = c + n * s * (gap / 2 + wide / 2)
        th = math.atan2(n[1], n[0])
        if not _block(d, f"block{k + 1}", wide, depth, (cc[0], cc[1], th)):
            return False
    p = _draw_part(d.rng, chr(ord("A") + len(d.parts)))
    lateral = d.rng.uniform(-1, 1) * (gap - 730e-6) / 6
    start = c - a * d.rng.uniform(1.0e-3, 1.4e-3) + n * lateral
    goal = c + a * d.rng.uniform(0.7e-3, 1.1e-3) + n * lateral
    th = d.rng.uniform(0, 2 * math.pi)
    polys = p.pieces((start[0], start[1], th))
    disc = _disc(goal, _radius(p))
    if not _clear(polys, d.taken, MIN_GAP_M) or not _clear([disc], d.taken, MIN_GAP_M):
        return False
    p.pose = (start[0], start[1], th)
    d.taken += [polys, [disc]]
    d.parts.append(p)
    d.tasks.append(
        {"push": p.name, "to": goal, "tolerance_um": round(float(d.rng.uniform(40, 60)))}
    )
    return True


def _kind_transport(d: _Draw) -> bool:
    hx, hy = REGION_M
    w, h = d.rng.uniform(500, 900) * 1e-6, d.rng.uniform(150, 250) * 1e-6
    side = 1.0 if d.rng.random() < 0.5 else -1.0
    # the dock: a block standing across the carrying direction near one side
    dock_pose = (side * d.rng.uniform(1.6e-3, 2.4e-3), d.rng.uniform(-1.0e-3, 1.0e-3), math.pi / 2)
    if not _block(d, "dock", w, h, dock_pose):
        return False
    p = _draw_part(d.rng, chr(ord("A") + len(d.parts)))
    block = d.obstacles[-1]
    # the dock's face towards the dish centre: its normal (-sin, cos) of pi/2 is -x, so +x
    # side docks use it as is and -x side docks the opposite face
    g = _against(d, p, block, side, d.rng.uniform(-0.5, 0.5))
    if g is None or not _flush_goal(d, p, g, block):
        return False
    dist = d.rng.uniform(2.0e-3, 4.0e-3)
    ang = d.rng.uniform(-0.4, 0.4)
    start = g - side * dist * np.array([math.cos(ang), math.sin(ang)])
    th = d.rng.uniform(0, 2 * math.pi)
    polys = p.pieces((start[0], start[1], th))
    if not _clear(polys, d.taken, MIN_GAP_M):
        return False
    p.pose = (start[0], start[1], th)
    d.taken.append(polys)
    d.parts.append(p)
    d.tasks.append({"push": p.name, "to": g, "tolerance_um": round(float(d.rng.uniform(40, 60)))})
    return True


def _add_presses(d: _Draw, threshold_uN: float) -> bool:
    """Transport only, half the time: a block and 1-3 control presses on its face first."""
    if d.kind != "transport" or d.rng.random() < 0.5:
        return True
    hx, hy = REGION_M
    w, h = d.rng.uniform(400, 700) * 1e-6, d.rng.uniform(150, 250) * 1e-6
    th = d.rng.uniform(0, math.pi)
    pose = (d.rng.uniform(-hx + 0.5e-3, hx - 0.5e-3), d.rng.uniform(-hy + 0.9e-3, hy - 0.9e-3), th)
    if not _block(d, "block", w, h, pose):
        return False
    side = 1.0 if d.rng.random() < 0.5 else -1.0
    n = np.array([-math.sin(th), math.cos(th)]) * side
    target = np.array(pose[:2]) + n * h / 2
    heading = math.atan2(n[0], -n[1])  # push axis (-sin, cos) along -n: into the face
    force = round(float(d.rng.uniform(0.5, 1.5) * threshold_uN), 1)
    d.tasks.insert(
        0,
        {
            "press": target,
            "heading_deg": round(math.degrees(heading), 2),
            "force_uN": force,
            "repeat": int(d.rng.integers(1, 4)),
        },
    )
    return True


def _distractors(d: _Draw) -> bool:
    n = int(d.rng.integers(0, 3))
    for _ in range(min(n, MAX_PARTS - len(d.parts))):
        p = _draw_part(d.rng, chr(ord("A") + len(d.parts)))
        if not _place(d, p):
            return False
        d.parts.append(p)
    return True


_KIND_FN = {
    "row": _kind_row,
    "square": _kind_square,
    "l_shape": _kind_l,
    "against_obstacle": _kind_against,
    "through_gap": _kind_gap,
    "transport": _kind_transport,
}


def _robot_and_threshold(rng: np.random.Generator) -> tuple[int, float, str]:
    from ufsmm_sim.catalog import load_robot

    rid = int(rng.integers(1, 8))
    r = load_robot(rid)
    rng_y = float(r.range_N[1]) * 1e6
    res_y = float(r.resolution_N[1]) * 1e6
    lo, hi = max(0.15 * rng_y, 3 * res_y, 1.5), 0.5 * rng_y
    thr = round(float(rng.uniform(lo, hi)) * 2) / 2
    axis = "y" if rng.random() < 0.3 else "magnitude"
    return rid, max(thr, 1.5), axis


def _um(v: float) -> float:
    return round(float(v) * 1e6, 1)


def draw_layout(kind: str, seed: int) -> dict:
    """One feasible layout of ``kind`` for ``seed`` as a scenario mapping (the YAML's
    content; lengths um, angles deg). Raises :class:`LayoutError` when no draw passes."""
    import dataclasses
    import tempfile
    from pathlib import Path

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.scenario_spec import load_scenario

    if kind not in KINDS:
        raise ConfigError(f"layout kind {kind!r} is not allowed; expected one of {list(KINDS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng((int(seed), KINDS.index(kind)))
    last = "no draw"
    self_stats = {"placement": 0, "geometry": 0, "planner": 0}
    for attempt in range(MAX_TRIES):
        rid, thr, axis = _robot_and_threshold(rng)
        d = _Draw(kind, rng)
        # the robot's start: a random clear pose (its outline reserved first)
        start = _start_pose(d, rid)
        if (
            start is None
            or not _KIND_FN[kind](d)
            or not _add_presses(d, thr)
            or not _distractors(d)
        ):
            last = "placement"
            self_stats["placement"] += 1
            continue
        doc = _document(kind, seed, attempt, d, rid, thr, axis, start, rng)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{kind}_{seed}.yaml"
            path.write_text(to_yaml(doc))
            try:
                sc = load_scenario(path)
            except ConfigError as exc:
                last = f"geometry check: {exc}"
                self_stats["geometry"] += 1
                continue
            sc = dataclasses.replace(sc, path=Path(f"{kind}_{seed}.yaml"))
            why = plan_check(sc)
        if why is None:
            return doc
        last = f"planner: {why}"
        self_stats["planner"] += 1
    raise LayoutError(
        f"no feasible {kind} layout for seed {seed} in {MAX_TRIES} draws "
        f"(rejected: {self_stats}; last: {last})"
    )


def _start_pose(d: _Draw, rid: int):
    from ufsmm_sim.catalog import load_robot
    from ufsmm_sim.scenario_checks import robot_pieces

    robot = load_robot(rid)
    hx, hy = 3.2e-3, 2.4e-3
    for _ in range(100):
        pose = (d.rng.uniform(-hx, hx), d.rng.uniform(-hy, hy), d.rng.uniform(-math.pi, math.pi))
        polys = robot_pieces(robot, pose)
        pts = np.concatenate(polys)
        if np.any(np.abs(pts[:, 0]) > 3.85e-3) or np.any(np.abs(pts[:, 1]) > 3.05e-3):
            continue
        d.taken.append([cv.hull(np.concatenate(polys))])
        return pose
    return None


TASK_TIME_S = 30.0
"""Time per task for turns, back-offs, verification and one retry, on top of its driving."""


def duration_s(d: _Draw, rid: int, threshold_uN: float, start, travel_m_s, push_m_s) -> float:
    """The layout's time limit, s: 30 s, plus per task :data:`TASK_TIME_S` and its driving at
    the speed guiding allows.

    With guiding the loop's limiter caps every forward pull at 80% of the threshold plus the
    robot's friction, so the robot moves at most ``0.8 T / c`` (``c`` the film drag,
    ``mu A / h``): 0.17 mm/s for a 2 uN threshold at the rig file's 60 nm gap. A flat 30 s per
    task (the first generator) ran out of time on such layouts with every push on its line
    (a square at 2 uN: the fourth push two thirds done at 150 s). A push task drives from
    where the last one ended to behind its part (the straight distance plus 1 mm for the
    approach round it) and pushes the part to its goal; a press task adds only its time.
    """
    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.geometry import film_drag_N_s_m

    c = film_drag_N_s_m(load_robot(rid), load_rig())
    v_cap = 0.8 * threshold_uN * 1e-6 / c
    v_travel, v_push = min(travel_m_s, v_cap), min(push_m_s, v_cap)
    parts = {p.name: np.asarray(p.pose[:2]) for p in d.parts}
    at = np.asarray(start[:2], dtype=float)
    total = 30.0
    for t in d.tasks:
        total += TASK_TIME_S
        if "push" not in t:
            continue
        p, g = parts[t["push"]], np.asarray(t["to"], dtype=float)
        total += (float(np.hypot(*(p - at))) + 1e-3) / v_travel
        total += float(np.hypot(*(g - p))) / v_push
        at = g
    return float(10 * math.ceil(total / 10))


def _document(kind, seed, attempt, d: _Draw, rid, thr, axis, start, rng) -> dict:
    from ufsmm_sim import __version__

    n_tasks = len(d.tasks)
    # drawn here, in the order the first generator drew them (same layouts for a seed)
    travel_um_s = round(float(rng.uniform(1000, 2000)))
    push_um_s = round(float(rng.uniform(300, 1000)))
    parts = []
    for p in d.parts:
        e = {"name": p.name, "shape": p.shape}
        if p.size_um is not None:
            e["size_um"] = p.size_um
        else:
            e["vertices_um"] = p.vertices_um
        e["thickness_um"] = 70
        e["pose"] = {
            "x_um": _um(p.pose[0]),
            "y_um": _um(p.pose[1]),
            "theta_deg": round(math.degrees(p.pose[2]) % 360, 2),
        }
        parts.append(e)
    obstacles = [
        {
            "name": o["name"],
            "size_um": o["size_um"],
            "pose": {
                "x_um": _um(o["pose"][0]),
                "y_um": _um(o["pose"][1]),
                "theta_deg": round(math.degrees(o["pose"][2]), 2),
            },
        }
        for o in d.obstacles
    ]
    tasks = []
    for t in d.tasks:
        if "push" in t:
            tasks.append(
                {
                    "push": t["push"],
                    "to": {"x_um": _um(t["to"][0]), "y_um": _um(t["to"][1])},
                    "tolerance_um": t["tolerance_um"],
                }
            )
        else:
            tasks.append(
                {
                    "press": {"x_um": _um(t["press"][0]), "y_um": _um(t["press"][1])},
                    "heading_deg": t["heading_deg"],
                    "force_uN": t["force_uN"],
                    "repeat": t["repeat"],
                }
            )
    return {
        "_comment": f"generated by ufsmm-sim {__version__}: generate {kind} --seed {seed} (draw {attempt + 1})",
        "schema_version": 1,
        "name": f"{kind}_{seed}",
        "description": f"generated {kind.replace('_', ' ')} layout, seed {seed}: {len(d.parts)} part(s), {n_tasks} task(s)",
        "robot": rid,
        "seed": int(seed),
        "duration_s": duration_s(d, rid, thr, start, travel_um_s * 1e-6, push_um_s * 1e-6),
        "threshold_uN": thr,
        "threshold_axis": axis,
        "start_pose": {
            "x_um": _um(start[0]),
            "y_um": _um(start[1]),
            "theta_deg": round(math.degrees(start[2]), 2),
        },
        "parts": parts,
        "obstacles": obstacles,
        "tasks": tasks,
        "controller": {
            "type": "autopilot",
            "guiding": True,
            "travel_speed_um_s": travel_um_s,
            "push_speed_um_s": push_um_s,
            "max_pull_uN": 20,
        },
        "tracker": {"type": "color"},
        "camera": {"effects": "default"},
        "outputs": {"video": True, "session": False},
    }


def to_yaml(doc: dict) -> str:
    """The scenario mapping as YAML: a comment line, then one flow mapping per part, obstacle
    and task (the style of the shipped scenarios)."""
    import json

    import yaml

    def flow(v) -> str:
        if not isinstance(v, dict | list):
            return json.dumps(v)  # a YAML scalar (yaml.safe_dump adds a "..." document end)
        return yaml.safe_dump(v, default_flow_style=True, sort_keys=False, width=1000).strip()

    lines = [f"# {doc['_comment']}"]
    for k, v in doc.items():
        if k == "_comment":
            continue
        if k in ("parts", "obstacles", "tasks"):
            if not v:
                lines.append(f"{k}: []")
                continue
            lines.append(f"{k}:")
            lines += [f"  - {flow(e)}" for e in v]
        elif isinstance(v, dict):
            lines.append(f"{k}: {flow(v)}")
        else:
            lines.append(f"{k}: {flow(v)}")
    return "\n".join(lines) + "\n"


def plan_check(sc) -> str | None:
    """Whether the autopilot's planner finds, for every task in order, a push plan and a
    route to each push's start (parts placed so far at their goals, flush, grown by
    :data:`PLACEMENT_SLACK_M`; the robot where the previous push left it, backed off).
    Returns the first reason it does not, or None.
    """
    from ufsmm_sim.control.autopilot import Autopilot, AutopilotSettings
    from ufsmm_sim.control.controller import push_axis
    from ufsmm_sim.control.planner import NoRoute
    from ufsmm_sim.control.pushing import NoPush, aligned_heading, push_candidates

    settings = AutopilotSettings(threshold_N=sc.threshold_N)
    settings = replace(
        settings,
        planner=replace(settings.planner, margin_m=settings.planner.margin_m + DETECTION_SLACK_M),
    )
    ap = Autopilot.for_scenario(sc, settings)
    fp = ap.fp
    parts = {p.name: np.array(p.pose, dtype=float) for p in sc.scene.parts}
    placed: set[str] = set()

    def outlines() -> dict[str, np.ndarray]:
        # a placed part is anywhere within its placement error of its goal, at a slightly
        # different heading: later pushes must clear it by that much more
        obst = ap._obstacles(parts)
        for name in placed:
            obst[name] = cv.grow(obst[name], PLACEMENT_SLACK_M)
        return obst

    centre = fp.centre_of(sc.start_pose)
    heading = float(sc.start_pose[2])
    back = ap.s.back_off_m
    for i, t in enumerate(sc.tasks):
        ap.planner.set_obstacles(outlines())
        try:
            if t.kind == "press":
                u = push_axis(t.heading_rad)
                c = np.asarray(t.goal_m) - u * (fp.front_m + ap.s.clearance_m + 100e-6)
                ap.planner.route((*centre, heading), (*c, t.heading_rad))
                centre, heading = c - u * back, t.heading_rad
                continue
            shape = ap.shapes[t.part]
            goal = np.asarray(t.goal_m)
            pose = parts[t.part]
            for _ in range(3):  # at most two segments, then the goal
                obst = outlines()
                ap.planner.set_obstacles(obst)
                others = {k: v for k, v in obst.items() if k != t.part}
                plans = push_candidates(ap.planner, t.part, shape, pose, goal, others, ap.s.push)
                seg, why = None, ""
                for plan in plans:  # as the autopilot: the first plan it can be routed to
                    try:
                        ap.planner.route(
                            (*centre, heading),
                            (*plan[0].approach_centre(fp.front_m), plan[0].heading),
                        )
                    except NoRoute as exc:
                        why = why or str(exc)
                        continue
                    seg = plan[0]
                    break
                if seg is None:
                    raise NoRoute(why)
                th = aligned_heading(shape, float(pose[2]), seg.heading)
                pose = np.array([seg.end[0], seg.end[1], th])
                parts[t.part] = pose
                centre = seg.end_centre(fp.front_m) - seg.direction * back
                heading = seg.heading
                if seg.final:
                    placed.add(t.part)
                    break
        except (NoPush, NoRoute) as exc:
            return f"task {i + 1}: {exc}"
    return None
