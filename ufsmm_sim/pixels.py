"""The one pixel <-> dish mapping of the overhead camera (twin and rig alike).

The camera is orthographic, looks straight down and is centred on the dish centre. With
``W x H`` pixels of size ``p`` at the sample (default 1280 x 1024, 6.17 um), pixel
``(col, row)`` (row 0 at the top, integer = pixel centre) sees dish point::

    x = (col - (W - 1) / 2) * p          col = (W - 1) / 2 + x / p
    y = ((H - 1) / 2 - row) * p          row = (H - 1) / 2 - y / p

i.e. image x runs along dish +x and image rows along dish -y. An ROI frame carries the
full-sensor pixel of its top-left corner (``origin_px``), so the same functions apply to it.
The camera twin renders with this mapping (tested against rendered fiducials); trackers, the
part detector, the console and the scenario runner read it from here.

Only numpy: usable on the rig without MuJoCo or OpenCV.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.catalog import CameraConfig


def world_to_px(xy_m, cam: CameraConfig, origin_px: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Dish coordinates (m), shape (..., 2) -> pixel (col, row), shape (..., 2), float.

    ``origin_px`` is the full-sensor pixel of an ROI's top-left corner.
    """
    xy = np.asarray(xy_m, dtype=float)
    col = (cam.width_px - 1) / 2 + xy[..., 0] / cam.pixel_size_m - origin_px[0]
    row = (cam.height_px - 1) / 2 - xy[..., 1] / cam.pixel_size_m - origin_px[1]
    return np.stack([col, row], axis=-1)


def px_to_world(px, cam: CameraConfig, origin_px: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Inverse of :func:`world_to_px`: pixel (col, row) (..., 2) -> dish (x, y) in m."""
    px = np.asarray(px, dtype=float)
    x = (px[..., 0] + origin_px[0] - (cam.width_px - 1) / 2) * cam.pixel_size_m
    y = ((cam.height_px - 1) / 2 - (px[..., 1] + origin_px[1])) * cam.pixel_size_m
    return np.stack([x, y], axis=-1)


def robot_vec_to_px(v, theta_rad: float) -> np.ndarray:
    """A robot-frame vector (..., 2) at heading ``theta_rad`` -> image vector (col, row) in
    the same length unit (rows run along dish -y)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0] * c - v[..., 1] * s, -(v[..., 0] * s + v[..., 1] * c)], -1)


def px_vec_to_robot(v, theta_rad: float) -> np.ndarray:
    """Inverse of :func:`robot_vec_to_px`: image vector (col, row) -> robot frame."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    v = np.asarray(v, dtype=float)
    dx, dy = v[..., 0], -v[..., 1]  # image -> dish
    return np.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def view_half_extent_m(cam: CameraConfig) -> tuple[float, float]:
    """Half width and half height of the camera's view at the dish, m."""
    return cam.width_px * cam.pixel_size_m / 2, cam.height_px * cam.pixel_size_m / 2


def square_roi(
    centre_px, size_px: int, cam: CameraConfig, grid_px: int = 1
) -> tuple[int, int, int, int]:
    """A ``size_px`` square sensor window ``(col0, row0, w, h)`` centred near ``centre_px``,
    its corner on a ``grid_px`` grid (a steady background for trackers), inside the sensor."""
    size_px = int(size_px)
    if not 0 < size_px <= min(cam.width_px, cam.height_px):
        raise ValueError(
            f"ROI size {size_px} px must be in 1..{min(cam.width_px, cam.height_px)} (the sensor)"
        )
    g = max(1, int(grid_px))
    c0 = round((centre_px[0] - size_px / 2) / g) * g
    r0 = round((centre_px[1] - size_px / 2) / g) * g
    c0 = int(min(max(c0, 0), cam.width_px - size_px))
    r0 = int(min(max(r0, 0), cam.height_px - size_px))
    return (c0, r0, size_px, size_px)
