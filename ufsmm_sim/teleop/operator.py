"""The console operator as a controller of the closed loop: the page's latest request.

The page sends the operator's request (arrow keys, gamepad) in its heartbeat; the server
thread stores it here and the loop thread reads it once per frame through :meth:`act`. The
request has no heading: the shared actuation law steers the robot towards it (and backs up for
requests behind the robot), as the original rig's joystick did.

Edge guard: near the border of the camera's view the component of a request that would pull
the robot further out is dropped (the rest is applied, so the operator can always come back):
a robot driven out of view is lost to the tracker, and every request after that is refused.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, Observation
from ufsmm_sim.teleop.control import ZERO, Request

EDGE_NOTE = "at the edge of the camera view: moves further out are not applied"


class ConsoleOperator:
    """:class:`~ufsmm_sim.control.controller.Controller` fed by the page (thread-safe).

    Attributes
    ----------
    bounds_m : ((x0, x1), (y0, y1)) or None
        Where the tracked robot origin may be pulled (dish frame, m): the camera's view less
        the robot's half diagonal and a margin (set per session by the console).
    note : str
        Why the last request was changed (the edge guard), or "".
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._request = ZERO
        self.log: list[str] = []
        self.done = False
        self.bounds_m: tuple[tuple[float, float], tuple[float, float]] | None = None
        self.note = ""

    @property
    def request(self) -> Request:
        with self._lock:
            return self._request

    def set_request(self, request: Request) -> None:
        with self._lock:
            self._request = request

    def act(self, obs: Observation) -> ForceRequest:
        r = self.request
        f = np.array([r.fx_uN, r.fy_uN]) * 1e-6
        self.note = ""
        pose = obs.robot_pose
        if self.bounds_m is not None and math.isfinite(pose[0]) and math.isfinite(pose[1]):
            for i, (lo, hi) in enumerate(self.bounds_m):
                if (pose[i] > hi and f[i] > 0) or (pose[i] < lo and f[i] < 0):
                    f[i] = 0.0
                    self.note = EDGE_NOTE
        return ForceRequest(f, heading_rad=None)

    def describe(self) -> str:
        return "operator"
