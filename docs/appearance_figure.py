"""Side-by-side figure: the rig's Fig. 6c frame and twin frames at its scale (issue 14).

    PYTHONPATH=. python docs/appearance_figure.py [--shared ../shared]

Writes ``docs/appearance_twin_vs_reference.png``: the paper's raw Fig. 6c rig frame, the twin
(robot 2, default effects) cut and resampled to its scale by
:func:`ufsmm_sim.appearance.twin_crop_like_reference`, and the same twin frame with the
probe at 90 % of its +x hard stop and 50 % of its -y one (the drawn spring bends; that crop
is re-centred on the spring's pixels), each enlarged 2x, with :func:`~ufsmm_sim.appearance.frame_statistics` of the first two below.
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
from ufsmm_sim.sim import SimBackend  # noqa: E402
from ufsmm_sim.tracking.colours import FIDUCIAL_HSV, RIG_FIG6_HSV, SPRING_HSV  # noqa: E402

CROP = (2, 250, 130, 427)  # as tests/test_tracking_rig_frame.py
ZOOM = 2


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
    canvas = np.full((h + 40 + text_h, 3 * w + 2 * gap, 3), 255, np.uint8)
    for i, (img, title) in enumerate(zip(big, titles, strict=True)):
        x = i * (w + gap)
        canvas[40 : 40 + h, x : x + w] = img
        cv2.putText(canvas, title, (x + 4, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    for k, line in enumerate(lines):
        y = 40 + h + 28 + 22 * k
        cv2.putText(canvas, line, (8, y), cv2.FONT_HERSHEY_PLAIN, 1.1, (0, 0, 0), 1)
    cv2.imwrite(
        str(a.out), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]
    )
    print(f"wrote {a.out}")
    for n in STAT_NAMES:
        print(f"{n:18s} rig {rs[n]:8.3f}  twin {ts[n]:8.3f}  ratio {ts[n] / rs[n]:.3f}")


if __name__ == "__main__":
    main()
