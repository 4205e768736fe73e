"""Routing in the robot's configuration space (x, y, heading) among parts and obstacles.

The robot can only be pulled along its long axis (a soft magnet follows the field axis), so
it travels in straight *legs* driven forwards (probe first) or backwards at the heading of
the leg, and changes heading by turning on the spot about its drag centre (the footprint
centroid, where the film drag acts). A route is a list of :class:`Leg` s; between legs, and
at the end, the robot turns in place.

The model is exact where it matters and conservative elsewhere:

* **The robot** is its real outline as convex pieces (:class:`Footprint`): the frame with the
  spring window (parts must never enter it) as one rectangle, and the probe's stem and
  end-effector boxes, all relative to the drag centre. Nothing is a disc.
* **Obstacles** are convex polygons in the dish frame: fixed obstacles' boxes and the parts'
  convex outlines (an L-part's hull), at their detected poses.
* **A leg is clear** when every piece, swept along it (the hull of the piece at both ends,
  exact for a translation), keeps ``margin`` from every obstacle (separating axes, see
  :mod:`ufsmm_sim.convex`) and the outline stays inside the camera's view.
* **A turn is clear** when the pieces at headings sampled every :data:`TURN_SAMPLE_RAD` along
  the shorter arc keep ``margin + R * step / 2`` (``R`` the footprint's largest distance from
  the drag centre: no point of the robot moves further than that between two samples). The
  arc checked is the shorter one *from the planned heading*; :meth:`Route.planned_turns`
  gives each one signed, and the autopilot drives it that way (:func:`turn_waypoint`), not
  the short way from wherever the robot's heading is when the turn starts.
* **A start within the margin** of something (after a push, beside the part or a placed
  neighbour) may leave it along its heading without touching it (or going deeper into what
  it touches), but not turn. When that finds no route, a first turn under the same rule
  (and the margin from everything else) is allowed, followed by a straight exit at any
  lattice heading: the way out from beside a part whose edge the heading's exits all graze.

Search: a lattice over (cell, heading bin) (cells of ``cell_m``, ``n_headings`` bins), with
moves forwards and backwards along the bin's heading and turns of one bin, whose free cells
are computed exactly per (obstacle, piece, heading) as an intersection of separating-axis
slabs (a cell centre ``c`` is blocked by obstacle ``O`` and piece ``P`` at heading
``theta`` iff every axis of ``O`` and of ``P(theta)`` sees their projections overlap), solved
with Dijkstra (:func:`scipy.sparse.csgraph.dijkstra`). The lattice path is then shortened to
the fewest straight legs that pass the exact checks above (any angle), and the result is
verified leg by leg and turn by turn before it is returned. So a gap the robot fits through
heading-on is used (tested with a corridor of robot width + 2 x 35 um), and a narrower one is
refused here, at planning time, with a reason.

All lengths SI (m), angles rad. Poses here are *drag-centre* poses ``(cx, cy, theta)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim import convex as cv
from ufsmm_sim.control.controller import heading_of, push_axis, wrap

TURN_SAMPLE_RAD = math.radians(3.0)
"""Heading step at which a turn in place is checked."""
TURN_WAYPOINT_RAD = math.radians(60.0)
"""Largest heading step :func:`turn_waypoint` commands ahead of the robot (below 90 degrees:
the actuator turns the short way to a commanded heading, so a step under half a turn fixes
the direction)."""
TURN_OVERSHOOT_RAD = math.radians(45.0)
"""A robot this far past a turn's end is brought back the short way (not sent round again)."""
TURN_ROOM_STEP_RAD = math.radians(1.0)
"""Heading step of :meth:`Planner.turn_room` (a full circle at once, for the lattice's
connections to the exact start and goal: 7 um of sampling allowance at the far corner)."""


class NoRoute(Exception):
    """No clear route; ``str(exc)`` says why (what blocks, where)."""


def turn_waypoint(theta: float, target: float, turn: float) -> float:
    """The heading to command (rad) so that a robot at heading ``theta`` turns to ``target``
    along the arc the planner checked, whose signed length from the planned start was
    ``turn`` (:meth:`Route.planned_turns`).

    The actuator turns the short way from the tracked heading to the commanded one, so a
    planned turn of nearly 180 degrees started a few degrees off the planned heading would
    otherwise sweep the other half circle, which nobody checked (measured, square layout
    seed 943: a planned -173 degree turn started 9 degrees off went +178 degrees and swung
    the robot's outline out of the camera's view). The command leads the robot by at most
    :data:`TURN_WAYPOINT_RAD` in the planned direction; within that of the target, or up to
    :data:`TURN_OVERSHOOT_RAD` past it, it is the target itself.
    """
    if turn == 0.0:
        return float(target)
    sign = 1.0 if turn > 0 else -1.0
    r = (sign * (target - theta)) % (2 * math.pi)  # still to turn the planned way, [0, 2 pi)
    if r <= TURN_WAYPOINT_RAD or r >= 2 * math.pi - TURN_OVERSHOOT_RAD:
        return float(target)
    return float(theta + sign * TURN_WAYPOINT_RAD)


@dataclass(frozen=True)
class Footprint:
    """The robot's outline as convex pieces in the robot frame *relative to its drag centre*
    (heading 0: push axis +y), SI.

    Attributes
    ----------
    pieces : tuple of ndarray, each (k, 2)
        Convex polygons, counter-clockwise.
    names : tuple of str
        What each piece is (``body``, ``probe_stem``, ...).
    drag_centre_m : ndarray, shape (2,)
        The drag centre in the robot frame (robot origin -> drag centre).
    front_m : float
        Probe front (y, undeflected) relative to the drag centre.
    probe_half_width_m : float
        Half width of the probe's contact face.
    radius_m : float
        Largest distance of any outline point from the drag centre (turn sweep).
    """

    pieces: tuple[np.ndarray, ...]
    normals: tuple[np.ndarray, ...]
    names: tuple[str, ...]
    drag_centre_m: np.ndarray
    front_m: float
    probe_half_width_m: float
    radius_m: float

    @classmethod
    def of_robot(cls, robot) -> Footprint:
        """From the robot's geometry (:func:`ufsmm_sim.geometry.robot_shape`): the frame's
        boxes (rear plate, rails) and everything between them (spring window, Ni body,
        probe disc) as one rectangle, and each probe box (stem, bar or fork prongs)."""
        from ufsmm_sim.geometry import robot_shape

        shape = robot_shape(robot)
        dc = np.asarray(shape.drag_centre_m, dtype=float)
        body = cv.hull(np.concatenate([b.corners_xy() for b in shape.frame]))
        pieces, names = [body - dc], ["body"]
        for b in shape.probe:
            pieces.append(cv.ccw(b.corners_xy()) - dc)
            names.append(b.name)
        eff = robot.geometry.end_effectors[robot.end_effector]
        r = max(float(np.max(np.hypot(*p.T))) for p in pieces)
        return cls(
            pieces=tuple(pieces),
            normals=tuple(cv.normals(p) for p in pieces),
            names=tuple(names),
            drag_centre_m=dc,
            front_m=float(shape.probe_front_m - dc[1]),
            probe_half_width_m=float(eff["width_um"]) / 2,
            radius_m=r,
        )

    def at(self, centre, theta: float) -> list[np.ndarray]:
        """The pieces in the dish frame with the drag centre at ``centre``, heading ``theta``."""
        pose = (float(centre[0]), float(centre[1]), float(theta))
        return [cv.transform(p, pose) for p in self.pieces]

    def centre_of(self, pose) -> np.ndarray:
        """Drag-centre position (2,) of a robot-origin pose ``(x, y, theta)``."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        d = self.drag_centre_m
        return np.array([pose[0] + c * d[0] - s * d[1], pose[1] + s * d[0] + c * d[1]])

    def origin_of(self, centre, theta: float) -> np.ndarray:
        """Robot-origin position (2,) for a drag centre at ``centre`` and heading ``theta``."""
        c, s = math.cos(theta), math.sin(theta)
        d = self.drag_centre_m
        return np.array([centre[0] - (c * d[0] - s * d[1]), centre[1] - (s * d[0] + c * d[1])])


@dataclass(frozen=True)
class Leg:
    """One straight leg of the drag centre from ``start`` to ``end`` at ``heading``, driven
    backwards (motion along minus the push axis) when ``reverse``."""

    start: np.ndarray
    end: np.ndarray
    heading: float
    reverse: bool = False

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.end - self.start)))


@dataclass
class Route:
    """Legs from the start pose to the goal pose; the robot ends turning to ``final_heading``."""

    legs: list[Leg]
    final_heading: float
    searched: bool = False
    """Whether the lattice search was needed (no direct route)."""
    start_heading: float | None = None
    """The heading the route was planned from (its first turn starts there)."""

    @property
    def length_m(self) -> float:
        return sum(leg.length_m for leg in self.legs)

    def planned_turns(self) -> list[float]:
        """The signed turn in place (rad) the planner checked before each leg and, last, to
        ``final_heading``: the shorter arc from the previous planned heading (length
        ``len(legs) + 1``; the first is 0 when ``start_heading`` is unknown). A turn near half
        a circle must be driven the way it was checked (:func:`turn_waypoint`): the robot,
        a few degrees off its planned heading, would otherwise take the other, unchecked arc."""
        heads = [leg.heading for leg in self.legs] + [self.final_heading]
        out, prev = [], self.start_heading
        for h in heads:
            out.append(0.0 if prev is None else wrap(h - prev))
            prev = h
        return out


@dataclass(frozen=True)
class PlannerSettings:
    """Margins and lattice of the planner (SI).

    Attributes
    ----------
    margin_m : float
        Clearance kept from every obstacle along legs and turns (covers tracking and
        path-following errors).
    lattice_extra_m : float
        Extra clearance on the lattice (so its cell-rounded paths pass the exact checks).
    view_margin_m : float
        The robot's outline stays this far inside the camera's view.
    cell_m : float
        Lattice cell.
    n_headings : int
        Heading bins of the lattice.
    turn_cost_m_per_rad : float
        Cost of turning, as an equivalent length per radian.
    reverse_cost : float
        Cost factor of driving backwards.
    """

    margin_m: float = 40e-6
    lattice_extra_m: float = 15e-6
    view_margin_m: float = 100e-6
    cell_m: float = 50e-6
    n_headings: int = 32
    turn_cost_m_per_rad: float = 0.3e-3
    reverse_cost: float = 1.3


@dataclass
class _Obstacle:
    name: str
    poly: np.ndarray
    centre: np.ndarray
    radius: float
    normals: np.ndarray


def _separations(verts, norms, sweep, o: _Obstacle) -> np.ndarray:
    """Separating-axis gaps (B,) between B convex pieces ``verts`` (B, V, 2) with outward
    normals ``norms`` (B, V, 2), each swept along ``sweep`` (B, 2) (the Minkowski sum with
    the segment [0, sweep]; zeros for none), and the obstacle ``o``: the largest gap over
    the axes of both and the sweep's normal (> 0 disjoint; see :mod:`ufsmm_sim.convex`)."""
    B = len(verts)
    n_d = np.stack([sweep[:, 1], -sweep[:, 0]], 1)
    ln = np.hypot(n_d[:, 0], n_d[:, 1])
    n_d = np.where(ln[:, None] > 0, n_d / np.where(ln > 0, ln, 1.0)[:, None], norms[:, 0])
    axes = np.concatenate(
        [np.broadcast_to(o.normals, (B, len(o.normals), 2)), norms, n_d[:, None, :]], 1
    )  # (B, A, 2)
    at = axes.transpose(0, 2, 1)
    pp = np.matmul(verts, at)  # (B, V, A)
    po = np.matmul(o.poly, at)  # (B, m, A)
    dw = np.einsum("bd,bad->ba", sweep, axes)
    p_lo = pp.min(1) + np.minimum(dw, 0.0)
    p_hi = pp.max(1) + np.maximum(dw, 0.0)
    gap = np.maximum(po.min(1) - p_hi, p_lo - po.max(1))
    return gap.max(1)


@dataclass
class Planner:
    """Routes for one robot among a set of convex obstacles inside the camera's view.

    Parameters
    ----------
    footprint : Footprint
    view_m : ((x0, x1), (y0, y1))
        The camera's view at the dish, m (the outline stays ``view_margin_m`` inside).
    settings : PlannerSettings
    """

    footprint: Footprint
    view_m: tuple[tuple[float, float], tuple[float, float]]
    settings: PlannerSettings = field(default_factory=PlannerSettings)
    obstacles: list[_Obstacle] = field(default_factory=list)

    def set_obstacles(self, polygons: dict[str, np.ndarray]) -> None:
        """Replace the obstacles: name -> convex polygon (k, 2), dish frame."""
        self.obstacles = []
        for name, poly in polygons.items():
            p = cv.hull(poly)
            c, r = cv.bounding_circle(p)
            self.obstacles.append(_Obstacle(name, p, c, r, cv.normals(p)))

    # ---------------------------------------------------------------------- exact checks
    def _near(self, centre, reach: float, ignore) -> list[_Obstacle]:
        return [
            o
            for o in self.obstacles
            if o.name not in ignore and np.hypot(*(o.centre - centre)) < o.radius + reach
        ]

    def outside_view(self, polys) -> bool:
        (x0, x1), (y0, y1) = self.view_m
        m = self.settings.view_margin_m
        for p in polys:
            if (
                p[:, 0].min() < x0 + m
                or p[:, 0].max() > x1 - m
                or p[:, 1].min() < y0 + m
                or p[:, 1].max() > y1 - m
            ):
                return True
        return False

    def _batch_blocker(self, centres, thetas, margin: float, ignore, sweep=None) -> str | None:
        """The first obstacle (or the view's edge) that the robot at drag centres
        ``centres`` (B, 2), headings ``thetas`` (B,), optionally swept by ``sweep`` (B, 2),
        comes within ``margin`` of; None if clear. Vectorised over the batch."""
        centres = np.asarray(centres, dtype=float).reshape(-1, 2)
        thetas = np.asarray(thetas, dtype=float).reshape(-1)
        B = len(centres)
        sweep = np.zeros((B, 2)) if sweep is None else np.asarray(sweep, dtype=float).reshape(B, 2)
        c, s = np.cos(thetas), np.sin(thetas)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (B, 2, 2)
        rt = rot.transpose(0, 2, 1)
        pieces = []
        (x0, x1), (y0, y1) = self.view_m
        vm = self.settings.view_margin_m
        for p, pn in zip(self.footprint.pieces, self.footprint.normals, strict=True):
            v = np.matmul(p, rt) + centres[:, None, :]
            lo = np.minimum(v.min(1), (v + sweep[:, None, :]).min(1))
            hi = np.maximum(v.max(1), (v + sweep[:, None, :]).max(1))
            if (
                np.any(lo[:, 0] < x0 + vm)
                or np.any(hi[:, 0] > x1 - vm)
                or np.any(lo[:, 1] < y0 + vm)
                or np.any(hi[:, 1] > y1 - vm)
            ):
                return "the edge of the camera view"
            pieces.append((v, np.matmul(pn, rt)))
        lo = np.minimum(centres.min(0), (centres + sweep).min(0))
        hi = np.maximum(centres.max(0), (centres + sweep).max(0))
        mid, half = (lo + hi) / 2, float(np.hypot(*(hi - lo))) / 2
        for o in self._near(mid, self.footprint.radius_m + half + margin, ignore):
            for v, vn in pieces:
                if np.any(_separations(v, vn, sweep, o) < margin):
                    return o.name
        return None

    def blocked_flags(self, centres, thetas, margin: float, ignore=()) -> np.ndarray:
        """Bool (B,): whether the robot at each drag centre and heading comes within
        ``margin`` of an obstacle or the view's edge (the batch form of
        :meth:`pose_blocker`)."""
        centres = np.asarray(centres, dtype=float).reshape(-1, 2)
        thetas = np.asarray(thetas, dtype=float).reshape(-1)
        B = len(centres)
        out = np.zeros(B, bool)
        c, s = np.cos(thetas), np.sin(thetas)
        rt = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2).transpose(0, 2, 1)
        (x0, x1), (y0, y1) = self.view_m
        vm = self.settings.view_margin_m
        zero = np.zeros((B, 2))
        mid = centres.mean(0)
        half = float(np.max(np.hypot(*(centres - mid).T))) if B else 0.0
        near = self._near(mid, self.footprint.radius_m + half + margin, ignore)
        for p, pn in zip(self.footprint.pieces, self.footprint.normals, strict=True):
            v = np.matmul(p, rt) + centres[:, None, :]
            lo, hi = v.min(1), v.max(1)
            out |= (lo[:, 0] < x0 + vm) | (hi[:, 0] > x1 - vm)
            out |= (lo[:, 1] < y0 + vm) | (hi[:, 1] > y1 - vm)
            vn = np.matmul(pn, rt)
            for o in near:
                out |= _separations(v, vn, zero, o) < margin
        return out

    def turn_room(self, centre, margin=None, ignore=()) -> np.ndarray:
        """Bool (n,) over headings every :data:`TURN_ROOM_STEP_RAD` from 0: clear for a turn
        (the sampling allowance added), so a turn is clear when every sample on its arc is."""
        m = self.settings.margin_m if margin is None else margin
        n = math.ceil(2 * math.pi / TURN_ROOM_STEP_RAD)
        ths = 2 * math.pi * np.arange(n) / n
        grow = self.footprint.radius_m * (2 * math.pi / n) / 2
        c = np.repeat(np.asarray(centre, dtype=float)[None], n, 0)
        return ~self.blocked_flags(c, ths, m + grow, ignore)

    @staticmethod
    def arc_clear(room: np.ndarray, th0: float, th1: float) -> bool:
        """Whether every sample of ``room`` (from :meth:`turn_room`) on the shorter arc
        from ``th0`` to ``th1`` is clear (the samples bracketing the ends included)."""
        n = len(room)
        step = 2 * math.pi / n
        d = wrap(th1 - th0)
        a = th0 % (2 * math.pi)
        k0 = math.floor(a / step) if d >= 0 else math.ceil(a / step)
        k1 = math.ceil((a + d) / step) if d >= 0 else math.floor((a + d) / step)
        ks = range(k0, k1 + 1) if k1 >= k0 else range(k1, k0 + 1)
        return all(room[k % n] for k in ks)

    def pose_blocker(self, centre, theta: float, margin=None, ignore=()) -> str | None:
        """What the robot at drag centre ``centre``, heading ``theta`` comes within ``margin``
        of (an obstacle's name, or ``"the edge of the camera view"``), or None."""
        m = self.settings.margin_m if margin is None else margin
        return self._batch_blocker([centre], [theta], m, ignore)

    def leg_blocker(self, a, b, theta: float, margin=None, ignore=()) -> str | None:
        """What the robot swept from drag centre ``a`` to ``b`` at ``theta`` hits, or None
        (exact for the translation: each piece's Minkowski sum with the leg)."""
        m = self.settings.margin_m if margin is None else margin
        a = np.asarray(a, dtype=float)
        return self._batch_blocker([a], [theta], m, ignore, sweep=[np.asarray(b) - a])

    def turn_blocker(self, centre, th0: float, th1: float, margin=None, ignore=()) -> str | None:
        """What a turn in place from ``th0`` to ``th1`` (the shorter way) sweeps into."""
        m = self.settings.margin_m if margin is None else margin
        d = wrap(th1 - th0)
        n = max(1, math.ceil(abs(d) / TURN_SAMPLE_RAD))
        grow = self.footprint.radius_m * abs(d) / n / 2 if abs(d) > 1e-9 else 0.0
        ths = th0 + d * np.arange(n + 1) / n
        return self._batch_blocker(
            np.repeat(np.asarray(centre, float)[None], n + 1, 0), ths, m + grow, ignore
        )

    # ----------------------------------------------------------------------------- route
    def route(self, start, goal, ignore=(), escape: bool = True) -> Route:
        """A clear route from drag-centre pose ``start = (cx, cy, theta)`` to ``goal``.

        Tries, in order, a direct leg (forwards or backwards, turning at both ends), a leg to
        an entry point behind the goal on its heading then a forward run-in, and the lattice
        search. ``ignore`` names obstacles to leave out. With ``escape``, obstacles the robot
        already comes within the margin of at the start are checked with margin 0 on the
        first leg (it may leave a contact it is in, never go deeper).

        Raises
        ------
        NoRoute
            With the reason (what blocks the goal pose, or that the lattice has no path).
        """
        s = self.settings
        start = (float(start[0]), float(start[1]), float(start[2]))
        goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        blocked_goal = self.pose_blocker(goal[:2], goal[2], ignore=ignore)
        if blocked_goal is not None:
            raise NoRoute(
                f"the goal pose ({goal[0] * 1e6:.0f}, {goal[1] * 1e6:.0f}) um at "
                f"{math.degrees(goal[2]):.0f} deg is not clear: the robot would come within "
                f"{s.margin_m * 1e6:.0f} um of {blocked_goal}"
            )
        self._escape: dict[str, float] = {}
        self._escape_turns = False
        if escape:
            polys = self.footprint.at(start[:2], start[2])
            for o in self.obstacles:
                if o.name in ignore:
                    continue
                sep = min(cv.separation(p, o.poly) for p in polys)
                if sep < s.margin_m:
                    self._escape[o.name] = sep
        a, b = np.array(start[:2]), np.array(goal[:2])
        # cheap candidates first: straight out of the start along its heading (backwards or
        # forwards, no turn where it stands), a direct leg, an entry point behind the goal
        u_s, u_g = push_axis(start[2]), push_axis(goal[2])
        exits = [[]] + [[a - d * u_s] for d in (0.3e-3, 0.6e-3)]
        exits += [[a + d * u_s] for d in (0.3e-3,)]
        entries = [[]] + [[b - d * u_g] for d in (0.3e-3, 0.6e-3, 1.0e-3, 1.5e-3)]
        for entry in entries:
            for ex in exits:
                pts = [a, *ex, *entry, b]
                heads = [None] + [start[2]] * len(ex) + [goal[2]] * len(entry)
                r = self._smooth(pts, heads, start[2], goal[2], ignore)
                if r is not None:
                    return Route(r, goal[2], start_heading=start[2])
        self._escape_turns = False
        try:
            pts, heads = self._lattice(start, goal, ignore)
        except NoRoute:
            if not self._escape:
                raise
            # the start is within the margin of something (e.g. the frame alongside a placed
            # row after a push drifted sideways, the pushed part still against the probe):
            # straight exits along the start's heading may all graze it, so allow a first
            # turn that touches nothing new and goes no deeper into what it touches (see
            # _escape_turn_ok), then a straight exit at any lattice heading
            self._escape_turns = True
            try:
                pts, heads = self._lattice(start, goal, ignore)
            except NoRoute as exc:
                near = ", ".join(f"{k} ({v * 1e6:.0f} um)" for k, v in sorted(self._escape.items()))
                raise NoRoute(
                    f"{exc}; the robot starts within the margin of {near} and no turn in "
                    "place or straight exit from there is clear"
                ) from None
        r = self._smooth(pts, heads, start[2], goal[2], ignore)
        if r is None:
            raise NoRoute("the lattice path does not pass the exact clearance checks")
        return Route(r, goal[2], searched=True, start_heading=start[2])

    def _margin_ignore(self, first: bool, ignore) -> tuple:
        return tuple(ignore) + (tuple(self._escape) if first else ())

    def _leg_ok(self, a, b, th, ignore, first: bool) -> bool:
        if self.leg_blocker(a, b, th, ignore=self._margin_ignore(first, ignore)) is not None:
            return False
        if first and self._escape:
            # the obstacles the start is within the margin of (or even overlaps, e.g. a part
            # detected partly under the probe): poses along the leg, the start excepted,
            # come no closer than the start is (and than touching)
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            n = max(2, math.ceil(float(np.hypot(*(b - a))) / 20e-6))
            pts = a + (b - a) * (np.arange(1, n + 1) / n)[:, None]
            ths = np.full(n, th)
            for name, sep in self._escape.items():
                others = tuple(o.name for o in self.obstacles if o.name != name)
                if np.any(self.blocked_flags(pts, ths, min(sep, 0.0) - 1e-6, others)):
                    return False
        return True

    def _turn_ok(self, c, th0, th1, ignore, first: bool) -> bool:
        if abs(wrap(th1 - th0)) < 1e-6:
            return True
        if first and self._escape:
            if not self._escape_turns:
                # no turn while touching: the turn's sweep is unpredictable
                return False
            return self._escape_turn_ok(c, th0, th1, ignore)
        return self.turn_blocker(c, th0, th1, ignore=ignore) is None

    def _escape_turn_ok(self, c, th0: float, th1: float, ignore) -> bool:
        """A first turn in place while the start is within the margin of the obstacles in
        ``_escape``: the margin (with the sampling allowance) from everything else, and from
        those the rule of a first leg: no sampled pose after the start comes within touch of
        one the start is clear of, or deeper into one it already touches (a part detected
        against the probe), sampled every :data:`TURN_ROOM_STEP_RAD` with the allowance."""
        d = wrap(th1 - th0)
        n = max(1, math.ceil(abs(d) / TURN_ROOM_STEP_RAD))
        grow = self.footprint.radius_m * abs(d) / n / 2
        ths = th0 + d * np.arange(n + 1) / n
        cs = np.repeat(np.asarray(c, float)[None], n + 1, 0)
        names = tuple(self._escape)
        if np.any(
            self.blocked_flags(cs, ths, self.settings.margin_m + grow, tuple(ignore) + names)
        ):
            return False
        for name, sep in self._escape.items():
            # touching nothing more, and going no deeper into what the start already touches
            # (a part detected against the probe): the rule of a first leg
            others = tuple(o.name for o in self.obstacles if o.name != name)
            floor = min(sep, 0.0) - 1e-6 + grow
            if np.any(self.blocked_flags(cs[1:], ths[1:], floor, tuple(ignore) + others)):
                return False
        return True

    def _smooth(self, pts, heads, th_start, th_goal, ignore) -> list[Leg] | None:
        """Fewest legs through ``pts`` (greedy: from each point the farthest one reachable by
        one clear leg whose end still allows the original continuation). ``heads[i]`` is the
        original heading of the leg leaving ``pts[i]`` (None: free); returns None when some
        step has no clear leg."""
        n = len(pts) - 1
        legs: list[Leg] = []
        i, th_in = 0, th_start
        w = self.settings
        while i < n:
            best = None
            for j in range(n, i, -1):
                d = pts[j] - pts[i]
                if float(np.hypot(*d)) < 1e-9:
                    best = (0.0, None, j)
                    break
                th_next = th_goal if j == n else heads[j]
                cands = []
                for rev in (False, True):
                    th = wrap(heading_of(d) + (math.pi if rev else 0.0))
                    cost = float(np.hypot(*d)) * (w.reverse_cost if rev else 1.0)
                    cost += w.turn_cost_m_per_rad * abs(wrap(th - th_in))
                    if th_next is not None:
                        cost += w.turn_cost_m_per_rad * abs(wrap(th_next - th))
                    cands.append((cost, th, rev))
                for cost, th, rev in sorted(cands):
                    first = i == 0
                    if not self._turn_ok(pts[i], th_in, th, ignore, first):
                        continue
                    if not self._leg_ok(pts[i], pts[j], th, ignore, first):
                        continue
                    if th_next is not None and not self._turn_ok(
                        pts[j], th, th_next, ignore, False
                    ):
                        continue
                    best = (cost, Leg(pts[i].copy(), pts[j].copy(), th, rev), j)
                    break
                if best is not None:
                    break
            if best is None:
                return None
            _, leg, j = best
            if leg is not None:
                legs.append(leg)
                th_in = leg.heading
            i = j
        if not self._turn_ok(pts[n], th_in, th_goal, ignore, not legs):
            return None
        return legs

    # --------------------------------------------------------------------------- lattice
    def _grid(self):
        s = self.settings
        (x0, x1), (y0, y1) = self.view_m
        h = s.cell_m
        # the drag centre stays at least the body's inradius about it inside the view
        body = self.footprint.pieces[0]
        inset = max(0.0, float(np.min(np.sum(cv.normals(body) * body, 1))))
        xs = np.arange(x0 + inset, x1 - inset + 1e-12, h)
        ys = np.arange(y0 + inset, y1 - inset + 1e-12, h)
        return xs, ys

    def _blocked_maps(self, thetas, margin: float, xs, ys, ignore) -> np.ndarray:
        """Bool (len(thetas), nx, ny): the robot at each cell centre and heading comes within
        ``margin`` of an obstacle or leaves the view (exact per cell: separating axes)."""
        thetas = np.asarray(thetas, dtype=float)
        nk, nx, ny = len(thetas), len(xs), len(ys)
        out = np.zeros((nk, nx, ny), bool)
        (vx0, vx1), (vy0, vy1) = self.view_m
        vm = self.settings.view_margin_m
        h = self.settings.cell_m
        c, s = np.cos(thetas), np.sin(thetas)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (K, 2, 2)
        pieces = []
        for p in self.footprint.pieces:
            pk = np.einsum("kab,vb->kva", rot, p)  # (K, v, 2)
            e = np.roll(pk, -1, 1) - pk
            nrm = np.stack([e[..., 1], -e[..., 0]], -1)
            nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
            pieces.append((pk, nrm))
            lo, hi = pk.min(1), pk.max(1)  # (K, 2)
            out |= (xs[None, :, None] + lo[:, 0, None, None] < vx0 + vm) | (
                xs[None, :, None] + hi[:, 0, None, None] > vx1 - vm
            )
            out |= (ys[None, None, :] + lo[:, 1, None, None] < vy0 + vm) | (
                ys[None, None, :] + hi[:, 1, None, None] > vy1 - vm
            )
        for o in self.obstacles:
            if o.name in ignore:
                continue
            reach = o.radius + self.footprint.radius_m + margin + h
            i0 = max(0, int(np.searchsorted(xs, o.centre[0] - reach)))
            i1 = int(np.searchsorted(xs, o.centre[0] + reach))
            j0 = max(0, int(np.searchsorted(ys, o.centre[1] - reach)))
            j1 = int(np.searchsorted(ys, o.centre[1] + reach))
            if i1 <= i0 or j1 <= j0:
                continue
            gx, gy = np.meshgrid(xs[i0:i1], ys[j0:j1], indexing="ij")
            cells = np.stack([gx.ravel(), gy.ravel()], 1)  # (C, 2)
            on = np.broadcast_to(cv.normals(o.poly), (nk, len(o.poly), 2))
            hit = np.zeros((nk, len(cells)), bool)
            for pk, nrm in pieces:
                axes = np.concatenate([on, nrm], 1)  # (K, A, 2)
                po = np.matmul(axes, o.poly.T)  # (K, A, v)
                pp = np.matmul(axes, pk.transpose(0, 2, 1))
                # the robot at c overlaps O on axis w iff c.w in (minO - maxP - m, maxO - minP + m)
                lo = po.min(2) - pp.max(2) - margin  # (K, A)
                hi = po.max(2) - pp.min(2) + margin
                proj = np.matmul(axes, cells.T)  # (K, A, C)
                hit |= np.all((proj > lo[..., None]) & (proj < hi[..., None]), axis=1)
            out[:, i0:i1, j0:j1] |= hit.reshape(nk, i1 - i0, j1 - j0)
        return out

    def _lattice(self, start, goal, ignore):
        """Dijkstra over (cell, heading bin); returns the path's corner points (exact start
        and goal at the ends) and the lattice heading of the leg leaving each."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        s = self.settings
        K = s.n_headings
        xs, ys = self._grid()
        nx, ny = len(xs), len(ys)
        if nx < 2 or ny < 2:
            raise NoRoute("the camera view is too small for the robot")
        dth = 2 * math.pi / K
        thetas = dth * np.arange(K)
        margin = s.margin_m + s.lattice_extra_m
        free = ~self._blocked_maps(thetas, margin, xs, ys, ignore)
        # a turn k -> k+1 sweeps poses within R * dth / 4 of the ones at theta_k, at the
        # half step and at theta_k+1: those three with that much more margin
        tgrow = self.footprint.radius_m * dth / 4
        half = dth * np.arange(2 * K) / 2
        hblk = self._blocked_maps(half, margin + tgrow, xs, ys, ignore)
        turn_free = ~(hblk[0::2] | hblk[1::2] | np.roll(hblk[0::2], -1, 0))  # turn k -> k+1

        def cell(p):
            return (
                int(np.clip(round((p[0] - xs[0]) / s.cell_m), 0, nx - 1)),
                int(np.clip(round((p[1] - ys[0]) / s.cell_m), 0, ny - 1)),
            )

        def kbin(th):
            return int(round(wrap(th) / dth)) % K

        n_cells = nx * ny

        def sid(k, i, j):
            return k * n_cells + i * ny + j

        def centre(i, j) -> np.ndarray:
            return np.array([xs[i], ys[j]])

        # the exact start and goal join the lattice through exact-checked connections (a
        # virtual source S and sink T): straight out along the start's heading (forwards or
        # backwards) to an exit point, a turn in place there if its sweep is clear, then the
        # lattice state of that heading at the exit's cell; symmetrically into the goal: from
        # a lattice state to an entry point behind the goal, a turn there to the goal's
        # heading, straight in. ``via`` keeps each connection's intermediate point.
        S, T = K * n_cells, K * n_cells + 1
        extra: dict[tuple[int, int], tuple[float, np.ndarray, float]] = {}
        a0, b0 = np.array(start[:2]), np.array(goal[:2])
        us, ug = push_axis(start[2]), push_axis(goal[2])
        tcost = s.turn_cost_m_per_rad

        def add(a: int, b: int, c: float, pt: np.ndarray, th: float) -> None:
            if (a, b) not in extra or extra[(a, b)][0] > c:
                extra[(a, b)] = (c, pt, th)

        for d in np.arange(-1.2e-3, 1.2e-3 + 1e-12, 3 * s.cell_m):
            p = a0 + d * us
            if abs(d) > 0 and not self._leg_ok(a0, p, start[2], ignore, True):
                continue
            if abs(d) > 0 and self.pose_blocker(p, start[2], ignore=ignore) is not None:
                continue  # an exit point must itself be clear (the lattice starts there)
            if abs(d) == 0 and self._escape:
                continue
            room = self.turn_room(p, ignore=ignore)
            i, j = cell(p)
            c_ij = centre(i, j)
            base = abs(d) * (s.reverse_cost if d < 0 else 1.0)
            for k in range(K):
                if not free[k, i, j] or not self.arc_clear(room, start[2], thetas[k]):
                    continue
                if self._leg_ok(p, c_ij, thetas[k], ignore, False):
                    add(
                        S, sid(k, i, j), base + tcost * abs(wrap(thetas[k] - start[2])), p, start[2]
                    )
        for d in np.arange(0.0, 1.5e-3 + 1e-12, 3 * s.cell_m):
            q = b0 - d * ug
            if d > 0 and not self._leg_ok(q, b0, goal[2], ignore, False):
                continue
            if self.pose_blocker(q, goal[2], ignore=ignore) is not None:
                continue
            room = self.turn_room(q, ignore=ignore)
            i, j = cell(q)
            c_ij = centre(i, j)
            for k in range(K):
                if not free[k, i, j] or not self.arc_clear(room, thetas[k], goal[2]):
                    continue
                if self._leg_ok(c_ij, q, thetas[k], ignore, False):
                    add(sid(k, i, j), T, d + tcost * abs(wrap(goal[2] - thetas[k])), q, goal[2])
        if self._escape_turns:
            # escaping with a first turn (route): turn in place to a lattice heading, then a
            # straight exit along it, forwards or backwards, up to the robot's whole length
            # past a neighbour of the generator's largest part size (300 um) with the margin
            # either side: from beside a part, exits shorter than that all graze it
            reach = 2 * self.footprint.radius_m + 0.3e-3 + 2 * s.margin_m
            ds = np.arange(3 * s.cell_m, reach + 1e-12, 3 * s.cell_m)
            for k in range(K):
                if not self._turn_ok(a0, start[2], thetas[k], ignore, True):
                    continue
                u = push_axis(thetas[k])
                for sign in (1.0, -1.0):  # forwards, backwards: the shortest clear exit each
                    for d in sign * ds:
                        p = a0 + d * u
                        i, j = cell(p)
                        if not free[k, i, j] or self.pose_blocker(p, thetas[k], ignore=ignore):
                            continue
                        if not self._leg_ok(a0, p, thetas[k], ignore, True):
                            continue
                        c_ij = centre(i, j)
                        if self._leg_ok(p, c_ij, thetas[k], ignore, False):
                            base = abs(d) * (s.reverse_cost if d < 0 else 1.0)
                            cost = base + tcost * abs(wrap(thetas[k] - start[2]))
                            add(S, sid(k, i, j), cost, p, start[2])
                            break
        if not any(a == S for a, _ in extra) or not any(b == T for _, b in extra):
            raise NoRoute(self._why_not(start, goal, free, xs, ys, ignore))
        src, dst, cost = [], [], []
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        for k in range(K):
            u = push_axis(thetas[k])
            for m in _step_lengths(u):
                di, dj = int(round(m * u[0])), int(round(m * u[1]))
                if di == 0 and dj == 0:
                    continue
                length = s.cell_m * math.hypot(di, dj)
                for sign, w in ((1, 1.0), (-1, s.reverse_cost)):
                    ddi, ddj = sign * di, sign * dj
                    ok = _shift_ok(free[k], ddi, ddj)
                    a = ii[ok], jj[ok]
                    src.append(sid(k, a[0], a[1]))
                    dst.append(sid(k, a[0] + ddi, a[1] + ddj))
                    cost.append(np.full(len(a[0]), length * w))
            k2 = (k + 1) % K
            ok = turn_free[k]
            a = ii[ok], jj[ok]
            tc = s.turn_cost_m_per_rad * dth
            for ka, kb in ((k, k2), (k2, k)):
                src.append(sid(ka, a[0], a[1]))
                dst.append(sid(kb, a[0], a[1]))
                cost.append(np.full(len(a[0]), tc))
        src.append(np.array([a for a, _ in extra]))
        dst.append(np.array([b for _, b in extra]))
        cost.append(np.array([max(v[0], 1e-9) for v in extra.values()]))
        src_a, dst_a, cost_a = np.concatenate(src), np.concatenate(dst), np.concatenate(cost)
        n = K * n_cells + 2
        graph = csr_matrix((cost_a, (src_a, dst_a)), shape=(n, n))
        s0, g0 = S, T
        # a bound on the route's cost prunes the search (routes round the whole view are
        # well below it); an unreachable goal is then found sooner
        span = float(np.hypot(*(np.array(goal[:2]) - start[:2])))
        limit = 3.0 * span + 2 * (self.view_m[0][1] - self.view_m[0][0])
        dist, pred = dijkstra(
            graph, directed=True, indices=s0, return_predecessors=True, limit=limit
        )
        if not math.isfinite(dist[g0]):
            raise NoRoute(self._why_not(start, goal, free, xs, ys, ignore))
        path = [g0]
        while path[-1] != s0:
            path.append(int(pred[path[-1]]))
        path.reverse()
        exit_pt = extra[(S, path[1])][1]
        entry_pt = extra[(path[-2], T)][1]
        states = [(p // n_cells, (p % n_cells) // ny, p % ny) for p in path[1:-1]]
        # corners: where a straight run of one heading and direction starts, with that
        # heading (the exact start and goal at the ends)
        corners: list[tuple[np.ndarray, float]] = [(centre(*states[0][1:]), thetas[states[0][0]])]
        run = None
        for a, b in zip(states[:-1], states[1:], strict=True):
            if a[0] != b[0]:
                run = None  # a turn: the next translation starts a new leg
                continue
            step = (int(np.sign(b[1] - a[1])), int(np.sign(b[2] - a[2])))
            if run != (a[0], step):
                run = (a[0], step)
                corners.append((centre(a[1], a[2]), float(thetas[a[0]])))
        corners.append((centre(*states[-1][1:]), float(thetas[states[-1][0]])))
        pts, heads = [a0], [None]
        # heads[i]: the heading of the leg leaving pts[i] (after the turn at the exit point)
        seq = [(exit_pt, float(thetas[states[0][0]])), *corners, (entry_pt, float(goal[2]))]
        for c, h in seq:
            if np.hypot(*(c - pts[-1])) > 1e-9:
                pts.append(np.asarray(c, dtype=float))
                heads.append(float(h))
        if np.hypot(*(b0 - pts[-1])) > 1e-9:
            pts.append(b0)
        else:
            heads.pop()
        return pts, heads

    def _why_not(self, start, goal, free, xs, ys, ignore) -> str:
        """A reason for a failed search: what blocks near the goal, else near the start."""
        s = self.settings
        names = set()
        for c in (goal[:2], start[:2]):
            for o in self._near(np.asarray(c), self.footprint.radius_m + 0.6e-3, ignore):
                names.add(o.name)
        near = f" (obstacles near the start and goal: {', '.join(sorted(names))})" if names else ""
        return (
            f"no clear route for the robot ({s.margin_m * 1e6:.0f} um clearance) from "
            f"({start[0] * 1e6:.0f}, {start[1] * 1e6:.0f}) um to ({goal[0] * 1e6:.0f}, "
            f"{goal[1] * 1e6:.0f}) um at {math.degrees(goal[2]):.0f} deg{near}"
        )


def _step_lengths(u: np.ndarray) -> list[int]:
    """Lattice step lengths (cells) along unit ``u``: the best-rounding one in 2..4 and in
    5..8 (the rounded step's direction is then within ~2 degrees of ``u``)."""
    out = []
    for rng in (range(2, 5), range(5, 9)):
        best = min(rng, key=lambda m: np.hypot(*(np.round(m * u) - m * u)) / m)
        out.append(best)
    return out


def _shift_ok(free: np.ndarray, di: int, dj: int) -> np.ndarray:
    """Cells (i, j) from which the move by (di, dj) stays on free cells (source, target and
    the cells every step along the way), bool like ``free``."""
    nx, ny = free.shape
    ok = free.copy()
    n = max(abs(di), abs(dj))
    for t in range(1, n + 1):
        oi, oj = int(round(di * t / n)), int(round(dj * t / n))
        shifted = np.zeros_like(free)
        xs0, xs1 = max(0, -oi), min(nx, nx - oi)
        ys0, ys1 = max(0, -oj), min(ny, ny - oj)
        if xs1 > xs0 and ys1 > ys0:
            shifted[xs0:xs1, ys0:ys1] = free[xs0 + oi : xs1 + oi, ys0 + oj : ys1 + oj]
        ok &= shifted
    return ok
