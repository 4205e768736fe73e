"""Shared machinery of the push environments: a thin adapter over the closed loop's stages.

The concrete tasks (:mod:`ufsmm_sim.envs.push`) differ only in the scene, the start-state
sampler and a few defaults; their class docstrings are the environment cards.

Each env owns one :class:`~ufsmm_sim.control.loop.ClosedLoop` on a
:class:`~ufsmm_sim.sim.SimBackend`, with the agent as its controller: ``step(action)`` puts
the action through the loop's actuation stage, advances one 40 Hz camera period and senses.
Sensing is the twin's state (``force_source="truth"``: the
:class:`~ufsmm_sim.control.perception.StatePerception`, a learning setting) or the colour
tracker on camera frames (``"vision"``, as on the rig; poses in the observation stay the
state's, only the force is tracked).

Actuation (``action_type="force"``)
-----------------------------------
The action ``a`` in ``[-1, 1]^2`` requests the in-plane magnetic force ``F = a * max_force_uN``
(dish frame; ``|a| > 1`` after the norm is clipped to the unit disc) with no heading: the
shared actuation law (:mod:`ufsmm_sim.control.actuation`, preset
:meth:`~ufsmm_sim.control.actuation.ActuationConfig.env`) steers the field towards the
requested direction by at most ``max_turn_rad`` per control step (the robot faces where it is
pulled and pushes with its probe), backs up without turning for requests more than
``reverse_cone_rad`` away from the heading, and pulls along the commanded heading axis with at
least half the requested force (at least ``turn_force_uN``, 4 uN, while turning by more than
0.1 rad, because the aligning torque grows with the field). Currents come from
:func:`ufsmm_sim.magnetics.allocate_currents` at the robot's Ni centre (two starts, 10
iterations; one start misses the reachable force on about one request in ten).

Speeds: on the 60 nm film the robot's drag is ``mu A / h`` ~ 9.6e-3 N s/m (robot 2), so 10 uN
moves it at ~1 mm/s; the 8 A supply reaches 11-19 uN along the heading within 2.5 mm of the
centre (median ~16 uN), so ``|a| = 1`` at 20 uN is the coils' reach, ~1.5-2 mm/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ufsmm_sim.control.actuation import ActuationConfig, Actuator
from ufsmm_sim.control.controller import ForceRequest, Observation
from ufsmm_sim.control.loop import ExternalCommands
from ufsmm_sim.envs import layout as L
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec

CONTROL_DT_S = 0.025  # 40 Hz: the camera rate of the rig
UN = 1e-6
MM = 1e-3
OBS_BOUND = 1e6  # |observation| <= this (mm, mm/s, uN); values are clipped to it


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (all per control step).

    ``reward = -distance * sum_i |part_i - goal_i| (mm) + success * [all placed]
    - force * sum(max(0, |f| - threshold) / threshold) - ctrl * |a|^2``
    """

    distance: float = 1.0
    success: float = 1.0
    force: float = 1.0
    ctrl: float = 0.0


class MicroPushEnv(gym.Env):
    """Base class; see the environment cards of the subclasses."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(
        self,
        *,
        robot: int,
        part_specs: tuple[PartSpec, ...],
        obstacles: tuple[ObstacleSpec, ...] = (),
        action_type: str = "force",
        force_source: str = "truth",
        render_mode: str | None = None,
        max_force_uN: float = 20.0,
        threshold_uN: float | None = None,
        fail_margin: float | None = None,
        success_tolerance_m: float = 50e-6,
        max_turn_rad: float = 0.5,
        reverse_cone_rad: float = 2.4,
        turn_force_uN: float = 4.0,
        terminate_on_success: bool = True,
        workspace_radius_m: float = 6e-3,
        reward_weights: RewardWeights | None = None,
        render_roi_px: int = 512,
        seed: int | None = None,
    ) -> None:
        from dataclasses import replace

        from ufsmm_sim.control.loop import ClosedLoop
        from ufsmm_sim.control.perception import Perception, StatePerception
        from ufsmm_sim.geometry import robot_shape
        from ufsmm_sim.sim import SimBackend

        if action_type not in ("force", "currents"):
            raise ValueError(f"action_type must be 'force' or 'currents', got {action_type!r}")
        if force_source not in ("truth", "vision"):
            raise ValueError(f"force_source must be 'truth' or 'vision', got {force_source!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not (math.isfinite(max_force_uN) and max_force_uN > 0):
            raise ValueError(f"max_force_uN must be finite and > 0, got {max_force_uN!r}")
        if threshold_uN is not None and not threshold_uN > 0:
            raise ValueError(f"threshold_uN must be > 0 or None, got {threshold_uN!r}")
        self.action_type = action_type
        self.force_source = force_source
        self.render_mode = render_mode
        self.max_force_uN = float(max_force_uN)
        self.threshold_uN = None if threshold_uN is None else float(threshold_uN)
        self.fail_margin = fail_margin
        self.success_tolerance_m = float(success_tolerance_m)
        self.max_turn_rad = float(max_turn_rad)
        self.reverse_cone_rad = float(reverse_cone_rad)
        self.turn_force_uN = float(turn_force_uN)
        self.terminate_on_success = bool(terminate_on_success)
        self.workspace_radius_m = float(workspace_radius_m)
        self.weights = reward_weights or RewardWeights()
        self.render_roi_px = int(render_roi_px)
        self.part_specs = tuple(part_specs)
        self.part_names = tuple(p.name for p in self.part_specs)
        self.n_parts = len(self.part_specs)
        self.sim = SimBackend(
            robot=robot,
            seed=0 if seed is None else seed,
            scene=SceneSpec(parts=self.part_specs, obstacles=tuple(obstacles)),
        )
        cam = self.sim.rig.camera
        self._agent = ExternalCommands(label="agent")
        cfg = replace(
            ActuationConfig.env(self.max_force_uN * UN),
            max_turn_rad=self.max_turn_rad,
            reverse_cone_rad=self.reverse_cone_rad,
            turn_pull_N=min(self.turn_force_uN, self.max_force_uN) * UN,
        )
        self.actuator = Actuator(
            self.sim.rig.coils, self.sim.magnet, robot_shape(self.sim.robot).ni_centre_m, cfg
        )
        self._n_baseline = 0
        if force_source == "vision":
            perception = Perception(self.sim.robot, cam, self.sim.scene, detect_parts=False)
            self._n_baseline = perception.tracker.n_baseline
        else:
            perception = StatePerception(self.sim)
        self.loop = ClosedLoop(
            self.sim,
            perception,
            self._agent,
            self.actuator,
            period_s=CONTROL_DT_S,
            baseline_frames=self._n_baseline,
        )

        coils = self.sim.rig.coils
        self._max_A = np.asarray(coils.max_current_A, dtype=float)
        self._total_A = coils.total_max_current_A
        if action_type == "force":
            self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        else:
            m = self._max_A.astype(np.float32)
            self.action_space = spaces.Box(-m, m, dtype=np.float32)
        n2 = 2 * self.n_parts
        inf = np.float32(OBS_BOUND)  # finite, so the checker and normalisers are happy
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-inf, inf, (L.obs_dim(self.n_parts),), np.float32),
                "achieved_goal": spaces.Box(-inf, inf, (n2,), np.float32),
                "desired_goal": spaces.Box(-inf, inf, (n2,), np.float32),
            }
        )
        self.goals_m = np.zeros((self.n_parts, 2))
        self._cmd_heading = 0.0
        self._force_uN = np.zeros(2)
        self._force_ok = True
        self._reading = None
        self._obs_pose = np.zeros(3)
        self._pose_ok = True
        self._steps = 0

    # ------------------------------------------------------------------------ for subclasses
    def _sample_start(self) -> tuple[tuple[float, float, float], dict, np.ndarray]:
        """Return ``(robot_pose, {part: pose}, goals (n, 2))`` in SI, using ``self.np_random``."""
        raise NotImplementedError

    # ---------------------------------------------------------------------------- Gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        robot_pose, parts, goals = self._sample_start()
        if options:
            robot_pose = tuple(options.get("robot_pose", robot_pose))
            parts = dict(options.get("parts", parts))
            goals = np.asarray(options.get("goals", goals), dtype=float)
        self.goals_m = np.asarray(goals, dtype=float).reshape(self.n_parts, 2)
        self.sim.reset(pose=robot_pose, parts=parts)
        self._cmd_heading = float(robot_pose[2])
        self._steps = 0
        self._force_uN = np.zeros(2)
        self._force_ok = True
        self._reading = None
        self.actuator.reset()
        self.loop.perception.reset()
        if self.force_source == "vision":
            from ufsmm_sim.control.view import TrackingView

            self.loop.view = TrackingView(
                self.sim.rig.camera,
                self.render_roi_px,
                full_every=None,
                baseline_frames=self._n_baseline,
                grid_px=1,
            )
            self.loop.index = 0
        if self.sim._camera is not None or self.force_source == "vision":
            # camera noise reproducible per episode seed
            self.sim.camera.rng = np.random.default_rng(int(self.np_random.integers(2**63)))
        # the rig's start-up: frames of the undeformed robot record the tracker's baseline
        for _ in range(self._n_baseline):
            self.loop.sense()
            self.loop.index += 1
            self.loop.advance()
        st = self._sense()
        obs = self._obs(st)
        return obs, self._info(st, obs, np.zeros(self.action_space.shape))

    def step(self, action):
        pending = self._step_begin(action)
        self.loop.advance()
        return self._step_end(pending)

    # A step in three parts, so that :mod:`ufsmm_sim.envs.vector` can run the physics of N envs
    # in threads between the (Python) actuation and sensing; ``step`` is exactly the three.
    def _step_begin(self, action) -> tuple[np.ndarray, np.ndarray, bool]:
        """Check the action and command the coils; returns what :meth:`_step_end` needs."""
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite with shape {self.action_space.shape}")
        currents, scaled = self._actuate(a)
        return a, currents, scaled

    def _step_end(self, pending: tuple[np.ndarray, np.ndarray, bool]):
        """After the physics advanced one control period: sense, observe, reward."""
        a, currents, scaled = pending
        self._steps += 1
        st = self._sense()
        obs = self._obs(st)
        info = self._info(st, obs, a)
        info["currents_A"] = currents
        info["currents_scaled"] = scaled
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        terminated = False
        if info["is_success"] and self.terminate_on_success:
            terminated = True
        if info["force_failure"] or info["out_of_workspace"]:
            terminated = True
        return obs, reward, terminated, False, info

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Reward from goals (batched over leading axes, mm) plus the non-goal terms in
        ``info`` (``reward_force``, ``reward_ctrl``; a dict or a sequence of dicts): equal to
        the step reward when given that step's ``info`` (goal relabelling as in
        Gymnasium-Robotics)."""
        ag = np.asarray(achieved_goal, dtype=float)
        dg = np.asarray(desired_goal, dtype=float)
        d = np.linalg.norm((ag - dg).reshape(*ag.shape[:-1], self.n_parts, 2), axis=-1)
        tol_mm = self.success_tolerance_m / MM
        success = np.all(d < tol_mm, axis=-1).astype(float)
        r = -self.weights.distance * d.sum(axis=-1) + self.weights.success * success
        if info is not None:
            if isinstance(info, dict):
                r = r + info.get("reward_force", 0.0) + info.get("reward_ctrl", 0.0)
            else:
                extra = [i.get("reward_force", 0.0) + i.get("reward_ctrl", 0.0) for i in info]
                r = r + np.asarray(extra).reshape(r.shape)
        return r

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._grab().rgb

    def close(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------ loop stages
    def _actuate(self, a: np.ndarray) -> tuple[np.ndarray, bool]:
        """Command the coils for an action; returns the currents and whether they were
        scaled down to the limits (currents actions only)."""
        if self.action_type == "currents":
            cur = np.clip(a, -self._max_A, self._max_A)
            scaled = bool(np.any(cur != a))
            tot = float(np.abs(cur).sum())
            if self._total_A is not None and tot > self._total_A:
                cur = cur * (self._total_A / tot) * (1 - 1e-9)
                scaled = True
            self.sim.set_currents(cur)
            return cur, scaled
        n = float(np.hypot(a[0], a[1]))
        f = a / n if n > 1.0 else a
        request = ForceRequest(
            f * self.max_force_uN * UN if n >= 1e-6 else np.zeros(2), heading_rad=None
        )
        self._agent.request = request
        obs = Observation(self.sim.state().t_s, self._pose_ok, self._obs_pose, np.zeros(2))
        _, currents, _ = self.loop.actuate(request, obs)
        hd = self.actuator.heading_cmd
        self._cmd_heading = float(self._obs_pose[2]) if request.is_zero or hd is None else hd
        return currents, False

    def _sense(self):
        """Sense through the loop; returns the twin's state (the observation's poses)."""
        sensed = self.loop.sense()
        self.loop.index += 1
        r = sensed.reading
        self._obs_pose = np.array([r.x_m, r.y_m, r.theta_rad])
        self._pose_ok = bool(r.ok)
        if self.force_source == "vision":
            self._reading = r
            if r.ok and math.isfinite(r.fx_uN) and math.isfinite(r.fy_uN):
                self._force_uN = np.array([r.fx_uN, r.fy_uN])
                self._force_ok = True
            else:
                self._force_ok = False  # hold the last valid reading
        else:
            self._force_uN = np.array([r.fx_uN, r.fy_uN])
            self._force_ok = True
        return sensed.state

    def _grab(self):
        """Camera frame for :meth:`render` (a display, not an observation): a
        ``render_roi_px`` square around the robot."""
        from ufsmm_sim.pixels import square_roi, world_to_px

        cam = self.sim.rig.camera
        centre = world_to_px(self.sim.robot_pose()[:2], cam)
        return self.sim.grab_frame(square_roi(centre, self.render_roi_px, cam))

    # --------------------------------------------------------------------- observation, info
    def _obs(self, st) -> dict[str, np.ndarray]:
        x, y, th = st.robot_pose
        c, s = math.cos(th), math.sin(th)
        o = np.empty(L.obs_dim(self.n_parts))
        o[:7] = [x / MM, y / MM, c, s, st.robot_vel[0] / MM, st.robot_vel[1] / MM, st.robot_vel[2]]
        ag = np.empty(2 * self.n_parts)
        for i, ps in enumerate(st.parts):
            px, py, pth = ps.pose
            dx, dy = px - x, py - y
            gx, gy = self.goals_m[i, 0] - x, self.goals_m[i, 1] - y
            b = L.ROBOT_DIM + L.PART_DIM * i
            o[b : b + 6] = [
                (c * dx + s * dy) / MM,
                (-s * dx + c * dy) / MM,
                math.cos(pth - th),
                math.sin(pth - th),
                (c * gx + s * gy) / MM,
                (-s * gx + c * gy) / MM,
            ]
            ag[2 * i : 2 * i + 2] = px / MM, py / MM
        f = L.ROBOT_DIM + L.PART_DIM * self.n_parts
        thr = L.NO_THRESHOLD_UN if self.threshold_uN is None else self.threshold_uN
        o[f : f + 4] = [self._force_uN[0], self._force_uN[1], float(self._force_ok), thr]
        return {
            "observation": np.clip(o, -OBS_BOUND, OBS_BOUND).astype(np.float32),
            "achieved_goal": ag.astype(np.float32),
            "desired_goal": (self.goals_m.reshape(-1) / MM).astype(np.float32),
        }

    def _info(self, st, obs, a) -> dict[str, Any]:
        true_f = st.probe_force_N / UN
        tracked = self._force_uN.copy()
        mag = float(np.hypot(*tracked))
        thr = self.threshold_uN
        excess = 0.0 if thr is None else max(0.0, mag - thr) / thr
        parts = np.array([ps.pose[:2] for ps in st.parts])
        err = np.linalg.norm(parts - self.goals_m, axis=1)
        placed = err < self.success_tolerance_m
        fail = (
            thr is not None
            and self.fail_margin is not None
            and mag > thr * (1.0 + self.fail_margin)
        )
        r = self.workspace_radius_m
        out = bool(math.hypot(*st.robot_pose[:2]) > r or np.any(np.linalg.norm(parts, axis=1) > r))
        info = {
            "true_force_uN": true_f,
            "tracked_force_uN": tracked,
            "force_ok": self._force_ok,
            "threshold_uN": thr,
            "threshold_violation": bool(thr is not None and mag > thr),
            "true_threshold_violation": bool(thr is not None and np.hypot(*true_f) > thr),
            "force_failure": bool(fail),
            "placement_error_m": err,
            "parts_placed": placed,
            "is_success": bool(np.all(placed)),
            "out_of_workspace": out,
            "reward_force": -self.weights.force * excess,
            "reward_ctrl": -self.weights.ctrl * float(np.dot(a, a)),
            "reward_distance": -self.weights.distance * float(err.sum() / MM),
            "reward_success": self.weights.success * float(np.all(placed)),
            "commanded_heading_rad": self._cmd_heading,
            "t_s": st.t_s,
        }
        if self._reading is not None:
            r = self._reading
            # arrays, not the ForceReading: NaN fields and the camera's running frame index
            # would make equal steps compare unequal (check_env's determinism test)
            info["force_reading"] = {
                "ok": bool(r.ok),
                "reason": r.reason,
                "force_uN": np.array([r.fx_uN, r.fy_uN]),
                "deflection_um": np.array([r.dx_um, r.dy_um]),
                "pose_px": np.array([r.x_px, r.y_px, r.theta_rad]),
                "quality": float(r.quality),
            }
        return info
