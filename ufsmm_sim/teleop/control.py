"""Pure teleoperation logic: the operator's request, force-limit assistance, force -> coil
currents and the watchdog's decision. No threads and no I/O, so each piece is tested directly.

Frames and units
----------------
The operator requests an in-plane force in the **dish frame** (µN at this boundary because the
page speaks µN; converted to N before :func:`ufsmm_sim.magnetics.allocate_currents`). Arrow
key "up" is dish +y, which is image "up" because image rows run along dish -y
(:mod:`ufsmm_sim.camera`). The robot turns its long axis (robot +y, the push direction) to the
field, so requests along its heading give the most force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Request:
    """One operator request: in-plane force in the dish frame, µN."""

    fx_uN: float = 0.0
    fy_uN: float = 0.0

    @classmethod
    def parse(cls, fx, fy, max_uN: float) -> Request:
        """Validate numbers from the page and clip the magnitude to ``max_uN``.

        Raises
        ------
        ValueError
            Non-numeric or non-finite components.
        """
        try:
            fx, fy = float(fx), float(fy)
        except (TypeError, ValueError):
            raise ValueError(f"force request must be two numbers, got {fx!r}, {fy!r}") from None
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise ValueError(f"force request must be finite, got {fx!r}, {fy!r}")
        mag = math.hypot(fx, fy)
        if mag > max_uN > 0:
            fx, fy = fx * max_uN / mag, fy * max_uN / mag
        return cls(fx, fy)

    @property
    def is_zero(self) -> bool:
        return self.fx_uN == 0.0 and self.fy_uN == 0.0


ZERO = Request()


@dataclass(frozen=True)
class Assist:
    """Force-limit assistance (the autopilot's limiter, switchable on the page).

    The component of the request along the robot's push axis (robot +y) is scaled by
    ``s = clip((threshold - f) / (threshold * (1 - start_fraction)), 0, 1)`` where ``f`` is
    the tracked push force ``fy``: full command below ``start_fraction * threshold``, falling
    linearly to nothing at the threshold. The rest of the request (backing off, moving
    sideways) is left alone, so the operator can always pull away from what they push.
    """

    start_fraction: float = 0.5

    def scale(self, tracked_fy_uN: float, threshold_uN: float) -> float:
        """Factor in [0, 1] for the pushing component."""
        if not (math.isfinite(tracked_fy_uN) and threshold_uN > 0):
            return 0.0 if not math.isfinite(tracked_fy_uN) else 1.0
        span = threshold_uN * (1.0 - self.start_fraction)
        return float(min(1.0, max(0.0, (threshold_uN - tracked_fy_uN) / span)))

    def apply(
        self, req: Request, heading_rad: float, tracked_fy_uN: float, threshold_uN: float
    ) -> Request:
        """The request with its pushing component (along robot +y, when positive) scaled."""
        # robot +y in the dish frame: (-sin t, cos t)
        uy = np.array([-math.sin(heading_rad), math.cos(heading_rad)])
        f = np.array([req.fx_uN, req.fy_uN])
        along = float(f @ uy)
        if along <= 0:
            return req
        s = self.scale(tracked_fy_uN, threshold_uN)
        f = f - (1.0 - s) * along * uy
        return Request(float(f[0]), float(f[1]))


class Allocator:
    """Requested dish-frame force -> coil currents at the robot's (tracked) pose.

    Parameters
    ----------
    coils : CoilSystem
        ``rig.coils`` (:mod:`ufsmm_sim.magnetics`).
    magnet : SoftMagnet
        The robot's Ni body.
    ni_offset_m : (float, float, float)
        Ni body centre in the robot frame (x, y) and its height above the dish (z), m.
    max_fraction : float
        Fraction of the coil limits the console may use (keeps headroom below the supply).
    """

    def __init__(self, coils, magnet, ni_offset_m, max_fraction: float = 0.9) -> None:
        self.coils = coils
        self.magnet = magnet
        self.ni_offset_m = tuple(float(v) for v in ni_offset_m)
        self.max_fraction = float(max_fraction)
        self.n_coils = len(coils.max_current_A)

    def currents(self, req: Request, pose) -> np.ndarray:
        """Currents (A, shape (n_coils,)) for ``req`` with the robot at ``pose`` =
        ``(x_m, y_m, theta_rad)`` in the dish frame; zeros for a zero request or an unknown
        (non-finite) pose."""
        from ufsmm_sim.magnetics import allocate_currents

        if req.is_zero or not np.all(np.isfinite(pose)):
            return np.zeros(self.n_coils)
        x, y, th = (float(v) for v in pose)
        c, s = math.cos(th), math.sin(th)
        nx, ny, nz = self.ni_offset_m
        p = np.array([x + c * nx - s * ny, y + s * nx + c * ny, nz])
        return allocate_currents(
            self.coils,
            self.magnet,
            p,
            th,
            np.array([req.fx_uN, req.fy_uN]) * 1e-6,
            max_fraction=self.max_fraction,
        )

    @classmethod
    def for_sim(cls, sim, max_fraction: float = 0.9) -> Allocator:
        """The allocator of a :class:`~ufsmm_sim.sim.SimBackend`'s rig and robot."""
        return cls(sim.rig.coils, sim.magnet, sim.info.ni_centre_m, max_fraction)

    @classmethod
    def for_robot(cls, robot, rig, max_fraction: float = 0.9) -> Allocator:
        """The allocator from catalog data alone (the real rig has no SimBackend)."""
        from ufsmm_sim.magnetics import SoftMagnet
        from ufsmm_sim.sim import NI_MS_A_M

        g = robot.geometry
        fitted = rig.extra.get("fitted", {}) or {}
        scale = float(fitted.get("ni_moment_scale", 1.0))
        magnet = SoftMagnet(size_m=(g.ni_width, g.ni_height, g.ni_thickness * scale), Ms=NI_MS_A_M)
        nz = g.thickness + g.ni_thickness * scale / 2
        return cls(rig.coils, magnet, (*g.ni_centre, nz), max_fraction)


@dataclass(frozen=True)
class WatchdogConfig:
    """Limits of the server-side safety watchdog, s.

    The coils must be zero within 200 ms of the operator going away (issue 10). The watchdog
    thread polls every ``poll_s``; a trip therefore lands at most ``timeout + poll + one
    backend call`` after the last sign of life: 0.12 + 0.01 + a few ms in the twin, leaving
    margin for a rig command's serial round trip. The page sends a heartbeat every 40 ms, so a
    0.12 s timeout tolerates two late heartbeats before tripping.
    """

    heartbeat_timeout_s: float = 0.12
    frame_timeout_s: float = 0.12
    client_video_timeout_s: float = 0.15
    poll_s: float = 0.01


def watchdog_reason(
    now_s: float,
    *,
    connected: bool,
    last_heartbeat_s: float | None,
    last_frame_s: float | None,
    client_video_age_s: float | None,
    tracking_ok: bool,
    stopped: bool,
    cfg: WatchdogConfig,
) -> str | None:
    """Why the coils must be zero now, or None when driving may go on.

    Parameters are wall-clock (monotonic) seconds; ``client_video_age_s`` is the page's own
    report of how old its newest video frame is (the stream may be stale on the page while
    the server renders fine).
    """
    if stopped:
        return "stop"
    if not connected:
        return "no client"
    if last_heartbeat_s is None or now_s - last_heartbeat_s > cfg.heartbeat_timeout_s:
        return "heartbeat lost"
    if last_frame_s is None or now_s - last_frame_s > cfg.frame_timeout_s:
        return "video stale (server)"
    if client_video_age_s is None or client_video_age_s > cfg.client_video_timeout_s:
        return "video stale (page)"
    if not tracking_ok:
        return "tracking lost"
    return None
