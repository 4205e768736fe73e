"""The tracker's per-frame output, :class:`ForceReading`, and its CSV row."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

CSV_COLUMNS: tuple[str, ...] = (
    "frame",
    "t_s",
    "ok",
    "fx_uN",
    "fy_uN",
    "dx_um",
    "dy_um",
    "x_px",
    "y_px",
    "theta_deg",
    "quality",
)
"""Columns of ``ufsmm-sim track --out``, in this order."""

NAN = float("nan")


@dataclass(frozen=True)
class ForceReading:
    """One frame's force measurement.

    Forces and deflections are in the robot frame (+y from body to probe, +x to the right),
    with the sign of :attr:`ufsmm_sim.backend.State.probe_force_N`: ``f = -K * deflection``, so
    pushing an object with the probe front gives ``fy_uN > 0``. When ``ok`` is False the
    forces and deflections are NaN and ``reason`` says why; the pose may still be filled.

    ``x_px, y_px`` (full-sensor pixel, column and row) is the robot frame origin, the centre of
    the footprint (the point ``truth["robot_px"]`` gives), and ``x_m, y_m`` the same point in
    the dish frame. ``probe_px`` and ``body_px`` are the fiducial centroids (full sensor).
    """

    frame_index: int
    t_s: float
    ok: bool
    reason: str = ""
    fx_uN: float = NAN
    fy_uN: float = NAN
    dx_um: float = NAN
    dy_um: float = NAN
    x_px: float = NAN
    y_px: float = NAN
    x_m: float = NAN
    y_m: float = NAN
    theta_rad: float = NAN
    quality: float = 0.0
    probe_px: tuple[float, float] = field(default=(NAN, NAN))
    body_px: tuple[float, float] = field(default=(NAN, NAN))

    @property
    def force_N(self) -> tuple[float, float]:
        """``(fx, fy)`` in N (NaN when not ok)."""
        return (self.fx_uN * 1e-6, self.fy_uN * 1e-6)

    @property
    def magnitude_uN(self) -> float:
        return math.hypot(self.fx_uN, self.fy_uN)

    def to_row(self) -> list:
        """Values for :data:`CSV_COLUMNS` (``ok`` as 0/1, theta in degrees)."""
        return [
            self.frame_index,
            round(self.t_s, 6),
            int(self.ok),
            _fmt(self.fx_uN),
            _fmt(self.fy_uN),
            _fmt(self.dx_um),
            _fmt(self.dy_um),
            _fmt(self.x_px),
            _fmt(self.y_px),
            _fmt(math.degrees(self.theta_rad)),
            round(float(self.quality), 4),
        ]


def _fmt(v: float) -> float | str:
    return "nan" if not math.isfinite(v) else round(float(v), 5)


def failed(frame_index: int, t_s: float, reason: str, **pose) -> ForceReading:
    """A not-ok reading with NaN forces and the given reason (pose fields optional)."""
    return ForceReading(frame_index=frame_index, t_s=t_s, ok=False, reason=reason, **pose)


def measured(
    frame_index: int, t_s: float, deflection_px, pixel_m: float, k_N_per_m, quality: float, **pose
) -> ForceReading:
    """An ok reading from a robot-frame deflection in pixels: force = -K * deflection (the
    sign of :attr:`ufsmm_sim.backend.State.probe_force_N`), shared by every tracker."""
    d_m = np.asarray(deflection_px, dtype=float) * pixel_m
    f = -np.asarray(k_N_per_m, dtype=float) * d_m
    return ForceReading(
        frame_index=frame_index,
        t_s=t_s,
        ok=True,
        fx_uN=float(f[0] * 1e6),
        fy_uN=float(f[1] * 1e6),
        dx_um=float(d_m[0] * 1e6),
        dy_um=float(d_m[1] * 1e6),
        quality=float(quality),
        **pose,
    )
