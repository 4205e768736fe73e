"""The console operator as a controller of the closed loop: the page's latest request.

The page sends the operator's request (arrow keys, gamepad) in its heartbeat; the server
thread stores it here and the loop thread reads it once per frame through :meth:`act`. The
request has no heading: the shared actuation law steers the robot towards it (and backs up for
requests behind the robot), as the original rig's joystick did.
"""

from __future__ import annotations

import threading

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, Observation
from ufsmm_sim.teleop.control import ZERO, Request


class ConsoleOperator:
    """:class:`~ufsmm_sim.control.controller.Controller` fed by the page (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._request = ZERO
        self.log: list[str] = []
        self.done = False

    @property
    def request(self) -> Request:
        with self._lock:
            return self._request

    def set_request(self, request: Request) -> None:
        with self._lock:
            self._request = request

    def act(self, obs: Observation) -> ForceRequest:
        r = self.request
        return ForceRequest(np.array([r.fx_uN, r.fy_uN]) * 1e-6, heading_rad=None)

    def describe(self) -> str:
        return "operator"
