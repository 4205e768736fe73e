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
A pixel near a fiducial is a linear mixture of the few colours found around it at rest: the
fiducial's own colour ``F``, the dark silicon it sits on ``D`` and, where they are near, the
backlit background ``B`` and the spring ``S``. Motion blur, defocus and partial pixel cover
only re-mix these colours, linearly (the exposure integrates light). The fraction of ``F`` in
a pixel is therefore one linear function of its RGB, ``a_F = n . (p / g - D)`` (``n``: the
first row of the pseudo-inverse of ``[F - D, B - D, S - D]``; ``g``: the illumination gain
relative to the baseline, from the background level), whatever the blur. Summed over the
blob it is the fiducial's area in pixels (its *mass*), which blur does not change; its
centroid is the fiducial's position at mid-exposure; its second moments grow by ``L^2 / 12``
along the motion only (``L``: blur length) and stay those of the still disc across it.
The support of the sum is the class component (the pixels more than ~30 % covered) dilated
by 1 px and by ``L / 2`` along the blur, ``L`` predicted from the tracked motion (exposure x
image velocity); without a prediction it is dilated by 3 px in every direction, which holds
the blur tails up to 8 px (12 mm/s over a 4 ms exposure) at the cost of more noise, and the
tracker measures again on the tight support if the blob's spread shows no blur.

Every colour in the mixture costs noise (the four-colour unmixing of the probe fiducial is
~3x noisier per pixel than fiducial-against-silicon). A fiducial sits on a rim of dark
silicon that moves with it (the probe's disc: 4 px), so a support that stays within the rim
(:data:`MIX_MARGIN_PX` inside it) is unmixed against the silicon alone, exactly and with
the least noise; blurred supports that reach beyond it are unmixed against all colours.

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
from ufsmm_sim.tracking.imageops import KERNEL_3, line_kernel, quantile
from ufsmm_sim.tracking.segment import in_boxes

MAX_FRACTION_GAIN = 1 / 30
"""Largest allowed norm of the unmixing row, per DN: 3 DN of sensor noise then moves a
pixel's fiducial fraction by at most 0.1. Colours that would make the unmixing noisier than
this (too close to the others) are dropped from the mixture."""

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


MIX_MARGIN_PX = 2.5
"""Margin between a support's reach and the fiducial's dark rim for the two-colour unmixing:
the class component ends ~0.5 px outside the fiducial's edge (at ~30 % cover), and defocus
(2 sigma of the twin's 0.6 px) and edge aliasing bring the rim's outer colours ~1.7 px in."""


class FiducialColours:
    """The colours a pixel near one fiducial mixes, and the linear unmixing of its fraction.

    Parameters
    ----------
    fiducial, dark : array_like, shape (3,)
        RGB (0-255) of the fiducial and of the dark silicon it sits on, at the baseline.
    others : list of array_like, shape (3,)
        Further colours found near the fiducial at rest (background, spring), nearest
        first; the farthest are dropped while the unmixing would be noisier than
        :data:`MAX_FRACTION_GAIN`. All of them are unmixed in every pixel: which of them a
        pixel can hold depends on the blur and the deflection (a probe's disc moves over the
        spring), and unmixing a colour that is absent costs only noise, while leaving out
        one that is present biases the fraction (pink projects almost fully onto orange).
    """

    def __init__(self, fiducial, dark, others=(), rim_px: float = 0.0) -> None:
        self.fiducial = np.asarray(fiducial, dtype=float)
        self.dark = np.asarray(dark, dtype=float)
        self.rim_px = float(rim_px)
        fd = self.fiducial - self.dark
        self._n2 = fd / (fd @ fd)  # fiducial and silicon only: the least noisy unmixing
        if np.linalg.norm(self.fiducial - self.dark) < 10.0:
            raise ValueError(
                f"fiducial colour {self.fiducial.round(1)} is within 10 DN of its surround "
                f"{self.dark.round(1)}: nothing to measure"
            )
        others = [np.asarray(c, dtype=float) for c in others]
        while True:
            cols = [self.fiducial - self.dark] + [c - self.dark for c in others]
            n = np.linalg.pinv(np.stack(cols, axis=1))[0]
            if np.linalg.norm(n) <= MAX_FRACTION_GAIN or not others:
                break
            others.pop()
        self.others = others
        self.n = n
        self._nd = float(n @ self.dark)

    def fraction(self, rgb: np.ndarray, gain: float = 1.0, reach: float = math.inf) -> np.ndarray:
        """Fiducial fraction of each pixel of ``rgb`` (h, w, 3), float32 (h, w), unclipped.

        ``gain`` is the illumination relative to the baseline (vignetting, lamp drift).
        ``reach`` is how far (px) the measured support extends beyond the fiducial's edge:
        within the dark rim that surrounds the fiducial on the robot itself (``rim_px``, from
        the geometry: it moves with the fiducial whatever the deflection) a pixel can only
        mix the fiducial with silicon, and the two-colour unmixing, about 3x less noisy
        than the full one, is exact."""
        if reach + MIX_MARGIN_PX <= self.rim_px:
            n, nd = self._n2, float(self._n2 @ self.dark)
        else:
            n, nd = self.n, self._nd
        m = np.array([[*(n / gain), -nd]], np.float32)  # affine: n . p / g - n . D
        return cv2.transform(rgb.astype(np.float32), m)


def learn_colours(
    rgb: np.ndarray, comp: np.ndarray, others=(), rim_px: float = 0.0
) -> FiducialColours:
    """The :class:`FiducialColours` of a fiducial at rest.

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
        Patch holding the fiducial's component and at least 3 px around it.
    comp : ndarray, shape (h, w), bool
        The fiducial's class component.
    others : list of ndarray, shape (3,)
        Further colours found near it, nearest first.
    rim_px : float
        Width of the dark silicon around the fiducial on the robot (see
        :meth:`FiducialColours.fraction`), px.

    ``F`` is the mean colour of the component eroded by 1 px (pixels blended with the
    surround left out), ``D`` the per-channel median of the darker half of the ring 2-3 px
    outside it.
    """
    comp8 = comp.astype(np.uint8)
    core = cv2.erode(comp8, KERNEL_3).astype(bool)
    if core.sum() < 5:
        core = comp.astype(bool)
    ring = cv2.dilate(comp8, KERNEL_3, iterations=3).astype(bool)
    ring &= ~cv2.dilate(comp8, KERNEL_3, iterations=1).astype(bool)
    if not ring.any():
        raise ValueError("no pixels around the fiducial to learn its surround from")
    # the darker half of the ring: a probe disc's dark rim is only ~4 px wide, and what
    # lies beyond it (spring, background) must not tint the silicon's colour
    ring_rgb = rgb[ring].astype(float)
    lum = ring_rgb.sum(axis=1)
    dark = np.median(ring_rgb[lum <= np.median(lum)], axis=0)
    return FiducialColours(rgb[core].mean(axis=0), dark, others, rim_px)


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


def learn_fiducial_colours(
    rgb: np.ndarray,
    grey: np.ndarray,
    hsv: np.ndarray,
    classes: dict[str, list[HSVBox]],
    area_range: tuple[float, float],
    near_px: float,
    rims_px: dict[str, float],
) -> dict[str, FiducialColours] | None:
    """Each fiducial's :class:`FiducialColours`, learnt on a frame of the robot at rest.

    Parameters
    ----------
    rgb, grey, hsv : ndarray
        The window, (h, w, 3) RGB uint8, (h, w) grey uint8 and (h, w, 3) HSV.
    classes : dict
        HSV classes ``"body"``, ``"probe"`` and ``"spring"``.
    area_range : (float, float)
        Plausible fiducial component areas, px^2.
    near_px : float
        Colours found within this distance of a fiducial's component join its mixture, px.
    rims_px : dict
        ``{"body": ..., "probe": ...}``: width of the dark silicon around each fiducial on
        the robot, px (:attr:`ufsmm_sim.tracking.layout.RobotLayout.fiducial_rims`).

    Returns
    -------
    dict or None
        ``{"body": ..., "probe": ...}``, or None if a fiducial is not found.

    The background colour is the median of the window's bright pixels (the backlight fills
    most of a search window), the spring's the mean of its class's eroded pixels.
    """
    level = quantile(grey[::4, ::4], 0.75)
    bright = grey >= level - 10
    background = np.median(rgb[bright], axis=0)
    spring = in_boxes(hsv, classes["spring"])
    spring = cv2.erode(cv2.morphologyEx(spring, cv2.MORPH_OPEN, KERNEL_3), KERNEL_3) > 0
    spring_rgb = rgb[spring].mean(axis=0) if spring.any() else None
    out = {}
    for which in ("body", "probe"):
        labels, stats, cents = components(hsv, classes[which])
        k = pick(stats, cents, area_range)
        if k is None:
            return None
        comp = labels == k
        dist = cv2.distanceTransform((~comp).astype(np.uint8), cv2.DIST_L2, 3)
        fid_grey = float(np.median(grey[comp]))
        found = []
        # background: brighter than halfway from the fiducial to the backlight
        for where, colour in (
            (grey > 0.5 * (fid_grey + level), background),
            (spring, spring_rgb),
        ):
            d = np.sort(dist[where & ~comp & (dist <= near_px)])
            if colour is not None and d.size >= 3:
                found.append((float(d[2]), colour))  # the 3rd nearest: not a stray pixel
        others = [c for _, c in sorted(found, key=lambda f: f[0])]
        out[which] = learn_colours(rgb, comp, others, rims_px[which])
    return out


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
