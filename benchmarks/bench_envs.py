"""Env steps per second at 40 Hz control (one 25 ms step = 50 physics steps of 0.5 ms).

Prints a table and writes benchmarks/results/envs.md. Medians over repeats; single process
(pin it to one core with ``taskset -c 0`` for the headline number). Rows separate what limits
the rate: the bare physics (``SimBackend.step(0.025)``), the env with the coils off, the env
with the default force action (current allocation each step), raw currents, and vision.

    python benchmarks/bench_envs.py [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import importlib.util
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

- Targets (issue 6): >= 1000 steps/s with truth, >= 40 with vision. **Truth misses it.** One
  40 Hz step is 50 MuJoCo steps of 0.5 ms, each preceded by the Python magnetics update of
  `SimBackend._apply_magnetics`: the bare physics row is the ceiling for any env on this
  backend (~19x real time here), below 1000 steps/s before the env does anything.
- The default force action adds `allocate_currents` (one LM start, 10 iterations, ~1 ms) per
  step and roughly halves the rate; the currents action is close to the bare physics.
- Ways to 1000 (not done): move the per-step magnetics into C (an `mjcb_control`-free
  `xfrc_applied` update every few physics steps where the heading is settled), a 1 ms
  physics step where stable, and cache unit-force allocations per (pose bin, heading bin)
  scaled by sqrt(|F|) (force is quadratic in the currents below saturation).
- Vision (512 px ROI render + `ColorTracker` per step) meets its >= 40 target on this machine;
  the ROI render and the tracker each cost a few ms, the physics the rest. Tracked vs true force
  on a 16 uN wall push (robot 2): -3.3 % (tests/test_envs.py::test_vision_force_source).
- Not done yet: caching `allocate_currents` per (position bin, heading bin); the truth rows
  above still include one LM allocation per step.
- The machine was shared with other jobs; rerun on an idle core for headline numbers.
"""


def rate(fn, steps: int, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            fn()
        rates.append(steps / (time.perf_counter() - t))
    return statistics.median(rates)


def env_rate(env_id: str, action, steps: int, repeats: int, **kw) -> float:
    env = gym.make(env_id, **kw).unwrapped  # no TimeLimit: steady state
    env.reset(seed=0)
    a = np.asarray(action, dtype=np.float32)
    r = rate(lambda: env.step(a), steps, repeats)
    env.close()
    return r


def policy_rate(env_id: str, steps: int, repeats: int) -> float:
    env = gym.make(env_id)
    pol = ScriptedPushPolicy.for_env(env)
    state = {"obs": env.reset(seed=0)[0]}

    def one():
        obs, _, term, trunc, _ = env.step(pol(state["obs"]))
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()
        state["obs"] = obs

    r = rate(one, steps, repeats)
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
    rows += [
        ("Push-v0 truth, action 0 (coils off, no allocation)", env_rate(push, [0, 0], n, k)),
        ("Push-v0 truth, force action (allocation each step)", env_rate(push, [0.3, 0.2], n, k)),
        (
            "Push-v0 truth, currents action",
            env_rate(push, [0, 0, 0.5, 0], n, k, action_type="currents"),
        ),
        ("Push-v0 truth, scripted policy (incl. resets)", policy_rate(push, n, k)),
        (
            "SquareAssembly-v0 truth, force action",
            env_rate("ufsmm_sim/SquareAssembly-v0", [0.3, 0.2], n, k),
        ),
    ]
    if importlib.util.find_spec("ufsmm_sim.tracking.color") is not None:
        rows.append(
            (
                "Push-v0 vision, force action (512 px ROI render + tracker)",
                env_rate(push, [0.3, 0.2], max(20, n // 10), k, force_source="vision"),
            )
        )
    else:
        rows.append(("Push-v0 vision: ufsmm_sim.tracking.color not in this checkout", float("nan")))
    width = max(len(r[0]) for r in rows)
    lines = [
        f"| {'configuration':<{width}} | steps/s | x real time |",
        f"|{'-' * (width + 2)}|---------|-------------|",
    ]
    for name, r in rows:
        lines.append(f"| {name:<{width}} | {r:7.0f} | {r * 0.025:11.1f} |")
    table = "\n".join(lines)
    print(table)
    head = (
        "# Env steps per second (40 Hz control)\n\n"
        f"`python benchmarks/bench_envs.py --steps {n} --repeats {k}`; medians of {k} runs of "
        f"{n} steps, one process; {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}.\n\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(head + table + "\n" + NOTES)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
