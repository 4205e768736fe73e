"""Pose prediction between frames, the search window it gives, and the motion blur it implies.

The tracker keeps the last two measured poses (time, origin pixel, heading) and predicts the
next one at constant velocity; the same prediction places the search window, the expected
fiducials, and the expected motion blur (image velocity x exposure time). Only numpy.

Image conventions: pixel vectors are (column, row), rows run along dish -y, so a heading
``theta`` (counter-clockwise in the dish) turns image vectors clockwise on screen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.pixels import robot_vec_to_px


@dataclass(frozen=True)
class Pose:
    """A robot pose in the image: origin pixel (full sensor) and heading.

    Attributes
    ----------
    t_s : float
        Frame time, s.
    origin : ndarray, shape (2,)
        Robot-frame origin (footprint centre), full-sensor pixel (col, row).
    theta : float
        Heading, rad (dish frame; unwrapped along a track).
    """

    t_s: float
    origin: np.ndarray
    theta: float

    def to_image(self, local_px) -> np.ndarray:
        """Robot-frame points (..., 2) px -> full-sensor pixels (..., 2)."""
        return self.origin + robot_vec_to_px(local_px, self.theta)


@dataclass(frozen=True)
class Motion:
    """Image velocity of the robot, from two tracked poses.

    Attributes
    ----------
    velocity : ndarray, shape (2,)
        Velocity of the robot-frame origin, px/s (col, row).
    omega : float
        Turn rate, rad/s (dish frame, counter-clockwise positive).
    """

    velocity: np.ndarray
    omega: float

    def at(self, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Image velocity (..., 2) px/s of image points (..., 2) on the robot.

        A dish-frame turn ``omega`` moves a point at image offset ``(dc, dr)`` from the
        origin with image velocity ``omega * (dr, -dc)`` (rows run along dish -y).
        """
        r = np.asarray(points, dtype=float) - origin
        return self.velocity + self.omega * np.stack([r[..., 1], -r[..., 0]], axis=-1)


class PoseTrack:
    """The last two measured poses and the constant-velocity prediction from them."""

    def __init__(self) -> None:
        self._poses: list[Pose] = []

    def __bool__(self) -> bool:
        return bool(self._poses)

    def clear(self) -> None:
        """Forget the track (the next frame searches without a prediction)."""
        self._poses.clear()

    def push(self, t_s: float, origin, theta: float) -> None:
        """Add a measured pose; the heading is unwrapped against the previous one."""
        if self._poses:
            prev = self._poses[-1].theta
            theta = prev + math.remainder(theta - prev, 2 * math.pi)
        self._poses.append(Pose(float(t_s), np.asarray(origin, dtype=float), float(theta)))
        del self._poses[:-2]

    @property
    def last(self) -> Pose | None:
        return self._poses[-1] if self._poses else None

    def motion(self) -> Motion | None:
        """Velocity between the last two poses, or None with fewer than two."""
        if len(self._poses) < 2:
            return None
        p0, p1 = self._poses
        dt = p1.t_s - p0.t_s
        if not dt > 0:
            return None
        return Motion((p1.origin - p0.origin) / dt, (p1.theta - p0.theta) / dt)

    def predict(self, t_s: float) -> Pose | None:
        """The pose at ``t_s`` at constant velocity (the last pose if only one is known)."""
        last = self.last
        if last is None:
            return None
        m = self.motion()
        if m is None:
            return Pose(t_s, last.origin, last.theta)
        dt = t_s - last.t_s
        return Pose(t_s, last.origin + m.velocity * dt, last.theta + m.omega * dt)


def footprint_window(
    poses: list[Pose],
    half_extent: np.ndarray,
    scale: float,
    origin_px: tuple[int, int],
    size: tuple[int, int],
) -> tuple[int, int, int, int] | None:
    """Axis-aligned search window around one or more poses, frame-local pixels.

    The tracker passes the last measured pose and the constant-velocity prediction: the
    window around their union holds the robot whether it went on, stopped, or reversed (a
    drag-dominated robot reverses as fast as the coils switch; at 12 mm/s the prediction is
    then 2 x 48 px off, the last pose 48 px).

    Parameters
    ----------
    poses : list of Pose
        Poses (full-sensor pixels).
    half_extent : ndarray, shape (2,)
        Half width and height of the robot's footprint, px.
    scale : float
        Window size relative to the footprint rotated to each pose's heading.
    origin_px : (int, int)
        Full-sensor pixel of the frame's top-left corner.
    size : (int, int)
        Frame width and height, px.

    Returns
    -------
    (c0, r0, c1, r1) or None
        The window clipped to the frame, or None if less than 16 px remain on a side.
    """
    hx, hy = half_extent
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for pose in poses:
        c, s = abs(math.cos(pose.theta)), abs(math.sin(pose.theta))
        half = np.array([hx * c + hy * s, hx * s + hy * c]) * scale
        centre = pose.origin - origin_px
        lo, hi = np.minimum(lo, centre - half), np.maximum(hi, centre + half)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return clipped_window(centre[0], centre[1], half[0], half[1], size)


def clipped_window(
    cx: float, cy: float, half_w: float, half_h: float, size: tuple[int, int]
) -> tuple[int, int, int, int] | None:
    """Window ``(c0, r0, c1, r1)`` of half sizes ``half_w, half_h`` px about ``(cx, cy)``,
    clipped to a frame of ``size = (w, h)``; None if less than 16 px remain on a side."""
    w, h = size
    c0, r0 = int(max(0, cx - half_w)), int(max(0, cy - half_h))
    c1, r1 = int(min(w, cx + half_w + 1)), int(min(h, cy + half_h + 1))
    if c1 - c0 < 16 or r1 - r0 < 16:
        return None
    return (c0, r0, c1, r1)
