"""Gymnasium environments: spec conformance, determinism, vectorisation, scripted pushes.

Physics is not re-tested here (tests/test_physics.py); these check the env contract and that
the scripted push policy solves Push-v0.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ufsmm_sim  # noqa: F401  (registers the envs)
from ufsmm_sim.control.push_policy import ScriptedPushPolicy
from ufsmm_sim.envs import ENV_IDS
from ufsmm_sim.envs.core import MicroPushEnv
from ufsmm_sim.envs.layout import decode
from ufsmm_sim.scene import ObstacleSpec, PartSpec


def test_registered_on_import_without_mujoco():
    """Importing the package registers the ids lazily: mujoco is not imported."""
    code = (
        "import sys, gymnasium, ufsmm_sim; "
        "assert 'mujoco' not in sys.modules, 'mujoco imported'; "
        "print(sorted(k for k in gymnasium.registry if k.startswith('ufsmm_sim/')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    for env_id in ENV_IDS:
        assert env_id in out.stdout
    assert {gym.spec(i).max_episode_steps for i in ENV_IDS} == {300, 2400}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def _rollout(env_id: str, seed: int, n: int, **kw) -> list[np.ndarray]:
    env = gym.make(env_id, **kw)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs["observation"].copy()]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out.append(np.concatenate([obs["observation"], obs["achieved_goal"], [r]]))
        if term or trunc:
            break
    env.close()
    return out


@pytest.mark.parametrize("env_id", ["ufsmm_sim/Push-v0", "ufsmm_sim/ForceLimitedPush-v0"])
def test_same_seed_same_trajectory(env_id):
    a = _rollout(env_id, 7, 15)
    b = _rollout(env_id, 7, 15)
    c = _rollout(env_id, 8, 15)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_currents_action_is_deterministic_and_limited():
    a = _rollout("ufsmm_sim/Push-v0", 3, 8, action_type="currents")
    b = _rollout("ufsmm_sim/Push-v0", 3, 8, action_type="currents")
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    env = gym.make("ufsmm_sim/Push-v0", action_type="currents")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(4, 3.0, dtype=np.float32))  # 12 A > 8 A supply
    assert info["currents_scaled"] and np.abs(info["currents_A"]).sum() <= 8.0
    env.close()


def test_make_vec_async():
    envs = gym.make_vec("ufsmm_sim/Push-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, info = envs.reset(seed=[1, 2])
        assert obs["observation"].shape == (
            2,
            envs.single_observation_space["observation"].shape[0],
        )
        for _ in range(3):
            obs, r, term, trunc, info = envs.step(envs.action_space.sample())
        assert r.shape == (2,) and np.all(np.isfinite(r))
    finally:
        envs.close()


def test_compute_reward_matches_step_reward_and_relabels():
    """compute_reward(ag, dg, info) equals the step reward; with dg = ag (HER relabel) the
    goal term is the success bonus."""
    env = gym.make("ufsmm_sim/ForceLimitedPush-v0")
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    infos, ags, dgs, rs = [], [], [], []
    for _ in range(5):
        obs, r, *_, info = env.step(np.array([0.3, 0.4], dtype=np.float32))
        infos.append(info)
        ags.append(obs["achieved_goal"])
        dgs.append(obs["desired_goal"])
        rs.append(r)
        assert r == pytest.approx(u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
    batch = u.compute_reward(np.array(ags), np.array(dgs), infos)
    np.testing.assert_allclose(batch, rs, rtol=1e-6)
    relabel = u.compute_reward(np.array(ags), np.array(ags), None)
    np.testing.assert_allclose(relabel, u.weights.success)
    env.close()


def test_info_and_observation_contents():
    env = gym.make("ufsmm_sim/ForceLimitedPush-v0")
    obs, info = env.reset(seed=4)
    o = decode(obs["observation"])
    st = env.unwrapped.sim.state()
    np.testing.assert_allclose(o.robot_xy_mm, st.robot_pose[:2] * 1e3, atol=1e-4)
    np.testing.assert_allclose(o.parts_xy_mm[0], st.parts[0].pose[:2] * 1e3, atol=1e-4)
    np.testing.assert_allclose(o.goals_xy_mm, env.unwrapped.goals_m * 1e3, atol=1e-4)
    assert o.threshold_uN == 10.0
    for key in (
        "true_force_uN",
        "tracked_force_uN",
        "threshold_violation",
        "placement_error_m",
        "is_success",
    ):
        assert key in info
    env.close()


def test_force_action_steers_and_pulls():
    """A force request along dish +x turns the robot to face +x (heading -pi/2) and moves it
    along +x: 10 uN on the 60 nm film's drag (mu A / h ~ 9.6e-3 N s/m for robot 2) gives
    ~1 mm/s (measured 1.25 mm/s averaged over the 0.5 s, the first steps turning)."""
    env = gym.make("ufsmm_sim/Push-v0")
    env.reset(seed=0, options={"robot_pose": (-2e-3, 0.0, 0.0), "parts": {"part": (2e-3, 2e-3, 0)}})
    x0 = env.unwrapped.sim.robot_pose()[0]
    for _ in range(20):
        env.step(np.array([0.5, 0.0], dtype=np.float32))
    x, _, th = env.unwrapped.sim.robot_pose()
    speed = (x - x0) / (20 * 0.025)
    assert 1e-3 < speed < 8e-3
    assert abs(th + np.pi / 2) < 0.3
    env.close()


@pytest.mark.slow
def test_scripted_policy_solves_push():
    """Success rate of the scripted policy over 20 seeds (reported; asserted > 80 %).
    Measured 20/20 on seeds 0-19 (and 20/20 on 100-119, not part of this test)."""
    env = gym.make("ufsmm_sim/Push-v0")
    policy = ScriptedPushPolicy.for_env(env)
    wins = 0
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        policy.reset()
        term = trunc = False
        while not (term or trunc):
            obs, r, term, trunc, info = env.step(policy(obs))
        wins += info["is_success"]
    env.close()
    rate = wins / 20
    print(f"\nscripted policy on Push-v0: {wins}/20 = {rate:.0%}")
    assert rate > 0.8


class _WallPushEnv(MicroPushEnv):
    """Robot 2 at the dish centre facing +y, a fixed wall 0.2 mm thick 1 mm ahead (its near
    face 0.9 mm from the robot centre), the part far away; vision force source."""

    def __init__(self, **kw):
        super().__init__(
            robot=2,
            part_specs=(PartSpec("part", "square", (150e-6,), (3e-3, -3e-3, 0.0)),),
            obstacles=(ObstacleSpec("wall", (1.5e-3, 0.2e-3), (0.0, 1.0e-3, 0.0)),),
            force_source="vision",
            **kw,
        )

    def _sample_start(self):
        return (0.0, 0.0, 0.0), {"part": (3e-3, -3e-3, 0.0)}, np.array([[3e-3, -3e-3]])


def test_vision_force_source():
    """Pushing a wall with 16 uN (action 0.8 x 20 uN along the heading): the tracked force
    follows the spring's true force. Robot 2 (Ky = 0.526 N/m) deflects ~30 um = 4.9 px; the
    bound, 1 uN or 8 % of the force, is a third of a pixel of deflection (0.3 px x 6.17 um x
    Ky = 1.0 uN) and near the paper's colour tracker (about 6 %, under +/- 1 uN, Table II);
    measured here: 15.44 vs 15.97 uN (-3.3 %), fx within 0.3 uN of 0."""
    env = _WallPushEnv()
    obs, info = env.reset(seed=0)
    assert env.loop.perception.tracker.calibrated
    tracked, true = [], []
    for i in range(40):
        obs, r, term, trunc, info = env.step(np.array([0.0, 0.8], dtype=np.float32))
        assert np.all(np.isfinite(obs["observation"]))
        assert "force_reading" in info
        if i >= 30:  # settled against the wall
            assert info["force_ok"], info["force_reading"]["reason"]
            tracked.append(info["tracked_force_uN"])
            true.append(info["true_force_uN"])
    env.close()
    tracked, true = np.mean(tracked, axis=0), np.mean(true, axis=0)
    assert true[1] > 10.0  # really pushing
    assert abs(tracked[1] - true[1]) < max(1.0, 0.08 * true[1]), (tracked, true)
    assert abs(tracked[0] - true[0]) < 1.0
    o = decode(obs["observation"])
    assert o.force_uN[1] == pytest.approx(tracked[1], abs=2.0)


def test_vision_env_passes_check_env():
    env = gym.make("ufsmm_sim/Push-v0", force_source="vision")
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_render_rgb_array():
    env = gym.make("ufsmm_sim/Push-v0", render_mode="rgb_array", render_roi_px=256)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    assert 10 < frame.mean() < 250  # neither black nor saturated


def test_sb3_ppo_smoke():
    if importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("stable_baselines3 is not installed (optional dev dependency)")
    from stable_baselines3 import PPO

    env = gym.make("ufsmm_sim/Push-v0")
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, verbose=0)
    model.learn(total_timesteps=128)
    env.close()
