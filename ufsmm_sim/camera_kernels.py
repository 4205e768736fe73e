"""Compiled per-pixel passes of the camera twin's effects (issue 18: camera speed).

The sensor noise of :class:`ufsmm_sim.camera.CameraTwin` was three OpenCV passes over the
frame and two temporary images: a table of the noise sigma per grey level (``LUT``), the
product with a bank of standard normal samples (``multiply`` to int16) and the sum with the
image (``addWeighted``, rounding to nearest, ties to even, and saturating to 0-255). All
three depend on only two bytes per pixel, the grey level ``v`` and the bank's sample ``n``
(int8), so the result is a table of 256 x 256 entries computed once per noise setting with
the same float32 arithmetic (:func:`noise_table`) and one look-up per pixel
(:func:`apply_noise`): the same frames, in one pass (0.37 against 0.69 ms for a 512 px
window on one core, 2.0 against 3.2 ms for a full frame).

Numba (``nogil``, cached on disk after the first compile), as the allocation kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "fastmath": False}


def noise_table(lut: np.ndarray, beta: float) -> np.ndarray:
    """The noisy grey level of every (level, sample) pair, shape (256 * 256,), uint8.

    Entry ``v * 256 + n + 128`` is what OpenCV's ``addWeighted(v, 1, k, beta, 0)`` gives
    for the int16 product ``k = lut[v] * n``: ``v + k * beta`` in float32, rounded to
    nearest (ties to even) and saturated to 0-255.

    Parameters
    ----------
    lut : ndarray, shape (256,), uint8
        Noise sigma of each grey level in steps of ``1 / scale`` DN.
    beta : float
        DN per unit of ``k`` (``1 / (scale * NORMAL_STEPS)``).
    """
    lut = np.asarray(lut)
    if lut.shape != (256,):
        raise ValueError(f"lut must have 256 entries, got shape {lut.shape}")
    v = np.arange(256, dtype=np.float32)[:, None]
    k = (lut.astype(np.int32)[:, None] * np.arange(-128, 128, dtype=np.int32)[None, :]).astype(
        np.float32
    )
    t = v * np.float32(1.0) + k * np.float32(beta) + np.float32(0.0)
    return np.clip(np.rint(t), 0, 255).astype(np.uint8).ravel()


@njit(**_JIT)
def _apply(flat, normal, table, out):  # pragma: no cover - compiled
    for i in range(flat.size):
        out[i] = table[np.int32(flat[i]) * 256 + np.int32(normal[i]) + 128]


def apply_noise(img: np.ndarray, normal: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``img`` with the sensor noise of ``normal`` through ``table`` (:func:`noise_table`).

    Parameters
    ----------
    img : ndarray, uint8, any shape, C-contiguous
        Pre-noise grey levels.
    normal : ndarray, shape (img.size,), int8
        Standard normal samples times ``NORMAL_STEPS``.
    table : ndarray, shape (65536,), uint8

    Returns
    -------
    ndarray, uint8, the shape of ``img`` (a new array)
    """
    if img.dtype != np.uint8 or normal.dtype != np.int8 or normal.size != img.size:
        raise ValueError("apply_noise needs a uint8 image and int8 samples of its size")
    flat = np.ascontiguousarray(img).reshape(-1)
    out = np.empty(img.shape, np.uint8)
    _apply(flat, np.ascontiguousarray(normal).reshape(-1), table, out.reshape(-1))
    return out
