"""Env steps per second at 40 Hz control (one 25 ms step = 50 physics steps of 0.5 ms).

Prints a table and writes benchmarks/results/envs.md. Medians over repeats; single process
(pin it to one core with ``taskset -c 0`` for the headline number). Rows separate what limits
the rate: the bare physics (``SimBackend.step(0.025)``), the env with the coils off, the env
with the default force action with the full allocation solver every step ("before") and
warm-started (the env preset), the scripted policy both ways, raw currents, and vision.

    PYTHONPATH=. python benchmarks/bench_envs.py [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import ufsmm_sim  # noqa: F401
from ufsmm_sim.control.push_policy import ScriptedPushPolicy

OUT = Path(__file__).resolve().parent / "results" / "envs.md"

NOTES = """
## What limits it

- Targets (issue 18): >= 1000 steps/s per core with state observations. One 40 Hz step is
  50 MuJoCo steps of 0.5 ms with the held magnetics; every env row steps episodes (a reset
  on termination or truncation), as a user would.
- The force action's current allocation is compiled (`magnetics/allocation_kernel.py`,
  Numba) and warm-started (`WarmAllocator`, `ActuationConfig.warm_start`): the same
  refinement from the last answer at the same end of the body, accepted only when force and
  alignment meet the request to 1e-4, else the full solver (tests/test_allocation_fast.py).
  The "full solver each step" rows run the same env with `allocate_currents` every step
  (also compiled); the ratios above are from interleaved repeats in one run.
- A constant force action is answered warm on every step: the allocation then costs less
  than the physics. Random force actions flip between the body's two ends and ask for up to
  20 uN, beyond the coils' reach at many poses: ~40 % of their requests take the full
  solver, and the robot turns up to 0.5 rad a step, so the held magnetics need ~37 holds per
  step (the heading bound, 2 mrad) against ~4 for a steady pull: their rate is set by the
  physics' hold count more than by the allocation.
- The scripted policy requests 20 uN on its approach, beyond the 8 A supply's reach at many
  poses (11-19 uN along the heading within 2.5 mm): those requests take the full solver.
- Batched: `gymnasium.make_vec(id, num_envs=N)` steps N twins in worker threads
  (`ufsmm_sim.envs.vector`, bit-identical to N single envs); its throughput against N is in
  benchmarks/results/vector_env.md (benchmarks/bench_vector_env.py).
- Vision (512 px ROI render + `ColorTracker` per step): the render and the tracker each cost
  a few ms. Tracked vs true force on a 16 uN wall push (robot 2): -3.3 %
  (tests/test_envs.py::test_vision_force_source).
- The machine is shared (load average in the machine line; 2 cores): on a loaded machine
  the wall rates drop, the CPU-time rates much less; ratios within one run are the
  comparison to quote.
"""


def paired_rates(fns, steps: int, repeats: int) -> list[tuple[float, float]]:
    """Medians of interleaved repeats (A, B, A, B, ...), so that a shared machine's load
    changes hit the configurations alike; the ratio is the comparison to quote. Each entry is
    (steps per wall second, steps per CPU second of this process)."""
    rates: list[list[tuple[float, float]]] = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t, c = time.perf_counter(), time.process_time()
            for _ in range(steps):
                fn()
            rates[i].append((steps / (time.perf_counter() - t), steps / (time.process_time() - c)))
    return [(statistics.median(w for w, _ in r), statistics.median(c for _, c in r)) for r in rates]


def _cold(env) -> None:
    """The env's allocation without the warm start (``allocate_currents`` every step, the
    preset's two starts and 10 iterations): the configuration before issue 18's warm start."""
    env.actuator.allocator = None


class _Stepper:
    """Steps one env through episodes as a user would: ``action(rng)`` each step, a reset on
    termination or truncation (the registered time limit), seeded."""

    def __init__(self, env, action, seed: int = 0) -> None:
        self.env, self.action = env, action
        self.rng = np.random.default_rng(seed)
        env.reset(seed=seed)

    def __call__(self) -> None:
        _, _, term, trunc, _ = self.env.step(self.action(self.rng))
        if term or trunc:
            self.env.reset()


def _constant(a):
    a = np.asarray(a, dtype=np.float32)
    return lambda rng: a


def _uniform(rng) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, 2).astype(np.float32)


def warm_vs_cold(env_id: str, action, steps: int, repeats: int) -> tuple:
    """(cold, warm steps/s, fraction of warm answers) for force actions ``action(rng)``."""
    envs = [gym.make(env_id) for _ in range(2)]
    _cold(envs[0].unwrapped)
    fns = [_Stepper(env, action) for env in envs]
    cold, warm = paired_rates(fns, steps, repeats)
    st = envs[1].unwrapped.actuator.allocator.stats
    for env in envs:
        env.close()
    return cold, warm, st["warm"] / max(1, st["calls"])


def policy_warm_vs_cold(env_id: str, steps: int, repeats: int) -> tuple:
    """(cold, warm steps/s, fraction of warm answers) for the scripted policy with resets."""
    envs = [gym.make(env_id) for _ in range(2)]
    _cold(envs[0].unwrapped)
    fns = []
    for env in envs:
        pol = ScriptedPushPolicy.for_env(env)
        state = {"obs": env.reset(seed=0)[0]}

        def one(env=env, pol=pol, state=state):
            obs, _, term, trunc, _ = env.step(pol(state["obs"]))
            if term or trunc:
                obs, _ = env.reset()
                pol.reset()
            state["obs"] = obs

        fns.append(one)
    cold, warm = paired_rates(fns, steps, repeats)
    st = envs[1].unwrapped.actuator.allocator.stats
    for env in envs:
        env.close()
    return cold, warm, st["warm"] / max(1, st["calls"])


def rate(fn, steps: int, repeats: int) -> tuple[float, float]:
    """(steps per wall second, per CPU second), medians over repeats."""
    return paired_rates([fn], steps, repeats)[0]


def env_rate(env_id: str, action, steps: int, repeats: int, **kw) -> tuple[float, float]:
    """Steps/s of an env stepped through episodes with a constant action."""
    env = gym.make(env_id, **kw)
    r = rate(_Stepper(env, _constant(action)), steps, repeats)
    env.close()
    return r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    n, k = args.steps, args.repeats
    from ufsmm_sim.sim import SimBackend

    sim = SimBackend(robot=2)
    sim.reset()
    sim.set_currents([0.0, 0.0, 0.5, 0.0])
    rows = [
        ("bare physics: SimBackend.step(0.025), 50 x 0.5 ms", rate(lambda: sim.step(0.025), n, k))
    ]
    sim.close()
    push = "ufsmm_sim/Push-v0"
    f_cold, f_warm, f_frac = warm_vs_cold(push, _constant([0.3, 0.2]), n, k)
    r_cold, r_warm, r_frac = warm_vs_cold(push, _uniform, n, k)
    p_cold, p_warm, p_frac = policy_warm_vs_cold(push, n, k)
    rows += [
        ("Push-v0 truth, action 0 (coils off, no allocation)", env_rate(push, [0, 0], n, k)),
        (
            "Push-v0 truth, currents action",
            env_rate(push, [0, 0, 0.5, 0], n, k, action_type="currents"),
        ),
        ("Push-v0 truth, force action, full solver each step", f_cold),
        (f"Push-v0 truth, force action, warm-started ({f_frac:.0%} warm)", f_warm),
        ("Push-v0 truth, random force actions, full solver each step", r_cold),
        (f"Push-v0 truth, random force actions, warm-started ({r_frac:.0%} warm)", r_warm),
        ("Push-v0 truth, scripted policy, full solver", p_cold),
        (f"Push-v0 truth, scripted policy, warm-started ({p_frac:.0%} warm)", p_warm),
        (
            "SquareAssembly-v0 truth, force action (warm-started)",
            env_rate("ufsmm_sim/SquareAssembly-v0", [0.3, 0.2], n, k),
        ),
    ]
    ratios = (
        f"Warm start / full solver, interleaved repeats in this run: force action "
        f"x{f_warm[0] / f_cold[0]:.2f}, random force actions x{r_warm[0] / r_cold[0]:.2f}, "
        f"scripted policy x{p_warm[0] / p_cold[0]:.2f} (wall).\n"
    )
    if importlib.util.find_spec("ufsmm_sim.tracking.color") is not None:
        rows.append(
            (
                "Push-v0 vision, force action (512 px ROI render + tracker)",
                env_rate(push, [0.3, 0.2], max(20, n // 10), k, force_source="vision"),
            )
        )
    else:
        nan = float("nan")
        rows.append(("Push-v0 vision: ufsmm_sim.tracking.color not in this checkout", (nan, nan)))
    width = max(len(r[0]) for r in rows)
    lines = [
        f"| {'configuration':<{width}} | steps/s | steps/CPU s | x real time |",
        f"|{'-' * (width + 2)}|---------|-------------|-------------|",
    ]
    for name, (r, c) in rows:
        lines.append(f"| {name:<{width}} | {r:7.0f} | {c:11.0f} | {r * 0.025:11.1f} |")
    table = "\n".join(lines)
    print(table)
    print(ratios)
    load = os.getloadavg()
    head = (
        "# Env steps per second (40 Hz control)\n\n"
        f"`python benchmarks/bench_envs.py --steps {n} --repeats {k}`; medians of {k} runs of "
        f"{n} steps, one process; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, load average "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) at the end.\n\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(head + table + "\n\n" + ratios + NOTES)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
