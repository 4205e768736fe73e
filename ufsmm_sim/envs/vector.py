"""Batched push environments: a Gymnasium :class:`~gymnasium.vector.VectorEnv` stepping N twins
in native threads or in worker processes.

``gymnasium.make_vec("ufsmm_sim/Push-v0", num_envs=N)`` (the ids' ``vector_entry_point``) or
``PushVectorEnv(N)`` builds one: N independent copies of the single env (each its own
``MjModel``/``MjData``, actuator and random generator) stepped by a pool of ``num_threads``
worker threads (default: the CPUs this process may use, at most N). Each worker runs whole
control steps of its contiguous share of the envs (allocation, ``loop.advance``, sensing).
The compiled held-magnetics loop (:mod:`ufsmm_sim.hold_loop`: ``mj_step`` and the
magnetics) runs without the GIL, so one worker's physics overlaps another's Python
(allocation, the hold bookkeeping, the observation); the Python parts still take turns on the
GIL, so the gain over a serial loop is bounded by the native share of a step
(benchmarks/results/vector_env.md measures it). ``parallel="processes"`` puts contiguous
shares of the envs into ``num_processes`` worker processes instead
(:mod:`ufsmm_sim.envs.workers`: one message per worker per step, no shared GIL), the same
envs with the same seeds and actions, so the same bit-identical batch.

Why whole steps per env rather than one ``mujoco.rollout`` over all N: the magnetics are held
over an *adaptive* number of physics steps per robot (:mod:`ufsmm_sim.sim`: the hold length
follows the robot's speed, and a hold that broke the pose bound is undone and redone
shorter), so N robots do not share hold windows; stepping them in lock-step would change
every trajectory. Stepping each twin with its own code keeps the batch *bit-identical* to N
single envs given the same seeds and actions (tests/test_vector_env.py), whatever the thread
count or scheduling: the envs share only read-mostly data (the process-wide field map, whose
lazily built blocks are deterministic).

Semantics (as :class:`gymnasium.vector.SyncVectorEnv` of the installed Gymnasium):

* spaces: ``single_observation_space`` / ``single_action_space`` are the single env's;
  ``observation_space`` / ``action_space`` their batched forms (leading axis N).
* ``reset(seed=s)`` seeds env i with ``s + i`` (a list of N seeds: one each; None: fresh
  entropy); ``options`` go to every env; ``options["reset_mask"]`` (bool (N,)) resets only
  those envs.
* autoreset: ``autoreset_mode`` ``NEXT_STEP`` (default), ``SAME_STEP`` (``final_obs`` /
  ``final_info`` in ``info``) or ``DISABLED``; ``metadata["autoreset_mode"]`` says which.
* truncation after ``max_episode_steps`` (default: the id's registration), as ``TimeLimit``.
* ``info``: the single envs' info dicts batched by :meth:`VectorEnv._add_info` (``key`` and
  its mask ``_key``).

Vision (``force_source="vision"``) and rendering use an OpenGL context, which belongs to the
thread that made it: such batches step in the calling thread (``num_threads`` is 1).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, wait
from copy import deepcopy
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from ufsmm_sim.envs.core import MicroPushEnv
from ufsmm_sim.envs.workers import WorkerPool, merge_infos

#: the ``parallel`` modes of :class:`MicroPushVectorEnv`
PARALLEL = ("physics", "step", "processes")


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class MicroPushVectorEnv(VectorEnv):
    """N copies of a push environment stepped in worker threads (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of twins N (>= 1).
    env_class : type of MicroPushEnv
        The single environment (subclasses fix it: :class:`PushVectorEnv`, ...).
    max_episode_steps : int or None
        Truncation length; None: the registered one of ``env_class`` (none if unregistered).
    num_threads : int or None
        Worker threads; None: the CPUs this process may use, capped at N. 1 steps in the
        calling thread.
    autoreset_mode : AutoresetMode or str
        ``"NextStep"`` (default), ``"SameStep"`` or ``"Disabled"``.
    copy : bool
        Return a copy of the batched observation (True) or the env's buffer.
    parallel : str
        What the workers run: ``"physics"`` (default; each env's actuation and sensing in the
        calling thread, only ``loop.advance``, the MuJoCo stepping with the held magnetics, in
        the worker threads), ``"step"`` (whole ``env.step`` calls in the worker threads) or
        ``"processes"`` (worker processes, each stepping its share of the envs serially:
        :mod:`ufsmm_sim.envs.workers`; the envs then live in the workers and :attr:`envs`
        is empty).
    num_processes : int or None
        Worker processes of ``parallel="processes"``; None: the CPUs this process may use,
        capped at N. Ignored otherwise.
    **env_kwargs
        Passed to every ``env_class(**env_kwargs)`` (e.g. ``action_type``, ``force_source``).
    """

    env_class: type[MicroPushEnv] | None = None

    def __init__(
        self,
        num_envs: int,
        *,
        env_class: type[MicroPushEnv] | None = None,
        max_episode_steps: int | None = None,
        num_threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        copy: bool = True,
        parallel: str = "physics",
        num_processes: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        cls = env_class or type(self).env_class
        if cls is None or not (isinstance(cls, type) and issubclass(cls, MicroPushEnv)):
            raise ValueError(f"env_class must be a MicroPushEnv subclass, got {cls!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if max_episode_steps is None:
            max_episode_steps = _registered_steps(cls)
        if max_episode_steps is not None and not (
            isinstance(max_episode_steps, (int, np.integer)) and max_episode_steps >= 1
        ):
            raise ValueError(
                f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}"
            )
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            allowed = [m.value for m in AutoresetMode]
            raise ValueError(
                f"autoreset_mode must be one of {allowed}, got {autoreset_mode!r}"
            ) from None
        if num_threads is not None and not (
            isinstance(num_threads, (int, np.integer)) and num_threads >= 1
        ):
            raise ValueError(f"num_threads must be an int >= 1 or None, got {num_threads!r}")
        if parallel not in PARALLEL:
            raise ValueError(f"parallel must be one of {PARALLEL}, got {parallel!r}")
        if num_processes is not None and not (
            isinstance(num_processes, (int, np.integer)) and num_processes >= 1
        ):
            raise ValueError(f"num_processes must be an int >= 1 or None, got {num_processes!r}")
        self.parallel = parallel
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.autoreset_mode = mode
        self.copy = bool(copy)
        self._workers: WorkerPool | None = None
        if parallel == "processes":
            procs = min(self.num_envs, _cpus()) if num_processes is None else int(num_processes)
            self.num_processes = min(procs, self.num_envs)
            self.num_threads = 1
            self._pool = None
            self.envs: list[MicroPushEnv] = []
            self._shares = list(np.array_split(np.arange(self.num_envs), self.num_processes))
            sub_kwargs = dict(
                env_kwargs,
                max_episode_steps=self.max_episode_steps,
                num_threads=1,
                autoreset_mode=mode,
                copy=False,
                parallel="physics",  # one thread: each env's step split as in a serial batch
            )
            self._workers = WorkerPool(self._shares, cls, sub_kwargs)
            first_info = self._workers.info
            self.render_mode = first_info["render_mode"]
            self.metadata = dict(first_info["metadata"], autoreset_mode=mode)
            self.single_observation_space = first_info["single_observation_space"]
            self.single_action_space = first_info["single_action_space"]
            self._share_spaces = [
                batch_space(self.single_observation_space, len(idx)) for idx in self._shares
            ]
            self._share_obs: list[Any] = [None] * len(self._shares)
        else:
            self.num_processes = 0
            self.envs = [cls(**env_kwargs) for _ in range(self.num_envs)]
            first = self.envs[0]
            self.render_mode = first.render_mode
            self.metadata = dict(first.metadata, autoreset_mode=mode)
            self.single_observation_space = first.observation_space
            self.single_action_space = first.action_space
            threads = min(self.num_envs, _cpus()) if num_threads is None else int(num_threads)
            if first.force_source == "vision" or first.render_mode is not None:
                threads = 1  # GL contexts belong to their thread
            self.num_threads = min(threads, self.num_envs)
            # contiguous shares, so each worker touches the same envs every step
            self._shares = list(np.array_split(np.arange(self.num_envs), self.num_threads))
            self._pool = (
                ThreadPoolExecutor(self.num_threads, thread_name_prefix="ufsmm-vec")
                if self.num_threads > 1
                else None
            )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs_buf = create_empty_array(self.single_observation_space, self.num_envs)
        self._env_obs: list[Any] = [None] * self.num_envs
        self._rewards = np.zeros(self.num_envs, dtype=np.float64)
        self._terminations = np.zeros(self.num_envs, dtype=np.bool_)
        self._truncations = np.zeros(self.num_envs, dtype=np.bool_)
        self._autoreset_envs = np.zeros(self.num_envs, dtype=np.bool_)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = True
        self.closed = False

    # ------------------------------------------------------------------------------ workers
    def _run(self, fn, items: list) -> list:
        """``[fn(i, item) for i, item in enumerate(items)]``, each worker taking its share."""
        out: list[Any] = [None] * self.num_envs

        def share(idx: np.ndarray) -> None:
            for i in idx:
                out[i] = fn(int(i), items[i])

        if self._pool is None:
            share(np.arange(self.num_envs))
        else:
            futures = [self._pool.submit(share, idx) for idx in self._shares]
            wait(futures)  # every worker done before a failure surfaces: no env mid-step
            for f in futures:
                f.result()  # re-raises a worker's exception here
        return out

    def _reset_one(self, i: int, seed: int | None, options: dict | None):
        self._elapsed[i] = 0
        return self.envs[i].reset(seed=seed, options=options)

    # ---------------------------------------------------------------------------- Gym API
    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ):
        """Reset every env (or those of ``options["reset_mask"]``); seeds as SyncVectorEnv."""
        self._check_open()
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(
                f"seed list must have num_envs = {self.num_envs} entries, got {len(seeds)}"
            )
        options = dict(options) if options is not None else None
        mask = np.ones(self.num_envs, dtype=np.bool_)
        masked = options is not None and "reset_mask" in options
        if masked:
            mask = options.pop("reset_mask")
            if not (
                isinstance(mask, np.ndarray)
                and mask.dtype == np.bool_
                and mask.shape == (self.num_envs,)
            ):
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},)"
                )
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one env")
            if self._needs_reset:
                raise ValueError("reset_mask needs a full reset first")
        if self._workers is not None:
            return self._reset_workers(seeds, options, mask, masked)
        items = [(seeds[i], options) if mask[i] else None for i in range(self.num_envs)]
        res = self._run(lambda i, it: None if it is None else self._reset_one(i, *it), items)
        infos: dict[str, Any] = {}
        for i, r in enumerate(res):
            if r is None:
                continue
            self._env_obs[i], info = r
            self._terminations[i] = self._truncations[i] = self._autoreset_envs[i] = False
            infos = self._add_info(infos, info, i)
        self._needs_reset = False
        return self._batched_obs(), infos

    def step(self, actions):
        """Step all N envs with ``actions`` (batched: leading axis N)."""
        self._check_open()
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        acts = np.asarray(actions)
        shape = (self.num_envs, *self.single_action_space.shape)
        if acts.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {acts.shape}")
        actions_list = list(iterate(self.action_space, acts))
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset_envs.any():
            done = np.flatnonzero(self._autoreset_envs).tolist()
            raise RuntimeError(
                f"autoreset is disabled and envs {done} are done: reset them "
                "(options={'reset_mask': ...}) before stepping"
            )
        if self._workers is not None:
            return self._step_workers(acts)
        autoreset = self._autoreset_envs.copy()

        def finish(i: int, out: tuple):
            obs, reward, term, trunc, info = out
            self._elapsed[i] += 1
            if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                trunc = True
            final = None
            if mode == AutoresetMode.SAME_STEP and (term or trunc):
                final = {"final_obs": obs, "final_info": info}
                obs, info = self._reset_one(i, None, None)
            return obs, reward, term, trunc, info, final

        def restart(i: int):
            obs, info = self._reset_one(i, None, None)
            return obs, 0.0, False, False, info, None

        if self.parallel == "step":

            def one(i: int, action):
                if mode == AutoresetMode.NEXT_STEP and autoreset[i]:
                    return restart(i)
                return finish(i, self.envs[i].step(action))

            results = self._run(one, actions_list)
        else:
            # actuation (Python) in this thread, the physics of all N in the workers, then
            # sensing here: the same three parts MicroPushEnv.step runs, in the same order per env
            restarting = autoreset if mode == AutoresetMode.NEXT_STEP else np.zeros_like(autoreset)
            pending = [
                None if restarting[i] else self.envs[i]._step_begin(actions_list[i])
                for i in range(self.num_envs)
            ]
            self._run(lambda i, p: None if p is None else self.envs[i].loop.advance(), pending)
            results = [
                restart(i) if p is None else finish(i, self.envs[i]._step_end(p))
                for i, p in enumerate(pending)
            ]

        infos: dict[str, Any] = {}
        for i, (obs, reward, term, trunc, info, final) in enumerate(results):
            self._env_obs[i] = obs
            self._rewards[i] = reward
            self._terminations[i] = term
            self._truncations[i] = trunc
            if final is not None:
                infos = self._add_info(infos, final, i)
            infos = self._add_info(infos, info, i)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            self._batched_obs(),
            self._rewards.copy(),
            self._terminations.copy(),
            self._truncations.copy(),
            infos,
        )

    def render(self) -> tuple[Any, ...]:
        """Each env's :meth:`MicroPushEnv.render` (None without ``render_mode``)."""
        if self._workers is not None:
            return self.call("render")
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call method ``name`` (or read attribute ``name``) of every env."""
        if self._workers is not None:
            parts = self._workers.request("call", [((name, *args), kwargs)] * len(self._shares))
            return tuple(x for part in parts for x in part)
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Attribute ``name`` of every env."""
        if self._workers is not None:
            parts = self._workers.request("get_attr", [((name,), {})] * len(self._shares))
            return tuple(x for part in parts for x in part)
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: list[Any] | tuple[Any, ...] | Any) -> None:
        """Set attribute ``name`` of every env (one value each, or one for all)."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"need {self.num_envs} values, got {len(values)}")
        if self._workers is not None:
            self._workers.request(
                "set_attr", [((name, [values[i] for i in idx]), {}) for idx in self._shares]
            )
            return
        for env, v in zip(self.envs, values, strict=True):
            setattr(env, name, v)

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the worker threads or processes and close every env (coils at zero)."""
        if self._workers is not None:
            self._workers.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for env in self.envs:
            env.close()

    # ---------------------------------------------------------------- worker processes
    def _reset_workers(self, seeds: list, options: dict | None, mask: np.ndarray, masked: bool):
        """:meth:`reset` of ``parallel="processes"``: each share with a selected env resets
        those envs (its seeds, and its part of the mask if the caller gave one)."""
        reqs: list[tuple[tuple, dict] | None] = []
        for idx in self._shares:
            if not mask[idx].any():
                reqs.append(None)
                continue
            opts = None if options is None else dict(options)
            if masked:
                opts = dict(opts or {}, reset_mask=mask[idx].copy())
            reqs.append(((), {"seed": [seeds[i] for i in idx], "options": opts}))
        answers = self._workers.request("reset", reqs)
        infos = []
        for k, ans in enumerate(answers):
            if ans is None:
                infos.append({})
                continue
            self._share_obs[k], info = ans
            infos.append(info)
        self._terminations[mask] = self._truncations[mask] = self._autoreset_envs[mask] = False
        self._needs_reset = False
        return self._merged_obs(), merge_infos(infos, [len(i) for i in self._shares])

    def _step_workers(self, acts: np.ndarray):
        """:meth:`step` of ``parallel="processes"``: each share steps its envs' actions."""
        answers = self._workers.request("step", [((acts[idx],), {}) for idx in self._shares])
        infos = []
        for k, (obs, rew, term, trunc, info) in enumerate(answers):
            idx = self._shares[k]
            self._share_obs[k] = obs
            self._rewards[idx], self._terminations[idx], self._truncations[idx] = rew, term, trunc
            infos.append(info)
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        return (
            self._merged_obs(),
            self._rewards.copy(),
            self._terminations.copy(),
            self._truncations.copy(),
            merge_infos(infos, [len(i) for i in self._shares]),
        )

    def _merged_obs(self):
        self._env_obs = [
            o
            for space, obs in zip(self._share_spaces, self._share_obs, strict=True)
            for o in iterate(space, obs)
        ]
        return self._batched_obs()

    # ------------------------------------------------------------------------------ helpers
    def _batched_obs(self):
        self._obs_buf = concatenate(self.single_observation_space, self._env_obs, self._obs_buf)
        return deepcopy(self._obs_buf) if self.copy else self._obs_buf

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError("the vector env is closed")


def _registered_steps(cls: type) -> int | None:
    from ufsmm_sim.envs import ENV_SPECS

    name = f"{cls.__module__}:{cls.__name__}"
    for entry, steps in ENV_SPECS.values():
        if entry == name:
            return steps
    return None


class PushVectorEnv(MicroPushVectorEnv):
    """``make_vec("ufsmm_sim/Push-v0", num_envs=N)``: N :class:`~ufsmm_sim.envs.push.PushEnv`."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        from ufsmm_sim.envs.push import PushEnv

        super().__init__(num_envs, env_class=PushEnv, **kwargs)


class ForceLimitedPushVectorEnv(MicroPushVectorEnv):
    """``make_vec("ufsmm_sim/ForceLimitedPush-v0", num_envs=N)``."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        from ufsmm_sim.envs.push import ForceLimitedPushEnv

        super().__init__(num_envs, env_class=ForceLimitedPushEnv, **kwargs)


class SquareAssemblyVectorEnv(MicroPushVectorEnv):
    """``make_vec("ufsmm_sim/SquareAssembly-v0", num_envs=N)``."""

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        from ufsmm_sim.envs.push import SquareAssemblyEnv

        super().__init__(num_envs, env_class=SquareAssemblyEnv, **kwargs)


__all__ = [
    "ForceLimitedPushVectorEnv",
    "MicroPushVectorEnv",
    "PushVectorEnv",
    "SquareAssemblyVectorEnv",
]
