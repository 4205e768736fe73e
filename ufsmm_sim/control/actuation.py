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
    min_pull_N : float
        Smallest pull of a non-zero request (below the robot's ~0.7 uN static friction):
        the field that comes with it keeps or turns the heading.
    n_starts : int
        Starting points of the allocation's solver: 1 (default) costs ~1.2 ms, 2 ~2.1 ms;
        the three shipped scenarios succeed with 1 (their placements within 24 um).
    weak_pull_N : float
        Requests weaker than this (holding, aligning) use the rotation mode below instead
        of the force allocation.
    turn_field_T : float
        Field magnitude at the robot in rotation mode.
        A weak request comes with a weak field (a few mT) whose aligning torque, ~B^2,
        stalls against rotational friction several degrees short; the original rig's
        joystick had a "rotation mode" for this: an opposed coil pair driven as a
        near-uniform field. 20 mT leaves < 1 degree (measured stall 4.5 deg at 9 mT).
    """

    coils: object
    magnet: object
    ni_offset_m: tuple[float, float, float]
    max_fraction: float = 0.9
    max_turn_rad: float = math.radians(35)
    min_pull_N: float = 0.4e-6
    turn_field_T: float = 0.02
    weak_pull_N: float = 0.7e-6
    n_starts: int = 1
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
        # commanded axis (signed: a pull backwards along the axis is as easy as forwards),
        # but never less than ``min_pull_N``: the field that comes with it is what turns the
        # robot, and a request across the axis would otherwise give no field at all
        a = push_axis(self._heading_cmd)
        along = float(f @ a)
        if abs(along) < self.min_pull_N:
            along = math.copysign(self.min_pull_N, along if along != 0 else 1.0)
        f = along * a
        c, s = math.cos(th), math.sin(th)
        nx, ny, nz = self.ni_offset_m
        p = np.array([x + c * nx - s * ny, y + s * nx + c * ny, nz])
        if abs(along) < self.weak_pull_N:
            # rotation mode: a weak pull's own field is too weak to turn the robot, and
            # topping it up would multiply that pull's gradient force by the larger moment
            # (measured: 200 um of drift in two frames); a near-uniform field turns it in place
            return self._turn_field(p, a)
        return allocate_currents(
            self.coils,
            self.magnet,
            p,
            self._heading_cmd,
            f,
            max_fraction=self.max_fraction,
            n_starts=self.n_starts,
        )

    def _turn_field(self, p: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Currents for a field of ``turn_field_T`` along ``axis`` at ``p`` from the
        uniform-field pair pattern: the +x and -x coils in opposite senses add their fields
        at the centre and cancel their gradients there (likewise y); off centre the residual
        gradient pull is ~0.1 uN at 1.2 mm, below the robot's static friction."""
        bk, _ = self.coils.unit_fields(p)
        pattern = np.array([axis[0], -axis[0], axis[1], -axis[1]])
        per_amp = float((pattern @ bk)[:2] @ axis)
        if per_amp <= 0:
            return np.zeros(self.coils.n)
        currents = pattern * (self.turn_field_T / per_amp)
        lim = self.coils.max_current_A * self.max_fraction
        over = np.max(np.abs(currents) / lim)
        if over > 1:
            currents = currents / over
        total = self.coils.total_max_current_A
        if total is not None and np.sum(np.abs(currents)) > total * self.max_fraction:
            currents *= total * self.max_fraction / np.sum(np.abs(currents))
        return currents
