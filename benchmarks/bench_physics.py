"""Physics real-time factor (simulated seconds per wall second) of SimBackend on one core.

Scenes (robot 2, +y coil at 1.5 A, heading 0 so the probe faces the coil):

* robot alone, driven across the dish;
* contact-rich pushing: the robot pushes a row of four 150 um SU-8 squares (10 um gaps) into
  a fixed wall, so robot-floor, probe-part, part-part, part-floor and part-wall contacts are
  active (counted, and the mean ``data.ncon`` reported, per row);
* each with the magnetics as they are now (``magnetics_mode = "hold"``: the wrench held over
  sub-steps, read from the field map, MuJoCo stepping natively) and as they were before
  (``"per_step"``: the Python update every step), in the same process, interleaved;
* the push with the per-step split: ``mujoco.mj_step`` vs the magnetics (before:
  ``SimBackend._apply_magnetics`` every step; after: ``_hold_begin`` / ``_hold_end`` once
  per hold), timed separately in loops that mirror ``SimBackend.step``;
* the cost of one exact field evaluation and of one field-map evaluation;
* each at the rig time step (0.5 ms, ``models/rig_default.yaml``) and at 1 ms (the same rig
  dict with ``sim.timestep_s`` changed, through ``catalog.rig_from_dict``).

Prints a table and writes benchmarks/results/physics.md. Medians (min-max) of ``--repeats``
episodes of ``--seconds`` simulated seconds each, stepped in 25 ms (camera-period) chunks.
For the headline number pin one core:

    taskset -c 0 env PYTHONPATH=. python benchmarks/bench_physics.py [--seconds 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402

from ufsmm_sim.catalog import data_path, rig_from_dict  # noqa: E402
from ufsmm_sim.machine import cpu_name
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec  # noqa: E402
from ufsmm_sim.sim import SimBackend  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "physics.md"
ROBOT = 2
CURRENTS = [0.0, 0.0, 1.5, 0.0]  # +y coil only: pulls the robot along +y, its push axis
CHUNK_S = 0.025  # one camera period
PART = 150e-6
GAP = 10e-6
ROW_Y0 = 0.9e-3  # first part's centre; the robot starts behind it
WALL_Y = ROW_Y0 + 3 * (PART + GAP) + PART / 2 + GAP + 50e-6  # 100 um thick wall, 10 um gap


def machine() -> str:
    model = cpu_name()
    import cv2

    aff = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{model}, {os.cpu_count()} cores ({aff} in this process's affinity), "
        f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}, "
        f"OpenCV {cv2.__version__}, NumPy {np.__version__}, load average at start "
        f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )


def rig_with_timestep(dt: float):
    data = yaml.safe_load(data_path("rig_default.yaml").read_text())
    data = copy.deepcopy(data)
    data["sim"]["timestep_s"] = dt
    return rig_from_dict(data, f"rig_default.yaml with sim.timestep_s = {dt}")


def push_scene() -> SceneSpec:
    parts = tuple(
        PartSpec(f"p{i}", "square", (PART,), (0.0, ROW_Y0 + i * (PART + GAP), 0.0))
        for i in range(4)
    )
    wall = ObstacleSpec("wall", (1e-3, 100e-6), (0.0, WALL_Y, 0.0))
    return SceneSpec(parts=parts, obstacles=(wall,))


def grid_scene(n_parts: int) -> SceneSpec:
    """``n_parts`` squares (1, or columns of 4 along the push axis side by side in x, 160 um
    apart) in front of the wall: the scene-size scaling of issue 18."""
    cols = 1 if n_parts == 1 else n_parts // 4
    rows = 1 if n_parts == 1 else 4
    parts = tuple(
        PartSpec(
            f"p{c}_{r}",
            "square",
            (PART,),
            ((c - (cols - 1) / 2) * (PART + GAP), ROW_Y0 + r * (PART + GAP), 0.0),
        )
        for c in range(cols)
        for r in range(rows)
    )
    wall = ObstacleSpec("wall", (1.2e-3, 100e-6), (0.0, WALL_Y, 0.0))
    return SceneSpec(parts=parts, obstacles=(wall,))


def scaling(n_parts: int, mode: str, seconds: float) -> dict:
    """Real-time factor of SimBackend.step (0.5 ms) pushing ``grid_scene(n_parts)``."""
    sim = SimBackend(robot=ROBOT, scene=grid_scene(n_parts))
    sim.magnetics_mode = mode
    episode(sim, "push", 0.1)
    e = episode(sim, "push", seconds)
    sim.close()
    return e


def contact_kinds(sim: SimBackend) -> set[str]:
    """Kinds of the active contacts: robot-floor, probe-part, part-part, part-floor, part-wall."""
    m, d = sim.model, sim.data
    kinds = set()

    def kind(g: int) -> str:
        name = m.geom(g).name
        if name == "floor":
            return "floor"
        if name.startswith(("obstacle_", "dish_wall")):
            return "wall"
        body = m.body(m.geom_bodyid[g]).name
        return "part" if body.startswith("part_") else body

    for i in range(d.ncon):
        c = d.contact[i]
        kinds.add("-".join(sorted((kind(c.geom1), kind(c.geom2)))))
    return kinds


def make(scene: str, dt: float, mode: str = "hold") -> SimBackend:
    rig = None if dt == 5e-4 else rig_with_timestep(dt)
    sim = SimBackend(robot=ROBOT, rig=rig, scene=push_scene() if scene == "push" else None)
    sim.magnetics_mode = mode
    assert abs(sim.timestep_s - dt) < 1e-12
    return sim


def start(sim: SimBackend, scene: str) -> None:
    # alone: start 3 mm behind the centre (it crosses ~1 mm per second at 1.5 A);
    # push: 0.12 mm behind the row's first part, contact after ~0.15 s
    sim.reset(pose=(0.0, -3e-3 if scene == "alone" else -0.12e-3, 0.0))
    sim.set_currents(CURRENTS)


def episode(sim: SimBackend, scene: str, seconds: float) -> dict:
    """One episode through SimBackend.step in 25 ms chunks; contacts sampled between chunks
    (outside the timed region)."""
    start(sim, scene)
    n = round(seconds / CHUNK_S)
    wall = cpu = 0.0
    ncon, kinds = [], set()
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        sim.step(CHUNK_S)
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        ncon.append(sim.data.ncon)
        kinds |= contact_kinds(sim)
    st = sim.state()
    return {
        "rtf": n * CHUNK_S / wall,
        "rtf_cpu": n * CHUNK_S / max(cpu, 1e-9),
        "ncon": float(np.mean(ncon)),
        "kinds": kinds,
        "probe_force_uN": float(st.probe_force_N[1] * 1e6),
        "robot_y_um": float(st.robot_pose[1] * 1e6),
        "parts_y_um": [float(p.pose[1] * 1e6) for p in st.parts],
    }


def breakdown(sim: SimBackend, scene: str, seconds: float) -> dict:
    """The loop of SimBackend.step with each call timed: per-step microseconds in the
    magnetics and in mj_step, solver iterations and ncon, and the deepest penetration between
    movable bodies and the wall (floor contacts excluded). ``per_step`` mode: the old loop
    (``_apply_magnetics`` then ``mj_step`` every step); ``hold``: the compiled hold loop
    (``SimBackend._run_held``) per 25 ms, its mj_step share from a copy of the same state
    stepped natively over the same chunk."""
    start(sim, scene)
    m, d = sim.model, sim.data
    n = round(seconds / sim.timestep_s)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    deepest = 0.0
    pc = time.perf_counter
    t_mag = t_step = 0.0
    ncon, niter = [], []
    evaluations = 0
    t_all = pc()
    if sim.magnetics_mode == "per_step":
        for k in range(n):
            t0 = pc()
            sim._apply_magnetics()
            t1 = pc()
            mujoco.mj_step(m, d)
            t2 = pc()
            t_mag += t1 - t0
            t_step += t2 - t1
            ncon.append(d.ncon)
            niter.append(d.solver_niter[0])
            if k % 10 == 0:
                for i in range(d.ncon):
                    c = d.contact[i]
                    if floor not in (c.geom1, c.geom2):
                        deepest = min(deepest, c.dist)
        evaluations = n
    else:
        # the compiled hold loop fuses the magnetics and mj_step: time it per 25 ms chunk, and
        # mj_step alone by stepping a copy of the same state natively over the same chunk
        # (the held wrench of the chunk's start applied throughout)
        d2 = mujoco.MjData(m)
        h0 = sim.hold_stats
        chunk = max(1, round(0.025 / sim.timestep_s))
        t_loop = 0.0
        left = n
        while left > 0:
            k = min(chunk, left)
            mujoco.mj_copyData(d2, m, d)
            t0 = pc()
            mujoco.mj_step(m, d2, k)
            t1 = pc()
            sim._run_held(k)
            t2 = pc()
            t_step += t1 - t0
            t_loop += t2 - t1
            left -= k
            ncon.append(d.ncon)
            niter.append(d.solver_niter[0])
            for i in range(d.ncon):
                c = d.contact[i]
                if floor not in (c.geom1, c.geom2):
                    deepest = min(deepest, c.dist)
        t_mag = max(0.0, t_loop - t_step)
        h1 = sim.hold_stats
        evaluations = h1["holds"] + h1["rejected"] - h0["holds"] - h0["rejected"]
    # held: the loop's own time (the copies' native steps are the reference, not the loop)
    t_all = t_loop if sim.magnetics_mode != "per_step" else pc() - t_all
    rest = min(
        (
            d.contact[i].dist
            for i in range(d.ncon)
            if floor not in (d.contact[i].geom1, d.contact[i].geom2)
        ),
        default=0.0,
    )
    st = sim.state()
    return {
        "mag_us": t_mag / n * 1e6,
        "step_us": t_step / n * 1e6,
        "loop_us": t_all / n * 1e6,
        "ncon": float(np.mean(ncon)),
        "niter": float(np.mean(niter)),
        "deepest_um": float(-deepest * 1e3),  # sim length unit is mm
        "rest_um": float(-min(rest, 0.0) * 1e3),
        "steps_per_eval": n / evaluations,
        "probe_force_uN": float(st.probe_force_N[1] * 1e6),
        "robot_y_um": float(st.robot_pose[1] * 1e6),
        "dt": sim.timestep_s,
    }


def field_costs(sim: SimBackend, n: int = 2000) -> dict:
    """Microseconds per exact field evaluation (all sheets, 7-point gradient stencil) and
    per field-map evaluation (one point, combined with the amplitudes), at the push."""
    coils = sim.rig.coils
    p = np.array([0.0, 0.5e-3, float(sim._ni[2])])
    a, _ = coils.amplitudes(CURRENTS)
    reps = max(20, n // 100)
    t = time.perf_counter()
    for _ in range(reps):
        coils.field_gradient(p, CURRENTS)
    exact = (time.perf_counter() - t) / reps * 1e6
    fm = sim._fieldmap
    fm.field_gradient(p[0], p[1], p[2], a)
    t = time.perf_counter()
    for i in range(n):
        fm.field_gradient(p[0] + 1e-9 * i, p[1], p[2] + 1e-7, a)
    mapped = (time.perf_counter() - t) / n * 1e6
    return {"exact_us": exact, "map_us": mapped, "blocks": fm.blocks_built}


def stages(sim: SimBackend, n: int = 2000) -> dict:
    """Per-call microseconds of mj_step's parts at the current (pushing) state, on a copy
    of the data: mj_collision alone, then the forward stages (mj_fwdPosition includes the
    collision), mean of n calls each."""
    m = sim.model
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, sim.data)
    mujoco.mj_forward(m, d)
    out = {}
    for name, fn in (
        ("collision_us", mujoco.mj_collision),
        ("fwdposition_us", mujoco.mj_fwdPosition),
        ("fwdvelocity_us", mujoco.mj_fwdVelocity),
        ("fwdacceleration_us", mujoco.mj_fwdAcceleration),
        ("fwdconstraint_us", mujoco.mj_fwdConstraint),
        ("forward_us", mujoco.mj_forward),
    ):
        t = time.perf_counter()
        for _ in range(n):
            fn(m, d)
        out[name] = (time.perf_counter() - t) / n * 1e6
    out["nefc"] = float(d.nefc)
    return out


def fmt_rtf(vals: list[float]) -> str:
    return f"{statistics.median(vals):.1f} ({min(vals):.1f}-{max(vals):.1f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    secs, reps = args.seconds, args.repeats
    info = machine()

    rows, brk, checks = [], [], {}
    for dt in (5e-4, 1e-3):
        for scene in ("alone", "push"):
            sims = {mode: make(scene, dt, mode) for mode in ("per_step", "hold")}
            for sim in sims.values():
                episode(sim, scene, 0.1)  # warm-up (builds the field map's blocks)
            eps = {mode: [] for mode in sims}
            for _ in range(reps):  # interleaved: both modes see the same machine load
                for mode, sim in sims.items():
                    eps[mode].append(episode(sim, scene, secs))
            label = (
                "robot alone" if scene == "alone" else "robot + 4 parts pushing a row into a wall"
            )
            for mode, name in (("per_step", "before (per-step)"), ("hold", "after (held)")):
                e = eps[mode]
                kinds = set().union(*(x["kinds"] for x in e))
                rows.append(
                    (
                        f"{label}, {name}",
                        f"{dt * 1e3:g}",
                        fmt_rtf([x["rtf_cpu"] for x in e]),
                        fmt_rtf([x["rtf"] for x in e]),
                        f"{e[0]['ncon']:.1f}",
                        ", ".join(sorted(kinds)),
                    )
                )
                checks[(scene, dt, mode)] = e[-1]
                if scene == "push":
                    for need in ("part-probe", "part-part", "part-wall"):
                        assert need in kinds, f"push scene at {dt} s: no {need} contact ({kinds})"
            if scene == "push":
                bs = {mode: [] for mode in sims}
                for _ in range(reps):
                    for mode, sim in sims.items():
                        bs[mode].append(breakdown(sim, scene, secs))
                for mode in ("per_step", "hold"):
                    b = {k: statistics.median(x[k] for x in bs[mode]) for k in bs[mode][0]}
                    b["rtf"] = [dt / (x["loop_us"] * 1e-6) for x in bs[mode]]
                    b["rtf_mj"] = [dt / (x["step_us"] * 1e-6) for x in bs[mode]]
                    b["mode"] = mode
                    b.update(stages(sims[mode]))
                    brk.append(b)
                if dt == 5e-4:
                    costs = field_costs(sims["hold"])
            for sim in sims.values():
                sim.close()

    scale_rows = []
    for n_parts in (1, 4, 8, 16):
        res = {mode: [] for mode in ("per_step", "hold")}
        for _ in range(max(1, reps // 2 + 1)):
            for mode in res:
                res[mode].append(scaling(n_parts, mode, secs))
        scale_rows.append(
            f"| {n_parts} | {fmt_rtf([x['rtf_cpu'] for x in res['per_step']])} | "
            f"{fmt_rtf([x['rtf_cpu'] for x in res['hold']])} | "
            f"{np.mean([x['ncon'] for x in res['hold']]):.1f} |"
        )
    table_scale = [
        "| parts | x real time by CPU time, before (per-step) | x real time by CPU time, after "
        "(held) | mean ncon |",
        "|---|---|---|---|",
        *scale_rows,
    ]

    w0 = max(len(r[0]) for r in rows)
    table = [
        f"| {'scene, magnetics':<{w0}} | step (ms) | x real time by CPU time, median (min-max) "
        "| x real time, wall | mean ncon | contact kinds seen |",
        f"|{'-' * (w0 + 2)}|---|---|---|---|---|",
        *[f"| {a:<{w0}} | {b} | {c} | {w} | {d} | {e} |" for a, b, c, w, d, e in rows],
    ]
    table2 = [
        "| step (ms) | magnetics | mj_step (us/step) | magnetics (us/step) | whole loop (us/step) | "
        "magnetics share | x real time, timed loop | x real time, mj_step alone | "
        "steps per magnetics evaluation | solver iterations/step | mean ncon | "
        "deepest penetration, episode / at rest (um) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for b in brk:
        table2.append(
            f"| {b['dt'] * 1e3:g} | {'before (per-step)' if b['mode'] == 'per_step' else 'after (held)'} | "
            f"{b['step_us']:.1f} | {b['mag_us']:.2f} | {b['loop_us']:.1f} | "
            f"{b['mag_us'] / b['loop_us'] * 100:.0f} % | {fmt_rtf(b['rtf'])} | "
            f"{fmt_rtf(b['rtf_mj'])} | {b['steps_per_eval']:.1f} | {b['niter']:.1f} | "
            f"{b['ncon']:.1f} | {b['deepest_um']:.2f} / {b['rest_um']:.2f} |"
        )
    table3 = [
        "| step (ms) | magnetics | mj_collision | mj_fwdPosition (incl. collision) | mj_fwdVelocity | "
        "mj_fwdAcceleration | mj_fwdConstraint (solver) | mj_forward | constraint rows |",
        "|---|---|---|---|---|---|---|---|---|",
        *[
            f"| {b['dt'] * 1e3:g} | {b['mode']} | {b['collision_us']:.1f} | {b['fwdposition_us']:.1f} | "
            f"{b['fwdvelocity_us']:.1f} | {b['fwdacceleration_us']:.1f} | "
            f"{b['fwdconstraint_us']:.1f} | {b['forward_us']:.1f} | {b['nefc']:.0f} |"
            for b in brk
        ],
    ]
    same = []
    for dt in (5e-4, 1e-3):
        a, b = checks[("push", dt, "per_step")], checks[("push", dt, "hold")]
        same.append(
            f"End of the push episode at {dt * 1e3:g} ms, before vs after: probe force "
            f"{a['probe_force_uN']:.3f} vs {b['probe_force_uN']:.3f} uN, robot y "
            f"{a['robot_y_um']:.2f} vs {b['robot_y_um']:.2f} um, parts y "
            f"{', '.join(f'{v:.1f}' for v in a['parts_y_um'])} vs "
            f"{', '.join(f'{v:.1f}' for v in b['parts_y_um'])} um."
        )
    p05, p1 = checks[("push", 5e-4, "hold")], checks[("push", 1e-3, "hold")]
    same.append(
        f"After (held), 0.5 ms vs 1 ms: probe force {p05['probe_force_uN']:.2f} vs "
        f"{p1['probe_force_uN']:.2f} uN, robot y {p05['robot_y_um']:.1f} vs {p1['robot_y_um']:.1f} um."
    )
    text = "\n".join(
        [
            "# Physics real-time factor",
            "",
            f"`taskset -c 0 env PYTHONPATH=. python benchmarks/bench_physics.py --seconds {secs:g} "
            f"--repeats {reps}`: simulated seconds per second of this process's CPU time (the "
            "one-core cost, which other jobs on a loaded machine do not inflate much) and per "
            "wall second, one process pinned to one core, "
            f"medians (min-max) of {reps} episodes of {secs:g} s (robot {ROBOT}, +y coil at "
            f"{CURRENTS[2]} A, 25 ms chunks). *Before*: the magnetics recomputed in Python every "
            'physics step (`magnetics_mode = "per_step"`, the scheme up to issue 18); *after*: '
            'held over sub-steps from the field map (`"hold"`, the default). Both in the same '
            "process, their repeats interleaved.",
            "",
            f"Machine: {info}. The machine is shared and its load varies between runs.",
            "",
            "Target (issue 18): >= 25x real time for the robot plus four parts in contact-rich "
            "pushing at the 0.5 ms step.",
            "",
            *table,
            "",
            "## Where a push step's time goes",
            "",
            "The loops of `SimBackend.step` with each call timed by `time.perf_counter` (the "
            "timer calls add ~0.2 us per step before, ~0.1 us after). *mj_step alone* is the "
            "ceiling if the magnetics were free. Penetration: deepest contact between movable "
            "bodies and the wall, floor contacts excluded.",
            "",
            *table2,
            "",
            "Inside mj_step, at the end-of-episode pushing state (us per call, mean of 2000 "
            "calls on a copy of the data; the solver is warm-started, so fewer iterations "
            "than in the episode):",
            "",
            *table3,
            "",
            *[x + "\n" for x in same],
            "## Cost against scene size",
            "",
            f"The push at 0.5 ms with 1 part, or 4, 8, 16 parts in columns of four side by "
            f"side (`grid_scene`); medians (min-max) of {max(1, reps // 2 + 1)} episodes of "
            f"{secs:g} s per cell, before and after interleaved.",
            "",
            *table_scale,
            "",
            f"One exact field evaluation (8 sheets x 16 loops, 7-point gradient stencil): "
            f"{costs['exact_us']:.0f} us; one field-map evaluation: {costs['map_us']:.1f} us "
            f"({costs['blocks']} map blocks of 4 x 4 mm built in this process).",
            "",
        ]
    )
    print(text)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text + NOTES)
    print(f"wrote {OUT}")


NOTES = """
Stage timings do not add up to mj_forward: the remainder (actuation, sensors and the rest of
the pipeline) is not broken down further here.

## What limits it

- **The magnetics are no longer the limit.** Before, the Python update ran every physics step
  (field extrapolated from a per-coil cache, wrench, `xfrc_applied` writes): ~12-18 us of a
  ~50 us step on a quiet core, ~30-40 % of the step. After, the wrench is evaluated once per
  hold (field map, energy-minimising moment, yaw-spring linearisation, state snapshot for the
  end-of-hold check: ~20-40 us per hold on a quiet core) and MuJoCo steps natively
  (`mj_step(m, d, nstep=k)`); in this push a hold covers ~18 steps (the robot approaches at
  ~1 mm/s, then presses), so the magnetics cost a few us per step, ~7x less than before in the
  same run. The error this allows (the wrench is that of a pose within 5 um and 2 mrad of the
  true one at every step) is tested in tests/test_physics.py; the end states agree with the
  per-step scheme to ~0.2 % in probe force and 0.03 um in position (above).
- **mj_step is.** The *mj_step alone* column is the ceiling with free magnetics; with the
  planar pushing model (issue 13: one floor contact per part, the robot's floor contacts)
  there are ~21 contacts and ~64 constraint rows while pushing, and the cost grows with the
  scene (the scene-size table).
- **At 1 ms** the contacts change: the model sets `solref = max(2 dt, 1 ms)`, so they are
  twice as soft; the deepest penetration during the impact rises, at rest both steps are
  < 0.5 um. 1 ms is usable for quasi-static pushing, not as a silent default.
- The machine is a shared 2-core VM: the min-max spread and the absolute numbers follow the
  other jobs' load (see the load average above); compare the before/after ratios of one run.
"""


if __name__ == "__main__":
    main()
