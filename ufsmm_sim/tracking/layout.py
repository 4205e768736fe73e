"""The robot's shapes in robot-frame pixels for one camera: what the colour tracker looks for.

Everything here is derived from :class:`ufsmm_sim.geometry.RobotShape` (itself derived from
``models/robot_geometry.yaml``) and the camera's pixel size, once per tracker, so a change of
the robot's geometry file reaches the tracker without touching it.

Frame and units
---------------
Robot frame (origin at the footprint centre, +y from the body towards the probe, +x to the
robot's right) scaled to **pixels** (``metres / pixel_size_m``). Image vectors (column, row)
follow from :func:`ufsmm_sim.pixels.robot_vec_to_px` (rows run along dish -y).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufsmm_sim.catalog import CameraConfig, Robot
from ufsmm_sim.geometry import Box, RobotShape, robot_shape

CORE_SHRINK_PX = 1.5
"""The rigid boxes are shrunk by this much for the footprint-darkness check, so that the
anti-aliased rim of the silhouette does not count as "lighter than silicon"."""

PROBE_CLEARANCE_PX = 2.0
"""Margin around the probe's boxes (and the fiducials) that the darkness check leaves out."""


@dataclass(frozen=True)
class Edge:
    """A straight outer edge of the robot's frame, robot-frame px.

    Attributes
    ----------
    start, end : ndarray, shape (2,)
        End points, px.
    normal : ndarray, shape (2,)
        Unit normal pointing out of the robot (towards the background).
    """

    start: np.ndarray
    end: np.ndarray
    normal: np.ndarray

    @property
    def length(self) -> float:
        return float(np.hypot(*(self.end - self.start)))

    @property
    def direction(self) -> np.ndarray:
        """Unit vector from ``start`` to ``end``."""
        return (self.end - self.start) / self.length

    def points(self, step_px: float, clear_px: float) -> np.ndarray:
        """Points along the edge every ``step_px``, ``clear_px`` away from both ends, (n, 2)."""
        s = np.arange(clear_px, self.length - clear_px + 1e-9, step_px)
        return self.start[None, :] + s[:, None] * self.direction[None, :]


@dataclass(frozen=True)
class RobotLayout:
    """The robot for the tracker, robot-frame pixels (see the module docstring).

    Attributes
    ----------
    body_fiducial, probe_fiducial : ndarray, shape (2,)
        Fiducial centres (the probe's at zero deflection), px.
    fiducial_radius : float
        px.
    probe_disc_radius : float
        Radius of the probe's dark disc under its fiducial, px.
    half_extent : ndarray, shape (2,)
        Half width and half height of the footprint, px.
    rigid_region : ndarray, shape (8, 2)
        :attr:`RobotShape.rigid_region_m` in px (what no deflection or contact changes).
    rigid_core : tuple of ndarray, each (4, 2)
        Frame boxes and the Ni body, shrunk by :data:`CORE_SHRINK_PX`: the footprint whose
        darkness is checked for something lying on the robot.
    probe_boxes : tuple of ndarray, each (4, 2)
        The probe's boxes relative to the probe fiducial, grown by
        :data:`PROBE_CLEARANCE_PX` (they move with the deflection).
    outer_edges : tuple of Edge
        The frame's long straight outer edges (both sides and the rear) that the heading is
        fitted on: nothing the probe touches reaches them.
    deflection_limit : ndarray, shape (2,)
        Hard stop per axis (range / K), px.
    fiducial_rims : dict
        ``{"body": ..., "probe": ...}``: width of the dark silicon that surrounds each
        fiducial on the robot, px (the probe's disc around the probe fiducial, moving with
        it; for the body fiducial the distance to the edge of the frame box under it).
    """

    body_fiducial: np.ndarray
    probe_fiducial: np.ndarray
    fiducial_radius: float
    probe_disc_radius: float
    half_extent: np.ndarray
    rigid_region: np.ndarray
    rigid_core: tuple[np.ndarray, ...]
    probe_boxes: tuple[np.ndarray, ...]
    outer_edges: tuple[Edge, ...]
    deflection_limit: np.ndarray
    fiducial_rims: dict[str, float]

    @property
    def u_nominal(self) -> np.ndarray:
        """Body -> probe fiducial vector at zero deflection, px (2,)."""
        return self.probe_fiducial - self.body_fiducial

    @property
    def fiducial_area(self) -> float:
        """Area of one fiducial disc, px^2."""
        return float(np.pi * self.fiducial_radius**2)

    @property
    def reach_from_body(self) -> float:
        """Largest distance from the body fiducial to a point of the footprint, px: a window
        of this half size around the body fiducial holds the robot at any heading."""
        hx, hy = self.half_extent
        corners = np.array([(sx * hx, sy * hy) for sx in (-1, 1) for sy in (-1, 1)])
        return float(np.max(np.hypot(*(corners - self.body_fiducial).T)))


def _outer_edges(frame: tuple[Box, ...], px: float) -> tuple[Edge, ...]:
    """Left, right and rear outer edges of the union of the frame boxes, px.

    Each edge lies on one side of the frame's bounding box and spans the longest run of that
    side that frame boxes actually reach (so a notch in the outline is not taken as edge).
    """
    corners = np.array([b.corners_xy() for b in frame]) / px  # (n, 4, 2)
    lo, hi = corners.min(axis=1), corners.max(axis=1)  # per box (n, 2)
    x0, y0 = lo.min(axis=0)
    x1, _ = hi.max(axis=0)
    tol = 1e-6

    def span(on_side: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        runs = sorted(zip(a[on_side], b[on_side], strict=True))
        best, cur = (0.0, 0.0), list(runs[0])
        for s, e in runs[1:]:
            if s <= cur[1] + tol:
                cur[1] = max(cur[1], e)
            else:
                best = max(best, tuple(cur), key=lambda r: r[1] - r[0])
                cur = [s, e]
        return max(best, tuple(cur), key=lambda r: r[1] - r[0])

    ly0, ly1 = span(np.abs(lo[:, 0] - x0) < tol, lo[:, 1], hi[:, 1])
    ry0, ry1 = span(np.abs(hi[:, 0] - x1) < tol, lo[:, 1], hi[:, 1])
    bx0, bx1 = span(np.abs(lo[:, 1] - y0) < tol, lo[:, 0], hi[:, 0])
    return (
        Edge(np.array([x0, ly0]), np.array([x0, ly1]), np.array([-1.0, 0.0])),
        Edge(np.array([x1, ry0]), np.array([x1, ry1]), np.array([1.0, 0.0])),
        Edge(np.array([bx0, y0]), np.array([bx1, y0]), np.array([0.0, -1.0])),
    )


def robot_layout(
    robot: Robot, camera: CameraConfig, shape: RobotShape | None = None
) -> RobotLayout:
    """The :class:`RobotLayout` of ``robot`` seen by ``camera``.

    Parameters
    ----------
    robot : Robot
    camera : CameraConfig
        Only ``pixel_size_m`` is used.
    shape : RobotShape, optional
        The robot's shape if already built (:func:`ufsmm_sim.geometry.robot_shape`).
    """
    shape = shape or robot_shape(robot)
    px = camera.pixel_size_m
    probe_fid = np.array(shape.probe_fiducial_m)
    grow, shrink = PROBE_CLEARANCE_PX * px, -CORE_SHRINK_PX * px
    rigid = (*shape.frame, shape.ni)
    g = robot.geometry
    r = shape.fiducial_radius_m
    bx, by = shape.body_fiducial_m
    under = [
        b for b in shape.frame if np.all(np.abs((bx, by) - np.array(b.centre[:2])) < b.half[:2])
    ]
    body_rim = (
        min(
            (
                min(b.half[0] - abs(bx - b.centre[0]), b.half[1] - abs(by - b.centre[1]))
                for b in under
            ),
            default=r,
        )
        - r
    )
    return RobotLayout(
        body_fiducial=np.array(shape.body_fiducial_m) / px,
        probe_fiducial=probe_fid / px,
        fiducial_radius=shape.fiducial_radius_m / px,
        probe_disc_radius=shape.probe_disc[2] / px,
        half_extent=np.array([g.width, g.height]) / 2 / px,
        rigid_region=np.asarray(shape.rigid_region_m) / px,
        rigid_core=tuple(b.corners_xy(shrink) / px for b in rigid),
        probe_boxes=tuple((b.corners_xy(grow) - probe_fid) / px for b in shape.probe),
        outer_edges=_outer_edges(shape.frame, px),
        deflection_limit=np.asarray(robot.deflection_limit_m, dtype=float) / px,
        fiducial_rims={"body": body_rim / px, "probe": (shape.probe_disc[2] - r) / px},
    )
