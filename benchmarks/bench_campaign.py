"""Campaign throughput: runs per hour on the local process pool vs one process, and the
per-run wall / simulated time.

The same generated layouts (by default one seed of every kind) run once inline (one process,
``workers=1``) and once on the pool (``workers`` = all cores); runs per hour count the whole
run including drawing its layout. The pool-to-single ratio should approach the core count on
an idle machine; on a shared one, other jobs take cores (the load average before and after
is in the results file). Wall / sim is per run (the scenario itself, without drawing the
layout), median over the single-process runs.

    env PYTHONPATH=. python benchmarks/bench_campaign.py [--seeds 0:1] [--kinds all]

Prints a table and writes benchmarks/results/campaign.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from ufsmm_sim.campaign import machine_line, parse_kinds, parse_seeds, run_campaign
from ufsmm_sim.parallel import available_cores

OUT = Path(__file__).resolve().parent / "results" / "campaign.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default="all")
    ap.add_argument("--seeds", default="0:1")
    ap.add_argument("--workers", type=int, default=None, help="pool size (default: all cores)")
    args = ap.parse_args()
    kinds, seeds = parse_kinds(args.kinds), parse_seeds(args.seeds)
    n = len(kinds) * len(seeds)
    cores = args.workers or available_cores()
    load0 = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        single = run_campaign(kinds, seeds, Path(tmp) / "single", workers=1)
        pool = run_campaign(kinds, seeds, Path(tmp) / "pool", workers=cores)
    load1 = os.getloadavg()
    ratios = [
        r["wall_time_s"] / r["sim_time_s"]
        for r in single["runs"]
        if r["sim_time_s"] and r["wall_time_s"]
    ]
    same = [
        {k: v for k, v in a.items() if k != "wall_time_s"}
        == {k: v for k, v in b.items() if k != "wall_time_s"}
        for a, b in zip(single["runs"], pool["runs"], strict=True)
    ]
    rows.append(("one process (inline)", 1, single["wall_time_s"], single["runs_per_hour"]))
    rows.append((f"process pool x {cores}", cores, pool["wall_time_s"], pool["runs_per_hour"]))
    speedup = pool["runs_per_hour"] / single["runs_per_hour"]
    head = "| engine | workers | wall (s) | runs/hour |\n|---|---|---|---|"
    lines = [head] + [f"| {a} | {b} | {c:.0f} | {d:.1f} |" for a, b, c, d in rows]
    table = "\n".join(lines)
    sim = [r["sim_time_s"] for r in single["runs"] if r["sim_time_s"]]
    text = f"""# Campaign throughput

`env PYTHONPATH=. python benchmarks/bench_campaign.py --kinds {args.kinds} --seeds {args.seeds}`:
{n} generated layouts ({", ".join(kinds)}; seeds {seeds[0]}-{seeds[-1]}), each run once in one
process and once on the pool; {machine_line()}. Load average (1, 5, 15 min) before:
{load0[0]:.1f}, {load0[1]:.1f}, {load0[2]:.1f}; after: {load1[0]:.1f}, {load1[1]:.1f}, {load1[2]:.1f}.

{table}

- Pool / one process: **{speedup:.2f}x** on {cores} workers (ideal: {cores}x on idle cores).
- Per run, wall / simulated time (the scenario, one process): median **{statistics.median(ratios):.2f}**
  (range {min(ratios):.2f}-{max(ratios):.2f}); simulated time per run: median {statistics.median(sim):.1f} s.
- The pool and the single process gave the same records for {sum(same)}/{len(same)} runs
  (wall time aside).
"""
    print(text)
    OUT.write_text(text)


if __name__ == "__main__":
    main()
