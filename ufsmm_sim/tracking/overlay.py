"""Live overlay of the paper's force guiding: pose, fiducials, force text green below the
threshold and red above it, and a small force bar."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.forces import over_threshold
from ufsmm_sim.tracking.reading import ForceReading

GREEN = (0, 200, 0)
RED = (230, 0, 0)
GREY = (160, 160, 160)


def reading_over_threshold(r: ForceReading, threshold_uN: float, mode: str = "magnitude") -> bool:
    """Whether an ok reading is above ``threshold_uN`` on the threshold's axis ``mode``
    (:func:`ufsmm_sim.forces.over_threshold`)."""
    return bool(r.ok) and over_threshold((r.fx_uN, r.fy_uN), threshold_uN, mode)


def draw_overlay(
    rgb: np.ndarray,
    r: ForceReading,
    threshold_uN: float,
    mode: str = "magnitude",
    origin_px: tuple[int, int] = (0, 0),
    axis_len_px: float = 80.0,
) -> np.ndarray:
    """A new RGB image with the reading drawn on ``rgb`` (a frame with ``origin_px``)."""
    out = np.ascontiguousarray(rgb.copy())
    ox, oy = origin_px
    colour = RED if reading_over_threshold(r, threshold_uN, mode) else GREEN
    if math.isfinite(r.x_px) and math.isfinite(r.theta_rad):
        c, s = math.cos(r.theta_rad), math.sin(r.theta_rad)
        o = np.array([r.x_px - ox, r.y_px - oy])
        for d, col in (((c, -s), (255, 60, 60)), ((-s, -c), (60, 60, 255))):
            e = o + axis_len_px * np.array(d)
            cv2.arrowedLine(out, tuple(int(v) for v in o), tuple(int(v) for v in e), col, 2)
    for pt in (r.probe_px, r.body_px):
        if all(math.isfinite(v) for v in pt):
            cv2.circle(out, (int(pt[0] - ox), int(pt[1] - oy)), 9, (255, 255, 0), 1)
    if r.ok:
        text = f"Fx {r.fx_uN:+.2f} Fy {r.fy_uN:+.2f} uN"
    else:
        text = f"no force: {r.reason}"[:48]
        colour = GREY
    cv2.putText(out, text, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, colour, 2, cv2.LINE_AA)
    # force bar: |F| relative to twice the threshold
    x0, y0, w, h = 10, 42, 200, 12
    cv2.rectangle(out, (x0, y0), (x0 + w, y0 + h), GREY, 1)
    if r.ok and threshold_uN > 0:
        f = abs(r.fy_uN) if mode == "y" else math.hypot(r.fx_uN, r.fy_uN)
        fill = int(min(1.0, f / (2 * threshold_uN)) * w)
        cv2.rectangle(out, (x0, y0), (x0 + fill, y0 + h), colour, -1)
        cv2.line(out, (x0 + w // 2, y0 - 3), (x0 + w // 2, y0 + h + 3), (255, 255, 255), 1)
    return out


TEXT_REGION = (slice(8, 36), slice(10, 330))
"""Rows/cols of the force text (tests check its colour)."""
