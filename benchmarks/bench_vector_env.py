"""Throughput of the batched push env (ufsmm_sim.envs.vector) against the batch size N.

Prints a table and writes benchmarks/results/vector_env.md. For N = 1, 8, 64 twins of
``ufsmm_sim/Push-v0`` (truth, force action) it steps

* ``serial``: the vector env with one thread (its N envs one after the other),
* ``threads/physics``: 2 worker threads running the MuJoCo stepping (``loop.advance``) of
  the N envs, actuation and sensing in the calling thread (the default),
* ``threads/step``: 2 worker threads running whole ``env.step`` calls,
* ``processes``: 2 worker processes, each stepping its half of the envs serially
  (``parallel="processes"``, one message per worker per step),
* ``async``: Gymnasium's AsyncVectorEnv (one process per env; ``--async-max`` caps N),

and, in the same run, one single env (``gymnasium.make``) for the ratio. Every configuration
gets the same random actions (uniform in [-1, 1]^2, fixed seed) from the same seeds, so all
do identical physics (the batch is bit-identical to single envs). Repeats are interleaved
(each configuration once per round), medians quoted. Rates: env steps per second of wall
time (total, and per core of the 2 used), and env steps per CPU-second (all threads of this
process; for ``processes`` and ``async`` the worker processes' CPU time from /proc).

    PYTHONPATH=. python benchmarks/bench_vector_env.py [--steps 128] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import ufsmm_sim  # noqa: F401 - registers the envs
import ufsmm_sim.sim as sim_module
from ufsmm_sim.envs.vector import PushVectorEnv
from ufsmm_sim.machine import cpu_name, load_average

OUT = Path(__file__).resolve().parent / "results" / "vector_env.md"
ENV_ID = "ufsmm_sim/Push-v0"
CORES = 2  # the worker threads (and the machine's cores)


def _proc_cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of processes (Linux /proc; 0 where unreadable)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return total


class Runner:
    """One configuration: a batch (or the single env) and its next actions."""

    def __init__(self, name: str, n: int, make, actions: np.ndarray, pids=None) -> None:
        self.name, self.n = name, n
        self.env = make()
        self.actions = actions  # (T, n, 2)
        self.t = 0
        self.pids = pids(self.env) if pids is not None else []
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.single = n == 0
        self.env.reset(seed=0)

    def measure(self, env_steps: int) -> None:
        n = max(1, self.n)
        calls = max(1, env_steps // n)
        c0 = time.process_time() + _proc_cpu_s(self.pids)
        t0 = time.perf_counter()
        for _ in range(calls):
            a = self.actions[self.t % len(self.actions)]
            if self.single:
                _, _, term, trunc, _ = self.env.step(a[0])
                if term or trunc:
                    self.env.reset()
            else:
                self.env.step(a)
            self.t += 1
        wall = time.perf_counter() - t0
        cpu = time.process_time() + _proc_cpu_s(self.pids) - c0
        self.wall.append(calls * n / wall)
        self.cpu.append(calls * n / cpu if cpu > 0 else float("nan"))

    def close(self) -> None:
        self.env.close()


class _TimedHolds:
    """``ufsmm_sim.sim.run_holds`` timed (CPU time of this thread): the compiled held-magnetics
    loop (``mj_step`` and the magnetics, :mod:`ufsmm_sim.hold_loop`), which runs without the
    GIL: how much of a control step is native, GIL-free work."""

    def __init__(self, fn) -> None:
        self._fn = fn
        self.seconds = 0.0

    def __call__(self, *args, **kwargs):
        t = time.thread_time()
        try:
            return self._fn(*args, **kwargs)
        finally:
            self.seconds += time.thread_time() - t


def step_breakdown(actions: np.ndarray, steps: int) -> dict[str, float]:
    """Where a single env's control step goes (CPU time of this thread): the share inside
    ``mj_step`` (native, GIL-free), the actuation (current allocation), the physics advance
    (``mj_step`` plus the hold bookkeeping), holds per step and the allocator's fallbacks."""
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    for a in actions[:8, 0]:  # warm-up
        env.step(a)
    timed = _TimedHolds(sim_module.run_holds)
    sim_module.run_holds = timed
    alloc = env.actuator.allocator.stats
    calls0, fb0, holds0 = alloc["calls"], alloc["fallback"], env.sim.hold_stats["holds"]
    t_begin = t_adv = t_end = 0.0
    for i in range(steps):
        t0 = time.thread_time()
        pending = env._step_begin(actions[i % len(actions), 0])
        t1 = time.thread_time()
        env.loop.advance()
        t2 = time.thread_time()
        env._step_end(pending)
        t3 = time.thread_time()
        t_begin, t_adv, t_end = t_begin + t1 - t0, t_adv + t2 - t1, t_end + t3 - t2
    total = t_begin + t_adv + t_end
    out = {
        "step_ms": 1e3 * total / steps,
        "native": timed.seconds / total,
        "actuation": t_begin / total,
        "advance": t_adv / total,
        "holds": (env.sim.hold_stats["holds"] - holds0) / steps,
        "fallback": (alloc["fallback"] - fb0) / max(1, alloc["calls"] - calls0),
    }
    sim_module.run_holds = timed._fn
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=128, help="env steps per measurement")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--async-max", type=int, default=8, help="largest N run as AsyncVectorEnv")
    args = ap.parse_args()
    load_before = load_average()
    rng = np.random.default_rng(18)
    rows = []
    for n in args.sizes:
        acts = rng.uniform(-1.0, 1.0, (max(8, 4 * args.steps // n), n, 2)).astype(np.float32)
        runners = [
            Runner("single env (gymnasium.make)", 0, lambda: gym.make(ENV_ID), acts),
            Runner("serial (1 thread)", n, lambda n=n: PushVectorEnv(n, num_threads=1), acts),
            Runner(
                "threads/physics (2)",
                n,
                lambda n=n: PushVectorEnv(n, num_threads=CORES, parallel="physics"),
                acts,
            ),
            Runner(
                "threads/step (2)",
                n,
                lambda n=n: PushVectorEnv(n, num_threads=CORES, parallel="step"),
                acts,
            ),
        ]
        if n > 1:
            runners.append(
                Runner(
                    f"processes ({CORES})",
                    n,
                    lambda n=n: PushVectorEnv(n, num_processes=CORES, parallel="processes"),
                    acts,
                    pids=lambda env: [p.pid for p in env._workers._procs],
                )
            )
        if 1 < n <= args.async_max:
            runners.append(
                Runner(
                    f"async ({n} processes)",
                    n,
                    lambda n=n: gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="async"),
                    acts,
                    pids=lambda env: [p.pid for p in env.processes],
                )
            )
        # warm-up (field-map blocks, allocator warm starts): a whole measurement each, since
        # worker processes build their own field-map blocks, which the in-process runners
        # share with each other
        for r in runners:
            r.measure(args.steps)
            r.wall.clear()
            r.cpu.clear()
        for _ in range(args.repeats):
            for r in runners:
                r.measure(args.steps)
        single = statistics.median(runners[0].wall)
        for r in runners:
            wall, cpu = statistics.median(r.wall), statistics.median(r.cpu)
            rows.append((n, r.name, wall, wall / CORES, cpu, wall / single))
            print(f"N={n:3d} {r.name:30s} {wall:7.0f} steps/s  {cpu:6.0f} per CPU-s", flush=True)
        for r in runners:
            r.close()
    br = step_breakdown(rng.uniform(-1.0, 1.0, (64, 1, 2)).astype(np.float32), args.steps)
    share = br["native"]
    bound = 1.0 / (1.0 - share)
    print(
        f"GIL-free (compiled hold loop) share of a control step: {share:.1%}; "
        f"2-thread bound x{bound:.2f}"
    )
    lines = [
        "| N | configuration | steps/s (wall, total) | per core (/2) | steps per CPU-s "
        "| x single env |",
        "|--:|---|--:|--:|--:|--:|",
    ]
    for n, name, wall, per_core, cpu, ratio in rows:
        lines.append(f"| {n} | {name} | {wall:.0f} | {per_core:.0f} | {cpu:.0f} | {ratio:.2f} |")
    table = "\n".join(lines)
    print(table)
    head = (
        "# Batched push env: throughput against N\n\n"
        f"`python benchmarks/bench_vector_env.py --steps {args.steps} --repeats {args.repeats}`"
        f"; `{ENV_ID}` truth, force action, random actions uniform in [-1, 1]^2 (the same for "
        f"every configuration), medians of {args.repeats} interleaved measurements of "
        f"{args.steps} env steps. Machine: {cpu_name()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; load average {load_before} before, {load_average()} "
        "after (1, 5, 15 min; other jobs shared the machine).\n\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    share_line = (
        f"\nOne single env's control step, CPU time over {args.steps} steps of random actions "
        f"like the above: {br['step_ms']:.2f} ms; actuation (current allocation) "
        f"{br['actuation']:.0%}, physics advance {br['advance']:.0%} (of which inside the "
        f"compiled held-magnetics loop, `mj_step` included: **{share:.1%}** of the step), "
        f"sensing and observation the rest; {br['holds']:.1f} holds of the magnetics per "
        f"25 ms step; {br['fallback']:.0%} of the allocations fell back to the full solver. "
        "With all but the compiled loop's share holding the GIL, 2 threads can at best run "
        "one env's Python while the other is in that loop: at most "
        f"x{bound:.2f} (1 / (1 - share)) over one thread.\n"
    )
    OUT.write_text(head + table + "\n" + share_line + NOTES)
    print(f"wrote {OUT}")


NOTES = """
Columns: env steps per second of wall time for the whole batch, that divided by the 2 cores,
env steps per CPU-second (this process's threads; for `processes` and `async` the worker
processes' too),
and the wall rate over the single env's in the same run. "single env" rows repeat the
single-env rate measured beside each N.

## Reading it

- The batch is bit-identical to N single envs (tests/test_vector_env.py), so every row does
  the same physics and allocation work; only the scheduling differs.
- A control step is mostly Python (breakdown above): the allocation's glue around its
  compiled, GIL-free solve (`magnetics/allocation_kernel.py`), the hold bookkeeping between
  the compiled held-magnetics loop's calls (`hold_loop.py`: `mj_step` and the magnetics
  without the GIL) and the observation. Threads overlap only the compiled share with another
  env's Python, so two threads cannot come near 2x (bound above), and the GIL hand-over
  between threads costs some of it.
- `processes` (`PushVectorEnv(N, parallel="processes")`, `ufsmm_sim/envs/workers.py`): two
  worker processes, each with its half of the envs, one message each per batch step. They
  share no GIL and use both cores; the message's cost is spread over N / 2 env steps, so the
  gain grows with N. Gymnasium's `async` (one process per env) pays a message per env step,
  about a step's worth, and one process (and MuJoCo model) per env.
- Steps per CPU-second is the figure least disturbed by other jobs on the shared machine.
  At N = 1 the "threads" rows run one thread too (the pool is capped at N): their spread
  against the serial row is the run's measurement noise in the wall column.
"""


if __name__ == "__main__":
    main()
