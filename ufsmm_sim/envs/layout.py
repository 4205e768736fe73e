"""Layout of the flat ``observation`` vector of the push environments (pure numpy).

Kept apart from the environments so that policies (:mod:`ufsmm_sim.control.push_policy`)
can decode observations without importing MuJoCo.

Vector layout for ``n`` parts (float32; lengths mm, velocities mm/s, forces uN)::

    0  robot x (dish frame, mm)            4  robot vx (dish, mm/s)
    1  robot y (dish frame, mm)            5  robot vy (dish, mm/s)
    2  cos(theta)                          6  robot omega (rad/s)
    3  sin(theta)
    7 + 6 i + 0..1   part i centroid relative to the robot origin, robot frame (mm)
    7 + 6 i + 2..3   cos, sin of part i heading relative to the robot heading
    7 + 6 i + 4..5   goal i relative to the robot origin, robot frame (mm)
    7 + 6 n + 0..1   spring force fx, fy, robot frame (uN; the force source's reading)
    7 + 6 n + 2      force reading valid (1.0) or held from the last valid frame (0.0)
    7 + 6 n + 3      force threshold (uN; +inf is sent as 1e6)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROBOT_DIM = 7
PART_DIM = 6
FORCE_DIM = 4
NO_THRESHOLD_UN = 1e6


def obs_dim(n_parts: int) -> int:
    """Length of the ``observation`` vector for ``n_parts`` parts."""
    return ROBOT_DIM + PART_DIM * n_parts + FORCE_DIM


@dataclass(frozen=True)
class DecodedObs:
    """One observation in dish-frame SI-like units for scripted control (mm, uN).

    Attributes
    ----------
    robot_xy_mm : ndarray (2,)
    theta_rad : float
    robot_vel_mm_s : ndarray (2,)
    parts_xy_mm : ndarray (n, 2)
        Part centroids, dish frame.
    goals_xy_mm : ndarray (n, 2)
        Goal positions, dish frame.
    force_uN : ndarray (2,)
        Spring force, robot frame (fy > 0: pushing with the probe front).
    force_ok : bool
    threshold_uN : float
        ``inf`` when the env has no threshold.
    """

    robot_xy_mm: np.ndarray
    theta_rad: float
    robot_vel_mm_s: np.ndarray
    parts_xy_mm: np.ndarray
    goals_xy_mm: np.ndarray
    force_uN: np.ndarray
    force_ok: bool
    threshold_uN: float


def decode(observation: np.ndarray) -> DecodedObs:
    """Decode a flat ``observation`` vector (see the module docstring)."""
    o = np.asarray(observation, dtype=float)
    n = (o.shape[-1] - ROBOT_DIM - FORCE_DIM) // PART_DIM
    if obs_dim(n) != o.shape[-1]:
        raise ValueError(f"observation of length {o.shape[-1]} does not fit the layout")
    r = o[:2]
    c, s = o[2], o[3]
    rot = np.array([[c, -s], [s, c]])  # robot frame -> dish frame
    parts = np.empty((n, 2))
    goals = np.empty((n, 2))
    for i in range(n):
        b = ROBOT_DIM + PART_DIM * i
        parts[i] = r + rot @ o[b : b + 2]
        goals[i] = r + rot @ o[b + 4 : b + 6]
    f = ROBOT_DIM + PART_DIM * n
    thr = float(o[f + 3])
    return DecodedObs(
        robot_xy_mm=r.copy(),
        theta_rad=float(np.arctan2(s, c)),
        robot_vel_mm_s=o[4:6].copy(),
        parts_xy_mm=parts,
        goals_xy_mm=goals,
        force_uN=o[f : f + 2].copy(),
        force_ok=bool(o[f + 2] > 0.5),
        threshold_uN=float("inf") if thr >= NO_THRESHOLD_UN else thr,
    )
