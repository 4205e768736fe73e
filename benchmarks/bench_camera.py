"""Camera twin speed: frames/s of full 1280 x 1024 frames and of ROI frames (256 and 512 px
squares), with clean and default effects, the render vs effects breakdown, and the 40 Hz twin
loop (physics 25 ms + one frame) as a real-time factor.

Offscreen rendering is MuJoCo's Renderer on EGL (Mesa llvmpipe on this CPU); OpenCV runs on
one thread (``cv2.setNumThreads(1)``). Medians (min-max) of ``--repeats`` repeats. Prints a
table and writes benchmarks/results/camera.md. For the headline number pin one core (llvmpipe
then renders with one thread too):

    taskset -c 0 env PYTHONPATH=. python benchmarks/bench_camera.py [--repeats 5] [--baseline REV]

With ``--baseline REV`` it also times ``grab`` with the default effects (512 px ROI and full
frame, robot at rest) in the tree of that git revision and in this one, in subprocesses that
alternate (so both see the same load), and reports the ratio: on a loaded machine the
absolute rates drift with the load, the ratio much less.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

# as ``import ufsmm_sim`` does; set here because bench_physics imports mujoco first
os.environ.setdefault("MUJOCO_GL", "egl")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0]))
sys.path.insert(0, str(HERE))

from bench_physics import CHUNK_S, machine, push_scene, start  # noqa: E402

from ufsmm_sim import units as U  # noqa: E402
from ufsmm_sim.camera import CameraEffects, world_to_px  # noqa: E402
from ufsmm_sim.sim import SimBackend  # noqa: E402

OUT = HERE / "results" / "camera.md"
ROBOT = 2
POSE = (0.5e-3, 0.3e-3, 0.7)
MOVING_MM_S = 5.0  # robot speed for the motion-blur rows (the 1.5 A pull crosses ~5 mm/s)


def rates(fn, n: int, repeats: int, cpu: list | None = None) -> list[float]:
    """Calls per wall second of each repeat; per CPU second of this process (llvmpipe's
    threads included) appended to ``cpu`` if given (the one-core cost on a loaded machine)."""
    out = []
    fn()  # warm-up (creates the renderer of this size)
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(n):
            fn()
        out.append(n / (time.perf_counter() - t))
        if cpu is not None:
            cpu.append(n / max(time.process_time() - c, 1e-9))
    return out


def times_ms(fn, n: int, repeats: int) -> list[float]:
    """ms of CPU time per call (this process, llvmpipe's threads included)."""
    cpu: list[float] = []
    rates(fn, n, repeats, cpu)
    return [1e3 / r for r in cpu]


def fmt(vals: list[float], nd: int = 0) -> str:
    return f"{statistics.median(vals):.{nd}f} ({min(vals):.{nd}f}-{max(vals):.{nd}f})"


def centred_roi(sim: SimBackend, w: int) -> tuple[int, int, int, int]:
    """A w x w window around the robot, as the envs' vision step renders it."""
    cam = sim.rig.camera
    x, y, _ = sim.robot_pose()
    col, row = world_to_px([x, y], cam)
    c0 = int(np.clip(round(col - w / 2), 0, cam.width_px - w))
    r0 = int(np.clip(round(row - w / 2), 0, cam.height_px - w))
    return c0, r0, w, w


def blur_samples(sim: SimBackend) -> int:
    """Sub-exposure renders the default effects make now (CameraTwin._render_exposure)."""
    cam, eff = sim.rig.camera, CameraEffects()
    v = sim.state().robot_vel
    px = math.hypot(v[0], v[1]) * cam.exposure_s / cam.pixel_size_m
    px += abs(v[2]) * cam.exposure_s * 0.6e-3 / cam.pixel_size_m
    return int(min(eff.max_blur_samples, max(1, math.ceil(px))))


def render_parts(sim: SimBackend, roi, n: int, repeats: int) -> tuple[list, ...]:
    """ms per call of mj_camlight + Renderer.update_scene, of bending the drawn spring in the
    scene (``CameraTwin._bend_spring``), of Renderer.render (incl. the read-back) of the
    scene as updated (the backlight drawn as the floor plane: the direct way) and of the
    absorbance drawing (``CameraTwin._absorbance_scene``, render, ``B - render``), the window
    set up as CameraTwin._render_exposure does."""
    twin = sim.camera
    m, d, mj = sim.model, sim.data, twin._mj
    c0, r0, w, h = roi
    cam, p = twin.cam, twin.cam.pixel_size_m
    xc = (c0 + w / 2 - cam.width_px / 2) * p
    yc = (cam.height_px / 2 - r0 - h / 2) * p
    m.cam_pos[twin._cam_id] = [xc * U.LENGTH, yc * U.LENGTH, twin._cam_pos0[2]]
    m.cam_fovy[twin._cam_id] = h * p * U.LENGTH
    rend = twin._renderer(w, h)

    def upd():
        mj.mj_camlight(m, d)
        rend.update_scene(d, camera=twin._cam_id, scene_option=twin._option)

    def absorbance():
        upd()
        backlight = twin._absorbance_scene(rend.scene)
        img = twin._render_once(rend)  # the camera's read-back (one copy less than render())
        cv2.subtract(backlight, img, dst=img)

    try:
        t_upd = times_ms(upd, n, repeats)
        upd()
        t_bend = times_ms(lambda: twin._bend_spring(rend), n, repeats)
        t_ren = times_ms(rend.render, n, repeats)
        t_abs = times_ms(absorbance, n, repeats)
        t_abs = [a - u for a, u in zip(t_abs, t_upd, strict=True)]
    finally:
        m.cam_pos[twin._cam_id] = twin._cam_pos0
        m.cam_fovy[twin._cam_id] = twin._fovy0
    return t_upd, t_bend, t_ren, t_abs


def effects_parts(sim: SimBackend, roi, n: int, repeats: int) -> dict[str, list]:
    """ms per call of CameraTwin._effects on a clean render of the window: the default
    effects, and each default effect alone."""
    twin = sim.camera
    c0, r0, w, h = roi
    twin.effects = CameraEffects.clean()
    img = twin.grab(roi).rgb
    d = CameraEffects()
    out = {}
    for name, eff in (
        ("default effects (all)", d),
        (
            "vignetting only",
            CameraEffects(
                **{**_off(), "vignetting": d.vignetting, "backlight_ramp": d.backlight_ramp}
            ),
        ),
        (
            "defocus only",
            CameraEffects(**{**_off(), "defocus_sigma_px": d.defocus_sigma_px}),
        ),
        (
            "shot + read noise only",
            CameraEffects(
                **{**_off(), "full_well_e": d.full_well_e, "read_noise_dn": d.read_noise_dn}
            ),
        ),
    ):
        twin.effects = eff
        out[name] = times_ms(lambda: twin._effects(img, c0, r0), n, repeats)
    twin.effects = CameraEffects()
    return out


def _off() -> dict:
    c = CameraEffects.clean()
    return {
        "motion_blur": c.motion_blur,
        "vignetting": c.vignetting,
        "defocus_sigma_px": c.defocus_sigma_px,
        "bayer": c.bayer,
        "full_well_e": c.full_well_e,
        "read_noise_dn": c.read_noise_dn,
        "backlight_ramp": c.backlight_ramp,
    }


def twin_loop(sim: SimBackend, frame: str | None, repeats: int, seconds: float = 1.0):
    """Real-time factor of the 40 Hz loop on the push scene: step(0.025) + one frame
    (None: physics only; 'roi': 512 px ROI around the robot; 'full'), default effects.
    Also the mean number of sub-exposure renders (motion blur) per frame."""
    out, samples = [], []
    n = round(seconds / CHUNK_S)
    sim.camera.effects = CameraEffects()
    for _ in range(repeats + 1):  # the first is a warm-up
        start(sim, "push")
        wall = 0.0
        for _ in range(n):
            t = time.perf_counter()
            sim.step(CHUNK_S)
            if frame == "roi":
                sim.camera.grab(roi=centred_roi(sim, 512))
            elif frame == "full":
                sim.camera.grab()
            wall += time.perf_counter() - t
            samples.append(blur_samples(sim))
        out.append(n * CHUNK_S / wall)
    return out[1:], float(np.mean(samples))


AB_CODE = """
import json, os, sys, time
os.environ.setdefault("MUJOCO_GL", "egl")
import cv2
cv2.setNumThreads(1)
from ufsmm_sim.camera import CameraEffects, world_to_px
from ufsmm_sim.sim import SimBackend
sim = SimBackend(robot=%d)
sim.reset(pose=%r)
cam = sim.rig.camera
x, y, _ = sim.robot_pose()
col, row = world_to_px([x, y], cam)
sim.camera.effects = CameraEffects()
out = {}
for name, roi, n in (("roi512", (int(round(col - 256)), int(round(row - 256)), 512, 512), 150),
                     ("full", None, 30)):
    for _ in range(10):
        sim.camera.grab(roi)
    t = time.process_time()
    for _ in range(n):
        sim.camera.grab(roi)
    out[name] = (time.process_time() - t) / n * 1e3
print(json.dumps(out))
"""


def same_run_ab(rev: str, repeats: int) -> dict[str, dict[str, list[float]]]:
    """ms of CPU per ``grab`` (default effects, robot at rest) in the ``rev`` tree and in
    this one, alternating subprocesses (they inherit this process's CPU affinity)."""
    import json
    import subprocess
    import tempfile

    from bench_scene import export

    code = AB_CODE % (ROBOT, POSE)
    res: dict[str, dict[str, list[float]]] = {"baseline": {}, "current": {}}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        trees = {"baseline": export(rev, base), "current": HERE.parents[0]}
        caches = {k: Path(tmp) / f"numba-{k}" for k in trees}
        # run outside both trees: ``python -c`` puts its working folder first on sys.path
        cwd = Path(tmp) / "run"
        cwd.mkdir()
        for i in range(repeats + 1):  # the first round is a warm-up (kernels compile)
            for name, tree in trees.items():
                env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(caches[name]))
                proc = subprocess.run(
                    [sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True
                )
                if i == 0 and proc.returncode == 0:
                    probe = [sys.executable, "-c", "import ufsmm_sim; print(ufsmm_sim.__file__)"]
                    where = subprocess.run(probe, env=env, cwd=cwd, capture_output=True, text=True)
                    if not where.stdout.startswith(str(tree)):
                        raise RuntimeError(f"{name} imported {where.stdout.strip()}, not {tree}")
                if proc.returncode != 0:
                    raise RuntimeError(f"{name} tree failed:\n{proc.stderr[-2000:]}")
                if i == 0:
                    continue
                for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items():
                    res[name].setdefault(k, []).append(v)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", default=None, help="git revision to compare grab with")
    args = ap.parse_args()
    k = args.repeats
    cv2.setNumThreads(1)
    info = machine()

    sim = SimBackend(robot=ROBOT)
    sim.reset(pose=POSE)
    twin = sim.camera
    sizes = {
        "full 1280 x 1024": (None, 30),
        "ROI 512 x 512": (centred_roi(sim, 512), 100),
        "ROI 256 x 256": (centred_roi(sim, 256), 200),
    }
    targets = {"full 1280 x 1024": ">= 60", "ROI 512 x 512": ">= 300", "ROI 256 x 256": ">= 300"}
    rows, brk = [], []
    for name, (roi, n) in sizes.items():
        for label, eff in (("clean", CameraEffects.clean()), ("default", CameraEffects())):
            twin.effects = eff
            cpu: list[float] = []
            r = rates(lambda roi=roi: twin.grab(roi), n, k, cpu)
            rows.append((f"{name}, {label} effects, robot at rest", r, targets[name], cpu))
        # motion blur: the robot moving at 5 mm/s during the exposure
        twin.effects = CameraEffects()
        vy = sim._v_robot[1]
        sim.data.qvel[vy] = MOVING_MM_S * 1e-3 * U.LENGTH
        ns = blur_samples(sim)
        cpu = []
        r = rates(lambda roi=roi: twin.grab(roi), max(10, n // 3), k, cpu)
        sim.data.qvel[vy] = 0.0
        rows.append(
            (
                f"{name}, default effects, robot moving {MOVING_MM_S:g} mm/s ({ns} sub-renders)",
                r,
                targets[name],
                cpu,
            )
        )
        win = roi or (0, 0, 1280, 1024)
        parts = render_parts(sim, win, n, k)
        eff_t = effects_parts(sim, win, max(10, n // 2), k)
        brk.append((name, *parts, eff_t))
    sim.close()

    psim = SimBackend(robot=ROBOT, scene=push_scene())
    loops = []
    for label, frame in (
        ("physics only, step(0.025)", None),
        ("physics + one 512 px ROI frame (default effects)", "roi"),
        ("physics + one full frame (default effects)", "full"),
    ):
        r, ns = twin_loop(psim, frame, k)
        loops.append((label, r, ns))
    psim.close()

    w0 = max(len(r[0]) for r in rows)
    t1 = [
        f"| {'frame':<{w0}} | frames per CPU second, median (min-max) | frames/s wall | "
        "target (issues 3, 18) | meets (CPU) |",
        f"|{'-' * (w0 + 2)}|---|---|---|---|",
    ]
    for a, wall, c, cpu in rows:
        ok = statistics.median(cpu) >= float(c.split()[-1])
        t1.append(f"| {a:<{w0}} | {fmt(cpu)} | {fmt(wall)} | {c} | {'yes' if ok else '**no**'} |")
    t2 = [
        "| window | update_scene + camlight (ms) | spring bend (ms) | render direct, floor "
        "drawn (ms) | render absorbance, B - render (ms) | default effects (ms) | "
        "vignetting | defocus | shot + read noise |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, t_upd, t_bend, t_ren, t_abs, e in brk:
        t2.append(
            f"| {name} | {fmt(t_upd, 3)} | {fmt(t_bend, 3)} | {fmt(t_ren, 2)} | "
            f"{fmt(t_abs, 2)} | {fmt(e['default effects (all)'], 2)} | "
            f"{statistics.median(e['vignetting only']):.2f} | "
            f"{statistics.median(e['defocus only']):.2f} | "
            f"{statistics.median(e['shot + read noise only']):.2f} |"
        )
    t3 = [
        "| 40 Hz twin loop, push scene (robot + 4 parts), 1 s episodes | x real time, median "
        "(min-max) | mean sub-renders per frame | keeps up (>= 1x) |",
        "|---|---|---|---|",
    ]
    for label, r, ns in loops:
        ok = "yes" if statistics.median(r) >= 1 else "**no**"
        t3.append(f"| {label} | {fmt(r, 2)} | {ns:.2f} | {ok} |")
    text = "\n".join(
        [
            "# Camera twin speed",
            "",
            f"`taskset -c 0 env PYTHONPATH=. python benchmarks/bench_camera.py --repeats {k}`: "
            f"medians (min-max) of {k} repeats; MuJoCo `Renderer` on EGL (Mesa llvmpipe), "
            "`cv2.setNumThreads(1)`, robot 2, `CameraTwin.grab` (render, effects, truth record).",
            "",
            f"Machine: {info}. The machine is shared and its load varies between runs.",
            "",
            *t1,
            "",
            "## Render vs effects (ms of CPU time per call, robot at rest)",
            "",
            "Render: `mj_camlight` + `Renderer.update_scene`, the spring bent to the probe's "
            "deflection in the scene (`CameraTwin._bend_spring`, issue 14), and "
            "`Renderer.render` (rasterise and read back), of the scene as MuJoCo updates it "
            "(the backlight drawn as a floor plane) and of the absorbance drawing the camera "
            "uses (`CameraTwin._absorbance_scene`, render, `B - render`; ufsmm_sim.camera, "
            '"Speed"). Effects: `CameraTwin._effects` on a clean render of the window; '
            "the last three columns are each default effect alone (medians). `grab` also "
            "copies the render and builds the truth record, so render + effects is a little "
            "less than 1 / (frames/s).",
            "",
            *t2,
            "",
            "## Twin loop at 40 Hz",
            "",
            "Each 25 ms: `SimBackend.step(0.025)` (50 steps of 0.5 ms) on the push scene of "
            "bench_physics.py (the robot pushes four 150 um parts into a wall; it moves for "
            "~0.15 s, then pushes at rest), then one frame; real-time factor = simulated "
            "seconds per wall second.",
            "",
            *t3,
            "",
        ]
    )
    if args.baseline:
        ab = same_run_ab(args.baseline, k)
        t4 = [
            "| grab, default effects, robot at rest | baseline ms of CPU | current ms of CPU | "
            "current / baseline | current frames per CPU second |",
            "|---|---|---|---|---|",
        ]
        for key, label in (("roi512", "ROI 512 x 512"), ("full", "full 1280 x 1024")):
            b, c = ab["baseline"][key], ab["current"][key]
            ratio = statistics.median(c) / statistics.median(b)
            t4.append(
                f"| {label} | {fmt(b, 2)} | {fmt(c, 2)} | {ratio:.2f} | "
                f"{1e3 / statistics.median(c):.0f} |"
            )
        text += "\n".join(
            [
                "",
                f"## Same run against the baseline `{args.baseline}`",
                "",
                f"{k} alternating subprocess pairs (one tree, then the other), each timing "
                "`grab` 150 times (ROI) and 30 times (full frame) after 10 unmeasured.",
                "",
                *t4,
                "",
            ]
        )
    print(text)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text + NOTES)
    print(f"wrote {OUT}")


NOTES = """
The "alone" effect columns each include nothing else (vignetting: the illumination map,
i.e. radial vignetting times the backlight ramp); their sum is less than the default-effects
column, which also pays each intermediate 8-bit image's fresh allocation. In `grab` the
illumination map is applied in the read-back pass instead (below), so `grab` costs less
than the render and effects columns add up to.

## What changed in issue 18's scenario-loop work (same bytes)

- The GL rows are read into a buffer kept per renderer and, for a single absorbance render
  with vignetting or a ramp, flipped, turned into `B - render` and lit in one compiled pass
  (`ufsmm_sim.camera_kernels.absorbance_lit`); `Renderer.render` flipped in place through
  a temporary copy, and `cv2.subtract` and `cv2.multiply` followed.
- The noise (sigma table, product with the bank, rounded sum: three OpenCV passes and two
  temporaries) is one look-up per pixel in a 256 x 256 table of every (grey level, sample)
  pair (`camera_kernels.apply_noise`); the "shot + read noise" column is that pass.
- Both are tested byte for byte against the OpenCV passes they replace
  (`tests/test_camera_kernels.py`), and frames of random robots, poses, windows and noise
  settings were compared with the tree before the change: identical.

## Reading the tables (issues 3 and 18)

- Frames per CPU second of one pinned core. On a loaded machine CPU time per frame grows
  too (shared caches, the other hyperthread): compare rows of one run, and the same-run
  baseline table (`--baseline`), whose ratio holds across loads better than the rates.
- **Motion blur** renders the robot at up to 6 sub-instants of the exposure: at 5 mm/s that
  is 4 renders plus a float accumulation, and every size misses its target while the robot
  moves. In the twin loop the robot moves only for the approach.
- `update_scene` is negligible for this small scene; the render cost is llvmpipe
  rasterising and reading back the window, single-threaded under `taskset -c 0` (without
  pinning llvmpipe uses both cores and renders faster, but then the number is not one
  core's).
- Ways further (not done): render motion blur once and smear it along the velocity instead
  of re-rendering; run the defocus inside the compiled read-back pass (one pass less over
  the frame, if it can match OpenCV's fixed-point Gaussian byte for byte).
- The machine is a shared 2-core VM: the min-max spread is load from other jobs.
"""

if __name__ == "__main__":
    main()
