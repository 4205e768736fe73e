"""Force-guided autopilot that checks its own work: plan, route, push, back off, verify.

The paper's operator drove the robot by hand and watched a force readout that turned red
above a threshold. The autopilot does that job from what the camera sees (an
:class:`~ufsmm_sim.control.controller.Observation`: the tracked robot pose and spring force,
the detected part poses; never the twin's truth), and its pulls pass through the loop's
guiding limiter like every controller's.

Per push task, one *attempt* is:

1. **plan** a push (:func:`~ufsmm_sim.control.pushing.push_candidates`: a fixed straight
   line from the part's detected pose to its goal, with a sideways offset if the robot needs
   one, or two pushes through an intermediate point) and a **route** to the approach pose
   behind the part (:class:`~ufsmm_sim.control.planner.Planner`: the robot's real outline
   among the parts' and obstacles' convex outlines; the pushed part is an obstacle too, so
   the robot never drives through it to reach its far side); if no route reaches the best
   plan's approach pose, the next plan's (other offsets, lead-ins, intermediate points);
2. **travel** the route's legs (turn in place the way the planner checked the turn, drive
   straight with a pure-pursuit steer onto the leg), then **align** to the push heading;
3. **push** along the fixed line: the push direction aims at a point a fixed look-ahead
   beyond the part *on the line* (so it never swings round near the goal), the heading is
   trimmed to keep the probe on the part, the speed drops near contact and the goal;
4. **back off** straight and **verify**: the task is done only when the *detected* part stays
   within tolerance of its goal over the whole verification window with the robot clear.

After every task (the last included) the robot, backed off, **re-checks** the parts already
placed: a placed part whose detected centre is, at the end of a verification window (which
holds a full-frame detection), off its goal by more than its tolerance (a later push disturbed it: a neighbour slipped off the probe
into it, the robot's frame brushed it) has its task re-opened and pushed again within that
task's attempt budget, then the run carries on with the next unprocessed task. A run is
"done" only when every placed part passed the last re-check.

A part that slips off the probe, a push or a leg that makes no progress for
``stall_time_s`` (pressed into something), or a failed verification ends the attempt: the
robot backs off and re-plans from the new detections, up to ``max_attempts``; then the task
fails with a reason (:attr:`Autopilot.failure_reasons`) and the next task starts. A plan
that cannot exist (no push reaches the goal, no clear route) is reported the same way, with
what blocks it; the same refusal again from the same robot pose (backing off could not move
it) fails the task at once, saying so, since re-planning would only repeat it.
:attr:`Autopilot.attempts` counts attempts per task.

Press tasks (the transport's control pushes) route to a start pose before the pressed face,
press up to the force (kept below the threshold with guiding), hold, release, ``repeat``
times.

Everything is SI; the robot is overdamped (velocity ~ pull / drag), so the autopilot commands
forces through a velocity-like proportional law with a friction floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim import convex as cv
from ufsmm_sim.control.controller import ForceRequest, Observation, heading_of, push_axis, wrap
from ufsmm_sim.control.planner import (
    Footprint,
    Leg,
    NoRoute,
    Planner,
    PlannerSettings,
    turn_waypoint,
)
from ufsmm_sim.control.pushing import (
    NoPush,
    PartShape,
    PushSegment,
    PushSettings,
    continuation_segment,
    push_candidates,
)

ALIGN_PULL_N = 0.6e-6
"""Pull along the wanted heading while turning in place: below static friction, so the robot
turns on the spot (the actuator's rotation mode; the field's torque beats friction ~20x)."""


INTERMEDIATE_END_M = 15e-6
"""A push to an intermediate point ends this short of it along the line: the second push was
planned from the point itself (ending a tolerance short left the second push's corridor
clipping a placed part)."""


def _wrap90(a: float) -> float:
    """Angle wrapped to [-pi/4, pi/4)."""
    return (a + math.pi / 4) % (math.pi / 2) - math.pi / 4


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
    """Controller gains and limits (SI). Defaults suit the Table I robots in the default rig."""

    travel_speed_m_s: float = 1.5e-3
    push_speed_m_s: float = 0.6e-3
    drag_N_s_m: float = 2.5e-3
    """Estimated film drag of the robot: turns a wanted speed into a pull."""
    friction_N: float = 0.8e-6
    """Pull needed to overcome the robot's Coulomb friction (velocity law floor)."""
    max_pull_N: float = 20e-6
    position_tol_m: float = 25e-6
    final_zone_m: float = 70e-6
    """Within this distance of a leg's end the robot stops steering and closes the rest
    along its axis."""
    heading_tol_rad: float = math.radians(4)
    turn_timeout_s: float = 3.0
    clearance_m: float = 120e-6
    """Probe-to-part gap within which a push counts as being in contact."""
    pursuit_m: float = 0.4e-3
    """Look-ahead of the leg-following steer."""
    push_lookahead_m: float = 0.6e-3
    """Look-ahead on the push line of the pushed part's steer."""
    steer_length_m: float = 1.2e-3
    """Heading trim per sideways probe error while pushing (rad per m^-1): turning about the
    drag centre already swings the tip ~0.8 mm/rad, so anything shorter than ~1.6 mm
    overshoots."""
    max_steer_rad: float = 0.35
    heading_smoothing: float = 0.4
    """Low-pass gain per frame of the push's heading command."""
    heading_rate_rad: float = math.radians(0.6)
    """Largest change of the push's heading command per frame (24 deg/s)."""
    back_off_m: float = 250e-6
    back_off_speed_m_s: float = 0.4e-3
    verify_s: float = 0.45
    """Verification window after backing off (covers a full frame: one every 16 frames)."""
    stall_time_s: float = 2.0
    stall_progress_m: float = 25e-6
    max_attempts: int = 4
    guiding: bool = True
    """Slow down near contacts and keep control pushes below the threshold (the loop's
    limiter then also caps and scales every pull)."""
    threshold_N: float = 3e-6
    planner: PlannerSettings = field(default_factory=PlannerSettings)
    push: PushSettings = field(default_factory=PushSettings)


class PartPoses:
    """The detected part poses with their headings made continuous.

    The detector's heading is the minimum-area rectangle's, known mod 90 degrees; each
    update takes the equivalent nearest to the last estimate, starting from the scene's
    poses, so a rectangle keeps its long side (parts turn far less than 45 degrees between
    frames)."""

    def __init__(self, start: dict[str, tuple[float, float, float]]) -> None:
        self.poses = {k: np.array(v, dtype=float) for k, v in start.items()}

    def update(self, detected: dict) -> dict[str, np.ndarray]:
        for name, pose in detected.items():
            p = np.asarray(pose, dtype=float)
            last = self.poses.get(name)
            if last is None:
                self.poses[name] = p.copy()
                continue
            th = last[2] + _wrap90(p[2] - last[2])
            self.poses[name] = np.array([p[0], p[1], th])
        return self.poses


class Autopilot:
    """Executes a list of tasks; :meth:`act` maps an observation to a force request.

    Parameters
    ----------
    tasks : list of PushTask / PressTask
    footprint : Footprint
        The robot's outline (:meth:`Footprint.of_robot`).
    shapes : dict
        Part name -> :class:`PartShape`.
    part_poses : dict
        Part name -> start pose ``(x, y, theta)`` (the scene's: what the operator knows).
    obstacles : dict
        Fixed obstacle name -> convex polygon (k, 2), dish frame.
    view_m : ((x0, x1), (y0, y1))
        The camera's view at the dish (the robot stays inside it).
    settings : AutopilotSettings

    Attributes
    ----------
    failure_reasons : list of str
        One line per failed task (empty on success).
    attempts : list of int
        Attempts per task (0 for tasks not reached).
    verified : list of str
        The parts whose placement was verified, in order.
    log : list of str
        Events (phase changes, re-plans, failures), in order.
    """

    def __init__(
        self,
        tasks,
        footprint: Footprint,
        shapes: dict[str, PartShape],
        part_poses: dict[str, tuple[float, float, float]],
        obstacles: dict[str, np.ndarray],
        view_m,
        settings: AutopilotSettings | None = None,
    ) -> None:
        self.tasks = list(tasks)
        self.fp = footprint
        self.shapes = dict(shapes)
        self.parts = PartPoses(part_poses)
        self.fixed = {k: np.asarray(v, dtype=float) for k, v in obstacles.items()}
        self.s = settings or AutopilotSettings()
        self.planner = Planner(footprint, view_m, self.s.planner)
        self.task_i = 0
        self.phase = "plan"
        self.phase_t0 = 0.0
        self.log: list[str] = []
        self.failure_reasons: list[str] = []
        self.attempts = [0] * len(self.tasks)
        self.verified: list[str] = []
        self.done = not self.tasks
        self._legs: list[Leg] = []
        self._leg_i = 0
        self._leg_phase = "turn"
        self._final_heading = 0.0
        self._turns: list[float] = []  # the planned signed turn before each leg, then the last
        self._segments: list[PushSegment] = []
        self._issue = ""
        self._attempt_issue = ""
        self._after_back_off = "plan"
        self._mark = (0.0, 0.0)  # (t, progress) of the stall detector
        self._back_from = np.zeros(2)
        self._verify_ok = True
        self._press_count = 0
        self._mark_contact = False
        self._continuing = False
        self._continued = 0
        self._rest: list[PushSegment] = []  # the planned pushes after an intermediate one
        self._plans_this_task = 0
        self._last_refusal = None  # (drag centre, heading, reason) of the last failed plan
        self._trace_t = 0.0
        self._hd_prev: float | None = None
        self._finished: set[int] = set()  # tasks processed and not failed
        self._next_new = 0  # the next task never started
        self._reopened = False  # the current task is a re-opened placed one
        self._check_t0: float | None = None  # re-check window start (None: not checking)
        self._check_err: dict[int, list[float]] = {}

    @classmethod
    def for_scenario(cls, sc, settings: AutopilotSettings) -> Autopilot:
        """The autopilot of a validated :class:`~ufsmm_sim.scenario_spec.Scenario`: its tasks,
        the robot's footprint, the parts' shapes and start poses, the obstacles' boxes and
        the camera's view (what the operator knows before the run)."""
        from ufsmm_sim.pixels import view_half_extent_m

        tasks = []
        for t in sc.tasks:
            if t.kind == "push":
                tasks.append(PushTask(t.part, t.goal_m, t.tolerance_m))
            else:
                tasks.append(PressTask(t.goal_m, t.heading_rad, t.force_N, t.repeat))
        hx, hy = view_half_extent_m(sc.rig_config.camera)
        return cls(
            tasks,
            Footprint.of_robot(sc.robot_config),
            {p.name: PartShape.of_spec(p) for p in sc.scene.parts},
            {p.name: p.pose for p in sc.scene.parts},
            {o.name: obstacle_polygon(o) for o in sc.scene.obstacles},
            ((-hx, hx), (-hy, hy)),
            settings,
        )

    # --------------------------------------------------------------------------- public
    @property
    def current_task(self):
        return self.tasks[self.task_i] if self.task_i < len(self.tasks) else None

    @property
    def tasks_done(self) -> int:
        """Tasks finished and verified (and, for placed parts, not disturbed since)."""
        return len(self._finished)

    def describe(self) -> str:
        t = self.current_task
        if t is None or self.done:
            return "done"
        if self._check_t0 is not None:
            return f"re-check of the placed parts after task {self.task_i + 1}/{len(self.tasks)}"
        name = t.part if t.kind == "push" else "press"
        return f"task {self.task_i + 1}/{len(self.tasks)} {name}: {self.phase}"

    def act(self, obs: Observation) -> ForceRequest:
        """Force request (dish frame, N) with the wanted heading (rad) for this frame."""
        th = float(obs.robot_pose[2])
        if self.done or not obs.robot_ok:
            return ForceRequest.zero(th)
        parts = self.parts.update(obs.parts)
        if self._check_t0 is not None:
            self._recheck(obs.t_s, parts)
            return ForceRequest.zero(th)
        task = self.current_task
        if task.kind == "push":
            f, hd = self._push_task(task, obs, parts)
        else:
            f, hd = self._press_task(task, obs, parts)
        return ForceRequest(np.asarray(f, dtype=float), float(hd))

    # ---------------------------------------------------------------------------- phases
    def _set(self, phase: str, t: float) -> None:
        if phase != self.phase:
            self.log.append(f"{t:7.3f} s  {self.describe()} -> {phase}")
        self.phase = phase
        self.phase_t0 = t

    def _note(self, t: float, msg: str) -> None:
        self.log.append(f"{t:7.3f} s  {self.describe()}: {msg}")

    def _next_task(self, t: float, ok: bool = False) -> None:
        """The current task is over (``ok``: done and verified); re-check the placed parts
        (:meth:`_recheck`), which then starts the next task or re-opens a disturbed one."""
        if ok:
            self._finished.add(self.task_i)
        if not self._reopened:
            self._next_new = self.task_i + 1
        self._reopened = False
        self._reset_task_state(t)
        self._check_t0 = t
        self._check_err = {}

    def _placed(self) -> list[int]:
        """Indices of the finished push tasks (their parts are placed)."""
        return sorted(i for i in self._finished if self.tasks[i].kind == "push")

    def _recheck(self, t: float, parts: dict) -> None:
        """Re-check every placed part over one verification window (the robot stays still,
        backed off after the last task): the earliest one whose detected centre is off its
        goal by more than its tolerance at the window's end is re-opened (pushed again
        if its task has attempts left, else failed with the reason); with none, the next
        unprocessed task starts, or the run is done. Only the window's last detection counts:
        the detector keeps a part's last pose between full frames."""
        placed = self._placed()
        for i in placed:
            task = self.tasks[i]
            if task.part in parts:
                err = float(np.hypot(*(parts[task.part][:2] - np.asarray(task.goal_m))))
                self._check_err.setdefault(i, []).append(err)
        if placed and t - self._check_t0 < self.s.verify_s:
            return
        self._check_t0 = None
        # the detector updates parts away from the robot on full frames only (one every 16
        # frames, within the window) and keeps their last pose in between: the window's last
        # value is the fresh one
        for i in placed:
            task = self.tasks[i]
            errs = self._check_err.get(i, [])
            if errs and errs[-1] > task.tolerance_m:
                self._reopen(t, i, errs[-1])
                return
        self.task_i = self._next_new
        if self.task_i >= len(self.tasks):
            self.done = True
            self.log.append(
                f"{t:7.3f} s  all tasks processed ({self.tasks_done}/{len(self.tasks)} done)"
            )

    def _reopen(self, t: float, i: int, err: float) -> None:
        """Placed part of task ``i`` found ``err`` (m) off its goal: push it again."""
        task = self.tasks[i]
        self._finished.discard(i)
        if task.part in self.verified:
            self.verified.remove(task.part)
        self.task_i = i
        self._reopened = True
        why = (
            f"{task.part} was placed, then moved: {err * 1e6:.0f} um from its goal at the "
            f"re-check (tolerance {task.tolerance_m * 1e6:.0f} um)"
        )
        self._issue = self._attempt_issue = why
        self._note(t, why + ": push it again")
        if self.attempts[i] >= self.s.max_attempts:
            self._fail(t, f"{why}; no attempts left")

    def _reset_task_state(self, t: float) -> None:
        self._plans_this_task = 0
        self._last_refusal = None
        self._continued = 0
        self._continuing = False
        self._segments = []
        self._issue = ""
        self.phase = "plan"
        self.phase_t0 = t

    def _fail(self, t: float, why: str) -> None:
        task = self.current_task
        what = (
            f"push {task.part} to ({task.goal_m[0] * 1e6:.0f}, {task.goal_m[1] * 1e6:.0f}) um"
            if task.kind == "push"
            else f"press at ({task.target_m[0] * 1e6:.0f}, {task.target_m[1] * 1e6:.0f}) um"
        )
        n = self.attempts[self.task_i]
        reason = f"task {self.task_i + 1} ({what}) failed after {n} attempt(s): {why}"
        self.failure_reasons.append(reason)
        self.log.append(f"{t:7.3f} s  {reason}")
        self._next_task(t)

    def _retry(self, t: float, why: str, back_off: bool = True) -> None:
        """End this attempt (``why``): back off, then plan again (or fail when out of
        attempts)."""
        self._issue = self._attempt_issue = why
        self._note(t, f"{why}: back off and re-plan")
        self._segments = []
        if back_off:
            self._start_back_off(t, "plan")
        else:
            self._set("plan", t)

    def _start_back_off(self, t: float, then: str) -> None:
        self._after_back_off = then
        self._back_from = None
        self._set("back_off", t)

    def _obstacles(self, parts: dict) -> dict[str, np.ndarray]:
        """Every convex outline the robot must keep clear of: fixed obstacles and parts."""
        polys = dict(self.fixed)
        for name, pose in parts.items():
            if name in self.shapes:
                polys[name] = self.shapes[name].at(pose)
        return polys

    def centre(self, pose) -> np.ndarray:
        """Drag-centre position of a tracked robot pose."""
        return self.fp.centre_of(pose)

    # ------------------------------------------------------------------------ push tasks
    def _push_task(self, task: PushTask, obs: Observation, parts: dict):
        s = self.s
        t = obs.t_s
        th = float(obs.robot_pose[2])
        if task.part not in parts:
            self._fail(t, f"part {task.part} is not in the scene")
            return np.zeros(2), th
        if self.phase == "plan":
            return self._plan_push(task, obs, parts)
        if self.phase in ("travel", "align"):
            f, hd, arrived = self._travel(obs)
            if arrived:
                self._set("push", t)
                self._mark = (t, -math.inf)
                self._mark_contact = False
                self._trace_t = t
                self._hd_prev = None
            return f, hd
        if self.phase == "push":
            return self._push(task, obs, parts)
        if self.phase == "back_off":
            return self._back_off(obs)
        if self.phase == "verify":
            p = parts[task.part][:2]
            err = float(np.hypot(*(p - np.asarray(task.goal_m))))
            if err > task.tolerance_m:
                self._verify_ok = False
                # what ended the attempt (a stall) stays in the reason
                why = self._attempt_issue + "; then " if self._attempt_issue else ""
                self._issue = (
                    f"{why}after backing off the part is {err * 1e6:.0f} um from its goal "
                    f"(tolerance {task.tolerance_m * 1e6:.0f} um)"
                )
            if t - self.phase_t0 >= s.verify_s:
                if self._verify_ok:
                    self._note(t, f"verified: {task.part} within {err * 1e6:.0f} um of its goal")
                    if task.part not in self.verified:
                        self.verified.append(task.part)
                    self._next_task(t, ok=True)
                else:
                    self._note(t, self._issue + ": re-plan")
                    self._set("plan", t)
            return np.zeros(2), th
        raise RuntimeError(f"unknown phase {self.phase}")

    def _plan_push(self, task: PushTask, obs: Observation, parts: dict):
        t = obs.t_s
        th = float(obs.robot_pose[2])
        self._plans_this_task += 1
        if self._plans_this_task > 4 * self.s.max_attempts:
            self._fail(t, f"re-planned {self._plans_this_task - 1} times; last: {self._issue}")
            return np.zeros(2), th
        if not self._segments:
            # a new attempt, or the rest of one after an intermediate push (at most two
            # of those per attempt)
            if self._continuing:
                self._continued += 1
                if self._continued > 2:
                    self._continuing = False
                    self._issue = self._attempt_issue = (
                        "the pushes through intermediate points did not get the part closer"
                    )
            if not self._continuing:
                self._continued = 0
                if self.attempts[self.task_i] >= self.s.max_attempts:
                    self._fail(t, f"not placed within tolerance; last: {self._issue}")
                    return np.zeros(2), th
                self.attempts[self.task_i] += 1
                self._attempt_issue = ""
            continuing, self._continuing = self._continuing, False
            rest, self._rest = (self._rest if continuing else []), []
            pose = parts[task.part]
            goal = np.asarray(task.goal_m, dtype=float)
            if float(np.hypot(*(pose[:2] - goal))) <= 0.5 * task.tolerance_m:
                self._verify_ok = True
                self._set("verify", t)
                return np.zeros(2), th
            obstacles = self._obstacles(parts)
            self.planner.set_obstacles(obstacles)
            others = {k: v for k, v in obstacles.items() if k != task.part}
            plans = []
            if rest:
                # the planned second push first, from where the part really is (a fresh
                # plan re-aims it at the goal, a few degrees off: see continuation_segment)
                seg, why = continuation_segment(
                    self.planner, rest[0], self.shapes[task.part], pose, others, self.s.push
                )
                if seg is not None:
                    plans.append([seg, *rest[1:]])
                else:
                    self._note(t, f"planned second push not continued: {why}")
            try:
                # a final push may stop up to half the tolerance short, where the part first
                # touches what its goal lies against (a re-plan after a slip is slanted)
                plans += push_candidates(
                    self.planner,
                    task.part,
                    self.shapes[task.part],
                    pose,
                    goal,
                    others,
                    self.s.push,
                    end_slack_m=0.5 * task.tolerance_m,
                )
            except NoPush as exc:
                if not plans:
                    return self._plan_failed(t, th, f"{task.part}: {exc}")
        else:  # pragma: no cover - segments are planned afresh at every plan phase
            plans = [self._segments]
        # the first plan whose approach pose the robot can be routed to
        start = (*self.centre(obs.robot_pose), th)
        first_why = ""
        for plan in plans:
            seg = plan[0]
            try:
                route = self.planner.route(
                    start, (*seg.approach_centre(self.fp.front_m), seg.heading)
                )
            except NoRoute as exc:
                first_why = first_why or str(exc)
                continue
            self._segments = list(plan)
            self._start_route(route, t)
            self._note(
                t,
                f"attempt {self.attempts[self.task_i]}: push {len(plan)} segment(s), offset "
                f"{seg.offset_m * 1e6:.0f} um, lead-in {seg.lead_in_m * 1e6:.0f} um, route of "
                f"{len(route.legs)} leg(s)" + (" (searched)" if route.searched else ""),
            )
            return np.zeros(2), th
        self._segments = []
        return self._plan_failed(
            t,
            th,
            f"no route to the push start behind {task.part} ({len(plans)} push plan(s) "
            f"tried): {first_why}",
            obs.robot_pose,
        )

    def _plan_failed(self, t: float, th: float, why: str, pose=None):
        self._issue = why
        self._note(t, why)
        same = False
        if pose is not None:
            c = self.centre(pose)
            last, self._last_refusal = self._last_refusal, (c, float(pose[2]), why)
            # the planner is a function of the robot's pose and the detections, and the
            # reason names the poses it failed between: the same refusal from where the last
            # one was made (backing off was blocked) would repeat until the attempts run out
            same = (
                last is not None
                and last[2] == why
                and float(np.hypot(*(c - last[0]))) < self.s.position_tol_m
                and abs(wrap(float(pose[2]) - last[1])) < self.s.heading_tol_rad
            )
        if same:
            self._fail(
                t,
                f"{why}; the same refusal again from the same robot pose (backing off "
                "could not move it), so re-planning would repeat it",
            )
        elif self.attempts[self.task_i] >= self.s.max_attempts:
            self._fail(t, why)
        else:
            # detections move and the robot's own pose limits routes: back off and try again
            self._start_back_off(t, "plan")
        return np.zeros(2), th

    def _start_route(self, route, t: float) -> None:
        self._legs = list(route.legs)
        self._leg_i = 0
        self._leg_phase = "turn"
        self._final_heading = route.final_heading
        self._turns = route.planned_turns()
        self._set("travel", t)
        self._leg_t0 = t
        self._mark = (t, -math.inf)

    def _push(self, task: PushTask, obs: Observation, parts: dict):
        s = self.s
        t = obs.t_s
        pose = obs.robot_pose
        th = float(pose[2])
        seg = self._segments[0]
        shape = self.shapes[task.part]
        u, n = seg.direction, seg.normal
        p = parts[task.part][:2]
        along = float((p - seg.start) @ u)
        c = self.centre(pose)
        tip = c + push_axis(th) * self.fp.front_m
        ahead = float((p - tip) @ u)  # part centre ahead of the probe front along the line
        lateral = float((tip - p) @ n) - seg.offset_m  # probe off its place beside the part
        goal = np.asarray(task.goal_m, dtype=float)
        end_err = float(np.hypot(*(p - seg.end)))
        contact = ahead < seg.contact_m + 0.5 * s.clearance_m
        if seg.final and float(np.hypot(*(p - goal))) <= 0.35 * task.tolerance_m:
            self._end_push(t, f"{task.part} {np.hypot(*(p - goal)) * 1e6:.0f} um from its goal")
            return np.zeros(2), th
        if along >= seg.length_m - (0.0 if seg.final else INTERMEDIATE_END_M):
            if seg.final:
                self._end_push(
                    t,
                    f"{task.part} at the end of the push line, "
                    f"{np.hypot(*(p - goal)) * 1e6:.0f} um from its goal",
                )
            else:
                # continue with the planned rest from where the part is now
                self._rest = list(self._segments[1:])
                self._segments = []
                self._continuing = True
                self._start_back_off(t, "plan")
            return np.zeros(2), th
        if ahead < -shape.radius_m:
            self._retry(t, f"part {task.part} is behind the probe ({ahead * 1e6:.0f} um)")
            return np.zeros(2), th
        slip = self.fp.probe_half_width_m + 0.5 * _half_width(shape, parts[task.part][2], n)
        if contact and abs(lateral) > slip:
            self._retry(
                t,
                f"part {task.part} slipped off the probe (sideways {lateral * 1e6:.0f} um)",
            )
            return np.zeros(2), th
        # stall: no progress along the line (the part's once the probe is on it, else the
        # probe's own) for stall_time_s
        progress = along if contact else float(tip @ u)
        if contact != self._mark_contact:
            self._mark_contact = contact
            self._mark = (t, -math.inf)
        t0, best = self._mark
        if best == -math.inf or progress > best + s.stall_progress_m:
            self._mark = (t, progress)
        elif t - t0 > s.stall_time_s:
            what = "the part" if contact else "the run-in to the part"
            self._retry(
                t,
                f"push of {task.part} stalled {end_err * 1e6:.0f} um from "
                f"{'its goal' if seg.final else 'the intermediate point'} ({what} made no "
                f"progress for {s.stall_time_s:g} s; tracked force "
                f"{np.hypot(*obs.force_N) * 1e6:.1f} uN)",
            )
            if seg.final and contact:
                self._after_back_off = "verify"
            return np.zeros(2), th
        # steer the part onto the fixed line: a flat probe face moves the part along its own
        # normal (the part slides along the face rather than follow a sideways motion), so the
        # heading aims the part at a point a fixed look-ahead beyond it on the line. The
        # probe's place beside the part is only trimmed back past a dead band: a trim that
        # follows every sideways slip of the part cancels the line correction (measured: an
        # L-part drifted 130 um off a 1.9 mm line with the probe kept centred)
        target = seg.start + u * (along + s.push_lookahead_m)
        dead = 0.5 * slip
        trim = math.copysign(max(0.0, abs(lateral) - dead), lateral) / s.steer_length_m
        hd = heading_of(target - p) + trim
        lim = min(s.max_steer_rad, seg.max_steer_rad)
        hd = seg.heading + float(np.clip(wrap(hd - seg.heading), -lim, lim))
        # a smooth heading command: with a strong pull the robot's heading answers command
        # jitter several-fold (measured, robot 2 at 16.8 uN: +-1 deg of jitter swung it by
        # up to 2.2 deg frame to frame, 0.1 deg at 2.4 uN), and in contact the swinging probe
        # turns the part, which feeds back into the steer
        if self._hd_prev is None:
            self._hd_prev = seg.heading
        d = wrap(hd - self._hd_prev)
        hd = self._hd_prev + float(
            np.clip(s.heading_smoothing * d, -s.heading_rate_rad, s.heading_rate_rad)
        )
        self._hd_prev = hd
        if t - self._trace_t >= 1.0:
            self._trace_t = t
            self._note(
                t,
                f"pushing: part {along * 1e6:.0f}/{seg.length_m * 1e6:.0f} um along the line, "
                f"{float((p - seg.start) @ n) * 1e6:.0f} um off it; probe {lateral * 1e6:.0f} um "
                f"off its place, {'in contact' if contact else f'{(ahead - seg.contact_m) * 1e6:.0f} um short'}; "
                f"steer {np.degrees(wrap(hd - seg.heading)):.1f} deg (room {np.degrees(lim):.1f})",
            )
        speed = s.push_speed_m_s
        if s.guiding and (contact or ahead < seg.contact_m + s.clearance_m):
            speed = min(speed, max(0.15e-3, end_err / 0.5))
        pull = min(speed * s.drag_N_s_m + s.friction_N, s.max_pull_N)
        return pull * push_axis(hd), hd

    def _end_push(self, t: float, what: str) -> None:
        """The final push is over: back off, then verify (a new attempt re-plans from the
        detections if the part is not within tolerance)."""
        self._note(t, f"push done: {what}")
        self._segments = []
        self._start_back_off(t, "verify")

    def _back_off(self, obs: Observation):
        """Back straight out (no turn: a turn could sweep the probe into what it touched)."""
        s = self.s
        t = obs.t_s
        th = float(obs.robot_pose[2])
        c = self.centre(obs.robot_pose)
        if self._back_from is None:
            self._back_from = c.copy()
        moved = float(np.hypot(*(c - self._back_from)))
        if (
            moved >= s.back_off_m
            or t - self.phase_t0 > 2.5 * s.back_off_m / s.back_off_speed_m_s
            or self._behind_blocked(c, th)
        ):
            nxt = self._after_back_off
            if nxt == "verify":
                self._verify_ok = True
            self._set(nxt, t)
            return np.zeros(2), th
        pull = s.friction_N + s.back_off_speed_m_s * s.drag_N_s_m
        return -pull * push_axis(th), th

    def _behind_blocked(self, c: np.ndarray, th: float) -> bool:
        """Whether backing 50 um further would take the robot's outline out of the camera's
        view (the tracker would lose it) or its frame into an obstacle or another part
        behind it (as the planner last saw them)."""
        behind = c - push_axis(th) * 50e-6
        polys = self.fp.at(behind, th)
        if self.planner.outside_view(polys):
            return True
        task = self.current_task
        mine = task.part if task is not None and task.kind == "push" else None
        body = polys[0]  # the frame: what backs into things
        return any(o.name != mine and cv.overlap(body, o.poly, 0.0) for o in self.planner.obstacles)

    # --------------------------------------------------------------------------- travel
    def _travel(self, obs: Observation):
        """Follow the route's legs, then turn to its final heading; returns (force, heading,
        arrived). A leg that makes no progress for ``stall_time_s`` ends the attempt."""
        s = self.s
        t = obs.t_s
        th = float(obs.robot_pose[2])
        c = self.centre(obs.robot_pose)
        if self._leg_i >= len(self._legs):
            self.phase = "align"
            if abs(wrap(th - self._final_heading)) < s.heading_tol_rad:
                return np.zeros(2), th, True
            if t - self._leg_t0 > s.turn_timeout_s:
                self._note(
                    t,
                    f"final turn stalled {math.degrees(wrap(th - self._final_heading)):.0f} deg short",
                )
                return np.zeros(2), th, True
            # turn the way the planner checked (see turn_waypoint)
            hd = turn_waypoint(th, self._final_heading, self._turn(len(self._legs)))
            return ALIGN_PULL_N * push_axis(hd), hd, False
        leg = self._legs[self._leg_i]
        if self._leg_phase == "turn":
            err = wrap(th - leg.heading)
            if abs(err) < s.heading_tol_rad or t - self._leg_t0 > s.turn_timeout_s:
                if abs(err) >= s.heading_tol_rad:
                    self._note(t, f"turn stalled {math.degrees(err):.0f} deg short")
                self._leg_phase = "drive"
                self._mark = (t, -math.inf)
            else:
                hd = turn_waypoint(th, leg.heading, self._turn(self._leg_i))
                return ALIGN_PULL_N * push_axis(hd), hd, False
        d = leg.end - leg.start
        L = float(np.hypot(*d))
        if L < 1e-9:
            self._next_leg(t)
            return np.zeros(2), th, False
        u = d / L
        along = float((c - leg.start) @ u)
        remaining = L - along
        sign = -1.0 if leg.reverse else 1.0
        a = push_axis(th)
        if remaining < s.final_zone_m:
            e = leg.end - c
            ax = float(e @ a)
            if abs(ax) < s.position_tol_m or remaining < -s.final_zone_m:
                self._next_leg(t)
                return np.zeros(2), th, False
            pull = min(s.travel_speed_m_s * 0.3, abs(ax) / 0.25) * s.drag_N_s_m + s.friction_N
            return math.copysign(pull, ax) * a, th, False
        t0, best = self._mark
        if along > best + s.stall_progress_m or best == -math.inf:
            self._mark = (t, along)
        elif t - t0 > s.stall_time_s:
            self._retry(t, f"travel stalled {remaining * 1e6:.0f} um before the end of a leg")
            return np.zeros(2), th, False
        look = min(remaining, s.pursuit_m)
        target = leg.start + u * (along + look)
        hd = heading_of(target - c) + (math.pi if leg.reverse else 0.0)
        hd = leg.heading + float(np.clip(wrap(hd - leg.heading), -s.max_steer_rad, s.max_steer_rad))
        v = min(s.travel_speed_m_s, remaining / 0.3)
        pull = v * s.drag_N_s_m + s.friction_N
        return sign * pull * push_axis(hd), hd, False

    def _turn(self, i: int) -> float:
        """The planned signed turn before leg ``i`` (``len(legs)``: the final one)."""
        return self._turns[i] if i < len(self._turns) else 0.0

    def _next_leg(self, t: float) -> None:
        self._leg_i += 1
        self._leg_phase = "turn"
        self._leg_t0 = t
        self._mark = (t, -math.inf)

    # ----------------------------------------------------------------------- press tasks
    def _press_task(self, task: PressTask, obs: Observation, parts: dict):
        s = self.s
        t = obs.t_s
        th = float(obs.robot_pose[2])
        if self.phase == "plan":
            if self.attempts[self.task_i] >= s.max_attempts:
                self._fail(t, f"could not reach the press start; last: {self._issue}")
                return np.zeros(2), th
            self.attempts[self.task_i] += 1
            u = push_axis(task.heading_rad)
            target = np.asarray(task.target_m, dtype=float)
            start_c = target - u * (self.fp.front_m + s.clearance_m + 100e-6)
            self.planner.set_obstacles(self._obstacles(parts))
            try:
                route = self.planner.route(
                    (*self.centre(obs.robot_pose), th), (*start_c, task.heading_rad)
                )
            except NoRoute as exc:
                return self._plan_failed(
                    t, th, f"no route to the press start: {exc}", obs.robot_pose
                )
            self._start_route(route, t)
            return np.zeros(2), th
        if self.phase in ("travel", "align"):
            f, hd, arrived = self._travel(obs)
            if arrived:
                self._set("press", t)
            return f, hd
        if self.phase == "back_off":
            return self._back_off(obs)
        if self.phase == "press":
            fy = float(obs.force_N[1])
            goal_force = self._press_goal(task)
            if fy >= 0.95 * goal_force or t - self.phase_t0 > 4.0:
                self._set("hold", t)
            pull = (
                s.friction_N
                + 0.4e-3 * s.drag_N_s_m
                + max(0.0, goal_force - fy) * 1.5
                + max(0.0, fy)
            )
            pull = min(pull, 1.3 * goal_force + s.friction_N, s.max_pull_N)
            return pull * push_axis(task.heading_rad), task.heading_rad
        if self.phase == "hold":
            if t - self.phase_t0 > task.hold_s:
                self._set("release", t)
            pull = min(self._press_goal(task) + s.friction_N, s.max_pull_N)
            return pull * push_axis(task.heading_rad), task.heading_rad
        if self.phase == "release":
            if t - self.phase_t0 > 0.6 or self._behind_blocked(self.centre(obs.robot_pose), th):
                self._press_count += 1
                if self._press_count >= task.repeat:
                    self._press_count = 0
                    self._next_task(t, ok=True)
                else:
                    self._set("press", t)
                return np.zeros(2), th
            return -(s.friction_N + 0.4e-3 * s.drag_N_s_m) * push_axis(th), th
        raise RuntimeError(f"unknown phase {self.phase}")

    def _press_goal(self, task: PressTask) -> float:
        """The control push's force: as asked, or with guiding kept below the threshold."""
        s = self.s
        if s.guiding:
            return min(task.force_N, 0.7 * s.threshold_N)
        return task.force_N


def _half_width(shape: PartShape, theta: float, n) -> float:
    """The part's smaller extent either side of its centre along ``n``."""
    return min(shape.support(theta, n), shape.support(theta, -np.asarray(n)))


def obstacle_polygon(o) -> np.ndarray:
    """A fixed obstacle's box (:class:`~ufsmm_sim.scene.ObstacleSpec`) as a polygon (4, 2)."""
    w, h = o.size_m[0] / 2, o.size_m[1] / 2
    return cv.transform(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]), o.pose)
