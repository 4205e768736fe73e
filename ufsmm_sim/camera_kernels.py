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

The first pass over a rendered window is one compiled pass too (:func:`absorbance_lit`):
the GL rows flipped (GL reads the bottom row first), the backlight ``B - render`` of the
absorbance drawing and the illumination map (vignetting times the backlight ramp), the same
bytes as ``cv2.flip``, ``cv2.subtract`` and ``cv2.multiply`` to 8 bits one after the other.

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


@njit(**_JIT)
def _absorbance_lit(rows, back, light, out):  # pragma: no cover - compiled
    h = out.shape[0]
    w3 = out.shape[1] * out.shape[2]
    for r in range(h):
        src = rows[h - 1 - r].reshape(w3)
        gain = light[r].reshape(w3)
        dst = out[r].reshape(w3)
        for i in range(w3):
            a = max(back[i] - np.int16(src[i]), np.int16(0))
            dst[i] = np.uint8(min(np.rint(np.float32(a) * gain[i]), np.float32(255.0)))


def absorbance_lit(rows: np.ndarray, backlight, light: np.ndarray) -> np.ndarray:
    """The lit frame of an absorbance render, in one pass.

    Parameters
    ----------
    rows : ndarray, shape (h, w, 3), uint8, C-contiguous
        The render as GL reads it (bottom row first), in absorbance ``B - c``.
    backlight : sequence of 3 numbers
        ``B``, grey levels 0-255 per channel (integers).
    light : ndarray, shape (h, w, 3), float32, C-contiguous
        Illumination map of the window (1 = the sensor centre's light).

    Returns
    -------
    ndarray, shape (h, w, 3), uint8
        ``round(light * max(B - flipud(rows), 0))``, ties to even, saturated at 255: what
        ``cv2.subtract(B, flipud(rows))`` then ``cv2.multiply(.., light, dtype=CV_8U)`` give.
    """
    h, w = rows.shape[:2]
    if rows.dtype != np.uint8 or rows.shape != (h, w, 3) or light.shape != rows.shape:
        raise ValueError("absorbance_lit needs (h, w, 3) uint8 rows and a float32 map of them")
    b = np.asarray(backlight[:3], dtype=np.float64)
    if np.any(b != np.rint(b)) or np.any(b < 0) or np.any(b > 255):
        raise ValueError(f"backlight must be 3 grey levels 0-255, got {backlight!r}")
    back = np.tile(b.astype(np.int16), w)
    out = np.empty((h, w, 3), np.uint8)
    _absorbance_lit(
        np.ascontiguousarray(rows), back, np.ascontiguousarray(light, dtype=np.float32), out
    )
    return out


@njit(**_JIT)
def _add_flipped(rows, sums):  # pragma: no cover - compiled
    h = sums.shape[0]
    w3 = sums.shape[1] * sums.shape[2]
    for r in range(h):
        src = rows[h - 1 - r].reshape(w3)
        dst = sums[r].reshape(w3)
        for i in range(w3):
            dst[i] += np.uint16(src[i])


@njit(**_JIT)
def _mean_exposure(sums, nback, table, out):  # pragma: no cover - compiled
    h = sums.shape[0]
    w3 = sums.shape[1] * sums.shape[2]
    top = table.size - 1
    for r in range(h):
        src = sums[r].reshape(w3)
        dst = out[r].reshape(w3)
        for i in range(w3):
            v = nback[i] - np.int32(src[i]) if nback[i] >= 0 else np.int32(src[i])
            if v < 0 or v > top:
                raise ValueError("a sum lies outside 0..n x 255 (or above n x backlight)")
            dst[i] = table[v]


#: sub-exposures a uint16 sum of 8-bit renders holds without overflow
MAX_EXPOSURES = 257


def add_exposure(rows: np.ndarray, sums: np.ndarray) -> None:
    """Add one sub-exposure's GL ``rows`` (bottom row first), flipped, to ``sums`` in place.

    Parameters
    ----------
    rows : ndarray, shape (h, w, 3), uint8, C-contiguous
        A render as GL reads it.
    sums : ndarray, shape (h, w, 3), uint16, C-contiguous
        The running sum of the window's sub-exposures (top row first).
    """
    if rows.dtype != np.uint8 or sums.dtype != np.uint16 or rows.shape != sums.shape:
        raise ValueError("add_exposure needs (h, w, 3) uint8 rows and uint16 sums of that shape")
    if not (rows.flags.c_contiguous and sums.flags.c_contiguous):
        raise ValueError("add_exposure needs C-contiguous rows and sums")
    _add_flipped(rows, sums)


def mean_exposure(sums: np.ndarray, n: int, backlight=None) -> np.ndarray:
    """The motion-blurred frame of ``n`` sub-exposures summed by :func:`add_exposure`.

    Parameters
    ----------
    sums : ndarray, shape (h, w, 3), uint16
        Sum of the ``n`` renders (top row first).
    n : int
        Number of sub-exposures, 1 to :data:`MAX_EXPOSURES`.
    backlight : sequence of 3 numbers or None
        ``B`` of an absorbance drawing (each render is ``B - frame``), integer grey levels;
        None: the renders are the frames themselves.

    Returns
    -------
    ndarray, shape (h, w, 3), uint8
        ``floor(mean over the sub-exposures of the frame)``: the same bytes as the float32
        average ``(sum_k (B - render_k)) / n`` truncated to 8 bits (exact here: the sums are
        integers below 2^24, and the quotient of two such integers is never within float32's
        rounding of the next integer).
    """
    n = int(n)
    if not 1 <= n <= MAX_EXPOSURES:
        raise ValueError(f"n must be 1 to {MAX_EXPOSURES} sub-exposures, got {n}")
    if sums.dtype != np.uint16 or sums.ndim != 3 or sums.shape[2] != 3:
        raise ValueError(f"sums must be (h, w, 3) uint16, got {sums.dtype} {sums.shape}")
    h, w = sums.shape[:2]
    out = np.empty((h, w, 3), np.uint8)
    if backlight is None:
        nback = np.full(3 * w, -1, np.int32)  # < 0: the renders are the frames
    else:
        b = np.asarray(backlight[:3], dtype=np.float64)
        if np.any(b != np.rint(b)) or np.any(b < 0) or np.any(b > 255):
            raise ValueError(f"backlight must be 3 grey levels 0-255, got {backlight!r}")
        nback = np.tile((b * n).astype(np.int32), w)
    # floor(v / n) of every possible v by look-up: an integer division per byte costs more
    # than the rest of the pass
    table = (np.arange(n * 255 + 1) // n).astype(np.uint8)
    _mean_exposure(np.ascontiguousarray(sums), nback, table, out)
    return out
