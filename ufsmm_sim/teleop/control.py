"""Pure teleoperation logic: the operator's request and the watchdog's decision. No threads
and no I/O, so each piece is tested directly. (Force-limit assistance is the closed loop's
:class:`~ufsmm_sim.control.limiter.ForceLimiter`, force -> currents its shared
:class:`~ufsmm_sim.control.actuation.Actuator`.)

Frames and units
----------------
The operator requests an in-plane force in the **dish frame** (µN at this boundary because the
page speaks µN; converted to N for the closed loop). Arrow
key "up" is dish +y, which is image "up" because image rows run along dish -y
(:mod:`ufsmm_sim.camera`). The robot turns its long axis (robot +y, the push direction) to the
field, so requests along its heading give the most force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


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
