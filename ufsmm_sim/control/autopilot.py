"""Force-guided autopilot: plans and executes pushes from what the camera sees.

The paper's operator drove the robot by hand and watched a force readout that turned red
above a threshold. The autopilot does that job: for each task it plans an approach behind
the part on the line to its goal, aligns, pushes while steering the part onto the line, and
backs off; it closes the loop on the **tracked** force (never the twin's truth) and, with
guiding on, scales its pull down as the tracked force nears the threshold and releases it
above ``stop_fraction`` of it. It sees only an :class:`Observation`: the tracked robot pose
and spring force, and the detected part poses, exactly as the rig provides them.

Everything is SI; the robot is overdamped (velocity ~ pull / drag), so the controller
commands *forces* through a velocity-like proportional law with a friction floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.control.actuation import heading_of, push_axis, wrap


ALIGN_PULL_N = 0.6e-6
"""Pull along the wanted heading while aligning: below static friction, so the robot turns
on the spot (the field's torque beats friction by ~20x at this force)."""


@dataclass(frozen=True)
class Observation:
    """What the controller may know at one frame (all from the camera).

    Attributes
    ----------
    t_s : float
    robot_ok : bool
        Tracker lock; when False, pose/force are the last good values or NaN.
    robot_pose : ndarray (3,)
        Tracked ``(x_m, y_m, theta_rad)``.
    force_N : ndarray (2,)
        Tracked spring force, robot frame (pushing with the probe front: ``force_N[1] > 0``).
    parts : dict
        name -> detected ``(x_m, y_m, theta_rad)`` (last known if not seen this frame).
    """

    t_s: float
    robot_ok: bool
    robot_pose: np.ndarray
    force_N: np.ndarray
    parts: dict[str, np.ndarray]


@dataclass(frozen=True)
class PushTask:
    """Push part ``part`` until its centre is within ``tolerance_m`` of ``goal_m``."""

    part: str
    goal_m: tuple[float, float]
    tolerance_m: float = 50e-6
    kind: str = "push"


@dataclass(frozen=True)
class PressTask:
    """Control push: press the probe ``repeat`` times against the fixed point ``target_m``
    (e.g. an obstacle face) from the direction ``heading_rad``, up to ``force_N``."""

    target_m: tuple[float, float]
    heading_rad: float
    force_N: float
    repeat: int = 3
    hold_s: float = 0.4
    kind: str = "press"


@dataclass
class AutopilotSettings:
    """Controller gains and limits (SI). Defaults suit robots 2-3 in the default rig."""

    travel_speed_m_s: float = 1.5e-3
    push_speed_m_s: float = 0.6e-3
    drag_N_s_m: float = 2.5e-3
    """Estimated film drag of the robot: turns a wanted speed into a pull."""
    friction_N: float = 0.8e-6
    """Pull needed to overcome the robot's Coulomb friction (velocity law floor)."""
    max_pull_N: float = 20e-6
    position_tol_m: float = 25e-6
    final_zone_m: float = 70e-6
    """Within this distance of a target the robot stops turning towards it."""
    heading_tol_rad: float = math.radians(6)
    clearance_m: float = 120e-6
    """Gap kept between the probe front and a part while approaching it."""
    lateral_tol_m: float = 90e-6
    """A part this far off the probe's centre line is re-approached."""
    retreat_m: float = 350e-6
    lead_in_m: float = 400e-6
    """Length of the straight run-in along the push line before the approach point."""
    avoid_radius_m: float = 820e-6
    """Robot-centre to part-centre distance kept while travelling (half the robot's
    diagonal plus a part)."""
    guiding: bool = True
    threshold_N: float = 3e-6
    limit_fraction: float = 0.5
    """With guiding, the pull is scaled down above this fraction of the threshold ..."""
    stop_fraction: float = 0.8
    """... and released above this one."""


@dataclass
class _Goto:
    target: np.ndarray
    heading: float
    face_travel: bool = True


class Autopilot:
    """Executes a list of tasks; :meth:`act` maps an observation to a force request.

    Parameters
    ----------
    tasks : list of PushTask / PressTask
    probe_front_m : float
        Robot-frame y of the probe front at zero deflection.
    part_radius_m : dict
        name -> half extent of each part along a push (for planning contact).
    settings : AutopilotSettings
    """

    def __init__(
        self,
        tasks,
        probe_front_m: float,
        part_radius_m: dict[str, float],
        settings: AutopilotSettings | None = None,
        obstacles: list | None = None,
    ) -> None:
        self.tasks = list(tasks)
        self.front = probe_front_m
        self.part_r = dict(part_radius_m)
        self.s = settings or AutopilotSettings()
        self.obstacles = obstacles or []
        self.task_i = 0
        self.phase = "plan"
        self.phase_t0 = 0.0
        self._goto: _Goto | None = None
        self._waypoints: list[np.ndarray] = []
        self._press_count = 0
        self.log: list[str] = []
        self.done = not self.tasks

    # --------------------------------------------------------------------------- public
    @property
    def current_task(self):
        return self.tasks[self.task_i] if self.task_i < len(self.tasks) else None

    def describe(self) -> str:
        t = self.current_task
        if t is None:
            return "done"
        name = t.part if t.kind == "push" else "press"
        return f"task {self.task_i + 1}/{len(self.tasks)} {name}: {self.phase}"

    def act(self, obs: Observation) -> tuple[np.ndarray, float]:
        """Force request (dish frame, N) and wanted heading (rad) for this frame."""
        if self.done:
            return np.zeros(2), float(obs.robot_pose[2])
        if not obs.robot_ok:
            # no lock: stop pulling (the runner's supervisor zeroes the coils if it lasts)
            return np.zeros(2), float(obs.robot_pose[2])
        task = self.current_task
        if task.kind == "push":
            return self._push(task, obs)
        return self._press(task, obs)

    # ---------------------------------------------------------------------------- phases
    def _set(self, phase: str, t: float) -> None:
        if phase != self.phase:
            self.log.append(f"{t:7.3f} s  {self.describe()} -> {phase}")
        self.phase = phase
        self.phase_t0 = t

    def _next_task(self, t: float) -> None:
        self.task_i += 1
        self._waypoints = []
        self.phase = "plan"
        self.phase_t0 = t
        if self.task_i >= len(self.tasks):
            self.done = True
            self.log.append(f"{t:7.3f} s  all tasks done")

    def _push(self, task: PushTask, obs: Observation):
        s = self.s
        pose = obs.robot_pose
        xy, th = pose[:2], float(pose[2])
        part = obs.parts.get(task.part)
        if part is None:
            return np.zeros(2), th
        p = np.asarray(part[:2], dtype=float)
        goal = np.asarray(task.goal_m, dtype=float)
        to_goal = goal - p
        dist_goal = float(np.hypot(*to_goal))
        r = self.part_r.get(task.part, 75e-6)
        if self.phase == "plan":
            if dist_goal <= task.tolerance_m * 0.6:
                self._set("retreat", obs.t_s)
            else:
                u = to_goal / dist_goal
                approach = p - u * (r + s.clearance_m + self.front)
                # come in along the push line from a point further back, so the last stretch
                # is driven facing the push direction and its steering removes the lateral
                # error (turning on the spot at the end would swing the probe sideways)
                lead_in = approach - u * s.lead_in_m
                self._waypoints = self._route(xy, lead_in, exclude=task.part, parts=obs.parts)
                self._waypoints.append(approach)
                self._goto = _Goto(approach, heading_of(u))
                self._set("approach", obs.t_s)
        if self.phase == "approach":
            f, hd, arrived = self._travel(obs)
            if arrived:
                self._set("align", obs.t_s)
            return f, hd
        if self.phase == "align":
            g = self._goto
            f = self._hold(xy, g.target, slow=True) + ALIGN_PULL_N * push_axis(g.heading)
            if (
                abs(wrap(th - g.heading)) < s.heading_tol_rad
                and np.hypot(*(g.target - xy)) < 2 * s.position_tol_m
            ):
                self._set("push", obs.t_s)
            elif obs.t_s - self.phase_t0 > 3.0:
                self._set("plan", obs.t_s)
            return f, g.heading
        if self.phase == "push":
            a = push_axis(th)
            tip = xy + a * self.front
            rel = p - tip
            lateral = float(rel @ np.array([a[1], -a[0]]))
            ahead = float(rel @ a)
            if dist_goal <= task.tolerance_m * 0.5 or (to_goal @ a) < 0:
                self._set("retreat", obs.t_s)
                return np.zeros(2), th
            if abs(lateral) > s.lateral_tol_m or ahead < -r or ahead > r + 3 * s.clearance_m:
                self.log.append(
                    f"{obs.t_s:7.3f} s  part {task.part} off the probe (lateral "
                    f"{lateral * 1e6:.0f} um, ahead {ahead * 1e6:.0f} um): re-plan"
                )
                self._set("back_off", obs.t_s)
                return np.zeros(2), th
            u = to_goal / dist_goal
            # steer: aim the push so the line probe -> part points at the goal
            hd = heading_of(u) + float(np.clip(lateral / 400e-6, -0.3, 0.3))
            speed = min(s.push_speed_m_s, max(0.15e-3, dist_goal / 0.5))
            pull = self._limit(speed * s.drag_N_s_m + s.friction_N, obs)
            return pull * push_axis(hd), hd
        if self.phase == "back_off":
            if obs.t_s - self.phase_t0 > 0.6:
                self._set("plan", obs.t_s)
                return np.zeros(2), th
            return -(s.friction_N + 0.3e-3 * s.drag_N_s_m) * push_axis(th), th
        if self.phase == "retreat":
            if obs.t_s - self.phase_t0 > s.retreat_m / 0.5e-3:
                self._next_task(obs.t_s)
                return np.zeros(2), th
            return -(s.friction_N + 0.5e-3 * s.drag_N_s_m) * push_axis(th), th
        raise RuntimeError(f"unknown phase {self.phase}")

    def _press(self, task: PressTask, obs: Observation):
        s = self.s
        xy, th = obs.robot_pose[:2], float(obs.robot_pose[2])
        a_goal = push_axis(task.heading_rad)
        target = np.asarray(task.target_m, dtype=float)
        if self.phase == "plan":
            start = target - a_goal * (self.front + s.clearance_m + 100e-6)
            self._waypoints = self._route(xy, start, exclude=None, parts={})
            self._goto = _Goto(start, task.heading_rad)
            self._set("approach", obs.t_s)
        if self.phase == "approach":
            f, hd, arrived = self._travel(obs)
            if arrived:
                self._set("align", obs.t_s)
            return f, hd
        if self.phase == "align":
            g = self._goto
            if abs(wrap(th - g.heading)) < s.heading_tol_rad:
                self._set("press", obs.t_s)
            return self._hold(xy, g.target, slow=True) + ALIGN_PULL_N * push_axis(g.heading), g.heading
        if self.phase == "press":
            fy = float(obs.force_N[1])
            goal_force = task.force_N
            if s.guiding:
                goal_force = min(goal_force, s.limit_fraction * s.threshold_N * 1.4)
            if fy >= 0.95 * goal_force or obs.t_s - self.phase_t0 > 4.0:
                self._set("hold", obs.t_s)
            pull = (
                s.friction_N
                + 0.4e-3 * s.drag_N_s_m
                + max(0.0, goal_force - fy) * 1.5
                + max(0.0, fy)
            )
            pull = self._limit(min(pull, 1.3 * goal_force + s.friction_N), obs)
            return pull * push_axis(task.heading_rad), task.heading_rad
        if self.phase == "hold":
            if obs.t_s - self.phase_t0 > task.hold_s:
                self._set("release", obs.t_s)
            pull = self._limit(task.force_N + s.friction_N, obs)
            return pull * push_axis(task.heading_rad), task.heading_rad
        if self.phase == "release":
            if obs.t_s - self.phase_t0 > 0.6:
                self._press_count += 1
                if self._press_count >= task.repeat:
                    self._press_count = 0
                    self._next_task(obs.t_s)
                else:
                    self._set("press", obs.t_s)
                return np.zeros(2), th
            return -(s.friction_N + 0.4e-3 * s.drag_N_s_m) * push_axis(th), th
        raise RuntimeError(f"unknown phase {self.phase}")

    # --------------------------------------------------------------------------- helpers
    def _limit(self, pull: float, obs: Observation) -> float:
        """Guiding: scale the pull down as the tracked force nears the threshold."""
        s = self.s
        if not s.guiding:
            return min(pull, s.max_pull_N)
        f = float(np.hypot(*obs.force_N))
        lo, hi = s.limit_fraction * s.threshold_N, s.stop_fraction * s.threshold_N
        if f >= hi:
            return 0.0
        if f > lo:
            pull *= (hi - f) / (hi - lo)
        return min(pull, s.max_pull_N)

    def _hold(self, xy, target, slow: bool = False) -> np.ndarray:
        s = self.s
        e = np.asarray(target) - xy
        d = float(np.hypot(*e))
        if d < s.position_tol_m * 0.5:
            return np.zeros(2)
        v = min(s.travel_speed_m_s * (0.3 if slow else 1.0), d / 0.25)
        return e / d * (v * s.drag_N_s_m + s.friction_N)

    def _travel(self, obs: Observation):
        """Follow the waypoints to the goto target; returns (force, heading, arrived).

        The robot can only be pulled along its long axis, so it turns to face (or back
        along) the direction of travel; within ``final_zone_m`` of the last target it stops
        turning and only closes the error along its axis (the lateral remainder, at most
        the zone, is what the align and push phases steer out).
        """
        s = self.s
        xy, th = obs.robot_pose[:2], float(obs.robot_pose[2])
        g = self._goto
        while self._waypoints and np.hypot(*(self._waypoints[0] - xy)) < 4 * s.position_tol_m:
            self._waypoints.pop(0)
        target = self._waypoints[0] if self._waypoints else g.target
        e = target - xy
        d = float(np.hypot(*e))
        final = not self._waypoints
        if final and d < s.final_zone_m:
            a = push_axis(th)
            along = float(e @ a)
            if abs(along) < s.position_tol_m:
                return np.zeros(2), th, True
            pull = min(s.travel_speed_m_s * 0.3, abs(along) / 0.25) * s.drag_N_s_m + s.friction_N
            return math.copysign(pull, along) * a, th, False
        hd = heading_of(e)
        if abs(wrap(hd - th)) > math.radians(100) and d < 600e-6:
            hd = wrap(hd + math.pi)  # short hop: back up along the axis instead of turning round
        v = min(s.travel_speed_m_s, d / 0.3)
        # pull only once roughly facing the way: a soft magnet turns in ~ms, moves in ~s
        facing = abs(math.sin(wrap(hd - th))) < 0.5
        pull = (v * s.drag_N_s_m + s.friction_N) if facing else 0.5 * s.friction_N
        return e / max(d, 1e-12) * pull, hd, False

    def _route(self, start, goal, exclude: str | None, parts: dict) -> list[np.ndarray]:
        """Waypoints from ``start`` to ``goal`` keeping ``avoid_radius_m`` from every part
        centre (but ``exclude``'s, which is approached deliberately) and obstacle centre."""
        obstacles = [np.asarray(v[:2], dtype=float) for k, v in parts.items() if k != exclude]
        obstacles += [np.asarray(o, dtype=float) for o in self.obstacles]
        pts = [np.asarray(start, dtype=float)]
        goal = np.asarray(goal, dtype=float)
        R = self.s.avoid_radius_m
        for _ in range(4):
            a = pts[-1]
            hit = None
            for c in obstacles:
                ab = goal - a
                L2 = float(ab @ ab)
                if L2 < 1e-18:
                    break
                t = float(np.clip((c - a) @ ab / L2, 0, 1))
                if (
                    np.hypot(*(a + t * ab - c)) < R
                    and 0 < t < 1
                    and np.hypot(*(goal - c)) > 0.5 * R
                ):
                    hit = c
                    break
            if hit is None:
                break
            ab = goal - a
            n = np.array([-ab[1], ab[0]]) / np.hypot(*ab)
            side = 1.0 if (hit - a) @ n < 0 else -1.0
            pts.append(hit + side * n * R * 1.15)
        return pts[1:] + [goal]


@dataclass
class ScriptedCommands:
    """Replays requested forces from a ``commands.csv`` (columns ``t_s,fx_uN,fy_uN``; dish
    frame), e.g. a recorded teleop session, with zero-order hold."""

    t_s: np.ndarray
    force_N: np.ndarray
    done: bool = False
    log: list = field(default_factory=list)

    @classmethod
    def from_csv(cls, path) -> ScriptedCommands:
        import csv

        from ufsmm_sim.errors import ConfigError

        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or not {"t_s", "fx_uN", "fy_uN"} <= set(rows[0]):
            raise ConfigError(f"{path}: needs columns t_s,fx_uN,fy_uN")
        try:
            t = np.array([float(r["t_s"]) for r in rows])
            f = np.array([[float(r["fx_uN"]), float(r["fy_uN"])] for r in rows]) * 1e-6
        except ValueError as exc:
            raise ConfigError(f"{path}: non-numeric value ({exc})") from exc
        if np.any(np.diff(t) < 0) or not np.all(np.isfinite(f)):
            raise ConfigError(f"{path}: t_s must be non-decreasing and forces finite")
        return cls(t, f)

    def describe(self) -> str:
        return "scripted" if not self.done else "done"

    def act(self, obs: Observation):
        i = int(np.searchsorted(self.t_s, obs.t_s, side="right")) - 1
        if obs.t_s > self.t_s[-1] + 0.5:
            self.done = True
        if i < 0 or self.done:
            return np.zeros(2), float(obs.robot_pose[2])
        f = self.force_N[i]
        hd = heading_of(f) if np.hypot(*f) > 0 else float(obs.robot_pose[2])
        if abs(wrap(hd - float(obs.robot_pose[2]))) > math.radians(100):
            hd = wrap(hd + math.pi)
        return f, hd
