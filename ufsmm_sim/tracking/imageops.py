"""Small image helpers shared by the colour tracker's modules."""

from __future__ import annotations

import math

import cv2
import numpy as np

KERNEL_3 = np.ones((3, 3), np.uint8)
"""3 x 3 structuring element (one pixel of dilation or erosion in every direction)."""


def quantile(a: np.ndarray, q: float) -> float:
    """The ``q`` quantile (nearest rank) of the values of ``a``.

    ``np.percentile`` costs ~50 us per call on small arrays; a partition costs a few, and a
    histogram (uint8 data, large arrays) a few more for 40 000 values instead of ~200."""
    a = np.asarray(a).ravel()
    if a.size == 0:
        raise ValueError("quantile of an empty array")
    k = min(a.size - 1, max(0, round(q * (a.size - 1))))
    if a.dtype == np.uint8 and a.size > 2048:
        return float(np.searchsorted(np.cumsum(np.bincount(a, minlength=256)), k + 1))
    return float(np.partition(a, k)[k])


def line_kernel(v: np.ndarray) -> np.ndarray | None:
    """Structuring element: a line through its centre along ``v`` (2,) px (column, row),
    as long as ``v``; None when ``v`` is shorter than one pixel.

    Dilating a mask with it smears the mask as motion blur of that vector does; eroding
    keeps only the pixels that stay inside the mask over the whole smear."""
    length = float(np.hypot(v[0], v[1]))
    if length < 1.0:
        return None
    k = math.ceil(0.5 * length)
    ker = np.zeros((2 * k + 1, 2 * k + 1), np.uint8)
    d = 0.5 * np.asarray(v, dtype=float)
    cv2.line(ker, (round(k - d[0]), round(k - d[1])), (round(k + d[0]), round(k + d[1])), 1, 1)
    return ker
