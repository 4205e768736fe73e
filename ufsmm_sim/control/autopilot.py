"""Force-guided autopilot: plans and executes pushes from what the camera sees.

The paper's operator drove the robot by hand and watched a force readout that turned red
above a threshold. The autopilot does that job: for each task it plans an approach behind
the part on the line to its goal, aligns, pushes while steering the part onto the line, and
backs off; it closes the loop on the **tracked** force (never the twin's truth) and, with
guiding on, scales its pull down as the tracked force nears the threshold and releases it
above ``stop_fraction`` of it (that is the loop's :class:`~ufsmm_sim.control.limiter.ForceLimiter`,
shared with the console). It sees only an :class:`~ufsmm_sim.control.controller.Observation`:
the tracked robot pose and spring force, and the detected part poses, exactly as the rig
provides them.

Everything is SI; the robot is overdamped (velocity ~ pull / drag), so the controller
commands *forces* through a velocity-like proportional law with a friction floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, Observation, heading_of, push_axis, wrap

ALIGN_PULL_N = 0.6e-6
"""Pull along the wanted heading while aligning: below static friction, so the robot turns
on the spot (the field's torque beats friction by ~20x at this force)."""


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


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
    max_retreat_m: float = 1.2e-3
    sweep_radius_m: float = 0.93e-3
    """Probe tip to drag centre (0.82 mm) plus half a part's diagonal."""
    lead_in_m: float = 400e-6
    steer_length_m: float = 1.2e-3
    """Heading correction per lateral probe error while pushing (rad per m^-1): turning
    about the drag centre already swings the tip ~0.8 mm/rad, so anything shorter than
    ~1.6 mm overshoots."""
    waypoint_radius_m: float = 250e-6
    """Length of the straight run-in along the push line before the approach point."""
    avoid_radius_m: float = 820e-6
    """Robot-centre to part-centre distance kept while travelling (half the robot's
    diagonal plus a part)."""
    guiding: bool = True
    """Slow down near contacts and keep control pushes below the threshold (the loop's
    limiter then also caps and scales every pull)."""
    threshold_N: float = 3e-6


@dataclass
class _Goto:
    target: np.ndarray
    heading: float


class Autopilot:
    """Executes a list of tasks; :meth:`act` maps an observation to a force request.

    Parameters
    ----------
    tasks : list of PushTask / PressTask
    probe_front_m : float
        Robot-frame y of the probe front at zero deflection.
    drag_centre_m : (float, float)
        Robot-frame point the robot turns about (its footprint centroid, where the film drag
        acts): travel targets are given for it, so a turn on the spot does not move them.
    workspace_m : ((x0, x1), (y0, y1))
        Where the drag centre may travel (the camera's view less the robot's size, so the
        robot stays in sight).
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
        drag_centre_m: tuple[float, float] = (0.0, 0.0),
        workspace_m: tuple[tuple[float, float], tuple[float, float]] = (
            (-3e-3, 3e-3),
            (-2.4e-3, 2.4e-3),
        ),
    ) -> None:
        self.tasks = list(tasks)
        self.front = probe_front_m
        self.part_r = dict(part_radius_m)
        self.s = settings or AutopilotSettings()
        self.obstacles = obstacles or []
        self.drag_centre = np.asarray(drag_centre_m, dtype=float)
        self.bounds = workspace_m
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

    def act(self, obs: Observation) -> ForceRequest:
        """Force request (dish frame, N) with the wanted heading (rad) for this frame."""
        if self.done or not obs.robot_ok:
            # no lock: stop pulling (the runner's supervisor zeroes the coils if it lasts)
            return ForceRequest.zero(float(obs.robot_pose[2]))
        task = self.current_task
        f, hd = self._push(task, obs) if task.kind == "push" else self._press(task, obs)
        return ForceRequest(np.asarray(f, dtype=float), float(hd))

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
        """plan -> approach (to a lead-in point behind the part on its push line) -> align
        (turn on the spot there) -> push (drive along the line, steering the probe onto it,
        then push the part to the goal) -> retreat; back_off and re-plan when the part slips
        off the probe.

        The robot turns about its drag centre (the footprint centroid, ~0.2 mm behind the
        footprint centre), so its probe tip swings ~0.8 mm per radian: the turn is done far
        from the part, and steering while pushing is gentle (``steer_length_m``)."""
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
                lead_in = p - u * (r + s.clearance_m + self.front + s.lead_in_m)
                # where the drag centre must be so the turn there leaves the origin at lead_in
                centre = lead_in + _rot(heading_of(u)) @ self.drag_centre
                self._waypoints = self._route(
                    self._centre(pose), centre, exclude=task.part, parts=obs.parts
                )
                self._goto = _Goto(centre, heading_of(u))
                self._set("approach", obs.t_s)
        if self.phase == "approach":
            f, hd, arrived = self._travel(obs)
            if arrived:
                self._set("align", obs.t_s)
            return f, hd
        if self.phase == "align":
            # rotation only (the actuator's rotation mode): holding position here would need
            # pulls across the axis, whose weak field stalls the turn short of the heading
            if abs(wrap(th - heading_of(to_goal))) < s.heading_tol_rad:
                self._set("push", obs.t_s)
            elif obs.t_s - self.phase_t0 > 3.0:
                self._set("plan", obs.t_s)
            return ALIGN_PULL_N * push_axis(heading_of(to_goal)), heading_of(to_goal)
        if self.phase == "push":
            u = to_goal / dist_goal
            n = np.array([u[1], -u[0]])
            a = push_axis(th)
            tip = xy + a * self.front
            lateral = float((tip - p) @ n)  # probe tip off the push line (+: to the line's right)
            ahead = float((p - tip) @ u)  # part centre ahead of the tip along the line
            if dist_goal <= task.tolerance_m * 0.5 or ahead < -r:
                self._set("retreat", obs.t_s)
                return np.zeros(2), th
            near = ahead < r + 0.5 * s.clearance_m
            if near and abs(lateral) > s.lateral_tol_m:
                self.log.append(
                    f"{obs.t_s:7.3f} s  part {task.part} off the probe (lateral "
                    f"{lateral * 1e6:.0f} um, ahead {ahead * 1e6:.0f} um): re-plan"
                )
                self._set("back_off", obs.t_s)
                return np.zeros(2), th
            hd = heading_of(u) + float(np.clip(lateral / s.steer_length_m, -0.35, 0.35))
            # with guiding the pilot slows down where contact forces arise (at the part and
            # near the goal); without it, like the paper's unguided operator, it does not
            speed = s.push_speed_m_s
            if near and s.guiding:
                speed = min(speed, max(0.15e-3, dist_goal / 0.5))
            pull = min(speed * s.drag_N_s_m + s.friction_N, s.max_pull_N)
            return pull * push_axis(hd), hd
        if self.phase == "back_off":
            if obs.t_s - self.phase_t0 > 0.6:
                self._set("plan", obs.t_s)
                return np.zeros(2), th
            return -(s.friction_N + 0.3e-3 * s.drag_N_s_m) * push_axis(th), th
        if self.phase == "retreat":
            # back straight out until a turn on the spot cannot sweep the robot into a part
            # (the turn sweeps a disc of ``sweep_radius_m`` about the drag centre)
            t = obs.t_s - self.phase_t0
            clear = self._sweep_clear(pose, obs.parts)
            if (t > s.retreat_m / 0.5e-3 and clear) or t > s.max_retreat_m / 0.5e-3:
                self._next_task(obs.t_s)
                return np.zeros(2), th
            return -(s.friction_N + 0.5e-3 * s.drag_N_s_m) * push_axis(th), th
        raise RuntimeError(f"unknown phase {self.phase}")

    def _sweep_clear(self, pose, parts: dict) -> bool:
        c = self._centre(pose)
        return all(
            np.hypot(*(np.asarray(v[:2]) - c)) > self.s.sweep_radius_m for v in parts.values()
        )

    def _press(self, task: PressTask, obs: Observation):
        s = self.s
        th = float(obs.robot_pose[2])
        a_goal = push_axis(task.heading_rad)
        target = np.asarray(task.target_m, dtype=float)
        if self.phase == "plan":
            start = target - a_goal * (self.front + s.clearance_m + 100e-6)
            start = start + _rot(task.heading_rad) @ self.drag_centre
            self._waypoints = self._route(
                self._centre(obs.robot_pose), start, exclude=None, parts={}
            )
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
            return ALIGN_PULL_N * push_axis(g.heading), g.heading
        if self.phase == "press":
            fy = float(obs.force_N[1])
            goal_force = self._press_goal(task)
            if fy >= 0.95 * goal_force or obs.t_s - self.phase_t0 > 4.0:
                self._set("hold", obs.t_s)
            pull = (
                s.friction_N
                + 0.4e-3 * s.drag_N_s_m
                + max(0.0, goal_force - fy) * 1.5
                + max(0.0, fy)
            )
            pull = min(pull, 1.3 * goal_force + s.friction_N, s.max_pull_N)
            return pull * push_axis(task.heading_rad), task.heading_rad
        if self.phase == "hold":
            if obs.t_s - self.phase_t0 > task.hold_s:
                self._set("release", obs.t_s)
            pull = min(self._press_goal(task) + s.friction_N, s.max_pull_N)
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
    def _centre(self, pose) -> np.ndarray:
        """Dish position of the drag centre for a tracked pose."""
        return np.asarray(pose[:2], dtype=float) + _rot(float(pose[2])) @ self.drag_centre

    def _press_goal(self, task: PressTask) -> float:
        """The control push's force: as asked, or with guiding kept below the threshold."""
        s = self.s
        if s.guiding:
            return min(task.force_N, 0.7 * s.threshold_N)
        return task.force_N

    def _travel(self, obs: Observation):
        """Follow the waypoints to the goto target; returns (force, heading, arrived).

        The robot can only be pulled along its long axis, so it turns to face (or back
        along) the direction of travel; within ``final_zone_m`` of the last target it stops
        turning and only closes the error along its axis (the lateral remainder, at most
        the zone, is what the align and push phases steer out).
        """
        s = self.s
        xy, th = self._centre(obs.robot_pose), float(obs.robot_pose[2])
        g = self._goto
        # waypoints are coarse detour points: drop one once near it (the next leg, or the
        # run-in line's pursuit, takes over), so the robot never turns back to "hit" it
        while self._waypoints and np.hypot(*(self._waypoints[0] - xy)) < s.waypoint_radius_m:
            self._waypoints.pop(0)
        target = self._waypoints[0] if self._waypoints else g.target
        final = not self._waypoints
        e = g.target - xy if final else target - xy
        d = float(np.hypot(*e))
        if final and d < s.final_zone_m:
            a = push_axis(th)
            along = float(e @ a)
            if abs(along) < s.position_tol_m:
                return np.zeros(2), th, True
            pull = min(s.travel_speed_m_s * 0.3, abs(along) / 0.25) * s.drag_N_s_m + s.friction_N
            return math.copysign(pull, along) * a, th, False
        e = target - xy
        hd = heading_of(e)
        v = min(s.travel_speed_m_s, d / 0.3)
        # pull only once roughly facing the way: a soft magnet turns in ~ms, moves in ~s
        facing = abs(math.sin(wrap(hd - th))) < 0.5
        pull = (v * s.drag_N_s_m + s.friction_N) if facing else 0.5 * s.friction_N
        return e / max(d, 1e-12) * pull, hd, False

    def _route(self, start, goal, exclude: str | None, parts: dict) -> list[np.ndarray]:
        """Waypoints from ``start`` to ``goal`` for the drag centre, keeping
        ``avoid_radius_m`` from every part centre (but ``exclude``'s, approached on purpose)
        and fixed obstacle, inside the workspace bounds: A* on a 50 um grid, then shortcut
        to the fewest straight legs (line of sight). Returns ``[goal]`` when the straight
        line is free; if no path exists it still returns ``[goal]`` (and logs it)."""
        centres = [np.asarray(v[:2], dtype=float) for k, v in parts.items() if k != exclude]
        centres += [np.asarray(o, dtype=float) for o in self.obstacles]
        start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
        R = self.s.avoid_radius_m
        # a centre the start or goal itself sits close to cannot be avoided: shrink its disc
        radii = [min(R, 0.9 * np.hypot(*(start - c)), 0.9 * np.hypot(*(goal - c))) for c in centres]

        def free(a, b) -> bool:
            ab = b - a
            L2 = float(ab @ ab)
            for c, r in zip(centres, radii, strict=True):
                t = 0.0 if L2 < 1e-18 else float(np.clip((c - a) @ ab / L2, 0, 1))
                if np.hypot(*(a + t * ab - c)) < r:
                    return False
            return True

        if free(start, goal):
            return [goal]
        step = 50e-6
        (x0, x1), (y0, y1) = self.bounds
        nx, ny = int((x1 - x0) / step) + 1, int((y1 - y0) / step) + 1
        xs, ys = x0 + step * np.arange(nx), y0 + step * np.arange(ny)
        blocked = np.zeros((nx, ny), bool)
        for c, r in zip(centres, radii, strict=True):
            blocked |= (xs[:, None] - c[0]) ** 2 + (ys[None, :] - c[1]) ** 2 < r * r

        def cell(pt):
            return (
                int(np.clip(round((pt[0] - x0) / step), 0, nx - 1)),
                int(np.clip(round((pt[1] - y0) / step), 0, ny - 1)),
            )

        s_c, g_c = cell(start), cell(goal)
        blocked[s_c] = blocked[g_c] = False
        import heapq

        dist = {s_c: 0.0}
        prev: dict = {}
        heap = [(0.0, s_c)]
        moves = [(dx, dy, math.hypot(dx, dy)) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]
        while heap:
            _, cur = heapq.heappop(heap)
            if cur == g_c:
                break
            for dx, dy, w in moves:
                nb = (cur[0] + dx, cur[1] + dy)
                if not (0 <= nb[0] < nx and 0 <= nb[1] < ny) or blocked[nb]:
                    continue
                nd = dist[cur] + w
                if nd < dist.get(nb, math.inf):
                    dist[nb] = nd
                    prev[nb] = cur
                    h = math.hypot(nb[0] - g_c[0], nb[1] - g_c[1])
                    heapq.heappush(heap, (nd + h, nb))
        if g_c not in dist:
            self.log.append("route: no free path around the parts; going straight")
            return [goal]
        path = [g_c]
        while path[-1] != s_c:
            path.append(prev[path[-1]])
        pts = [np.array([xs[i], ys[j]]) for i, j in reversed(path)]
        pts[0], pts[-1] = start, goal
        # shortcut: from each kept point jump to the farthest visible one
        out, k = [], 0
        while k < len(pts) - 1:
            far = k + 1
            for m in range(len(pts) - 1, k, -1):
                if free(pts[k], pts[m]):
                    far = m
                    break
            out.append(pts[far])
            k = far
        return out
