"""Identification experiments: coil-command plans that excite what ``fit`` identifies.

A plan is a list of steps run against the *tracked* readings (never ground truth), so the
same plan runs on the twin and on the rig, and adapts to a robot that is faster or slower
than expected (the hidden drag and Ni moment span x4 either way in the documented prior):

* :class:`Hold` ``(currents, seconds)``: fixed currents for a time (the tracker's
  calibration frames at rest, a release after a push).
* :class:`Pull` ``(currents, max_s, max_travel_m)``: free motion until the robot has moved
  ``max_travel_m`` or ``max_s`` passed (keeps a fast robot in view and off the obstacles).
* :class:`Push` ``(currents, hold_s, max_s)``: drive towards an obstacle until the tracked
  force exceeds ``contact_N`` (default: twice the robot's resolution), then hold ``hold_s``.

The field direction never swings by 90 degrees between steps (a diagonal pull is followed by
a pull along one of its axes, never by the other diagonal): a soft magnet aligns with the
field line either way round, and a robot left across the field turns one way or the other on
the slightest difference (a bifurcation that no fit can follow).

Why these steps (see :mod:`ufsmm_sim.twin.fit`): free pulls at two or more current levels
per coil fix each coil's gain and the friction / drag / moment ratios; pushes against a fixed
obstacle are the only data that see the common force scale (the spring is the force
sensor), at two levels to separate the friction offset; a push's resting force carries a
random static-friction offset, so several push events are averaged. Keep the push forces
inside the robot's sensing range for the whole prior (x0.43-2 of the default magnetic force).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim import units as U
from ufsmm_sim.model import GRAVITY

RIG_SAFE_A = 2.0
"""Per-coil current cap of the adapted plans (:class:`ExcitationPolicy` default): the coil
driver board's continuous I^2t rating (``I2T_RATING_MA`` in hardware/firmware/src/config.h,
a running mean of I^2 over 8.2 s). A plan that never exceeds it cannot latch the board's
I2T fault; at 3 A the re-sized plans did, on the emulated board, within two sessions."""

FRICTION_GUESS_N = 0.7e-6
"""A typical friction force of a robot on the floor (~mu W: 0.4 x its ~2 uN apparent weight),
for the current adaptation only (what the fit identifies is not this)."""


def apparent_weight_N(sim) -> float:
    """Weight minus buoyancy of robot + probe in the liquid, N: sum of m g (1 - gravcomp)
    over the two bodies of a :class:`~ufsmm_sim.sim.SimBackend`'s compiled model (the model
    adds buoyancy as ``gravcomp = rho_fluid / rho_body``)."""
    mj, m = sim._mj, sim.model
    w = 0.0
    for name in ("robot", "probe"):
        b = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, name)
        w += float(m.body_mass[b]) * (1.0 - float(m.body_gravcomp[b]))
    return w / U.MASS * GRAVITY


def free_speed_m_s(sim, currents_A, pose=(0.0, 0.0, 0.0)) -> float:
    """Overdamped free speed of the robot under ``currents_A`` at ``pose``, m/s.

    ``v = max(|F_mag| - mu W', 0) / c``: the in-plane magnetic pull at the pose (the coil
    model, robot at its heading there), Coulomb friction of the apparent weight, and the film
    drag ``c = mu_f A / h`` (:func:`ufsmm_sim.geometry.film_drag_N_s_m`). This is how the
    command plans here and the test schedules are sized (a pull's travel = v x duration, a
    push's approach time = gap / v) instead of by trial; the inertial time m / c is ~0.1 ms,
    so the robot is at this speed within a frame. Resets ``sim`` at ``pose``.

    Parameters
    ----------
    sim : SimBackend
        The twin (its rig carries the coil gains, Ni moment, drag and friction in use).
    currents_A : array_like, shape (4,)
    pose : (x_m, y_m, theta_rad)
    """
    from ufsmm_sim.geometry import film_drag_N_s_m

    sim.reset(pose=tuple(float(v) for v in pose))
    sim.set_currents(currents_A)
    f = float(np.hypot(*sim.magnetic_wrench()[0][:2]))
    sim.set_currents(np.zeros(4))
    mu_w = sim.rig.substrate.friction * apparent_weight_N(sim)
    return max(f - mu_w, 0.0) / film_drag_N_s_m(sim.robot, sim.rig)


@dataclass(frozen=True)
class Hold:
    currents_A: tuple[float, float, float, float]
    seconds: float


@dataclass(frozen=True)
class Pull:
    currents_A: tuple[float, float, float, float]
    max_s: float
    max_travel_m: float


@dataclass(frozen=True)
class Push:
    currents_A: tuple[float, float, float, float]
    hold_s: float
    max_s: float


class ExcitationPolicy:
    """Turn a plan into per-frame commands from the tracker's readings.

    ``policy(t_s, reading)`` returns the currents for the next frame interval, or None when
    the plan is done.

    Parameters
    ----------
    plan : list of Hold, Pull, Push
    contact_N : float
        Tracked force magnitude that counts as contact for :class:`Push`.
    target_N : float, optional
        Adapt the currents to the robot: when the plan's first :class:`Push` ends, every
        later step's currents are multiplied by ``gain = sqrt(target_N / F)``, ``F`` the mean
        tracked force of that push after contact (below saturation F ~ I^2), clipped to
        ``gain_range`` and to ``max_A`` per coil. A weak robot (small Ni moment, strong
        friction) then still pushes well above the tracker's ~0.2 px bias and moves in its
        pulls; a strong one stays inside the sensing range and slow enough to track.
    max_A : float
        Per-coil current limit the adapted currents respect, A (default
        :data:`RIG_SAFE_A`, the board's continuous rating).
    """

    def __init__(
        self,
        plan,
        contact_N: float,
        target_N: float | None = None,
        max_A: float = RIG_SAFE_A,
        gain_range: tuple[float, float] = (0.6, 2.0),
    ) -> None:
        self.plan = list(plan)
        self.contact_N = float(contact_N)
        self.target_N = None if target_N is None else float(target_N)
        self.max_A = float(max_A)
        self.gain_range = gain_range
        self.gain = 1.0
        self._adapted = target_N is None
        self._push_forces: list[float] = []
        self._k = 0
        self._t0: float | None = None
        self._p0: np.ndarray | None = None
        self._t_contact: float | None = None
        self._last_pos: np.ndarray | None = None

    def _currents(self, step) -> tuple[float, ...]:
        c = np.asarray(step.currents_A, float) * self.gain
        return tuple(float(v) for v in np.clip(c, -self.max_A, self.max_A))

    def _adapt(self) -> None:
        """After the first push: the gain that brings its force to ``target_N``.

        The spring reads ``F_mag - mu W`` at rest and ``F_mag`` goes with I^2 (below
        saturation), so ``gain^2 = (target + f0) / (F + f0)`` with ``f0`` =
        :data:`FRICTION_GUESS_N`; a push that never reached contact (a weak robot held by
        friction) gets the largest gain."""
        self._adapted = True
        lo, hi = self.gain_range
        if not self._push_forces:
            self.gain = hi
            return
        f = float(np.mean(self._push_forces))
        g2 = (self.target_N + FRICTION_GUESS_N) / (max(f, 0.0) + FRICTION_GUESS_N)
        self.gain = float(np.clip(math.sqrt(g2), lo, hi))

    def __call__(self, t_s: float, reading) -> tuple[float, ...] | None:
        pos = None
        if reading is not None and math.isfinite(getattr(reading, "x_m", math.nan)):
            pos = np.array([reading.x_m, reading.y_m])
            self._last_pos = pos
        while self._k < len(self.plan):
            step = self.plan[self._k]
            if self._t0 is None:
                self._t0, self._p0, self._t_contact = t_s, self._last_pos, None
            dt = t_s - self._t0
            if isinstance(step, Hold):
                done = dt >= step.seconds - 1e-9
            elif isinstance(step, Pull):
                moved = (
                    float(np.hypot(*(pos - self._p0)))
                    if pos is not None and self._p0 is not None
                    else 0.0
                )
                done = dt >= step.max_s - 1e-9 or moved >= step.max_travel_m
            else:
                ok = reading is not None and getattr(reading, "ok", False)
                f = math.hypot(reading.fx_uN, reading.fy_uN) * 1e-6 if ok else math.nan
                if self._t_contact is None and ok and f > self.contact_N:
                    self._t_contact = t_s
                if self._t_contact is not None and ok and not self._adapted:
                    self._push_forces.append(f)
                if self._t_contact is None and ok and not self._adapted and dt >= step.max_s - 1e-9:
                    self._push_forces.append(f)  # no contact: what the push reached
                done = dt >= step.max_s - 1e-9 or (
                    self._t_contact is not None and t_s - self._t_contact >= step.hold_s - 1e-9
                )
                if done and not self._adapted:
                    self._adapt()
            if not done:
                return self._currents(step)
            self._k += 1
            self._t0 = None
        return None


PLAN_LEVEL = 1.75
"""Default current scale of :func:`identification_plans` (its first push: 0.8 A x 1.75 =
1.4 A). Sized with :func:`free_speed_m_s` for robot 6 at the starts below, 0.1 mm from the
obstacle, over the corners of :data:`~ufsmm_sim.twin.params.PRIOR`: the slowest robot (Ni
x0.6, gains x0.85, friction x1.5, drag x2: 0.09 mm/s) touches within 1.1 s (the pushes
wait up to 1.5 s), the strongest (Ni x1.5, gains x1.15, friction x0.5, drag x0.5) rests at
12.7 uN, inside robot 6's 25 uN y range; the default robot reads 5.9 uN. The first version
pushed at 0.8 A from 0.25-0.33 mm: with the 60 nm film (drag 9.6e-3 N s/m) the default
robot needs 2.3 s for that, so the first push never touched and the adaptation guessed."""

PUSH_MAX_S = 1.5
"""How long a :class:`Push` of the shipped plans waits for contact (see :data:`PLAN_LEVEL`)."""


def identification_plans(level: float = PLAN_LEVEL) -> dict[str, list]:
    """Two plans for the shipped identification scene (:func:`identification_scene`) and a
    held-out check, currents scaled by ``level`` (:data:`PLAN_LEVEL`).

    ``"wall"`` starts with the probe facing +y 0.25 mm from the wall: pushes with the +y coil
    at two levels, free pulls with -y at two levels and +y, diagonal pulls. ``"post"`` starts
    facing +x near the post: pushes with +x (the reference coil) at two levels, free pulls
    with -x. ``"check"`` mixes both for a held-out session.
    """

    def c(*v):
        return tuple(float(x) * level for x in v)

    wall = [
        Hold(c(0, 0, 0, 0), 0.15),
        Push(c(0, 0, 0.8, 0), 0.25, PUSH_MAX_S),
        Hold(c(0, 0, 1.1, 0), 0.3),
        Hold(c(0, 0, 0, 0), 0.1),
        Pull(c(0, 0, 0, 0.9), 0.35, 0.5e-3),
        Pull(c(0, 0, 0, 0.6), 0.3, 0.3e-3),
        Push(c(0, 0, 0.9, 0), 0.25, PUSH_MAX_S),
        Hold(c(0, 0, 0, 0), 0.1),
        Pull(c(0, 0, 0, 0.8), 0.35, 0.5e-3),
        Pull(c(0.5, 0, 0, 0.5), 0.25, 0.3e-3),
        Pull(c(0, 0, 0, 0.5), 0.15, 0.15e-3),
        Pull(c(0, 0.5, 0, 0.5), 0.25, 0.3e-3),
        Pull(c(0, 0, 0, 0.5), 0.2, 0.2e-3),
        Push(c(0, 0, 1.0, 0), 0.25, PUSH_MAX_S),
        Hold(c(0, 0, 0, 0), 0.1),
    ]
    # the post plan is the wall plan with the x and y coil pairs swapped (+y -> +x, -y -> -x,
    # +x -> +y, -x -> -y): the same excitation seen by the other axis
    post = [
        dataclasses.replace(step, currents_A=tuple(step.currents_A[k] for k in (2, 3, 0, 1)))
        for step in wall
    ]
    check = [
        Hold(c(0, 0, 0, 0), 0.15),
        Push(c(0, 0, 0.85, 0), 0.3, PUSH_MAX_S),
        Hold(c(0, 0, 0, 0), 0.1),
        Pull(c(0, 0, 0, 0.8), 0.35, 0.4e-3),
        Pull(c(0, 0.6, 0, 0.6), 0.3, 0.3e-3),
        Pull(c(0, 0, 0, 0.5), 0.2, 0.2e-3),
        Push(c(0, 0, 1.05, 0), 0.3, PUSH_MAX_S),
        Hold(c(0, 0, 0, 0), 0.1),
    ]
    return {"wall": wall, "post": post, "check": check}


def identification_scene():
    """A wall across +y and a post on +x: fixed obstacles for pushes."""
    from ufsmm_sim.scene import ObstacleSpec, SceneSpec

    return SceneSpec(
        obstacles=(
            ObstacleSpec("wall", (3.0e-3, 200e-6), (0.0, 1.5e-3, 0.0)),
            ObstacleSpec("post", (300e-6, 400e-6), (1.6e-3, -0.9e-3, 0.0)),
        )
    )


IDENTIFICATION_STARTS = {
    # robot 6's probe front is 0.572 mm ahead of its origin: 0.1 mm of free run before the
    # wall's face (y = 1.4 mm) or the post's (x = 1.45 mm); see PLAN_LEVEL
    "wall": (0.0, 0.728e-3, 0.0),
    "post": (0.778e-3, -0.9e-3, -math.pi / 2),
    "check": (-0.8e-3, 0.728e-3, 0.0),
}
