"""Tracker speed on one core, and the paper's pipeline in the same run.

Frames: robot 2 on 1280 x 1024 twin frames with the default camera effects (motion blur,
vignetting, defocus, shot and read noise), 5 undeformed baseline frames at rest, then a
sequence of 40 frames (1 s) of the robot driven at ~2 mm/s with the spring deflection
following a smooth path within +/-40 % of the hard stops, rendered once and replayed.

Rows (frames/s; median of the repeats, each repeat one pass over the 40 frames after a fresh
baseline):

- colour tracker, tracking window: every frame in turn, the tracker predicting the window;
- colour tracker, full-frame search: the track forgotten before each frame
  (:meth:`ColorTracker.lose_track`), so each frame is found from the whole image;
- the same two for the tracker of ``--before REV`` (default: the commit before the issue
  18 work), loaded from git, so the before/after ratio comes from one run;
- the paper's pipeline as the paper describes it
  (:class:`ufsmm_sim.tracking.paper.PaperColorTracker`: full-frame dilation and erosion,
  RGB -> HSV, thresholding, PCA on the spring), and the ratio to it;
- the feature tracker (SIFT, the paper's SURF baseline) in its window and on the full frame.

Each rate is measured by wall clock and by the process's CPU time (``time.process_time``):
the machine is shared, and CPU time leaves out the time other processes held the core.
The script pins itself to one core (as ``taskset -c N``) and sets ``cv2.setNumThreads(1)``.
The deflection error (px, against the twin's truth) of each tracker on the same frames is
reported beside its rate. Writes ``benchmarks/results/tracker.md``.

Run: ``python benchmarks/bench_tracker.py [--core N] [--repeats R] [--before REV]`` from
the repository root.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ufsmm_sim.camera import CameraEffects  # noqa: E402
from ufsmm_sim.machine import cpu_name  # noqa: E402
from ufsmm_sim.sim import SimBackend  # noqa: E402
from ufsmm_sim.tracking.color import ColorTracker  # noqa: E402
from ufsmm_sim.tracking.feature import FeatureTracker  # noqa: E402
from ufsmm_sim.tracking.paper import PaperColorTracker  # noqa: E402

ROBOT = 2
BEFORE_REV = "7ed55fa"  # the commit before the issue 18/16/14 tracker work


def frames():
    """Baseline frames (5, at rest) and the 40-frame sequence, full sensor."""
    sim = SimBackend(robot=ROBOT)
    sim.camera.effects = CameraEffects()
    sim.reset(pose=(-0.6e-3, -0.3e-3, 0.7))
    base = [sim.camera.grab() for _ in range(5)]
    lim = sim.robot.deflection_limit_m
    seq = []
    for i in range(40):
        sim.apply_robot_force([4e-6, 2e-6, 0.0])
        sim.step(0.025)
        ph = 2 * math.pi * i / 40
        sim.set_deflection((0.4 * lim[0] * math.sin(ph), 0.4 * lim[1] * math.sin(2 * ph)))
        seq.append(sim.camera.grab())
    speed = float(np.hypot(*sim.state().robot_vel[:2]))
    return base, seq, sim.rig.camera, speed


def run(make, base, seq, repeats, lose=None, px=6.17e-6):
    """Median frames/s (wall, CPU) over ``repeats`` passes, and the deflection errors (px)
    of the last pass. ``lose(tracker)`` is called before every frame (full-frame search)."""
    wall, cpu, err = [], [], []
    for _ in range(repeats):
        tr = make()
        for f in base:
            tr.update(f)
        out = []
        t0, c0 = time.perf_counter(), time.process_time()
        for f in seq:
            if lose is not None:
                lose(tr)
            out.append(tr.update(f))
        wall.append(len(seq) / (time.perf_counter() - t0))
        cpu.append(len(seq) / (time.process_time() - c0))
        err = []
        for r, f in zip(out, seq, strict=True):
            if r.ok:
                t = np.array(f.truth["deflection_px"])
                err.append(math.hypot(r.dx_um * 1e-6 / px - t[0], r.dy_um * 1e-6 / px - t[1]))
    return statistics.median(wall), statistics.median(cpu), np.array(err), f"{len(err)}/{len(seq)}"


def load_before(rev: str):
    """The ColorTracker of git revision ``rev`` as a module, or None."""
    try:
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:ufsmm_sim/tracking/color.py"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "color_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("color_before", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["color_before"] = mod
    spec.loader.exec_module(mod)
    return mod


def machine_line(core: int) -> str:
    cpu = cpu_name()
    return (
        f"{cpu}, {os.cpu_count()} cores (shared with other jobs), pinned to core {core}; "
        f"Python {platform.python_version()}, OpenCV {cv2.__version__}, NumPy {np.__version__}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--core", type=int, default=min(1, (os.cpu_count() or 1) - 1))
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--before", default=BEFORE_REV, help="git revision of the 'before' tracker")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    cv2.setNumThreads(1)
    load0 = os.getloadavg()
    base, seq, cam, speed = frames()
    R = args.repeats

    def lose(tr):
        tr.lose_track()

    def lose_before(tr):
        tr._track.clear()  # the old tracker had no public way to forget the track

    rows = []

    def add(name, res, target="-"):
        wall, cpu, err, n_ok = res
        e = f"{err.mean():.3f}" if err.size else "-"
        rows.append((name, wall, cpu, n_ok, e, target))
        print(f"{name:66s} {wall:7.1f} {cpu:7.1f}  ok {n_ok}  err {e}", flush=True)

    new_win = run(lambda: ColorTracker(ROBOT, cam), base, seq, R)
    add("colour tracker, tracking window (this)", new_win, ">= 500")
    new_full = run(lambda: ColorTracker(ROBOT, cam), base, seq, max(3, R // 2), lose)
    add("colour tracker, full-frame search (this)", new_full, ">= 60")
    before = load_before(args.before)
    old_win = old_full = None
    if before is not None:
        old_win = run(lambda: before.ColorTracker(ROBOT, cam), base, seq, R)
        add(f"colour tracker, tracking window (before, {args.before})", old_win)
        old_full = run(
            lambda: before.ColorTracker(ROBOT, cam), base, seq, max(3, R // 2), lose_before
        )
        add(f"colour tracker, full-frame search (before, {args.before})", old_full)
    paper = run(lambda: PaperColorTracker(ROBOT, cam), base, seq, max(3, R // 2))
    add("paper's pipeline, full frame (dilate/erode, HSV, threshold, PCA)", paper)
    feat = run(lambda: FeatureTracker(ROBOT, cam), base, seq[:10], 3)
    add("feature tracker, SIFT + ECC in its window", feat)

    def ff(tr):
        tr._H = None  # forget the track: SIFT on the whole frame

    feat_full = run(lambda: FeatureTracker(ROBOT, cam), base, seq[:5], 3, ff)
    add("feature tracker, SIFT on the full frame", feat_full)
    load1 = os.getloadavg()

    ratios = [
        ("this / paper's pipeline, tracking window", new_win, paper),
        ("this / paper's pipeline, full-frame search", new_full, paper),
    ]
    if old_win is not None:
        ratios += [
            ("this / before, tracking window", new_win, old_win),
            ("this / before, full-frame search", new_full, old_full),
        ]
    lines = [
        "# Tracker speed",
        "",
        f"Machine: {machine_line(args.core)}. Load average (1/5/15 min) "
        f"{load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} at the start, "
        f"{load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f} at the end: other jobs shared the "
        "machine, so compare the ratios measured in this one run; CPU time leaves out the "
        "time other processes held the core.",
        "",
        f"Frames: robot {ROBOT}, 1280 x 1024 twin frames, default camera effects; 5 baseline "
        f"frames at rest, then 40 frames of the robot moving at {speed * 1e3:.1f} mm/s with "
        "the deflection on a smooth path within +/-40 % of the hard stops. `cv2.setNumThreads"
        "(1)`, one core. Medians of "
        f"{R} passes (3 for the full-frame rows, the paper's pipeline and the feature "
        "tracker). Error: deflection error against the twin's truth on the same frames, px "
        "(mean of the ok frames).",
        "",
        "| tracker | frames/s (wall) | frames/s (CPU) | ok | error (px) | target |",
        "|---|---|---|---|---|---|",
        *[f"| {a} | {b:.0f} | {c:.0f} | {d} | {e} | {t} |" for a, b, c, d, e, t in rows],
        "| paper colour tracker (i7-6950X, from the paper) | 20 | - | - | - | - |",
        "| paper SURF feature tracker, CPU / CUDA (from the paper) | 5 / 12 | - | - | - | - |",
        "",
        "| ratio | wall | CPU |",
        "|---|---|---|",
        *[f"| {n} | {a[0] / b[0]:.1f} | {a[1] / b[1]:.1f} |" for n, a, b in ratios],
        "",
    ]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "tracker.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)


if __name__ == "__main__":
    main()
