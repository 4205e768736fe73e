"""Robot geometry derived once from the Fig. 2 reading: shapes, footprint, centres, regions.

Everything that the MJCF builder, the camera twin, the trackers, the part detector, the
controller and the console need to know about *where things are on the robot* is computed
here, from :class:`ufsmm_sim.catalog.RobotGeometry` (``models/robot_geometry.yaml``) alone.
The module imports neither MuJoCo nor the renderer, so controllers and trackers can use it on
the rig.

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

from ufsmm_sim.catalog import Rig, Robot

RIGID_MARGIN_M = 15e-6
"""Margin of :attr:`RobotShape.rigid_region_m` around the frame and rails."""
RIGID_CUT_ABOVE_NI_M = 30e-6
"""The rigid region's inner cut lies this far above the Ni body's top (in the empty gap
between the Ni body and the probe disc)."""
RIGID_INSET_FROM_RAILS_M = 25e-6
"""The rigid region's inner cut lies this far inside the rails' inner edges."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box of a body, robot/part frame, SI: centre (x, y, z), half sizes."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]

    @property
    def volume_m3(self) -> float:
        return 8 * self.half[0] * self.half[1] * self.half[2]

    def corners_xy(self, grow_m: float = 0.0) -> np.ndarray:
        """The box's outline in the plane, grown by ``grow_m`` on every side, (4, 2), m."""
        (cx, cy, _), (hx, hy, _) = self.centre, self.half
        hx, hy = hx + grow_m, hy + grow_m
        return np.array(
            [[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]]
        )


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


def footprint_moments(
    boxes, discs: tuple[tuple[float, float, float], ...] = ()
) -> tuple[float, np.ndarray, float]:
    """Area (m^2), centroid (2,), polar area moment about the centroid (m^4) of a union of
    non-overlapping boxes plus discs ``(x, y, r)``."""
    items = []
    for b in boxes:
        a, c = 4 * b.half[0] * b.half[1], np.array(b.centre[:2])
        j0 = a * ((2 * b.half[0]) ** 2 + (2 * b.half[1]) ** 2) / 12
        items.append((a, c, j0))
    for x, y, r in discs:
        a = math.pi * r * r
        items.append((a, np.array([x, y]), a * r * r / 2))
    area = sum(i[0] for i in items)
    cen = sum(i[0] * i[1] for i in items) / area
    j = sum(i[2] + i[0] * float(np.sum((i[1] - cen) ** 2)) for i in items)
    return area, cen, j


@dataclass(frozen=True)
class RobotShape:
    """The robot's shapes and derived places, robot frame, SI (see the module docstring).

    Build with :func:`robot_shape`.

    Attributes
    ----------
    frame : tuple of Box
        Rigid silicon frame (rear plate and the two rails).
    probe : tuple of Box
        Rigid probe (stem and end-effector) at zero deflection.
    probe_disc : (x, y, r)
        The probe's disc under the probe fiducial.
    spring : tuple of Box
        The PDMS meanders (drawn, not colliding).
    ni : Box
        The nickel body (on top of the frame).
    area_m2, centroid_m, polar_moment_m4
        Footprint of frame + probe: area, centroid (the drag centre: where the film drag acts
        and what the robot turns about) and polar area moment about it.
    probe_area_m2 : float
        The probe's own footprint (its film drag damps the spring mode).
    ni_centre_m : (x, y, z)
        Centre of the Ni body; z is its height above the dish floor.
    body_fiducial_m, probe_fiducial_m : (x, y)
        Fiducial centres (the probe's at zero deflection).
    fiducial_radius_m : float
    probe_front_m : float
        Robot-frame y of the probe's front face at zero deflection.
    rigid_region_m : ndarray, shape (8, 2)
        Polygon around the rear plate, Ni body and rails (margin :data:`RIGID_MARGIN_M`) with
        the spring window cut out: what no deflection or contact changes in the image.
    """

    frame: tuple[Box, ...]
    probe: tuple[Box, ...]
    probe_disc: tuple[float, float, float]
    spring: tuple[Box, ...]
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
    rigid_region_m: np.ndarray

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


def _frame_boxes(robot: Robot) -> list[Box]:
    g = robot.geometry
    t = g.thickness
    (x0, x1), (y0, y1) = g.rear_plate_x, g.rear_plate_y
    boxes = [
        Box(
            "frame_rear",
            ((x0 + x1) / 2, (y0 + y1) / 2, t / 2),
            ((x1 - x0) / 2, (y1 - y0) / 2, t / 2),
        )
    ]
    ry0, ry1 = g.rails_y
    rx = g.width / 2 - g.rail_width / 2
    for side, sx in (("l", -1), ("r", 1)):
        boxes.append(
            Box(
                f"frame_rail_{side}",
                (sx * rx, (ry0 + ry1) / 2, t / 2),
                (g.rail_width / 2, (ry1 - ry0) / 2, t / 2),
            )
        )
    return boxes


def _probe_boxes(robot: Robot) -> list[Box]:
    g = robot.geometry
    t = g.thickness
    eff = g.end_effectors[robot.end_effector]
    front, depth = g.probe_front_y, g.probe_depth
    disc_y = g.probe_fiducial[1]
    stem_y0, stem_y1 = disc_y, front - depth
    boxes = [
        Box(
            "probe_stem",
            (0, (stem_y0 + stem_y1) / 2, t / 2),
            (g.probe_stem_width / 2, (stem_y1 - stem_y0) / 2, t / 2),
        )
    ]
    w = float(eff["width_um"])
    if eff["kind"] == "bar":
        boxes.append(Box("probe_bar", (0, front - depth / 2, t / 2), (w / 2, depth / 2, t / 2)))
    else:  # fork: a thin crossbar and two prongs either side of a notch
        prong, notch = float(eff["prong_um"]), float(eff["notch_um"])
        bar = depth * 0.4
        boxes.append(Box("probe_bar", (0, front - depth + bar / 2, t / 2), (w / 2, bar / 2, t / 2)))
        ph = (depth - bar) / 2
        for side, sx in (("l", -1), ("r", 1)):
            cx = sx * (notch / 2 + prong / 2)
            boxes.append(
                Box(f"probe_prong_{side}", (cx, front - ph, t / 2), (prong / 2, ph, t / 2))
            )
    return boxes


def _spring_boxes(robot: Robot) -> list[Box]:
    g = robot.geometry
    t = g.thickness
    bw, gap, bl = g.spring_beam_width, g.spring_beam_gap, g.spring_beam_length
    x_out = g.width / 2 - g.rail_width
    x_in = x_out - g.spring_meander_width
    yc = g.spring_y_centre
    boxes: list[Box] = []
    pitch = bw + gap
    n_beams = int((g.spring_meander_width - bw) // pitch) + 1
    for side, sx in (("l", -1), ("r", 1)):
        xs = [x_in + bw / 2 + i * pitch for i in range(n_beams)]
        xs[-1] = x_out - bw / 2
        for i, x in enumerate(xs):
            boxes.append(Box(f"spring_{side}{i}", (sx * x, yc, t / 2), (bw / 2, bl / 2, t / 2)))
            if i + 1 < len(xs):  # connector alternately at the top and bottom of the beams
                yy = yc + (bl / 2 - bw / 2) * (1 if i % 2 == 0 else -1)
                xm = (x + xs[i + 1]) / 2
                boxes.append(
                    Box(
                        f"spring_{side}c{i}",
                        (sx * xm, yy, t / 2),
                        ((xs[i + 1] - x) / 2, bw / 2, t / 2),
                    )
                )
        # arm from the innermost beam to the probe stem
        arm_x0 = g.probe_stem_width / 2
        boxes.append(
            Box(
                f"spring_{side}arm",
                (sx * (arm_x0 + x_in) / 2, yc, t / 2),
                ((x_in - arm_x0) / 2 + bw / 2, bw / 2, t / 2),
            )
        )
    return boxes


def _rigid_region(robot: Robot, ni: Box) -> np.ndarray:
    g = robot.geometry
    m = RIGID_MARGIN_M
    xo = g.width / 2 + m
    y0 = g.rear_plate_y[0] - m
    y1 = g.rails_y[1] + m
    xi = g.width / 2 - g.rail_width - RIGID_INSET_FROM_RAILS_M
    ni_top = ni.centre[1] + ni.half[1]
    yc = max(ni_top, g.rear_plate_y[1]) + RIGID_CUT_ABOVE_NI_M
    return np.array(
        [(-xo, y0), (xo, y0), (xo, y1), (xi, y1), (xi, yc), (-xi, yc), (-xi, y1), (-xo, y1)]
    )


def robot_shape(robot: Robot) -> RobotShape:
    """The :class:`RobotShape` of ``robot`` (cheap: compute once per consumer and keep it)."""
    g = robot.geometry
    frame, probe, spring = _frame_boxes(robot), _probe_boxes(robot), _spring_boxes(robot)
    disc = (g.probe_fiducial[0], g.probe_fiducial[1], g.probe_disc_diameter / 2)
    area, centroid, jpolar = footprint_moments(frame + probe, (disc,))
    probe_area, _, _ = footprint_moments(probe, (disc,))
    ni_c = (*g.ni_centre, g.thickness + g.ni_thickness / 2)
    ni = Box("nickel", ni_c, (g.ni_width / 2, g.ni_height / 2, g.ni_thickness / 2))
    return RobotShape(
        frame=tuple(frame),
        probe=tuple(probe),
        probe_disc=disc,
        spring=tuple(spring),
        ni=ni,
        area_m2=float(area),
        centroid_m=(float(centroid[0]), float(centroid[1])),
        polar_moment_m4=float(jpolar),
        probe_area_m2=float(probe_area),
        ni_centre_m=tuple(float(v) for v in ni_c),
        body_fiducial_m=tuple(g.body_fiducial),
        probe_fiducial_m=tuple(g.probe_fiducial),
        fiducial_radius_m=g.fiducial_diameter / 2,
        probe_front_m=g.probe_front_y,
        rigid_region_m=_rigid_region(robot, ni),
    )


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
