"""Colour segmentation on the real rig frame of the paper's Fig. 6c.

``../shared/reference/fig6-trackers-on-rig-frames.png`` (526 x 429 px) holds, in its bottom
row, the raw colour frame (panel c, left) and the paper's own masks 1-3 (spring, probe
fiducial, body fiducial) of that frame, each panel 128 x 177 px at the same scale:

- raw frame: columns 2-129, rows 250-426 (``CROP``; columns 0-1 and 130-132 and rows
  245-249 / 427-428 are the figure's white margin, grey 255);
- masks 1, 2, 3: the same size from columns 133, 265 and 397 (``PANELS``), rows 250-426.

Independent expectation: the paper's masks are the truth. Their white blobs' centroids,
taken in each panel's own coordinates, are the crop's coordinates (same size, same scale);
mask 2 is at (60.0, 60.2) and mask 3 at (82.0, 97.2). Mask 1 (the spring) registers onto
our spring mask best at a shift of 2 px in x (the paper's panel 1 is offset so), which the
test checks rather than assumes. The image is read in place, never copied into the repo.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ufsmm_sim.tracking.color import segment
from ufsmm_sim.tracking.colours import RIG_FIG6_HSV, RIG_SAVED_SPRING_HSV

FIGURE = "reference/fig6-trackers-on-rig-frames.png"
CROP = (2, 250, 130, 427)  # col0, row0, col1, row1 (half-open) of the raw panel c frame
PANELS = {1: 133, 2: 265, 3: 397}  # first column of masks 1-3, same rows as CROP


@pytest.fixture(scope="module")
def figure(shared_dir):
    path = shared_dir / FIGURE
    if not path.exists():
        pytest.skip(f"needs {path} (the paper's Fig. 6 rig frames)")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None and bgr.shape[:2] == (429, 526), path
    c0, r0, c1, r1 = CROP
    raw = cv2.cvtColor(bgr[r0:r1, c0:c1], cv2.COLOR_BGR2RGB)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    w = c1 - c0
    paper = {k: grey[r0:r1, a : a + w] > 128 for k, a in PANELS.items()}
    return raw, paper


def _largest(mask):
    n, labels, stats, cents = cv2.connectedComponentsWithStats((mask > 0).astype(np.uint8))
    assert n > 1, "nothing segmented"
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == k, int(stats[k, cv2.CC_STAT_AREA]), cents[k]


def _paper_blob(m):
    """Centroid of the paper mask's white blob in the frame (not the panel's digit label,
    which sits at rows > 140)."""
    n, _, stats, cents = cv2.connectedComponentsWithStats(m[:140].astype(np.uint8))
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return cents[k]


def test_spring_is_large_elongated_component(figure):
    raw, paper = figure
    comp, area, c = _largest(segment(raw, RIG_FIG6_HSV["spring"], "close"))
    ys, xs = np.nonzero(comp)
    ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys])))
    elong = float(np.sqrt(ev[1] / ev[0]))
    print(f"spring: {area} px, elongation {elong:.2f}, centroid {c.round(1)}")
    # measured 887 px after closing (the paper's mask 1: 2 x ~350 px, split where the stem
    # crosses it), spanning ~88 x 32 px; principal axis ratio 4.75 (a band across the robot)
    assert area > 500
    assert elong > 3.0
    assert xs.max() - xs.min() > 70 and ys.max() - ys.min() < 40
    # registration on the paper's mask 1: best overlap within 2 px of no shift, high score
    p1 = paper[1][:140].astype(np.float32)
    m = comp[:140].astype(np.float32)
    best = max(
        (
            float((np.roll(m, (dy, dx), (0, 1)) * p1).sum() / np.sqrt(m.sum() * p1.sum())),
            dx,
            dy,
        )
        for dy in range(-4, 5)
        for dx in range(-4, 5)
    )
    print(f"mask-1 registration: score {best[0]:.2f} at shift {best[1:]}")
    assert best[0] > 0.7 and abs(best[1]) <= 2 and abs(best[2]) <= 1


def test_rig_saved_thresholds_fragment_spring(figure):
    """The rig's saved range (FACTS) on this printed frame: the spring's largest piece is
    under half of the tuned class's (measured 348 vs 887 px): why the tuned class exists."""
    raw, _ = figure
    _, saved, _ = _largest(segment(raw, RIG_SAVED_SPRING_HSV, "none"))
    _, tuned, _ = _largest(segment(raw, RIG_FIG6_HSV["spring"], "close"))
    assert saved < 0.5 * tuned


@pytest.mark.parametrize("which,panel", [("probe", 2), ("body", 3)])
def test_fiducials_at_paper_masks(figure, which, panel):
    """A small round blob at the paper's mask centroid (measured offsets 1.1 px for the
    probe fiducial, 0.6 px for the body fiducial; bound 2 px)."""
    raw, paper = figure
    comp, area, c = _largest(segment(raw, RIG_FIG6_HSV[which], "open"))
    ys, xs = np.nonzero(comp)
    ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys])))
    want = _paper_blob(paper[panel])
    print(f"{which}: {area} px at {c.round(2)}, paper {want.round(2)}")
    assert 10 <= area <= 80  # the paper's masks: 49 and 47 px
    assert np.sqrt(ev[1] / ev[0]) < 1.6  # round
    assert np.hypot(*(c - want)) < 2.0
