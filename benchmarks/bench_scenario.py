"""The main job's speed: `ufsmm-sim scenario scenarios/square_assembly.yaml` (issue 18 item 5:
the loop in at most half its simulated time on a quiet machine), for this tree and a baseline
revision, measured in one run.

Each run is the README's command in a subprocess (``python -m ufsmm_sim.cli scenario FILE
--out TMP`` with the tree first on ``PYTHONPATH``); its ``summary.json`` gives the loop's wall
time and the simulated time, and the subprocess's resource usage its CPU time (the scenario
process and its ffmpeg encoder, ``RUSAGE_CHILDREN``): on a loaded machine the wall clock also
counts other jobs' time slices, the CPU time does not (but the encoder's CPU runs beside the
loop on a second core, so CPU time can exceed the wall time). Baseline and current alternate
run by run so both see the same load; each tree first runs once unmeasured (the current tree
compiles its Numba kernels on that run; its wall time is reported as the cold start). The
baseline (``--baseline``, default the commit before issue 18's compiled allocation) is
exported with ``git archive``.

    env PYTHONPATH=. python benchmarks/bench_scenario.py [--repeats 3] [--baseline REV]

Prints a table and writes benchmarks/results/scenario.md (with the machine line).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_scene import export

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "results" / "scenario.md"
SCENARIO = REPO / "scenarios" / "square_assembly.yaml"
BASELINE = "28e8f65"  # main before the compiled allocation (issue 18, this session)


def run_once(tree: Path, scratch: Path, nb_cache: Path) -> dict:
    """One scenario run from ``tree``: loop wall and simulated time, process CPU time."""
    out = scratch / f"run-{time.monotonic_ns()}"
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(nb_cache))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "ufsmm_sim.cli", "scenario", str(SCENARIO), "--out", str(out)],
        env=env,
        cwd=scratch,
        capture_output=True,
        text=True,
        check=False,
    )
    whole = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"scenario in {tree} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    shutil.rmtree(out, ignore_errors=True)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "loop_wall_s": float(summary["wall_time_s"]),
        "sim_s": float(summary["sim_time_s"]),
        "command_wall_s": whole,
        "cpu_s": cpu,
        "success": bool(summary["success"]),
    }


def med(vals: list[float], digits: int = 2) -> str:
    return f"{statistics.median(vals):.{digits}f} ({min(vals):.{digits}f}-{max(vals):.{digits}f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare with")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    from ufsmm_sim.machine import cpu_name, load_average

    load0 = load_average()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "baseline"
        base.mkdir()
        trees = {"baseline": export(args.baseline, base), "current": REPO}
        caches = {name: tmp / f"numba-{name}" for name in trees}
        scratch = tmp / "runs"
        scratch.mkdir()
        cold = {name: run_once(tree, scratch, caches[name]) for name, tree in trees.items()}
        res: dict[str, list[dict]] = {name: [] for name in trees}
        for _ in range(args.repeats):
            for name, tree in trees.items():
                res[name].append(run_once(tree, scratch, caches[name]))
    lines = [
        "| tree | loop wall (s) | simulated (s) | loop wall / simulated | CPU (s) | "
        "CPU / simulated | whole command wall (s) | cold first run, loop wall (s) | success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in res.items():
        lines.append(
            f"| {name} | {med([r['loop_wall_s'] for r in runs])} | "
            f"{statistics.median(r['sim_s'] for r in runs):.1f} | "
            f"{med([r['loop_wall_s'] / r['sim_s'] for r in runs])} | "
            f"{med([r['cpu_s'] for r in runs], 1)} | "
            f"{med([r['cpu_s'] / r['sim_s'] for r in runs])} | "
            f"{med([r['command_wall_s'] for r in runs], 1)} | {cold[name]['loop_wall_s']:.1f} | "
            f"{sum(r['success'] for r in runs)}/{len(runs)} |"
        )
    ratio = statistics.median(r["loop_wall_s"] for r in res["current"]) / statistics.median(
        r["loop_wall_s"] for r in res["baseline"]
    )
    table = "\n".join(lines)
    summary = (
        f"Current / baseline loop wall time (medians, this run): {ratio:.2f}. "
        "Target (issue 18): loop wall <= 0.5 x simulated time on a quiet machine."
    )
    print(table)
    print(summary)
    head = (
        "# Main job speed: square assembly\n\n"
        f"`env PYTHONPATH=. python benchmarks/bench_scenario.py --repeats {args.repeats}`; "
        f"medians (min-max) of {args.repeats} runs per tree, alternating; baseline = "
        f"`{args.baseline}`.\n\nMachine: {cpu_name()}, {os.cpu_count()} cores, Python "
        f"{sys.version.split()[0]}; load average {load0} at the start, {load_average()} at "
        "the end (1, 5, 15 min).\n\n"
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(head + table + "\n\n" + summary + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
