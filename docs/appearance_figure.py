"""Side-by-side figure: the rig's Fig. 6c frame and twin frames at its scale (issue 14).

    PYTHONPATH=. python docs/appearance_figure.py [--shared ../shared]

Writes ``docs/appearance_twin_vs_reference.png``. Top row: the paper's raw Fig. 6c rig frame,
the twin (robot 2, default effects) cut and resampled to its scale (the robot's width sets
it) by :func:`ufsmm_sim.appearance.twin_crop_like_reference`, and the same twin frame with
the probe at 90 % of its +x hard stop and 50 % of its -y one (the drawn spring bends), each
enlarged 2x, with :func:`~ufsmm_sim.appearance.frame_statistics` of the first two below.
Bottom row: the SU-8 parts of Fig. 6a and the twin's :func:`ufsmm_sim.scene.fig6a_part`
parts (drawn holes) resampled to Fig. 6a's scale (``FIG6A_UM_PER_PX``), enlarged 2x.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from ufsmm_sim.appearance import STAT_NAMES, frame_statistics, twin_crop_like_reference  # noqa: E402
from ufsmm_sim.catalog import PIXEL_SIZE_M  # noqa: E402
from ufsmm_sim.scene import FIG6A_UM_PER_PX, SceneSpec, fig6a_part  # noqa: E402
from ufsmm_sim.sim import SimBackend  # noqa: E402
from ufsmm_sim.tracking.colours import FIDUCIAL_HSV, RIG_FIG6_HSV, SPRING_HSV  # noqa: E402

CROP = (2, 250, 130, 427)  # as tests/test_tracking_rig_frame.py
ZOOM = 2
PARTS_CROP = (205, 28, 322, 198)  # Fig. 6a: the U-part and the L-part (col0, row0, col1, row1)


def parts_panels(bgr: np.ndarray) -> list[np.ndarray]:
    """Fig. 6a's U- and L-part and the twin's, at Fig. 6a's scale (RGB)."""
    c0, r0, c1, r1 = PARTS_CROP
    ref = cv2.cvtColor(bgr[r0:r1, c0:c1], cv2.COLOR_BGR2RGB)
    # as Fig. 6a lays them out: the U above (turned ~17 deg), the L below and to the right
    k = FIG6A_UM_PER_PX * 1e-6
    parts = (
        fig6a_part("u", "u", (-8 * k, 42 * k, np.radians(17))),
        fig6a_part("l", "l", (20 * k, -42 * k, np.radians(12))),
    )
    sim = SimBackend(robot=2, scene=SceneSpec(parts=parts), seed=3)
    sim.reset(pose=(-3.0e-3, 0.0, 0.0))  # the robot out of this window
    rgb = sim.camera.grab().rgb
    f = PIXEL_SIZE_M / k  # Fig. 6a px per sensor px
    h, w = ref.shape[:2]
    # area-average to Fig. 6a's pixels, then shift the view centre to the panel's centre
    small = cv2.resize(rgb, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    cx, cy = (small.shape[1] - 1) / 2, (small.shape[0] - 1) / 2
    m = np.array([[1.0, 0.0, (w - 1) / 2 - cx], [0.0, 1.0, (h - 1) / 2 - cy]])
    return [ref, cv2.warpAffine(small, m, (w, h), flags=cv2.INTER_LINEAR)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", type=Path, default=HERE.parents[1] / "shared")
    ap.add_argument("--out", type=Path, default=HERE / "appearance_twin_vs_reference.png")
    a = ap.parse_args()
    path = a.shared / "reference" / "fig6-trackers-on-rig-frames.png"
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        sys.exit(f"cannot read {path} (the paper's Fig. 6; pass --shared DIR)")
    c0, r0, c1, r1 = CROP
    ref = cv2.cvtColor(bgr[r0:r1, c0:c1], cv2.COLOR_BGR2RGB)
    rs = frame_statistics(ref, RIG_FIG6_HSV["spring"], RIG_FIG6_HSV["body"])
    sim = SimBackend(robot=2, seed=1)
    boxes = SPRING_HSV[sim.robot.spring_colour]
    tw = twin_crop_like_reference(sim, (0.0, 0.0, 0.0), ref.shape[:2], rs, boxes)
    ts = frame_statistics(tw, boxes, FIDUCIAL_HSV["green"])
    # the same crop with the probe deflected (scale and place kept from the rest frame)
    lim = np.asarray(sim.robot.deflection_limit_m)
    orig = sim.reset

    def reset_deflected(pose):
        orig(pose=pose)
        sim.set_deflection((0.9 * lim[0], -0.5 * lim[1]))

    sim.reset = lambda pose: reset_deflected(pose)  # the crop helper resets to its pose
    tw_d = twin_crop_like_reference(sim, (0.0, 0.0, 0.0), ref.shape[:2], rs, boxes)
    panels = [ref, tw, tw_d]
    titles = ["rig (paper Fig. 6c)", "twin, robot 2", "twin, deflected"]
    big = [cv2.resize(p, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_NEAREST) for p in panels]
    h, w = big[0].shape[:2]
    gap = 8
    lines = [f"{'':18s}{'rig':>8s}{'twin':>8s}"] + [
        f"{n:18s}{rs[n]:8.2f}{ts[n]:8.2f}" for n in STAT_NAMES
    ]
    text_h = 30 + 22 * len(lines)
    parts = [
        cv2.resize(p, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_NEAREST)
        for p in parts_panels(bgr)
    ]
    ph, pw = parts[0].shape[:2]
    width = max(3 * w + 2 * gap, 2 * pw + gap)
    canvas = np.full((h + 40 + text_h + 40 + ph, width, 3), 255, np.uint8)
    for i, (img, title) in enumerate(zip(big, titles, strict=True)):
        x = i * (w + gap)
        canvas[40 : 40 + h, x : x + w] = img
        cv2.putText(canvas, title, (x + 4, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    for k, line in enumerate(lines):
        y = 40 + h + 28 + 22 * k
        cv2.putText(canvas, line, (8, y), cv2.FONT_HERSHEY_PLAIN, 1.1, (0, 0, 0), 1)
    y0 = 40 + h + text_h + 40
    for i, (img, title) in enumerate(
        zip(parts, ["rig parts (paper Fig. 6a)", "twin, fig6a_part u and l"], strict=True)
    ):
        x = i * (pw + gap)
        canvas[y0 : y0 + ph, x : x + pw] = img
        cv2.putText(canvas, title, (x + 4, y0 - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.imwrite(
        str(a.out), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]
    )
    print(f"wrote {a.out}")
    for n in STAT_NAMES:
        print(f"{n:18s} rig {rs[n]:8.3f}  twin {ts[n]:8.3f}  ratio {ts[n] / rs[n]:.3f}")


if __name__ == "__main__":
    main()
