"""Fiducial blobs: find a fiducial's pixels by colour class, then measure it by unmixing.

Finding
-------
``inRange`` of the class's HSV boxes, a 3 x 3 opening (drops noise specks), connected
components; the caller picks the component (plausible area, plausible distance from the body
fiducial). For a search of a whole frame, :func:`coarse_pairs` does the same on every 4th
pixel of it and pairs body and probe candidates by their distance, so that the
full-resolution work stays in small patches around the candidates.

Measuring (blur-invariant)
--------------------------
Each pixel's fiducial fraction comes from :mod:`~ufsmm_sim.tracking.unmix` (linear colour
unmixing, exact whatever the blur). Summed over the blob it is the fiducial's area in pixels
(its *mass*), which blur does not change; its centroid is the fiducial's position at
mid-exposure; its second moments grow by ``L^2 / 12`` along the motion only (``L``: blur
length) and stay those of the still disc across it. The support of the sum is the class
component (the pixels more than ~30 % covered) dilated by 1 px and by ``L / 2`` along the
blur, ``L`` predicted from the tracked motion (exposure x image velocity); without a
prediction it is dilated by 3 px in every direction, which holds the blur tails up to 8 px
(12 mm/s over a 4 ms exposure) at the cost of more noise, and the blob is measured again on
the tight support if its spread shows no blur.

The earlier weighting (a projection on the axis from the blob's surrounding colour to its
mean colour) assumed a uniform surround: under blur the surround mixes dark disc, spring and
background, dark pixels projected as fiducial, and a blurred blob "grew" by x1.3-1.9.

Arrays: RGB ``uint8`` (h, w, 3); coordinates (column, row) of the array given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ufsmm_sim.tracking.colours import HSVBox
from ufsmm_sim.tracking.imageops import KERNEL_3, line_kernel
from ufsmm_sim.tracking.segment import components, in_boxes, pick
from ufsmm_sim.tracking.unmix import FiducialColours

SUPPORT_GROW_PX = 1
"""The measured support reaches this far beyond the class component (defocus, aliasing).

The class component holds the pixels more than ~30 % covered (a fiducial mixed with black
keeps its hue and saturation, and its value stays in range down to ~0.3); with the twin's
0.6 px defocus a pixel 1.5 px outside the edge is 0.6 % covered, so one pixel of support
holds the fiducial, and every further ring only adds noise to the centroid."""


@dataclass(frozen=True)
class Blob:
    """One measured fiducial.

    Attributes
    ----------
    c, r : float
        Centroid of the fiducial fraction, column and row of the array it was measured in.
    mass : float
        Sum of the fiducial fraction, px^2 (the fiducial's visible area; blur-invariant).
    cov : ndarray, shape (2, 2)
        Second central moments of the fraction, px^2 ((cc, cr), (cr, rr)).
    at_border : bool
        The blob's support touched the edge of the array (it may be cut).
    """

    c: float
    r: float
    mass: float
    cov: np.ndarray
    at_border: bool

    @property
    def xy(self) -> np.ndarray:
        """Centroid ``(c, r)``, shape (2,)."""
        return np.array([self.c, self.r])

    def shifted(self, dc: float, dr: float) -> Blob:
        """The same blob in an array whose origin is ``(-dc, -dr)`` from this one's."""
        return Blob(self.c + dc, self.r + dr, self.mass, self.cov, self.at_border)

    def blur(self, still_spread: float = 0.0) -> np.ndarray:
        """Blur vector (2,) px that the moments show beyond those of the still blob.

        A line blur of length ``L`` adds ``L^2 / 12`` to the second moment along it and
        nothing across, so the spread (trace of the moments, which no rotation changes)
        grows by ``L^2 / 12``: ``L = sqrt(12 (spread - still_spread))``, along the moments'
        major axis (sign arbitrary). ``still_spread``: the blob's spread at rest (px^2); a
        disc's own is ``r^2 / 2`` plus defocus."""
        (a, b), (_, c) = self.cov
        t = 0.5 * math.atan2(2 * b, a - c)
        length = math.sqrt(12.0 * max(0.0, a + c - still_spread))
        return length * np.array([math.cos(t), math.sin(t)])

    @property
    def spread(self) -> float:
        """Trace of the second moments, px^2 (``r^2 / 2`` for a sharp disc of radius r)."""
        return float(self.cov[0, 0] + self.cov[1, 1])


SEARCH_GROW_PX = 2
"""Extra support (px) of a fiducial measured without a predicted blur: holds the tails of a
blob blurred by up to ~8 px (12 mm/s over the 4 ms exposure)."""

RESTING_BLUR_PX = 2.0
"""A fiducial whose spread shows less blur than this (the estimate's noise floor) is taken as
at rest when no blur is predicted."""


def support_pad(blur_len: float, grow: int = SUPPORT_GROW_PX) -> int:
    """Pixels needed around a component's bounding box to hold its measured support (the
    component dilated by ``grow`` px and by a blur of ``blur_len`` px), with 1 px spare."""
    return grow + 1 + math.ceil(0.5 * blur_len)


def measure(
    rgb: np.ndarray,
    comp: np.ndarray,
    colours: FiducialColours,
    gain: float = 1.0,
    blur: np.ndarray | None = None,
    grow: int = SUPPORT_GROW_PX,
) -> Blob | None:
    """Measure a fiducial from its class component (see the module docstring).

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
        A patch around the component, at least :func:`support_pad` px beyond it.
    comp : ndarray, shape (h, w), bool or uint8
        The component's pixels.
    colours : FiducialColours
    gain : float
        Illumination relative to the baseline.
    blur : ndarray, shape (2,), optional
        Expected blur vector (exposure x image velocity), px: the support is widened by it.
    grow : int
        Further widening of the support in every direction, px.

    Returns
    -------
    Blob or None
        None if nothing of the fiducial's colour is there.
    """
    sup = comp.astype(np.uint8)
    ker = None if blur is None else line_kernel(np.asarray(blur, dtype=float))
    if ker is not None:
        sup = cv2.dilate(sup, ker)
    sup = cv2.dilate(sup, KERNEL_3, iterations=grow)
    reach = grow + (0.0 if ker is None else 0.5 * float(np.hypot(*blur)))
    w = cv2.min(cv2.max(colours.fraction(rgb, gain, reach), 0.0), 1.0)
    m = cv2.moments(cv2.multiply(w, sup, dtype=cv2.CV_32F))
    if m["m00"] <= 1e-6:
        return None
    at_border = bool(sup[0].any() or sup[-1].any() or sup[:, 0].any() or sup[:, -1].any())
    m00 = m["m00"]
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m00
    return Blob(m["m10"] / m00, m["m01"] / m00, float(m00), cov, at_border)


def find_fiducial(
    rgb: np.ndarray,
    boxes: list[HSVBox],
    colours: FiducialColours,
    area_range: tuple[float, float],
    *,
    hsv: np.ndarray | None = None,
    near: np.ndarray | None = None,
    gate: float = 20.0,
    anchor: np.ndarray | None = None,
    dist_range: tuple[float, float] | None = None,
    gain: float = 1.0,
    blur: np.ndarray | None = None,
    still_spread: float | None = None,
) -> Blob | None:
    """Find one fiducial in ``rgb`` and measure it (:func:`pick`, then :func:`measure`).

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
        The search window.
    boxes : list of HSV boxes
        The fiducial's class.
    colours : FiducialColours
    area_range : (float, float)
        Plausible component areas, px^2.
    hsv : ndarray, shape (h, w, 3), optional
        HSV of ``rgb`` (needed when ``near`` is None).
    near : ndarray, shape (2,), optional
        Look only within ``gate`` px (plus the support's pad) of this point; a component too
        close to the edge of that patch gives None (the caller searches the window).
    anchor, dist_range : optional
        Keep components whose centroid lies ``dist_range`` px from ``anchor`` (2,).
    gain : float
        Illumination relative to the baseline.
    blur : ndarray, shape (2,), optional
        Predicted blur vector, px. Without it the support is :data:`SEARCH_GROW_PX` wider,
        and if the blob's spread then shows less than :data:`RESTING_BLUR_PX` of blur
        beyond ``still_spread`` (its spread at rest), it is measured again on the tight
        support.

    Returns
    -------
    Blob or None
        In ``rgb`` coordinates; ``at_border`` when its support was cut by the window.
    """
    grow = SUPPORT_GROW_PX if blur is not None else SUPPORT_GROW_PX + SEARCH_GROW_PX
    pad = support_pad(0.0 if blur is None else float(np.hypot(*blur)), grow)
    H, W = rgb.shape[:2]
    if near is not None:
        half = gate + pad
        xa, ya = int(max(0, near[0] - half)), int(max(0, near[1] - half))
        xb, yb = int(min(W, near[0] + half + 1)), int(min(H, near[1] + half + 1))
        if xb - xa < 8 or yb - ya < 8:
            return None
        hsv = cv2.cvtColor(rgb[ya:yb, xa:xb], cv2.COLOR_RGB2HSV)
    else:
        if hsv is None:
            raise ValueError("find_fiducial needs the window's HSV to search it all")
        xa, ya, xb, yb = 0, 0, W, H
    labels, stats, cents = components(hsv, boxes)
    anchor_xy = None if anchor is None else np.asarray(anchor) - (xa, ya)
    k = pick(stats, cents, area_range, anchor_xy, dist_range)
    if k is None:
        return None
    x, y, w, h = stats[k, :4]
    pa, pb = max(0, x - pad), max(0, y - pad)
    pc, pd = min(xb - xa, x + w + pad), min(yb - ya, y + h + pad)
    cut = (pa, pb, pc, pd) != (x - pad, y - pad, x + w + pad, y + h + pad)
    if cut and near is not None:
        return None
    comp = labels[pb:pd, pa:pc] == k
    patch = rgb[ya + pb : ya + pd, xa + pa : xa + pc]
    blob = measure(patch, comp, colours, gain, blur, grow)
    if blob is not None and blur is None and still_spread is not None:
        # blur not predicted: the wide support's moments tell; at rest, measure again on
        # the tight support (less noise; the two-colour unmixing where the rim allows)
        seen = blob.blur(still_spread)
        if np.hypot(*seen) < RESTING_BLUR_PX:
            blob = measure(patch, comp, colours, gain, seen) or blob
    if blob is None or (near is not None and blob.at_border):
        return None
    blob = blob.shifted(xa + pa, ya + pb)
    if cut:
        blob = Blob(blob.c, blob.r, blob.mass, blob.cov, True)
    return blob


def coarse_pairs(
    rgb: np.ndarray,
    body_boxes: list[HSVBox],
    probe_boxes: list[HSVBox],
    dist_range: tuple[float, float],
    factor: int = 4,
    max_n: int = 3,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate (body, probe) fiducial centres in a whole frame, from every ``factor``-th
    pixel of it, full-resolution (column, row).

    A fiducial 13 px across holds about ``(13 / factor)^2`` samples of its own colour, so the
    class thresholds find it as they do at full resolution (sampling, unlike averaging,
    keeps the colour pure, and costs ~1/50 of an area-averaged resize). The largest
    ``max_n`` body components are each paired with the largest probe component at a
    distance within ``dist_range`` (px, full resolution); body candidates first by size.
    """
    h, w = rgb.shape[:2]
    # nearest-neighbour resize: sample i is pixel floor(i * w / (w // factor)) (a strided
    # copy of the same pixels costs ~10x more)
    small = cv2.resize(rgb, (w // factor, h // factor), interpolation=cv2.INTER_NEAREST)
    scale = np.array([w / (w // factor), h / (h // factor)])
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
    found = []
    for boxes in (body_boxes, probe_boxes):
        blobs = []
        mask = in_boxes(hsv, boxes)
        # contours cost ~10 us on a sparse mask, connected components ~0.5 ms
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for cnt in contours:
            x, y, bw, bh = cv2.boundingRect(cnt)
            m = cv2.moments(mask[y : y + bh, x : x + bw], binaryImage=True)
            c = np.array([x + m["m10"] / m["m00"], y + m["m01"] / m["m00"]])
            blobs.append((m["m00"], c * scale))
        blobs.sort(key=lambda a: -a[0])
        found.append(blobs[: 4 * max_n])
    pairs = []
    for _, b in found[0][:max_n]:
        near = [(a, p) for a, p in found[1] if dist_range[0] < np.hypot(*(p - b)) < dist_range[1]]
        if near:
            pairs.append((b, max(near, key=lambda ap: ap[0])[1]))
    return pairs
