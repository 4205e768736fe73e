"""Tracker speed on one core (cv2.setNumThreads(1)), 1280 x 1024 twin frames with the
default camera effects. Prints a table and writes benchmarks/results/tracker.md.

Run: ``python benchmarks/bench_tracker.py`` from the repository root."""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ufsmm_sim.sim import SimBackend  # noqa: E402
from ufsmm_sim.tracking.color import ColorTracker  # noqa: E402
from ufsmm_sim.tracking.feature import FeatureTracker  # noqa: E402


def rate(fn, n, repeats=5):
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        out.append(n / (time.perf_counter() - t))
    return statistics.median(out)


def main() -> None:
    cv2.setNumThreads(1)
    sim = SimBackend(robot=2)
    sim.reset(pose=(0.5e-3, 0.3e-3, 0.7))
    tr = ColorTracker(2, sim.rig.camera)
    frames = [sim.camera.grab() for _ in range(6)]
    for f in frames[:5]:
        tr.update(f)
    sim.set_deflection((20e-6, -40e-6))
    f = sim.camera.grab()
    assert tr.update(f).ok
    roi = rate(lambda: tr.update(f), 300)

    def full():
        tr._track.clear()  # forget the track: full-frame search
        tr.update(f)

    full_rate = rate(full, 30)

    sim.set_deflection((0.0, 0.0))
    ft = FeatureTracker(2, sim.rig.camera)
    for f0 in frames[:5]:
        ft.update(f0)
    sim.set_deflection((20e-6, -40e-6))
    f = sim.camera.grab()
    assert ft.update(f).ok
    feat = rate(lambda: ft.update(f), 20)

    def feat_full():
        ft._H = None  # forget the track: SIFT on the whole frame
        ft.update(f)

    feat_full_rate = rate(feat_full, 5)
    rows = [
        ("colour tracker, tracking in the ROI (this)", f"{roi:.0f}", ">= 500"),
        ("colour tracker, full-frame search (this)", f"{full_rate:.0f}", ">= 60"),
        ("feature tracker, SIFT in the tracking window (this)", f"{feat:.0f}", "reported"),
        ("feature tracker, SIFT on the full frame (this)", f"{feat_full_rate:.1f}", "reported"),
        ("paper colour tracker (i7-6950X)", "20", "-"),
        ("paper SURF feature tracker, CPU", "5", "-"),
        ("paper SURF feature tracker, CUDA (GTX 1080)", "12", "-"),
    ]
    lines = [
        "# Tracker speed",
        "",
        "One core (`cv2.setNumThreads(1)`), 1280 x 1024 twin frames, default camera effects, "
        f"robot 2; medians of 5 repeats. Machine: {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores (shared, load varies: compare within one run), Python "
        f"{platform.python_version()}, OpenCV {cv2.__version__}. The feature tracker is SIFT "
        "(SURF is non-free) with a similarity RANSAC and two SSD templates. Since the "
        "contact-proof heading fit (outer edges, robust line fits) the ROI rate fell from "
        "~570 to ~380 frames/s.",
        "",
        "| tracker | frames/s | target |",
        "|---|---|---|",
        *[f"| {a} | {b} | {c} |" for a, b, c in rows],
        "",
    ]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "tracker.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)


if __name__ == "__main__":
    main()
