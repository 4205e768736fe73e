"""The one interface between everything above (tracker, controllers, envs, scenarios) and
whatever moves the robot: the MuJoCo twin (:class:`ufsmm_sim.sim.SimBackend`) or the real rig
(:class:`ufsmm_sim.rig.RigBackend`).

Shared value types live here so that neither backend imports the other. All quantities are SI
(m, s, rad, N, A, T); arrays are ``numpy.ndarray`` of float64 unless stated.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from ufsmm_sim.catalog import Rig

Roi = tuple[int, int, int, int]
"""A sensor window ``(col0, row0, width, height)`` in full-sensor pixels."""

N_COILS = 4
"""Coil count of the rig: two opposed pairs on the dish's x and y axes (order +x, -x, +y, -y)."""


@dataclass(frozen=True)
class PartState:
    """Ground-truth pose of one micro-part (twin only).

    Attributes
    ----------
    name : str
        Part name from the scene/scenario.
    pose : ndarray, shape (3,)
        ``(x_m, y_m, theta_rad)`` in the dish frame.
    """

    name: str
    pose: np.ndarray


@dataclass(frozen=True)
class State:
    """Ground truth of the twin at one instant (SI units).

    The rig cannot measure most of these; :class:`RigBackend.state` fills only ``t_s`` and
    ``currents_A`` and leaves the rest NaN. Nothing downstream of the tracker may use these
    fields for control: they are for tests, scoring and twin-vs-real comparison.

    Attributes
    ----------
    t_s : float
        Simulation (or rig) time, s.
    robot_pose : ndarray, shape (3,)
        ``(x_m, y_m, theta_rad)`` of the robot frame origin (footprint centre) in the dish
        frame. ``theta`` rotates the robot frame from the dish frame: robot +x is
        ``(cos theta, sin theta)`` and robot +y, the push direction (body -> probe), is
        ``(-sin theta, cos theta)``; ``theta = 0`` means the probe points along dish +y.
    robot_vel : ndarray, shape (3,)
        ``(vx_m_s, vy_m_s, omega_rad_s)`` in the dish frame.
    deflection_m : ndarray, shape (2,)
        Spring deflection (probe displacement relative to the body) in the robot frame, m.
    probe_force_N : ndarray, shape (2,)
        Spring force in the robot frame, ``-K * deflection`` per axis, N: the force the probe
        exerts on whatever it touches is ``-probe_force_N``. The sign convention: pushing an
        object with the probe front (robot +y) deflects the probe to -y and gives
        ``probe_force_N[1] > 0``.
    contact_force_N : ndarray, shape (2,)
        Sum of contact forces acting on the probe from other bodies, robot frame, N.
    magnetic_force_N : ndarray, shape (3,)
        Magnetic force on the Ni body, dish frame, N.
    magnetic_torque_Nm : ndarray, shape (3,)
        Magnetic torque on the Ni body, dish frame, N*m.
    field_T : ndarray, shape (3,)
        Applied flux density at the Ni body centre, T.
    currents_A : ndarray, shape (4,)
        Coil currents in effect, A.
    parts : tuple of PartState
        Micro-parts.
    """

    t_s: float
    robot_pose: np.ndarray
    robot_vel: np.ndarray
    deflection_m: np.ndarray
    probe_force_N: np.ndarray
    contact_force_N: np.ndarray
    magnetic_force_N: np.ndarray
    magnetic_torque_Nm: np.ndarray
    field_T: np.ndarray
    currents_A: np.ndarray
    parts: tuple[PartState, ...] = ()

    def part(self, name: str) -> PartState:
        """Return the part called ``name``; KeyError lists the valid names."""
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(f"no part {name!r}; parts are {[p.name for p in self.parts]}")


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Attributes
    ----------
    rgb : ndarray, shape (H, W, 3), uint8
        Colour image, RGB order, row 0 at the top.
    t_s : float
        Timestamp of the middle of the exposure, s.
    index : int
        Frame counter from the source's start.
    origin_px : tuple of int
        ``(col, row)`` of this image's top-left pixel in the full sensor (non-zero for ROI
        renders), so pixel coordinates can always be mapped back to the dish frame.
    truth : dict or None
        Twin only: ground-truth record (see :mod:`ufsmm_sim.camera`). Trackers never read it.
    """

    rgb: np.ndarray
    t_s: float
    index: int
    origin_px: tuple[int, int] = (0, 0)
    truth: dict | None = field(default=None, compare=False)

    def crop(self, roi: Roi) -> Frame:
        """The window ``roi`` = ``(col0, row0, w, h)`` (full-sensor pixels) of this frame, with
        its ``origin_px``.

        Raises
        ------
        ValueError
            The window does not lie inside this frame.
        """
        c0, r0, w, h = (int(v) for v in roi)
        H, W = self.rgb.shape[:2]
        lc, lr = c0 - self.origin_px[0], r0 - self.origin_px[1]
        if w <= 0 or h <= 0 or lc < 0 or lr < 0 or lc + w > W or lr + h > H:
            raise ValueError(
                f"ROI {tuple(roi)} does not lie inside the frame (origin {self.origin_px}, "
                f"{W} x {H} px)"
            )
        rgb = self.rgb[lr : lr + h, lc : lc + w]
        return Frame(rgb=rgb, t_s=self.t_s, index=self.index, origin_px=(c0, r0), truth=self.truth)


@runtime_checkable
class Backend(Protocol):
    """What a controller may do with the rig or its twin.

    Implementations: :class:`ufsmm_sim.sim.SimBackend`, :class:`ufsmm_sim.rig.RigBackend`.

    Attributes
    ----------
    n_coils : int
    has_truth : bool
        Whether :meth:`state` carries ground truth (the twin) or only time and currents (the
        rig). Truth is for scoring and comparison sinks, never for control.
    rig : Rig
        The configuration it runs with (coils, camera, time step; :mod:`ufsmm_sim.catalog`).
    """

    n_coils: int
    has_truth: bool
    rig: Rig

    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Zero the coils and (twin) put the robot at ``pose`` = ``(x_m, y_m, theta_rad)``."""

    def set_currents(self, currents_A) -> None:
        """Command coil currents, shape (4,), A. Raises ValueError on non-finite or
        out-of-limit values (never clamps silently)."""

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds: integrate physics (twin) or wait in real time (rig)."""

    def state(self) -> State:
        """Current state; ground truth in the twin, partial (NaN) on the rig."""

    def grab_frame(self, roi: Roi | None = None) -> Frame:
        """The camera frame for the current instant: the full sensor, or only the window
        ``roi`` (the twin renders just those pixels; the rig crops its camera's frame).
        ``frame.origin_px`` says where the window lies on the sensor."""

    def close(self) -> None:
        """Zero the coils and release resources. Safe to call twice."""


def validate_currents(
    currents_A, max_A: np.ndarray, total_max_A: float | None = None
) -> np.ndarray:
    """Check a current command against the rig limits and return it as float64 (4,).

    Parameters
    ----------
    currents_A : array_like, shape (4,)
        Requested currents, A.
    max_A : ndarray, shape (4,)
        Per-coil magnitude limits, A.
    total_max_A : float, optional
        Limit on the sum of magnitudes (supply limit), A.

    Raises
    ------
    ValueError
        Wrong shape, NaN/inf, or any limit exceeded; the message names the coil and limit.
    """
    arr = np.asarray(currents_A, dtype=float)
    if arr.shape != (len(max_A),):
        raise ValueError(f"currents must have shape ({len(max_A)},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"currents must be finite, got {arr.tolist()}")
    over = np.abs(arr) > np.asarray(max_A) * (1 + 1e-12)
    if np.any(over):
        k = int(np.argmax(over))
        raise ValueError(
            f"coil {k} current {arr[k]:.4g} A exceeds its limit of +/-{max_A[k]:.4g} A "
            f"(allowed: |I| <= max_current_A per coil in the rig file)"
        )
    if total_max_A is not None and np.sum(np.abs(arr)) > total_max_A * (1 + 1e-12):
        raise ValueError(
            f"total current {np.sum(np.abs(arr)):.4g} A exceeds the supply limit "
            f"{total_max_A:.4g} A (sum of |I| over coils)"
        )
    return arr
