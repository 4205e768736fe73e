"""The batched push envs (ufsmm_sim.envs.vector): N twins stepped in worker threads must be the
N single envs, bit for bit, and follow Gymnasium's vector semantics.

The independent expectations are the single envs themselves (``gymnasium.make``, stepped one
by one with the same seeds and actions) and Gymnasium's own ``SyncVectorEnv`` of them
(``make_vec(..., vectorization_mode="sync")``), the reference for batching, autoreset and
info layout. Seeds and actions are drawn at random (actions uniform in [-1.3, 1.3]^2, so some
are clipped to the unit disc by the env); short ``max_episode_steps`` force autoresets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from gymnasium.vector import AutoresetMode

import ufsmm_sim  # noqa: F401 - registers the envs
from ufsmm_sim.envs import ENV_IDS
from ufsmm_sim.envs.vector import MicroPushVectorEnv, PushVectorEnv


def _actions(rng: np.random.Generator, n: int, steps: int) -> np.ndarray:
    return rng.uniform(-1.3, 1.3, (steps, n, 2)).astype(np.float32)


def _assert_same(a, b, where: str) -> None:
    """Bit-identical nested structures (dicts, tuples, arrays, scalars, None)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {set(a) ^ set(b)}"
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert b.shape == a.shape, where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif a is None:
        assert b is None, where
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)


def test_make_vec_builds_the_threaded_batch_with_batched_spaces():
    venv = gym.make_vec("ufsmm_sim/Push-v0", num_envs=3)
    try:
        assert isinstance(venv, PushVectorEnv)
        single = gym.make("ufsmm_sim/Push-v0")
        assert venv.single_observation_space == single.observation_space
        assert venv.single_action_space == single.action_space
        assert venv.observation_space["observation"].shape == (3, 17)
        assert venv.observation_space["desired_goal"].shape == (3, 2)
        assert venv.action_space.shape == (3, 2)
        assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert venv.max_episode_steps == 300  # the id's registration
        obs, _ = venv.reset(seed=1)
        assert venv.observation_space.contains(obs)
        single.close()
    finally:
        venv.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_id_has_its_batched_env(env_id):
    """Each registered id's vector entry point batches that id's own env class, with the
    id's episode length."""
    spec = gym.spec(env_id)
    venv = gym.make_vec(env_id, num_envs=2, num_threads=2)
    try:
        single_cls = load_env_creator(spec.entry_point)
        assert all(type(e) is single_cls for e in venv.envs)
        assert venv.max_episode_steps == spec.max_episode_steps
        assert venv.num_threads == 2
    finally:
        venv.close()


@pytest.mark.parametrize(
    ("parallel", "threads", "kwargs"),
    [
        ("physics", 2, {}),
        pytest.param("step", 3, {}, marks=pytest.mark.slow),
        pytest.param("physics", 2, {"action_type": "currents"}, marks=pytest.mark.slow),
    ],
)
def test_batch_is_bit_identical_to_single_envs(parallel, threads, kwargs):
    rng = np.random.default_rng(18_2)
    n, steps = 4, 25
    seeds = [int(s) for s in rng.integers(0, 2**31, n)]
    singles = [gym.make("ufsmm_sim/Push-v0", **kwargs) for _ in range(n)]
    venv = PushVectorEnv(n, num_threads=threads, parallel=parallel, **kwargs)
    try:
        obs, _ = venv.reset(seed=seeds)
        for i, env in enumerate(singles):
            o, _ = env.reset(seed=seeds[i])
            for key in o:
                np.testing.assert_array_equal(obs[key][i], o[key])
        if kwargs.get("action_type") == "currents":
            acts = rng.uniform(-3.0, 3.0, (steps, n, 4)).astype(np.float32)
        else:
            acts = _actions(rng, n, steps)
        start_mm = obs["observation"][:, :2].copy()
        for t in range(steps):
            obs, rew, term, trunc, info = venv.step(acts[t])
            for i, env in enumerate(singles):
                o, r, te, tr, inf = env.step(acts[t, i])
                for key in o:
                    np.testing.assert_array_equal(obs[key][i], o[key], err_msg=f"t={t} env {i}")
                assert rew[i] == r and term[i] == te and trunc[i] == tr
                for key in ("currents_A", "true_force_uN", "t_s"):
                    np.testing.assert_array_equal(info[key][i], inf[key])
        # the comparison covered real motion (every robot moved > 10 um), not robots at rest
        moved_mm = np.linalg.norm(obs["observation"][:, :2] - start_mm, axis=1)
        assert np.all(moved_mm > 0.01), moved_mm
        assert venv.envs[0].sim.state().t_s == pytest.approx(steps * 0.025)
    finally:
        venv.close()
        for env in singles:
            env.close()


@pytest.mark.parametrize("parallel", ["threads", "processes"])
@pytest.mark.parametrize("mode", ["NextStep", pytest.param("SameStep", marks=pytest.mark.slow)])
def test_autoreset_and_infos_match_gymnasium_sync_vector_env(mode, parallel):
    """Against Gymnasium's SyncVectorEnv of the same single envs, over several episodes
    (truncated after 6 steps), in both autoreset modes: observations, rewards, flags and the
    whole info dict (masks, final_obs / final_info) bit-identical; for the batch from
    ``make_vec`` (2 worker threads) and for ``parallel="processes"`` (2 worker processes,
    shares of 2 envs and 1, their infos merged)."""
    rng = np.random.default_rng(182)
    n, steps = 3, 15
    ref = gym.make_vec(
        "ufsmm_sim/Push-v0",
        num_envs=n,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode(mode)},
        max_episode_steps=6,
    )
    if parallel == "threads":
        venv = gym.make_vec(
            "ufsmm_sim/Push-v0", num_envs=n, max_episode_steps=6, autoreset_mode=mode
        )
    else:
        venv = PushVectorEnv(
            n, parallel="processes", num_processes=2, max_episode_steps=6, autoreset_mode=mode
        )
    try:
        assert isinstance(venv, PushVectorEnv)
        if parallel == "threads":
            assert venv.num_threads == 2
        else:
            assert venv.num_processes == 2 and [len(s) for s in venv._shares] == [2, 1]
        seed = int(rng.integers(0, 2**31))
        _assert_same(venv.reset(seed=seed), ref.reset(seed=seed), "reset")
        acts = _actions(rng, n, steps)
        resets = 0
        for t in range(steps):
            got = venv.step(acts[t])
            want = ref.step(acts[t])
            _assert_same(got, want, f"step {t}")
            resets += int(np.sum(got[3]))
        assert resets >= 2 * n  # the episodes really ended and restarted
    finally:
        venv.close()
        ref.close()


def test_same_seed_same_batch_and_partial_reset():
    rng = np.random.default_rng(7)
    acts = _actions(rng, 2, 8)
    runs = []
    for threads in (1, 2):
        venv = PushVectorEnv(2, num_threads=threads)
        out = [venv.reset(seed=5)[0]["observation"]]
        for a in acts:
            out.append(venv.step(a)[0]["observation"])
        # reset only env 1: env 0 keeps its state, env 1 starts the seed's episode again
        obs, info = venv.reset(seed=[None, 6], options={"reset_mask": np.array([False, True])})
        np.testing.assert_array_equal(obs["observation"][0], out[-1][0])
        np.testing.assert_array_equal(obs["observation"][1], out[0][1])
        assert list(info["_t_s"]) == [False, True]
        runs.append(np.array(out))
        venv.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][0, 0], runs[0][0, 1])  # seeds 5 and 6 differ


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="num_envs"):
        PushVectorEnv(0)
    with pytest.raises(ValueError, match="env_class"):
        MicroPushVectorEnv(2)
    with pytest.raises(ValueError, match="autoreset_mode"):
        PushVectorEnv(1, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="parallel"):
        PushVectorEnv(1, parallel="gpu")
    venv = PushVectorEnv(2, max_episode_steps=1, autoreset_mode=AutoresetMode.DISABLED)
    try:
        with pytest.raises(RuntimeError, match="reset"):
            venv.step(np.zeros((2, 2), np.float32))
        venv.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            venv.step(np.zeros((3, 2), np.float32))
        with pytest.raises(ValueError, match="finite"):
            venv.step(np.full((2, 2), np.nan, np.float32))
        venv.reset(seed=0)
        _, _, _, trunc, _ = venv.step(np.zeros((2, 2), np.float32))
        assert trunc.all()
        with pytest.raises(RuntimeError, match="disabled"):
            venv.step(np.zeros((2, 2), np.float32))
    finally:
        venv.close()
    with pytest.raises(RuntimeError, match="closed"):
        venv.reset()
    # camera-based batches step in the calling thread (a GL context belongs to its thread)
    vis = PushVectorEnv(2, num_threads=2, force_source="vision")
    assert vis.num_threads == 1 and vis._pool is None
    vis.close()


def test_a_worker_failure_surfaces_in_the_caller():
    """An error in one env's physics (e.g. a diverged simulation) reaches ``step``'s caller;
    the other workers' envs finish their step first."""
    venv = PushVectorEnv(4, num_threads=2)
    try:
        venv.reset(seed=0)

        def diverged() -> None:
            raise FloatingPointError("simulation diverged")

        venv.envs[3].loop.advance = diverged
        with pytest.raises(FloatingPointError, match="diverged"):
            venv.step(np.zeros((4, 2), np.float32))
        assert venv.envs[0].sim.state().t_s == pytest.approx(0.025)
    finally:
        venv.close()


@pytest.mark.slow
def test_worker_processes_partial_reset_attributes_and_failures():
    """A reset mask that leaves one worker's share untouched (that worker is not asked),
    attributes set and read across the workers, and a worker's exception raised in the
    caller with the worker's traceback attached, the batch still usable afterwards."""
    rng = np.random.default_rng(71)
    acts = _actions(rng, 4, 5)
    ref = PushVectorEnv(4, num_threads=1)
    venv = PushVectorEnv(4, parallel="processes", num_processes=2)
    try:
        for v in (ref, venv):
            v.reset(seed=11)
            for a in acts:
                v.step(a)
        mask = np.array([False, False, True, False])
        want = ref.reset(seed=[None, None, 40, None], options={"reset_mask": mask})
        got = venv.reset(seed=[None, None, 40, None], options={"reset_mask": mask})
        _assert_same(got, want, "masked reset")
        venv.set_attr("tag", ["a", "b", "c", "d"])
        assert venv.get_attr("tag") == ("a", "b", "c", "d")
        with pytest.raises(AttributeError, match="no_such_method") as err:
            venv.call("no_such_method")
        assert any("worker process" in note for note in err.value.__notes__)
        _assert_same(venv.step(acts[0]), ref.step(acts[0]), "step after the failure")
    finally:
        venv.close()
        ref.close()
    with pytest.raises(RuntimeError, match="closed"):
        venv.step(acts[0])
    with pytest.raises(ValueError, match="num_processes"):
        PushVectorEnv(2, parallel="processes", num_processes=0)
