"""HSV segmentation of the tracker's colour classes, and their start-up tuning.

A class is a list of ``(lo, hi)`` OpenCV HSV boxes (H 0-179, S and V 0-255); the defaults
live in :mod:`ufsmm_sim.tracking.colours`. Images are RGB ``uint8`` arrays of shape
``(h, w, 3)``; masks are ``uint8`` 0/255 arrays of shape ``(h, w)``.
"""

from __future__ import annotations

import cv2
import numpy as np

from ufsmm_sim.catalog import Robot, load_robot
from ufsmm_sim.tracking.colours import HSVBox, tracker_classes
from ufsmm_sim.tracking.imageops import KERNEL_3


def in_boxes(hsv: np.ndarray, boxes: list[HSVBox]) -> np.ndarray:
    """0/255 mask (h, w) of the pixels of an HSV image (h, w, 3) inside any of ``boxes``."""
    mask = None
    for lo, hi in boxes:
        m = cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
        mask = m if mask is None else cv2.bitwise_or(mask, m)
    return mask


def segment(rgb: np.ndarray, boxes: list[HSVBox], morph: str = "close") -> np.ndarray:
    """Binary (0/255) mask of one HSV class on an RGB image, cleaned by a 3 x 3 morphology.

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
    boxes : list of HSV boxes
    morph : {"close", "open", "none"}
        ``"close"`` (dilate then erode, the paper's order: joins a thin spring broken by
        noise), ``"open"`` (erode then dilate: drops specks) or ``"none"``.
    """
    ops = {"close": cv2.MORPH_CLOSE, "open": cv2.MORPH_OPEN, "none": None}
    if morph not in ops:
        raise ValueError(f"morph must be one of {sorted(ops)}, got {morph!r}")
    mask = in_boxes(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), boxes)
    if ops[morph] is not None:
        mask = cv2.morphologyEx(mask, ops[morph], KERNEL_3)
    return mask


def components(hsv: np.ndarray, boxes: list[HSVBox]):
    """Connected components (8-connected) of a class after a 3 x 3 opening.

    Returns ``(labels, stats, centroids)`` as ``cv2.connectedComponentsWithStats`` (row 0 is
    the background)."""
    mask = cv2.morphologyEx(in_boxes(hsv, boxes), cv2.MORPH_OPEN, KERNEL_3)
    _, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return labels, stats, cents


def pick(stats, cents, area_range, anchor=None, dist_range=None) -> int | None:
    """Label of the largest component with area in ``area_range`` (px^2) and, if ``anchor``
    (2,) is given, centroid distance from it in ``dist_range`` (px); None if there is none."""
    if len(stats) <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
    ok = (areas > area_range[0]) & (areas < area_range[1])
    if anchor is not None:
        dist = np.hypot(cents[1:, 0] - anchor[0], cents[1:, 1] - anchor[1])
        ok &= (dist > dist_range[0]) & (dist < dist_range[1])
    if not np.any(ok):
        return None
    return int(np.argmax(np.where(ok, areas, -1.0))) + 1


def autotune(frame, robot: int | Robot, margin: tuple[int, int, int] = (6, 40, 40)) -> dict:
    """HSV ranges tuned on a start-up frame of the undeformed robot.

    Method: segment each class with the wide default ranges, keep its largest component
    (eroded by one pixel so edge pixels blended with the surroundings do not widen the
    range), and set the range to the 1st-99th percentiles of its H, S and V widened by
    ``margin`` (hue wraps: red classes are tuned on hue shifted by 90). A class that is not
    found keeps its default.

    Returns
    -------
    dict
        ``{"spring": [...], "probe": [...], "body": [...]}`` for ``ColorTracker(hsv=...)``.
    """
    robot = robot if isinstance(robot, Robot) else load_robot(robot)
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    out = {}
    for name, boxes in tracker_classes(robot.spring_colour).items():
        mask = in_boxes(hsv, boxes)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
        if n <= 1:
            out[name] = boxes
            continue
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        core = cv2.erode((labels == k).astype(np.uint8), KERNEL_3).astype(bool)
        if core.sum() < 5:
            out[name] = boxes
            continue
        out[name] = _boxes_around(hsv[core].astype(int), margin)
    return out


def _boxes_around(px: np.ndarray, margin: tuple[int, int, int]) -> list[HSVBox]:
    """HSV boxes holding the 1st-99th percentiles of the pixels ``px`` (n, 3), widened by
    ``margin``; a red hue range that wraps past 179 becomes two boxes."""
    hue = px[:, 0]
    wraps = np.any(hue < 20) and np.any(hue > 160)
    if wraps:
        hue = (hue + 90) % 180
    lo = np.percentile(np.c_[hue, px[:, 1:]], 1, axis=0) - margin
    hi = np.percentile(np.c_[hue, px[:, 1:]], 99, axis=0) + margin
    slo, vlo = (int(max(0, x)) for x in lo[1:])
    shi, vhi = (int(min(255, x)) for x in hi[1:])
    hlo, hhi = int(lo[0]), int(hi[0])
    if wraps:
        hlo, hhi = hlo - 90, hhi - 90
    if hlo < 0:
        return [((180 + hlo, slo, vlo), (179, shi, vhi)), ((0, slo, vlo), (hhi, shi, vhi))]
    if hhi > 179:
        return [((hlo, slo, vlo), (179, shi, vhi)), ((0, slo, vlo), (hhi - 180, shi, vhi))]
    return [((hlo, slo, vlo), (hhi, shi, vhi))]
