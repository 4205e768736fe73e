"""Which part of the sensor the loop asks the backend for, frame by frame.

Rendering (twin) and tracking cost grow with the pixels, so between full frames the loop asks
only for a window around the *tracked* robot (never its true pose: the same code runs on the
rig, where the window is a crop). A view sees the tracker's readings through :meth:`update`.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.backend import Roi
from ufsmm_sim.catalog import CameraConfig
from ufsmm_sim.pixels import square_roi


class TrackingView:
    """Full frames while the tracker acquires (the first ``baseline_frames``, after a loss)
    and every ``full_every``-th frame; else a ``roi_px`` window centred on the last tracked
    position, its corner on a ``grid_px`` grid (a steady background for the tracker).

    Parameters
    ----------
    cam : CameraConfig
    roi_px : int
        Window side, px.
    full_every : int or None
        Period of full frames (e.g. for a lossless session recording); None: only when needed.
    baseline_frames : int
    grid_px : int
    """

    def __init__(
        self,
        cam: CameraConfig,
        roi_px: int = 384,
        full_every: int | None = 16,
        baseline_frames: int = 5,
        grid_px: int = 16,
    ) -> None:
        if full_every is not None and full_every < 1:
            raise ValueError(f"full_every must be >= 1 or None, got {full_every!r}")
        self.cam = cam
        self.roi_px = int(roi_px)
        self.full_every = full_every
        self.baseline_frames = int(baseline_frames)
        self.grid_px = int(grid_px)
        self._i = 0
        self._ok = False
        # the sensor centre until the tracker has reported a position
        self._px = ((cam.width_px - 1) / 2, (cam.height_px - 1) / 2)

    def roi(self, index: int) -> Roi | None:
        self._i = index
        periodic = self.full_every is not None and index % self.full_every == 0
        if index < self.baseline_frames or periodic or not self._ok:
            return None
        return square_roi(self._px, self.roi_px, self.cam, self.grid_px)

    def update(self, reading) -> None:
        # baseline readings are not ok (no force yet) but carry the pose: the first window
        # must be cut around the robot, not around the image centre
        self._ok = bool(reading.ok) or self._i < self.baseline_frames
        if math.isfinite(reading.x_px) and math.isfinite(reading.y_px):
            self._px = (reading.x_px, reading.y_px)


class FollowView:
    """A ``view_px`` window that follows the tracked robot with a dead zone, so the background
    stays still while the robot moves inside it (the console's stream); full frames until
    the tracker has a position, and after a loss (the baseline readings of the first
    ``baseline_frames`` are not ok but carry the pose).

    The dead zone is at most a quarter of the window, less where the robot's rotated footprint
    (radius ``robot_radius_m``) plus one frame of motion and the tracker's margin (24 px)
    would reach the window's edge: the tracker fails honestly on a robot touching the border.
    """

    def __init__(
        self,
        cam: CameraConfig,
        view_px: int = 384,
        robot_radius_m: float = 0.72e-3,
        baseline_frames: int = 5,
    ) -> None:
        self.cam = cam
        self.baseline_frames = int(baseline_frames)
        self._i = 0
        self.view_px = int(view_px)
        half = self.view_px / 2
        radius_px = robot_radius_m / cam.pixel_size_m
        self.dead_px = max(0.0, min(self.view_px / 4, half - radius_px - 24.0))
        self._centre: list[float] | None = None
        self._ok = False

    def roi(self, index: int) -> Roi | None:
        self._i = index
        if not self._ok or self._centre is None:
            return None
        return square_roi(self._centre, self.view_px, self.cam)

    def update(self, reading) -> None:
        ok = bool(reading.ok) or self._i < self.baseline_frames
        self._ok = ok and math.isfinite(reading.x_px) and math.isfinite(reading.y_px)
        if not self._ok:
            return
        pos = (reading.x_px, reading.y_px)
        if self._centre is None:
            self._centre = list(pos)
        for i, v in enumerate(pos):
            d = v - self._centre[i]
            if abs(d) > self.dead_px:
                self._centre[i] += d - math.copysign(self.dead_px, d)
        # keep the centre where the window fits on the sensor
        h = self.view_px / 2
        lim = (self.cam.width_px - h, self.cam.height_px - h)
        self._centre = [float(np.clip(c, h, m)) for c, m in zip(self._centre, lim, strict=True)]

    def recentre(self) -> None:
        """Forget the window (the next frame is full)."""
        self._centre = None
        self._ok = False
