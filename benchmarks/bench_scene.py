"""Physics cost against scene size: real-time factor and contacts per step with 1, 4, 8 and 16
parts, for this tree and a baseline revision, measured in one run.

Scene (robot 2, +y coil at 1.5 A, heading 0 so the probe faces the coil, 0.5 ms rig step):
the robot pushes a column of min(N, 4) 150 um SU-8 squares (10 um gaps) into a fixed wall,
as in ``bench_physics.py``; the other N - 4 parts lie in a 4-wide grid (20 um gaps) beside
the path, at rest (they cost bodies, broad phase and, in a model with floor contacts, their
floor contacts). Per size: the real-time factor of ``SimBackend.step`` in 25 ms chunks, the
real-time factor of a bare ``mujoco.mj_step`` loop on the same pushing state with the
applied wrench held (the physics alone, whatever the magnetics cost), each from wall time
and from the process's CPU time (``time.process_time``: on a loaded machine the wall clock
also counts other jobs' time slices), and the mean number of contacts per step, split into
floor contacts and the rest.

The baseline (``--baseline``, default the commit this branch started from) is exported with
``git archive`` into a temporary folder and measured by this same script in a subprocess with
that tree first on ``PYTHONPATH``; baseline and current alternate repeat by repeat so both
see the same load. Medians (min-max) of ``--repeats`` episodes of ``--seconds`` each. Pin one
core for the headline numbers:

    taskset -c 0 env PYTHONPATH=. python benchmarks/bench_scene.py [--seconds 1] [--repeats 3]

Prints a table and writes benchmarks/results/scene.md (with the machine line).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "results" / "scene.md"
SIZES = (1, 4, 8, 16)
ROBOT = 2
CURRENTS = [0.0, 0.0, 1.5, 0.0]
CHUNK_S = 0.025
PART = 150e-6
GAP = 10e-6
ROW_Y0 = 0.9e-3
WALL_Y = ROW_Y0 + 3 * (PART + GAP) + PART / 2 + GAP + 50e-6
BASELINE = "568a139"  # main at the start of this work (issue 16 merged)


def scene(n: int):
    from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec

    parts = [
        PartSpec(f"p{i}", "square", (PART,), (0.0, ROW_Y0 + i * (PART + GAP), 0.0))
        for i in range(min(n, 4))
    ]
    pitch = PART + 20e-6
    for k in range(n - 4):  # at rest beside the path, 1 mm to the robot's right
        r, c = divmod(k, 4)
        parts.append(
            PartSpec(f"q{k}", "square", (PART,), (1.0e-3 + c * pitch, 0.2e-3 + r * pitch, 0.0))
        )
    wall = ObstacleSpec("wall", (1e-3, 100e-6), (0.0, WALL_Y, 0.0))
    return SceneSpec(parts=tuple(parts), obstacles=(wall,))


def worker(n: int, seconds: float) -> dict:
    """One episode with ``n`` parts in this process's ufsmm_sim (current or baseline)."""
    import mujoco
    import numpy as np

    from ufsmm_sim.sim import SimBackend

    sim = SimBackend(robot=ROBOT, scene=scene(n))
    m, d = sim.model, sim.data
    floor = {i for i in range(m.ngeom) if m.geom(i).name == "floor"}
    sim.reset(pose=(0.0, -0.3e-3, 0.0))
    sim.set_currents(CURRENTS)
    sim.step(0.1)  # warm-up: into contact
    chunks = round(seconds / CHUNK_S)
    wall = cpu = 0.0
    ncon, nfloor = [], []
    for _ in range(chunks):
        t, c = time.perf_counter(), time.process_time()
        sim.step(CHUNK_S)
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        ncon.append(d.ncon)
        nfloor.append(
            sum(1 for i in range(d.ncon) if {d.contact[i].geom1, d.contact[i].geom2} & floor)
        )

    def kind(g: int) -> str:
        name = m.geom(g).name
        if name == "floor":
            return "floor"
        if name.startswith(("obstacle_", "dish_wall")):
            return "wall"
        body = m.body(m.geom_bodyid[g]).name
        return "part" if body.startswith("part_") else body

    kinds = {
        "-".join(sorted((kind(d.contact[i].geom1), kind(d.contact[i].geom2))))
        for i in range(d.ncon)
    }
    # the physics alone: mj_step on the pushing state with the applied wrench held
    steps = round(seconds / m.opt.timestep)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    t_mj, c_mj = time.perf_counter() - t, time.process_time() - c
    st = sim.state()
    out = {
        "rtf": chunks * CHUNK_S / wall,
        "rtf_cpu": chunks * CHUNK_S / cpu,
        "rtf_mj": steps * m.opt.timestep / t_mj,
        "rtf_mj_cpu": steps * m.opt.timestep / c_mj,
        "ncon": float(np.mean(ncon)),
        "nfloor": float(np.mean(nfloor)),
        "kinds": sorted(kinds),
        "probe_force_uN": float(st.probe_force_N[1] * 1e6),
    }
    sim.close()
    return out


def run_worker(tree: Path, n: int, seconds: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(n), "--seconds"]
    out = subprocess.run([*cmd, str(seconds)], env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def export(rev: str, into: Path) -> Path:
    """``git archive rev`` of the package and its data into ``into`` (the baseline tree)."""
    data = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, "ufsmm_sim", "models"],
        capture_output=True,
        check=True,
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def machine() -> str:
    # imported here: the worker also runs in the baseline tree, which predates machine.py
    from ufsmm_sim.machine import cpu_name

    model = cpu_name()
    import mujoco
    import numpy as np

    aff = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{model}, {os.cpu_count()} cores ({aff} in this process's affinity), "
        f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}, "
        f"NumPy {np.__version__}, load average at start "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )


def med(vals: list[float]) -> str:
    return f"{statistics.median(vals):.1f} ({min(vals):.1f}-{max(vals):.1f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", default=BASELINE, help="git revision to compare with")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.seconds)))
        return
    info = machine()
    res: dict[tuple[str, int], list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"baseline": export(args.baseline, Path(tmp)), "current": REPO}
        for _ in range(args.repeats):
            for n in SIZES:
                for name, tree in trees.items():
                    res.setdefault((name, n), []).append(run_worker(tree, n, args.seconds))
    rows = [
        "| parts | tree | x real time, SimBackend.step: wall / CPU | x real time, mj_step "
        "alone: wall / CPU | contacts/step (floor) | current / baseline, step CPU | "
        "contact kinds at the end |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in SIZES:
        base = statistics.median(r["rtf_cpu"] for r in res[("baseline", n)])
        for name in ("baseline", "current"):
            rs = res[(name, n)]
            ratio = statistics.median(r["rtf_cpu"] for r in rs) / base
            rows.append(
                f"| {n} | {name} | {med([r['rtf'] for r in rs])} / "
                f"{med([r['rtf_cpu'] for r in rs])} | {med([r['rtf_mj'] for r in rs])} / "
                f"{med([r['rtf_mj_cpu'] for r in rs])} | "
                f"{statistics.median(r['ncon'] for r in rs):.1f} "
                f"({statistics.median(r['nfloor'] for r in rs):.1f}) | "
                f"{'' if name == 'baseline' else f'{ratio:.2f}x'} | {', '.join(rs[-1]['kinds'])} |"
            )
    force = {
        (name, n): statistics.median(r["probe_force_uN"] for r in res[(name, n)])
        for name in ("baseline", "current")
        for n in SIZES
    }
    text = "\n".join(
        [
            "# Physics cost against scene size",
            "",
            f"`taskset -c 0 env PYTHONPATH=. python benchmarks/bench_scene.py --seconds "
            f"{args.seconds:g} --repeats {args.repeats}`: simulated seconds per wall second at "
            f"the 0.5 ms rig step, one process per episode, medians (min-max) of "
            f"{args.repeats} episodes of {args.seconds:g} s; baseline = `{args.baseline}` "
            "(the first wave's contact model: parts with a z joint and box floor contacts, the "
            "robot's frame boxes on the floor), current = this tree (planar parts without floor "
            "contact, the robot on one floor contact). Baseline and current alternate repeat by repeat, "
            "so the ratio of one run is what to compare; the absolute numbers move with the load.",
            "",
            f"Machine: {info}. The machine is a shared 2-core VM: under other jobs' load "
            "(the load average above) the wall-clock factors drop and scatter, the CPU-time "
            "factors and the ratios of this one run much less.",
            "",
            "Scene: robot 2 on the +y coil at 1.5 A pushes min(N, 4) 150 um squares into a "
            "wall; the other N - 4 lie at rest in a grid beside its path.",
            "",
            *rows,
            "",
            "End-of-episode probe force (uN), baseline / current: "
            + ", ".join(
                f"{n} parts {force[('baseline', n)]:.1f} / {force[('current', n)]:.1f}"
                for n in SIZES
            )
            + " (the two trees' robots differ in footprint and drag, so the push differs).",
            "",
        ]
    )
    print(text)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
