"""Scripted push policy for the push environments: ``policy(obs) -> action``.

Works on the ``observation`` vector alone (decoded by :mod:`ufsmm_sim.envs.layout`; no
ground truth beyond what the env observes, so with ``force_source="vision"`` it is
force-limited on the tracked force). Parts are pushed one at a time, in index order, each to
its goal. Per part, a small state machine:

``approach``
    Drive the robot origin to the pre-push point ``P = part - u * standoff`` behind the part
    on the goal line (``u`` = unit vector part -> goal), going round the part: first sideways
    to ``lateral_clear_mm`` off the goal line while in front of the part, then back along the
    line, then in. The env steers the heading to the direction of travel.
``align``
    At ``P``, request a small force along ``u`` so the field (heading) turns to face the goal.
``push``
    Pull along ``u`` (recomputed from the part each step), before contact with a lateral
    correction that brings the robot origin onto the line through the part and the goal (not
    in contact: there, turning off the line swings the probe and the part further round);
    force tapers with the remaining distance. Force limit: above
    ``slow_fraction * threshold`` of tracked push force the pull is scaled down; above
    ``retreat_fraction * threshold`` the robot retreats.
``retreat``
    Back up (request straight back: the env reverses without turning) for ``retreat_steps``,
    then approach again. Also entered when the part slips off the probe (lateral offset above
    ``slip_mm``) or the heading drifts more than ``max_heading_err_rad`` off ``u``.

Distances are in mm, forces in uN. The defaults fit the 150 um parts and the robots' probe
(front 0.6 mm ahead of the origin) at ``max_force_uN = 20``. The forces are sized from the
film drag (``mu A / h`` ~ 9.6e-3 N s/m for robot 2 on the 60 nm film; a free part adds a few
percent): approaching at the env's full scale (20 uN, what the coils reach, ~1.5-2 mm/s) and
pushing at 10 uN (~1 mm/s) take a typical Push-v0 episode ~120-170 of its 300 steps, which
leaves time for one retreat and re-approach (the previous 10 / 6 uN, sized for a 4x thinner
drag, took ~190-290 steps and ran out of time after any retreat).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.control.limiter import ramp
from ufsmm_sim.envs.layout import decode


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 0 else np.zeros(2)


@dataclass
class PushPolicyConfig:
    """Tunables of :class:`ScriptedPushPolicy` (mm, uN, rad)."""

    probe_front_mm: float = 0.6
    part_half_mm: float = 0.075
    clearance_mm: float = 0.2
    lateral_clear_mm: float = 0.9
    back_mm: float = 0.4
    line_tol_mm: float = 0.08
    at_point_mm: float = 0.06
    approach_uN: float = 20.0
    push_uN: float = 10.0
    min_push_uN: float = 1.5
    taper_mm: float = 0.3
    lateral_gain: float = 2.0
    slip_mm: float = 0.12
    max_heading_err_rad: float = 0.6
    align_uN: float = 4.0
    align_tol_rad: float = 0.12
    slow_fraction: float = 0.6
    retreat_fraction: float = 0.9
    retreat_uN: float = 6.0
    retreat_steps: int = 8
    done_mm: float = 0.02


class ScriptedPushPolicy:
    """Approach - align - push - retreat, force-limited. Call ``reset()`` at each episode.

    Parameters
    ----------
    max_force_uN : float
        The env's ``max_force_uN`` (to normalise the action).
    success_tolerance_mm : float
        Parts closer than this to their goal are left alone.
    config : PushPolicyConfig, optional

    Examples
    --------
    >>> env = gymnasium.make("ufsmm_sim/Push-v0")
    >>> policy = ScriptedPushPolicy.for_env(env)
    >>> obs, info = env.reset(seed=0); policy.reset()
    >>> obs, r, term, trunc, info = env.step(policy(obs))
    """

    def __init__(
        self,
        max_force_uN: float = 20.0,
        success_tolerance_mm: float = 0.05,
        config: PushPolicyConfig | None = None,
    ) -> None:
        self.max_force_uN = float(max_force_uN)
        self.tol_mm = float(success_tolerance_mm)
        self.cfg = config or PushPolicyConfig()
        self.reset()

    @classmethod
    def for_env(cls, env, config: PushPolicyConfig | None = None) -> ScriptedPushPolicy:
        """A policy matched to a (possibly wrapped) push env's force scale and tolerance."""
        u = env.unwrapped
        if getattr(u, "action_type", "force") != "force":
            raise ValueError("ScriptedPushPolicy needs action_type='force'")
        return cls(u.max_force_uN, u.success_tolerance_m * 1e3, config)

    def reset(self) -> None:
        self.phase = "approach"
        self._stage = 0
        self.target = -1
        self._retreat_left = 0

    # --------------------------------------------------------------------------------- call
    def __call__(self, obs) -> np.ndarray:
        o = decode(obs["observation"] if isinstance(obs, dict) else obs)
        cfg = self.cfg
        err = np.linalg.norm(o.parts_xy_mm - o.goals_xy_mm, axis=1)
        todo = [i for i in range(len(err)) if err[i] >= self.tol_mm * 0.6]
        if not todo:
            return np.zeros(2, dtype=np.float32)
        i = todo[0]
        if i != self.target:
            self.target, self.phase = i, "retreat" if self.target >= 0 else "approach"
            self._retreat_left = cfg.retreat_steps if self.phase == "retreat" else 0
        part, goal = o.parts_xy_mm[i], o.goals_xy_mm[i]
        r, th = o.robot_xy_mm, o.theta_rad
        heading = np.array([-math.sin(th), math.cos(th)])
        u = _unit(goal - part)
        n = np.array([-u[1], u[0]])
        standoff = cfg.probe_front_mm + cfg.part_half_mm + cfg.clearance_mm
        pre = part - u * standoff
        thr = o.threshold_uN
        push_f = float(o.force_uN[1])

        if self.phase == "retreat":
            if self._retreat_left > 0:
                self._retreat_left -= 1
                return self._act(-heading * cfg.retreat_uN)
            self.phase, self._stage = "approach", 0

        if self.phase == "approach":
            rel = r - part
            a, b = float(rel @ u), float(rel @ n)
            side = 1.0 if b >= 0 else -1.0
            back = standoff + cfg.back_mm
            behind = part - back * u
            if a > -standoff - 0.1 and abs(b) < cfg.lateral_clear_mm - 0.05:
                geo = 0
            elif a > -back + 0.05:
                geo = 1
            elif abs(b) > cfg.line_tol_mm:
                geo = 2
            else:
                geo = 3
            # stages only advance (hysteresis): out sideways, back beside the part, onto the
            # goal line behind it, in along the line (arriving with the heading along u)
            self._stage = stage = max(self._stage, geo)
            if stage == 0:
                wp = part + side * cfg.lateral_clear_mm * n + a * u
            elif stage == 1:
                wp = part + side * cfg.lateral_clear_mm * n - back * u
            elif stage == 2:
                wp = behind
            else:
                wp = pre
            if stage < 3 and float(np.hypot(*(wp - r))) < 0.08:
                self._stage += 1
            d = wp - r
            dist = float(np.hypot(*d))
            if stage == 3 and dist < cfg.at_point_mm:
                self.phase = "align"
            else:
                mag = cfg.approach_uN * min(1.0, max(0.3, dist / 0.3))
                if stage == 3:
                    mag = min(mag, cfg.push_uN)
                    d = d + (-b) * n  # hold the line while closing in
                return self._act(_unit(d) * mag)

        if self.phase == "align":
            herr = abs(math.atan2(heading[0] * u[1] - heading[1] * u[0], heading @ u))
            if float(np.hypot(*(r - pre))) > 3 * cfg.at_point_mm + 0.1:
                self.phase, self._stage = "approach", 0
            elif herr > 1.2:
                # facing away: a request this far back would reverse, so turn through a
                # direction 1.2 rad off the heading, the shorter way towards u
                sgn = 1.0 if heading[0] * u[1] - heading[1] * u[0] > 0 else -1.0
                c, s_ = math.cos(1.2 * sgn), math.sin(1.2 * sgn)
                turn = np.array(
                    [c * heading[0] - s_ * heading[1], s_ * heading[0] + c * heading[1]]
                )
                return self._act(turn * cfg.align_uN)
            elif herr > cfg.align_tol_rad:
                return self._act(u * cfg.align_uN)
            else:
                self.phase = "push"

        # push
        lat_robot = float((r - part) @ n)  # robot origin off the part-goal line
        rel_part = part - r
        slip = float(rel_part @ np.array([math.cos(th), math.sin(th)]))  # robot-frame x
        ahead = float(rel_part @ heading)
        touching = ahead < cfg.probe_front_mm + cfg.part_half_mm + 0.05
        herr = abs(math.atan2(heading[0] * u[1] - heading[1] * u[0], heading @ u))
        if (touching and abs(slip) > cfg.slip_mm) or herr > cfg.max_heading_err_rad:
            self.phase, self._retreat_left = "retreat", cfg.retreat_steps
            return self._act(-heading * cfg.retreat_uN)
        remaining = float(err[i])
        mag = cfg.min_push_uN + (cfg.push_uN - cfg.min_push_uN) * min(1.0, remaining / cfg.taper_mm)
        if remaining < cfg.done_mm:
            mag = 0.0
        if math.isfinite(thr):
            if push_f > cfg.retreat_fraction * thr:
                self.phase, self._retreat_left = "retreat", cfg.retreat_steps
                return self._act(-heading * cfg.retreat_uN)
            # the shared limiter's ramp (:mod:`ufsmm_sim.control.limiter`), on the tracked fy
            mag *= ramp(push_f, cfg.slow_fraction * thr, cfg.retreat_fraction * thr)
        # Line keeping only before contact: the robot moves sideways onto the part-goal line
        # by turning towards it. Once the part rides on the probe, ``lat_robot`` is the part's
        # offset on the probe plus ``ahead * sin(heading error)``, and turning away from it
        # swings the probe (and the part) further round: a positive feedback (measured: the
        # heading error grew from 0.1 to 0.6 rad over a 0.7 mm push). In contact the pull
        # follows ``u`` (recomputed from the part each step, so the heading tracks the goal).
        corr = 0.0 if touching else max(-0.5, min(0.5, cfg.lateral_gain * lat_robot))
        direction = _unit(u - corr * n)
        return self._act(direction * mag)

    def _act(self, force_uN: np.ndarray) -> np.ndarray:
        a = np.asarray(force_uN, dtype=float) / self.max_force_uN
        n = float(np.hypot(a[0], a[1]))
        if n > 1.0:
            a = a / n
        return a.astype(np.float32)
