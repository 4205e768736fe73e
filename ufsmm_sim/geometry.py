"""Robot geometry derived once from the Fig. 2 reading: layout, shapes, footprint, stops.

Everything that the MJCF builder, the camera twin, the trackers, the part detector, the
controller and the console need to know about *where things are on the robot* is computed
here, from ``models/robot_geometry.yaml`` (:class:`ufsmm_sim.catalog.GeometryDesign`) and the
robot's Table I hard-stop travel. The module imports neither MuJoCo nor the renderer, so
controllers and trackers can use it on the rig.

Two steps:

* :func:`layout` places every feature of one robot (:class:`ufsmm_sim.catalog.RobotGeometry`,
  which :class:`~ufsmm_sim.catalog.Robot` builds on construction) so that its rigid stop
  faces lie exactly its travel (range / K) from the probe at rest: -y the probe base on the
  rear plate's ledge, +-x the probe base's ends on the rails (``models/robot_geometry.yaml``
  derives the rules and why +y has no rigid stop).
* :func:`robot_shape` turns that into boxes (frame, probe, spring), the spring's collision
  envelope, the footprint's exact area, centroid and polar moment (a polygon union), the
  rigid region the trackers use, and :meth:`RobotShape.free_travel_m`, the probe's measured
  travel to the frame along each axis.

Frames
------
Robot frame: origin at the centre of the W1 x H1 footprint, +y from the body towards the probe
(the push direction), +x to the robot's right, z up from the dish floor. A pose
``(x_m, y_m, theta_rad)`` puts the robot-frame origin at ``(x, y)`` in the dish frame with
robot +x along ``(cos theta, sin theta)`` (see :class:`ufsmm_sim.backend.State`).

All lengths SI (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.catalog import GeometryDesign, Rig, Robot, RobotGeometry
from ufsmm_sim.errors import ConfigError

RIGID_MARGIN_M = 15e-6
"""Margin of :attr:`RobotShape.rigid_region_m` around the frame and rails."""
RIGID_CUT_AHEAD_OF_LEDGE_M = 30e-6
"""The rigid region's inner cut lies this far ahead of the rear plate's ledge (inside the
window: the window's rear corners stay in the region, which the feature tracker's keypoints
need; the probe base enters it only in the last 30 um of its -y travel)."""
RIGID_INSET_FROM_RAILS_M = 25e-6
"""The rigid region's inner cut lies this far inside the rails' inner faces (the probe base's
ends enter it only in the last 25 um of their x travel)."""

DISC_POLYGON_SIDES = 1024
"""Sides of the polygon standing in for the probe disc in the footprint union. Its radius is
scaled so its area is the disc's exactly; the polar moment then differs from the disc's by
~(2 pi / n)^2 / 6 ~ 6e-6 of the disc's own (~1e-7 of the robot's)."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of a body, robot/part frame, SI: centre (x, y, z), half sizes."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]

    @property
    def volume_m3(self) -> float:
        return 8 * self.half[0] * self.half[1] * self.half[2]

    @property
    def x_range(self) -> tuple[float, float]:
        return (self.centre[0] - self.half[0], self.centre[0] + self.half[0])

    @property
    def y_range(self) -> tuple[float, float]:
        return (self.centre[1] - self.half[1], self.centre[1] + self.half[1])

    def corners_xy(self, grow_m: float = 0.0) -> np.ndarray:
        """The box's outline in the plane, grown by ``grow_m`` on every side, (4, 2), m."""
        (cx, cy, _), (hx, hy, _) = self.centre, self.half
        hx, hy = hx + grow_m, hy + grow_m
        return np.array(
            [[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]
        )


def _box(name: str, x0: float, x1: float, y0: float, y1: float, t: float) -> Box:
    return Box(name, ((x0 + x1) / 2, (y0 + y1) / 2, t / 2), ((x1 - x0) / 2, (y1 - y0) / 2, t / 2))


def rot2(theta_rad: float) -> np.ndarray:
    """2 x 2 rotation taking robot-frame vectors to the dish frame."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def to_dish(pose, local_xy) -> np.ndarray:
    """Robot-frame points ``local_xy`` (..., 2) m -> dish frame (..., 2) m at ``pose``."""
    x, y, th = (float(v) for v in pose[:3])
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(local_xy, dtype=float)
    return np.stack([x + c * p[..., 0] - s * p[..., 1], y + s * p[..., 0] + c * p[..., 1]], -1)


def to_robot(pose, dish_xy) -> np.ndarray:
    """Inverse of :func:`to_dish`: dish points (..., 2) m -> robot frame (..., 2) m."""
    x, y, th = (float(v) for v in pose[:3])
    c, s = math.cos(th), math.sin(th)
    d = np.asarray(dish_xy, dtype=float) - np.array([x, y])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


# ---------------------------------------------------------------------------------------------
# Layout: one robot's features from the design and its travel
# ---------------------------------------------------------------------------------------------


def layout(design: GeometryDesign, travel_m: tuple[float, float], end_effector: str):
    """Lay one robot out so that its rigid stops lie exactly ``travel_m`` from the probe.

    Parameters
    ----------
    design : GeometryDesign
        The Fig. 2 reading and layout rules (``models/robot_geometry.yaml``).
    travel_m : (tx, ty)
        Hard-stop travel per axis, m (Table I range / K).
    end_effector : str
        Key of ``design.end_effectors``.

    Returns
    -------
    RobotGeometry
        Robot frame, SI. Measured from the rear edge (``s``), with ``c`` the clearance, ``o``
        the engagement and ``m`` the front margin of the design:

        * ledge (rear plate front, the -y stop face) ``s_L = x1 + H2 + ledge_ahead_of_ni``;
        * probe base rear face ``s_L + ty``; its half-width ``305 - tx`` (x stop on the rails);
          the probe disc (fiducial) sits on it with its rear face flush;
        * spring region from the base's front + c to ``H1 - depth - ty - m`` (the end effector
          never enters it), the meander centred in it with its arms clear of the disc;
        * rails to ``H1 - ty - m`` when the end effector clears them in x over the travel
          (it may then pass between their ends), else to the spring region's front; they reach
          at least ``o`` past the base's rear face at full +y travel, so the x stop holds over
          the whole y range;
        * ``H1`` the smallest length meeting all of this, and at least the paper's 1144 um.

    Raises
    ------
    ConfigError
        A travel that no frame of this width can stop (the base narrower than the disc).
    """
    d = design
    tx, ty = (float(v) for v in travel_m)
    if not (math.isfinite(tx) and math.isfinite(ty) and tx > 0 and ty > 0):
        raise ConfigError(f"travel {travel_m!r} m: both axes must be finite and > 0")
    if end_effector not in d.end_effectors:
        raise ConfigError(f"end effector {end_effector!r} is not one of {sorted(d.end_effectors)}")
    eff = d.end_effectors[end_effector]
    c, o, m_front = d.stop_clearance, d.stop_engagement, d.stop_front_margin
    win = d.width / 2 - d.rail_width
    r = d.probe_disc_diameter / 2
    hb, depth = d.probe_base_height, d.probe_depth
    bl, bw = d.spring_beam_length, d.spring_beam_width
    base_half = win - tx
    if base_half < r + c:
        raise ConfigError(
            f"x travel {tx * 1e6:.1f} um leaves a probe base of half-width "
            f"{base_half * 1e6:.1f} um in the {2 * win * 1e6:.0f} um window, narrower than the "
            f"probe disc ({d.probe_disc_diameter * 1e6:.0f} um): no x stop fits"
        )
    s_ledge = d.ni_rear_inset + d.ni_height + d.ledge_ahead_of_ni
    s_base = s_ledge + ty
    s_base_front = s_base + hb
    s_disc = s_base + r
    s_spring0 = s_base_front + c
    # meander: rear clear of the base, arms (at its front end) clear of the disc
    yc_min = max(s_spring0 + bl / 2, s_disc + r + c + bw - bl / 2)
    s_spring1_min = yc_min + bl / 2
    eff_half = float(eff["width_um"]) / 2
    passes_rails = eff_half + tx + c <= win
    s_rails1_min = max(s_spring1_min, s_base + ty + o)
    behind = 0.0 if passes_rails else depth
    h1_min = max(s_spring1_min + depth + ty + m_front, s_rails1_min + behind + ty + m_front)
    h1 = max(d.height_range[0], h1_min)
    s_spring1 = h1 - depth - ty - m_front
    s_rails1 = h1 - ty - m_front - behind
    yc = max(yc_min, (s_spring0 + s_spring1) / 2)

    def y(s: float) -> float:  # from the rear edge to the robot frame
        return s - h1 / 2

    bx, by = d.body_fiducial_from_rear
    return RobotGeometry(
        thickness=d.thickness,
        width=d.width,
        height=h1,
        travel=(tx, ty),
        rear_plate_x=(-d.width / 2, d.width / 2),
        rear_plate_y=(y(0.0), y(s_ledge)),
        rail_width=d.rail_width,
        rails_y=(y(s_ledge), y(s_rails1)),
        ni_width=d.ni_width,
        ni_height=d.ni_height,
        ni_thickness=d.ni_thickness,
        ni_rear_inset=d.ni_rear_inset,
        fiducial_diameter=d.fiducial_diameter,
        body_fiducial=(bx, y(by)),
        probe_fiducial=(0.0, y(s_disc)),
        spring_beam_width=bw,
        spring_beam_gap=d.spring_beam_gap,
        spring_beam_length=bl,
        spring_meander_width=d.spring_meander_width,
        spring_y_centre=y(yc),
        spring_region_y=(y(s_spring0), y(s_spring1)),
        probe_base_y=y(s_base),
        probe_base_height=hb,
        probe_base_half_width=base_half,
        probe_disc_diameter=d.probe_disc_diameter,
        probe_stem_width=d.probe_stem_width,
        probe_front_y=y(h1),
        probe_depth=depth,
        end_effectors=d.end_effectors,
    )


# ---------------------------------------------------------------------------------------------
# Shapes
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotShape:
    """The robot's shapes and derived places, robot frame, SI (see the module docstring).

    Build with :func:`robot_shape`.

    Attributes
    ----------
    frame : tuple of Box
        Rigid silicon frame (rear plate and the two rails).
    probe : tuple of Box
        Rigid probe at zero deflection: the base (the stop cross-bar), stem and end effector.
    probe_disc : (x, y, r)
        The probe's disc under the probe fiducial.
    spring : tuple of Box
        The PDMS meanders' footprint in the physics: the two-beam outline of Fig. 2's labels
        (per side an inner and an outer beam, a connector and the arm) whose area and mass
        the model's film drag and inertia carry (calibrated with it; kept when the drawing
        became the many-loop meander, see ``spring_meander``).
    spring_meander : SpringMeander
        The meander as drawn (visual only): :func:`spring_meander`, bent by
        :mod:`ufsmm_sim.spring_drawing`.
    spring_region : Box
        The spring's collision envelope for parts: the window in front of the probe base up
        to the spring region's front, between the rails (a part cannot enter the 50 um gaps
        of the meander, so the envelope is what a part meets).
    ni : Box
        The nickel body (on top of the frame).
    area_m2, centroid_m, polar_moment_m4
        Footprint of frame + spring + probe (exact polygon union): area, centroid (the drag
        centre: where the film drag acts and what the robot turns about) and polar area
        moment about it.
    probe_area_m2 : float
        The probe's own footprint (its film drag damps the spring mode).
    ni_centre_m : (x, y, z)
        Centre of the Ni body; z is its height above the dish floor.
    body_fiducial_m, probe_fiducial_m : (x, y)
        Fiducial centres (the probe's at zero deflection).
    fiducial_radius_m : float
    probe_front_m : float
        Robot-frame y of the probe's front face at zero deflection.
    travel_m : (tx, ty)
        The hard-stop travel the layout was built for (range / K).
    rigid_region_m : ndarray, shape (8, 2)
        Polygon around the rear plate, Ni body and rails (margin :data:`RIGID_MARGIN_M`) with
        the spring window cut out (from :data:`RIGID_CUT_AHEAD_OF_LEDGE_M` ahead of the ledge,
        :data:`RIGID_INSET_FROM_RAILS_M` inside the rails): what no deflection or contact
        changes in the image, except the probe base near its stops (it reaches the ledge and
        the rails there).
    """

    frame: tuple[Box, ...]
    probe: tuple[Box, ...]
    probe_disc: tuple[float, float, float]
    spring: tuple[Box, ...]
    spring_region: Box
    ni: Box
    area_m2: float
    centroid_m: tuple[float, float]
    polar_moment_m4: float
    probe_area_m2: float
    ni_centre_m: tuple[float, float, float]
    body_fiducial_m: tuple[float, float]
    probe_fiducial_m: tuple[float, float]
    fiducial_radius_m: float
    probe_front_m: float
    travel_m: tuple[float, float]
    rigid_region_m: np.ndarray
    spring_meander: SpringMeander

    @property
    def drag_centre_m(self) -> tuple[float, float]:
        """Robot-frame footprint centroid (alias of ``centroid_m``)."""
        return self.centroid_m

    def film_drag_N_s_m(self, viscosity_Pa_s: float, film_gap_m: float) -> float:
        """Thin-film (Couette) drag coefficient ``mu A / h`` of the footprint, N s/m."""
        return viscosity_Pa_s * self.area_m2 / film_gap_m

    def ni_position(self, pose, lift_m: float = 0.0) -> np.ndarray:
        """Dish-frame position (3,) of the Ni centre at ``pose`` (robot lifted by ``lift_m``)."""
        xy = to_dish(pose, self.ni_centre_m[:2])
        return np.array([xy[0], xy[1], self.ni_centre_m[2] + lift_m])

    def drag_centre_at(self, pose) -> np.ndarray:
        """Dish-frame position (2,) of the drag centre at ``pose``."""
        return to_dish(pose, self.centroid_m)

    def free_travel_m(self, axis: int, sign: int) -> float:
        """How far the rigid probe (base, stem, end effector, disc) translates from rest along
        robot axis ``axis`` (0 = x, 1 = y) in direction ``sign`` (+1 / -1) before it meets
        the rigid frame (rear plate, rails), m; ``inf`` if nothing stops it.

        Measured on the shapes (exact box/box and disc/box sweeps), not taken from the layout
        rules, so it checks them: it equals :attr:`travel_m` on +-x and -y."""
        if axis not in (0, 1) or sign not in (1, -1):
            raise ValueError(f"axis must be 0 or 1 and sign +1 or -1, got {axis!r}, {sign!r}")
        best = math.inf
        for f in self.frame:
            for p in self.probe:
                best = min(best, _sweep_box_box(p, f, axis, sign))
            best = min(best, _sweep_disc_box(self.probe_disc, f, axis, sign))
        return best

    def solid_polygons_m(self, deflection_m=(0.0, 0.0)) -> list[np.ndarray]:
        """The robot's solid outline as polygons (robot frame, m; each (k, 2)): frame, spring
        envelope, and the probe (boxes and a 64-gon disc) moved by ``deflection_m``. A part
        overlapping any of them is inside the robot."""
        dd = np.asarray(deflection_m, dtype=float)
        polys = [b.corners_xy() for b in (*self.frame, self.spring_region)]
        polys += [b.corners_xy() + dd for b in self.probe]
        x, y, r = self.probe_disc
        t = np.linspace(0, 2 * math.pi, 64, endpoint=False)
        polys.append(np.c_[x + r * np.cos(t), y + r * np.sin(t)] + dd)
        return polys


def _sweep_box_box(moving: Box, fixed: Box, axis: int, sign: int) -> float:
    """Distance ``moving`` translates along ``sign * axis`` before touching ``fixed``."""
    other = 1 - axis
    ma, fa = (moving.x_range, moving.y_range), (fixed.x_range, fixed.y_range)
    lo, hi = max(ma[other][0], fa[other][0]), min(ma[other][1], fa[other][1])
    if hi - lo <= 0:  # no overlap across the motion: they slide past each other
        return math.inf
    gap = fa[axis][0] - ma[axis][1] if sign > 0 else ma[axis][0] - fa[axis][1]
    return gap if gap >= 0 else math.inf


def _sweep_disc_box(disc, fixed: Box, axis: int, sign: int) -> float:
    """Distance a disc ``(x, y, r)`` translates along ``sign * axis`` before touching
    ``fixed`` (exact: the first contact is at the disc's point nearest the box's face)."""
    cx, cy, r = disc
    c = (cx, cy)
    other = 1 - axis
    fr = (fixed.x_range, fixed.y_range)
    lo, hi = fr[other]
    # offset of the disc centre from the box's extent across the motion
    off = 0.0 if lo <= c[other] <= hi else min(abs(c[other] - lo), abs(c[other] - hi))
    if off >= r:
        return math.inf
    reach = math.sqrt(r * r - off * off)
    gap = fr[axis][0] - (c[axis] + reach) if sign > 0 else (c[axis] - reach) - fr[axis][1]
    return gap if gap >= 0 else math.inf


def _frame_boxes(g: RobotGeometry) -> list[Box]:
    t = g.thickness
    (x0, x1), (y0, y1) = g.rear_plate_x, g.rear_plate_y
    boxes = [_box("frame_rear", x0, x1, y0, y1, t)]
    ry0, ry1 = g.rails_y
    xi = g.window_half_width
    boxes.append(_box("frame_rail_l", -g.width / 2, -xi, ry0, ry1, t))
    boxes.append(_box("frame_rail_r", xi, g.width / 2, ry0, ry1, t))
    return boxes


def _probe_boxes(g: RobotGeometry, end_effector: str) -> list[Box]:
    t = g.thickness
    eff = g.end_effectors[end_effector]
    front, depth = g.probe_front_y, g.probe_depth
    b0, hw = g.probe_base_y, g.probe_base_half_width
    sw = g.probe_stem_width / 2
    boxes = [
        _box("probe_base", -hw, hw, b0, b0 + g.probe_base_height, t),
        _box("probe_stem", -sw, sw, b0 + g.probe_base_height, front - depth, t),
    ]
    w = float(eff["width_um"]) / 2
    if eff["kind"] == "bar":
        boxes.append(_box("probe_bar", -w, w, front - depth, front, t))
    else:  # fork: a thin crossbar and two prongs either side of a notch
        prong, notch = float(eff["prong_um"]), float(eff["notch_um"])
        bar = depth * 0.4
        boxes.append(_box("probe_bar", -w, w, front - depth, front - depth + bar, t))
        for side, sx in (("l", -1), ("r", 1)):
            xa, xb = sorted((sx * notch / 2, sx * (notch / 2 + prong)))
            boxes.append(_box(f"probe_prong_{side}", xa, xb, front - depth + bar, front, t))
    return boxes


def _spring_boxes(g: RobotGeometry) -> list[Box]:
    """The drawn meander: beams along y, connectors alternately at the rear and the front,
    the arm from the stem to the innermost beam at the meander's front end."""
    t = g.thickness
    bw, gap, bl = g.spring_beam_width, g.spring_beam_gap, g.spring_beam_length
    x_out = g.window_half_width
    x_in = x_out - g.spring_meander_width
    yc = g.spring_y_centre
    boxes: list[Box] = []
    pitch = bw + gap
    n_beams = int((g.spring_meander_width - bw) // pitch) + 1
    y_front = yc + bl / 2 - bw / 2
    for side, sx in (("l", -1), ("r", 1)):
        xs = [x_in + bw / 2 + i * pitch for i in range(n_beams)]
        xs[-1] = x_out - bw / 2
        for i, x in enumerate(xs):
            boxes.append(Box(f"spring_{side}{i}", (sx * x, yc, t / 2), (bw / 2, bl / 2, t / 2)))
            if i + 1 < len(xs):  # the arm enters the inner beam at the front: first turn rear
                yy = yc + (bl / 2 - bw / 2) * (-1 if i % 2 == 0 else 1)
                xm = (x + xs[i + 1]) / 2
                boxes.append(
                    Box(
                        f"spring_{side}c{i}",
                        (sx * xm, yy, t / 2),
                        ((xs[i + 1] - x) / 2, bw / 2, t / 2),
                    )
                )
        arm_x0 = g.probe_stem_width / 2
        boxes.append(
            Box(
                f"spring_{side}arm",
                (sx * (arm_x0 + xs[0]) / 2, y_front, t / 2),
                ((xs[0] - arm_x0) / 2, bw / 2, t / 2),
            )
        )
    return boxes


# ---------------------------------------------------------------------------------------------
# The drawn meander (visual; ufsmm_sim.spring_drawing bends it)
# ---------------------------------------------------------------------------------------------

MEANDER_LEGS_PER_SIDE = 3
"""Legs (runs along y) of the drawn meander on each side of the stem. The rig's Fig. 6 frames
show four per side at ~87 um pitch on a meander 1.13 x W1 wide that reaches past its frame
(:mod:`ufsmm_sim.spring_drawing` documents the measurement); inside the twin's window (the
meander width x3 = 225 um from the rail, the inner leg 15 um clear of the probe disc) three
fit, at a 90 um pitch (45 um legs, 45 um gaps)."""

MEANDER_TURN_PIECES = 16
"""Straight pieces per drawn U-turn (half-ellipse): the chord error on the turn's outer edge
is under 0.3 um (a twentieth of a pixel)."""

MEANDER_CORNER_PIECES = 8
"""Straight pieces of the rounded corner (quarter circle) between the inner leg and the arm."""


@dataclass(frozen=True)
class MeanderStroke:
    """One run of the drawn meander's centreline (robot frame, m).

    Attributes
    ----------
    name : str
    role : str
        ``"fixed"`` (bonded to the frame: never moves), ``"probe"`` (carried rigidly by the
        probe) or ``"turn"`` (bends between its two ends).
    nodes : ndarray, shape (k, 2)
        Centreline points from the end nearer the frame towards the probe, m.
    weights : (float, float)
        Fraction of the probe's deflection its first and last node move by (0 at the frame,
        1 at the probe); ``fixed`` is (0, 0), ``probe`` (1, 1).
    """

    name: str
    role: str
    nodes: np.ndarray
    weights: tuple[float, float]


@dataclass(frozen=True)
class SpringMeander:
    """The drawn meander: per side one continuous centreline of constant width.

    Attributes
    ----------
    sides : tuple of tuple of MeanderStroke
        Left (-x) then right (+x) side, each its strokes in order from the frame to the stem.
    half_width : float
        Half the stroke width (d1 / 2), m.
    thickness : float
        PDMS thickness, m.
    rail_margin : float
        Width of the strip along each rail's inner face that only bonded strokes enter
        (:data:`RIGID_INSET_FROM_RAILS_M`: the trackers take it as rigid), m.
    """

    sides: tuple[tuple[MeanderStroke, ...], ...]
    half_width: float
    thickness: float
    rail_margin: float

    def centreline(self, side: int) -> np.ndarray:
        """The whole centreline of side ``side`` (0 left, 1 right), (k, 2) m, the strokes'
        shared end points once."""
        strokes = self.sides[side]
        pts = [strokes[0].nodes] + [s.nodes[1:] for s in strokes[1:]]
        return np.concatenate(pts)


def spring_meander(g: RobotGeometry) -> SpringMeander:
    """The drawn meander of one robot (see :mod:`ufsmm_sim.spring_drawing` for the reading of
    the rig's frames behind it).

    Per side, in the meander band ``[y_c - l2 / 2, y_c + l2 / 2]`` (the layout's spring
    centre, Fig. 2's beam length l2 = 122 um as the band's depth) and the meander width x3
    from the rail inwards: :data:`MEANDER_LEGS_PER_SIDE` legs at ``x_k = x_out - d1 / 2 - k p``
    (``p = (x3 - d1) / (n - 1)``), joined by U-turns that are half-ellipses of semi-axes
    ``(p / 2, b)``, ``b = (l2 - d1) / 2`` (the turn fills the band's depth; its legs are the
    ellipse's flanks), the first turn's apex at the front, the next at the rear. The outer
    leg runs from the band's rear edge up to mid-depth, flush against the rail (bonded to the
    frame); from the inner leg a quarter circle of radius ``b`` turns into the arm that runs
    along the front of the band to the probe stem. Turn ``k`` moves by ``k / (n - 1)`` of the
    deflection at its outer end and ``(k + 1) / (n - 1)`` at its inner end, except that the
    first turn's flank stays bonded to the rail as long as its strip lies within
    :data:`RIGID_INSET_FROM_RAILS_M` of the rail's face (its centreline at least
    ``d1 / 2 + inset`` from the face): :attr:`RobotShape.rigid_region_m` declares that margin
    unchanged by any deflection, and the feature tracker's keypoints and ECC alignment rely
    on it (a flank bending there moved the feature tracker's readings by ~0.3 px).

    Raises
    ------
    ConfigError
        A layout where the turns cannot be drawn at this width (an even leg count, or a turn
        so flat that its inner edge would fold: ``b^2 / (p / 2) <= d1 / 2``).
    """
    n = MEANDER_LEGS_PER_SIDE
    hw = g.spring_beam_width / 2
    depth = g.spring_beam_length
    if n < 3 or n % 2 == 0:
        raise ConfigError(f"the drawn meander needs an odd number >= 3 of legs per side, got {n}")
    x_out = g.window_half_width
    pitch = (g.spring_meander_width - 2 * hw) / (n - 1)
    a, b = pitch / 2, depth / 2 - hw
    if b <= 0 or b * b / a <= hw:
        raise ConfigError(
            f"a meander band {depth * 1e6:.0f} um deep and {pitch * 1e6:.0f} um leg pitch "
            f"folds the inner edge of {g.spring_beam_width * 1e6:.0f} um wide turns"
        )
    yc = g.spring_y_centre
    y_rear, y_front_c = yc - depth / 2, yc + b
    xs = [x_out - hw - k * pitch for k in range(n)]
    x_stem = g.probe_stem_width / 2
    if xs[-1] - b <= x_stem:
        raise ConfigError("the drawn meander's inner corner reaches the probe stem")
    phi = np.linspace(0.0, math.pi, MEANDER_TURN_PIECES + 1)
    corner = np.linspace(0.0, math.pi / 2, MEANDER_CORNER_PIECES + 1)
    sides = []
    for side, sx in (("l", -1.0), ("r", 1.0)):
        strokes = [
            MeanderStroke(
                f"spring_{side}leg", "fixed", np.array([[xs[0], y_rear], [xs[0], yc]]), (0, 0)
            )
        ]
        for k in range(n - 1):
            xc = (xs[k] + xs[k + 1]) / 2
            up = 1.0 if k % 2 == 0 else -1.0  # apex at the front, then at the rear
            w = (k / (n - 1), (k + 1) / (n - 1))
            ph = phi
            if k == 0:  # bonded to the rail where it lies in the rigid margin (see above)
                ph0 = math.acos((x_out - hw - RIGID_INSET_FROM_RAILS_M - xc) / a)
                kb = max(2, round(MEANDER_TURN_PIECES * ph0 / math.pi))
                bonded = np.linspace(0.0, ph0, kb + 1)
                strokes.append(
                    MeanderStroke(
                        f"spring_{side}t0b",
                        "turn",
                        np.c_[xc + a * np.cos(bonded), yc + up * b * np.sin(bonded)],
                        (0.0, 0.0),
                    )
                )
                ph = np.linspace(ph0, math.pi, MEANDER_TURN_PIECES - kb + 1)
            nodes = np.c_[xc + a * np.cos(ph), yc + up * b * np.sin(ph)]
            strokes.append(MeanderStroke(f"spring_{side}t{k}", "turn", nodes, w))
        xr = xs[-1] - b
        nodes = np.c_[xr + b * np.cos(corner), yc + b * np.sin(corner)]
        strokes.append(MeanderStroke(f"spring_{side}corner", "turn", nodes, (1.0, 1.0)))
        strokes.append(
            MeanderStroke(
                f"spring_{side}arm",
                "probe",
                np.array([[xr, y_front_c], [x_stem, y_front_c]]),
                (1, 1),
            )
        )
        sides.append(
            tuple(
                MeanderStroke(s.name, s.role, s.nodes * np.array([sx, 1.0]), s.weights)
                for s in strokes
            )
        )
    return SpringMeander(
        sides=tuple(sides),
        half_width=hw,
        thickness=g.thickness,
        rail_margin=RIGID_INSET_FROM_RAILS_M,
    )


def _rigid_region(g: RobotGeometry) -> np.ndarray:
    m = RIGID_MARGIN_M
    xo = g.width / 2 + m
    y0 = g.rear_plate_y[0] - m
    y1 = g.rails_y[1] + m
    xi = g.window_half_width - RIGID_INSET_FROM_RAILS_M
    yc = g.rear_plate_y[1] + RIGID_CUT_AHEAD_OF_LEDGE_M
    return np.array(
        [(-xo, y0), (xo, y0), (xo, y1), (xi, y1), (xi, yc), (-xi, yc), (-xi, y1), (-xo, y1)]
    )


def _disc_polygon(x: float, y: float, r: float, n: int = DISC_POLYGON_SIDES) -> np.ndarray:
    """A regular n-gon with the disc's exact area (radius scaled up), (n, 2)."""
    rr = r * math.sqrt(2 * math.pi / (n * math.sin(2 * math.pi / n)))
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.c_[x + rr * np.cos(t), y + rr * np.sin(t)]


def region_moments(polygons) -> tuple[float, np.ndarray, float]:
    """Area (m^2), centroid (2,) and polar area moment about the centroid (m^4) of the union
    of ``polygons`` (each (k, 2), m), overlaps counted once (shapely's exact polygon union,
    then the shoelace-type formulas over every ring, holes subtracting)."""
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    u = unary_union([Polygon(p) for p in polygons])
    geoms = list(getattr(u, "geoms", [u]))
    a = sx = sy = ixx = iyy = 0.0
    for g in geoms:
        for ring, sgn in [(g.exterior, 1.0)] + [(h, -1.0) for h in g.interiors]:
            v = np.asarray(ring.coords)[:-1]
            if _signed_area(v) < 0:  # orient CCW, then weight by sgn
                v = v[::-1]
            x, y = v[:, 0], v[:, 1]
            x1, y1 = np.roll(x, -1), np.roll(y, -1)
            cr = x * y1 - x1 * y
            a += sgn * cr.sum() / 2
            sx += sgn * np.sum((x + x1) * cr) / 6
            sy += sgn * np.sum((y + y1) * cr) / 6
            ixx += sgn * np.sum((y * y + y * y1 + y1 * y1) * cr) / 12
            iyy += sgn * np.sum((x * x + x * x1 + x1 * x1) * cr) / 12
    cen = np.array([sx / a, sy / a])
    j = ixx + iyy - a * float(cen @ cen)
    return float(a), cen, float(j)


def mean_distance_m(shape: RobotShape, pitch_m: float = 2e-6) -> float:
    """Mean distance of the footprint (frame + spring + probe) from its centroid,
    ``int |r| dA / A``, m: the lever of a uniformly loaded footprint's Coulomb turning
    friction (``mu W' r_mean``). A raster of pixel centres at ``pitch_m`` (shapely's
    vectorised point-in-polygon); its error is ~pitch^2 / r_mean relative, ~1e-5 at 2 um."""
    from shapely import contains_xy
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    polys = [b.corners_xy() for b in (*shape.frame, *shape.spring, *shape.probe)]
    polys.append(_disc_polygon(*shape.probe_disc))
    u = unary_union([Polygon(p) for p in polys])
    x0, y0, x1, y1 = u.bounds
    xs = np.arange(x0 + pitch_m / 2, x1, pitch_m)
    ys = np.arange(y0 + pitch_m / 2, y1, pitch_m)
    xx, yy = np.meshgrid(xs, ys)
    inside = contains_xy(u, xx, yy)
    cx, cy = shape.centroid_m
    return float(np.hypot(xx[inside] - cx, yy[inside] - cy).mean())


def _signed_area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2


def robot_shape(robot: Robot) -> RobotShape:
    """The :class:`RobotShape` of ``robot`` (cheap: compute once per consumer and keep it)."""
    g = robot.geometry
    frame, probe, spring = _frame_boxes(g), _probe_boxes(g, robot.end_effector), _spring_boxes(g)
    disc = (g.probe_fiducial[0], g.probe_fiducial[1], g.probe_disc_diameter / 2)
    disc_poly = _disc_polygon(*disc)
    probe_polys = [b.corners_xy() for b in probe] + [disc_poly]
    area, centroid, jpolar = region_moments(
        [b.corners_xy() for b in (*frame, *spring)] + probe_polys
    )
    probe_area, _, _ = region_moments(probe_polys)
    xi = g.window_half_width
    s0, s1 = g.spring_region_y
    spring_region = _box("spring_region", -xi, xi, s0, s1, g.thickness)
    ni_c = (*g.ni_centre, g.thickness + g.ni_thickness / 2)
    ni = Box("nickel", ni_c, (g.ni_width / 2, g.ni_height / 2, g.ni_thickness / 2))
    return RobotShape(
        frame=tuple(frame),
        probe=tuple(probe),
        probe_disc=disc,
        spring=tuple(spring),
        spring_region=spring_region,
        ni=ni,
        area_m2=area,
        centroid_m=(float(centroid[0]), float(centroid[1])),
        polar_moment_m4=jpolar,
        probe_area_m2=probe_area,
        ni_centre_m=tuple(float(v) for v in ni_c),
        body_fiducial_m=tuple(g.body_fiducial),
        probe_fiducial_m=tuple(g.probe_fiducial),
        fiducial_radius_m=g.fiducial_diameter / 2,
        probe_front_m=g.probe_front_y,
        travel_m=tuple(g.travel),
        rigid_region_m=_rigid_region(g),
        spring_meander=spring_meander(g),
    )


def check_deflection(robot: Robot, deflection_m) -> tuple[float, float]:
    """The spring deflection ``(dx, dy)`` (robot frame, m) if it lies within the robot's hard
    stops (+-range / K per axis, where its rigid stop faces are), else ``ValueError`` naming
    the limits. One check for ``SimBackend.set_deflection`` and ``ufsmm-sim render``."""
    vals = tuple(float(v) for v in deflection_m)
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"deflection must be 2 finite numbers (dx, dy) in m, got {deflection_m!r}")
    dx, dy = vals
    lim = robot.deflection_limit_m
    if abs(dx) > lim[0] or abs(dy) > lim[1]:
        raise ValueError(
            f"deflection ({dx * 1e6:.1f}, {dy * 1e6:.1f}) um outside the hard stops "
            f"+/-({lim[0] * 1e6:.1f}, {lim[1] * 1e6:.1f}) um of robot {robot.robot_id} "
            "(range / K per axis)"
        )
    return dx, dy


def ni_magnet(robot: Robot, moment_scale: float = 1.0):
    """The robot's Ni body as a soft magnet (Fig. 2 box, Ms of nickel).

    ``moment_scale`` multiplies its magnetic volume at fixed shape: the identifiable
    "effective Ni moment" (the real body's thickness, purity and glue line are unknown).
    """
    from ufsmm_sim.magnetics import NI_MS_A_M, SoftMagnet

    g = robot.geometry
    return SoftMagnet(
        size_m=(g.ni_width, g.ni_height, g.ni_thickness), Ms=NI_MS_A_M, volume_scale=moment_scale
    )


def film_drag_N_s_m(robot: Robot, rig: Rig) -> float:
    """Thin-film drag coefficient ``mu A / h`` of robot + probe on the dish floor, N s/m."""
    return robot_shape(robot).film_drag_N_s_m(
        rig.dish.fluid_viscosity_Pa_s, rig.substrate.film_gap_m
    )
