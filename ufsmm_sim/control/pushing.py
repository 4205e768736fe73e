"""Push plans: which straight pushes take a part to its goal, and where the robot stands.

A push moves a part along a fixed straight *line* with the probe's flat face behind it. The
robot's drag centre then sits at ``p - u (contact + front) + n offset`` for a part centre
``p`` (``u`` the push direction, ``n`` its right normal, ``contact`` the part's extent
behind its centre along ``u``, ``front`` the probe front ahead of the drag centre, ``offset``
the robot's sideways shift from the part's centre). A segment is feasible when

* the *approach pose*, ``lead_in_m`` behind the contact pose on the line, is clear (planner
  margin), and the run-in from it to contact is clear of everything but the part;
* the robot swept along the push keeps ``push_margin_m`` from the obstacles and other parts;
* the part swept along the push overlaps nothing by more than :data:`PART_TOUCH_M` (a goal
  against an obstacle or beside a placed part is allowed to touch);
* the push is *stable*: the sideways offset is at most ``stable_fraction`` of the smaller
  half-width of the part and the probe face (in theory a flat push stays flush while the
  part's centre projects onto the face; measured in the twin, a 300 um rectangle pushed
  50 um off-centre turned 25 degrees within 0.3 mm, so offsets are kept small), and the
  face the probe meets (an edge of the part's convex hull: across an L-part's notch the
  probe rests on the corners either side) holds the centre's projection by that margin too
  (:func:`face_blocker`; the end of an L-part's shorter-reaching leg does not: pushed
  there, the part turns 36-90 degrees within 1 mm, tests/test_push_faces.py);
* the steering has room: ``max_steer_rad`` is the largest of :data:`STEER_LIMITS_RAD` at
  which the robot's sweep, turned that much either way, is still clear (the push's heading
  trim is clipped to it, so steering never leaves the checked corridor).

:func:`plan_push` tries the straight push first, with sideways offsets (a part placed in a
corner needs the robot off its centre line), then two pushes through an intermediate point
(around an obstacle, or to arrive square to a face). It never consults truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from ufsmm_sim import convex as cv
from ufsmm_sim.control.controller import heading_of, wrap
from ufsmm_sim.control.planner import Planner

PART_TOUCH_M = 3e-6
"""A part swept along its push may overlap an obstacle or another part by this much (a goal
that touches an obstacle is a valid goal; contact geometry holds it there)."""
FACE_TOL_M = 0.5e-6
"""Points of a part's outline this close to its rearmost extent along a push make up the face
the probe meets (the part is flush with the probe: the face's ends lie at the same depth to
rounding)."""
OFFSETS_M = (0.0, 15e-6, -15e-6, 30e-6, -30e-6, 50e-6, -50e-6, 75e-6, -75e-6)
"""Sideways offsets of the robot from the part's centre line tried, in order."""
STEER_LIMITS_RAD = (0.35, 0.2, 0.1, 0.05, 0.025, 0.0125)
"""Steering limits tried for a push, largest first (0.0125 rad swings the robot's far corner
by ~10 um)."""


class NoPush(Exception):
    """No feasible push plan; ``str(exc)`` says why."""


@dataclass(frozen=True)
class PartShape:
    """A part's convex outline in its own frame, centred on its area centroid (the point the
    detector reports and the pose refers to), m.

    ``turns_with_part`` is False for outlines made rotation-invariant (a disc): the part
    detector's heading (the minimum-area rectangle's, mod 90 degrees) follows squares,
    rectangles and L-parts, but jumps between the edges of a triangle, so a triangle is
    planned as its circumscribed disc (conservative by at most its circumradius minus its
    inradius, ~85 um for a 300 um triangle).
    """

    name: str
    outline: np.ndarray
    turns_with_part: bool = True

    @classmethod
    def of_spec(cls, spec) -> PartShape:
        """From a :class:`~ufsmm_sim.scene.PartSpec` (an L-part as its hull: conservative)."""
        v = cv.ccw(np.asarray(spec.outline_m(), dtype=float))
        v = v - cv.centroid(v)
        h = cv.hull(v)
        rect_like = spec.shape in ("square", "rectangle") or not cv.is_convex(v)
        if spec.shape == "disk" or not rect_like and not _is_rectangle(h):
            r = float(np.max(np.hypot(*h.T)))
            t = np.linspace(0, 2 * math.pi, 24, endpoint=False)
            # a 24-gon outside the circle (edges at distance r)
            disc = (r / math.cos(math.pi / 24)) * np.stack([np.cos(t), np.sin(t)], 1)
            return cls(spec.name, disc, turns_with_part=False)
        return cls(spec.name, h)

    def at(self, pose) -> np.ndarray:
        """Outline in the dish frame at ``pose = (x, y, theta)``."""
        return cv.transform(self.outline, pose)

    def support(self, theta: float, direction) -> float:
        """Largest extent of the outline (at orientation ``theta``) along ``direction``."""
        v = cv.transform(self.outline, (0.0, 0.0, theta))
        return float(np.max(v @ np.asarray(direction, dtype=float)))

    @cached_property
    def normal_angles(self) -> np.ndarray:
        """Angles of the outline's outward edge normals in the part frame, rad (k,);
        computed once per shape (every flush-heading query of the planner asks), read-only."""
        nrm = cv.normals(self.outline)
        angles = np.arctan2(nrm[:, 1], nrm[:, 0])
        angles.flags.writeable = False
        return angles

    @property
    def radius_m(self) -> float:
        return float(np.max(np.hypot(*self.outline.T)))

    def rear_face(self, theta: float, direction) -> tuple[float, float]:
        """The face a flat probe pushing along ``direction`` (unit, dish frame) meets, the
        part at ``theta`` flush with the probe: its extent ``(a, b)`` along the push's right
        normal, relative to the centre, m (the outline's points within :data:`FACE_TOL_M`
        of its rearmost extent). The outline is the hull: across an L-part's notch the probe
        rests on the two corners either side, a contact as wide as the hull's edge."""
        v = cv.transform(self.outline, (0, 0, theta))
        u = np.asarray(direction, dtype=float)
        s = v @ u
        t = v[s <= s.min() + FACE_TOL_M] @ np.array([u[1], -u[0]])
        return float(t.min()), float(t.max())


def _is_rectangle(h: np.ndarray) -> bool:
    if len(h) != 4:
        return False
    e = np.roll(h, -1, 0) - h
    dots = np.sum(e * np.roll(e, -1, 0), 1)
    return bool(np.all(np.abs(dots) < 1e-9 * np.max(np.sum(e * e, 1))))


@dataclass(frozen=True)
class PushSettings:
    """Geometry of a push (SI)."""

    lead_in_m: tuple[float, ...] = (450e-6, 300e-6, 200e-6)
    """Gap between the probe front and the part at the approach pose (first clear one)."""
    push_margin_m: float = 20e-6
    stable_fraction: float = 0.25
    via_distances_m: tuple[float, ...] = (0.1e-3, 0.2e-3, 0.5e-3, 0.9e-3, 1.4e-3)
    """Distances of the intermediate points from the goal (on 16 rays). The short ones
    square up a part that ended near a goal beside a face at a slant (a slip, a diagonal
    re-plan): pushed diagonally into a dock its corner jams tens of um short, and the
    robot cannot stand between the part and the dock to push it back out."""
    via_directions: int = 16
    min_push_m: float = 150e-6
    """Shortest push to an intermediate point (a shorter one ends within its own end
    tolerance before it starts)."""


@dataclass(frozen=True)
class PushSegment:
    """One straight push of part ``part`` from ``start`` to ``end`` (part centre, dish frame).

    Attributes
    ----------
    contact_m : float
        The part's extent behind its centre along the push.
    offset_m : float
        The robot's sideways shift from the part's centre line (+: to its right).
    lead_in_m : float
        Probe-to-part gap at the approach pose.
    final : bool
        Whether ``end`` is the task's goal (else an intermediate point).
    max_steer_rad : float
        Largest heading trim either side of the line the corridor was checked for.
    """

    part: str
    start: np.ndarray
    end: np.ndarray
    contact_m: float
    offset_m: float
    lead_in_m: float
    final: bool
    max_steer_rad: float = 0.0
    contact_end_m: float | None = None
    """The part's extent behind its centre once pushed flush (None: ``contact_m``): where
    the robot stands at the end of the push."""

    @property
    def direction(self) -> np.ndarray:
        d = self.end - self.start
        return d / max(float(np.hypot(*d)), 1e-12)

    @property
    def normal(self) -> np.ndarray:
        u = self.direction
        return np.array([u[1], -u[0]])

    @property
    def heading(self) -> float:
        return heading_of(self.direction)

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.end - self.start)))

    def centre_at(self, part_xy, front_m: float) -> np.ndarray:
        """Drag-centre position with the probe touching the part at ``part_xy``."""
        u, n = self.direction, self.normal
        return np.asarray(part_xy, dtype=float) - u * (self.contact_m + front_m) + n * self.offset_m

    def end_centre(self, front_m: float) -> np.ndarray:
        """Drag-centre position at the end of the push (the part flush on the probe)."""
        c = self.contact_m if self.contact_end_m is None else self.contact_end_m
        u, n = self.direction, self.normal
        return self.end - u * (c + front_m) + n * self.offset_m

    def approach_centre(self, front_m: float) -> np.ndarray:
        """Drag centre of the approach pose (``lead_in_m`` behind contact on the line)."""
        return self.centre_at(self.start, front_m) - self.direction * self.lead_in_m


def max_offset(
    shape: PartShape, theta: float, heading: float, probe_half_width: float, fraction: float
) -> float:
    """Largest stable sideways offset for a push at ``heading`` (see the module docstring)."""
    u = np.array([-math.sin(heading), math.cos(heading)])
    n = np.array([u[1], -u[0]])
    half = min(shape.support(theta, n), shape.support(theta, -n))
    return max(0.0, fraction * min(half, probe_half_width))


def face_blocker(
    shape: PartShape,
    theta: float,
    direction,
    offset_m: float,
    probe_half_width: float,
    fraction: float,
) -> str | None:
    """Why a flat push along ``direction`` with the probe ``offset_m`` right of the part's
    centre line is not stable on the face it meets (None if it is).

    The face the probe meets (the part at its flush heading ``theta``,
    :meth:`PartShape.rear_face`) and the probe's own face overlap in a contact segment; a
    quasi-static push stays flush only while the centre's projection lies inside it (else
    the part turns about the contact's end until another face lies flush), here by
    ``fraction`` of the smaller half-width of the two faces (the margin :func:`max_offset`
    keeps). A rectangle's faces are whole sides, so only the offset rule can fail it; an
    L-part's hull has a face that does not hold its centre (the end of its short leg).
    Found on the generated layouts that failed (issue 13): each of the parts that ended
    48-118 um off its planned line had been pushed on such a face (contact segments from 18
    to 100 um, 7 to 111 um and -88 to -12 um of the centre line, none holding it): it turned
    and slid along the probe. Before, the planner turned every non-convex part flush at a
    multiple of 90 degrees, as a rectangle.
    """
    if not shape.turns_with_part:
        return None
    a, b = shape.rear_face(theta, direction)
    lo, hi = max(a, offset_m - probe_half_width), min(b, offset_m + probe_half_width)
    m = fraction * min(0.5 * (b - a), probe_half_width)
    if lo > -m or hi < m:
        return (
            f"the probe would meet a face of the part at {a * 1e6:.0f} to {b * 1e6:.0f} um of "
            f"its centre line (it must hold the centre by {m * 1e6:.0f} um)"
        )
    return None


def steer_room(planner: Planner, seg: PushSegment, margin: float) -> float:
    """The largest of :data:`STEER_LIMITS_RAD` for which the push sweep turned that much
    either way keeps ``margin`` (0 if none does)."""
    fp = planner.footprint
    c0 = seg.centre_at(seg.start, fp.front_m)
    c1 = seg.end_centre(fp.front_m)
    for d in STEER_LIMITS_RAD:
        if all(
            planner.leg_blocker(c0, c1, seg.heading + sd, margin=margin, ignore=(seg.part,)) is None
            for sd in (-d, d)
        ):
            return d
    return 0.0


def part_sweep_blocker(
    planner: Planner,
    shape: PartShape,
    pose,
    end,
    heading: float,
    others: dict[str, np.ndarray],
) -> str | None:
    """Why the part cannot be swept from ``pose`` to ``end`` by a push at ``heading`` (it
    would run into one of ``others`` or leave the view), or None; the robot aside."""
    theta = float(pose[2])
    end_outline = shape.at((end[0], end[1], aligned_heading(shape, theta, heading)))
    swept = cv.hull(np.concatenate([shape.at((pose[0], pose[1], theta)), end_outline]))
    for name, poly in others.items():
        if cv.overlap(swept, poly, -PART_TOUCH_M):
            return f"the part would run into {name}"
    if planner.outside_view([end_outline]):
        return "the part would leave the camera view"
    return None


def segment_blocker(
    planner: Planner,
    seg: PushSegment,
    shape: PartShape,
    theta: float,
    others: dict[str, np.ndarray],
    settings: PushSettings,
) -> str | None:
    """Why ``seg`` is not feasible (see the module docstring), or None.

    ``planner`` holds every obstacle and part (the pushed one under its own name, which is
    ignored where the robot meets it on purpose); ``others`` are the polygons the pushed
    part may not sweep into (obstacles and the other parts).
    """
    why = part_sweep_blocker(planner, shape, (*seg.start, theta), seg.end, seg.heading, others)
    return why or _robot_blocker(planner, seg, settings)


def _robot_blocker(planner: Planner, seg: PushSegment, settings: PushSettings) -> str | None:
    """The robot's part of :func:`segment_blocker`: the push sweep, the run-in, the approach
    pose (cheapest and most often decisive first)."""
    fp = planner.footprint
    th = seg.heading
    me = (seg.part,)
    c0 = seg.centre_at(seg.start, fp.front_m)
    c1 = seg.end_centre(fp.front_m)
    hit = planner.leg_blocker(c0, c1, th, margin=settings.push_margin_m, ignore=me)
    if hit is not None:
        return f"the robot would hit {hit} while pushing"
    a = seg.approach_centre(fp.front_m)
    hit = planner.leg_blocker(a, c0, th, margin=settings.push_margin_m, ignore=me)
    if hit is not None:
        return f"the run-in to the part is blocked by {hit}"
    hit = planner.pose_blocker(a, th)
    if hit is not None:
        return f"the approach pose behind it is blocked by {hit}"
    return None


def aligned_heading(shape: PartShape, theta: float, push_heading: float) -> float:
    """The part's heading once a flat probe face has pushed it flush: the outline's edge whose
    outward normal lies nearest the push's backward direction turns until it lies flat on
    the probe (the turn is within half the angle between neighbouring edges: +-45 degrees
    for a rectangle, the push heading plus the multiple of 90 degrees nearest ``theta``);
    a rotation-invariant outline keeps ``theta``. Whether that face holds the part is
    :func:`face_blocker`'s question."""
    if not shape.turns_with_part:
        return theta
    back = push_heading - math.pi / 2  # angle of -u, u = (-sin h, cos h)
    turns = [wrap(back - a - theta) for a in shape.normal_angles]
    return theta + min(turns, key=abs)


def straight_candidates(
    planner: Planner,
    part: str,
    shape: PartShape,
    pose,
    end,
    final: bool,
    others: dict[str, np.ndarray],
    settings: PushSettings,
    limit: int = 4,
    end_slack_m: float = 0.0,
) -> tuple[list[PushSegment], str]:
    """Up to ``limit`` feasible straight pushes of ``part`` from ``pose`` to ``end``, in
    order of preference (twice the push margin before the margin itself, small offsets
    before large ones, long lead-ins before short), and the reason the centred push fails
    when none is feasible.

    A final push (``final``) whose part would touch something before ``end`` ends where it
    first touches, if that is within ``end_slack_m`` of ``end`` (:func:`_cut_end`)."""
    start = np.asarray(pose[:2], dtype=float)
    end = np.asarray(end, dtype=float)
    if np.hypot(*(end - start)) < 1e-6:
        return [], "already there"
    u = (end - start) / np.hypot(*(end - start))
    th = heading_of(u)
    contact = shape.support(float(pose[2]), -u)
    contact_end = shape.support(aligned_heading(shape, float(pose[2]), th), -u)
    lim = max_offset(
        shape, float(pose[2]), th, planner.footprint.probe_half_width_m, settings.stable_fraction
    )
    why = part_sweep_blocker(planner, shape, pose, end, th, others)
    if why is not None and final and end_slack_m > 0:
        cut = _cut_end(planner, shape, pose, end, th, others, end_slack_m)
        if cut is not None:
            end, why = cut, None
    if why is not None:
        return [], why  # no offset or lead-in changes where the part goes
    first_reason = ""
    theta_end = aligned_heading(shape, float(pose[2]), th)
    probe_half = planner.footprint.probe_half_width_m
    offsets = []
    for off in OFFSETS_M:
        if abs(off) > lim + 1e-12:
            continue
        why = face_blocker(shape, theta_end, u, off, probe_half, settings.stable_fraction)
        if why is None:
            offsets.append(off)
        first_reason = first_reason or why
    if not offsets:
        return [], first_reason
    first_reason = ""
    found: list[PushSegment] = []
    seen = set()
    # prefer twice the push margin (a corner placement then takes the offset that leaves
    # room), then accept the margin itself
    for margin in (2 * settings.push_margin_m, settings.push_margin_m):
        s = replace(settings, push_margin_m=margin)
        for off in offsets:
            for lead in settings.lead_in_m:
                if (off, lead) in seen:
                    continue
                seg = PushSegment(
                    part, start, end, contact, off, lead, final, contact_end_m=contact_end
                )
                why = _robot_blocker(planner, seg, s)
                if why is None:
                    seen.add((off, lead))
                    room = steer_room(planner, seg, 0.25 * settings.push_margin_m)
                    found.append(replace(seg, max_steer_rad=room))
                    if len(found) >= limit:
                        return found, ""
                    continue
                if not first_reason and margin == settings.push_margin_m:
                    first_reason = why
                if "while pushing" in why:
                    break  # the push sweep does not depend on the lead-in
    return found, first_reason


def _cut_end(
    planner: Planner,
    shape: PartShape,
    pose,
    end: np.ndarray,
    heading: float,
    others: dict[str, np.ndarray],
    slack_m: float,
) -> np.ndarray | None:
    """Where a push of the part towards ``end`` first makes it touch one of ``others``, if
    that is within ``slack_m`` of ``end`` (else None).

    A part pushed at a slant into a goal beside a face (a dock, a placed part) turns flush
    with the probe, so at the goal its corner would cross the face by a few um: on the rig
    it stops there, short of the goal by about that much. A re-planned push after a slip
    (the part 50 um off the line, 20 degrees turned) is such a slant; refusing it left the
    part 300 um from a dock goal with no plan (transport, 7 of 10 seeds). Found by bisection
    along the line (the sweep only grows with the push length)."""
    start = np.asarray(pose[:2], dtype=float)
    L = float(np.hypot(*(end - start)))
    lo = max(0.0, L - slack_m)
    if part_sweep_blocker(planner, shape, pose, start + (end - start) * (lo / L), heading, others):
        return None
    hi = L
    for _ in range(12):  # slack / 4096: sub-um
        mid = 0.5 * (lo + hi)
        q = start + (end - start) * (mid / L)
        if part_sweep_blocker(planner, shape, pose, q, heading, others) is None:
            lo = mid
        else:
            hi = mid
    return start + (end - start) * (lo / L)


def straight_segments(
    planner: Planner,
    part: str,
    shape: PartShape,
    pose,
    end,
    final: bool,
    others: dict[str, np.ndarray],
    settings: PushSettings,
    end_slack_m: float = 0.0,
) -> tuple[PushSegment | None, str]:
    """The preferred feasible straight push (see :func:`straight_candidates`), or
    ``(None, reason of the centred push)``."""
    found, why = straight_candidates(
        planner, part, shape, pose, end, final, others, settings, 1, end_slack_m
    )
    return (found[0], "") if found else (None, why)


def push_candidates(
    planner: Planner,
    part: str,
    shape: PartShape,
    pose,
    goal,
    others: dict[str, np.ndarray],
    settings: PushSettings | None = None,
    limit: int = 6,
    end_slack_m: float = 0.0,
) -> list[list[PushSegment]]:
    """Up to ``limit`` push plans taking ``part`` (detected at ``pose``) to ``goal``, best
    first: straight pushes (different offsets and lead-ins: different approach poses, for
    when the robot cannot be routed to the first), then two pushes through the nearest
    feasible intermediate points.

    ``planner`` must hold the obstacles and every part (this one included, under ``part``).
    A final push may end up to ``end_slack_m`` short of ``goal`` where the part first
    touches something there (the autopilot passes half the task's tolerance).

    Raises
    ------
    NoPush
        With the reason the straight push fails and that no two-push plan was found.
    """
    s = settings or PushSettings()
    goal = np.asarray(goal, dtype=float)
    straight, why = straight_candidates(
        planner, part, shape, pose, goal, True, others, s, limit, end_slack_m
    )
    plans: list[list[PushSegment]] = [[seg] for seg in straight]
    if len(plans) >= limit:
        return plans
    p = np.asarray(pose[:2], dtype=float)
    vias = []
    angles = [2 * math.pi * k / s.via_directions for k in range(s.via_directions)]
    for a in (*angles, *_face_directions(shape, goal, others)):
        w = np.array([math.cos(a), math.sin(a)])
        for d in s.via_distances_m:
            q = goal - d * w
            vias.append((float(np.hypot(*(q - p)) + d), q))
    vias.sort(key=lambda t: t[0])
    for _, q in vias:
        if len(plans) >= limit or (plans and len(plans) >= 2 and not straight):
            break
        if np.hypot(*(q - p)) < s.min_push_m or planner.outside_view([shape.at((*q, pose[2]))]):
            continue
        # cheap part-only checks of both pushes before any robot check
        h1, h2 = heading_of(q - p), heading_of(goal - q)
        if part_sweep_blocker(planner, shape, pose, q, h1, others) is not None:
            continue
        q_pose = (q[0], q[1], aligned_heading(shape, float(pose[2]), h1))
        if part_sweep_blocker(planner, shape, q_pose, goal, h2, others) is not None and (
            _cut_end(planner, shape, q_pose, goal, h2, others, end_slack_m) is None
        ):
            continue
        first, _ = straight_segments(planner, part, shape, pose, q, False, others, s)
        if first is None:
            continue
        # the second push starts with the part at q: the planner sees it there
        saved = planner.obstacles
        moved = {o.name: o.poly for o in saved if o.name != part}
        moved[part] = shape.at(q_pose)
        planner.set_obstacles(moved)
        try:
            second, _ = straight_segments(
                planner, part, shape, q_pose, goal, True, others, s, end_slack_m
            )
        finally:
            planner.obstacles = saved
        if second is not None:
            plans.append([first, second])
        if straight and len(plans) >= len(straight) + 2:
            break  # two fall-back plans through intermediate points are enough
    if not plans:
        raise NoPush(f"no straight push reaches the goal ({why}) and no two-push plan was found")
    return plans


def _face_directions(shape: PartShape, goal, others: dict[str, np.ndarray]) -> list[float]:
    """Directions (rad) of a final push square onto each face the part touches at its goal:
    minus the outward normal of every edge of ``others`` that faces the goal within the
    part's radius plus :data:`FACE_REACH_M`.

    A goal against a face (a dock, an obstacle, a placed part) is reached flush only by a
    push square to it: the pushed part lies flush on the probe, so its front side is then
    parallel to the face. The 16 uniform rays of the intermediate points are up to 11 degrees
    off any given face, which at a 290 um square's corner is ~14 um into it: refused, and
    the part, 100 um from such a goal after a push that ended off its line, had no plan
    (generated layout against_obstacle 801)."""
    g = np.asarray(goal, dtype=float)
    reach = shape.radius_m + FACE_REACH_M
    out = []
    for poly in others.values():
        poly = cv.ccw(poly)
        nrm = cv.normals(poly)
        for a, n in zip(poly, nrm, strict=True):
            gap = float((g - a) @ n)  # the goal's distance outside this edge's line
            if 0.0 <= gap <= reach and cv.point_distance(poly, g) <= reach:
                out.append(math.atan2(-n[1], -n[0]))
    return out


FACE_REACH_M = 20e-6
"""A face within the part's radius plus this of its goal counts as one the goal lies against
(:func:`_face_directions`)."""

CONTINUE_ALLOWANCE_M = 15e-6
"""Most the continued part's sweep may overlap others beyond :data:`PART_TOUCH_M` (its miss,
up to this; :func:`continuation_segment`)."""

CONTINUE_MAX_MISS_M = 30e-6
"""Largest sideways miss of the planned second line (the part's centre off it after the first
push) that :func:`continuation_segment` accepts (a larger miss is left to a fresh plan). The
stable-offset check bounds it too (the probe's place beside the part moves by the miss): a
quarter of the smaller half-width of part and probe, 19-28 um for the generator's parts. It
was 15 um (the sweep's allowance grew with the miss; now it stops at 15 um and the end the
part reaches if it keeps its miss is checked too): a square pushed to
an intermediate point 0.1 mm off a block ended 24 um off the second line, the fresh plans
(re-aimed at the goal, or away from the block with the robot between part and block) were
all refused, and the task failed 107 um from its goal (generated against_obstacle 801)."""


def continuation_segment(
    planner: Planner,
    planned: PushSegment,
    shape: PartShape,
    pose,
    others: dict[str, np.ndarray],
    settings: PushSettings,
) -> tuple[PushSegment | None, str]:
    """The planned second push of a two-push plan, continued from where the first push really
    left the part (``pose``, detected), or ``(None, why not)``.

    A push to an intermediate point ends a few um off it (measured on the failing layouts:
    15-17 um in all, 8 um sideways of the second line). Planning afresh from there re-aims the
    push at the goal, a few degrees off the planned heading; where the goal lies against a face
    (a dock, a placed part) the slanted push meets the face well before the goal, and where the
    corridor was tight the turned robot (its far corner swings ~1 mm x the angle) comes within
    the margin of a neighbour, so the re-plan was refused and the task failed although the
    planned line was still clear. The continuation keeps the planned *line*, its end and the
    robot's planned place on it: it starts at the part's projection on the line, the robot
    stands (and is checked) exactly where the plan put it, and the part sits ``d`` (its
    sideways miss) off the probe's planned place on its face (the push's steer brings it back
    onto the line; ``d`` stays inside the push's slip dead band). The part's sweep is checked
    from its detected outline to both ends it may reach, the planned end and the end ``d``
    beside it (the steer failing to bring it back), and everything between (their hull): it
    may overlap others by :data:`PART_TOUCH_M` plus ``d`` (at most
    :data:`CONTINUE_ALLOWANCE_M`: the detected start lies ``d`` off the planned sweep, and a
    slanted planned end already touches); the robot keeps the full ``push_margin_m`` along
    the push and the run-in, the approach pose the planner's margin. A miss above
    :data:`CONTINUE_MAX_MISS_M`, a part already at the line's end, or a probe-to-part offset
    past the stable limit is refused.
    """
    p = np.asarray(pose[:2], dtype=float)
    theta = float(pose[2])
    u, n = planned.direction, planned.normal
    along = float((p - planned.start) @ u)
    miss = float((p - planned.start) @ n)
    if abs(miss) > CONTINUE_MAX_MISS_M:
        return None, (
            f"the part is {abs(miss) * 1e6:.0f} um off the planned line (at most "
            f"{CONTINUE_MAX_MISS_M * 1e6:.0f} um)"
        )
    if along > planned.length_m - settings.min_push_m / 10:
        return None, "the part is already at the end of the planned line"
    start = planned.start + u * along
    contact = shape.support(theta, -u)
    # the probe's place relative to the part: the planned offset minus the part's miss
    rel = planned.offset_m - miss
    lim = max_offset(
        shape,
        theta,
        planned.heading,
        planner.footprint.probe_half_width_m,
        settings.stable_fraction,
    )
    if abs(rel) > max(lim, abs(planned.offset_m)) + 1e-12:
        return None, (
            f"the probe would push the part {abs(rel) * 1e6:.0f} um off-centre (stable up "
            f"to {lim * 1e6:.0f} um)"
        )
    theta_end = aligned_heading(shape, theta, planned.heading)
    why = face_blocker(
        shape,
        theta_end,
        u,
        rel,
        planner.footprint.probe_half_width_m,
        settings.stable_fraction,
    )
    if why is not None:
        return None, why
    # the part ends on the planned line if the steer brings it back, else up to its miss
    # beside it: the sweep from where it is to either end (and between: the hull)
    end_outline = shape.at((planned.end[0], planned.end[1], theta_end))
    shifted = shape.at((*(planned.end + n * miss), theta_end))
    swept = cv.hull(np.concatenate([shape.at((p[0], p[1], theta)), end_outline, shifted]))
    allow = PART_TOUCH_M + min(abs(miss), CONTINUE_ALLOWANCE_M)
    for name, poly in others.items():
        if cv.overlap(swept, poly, -allow):
            return None, f"the part would run into {name}"
    why = "no lead-in"
    for lead in dict.fromkeys((planned.lead_in_m, *settings.lead_in_m)):
        seg = replace(planned, start=start, contact_m=contact, lead_in_m=lead)
        why = _robot_blocker(planner, seg, settings)
        if why is None:
            room = steer_room(planner, seg, 0.25 * settings.push_margin_m)
            return replace(seg, max_steer_rad=min(room, planned.max_steer_rad)), ""
        if "while pushing" in why:
            break
    return None, why


def plan_push(
    planner: Planner,
    part: str,
    shape: PartShape,
    pose,
    goal,
    others: dict[str, np.ndarray],
    settings: PushSettings | None = None,
) -> list[PushSegment]:
    """The preferred push plan of :func:`push_candidates` (one straight push if one is
    feasible, else two through the nearest feasible intermediate point).

    Raises
    ------
    NoPush
        With the reason the straight push fails and that no two-push plan was found.
    """
    return push_candidates(planner, part, shape, pose, goal, others, settings, limit=1)[0]
