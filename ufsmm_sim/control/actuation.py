"""Requested in-plane magnetic force -> coil currents, from what the camera sees.

The controller works in forces (dish frame, N) and headings; this module turns a request
into currents with :func:`ufsmm_sim.magnetics.allocate_currents` at the robot's *estimated*
pose (tracked, not true), so it runs unchanged on the rig.

Why a commanded heading: the Ni body is a soft magnet whose long axis (robot y) follows the
field within milliseconds. The allocation keeps the field along the heading it is given, so
passing the heading the robot should have (rather than the one it has) turns it. A soft
magnet aligns with the field *axis*, either way round, so a turn of more than 90 degrees in
one command could leave the probe trailing: :class:`Actuator` rate-limits the commanded
heading (``max_turn_rad`` per frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.magnetics import allocate_currents


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading_of(direction) -> float:
    """Heading theta whose push axis (-sin theta, cos theta) points along ``direction``."""
    return math.atan2(-float(direction[0]), float(direction[1]))


def push_axis(theta: float) -> np.ndarray:
    """Unit push direction (robot +y) of heading ``theta`` in the dish frame."""
    return np.array([-math.sin(theta), math.cos(theta)])


@dataclass
class Actuator:
    """Turns ``(force_N, heading_rad)`` requests into currents for a backend's coils.

    Parameters
    ----------
    coils : CoilSystem
    magnet : SoftMagnet
        The twin's model of the robot's Ni body (on the rig: the fitted one).
    ni_offset_m : (float, float, float)
        Ni centre in the robot frame, m (the allocation needs the field *at the body*).
    max_fraction : float
        Fraction of the coil limits the controller may use.
    max_turn_rad : float
        Largest change of commanded heading per call.
    """

    coils: object
    magnet: object
    ni_offset_m: tuple[float, float, float]
    max_fraction: float = 0.9
    max_turn_rad: float = math.radians(35)
    _heading_cmd: float | None = None

    def reset(self) -> None:
        self._heading_cmd = None

    def currents(self, pose, force_N, heading_rad: float) -> np.ndarray:
        """Currents (4,) A for a requested force (dish frame, N) and heading at ``pose``
        (estimated ``(x_m, y_m, theta_rad)``). A zero request gives zero currents."""
        x, y, th = (float(v) for v in pose)
        if self._heading_cmd is None:
            self._heading_cmd = th
        # rate-limit the turn, starting from where the robot actually is
        step = wrap(heading_rad - th)
        step = max(-self.max_turn_rad, min(self.max_turn_rad, step))
        self._heading_cmd = th + step
        f = np.asarray(force_N, dtype=float)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"requested force must be finite, got {f}")
        if np.hypot(*f) < 1e-12:
            return np.zeros(self.coils.n)
        # the body is pulled along its long axis: request only the component along the
        # commanded axis (signed: a pull backwards along the axis is as easy as forwards)
        a = push_axis(self._heading_cmd)
        f = float(f @ a) * a
        if np.hypot(*f) < 1e-12:
            return np.zeros(self.coils.n)
        c, s = math.cos(th), math.sin(th)
        nx, ny, nz = self.ni_offset_m
        p = np.array([x + c * nx - s * ny, y + s * nx + c * ny, nz])
        return allocate_currents(
            self.coils, self.magnet, p, self._heading_cmd, f, max_fraction=self.max_fraction
        )
