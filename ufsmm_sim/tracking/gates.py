"""Plausibility gates of the colour tracker: when a frame must say ``ok=False``.

Each gate compares a blur-invariant measurement of this frame with its baseline value (the
undeformed start-up frames) and returns a reason string when it fails, else None. Together
they reject occlusion (a part or obstacle over a fiducial, something lying on the frame) and
implausible geometry, but not motion blur:

- fiducial mass (:func:`fiducial_gate`): the summed fiducial fraction of
  :mod:`ufsmm_sim.tracking.blobs` is the fiducial's visible area whatever the blur; covered
  by a part it drops, merged with something of its colour it grows;
- rigid footprint darkness (:func:`rigid_darkness`): the frame boxes and the Ni body at the
  measured pose, eroded by the blur expected there, must stay as dark as at baseline;
  something lying on them (lighter than silicon) lowers it, something dark touching them
  from outside cannot change it;
- the robot inside the image (:func:`inside_image`), the deflection within the hard stops
  (:func:`deflection_gate`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.pixels import robot_vec_to_px
from ufsmm_sim.tracking.imageops import KERNEL_3, line_kernel
from ufsmm_sim.tracking.layout import RobotLayout

DEFLECTION_MARGIN_PX = 2.0
"""A deflection beyond the hard stop by more than this is reported as implausible."""

FIDUCIAL_MASS_RANGE = (0.8, 1.25)
"""Allowed ratio of a fiducial's mass (visible area) to its baseline value (occlusion /
merge)."""

RIGID_MASS_TOL = 0.08
"""Allowed relative drop of the rigid footprint's mean darkness from the baseline (occlusion:
a part lying on the frame); a rise is not checked (a footprint cannot get darker than
silicon, and something touching from outside is not in it)."""

MIN_FOOTPRINT_PX = 50
"""Fewest footprint pixels (after the blur erosion) the darkness check needs."""


def fiducial_gate(name: str, mass: float, mass0: float) -> tuple[str | None, float]:
    """Mass of fiducial ``name`` against its baseline ``mass0`` (px^2).

    Returns
    -------
    (reason, quality)
        ``reason`` is None when it passes; quality falls from 1 (equal) to 0 (at a bound).
    """
    lo, hi = FIDUCIAL_MASS_RANGE
    ratio = mass / mass0
    if ratio < lo:
        return f"{name} fiducial occluded (area x{ratio:.2f})", 0.0
    if ratio > hi:
        return f"{name} fiducial merged (area x{ratio:.2f})", 0.0
    return None, 1 - abs(math.log(ratio)) / math.log(hi)


def rigid_gate(darkness: float, darkness0: float) -> tuple[str | None, float]:
    """Rigid-footprint darkness against its baseline: ``(reason or None, quality)``."""
    rel = darkness / darkness0 - 1 if darkness0 > 0 else -1.0
    if rel < -RIGID_MASS_TOL:
        return f"robot silhouette occluded ({rel:+.1%} of its dark area)", 0.0
    return None, 1 - min(abs(rel), RIGID_MASS_TOL) / RIGID_MASS_TOL


def deflection_gate(defl: np.ndarray, limit: np.ndarray) -> str | None:
    """A deflection (2,) px beyond the hard stops ``limit`` (2,) px + the margin."""
    if abs(defl[0]) > limit[0] + DEFLECTION_MARGIN_PX or abs(defl[1]) > limit[1] + (
        DEFLECTION_MARGIN_PX
    ):
        return f"implausible deflection ({defl[0]:.1f}, {defl[1]:.1f}) px beyond the hard stop"
    return None


def inside_image(layout: RobotLayout, origin: np.ndarray, theta: float, size) -> bool:
    """Whether the rigid region at pose ``(origin, theta)`` (image px) lies in an image of
    ``size = (w, h)``."""
    pts = origin + robot_vec_to_px(layout.rigid_region, theta)
    return bool(
        np.all(pts >= 0) and np.all(pts[:, 0] <= size[0] - 1) and np.all(pts[:, 1] <= size[1] - 1)
    )


def rigid_darkness(
    grey: np.ndarray,
    layout: RobotLayout,
    origin: np.ndarray,
    theta: float,
    body: np.ndarray,
    probe: np.ndarray,
    background: float,
    blur: np.ndarray | None = None,
    blur_turn_px: float = 0.0,
) -> float:
    """Mean darkness (0 background .. 1 silicon) over the robot's rigid footprint.

    The footprint is :attr:`RobotLayout.rigid_core` at the measured pose, with the fiducials
    and the probe (which a -y deflection brings over the Ni body) left out, eroded by the
    expected motion blur: along ``blur`` (2,) px (translation, exposure x image velocity)
    and by ``blur_turn_px`` in every direction (turning), so that every pixel left is fully
    inside the silhouette during the whole exposure. Only the robot's own pixels count:
    something touching it from outside cannot change this, something lying on it lowers it.
    Darkness is ``(background - v) / (background - dark)`` clipped to [0, 1], ``dark`` the
    30th percentile of the footprint's grey levels ``v``.

    Parameters
    ----------
    grey : ndarray, shape (h, w), uint8
    layout : RobotLayout
    origin, body, probe : ndarray, shape (2,)
        Robot origin and the fiducial centroids, image px.
    theta : float
        Heading, rad.
    background : float
        Grey level of the backlight around the robot.
    blur : ndarray, shape (2,), optional
    blur_turn_px : float

    Returns
    -------
    float
        0 when there is too little footprint or contrast to judge.
    """
    H, W = grey.shape[:2]
    sc = 16  # fillPoly sub-pixel precision (shift=4)
    polys = origin + robot_vec_to_px(np.stack(layout.rigid_core), theta)  # (n, 4, 2)
    allp = polys.reshape(-1, 2)
    xa, ya = np.maximum(np.floor(allp.min(axis=0)).astype(int), 0)
    xb, yb = np.minimum(np.ceil(allp.max(axis=0)).astype(int) + 1, (W, H))
    if xb - xa < 8 or yb - ya < 8:
        return 0.0
    off = np.array([xa, ya], dtype=float)
    pm = np.zeros((yb - ya, xb - xa), np.uint8)
    # one polygon per call: a call with several fills their overlaps even-odd, which left
    # the Ni body (it overlaps the rear plate) out of the footprint before
    for q in np.round((polys - off) * sc).astype(np.int32):
        cv2.fillPoly(pm, [q], 1, shift=4)
    ker = None if blur is None else line_kernel(np.asarray(blur, dtype=float))
    if ker is not None:
        pm = cv2.erode(pm, ker)
    if blur_turn_px >= 1.0:
        pm = cv2.erode(pm, KERNEL_3, iterations=math.ceil(0.5 * blur_turn_px))
    for c_, rad in (
        (body, layout.fiducial_radius + 2.0),
        (probe, layout.probe_disc_radius + 4.0),
    ):
        cc = tuple(int(round(x)) for x in (np.asarray(c_) - off) * sc)
        cv2.circle(pm, cc, int(round(rad * sc)), 0, -1, shift=4)
    probe_polys = probe - off + robot_vec_to_px(np.stack(layout.probe_boxes), theta)
    for q in np.round(probe_polys * sc).astype(np.int32):
        cv2.fillPoly(pm, [q], 0, shift=4)
    # one 256-bin histogram of the footprint's grey levels gives both the percentile and
    # the mean darkness (boolean indexing of ~20 000 pixels costs ~10x more)
    hist = cv2.calcHist([grey[ya:yb, xa:xb]], [0], pm, [256], [0, 256]).ravel()
    n = float(hist.sum())
    if n < MIN_FOOTPRINT_PX:
        return 0.0
    dark = float(np.searchsorted(np.cumsum(hist), 0.3 * n))
    if background - dark < 40:
        return 0.0
    levels = np.arange(256, dtype=np.float64)
    return float(hist @ np.clip((background - levels) / (background - dark), 0.0, 1.0) / n)
