"""The registered push tasks. Each class docstring is its environment card.

Common to all (details in :mod:`ufsmm_sim.envs.core` and :mod:`ufsmm_sim.envs.layout`):

Action space (``action_type="force"``, default)
    ``Box(-1, 1, (2,), float32)``; requested magnetic force on the robot, dish frame,
    ``F = a * max_force_uN`` (norm clipped to 1). The env steers the field, hence the robot's
    heading, towards the requested direction (at most ``max_turn_rad`` per step; requests
    within ``pi - reverse_cone_rad`` of straight back reverse without turning) and pulls
    along the commanded heading axis with ``|F| * max(0.5, cos(remaining turn))`` (at least
    ``turn_force_uN`` = 4 uN while turning by more than 0.1 rad: the aligning torque grows
    with the field), the
    currents allocated at the robot's pose. The robot thus drives like a car that turns
    within a few steps; a sideways pull (which the coils can only trade against the aligning
    torque) is never requested.

    =====  ==================  ======  =================
    index  meaning             range   unit
    =====  ==================  ======  =================
    0      force along dish x  [-1,1]  x max_force_uN uN
    1      force along dish y  [-1,1]  x max_force_uN uN
    =====  ==================  ======  =================

Action space (``action_type="currents"``)
    ``Box(-3, 3, (4,), float32)``: coil currents (+x, -x, +y, -y), A; the rig's 8 A supply
    limit is met by scaling all four down (``info["currents_scaled"]``).

Observation (``Dict``, float32)
    ``observation`` (7 + 6 n + 4; see :mod:`ufsmm_sim.envs.layout`)

    ==========  ===================================================  ========
    index       meaning                                              unit
    ==========  ===================================================  ========
    0-1         robot origin (footprint centre), dish frame          mm
    2-3         cos, sin of robot heading theta                      -
    4-5         robot velocity, dish frame                           mm/s
    6           robot angular velocity                               rad/s
    7+6i..+1    part i centroid relative to robot, robot frame       mm
    7+6i+2..3   cos, sin of part i heading relative to robot         -
    7+6i+4..5   goal i relative to robot, robot frame                mm
    7+6n..+1    spring force (fx, fy), robot frame, from force_source uN
    7+6n+2      1 if the force reading is fresh, 0 if held            -
    7+6n+3      force threshold (1e6 = none)                         uN
    ==========  ===================================================  ========

    ``achieved_goal``: part centroids (2 n, mm, dish frame); ``desired_goal``: goals (2 n).
    Robot frame: +y from body to probe (push direction) = ``(-sin t, cos t)``.

Rewards (weights :class:`~ufsmm_sim.envs.core.RewardWeights`, terms in ``info``)
    ``-distance * sum_i |part_i - goal_i|`` (mm) ``+ success * [all placed]``
    ``- force * max(0, |f_tracked| - threshold) / threshold - ctrl * |a|^2``.
    ``compute_reward(achieved_goal, desired_goal, info)`` reproduces it (batched).

info
    ``true_force_uN``, ``tracked_force_uN``, ``force_ok``, ``threshold_uN``,
    ``threshold_violation`` (tracked), ``true_threshold_violation``, ``force_failure``,
    ``placement_error_m`` (n,), ``parts_placed``, ``is_success``, ``out_of_workspace``,
    ``reward_*`` terms, ``currents_A``, ``commanded_heading_rad``, ``t_s``, and with vision
    ``force_reading`` (the tracker's :class:`ForceReading`).

Force source
    ``"truth"``: the simulated spring force ``-K * deflection``. ``"vision"``: each control
    step renders a ``render_roi_px`` square camera ROI around the robot and runs the colour
    tracker (:class:`ufsmm_sim.tracking.color.ColorTracker`) on it, as on the rig; at reset
    the tracker records its baseline from frames of the undeformed robot (5 frames, 125 ms of
    simulated time before the episode's first observation). A failed reading holds the
    last valid one and sets the ``force_ok`` flag to 0.

Rendering
    ``render_mode="rgb_array"``: the camera twin's frame, the same ``render_roi_px`` square
    ROI around the robot (6.17 um/px; 512 px = 3.2 mm), uint8 (H, W, 3).

Episode end
    Terminated on success (all parts within ``success_tolerance_m``; switch off with
    ``terminate_on_success=False``), on a force failure (tracked |f| above
    ``threshold * (1 + fail_margin)``), or when the robot or a part leaves the
    ``workspace_radius_m`` disc. Truncated by the ``TimeLimit`` set at registration.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.envs.core import MicroPushEnv, RewardWeights  # noqa: F401 - RewardWeights re-exported
from ufsmm_sim.scene import ObstacleSpec, PartSpec

PART_SIDE_M = 150e-6  # SU-8 parts of Fig. 8: 150 x 150 x 70 um


def _square(name: str, pose=(0.0, 0.0, 0.0)) -> PartSpec:
    return PartSpec(name, "square", (PART_SIDE_M,), pose=pose)


class PushEnv(MicroPushEnv):
    """``ufsmm_sim/Push-v0``: push one SU-8 part to a goal position.

    **Task.** Robot 2 (Table I, Ky = 0.526 N/m) and one 150 x 150 x 70 um SU-8 square on the
    dish floor; move the part's centroid to within ``success_tolerance_m`` (50 um) of the goal.
    No threshold. Action, observation, rewards, info, rendering and episode end: see the
    module docstring of :mod:`ufsmm_sim.envs.push`.

    **Starting state** (from the reset seed): part centroid uniform in a 1 mm disc around the
    dish centre, heading uniform; goal ``goal_distance_m`` (0.8 mm) from it in a uniform
    direction; robot origin 1.6-2.4 mm from the part in a uniform direction, heading uniform,
    at rest, coils off. ``options={"robot_pose": ..., "parts": {...}, "goals": ...}`` overrides.

    **Episode end.** Success (terminated), leaving the 6 mm workspace (terminated), 300 steps
    = 7.5 s (truncated, at registration).

    **Arguments**

    ======================  =======  ====================================================
    argument                default  meaning
    ======================  =======  ====================================================
    robot                   2        catalog robot id
    action_type             force    ``"force"`` or ``"currents"``
    force_source            truth    ``"truth"`` or ``"vision"``
    render_mode             None     ``"rgb_array"``
    max_force_uN            20.0     force at ``|a| = 1``, uN (~2 mm/s on the film drag)
    goal_distance_m         0.8e-3   part-to-goal distance at reset, m
    success_tolerance_m     50e-6    placement tolerance, m
    max_turn_rad            0.5      heading change per step towards the request
    reverse_cone_rad        2.4      requests farther than this off the heading reverse
    reward_weights          default  :class:`RewardWeights`
    terminate_on_success    True
    render_roi_px           512      camera ROI (px) for rendering and vision
    ======================  =======  ====================================================

    **Version history.** v0: first release.
    """

    def __init__(self, robot: int = 2, *, goal_distance_m: float = 0.8e-3, **kwargs) -> None:
        """Keyword arguments: see the table above and :class:`~ufsmm_sim.envs.core.MicroPushEnv`."""
        self.goal_distance_m = float(goal_distance_m)
        super().__init__(robot=robot, part_specs=(_square("part"),), **kwargs)

    def _sample_start(self):
        rng = self.np_random
        r, a = 1e-3 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        part = np.array([r * math.cos(a), r * math.sin(a)])
        g = rng.uniform(-math.pi, math.pi)
        goal = part + self.goal_distance_m * np.array([math.cos(g), math.sin(g)])
        d, b = rng.uniform(1.6e-3, 2.4e-3), rng.uniform(-math.pi, math.pi)
        robot = part + d * np.array([math.cos(b), math.sin(b)])
        pose = (float(robot[0]), float(robot[1]), float(rng.uniform(-math.pi, math.pi)))
        parts = {"part": (float(part[0]), float(part[1]), float(rng.uniform(-math.pi, math.pi)))}
        return pose, parts, goal[None, :]


class ForceLimitedPushEnv(MicroPushEnv):
    """``ufsmm_sim/ForceLimitedPush-v0``: push a part against a fixed wall under a force
    threshold (the paper's obstacle assembly, Fig. 8, 10 uN threshold on robot 2).

    **Task.** Robot 2 and one 150 um SU-8 square; a fixed wall (1.6 mm x 100 um, 100 um
    high) whose lower face is at y = 0.95 mm. The goal puts the part against the wall
    (centroid 5 um off its face). A free part resists with only a few percent of the robot's
    drag, so forces rise when the part meets the wall: the task is to place it without
    pressing hard. Threshold ``threshold_uN`` (10 uN); the reward's force term penalises the
    tracked force above it; the episode fails (terminated, ``force_failure``) above
    ``threshold * (1 + fail_margin)`` (15 uN).

    **Starting state.** Goal x uniform in [-0.4, 0.4] mm; part ``goal_distance_m`` (0.8 mm)
    from the goal, direction within 30 deg of straight below; robot 1.6-2.4 mm from the part,
    direction within 60 deg of straight below it, heading uniform; at rest, coils off.

    **Episode end.** Success, force failure, leaving the workspace (terminated); 300 steps
    (truncated, at registration).

    **Arguments.** As :class:`PushEnv`, plus ``threshold_uN`` (10.0) and ``fail_margin``
    (0.5).

    **Version history.** v0: first release.
    """

    WALL_FACE_Y_M = 0.95e-3

    def __init__(
        self,
        robot: int = 2,
        *,
        threshold_uN: float = 10.0,
        fail_margin: float = 0.5,
        goal_distance_m: float = 0.8e-3,
        **kwargs,
    ) -> None:
        """Keyword arguments: see the table of :class:`PushEnv`."""
        self.goal_distance_m = float(goal_distance_m)
        wall = ObstacleSpec("wall", (1.6e-3, 100e-6), pose=(0.0, self.WALL_FACE_Y_M + 50e-6, 0.0))
        super().__init__(
            robot=robot,
            part_specs=(_square("part"),),
            obstacles=(wall,),
            threshold_uN=threshold_uN,
            fail_margin=fail_margin,
            **kwargs,
        )

    def _sample_start(self):
        rng = self.np_random
        goal = np.array([rng.uniform(-0.4e-3, 0.4e-3), self.WALL_FACE_Y_M - PART_SIDE_M / 2 - 5e-6])
        a = -math.pi / 2 + rng.uniform(-math.pi / 6, math.pi / 6)
        part = goal + self.goal_distance_m * np.array([math.cos(a), math.sin(a)])
        d, b = rng.uniform(1.6e-3, 2.4e-3), -math.pi / 2 + rng.uniform(-math.pi / 3, math.pi / 3)
        robot = part + d * np.array([math.cos(b), math.sin(b)])
        pose = (float(robot[0]), float(robot[1]), float(rng.uniform(-math.pi, math.pi)))
        parts = {"part": (float(part[0]), float(part[1]), float(rng.uniform(-0.3, 0.3)))}
        return pose, parts, goal[None, :]


class SquareAssemblyEnv(MicroPushEnv):
    """``ufsmm_sim/SquareAssembly-v0``: four SU-8 parts from a line into a square (Fig. 8a)
    with robot 3 (the softest, Ky = 0.047 N/m) under a 3 uN threshold.

    **Task.** Four 150 um SU-8 squares ``p0..p3`` start on a line (y = 0, x = -0.9, 0.9,
    -0.3, 0.3 mm, jittered by up to 20 um); goal i is a corner of a 2 x 2 square of pitch
    ``square_pitch_m`` (300 um) centred at (0, 1.2 mm): p0 -> (-0.15, 1.35), p1 -> (0.15,
    1.35), p2 -> (-0.15, 1.05), p3 -> (0.15, 1.05) mm (outer parts to the back row first, so
    no push crosses a placed part). The paper does not give the square's pitch or the line's
    spacing; these are the env's choice (parameters). Success when every part is within
    ``success_tolerance_m`` (50 um) of its goal. Threshold 3 uN as in the paper; no failure
    termination by default (``fail_margin=None``), only the reward's force penalty.

    **Starting state.** As above; robot at (0, -1.5) mm +- 50 um, heading 0 +- 0.2 rad (probe
    towards +y), at rest.

    **Episode end.** Success or leaving the workspace (terminated); 2400 steps = 60 s
    (truncated, at registration).

    **Arguments.** As :class:`PushEnv` (``robot`` defaults to 3), plus ``threshold_uN`` (3.0),
    ``fail_margin`` (None), ``square_pitch_m`` (300e-6).

    **Version history.** v0: first release.
    """

    LINE_X_M = (-0.9e-3, 0.9e-3, -0.3e-3, 0.3e-3)

    def __init__(
        self,
        robot: int = 3,
        *,
        threshold_uN: float = 3.0,
        fail_margin: float | None = None,
        square_pitch_m: float = 300e-6,
        **kwargs,
    ) -> None:
        """Keyword arguments: see the table of :class:`PushEnv`."""
        self.square_pitch_m = float(square_pitch_m)
        parts = tuple(_square(f"p{i}", (x, 0.0, 0.0)) for i, x in enumerate(self.LINE_X_M))
        super().__init__(
            robot=robot,
            part_specs=parts,
            threshold_uN=threshold_uN,
            fail_margin=fail_margin,
            **kwargs,
        )

    def _sample_start(self):
        rng = self.np_random
        h = self.square_pitch_m / 2
        cy = 1.2e-3
        goals = np.array([[-h, cy + h], [h, cy + h], [-h, cy - h], [h, cy - h]])
        parts = {
            f"p{i}": (
                float(x + rng.uniform(-20e-6, 20e-6)),
                float(rng.uniform(-20e-6, 20e-6)),
                float(rng.uniform(-0.1, 0.1)),
            )
            for i, x in enumerate(self.LINE_X_M)
        }
        pose = (
            float(rng.uniform(-50e-6, 50e-6)),
            float(-1.5e-3 + rng.uniform(-50e-6, 50e-6)),
            float(rng.uniform(-0.2, 0.2)),
        )
        return pose, parts, goals
