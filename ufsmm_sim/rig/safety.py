"""Host-side safety supervisor: trips (zeroes the coils, raises SafetyError) on lost
tracking, stale frames or a robot leaving the workspace.

The controller feeds it what it sees; the backend attaches itself as the ``on_trip``
callback so that a trip zeroes the coils before the exception propagates. A trip latches
until :meth:`Supervisor.reset` (``RigBackend.reset`` calls it).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from ufsmm_sim.errors import SafetyError

log = logging.getLogger(__name__)


class Supervisor:
    """Safety limits the controller reports against.

    Parameters
    ----------
    max_lost_frames : int
        Consecutive frames with lost tracking tolerated; one more trips.
    max_frame_age_s : float
        A frame older than this when reported (``now - frame.t_s``) trips: the controller would
        be acting on a stale picture.
    workspace_radius_m : float, optional
        The robot must stay within this distance of ``workspace_centre_m`` (dish frame).
    workspace_box_m : (xmin, xmax, ymin, ymax), optional
        Alternatively or additionally, an axis-aligned box.
    clock : callable
        Seconds, on the same clock as the frames' ``t_s`` (default ``time.monotonic``).
    """

    def __init__(
        self,
        *,
        max_lost_frames: int = 5,
        max_frame_age_s: float = 0.25,
        workspace_radius_m: float | None = 0.015,
        workspace_centre_m: tuple[float, float] = (0.0, 0.0),
        workspace_box_m: tuple[float, float, float, float] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.max_lost_frames = max_lost_frames
        self.max_frame_age_s = max_frame_age_s
        self.workspace_radius_m = workspace_radius_m
        self.workspace_centre_m = workspace_centre_m
        self.workspace_box_m = workspace_box_m
        self.clock = clock
        self.on_trip: Callable[[str], None] | None = None
        self.tripped: str | None = None
        self._lost = 0

    def reset(self) -> None:
        self.tripped = None
        self._lost = 0

    def check(self) -> None:
        """Raise SafetyError if a trip is latched."""
        if self.tripped is not None:
            raise SafetyError(self.tripped)

    def trip(self, why: str) -> None:
        """Latch a trip, zero the coils through ``on_trip`` and raise SafetyError."""
        if self.tripped is None:
            self.tripped = f"safety supervisor tripped: {why}; coils zeroed"
            log.error(self.tripped)
            if self.on_trip is not None:
                self.on_trip(self.tripped)
        raise SafetyError(self.tripped)

    def report_tracking(self, ok: bool) -> None:
        """One frame's tracking result."""
        self._lost = 0 if ok else self._lost + 1
        if self._lost > self.max_lost_frames:
            self.trip(f"tracking lost for {self._lost} frames (limit {self.max_lost_frames})")

    def report_frame(self, t_s: float, now_s: float | None = None) -> None:
        """A frame's timestamp (same clock as ``clock``)."""
        now = self.clock() if now_s is None else now_s
        age = now - t_s
        if not math.isfinite(age) or age > self.max_frame_age_s:
            self.trip(
                f"stale frame: {age * 1000:.0f} ms old (limit {self.max_frame_age_s * 1000:.0f} ms)"
            )

    def report_pose(self, x_m: float, y_m: float) -> None:
        """The tracked robot position in the dish frame, m."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            self.trip(f"robot position is not finite ({x_m}, {y_m})")
        if self.workspace_radius_m is not None:
            cx, cy = self.workspace_centre_m
            r = math.hypot(x_m - cx, y_m - cy)
            if r > self.workspace_radius_m:
                self.trip(
                    f"robot at ({x_m * 1e3:.2f}, {y_m * 1e3:.2f}) mm is {r * 1e3:.2f} mm from "
                    f"the workspace centre (limit {self.workspace_radius_m * 1e3:.2f} mm)"
                )
        if self.workspace_box_m is not None:
            x0, x1, y0, y1 = self.workspace_box_m
            if not (x0 <= x_m <= x1 and y0 <= y_m <= y1):
                self.trip(
                    f"robot at ({x_m * 1e3:.2f}, {y_m * 1e3:.2f}) mm left the workspace box "
                    f"x [{x0 * 1e3:.1f}, {x1 * 1e3:.1f}] y [{y0 * 1e3:.1f}, {y1 * 1e3:.1f}] mm"
                )
