"""Colour unmixing of a fiducial's pixels: the fraction of the fiducial in each pixel.

A pixel near a fiducial is a linear mixture of the few colours found around it at rest: the
fiducial's own colour ``F``, the dark silicon it sits on ``D`` and, where they are near, the
backlit background ``B`` and the spring ``S``. Motion blur, defocus and partial pixel cover
only re-mix these colours, linearly (the exposure integrates light), so the fraction of
``F`` in a pixel is one linear function of its RGB, ``a_F = n . (p / g - D)`` (``n``: the
first row of the pseudo-inverse of ``[F - D, B - D, S - D]``; ``g``: the illumination gain
relative to the baseline), whatever the blur. :mod:`~ufsmm_sim.tracking.blobs` sums it into
a fiducial's mass, centroid and moments.

Every colour in the mixture costs noise (the four-colour unmixing of the probe fiducial is
~3x noisier per pixel than fiducial-against-silicon). A fiducial sits on a rim of dark
silicon that moves with it (the probe's disc: 4 px), so a support that stays within the rim
(:data:`MIX_MARGIN_PX` inside it) is unmixed against the silicon alone, exactly and with
the least noise; blurred supports that reach beyond it are unmixed against all colours.

Colours are RGB 0-255; images RGB ``uint8`` (h, w, 3).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.tracking.colours import HSVBox
from ufsmm_sim.tracking.imageops import KERNEL_3, quantile
from ufsmm_sim.tracking.segment import components, in_boxes, pick

MAX_FRACTION_GAIN = 1 / 30
"""Largest allowed norm of the unmixing row, per DN: 3 DN of sensor noise then moves a
pixel's fiducial fraction by at most 0.1. Colours that would make the unmixing noisier than
this (too close to the others) are dropped from the mixture."""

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
        :data:`MAX_FRACTION_GAIN`. Beyond the rim all of them are unmixed in every pixel:
        which of them a pixel holds depends on the blur, and unmixing a colour that is
        absent costs only noise, while leaving out one that is present biases the fraction
        (pink projects almost fully onto orange).
    rim_px : float
        Width of the dark silicon that surrounds the fiducial on the robot, px (see
        :meth:`fraction`).
    """

    def __init__(self, fiducial, dark, others=(), rim_px: float = 0.0) -> None:
        self.fiducial = np.asarray(fiducial, dtype=float)
        self.dark = np.asarray(dark, dtype=float)
        self.rim_px = float(rim_px)
        fd = self.fiducial - self.dark
        self._n2 = fd / (fd @ fd)  # fiducial and silicon only: the least noisy unmixing
        if np.linalg.norm(fd) < 10.0:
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
