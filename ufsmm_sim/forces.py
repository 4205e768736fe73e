"""The force a threshold is compared with, on the threshold's axis (one definition for the
limiter, the scoring, the console's readout and the video overlay)."""

from __future__ import annotations

import math

THRESHOLD_AXES = ("magnitude", "y")
"""``"magnitude"``: ``|F|``; ``"y"``: ``|F_y|``, the robot's push axis (the paper's obstacle
assembly thresholds the y force only)."""


def force_metric(force, axis: str) -> float:
    """``|F|`` or ``|F_y|`` of a robot-frame force ``(fx, fy)`` (any unit; NaN stays NaN).

    Raises
    ------
    ValueError
        ``axis`` not one of :data:`THRESHOLD_AXES`.
    """
    fx, fy = (float(v) for v in force)
    if axis == "y":
        return abs(fy)
    if axis == "magnitude":
        return math.hypot(fx, fy)
    raise ValueError(f"threshold axis must be one of {THRESHOLD_AXES}, got {axis!r}")


def over_threshold(force, threshold: float, axis: str) -> bool:
    """Whether ``force`` exceeds ``threshold`` (same unit) on ``axis``; False when unknown."""
    f = force_metric(force, axis)
    return math.isfinite(f) and f > threshold
