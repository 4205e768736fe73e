"""The one actuation law: a :class:`~ufsmm_sim.control.controller.ForceRequest` -> coil currents.

Every user of the closed loop (scenario autopilot, console operator, Gymnasium envs) turns
requests into currents here, at the robot's *estimated* pose (tracked on the rig and in the
scenario runner), with :func:`ufsmm_sim.magnetics.allocate_currents`. What differs between
uses is configuration (:class:`ActuationConfig` and its presets), not code.

The law
-------
The Ni body is a soft magnet whose long axis (robot +y) follows the field within milliseconds,
so the field direction *is* a heading command, and the body can only be pulled along that
axis (either way round: a soft magnet has no polarity). Per call, with tracked heading ``th``:

1. **Target heading.** The request's ``heading_rad``, or, when it has none, *steering*: the
   direction of the force, except for forces more than ``reverse_cone_rad`` behind the
   heading, which are met by backing up without turning.
2. **Rate limit.** The commanded heading turns from ``th`` by at most ``max_turn_rad`` per
   call: a soft magnet aligns with the field *axis*, so a turn of more than 90 degrees in one
   command could leave the probe trailing.
3. **Pull along the commanded axis.** Only the force's component along that axis is requested
   (signed), at least ``min_projection`` of its magnitude (forward) while turning, at least
   ``turn_pull_N`` while a steered turn of more than 0.1 rad is under way (the aligning torque
   grows with the field, so a weak pull cannot turn the robot against floor friction), and at
   least ``min_pull_N`` (the field that comes with it keeps or turns the heading).
4. **Rotation mode.** A pull weaker than ``weak_pull_N`` (holding, aligning) is not allocated:
   its own field is too weak to turn the robot, and topping it up would multiply its gradient
   force by the larger moment (measured: 200 um of drift in two frames). Instead the opposed
   pair pattern makes a near-uniform field of ``turn_field_T`` along the commanded axis (the
   original rig's joystick "rotation mode"): 20 mT leaves < 1 degree of stall (4.5 degrees at
   9 mT).
5. **Allocation** at the Ni centre with ``n_starts`` / ``max_iter`` and ``max_fraction`` of the
   coil limits; with ``warm_start`` the solve starts from the previous answer
   (:class:`~ufsmm_sim.magnetics.allocation.WarmAllocator`: the same objective, accepted
   only when it meets the request to 1e-4, else the full solver), ~3x cheaper per call.
6. **Alignment check.** The soft magnet turns to the field, so an answer whose field at the
   Ni centre lies more than ``max_field_angle_rad`` off the commanded axis turns the robot
   whatever heading was asked. The solver's cheapest start can end in such a local minimum
   (measured, robot 5 pushing at 0.95 mm/s, row layout seed 403: a 7.8 uN request answered
   with the field 64 degrees off the axis, 10 mT instead of 34 mT, 2.2 nN m of torque; the
   robot turned 2 degrees per frame and the part slipped off the probe at the same spot on
   four attempts). Such an answer is solved again from more starts (``retry_starts``) and
   the better-aligned answer kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, heading_of, push_axis, wrap
from ufsmm_sim.magnetics import allocate_currents
from ufsmm_sim.magnetics.allocation import WarmAllocator
from ufsmm_sim.magnetics.fieldmap import shared_field_map

__all__ = ["ActuationConfig", "Actuator", "heading_of", "push_axis", "wrap"]

STEER_TURN_RAD = 0.1
"""A steered request more than this off the heading counts as a turn (``turn_pull_N``)."""


@dataclass(frozen=True)
class ActuationConfig:
    """Settings of the actuation law (see the module docstring). SI units.

    Attributes
    ----------
    max_fraction : float
        Fraction (0, 1] of the coil limits that may be used.
    max_turn_rad : float
        Largest change of commanded heading per call.
    reverse_cone_rad : float
        Steering only: a force more than this off the heading backs the robot up.
    min_projection : float
        Steering only: the pull is at least this fraction of the force while turning.
    turn_pull_N : float
        Steering only: smallest pull while turning by more than 0.1 rad.
    min_pull_N : float
        Smallest pull of a non-zero request.
    weak_pull_N : float
        Pulls weaker than this use the rotation mode (0 disables it).
    turn_field_T : float
        Field magnitude at the robot in rotation mode.
    n_starts, max_iter : int
        Starts and iteration cap of the allocation solver (1 start ~1.2 ms, 2 ~2.1 ms).
    warm_start : bool
        Start each solve from the previous answer (:class:`WarmAllocator`; the full solver
        with ``n_starts`` / ``max_iter`` answers when that does not meet the request).
    max_field_angle_rad : float
        An allocated field further than this off the commanded axis (the body turns to it)
        is solved again from ``retry_starts`` starts (not with ``warm_start``).
    retry_starts : int
        Starts of that second solve (it keeps whichever answer is better aligned); 9 is
        every candidate start with four coils (measured in the `l_shape` layout seed 404:
        4 starts left 9-15 degrees where 9 found 0.3-0.7).
    """

    max_fraction: float = 0.9
    max_turn_rad: float = math.radians(35)
    reverse_cone_rad: float = 2.4
    min_projection: float = 0.0
    turn_pull_N: float = 0.0
    min_pull_N: float = 0.4e-6
    weak_pull_N: float = 0.7e-6
    turn_field_T: float = 0.02
    n_starts: int = 1
    max_iter: int = 40
    warm_start: bool = False
    max_field_angle_rad: float = math.radians(10)
    retry_starts: int = 9

    def __post_init__(self) -> None:
        if not 0 < self.max_fraction <= 1:
            raise ValueError(f"max_fraction must be in (0, 1], got {self.max_fraction!r}")
        for name in ("max_turn_rad", "reverse_cone_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= math.pi):
                raise ValueError(f"{name} must be in (0, pi], got {v!r}")
        for name in ("min_projection", "turn_pull_N", "min_pull_N", "weak_pull_N", "turn_field_T"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if self.n_starts < 1 or self.max_iter < 1 or self.retry_starts < 1:
            raise ValueError("n_starts, max_iter and retry_starts must be >= 1")
        if not (math.isfinite(self.max_field_angle_rad) and 0 < self.max_field_angle_rad):
            raise ValueError(
                f"max_field_angle_rad must be finite and > 0, got {self.max_field_angle_rad!r}"
            )

    @classmethod
    def autopilot(cls) -> ActuationConfig:
        """The scenario autopilot: it always gives a heading; one allocation start (the
        shipped scenarios place within 24 um either way, at half the cost)."""
        return cls()

    @classmethod
    def console(cls) -> ActuationConfig:
        """The console operator: steers towards the requested direction (arrow keys), backs
        up for requests behind the robot, rotation mode for weak requests."""
        return cls(min_projection=0.5, n_starts=2)

    @classmethod
    def env(cls, max_force_N: float) -> ActuationConfig:
        """The Gymnasium push envs (an agent's raw action): full coil range, 0.5 rad per
        step, turns pull at least 4 uN (or the env's force scale), no rotation mode, a
        10-iteration solve from the two cheapest starts.

        Two starts, not one: with the iron cores' saturation law a single start misses the
        reachable force on about one request in ten (150 random poses and 1-20 uN requests
        along the heading: 16 below 90 % of the 2-start, 40-iteration answer, the worst 1 %
        of it; with two starts 6, the worst 67 %), and a missed request stalls the robot
        (measured in Push-v0: 0.25 uN delivered of 5 uN, the robot still for 150 steps).
        The second start costs about 20 % per call. Warm-started
        (:class:`~ufsmm_sim.magnetics.allocation.WarmAllocator`): consecutive steps start
        from the last answer, the full solver answering when that does not meet the request
        to 1e-4 (measured: ~3x cheaper per allocation)."""
        return cls(
            max_fraction=1.0,
            max_turn_rad=0.5,
            min_projection=0.5,
            turn_pull_N=min(4e-6, float(max_force_N)),
            min_pull_N=0.0,
            weak_pull_N=0.0,
            n_starts=2,
            max_iter=10,
            warm_start=True,
        )


class Actuator:
    """Turns force requests into currents for one robot in one rig.

    Parameters
    ----------
    coils : CoilSystem
        ``rig.coils``.
    magnet : SoftMagnet
        The model of the robot's Ni body (on the rig: the fitted one).
    ni_offset_m : (float, float, float)
        Ni centre in the robot frame, m; z is its height above the floor.
    config : ActuationConfig, optional
        Defaults to :meth:`ActuationConfig.autopilot`.
    """

    def __init__(self, coils, magnet, ni_offset_m, config: ActuationConfig | None = None) -> None:
        self.coils = coils
        self.magnet = magnet
        self.ni_offset_m = tuple(float(v) for v in ni_offset_m)
        self.config = config or ActuationConfig.autopilot()
        self.heading_cmd: float | None = None
        """The heading commanded by the last non-zero request (rate-limited), rad."""
        self.allocator = None
        """The warm-started solver (``config.warm_start``), else None."""
        if self.config.warm_start:
            cfg = self.config
            self.allocator = WarmAllocator(
                coils,
                magnet,
                max_fraction=cfg.max_fraction,
                n_starts=cfg.n_starts,
                max_iter=cfg.max_iter,
            )

    @classmethod
    def for_robot(cls, robot, rig, config: ActuationConfig | None = None) -> Actuator:
        """The actuator of a catalog robot in a rig, with the rig's fitted Ni moment."""
        from ufsmm_sim.geometry import ni_magnet, robot_shape

        magnet = ni_magnet(robot, rig.fitted.ni_moment_scale)
        return cls(rig.coils, magnet, robot_shape(robot).ni_centre_m, config)

    def reset(self) -> None:
        self.heading_cmd = None
        if self.allocator is not None:
            self.allocator.reset()

    def currents(self, pose, request: ForceRequest) -> np.ndarray:
        """Currents (n_coils,), A, for ``request`` with the robot at the estimated ``pose``
        ``(x_m, y_m, theta_rad)``. A zero request, or an unknown (non-finite) pose, gives
        zero currents.

        Raises
        ------
        ValueError
            A non-finite force or heading.
        """
        cfg = self.config
        f = np.asarray(request.force_N, dtype=float)
        if f.shape != (2,) or not np.all(np.isfinite(f)):
            raise ValueError(f"requested force must be 2 finite numbers (N), got {f!r}")
        if request.heading_rad is not None and not math.isfinite(request.heading_rad):
            raise ValueError(f"requested heading must be finite, got {request.heading_rad!r}")
        n = float(np.hypot(f[0], f[1]))
        pose = np.asarray(pose, dtype=float)
        if n < 1e-12 or not np.all(np.isfinite(pose)):
            return np.zeros(self.coils.n)
        x, y, th = (float(v) for v in pose)
        steering = request.heading_rad is None
        diff = wrap(heading_of(f) - th)
        if not steering:
            target = float(request.heading_rad)
        elif abs(diff) > cfg.reverse_cone_rad:
            target = th  # back up without turning
        else:
            target = heading_of(f)
        step = max(-cfg.max_turn_rad, min(cfg.max_turn_rad, wrap(target - th)))
        self.heading_cmd = h = th + step
        a = push_axis(h)
        along = float(f @ a)
        if steering and abs(diff) <= cfg.reverse_cone_rad:
            along = max(along, cfg.min_projection * n)
            if abs(diff) > STEER_TURN_RAD:
                along = max(along, cfg.turn_pull_N)
        if abs(along) < cfg.min_pull_N:
            along = math.copysign(cfg.min_pull_N, along if along != 0 else 1.0)
        c, s = math.cos(th), math.sin(th)
        nx, ny, nz = self.ni_offset_m
        p = np.array([x + c * nx - s * ny, y + s * nx + c * ny, nz])
        if abs(along) < cfg.weak_pull_N:
            return self._turn_field(p, a)
        if self.allocator is not None:
            return self.allocator(p, h, along * a)

        def solve(n_starts: int) -> np.ndarray:
            return allocate_currents(
                self.coils,
                self.magnet,
                p,
                h,
                along * a,
                max_fraction=cfg.max_fraction,
                n_starts=n_starts,
                max_iter=cfg.max_iter,
            )

        currents = solve(cfg.n_starts)
        off = self.field_angle(p, currents, a)
        if off > cfg.max_field_angle_rad and cfg.retry_starts > cfg.n_starts:
            again = solve(cfg.retry_starts)
            if self.field_angle(p, again, a) < off:
                currents = again
        return currents

    def field_angle(self, p: np.ndarray, currents: np.ndarray, axis: np.ndarray) -> float:
        """Angle (rad, 0 to pi/2) between the in-plane field the ``currents`` (n_coils,) A
        make at ``p`` (3,) m and the axis *line* ``axis`` (2,) (a soft magnet has no
        polarity); pi/2 when there is no in-plane field. The field comes from the physics'
        shared field map (< 1e-5 of each sheet's field; exact where the map does not reach),
        not the exact loop sums (~0.3-0.6 ms a point), since this runs on every request."""
        x, y, z = (float(v) for v in p)
        bs, _ = shared_field_map(self.coils, z).sheet_fields(x, y, z)
        b = (self.coils.amplitudes(currents)[0] @ bs)[:2]
        nb = float(np.hypot(*b))
        if nb == 0.0:
            return math.pi / 2
        return math.acos(min(1.0, abs(float(b @ axis)) / nb))

    def _turn_field(self, p: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Currents for a field of ``turn_field_T`` along ``axis`` at ``p`` from the
        uniform-field pair pattern: the +x and -x coils in opposite senses add their fields
        at the centre and cancel their gradients there (likewise y); off centre the residual
        gradient pull is ~0.1 uN at 1.2 mm, below the robot's static friction."""
        cfg = self.config
        pattern = np.array([axis[0], -axis[0], axis[1], -axis[1]])
        currents = np.zeros(self.coils.n)
        # the iron cores are slightly nonlinear: scale by the secant field per ampere at the
        # currents found so far (two passes bring the field within 1e-6 of the target)
        for _ in range(3):
            bk, _ = self.coils.unit_fields(p, currents if np.any(currents) else None)
            per_amp = float((pattern @ bk)[:2] @ axis)
            if per_amp <= 0:
                return np.zeros(self.coils.n)
            currents = pattern * (cfg.turn_field_T / per_amp)
        lim = self.coils.max_current_A * cfg.max_fraction
        over = np.max(np.abs(currents) / lim)
        if over > 1:
            currents = currents / over
        total = self.coils.total_max_current_A
        if total is not None and np.sum(np.abs(currents)) > total * cfg.max_fraction:
            currents *= total * cfg.max_fraction / np.sum(np.abs(currents))
        return currents
