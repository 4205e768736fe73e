"""Gymnasium environments of the twin (registered lazily when :mod:`ufsmm_sim` is imported).

=================================  ==============================  ===========  ==========
id                                 class                           robot        max steps
=================================  ==============================  ===========  ==========
``ufsmm_sim/Push-v0``              :class:`push.PushEnv`           2            300
``ufsmm_sim/ForceLimitedPush-v0``  :class:`push.ForceLimitedPushEnv`  2 (10 uN)  300
``ufsmm_sim/SquareAssembly-v0``    :class:`push.SquareAssemblyEnv`  3 (3 uN)    2400
=================================  ==============================  ===========  ==========

Each id also has a ``vector_entry_point``: ``gymnasium.make_vec(id, num_envs=N)`` builds the
batched env of :mod:`ufsmm_sim.envs.vector` (N twins stepped in native threads, bit-identical
to N single envs; ``vectorization_mode="sync"`` still gives Gymnasium's own SyncVectorEnv).

Registration uses entry-point strings, so importing this package imports neither MuJoCo nor
the environment modules; ``gymnasium.make`` does that on first use.
"""

from __future__ import annotations

ENV_SPECS: dict[str, tuple[str, int]] = {
    "ufsmm_sim/Push-v0": ("ufsmm_sim.envs.push:PushEnv", 300),
    "ufsmm_sim/ForceLimitedPush-v0": ("ufsmm_sim.envs.push:ForceLimitedPushEnv", 300),
    "ufsmm_sim/SquareAssembly-v0": ("ufsmm_sim.envs.push:SquareAssemblyEnv", 2400),
}
ENV_IDS = tuple(ENV_SPECS)
VECTOR_ENTRY_POINTS: dict[str, str] = {
    "ufsmm_sim/Push-v0": "ufsmm_sim.envs.vector:PushVectorEnv",
    "ufsmm_sim/ForceLimitedPush-v0": "ufsmm_sim.envs.vector:ForceLimitedPushVectorEnv",
    "ufsmm_sim/SquareAssembly-v0": "ufsmm_sim.envs.vector:SquareAssemblyVectorEnv",
}


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent)."""
    import gymnasium

    for env_id, (entry_point, steps) in ENV_SPECS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=VECTOR_ENTRY_POINTS[env_id],
            max_episode_steps=steps,
        )


def __getattr__(name: str):
    if name in ("PushEnv", "ForceLimitedPushEnv", "SquareAssemblyEnv", "RewardWeights"):
        from ufsmm_sim.envs import push

        return getattr(push, name)
    if name in (
        "MicroPushVectorEnv",
        "PushVectorEnv",
        "ForceLimitedPushVectorEnv",
        "SquareAssemblyVectorEnv",
    ):
        from ufsmm_sim.envs import vector

        return getattr(vector, name)
    raise AttributeError(name)
