"""The one force limiter ("force guiding"): scales a request down as the *tracked* force nears
the threshold, so the probe never presses harder than the operator or the task allows.

It sits between the controller and the actuation law in the closed loop, and acts only on
requests that push with the probe (a positive component along the robot's +y axis): those are
capped and scaled as a whole, keeping their direction. A request that backs off is never
limited, so a controller (or an operator) can always pull away from what it presses.

The law, with ``f`` the tracked force measured on ``axis`` (``"magnitude"``: ``|F|``;
``"y"``: ``|F_y|``, the paper's obstacle-assembly threshold) and threshold ``T``:

* target scale ``s* = 1`` below ``lo * T``, ``0`` at and above ``hi * T``, linear in between
  (:func:`ramp`);
* the scale follows ``s*`` through a first-order low-pass of gain ``smoothing`` per frame and
  drops to zero at once above ``hi * T``. A stalled push's force follows its pull within a
  camera frame, so an unfiltered ramp of loop gain ``pull / ((hi - lo) T) ~ 2`` chattered
  between 3 and 15 uN frame to frame (measured); filtered, the loop gain is below one;
* optionally the pushing pull's magnitude is capped at ``cap_N`` (the autopilot: ``hi * T`` plus the
  robot's friction). The robot is overdamped, so a stalled push presses with about its pull:
  the cap bounds the force even when contact arises within one frame, before the tracked force
  can react.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, push_axis
from ufsmm_sim.forces import THRESHOLD_AXES, force_metric


def ramp(f: float, lo: float, hi: float) -> float:
    """1 below ``lo``, 0 at and above ``hi``, linear in between (``lo < hi``)."""
    if f >= hi:
        return 0.0
    if f <= lo:
        return 1.0
    return (hi - f) / (hi - lo)


@dataclass
class ForceLimiter:
    """Stateful force guiding (see the module docstring). SI units.

    Attributes
    ----------
    threshold_N : float
        The force threshold ``T`` (> 0).
    axis : {"magnitude", "y"}
        What the threshold is compared with.
    lo_fraction, hi_fraction : float
        The ramp between ``lo * T`` (full pull) and ``hi * T`` (none), ``0 <= lo < hi``.
    smoothing : float
        Low-pass gain per frame in (0, 1]; 1 follows the ramp at once.
    cap_N : float or None
        Cap on the pushing pull, N.
    """

    threshold_N: float
    axis: str = "magnitude"
    lo_fraction: float = 0.5
    hi_fraction: float = 0.8
    smoothing: float = 0.3
    cap_N: float | None = None
    scale: float = field(default=1.0, init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold_N) and self.threshold_N > 0):
            raise ValueError(f"threshold must be finite and > 0 N, got {self.threshold_N!r}")
        if self.axis not in THRESHOLD_AXES:
            raise ValueError(f"threshold axis must be one of {THRESHOLD_AXES}, got {self.axis!r}")
        if not 0 <= self.lo_fraction < self.hi_fraction:
            raise ValueError(
                f"need 0 <= lo_fraction < hi_fraction, got {self.lo_fraction}, {self.hi_fraction}"
            )
        if not 0 < self.smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {self.smoothing!r}")
        if self.cap_N is not None and not (math.isfinite(self.cap_N) and self.cap_N > 0):
            raise ValueError(f"cap_N must be None or finite and > 0, got {self.cap_N!r}")

    @classmethod
    def guiding(cls, threshold_N: float, axis: str, friction_N: float) -> ForceLimiter:
        """The autopilot's guiding: ramp 50-80% of the threshold, low-passed, pull capped at
        80% of the threshold plus the robot's friction."""
        return cls(threshold_N, axis, 0.5, 0.8, 0.3, 0.8 * threshold_N + friction_N)

    @classmethod
    def assist(cls, threshold_N: float, axis: str = "magnitude") -> ForceLimiter:
        """The console's assistance: full pull below half the threshold, none at it."""
        return cls(threshold_N, axis, 0.5, 1.0, 1.0, None)

    def reset(self) -> None:
        self.scale = 1.0

    def update(self, force_N) -> float:
        """Advance the scale with this frame's tracked force (robot frame, N) and return it.
        An unknown (non-finite) force gives scale 0: no pushing blind."""
        f = force_metric(force_N, self.axis)
        if not math.isfinite(f):
            self.scale = 0.0
            return 0.0
        lo, hi = self.lo_fraction * self.threshold_N, self.hi_fraction * self.threshold_N
        self.scale += self.smoothing * (ramp(f, lo, hi) - self.scale)
        if f >= hi:
            self.scale = 0.0
        return self.scale

    def apply(self, request: ForceRequest, heading_rad: float, force_N) -> ForceRequest:
        """``request`` capped and scaled if it pushes (a positive component along robot +y at
        the tracked ``heading_rad``), else unchanged; updates the scale either way."""
        s = self.update(force_N)
        f = np.asarray(request.force_N, dtype=float)
        if float(f @ push_axis(heading_rad)) <= 0:
            return request
        n = float(np.hypot(f[0], f[1]))
        k = s if self.cap_N is None or n <= self.cap_N else s * self.cap_N / n
        return request.scaled(k)
