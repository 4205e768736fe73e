"""What every controller sees and returns, and the protocol they all follow.

The closed loop (:mod:`ufsmm_sim.control.loop`) gives a controller one :class:`Observation` per
camera frame, built from the tracker and the part detector only (never from ground truth), and
takes back one :class:`ForceRequest`: the in-plane magnetic force it wants on the robot and,
optionally, the heading it wants the robot to have. The autopilot, the scripted replay, the
console operator and a Gymnasium agent are all controllers; the limiter and the actuation law
that turn a request into coil currents are shared by all of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading_of(direction) -> float:
    """Heading theta whose push axis (-sin theta, cos theta) points along ``direction``."""
    return math.atan2(-float(direction[0]), float(direction[1]))


def push_axis(theta: float) -> np.ndarray:
    """Unit push direction (robot +y) of heading ``theta`` in the dish frame, shape (2,)."""
    return np.array([-math.sin(theta), math.cos(theta)])


@dataclass(frozen=True)
class Observation:
    """What a controller may know at one frame (all from the camera).

    Attributes
    ----------
    t_s : float
        Frame time, s.
    robot_ok : bool
        Tracker lock; when False, pose/force are the last good values or NaN.
    robot_pose : ndarray, shape (3,)
        Tracked ``(x_m, y_m, theta_rad)``.
    force_N : ndarray, shape (2,)
        Tracked spring force, robot frame, N (pushing with the probe front: ``force_N[1] > 0``).
    parts : dict
        name -> detected ``(x_m, y_m, theta_rad)`` (last known if not seen this frame).
    """

    t_s: float
    robot_ok: bool
    robot_pose: np.ndarray
    force_N: np.ndarray
    parts: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class ForceRequest:
    """A controller's wish for one frame.

    Attributes
    ----------
    force_N : ndarray, shape (2,)
        In-plane magnetic force on the robot, dish frame, N. Zero means coils off.
    heading_rad : float or None
        The heading the robot should turn to (its long axis follows the field). None lets
        the actuation law steer: it turns the robot towards the force, or backs it up when
        the force points behind it (see :class:`ufsmm_sim.control.actuation.Actuator`).
    """

    force_N: np.ndarray
    heading_rad: float | None = None

    @classmethod
    def zero(cls, heading_rad: float | None = None) -> ForceRequest:
        return cls(np.zeros(2), heading_rad)

    @property
    def is_zero(self) -> bool:
        return not bool(np.any(self.force_N))

    def scaled(self, factor: float) -> ForceRequest:
        return ForceRequest(np.asarray(self.force_N, dtype=float) * factor, self.heading_rad)


@runtime_checkable
class Controller(Protocol):
    """Anything that drives the robot through the closed loop.

    Implementations: :class:`~ufsmm_sim.control.autopilot.Autopilot`,
    :class:`~ufsmm_sim.control.scripted.ScriptedCommands`,
    :class:`~ufsmm_sim.teleop.operator.ConsoleOperator`,
    :class:`~ufsmm_sim.control.loop.ExternalCommands` (a Gymnasium agent's actions).

    Attributes
    ----------
    log : list of str
        Human-readable events (phase changes, re-plans, failures), in order.
    """

    log: list[str]

    def act(self, obs: Observation) -> ForceRequest:
        """The request for this frame."""

    @property
    def done(self) -> bool:
        """True once the controller has nothing more to do (the loop may stop)."""

    def describe(self) -> str:
        """Short label of what it is doing now (e.g. the autopilot's phase)."""
