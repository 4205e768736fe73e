"""The camera's one-pass sensor noise (issue 18, ``ufsmm_sim.camera_kernels``) gives the
frames of the three OpenCV passes it replaced (``LUT`` of sigma per grey level, ``multiply``
with the int8 normal bank to int16, ``addWeighted`` rounding to nearest, ties to even):
the reference here is that OpenCV chain itself, on random images and noise settings drawn
from full well 200-20 000 e and read noise 0-5 DN (both noise-table scales: 64 steps per DN
and fewer). Likewise the one-pass read-back (flip, ``B - render``, illumination map) against
``cv2.flip``, ``cv2.subtract`` and ``cv2.multiply`` on random renders, backlights and maps
(vignetting 0-0.5, ramps up to the allowed maximum)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ufsmm_sim.camera import NORMAL_STEPS, CameraEffects
from ufsmm_sim.camera_kernels import (
    absorbance_lit,
    add_exposure,
    apply_noise,
    mean_exposure,
    noise_table,
)


def _sigma_lut(full_well_e: float, read_noise_dn: float) -> tuple[np.ndarray, float]:
    """The camera's sigma table, written out as in CameraTwin._sigma_table."""
    gain = 255.0 / full_well_e if full_well_e > 0 else 0.0
    sigma = np.sqrt(np.arange(256) * gain + read_noise_dn**2)
    scale = min(64.0, 255.0 / float(sigma.max()))
    return np.rint(sigma * scale).astype(np.uint8), scale


def _opencv_chain(img, normal, lut, scale):
    sigma_q = cv2.LUT(img, lut)
    noise_q = cv2.multiply(sigma_q, normal.reshape(img.shape), dtype=cv2.CV_16S)
    return cv2.addWeighted(img, 1.0, noise_q, 1.0 / (scale * NORMAL_STEPS), 0.0)


@pytest.mark.parametrize("draw", range(6))
def test_one_pass_noise_equals_the_opencv_chain(draw):
    rng = np.random.default_rng(1800 + draw)
    full_well = float(np.exp(rng.uniform(np.log(200), np.log(20000))))
    read = float(rng.uniform(0, 5))
    if draw == 0:
        full_well, read = CameraEffects().full_well_e, CameraEffects().read_noise_dn
    lut, scale = _sigma_lut(full_well, read)
    h, w = int(rng.integers(20, 300)), int(rng.integers(20, 300))
    img = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    img[: h // 3] = 255  # saturated backlight and black silicon too
    img[h // 3 : h // 2] = 0
    normal = np.clip(np.rint(rng.standard_normal(img.size) * NORMAL_STEPS), -127, 127)
    normal = normal.astype(np.int8)
    table = noise_table(lut, 1.0 / (scale * NORMAL_STEPS))
    got = apply_noise(img, normal, table)
    want = _opencv_chain(img, normal, lut, scale)
    assert got.shape == img.shape and got.dtype == np.uint8
    np.testing.assert_array_equal(got, want)
    # every (level, sample) pair, not only the ones this image drew
    levels = np.repeat(np.arange(256, dtype=np.uint8), 255).reshape(256, 255)
    samples = np.tile(np.arange(-127, 128, dtype=np.int8), 256)
    np.testing.assert_array_equal(
        apply_noise(levels, samples, table), _opencv_chain(levels, samples, lut, scale)
    )


def test_bad_inputs_are_refused():
    table = noise_table(np.zeros(256, np.uint8), 1 / 1024)
    img = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="int8 samples of its size"):
        apply_noise(img, np.zeros(47, np.int8), table)
    with pytest.raises(ValueError, match="256 entries"):
        noise_table(np.zeros(255, np.uint8), 1 / 1024)


@pytest.mark.parametrize("draw", range(5))
def test_one_pass_read_back_equals_flip_subtract_multiply(draw):
    rng = np.random.default_rng(1810 + draw)
    h, w = int(rng.integers(16, 400)), int(rng.integers(16, 400))
    back = rng.integers(150, 256, 3).astype(float)
    rows = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    rows[rng.random((h, w)) < 0.6] = 0  # the black clear colour: the backlight itself
    # a map as CameraTwin._vignette makes it: radial loss times a linear ramp, up to ~1.1
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - rng.uniform(0, w)) ** 2 + (yy - rng.uniform(0, h)) ** 2) / (w * w + h * h)
    ramp = 1 + rng.uniform(0, 0.11) * (xx / w - 0.5) * rng.choice([-1, 1])
    light = np.repeat(((1 - rng.uniform(0, 0.5) * r2) * ramp)[..., None], 3, axis=2)
    light = light.astype(np.float32)
    want = cv2.subtract((*back, 0.0), cv2.flip(rows, 0))
    want = cv2.multiply(want, light, dtype=cv2.CV_8U)
    np.testing.assert_array_equal(absorbance_lit(rows, (*back, 0.0), light), want)


def test_read_back_refuses_a_fractional_backlight():
    rows = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="grey levels"):
        absorbance_lit(rows, (240.5, 240.0, 240.0), np.ones((4, 4, 3), np.float32))


@pytest.mark.parametrize("draw", range(6))
def test_summed_sub_exposures_equal_the_float_average(draw):
    """The motion blur's average of n sub-exposure renders (uint16 sums, one look-up per
    byte) against the float32 average the camera took before, truncated to 8 bits, for
    absorbance renders (frame = B - render) and direct ones, n from 1 to 12."""
    rng = np.random.default_rng(4180 + draw)
    h, w = int(rng.integers(8, 300)), int(rng.integers(8, 300))
    n = int(rng.integers(1, 13))
    back = rng.integers(150, 256, 3)
    absorbance = draw % 2 == 0
    top = back.min() if absorbance else 255
    renders = [rng.integers(0, top + 1, (h, w, 3)).astype(np.uint8) for _ in range(n)]
    for r in renders:  # many pixels of the black clear colour, as on the rig's backlight
        r[rng.random((h, w)) < 0.5] = 0
    sums = np.zeros((h, w, 3), np.uint16)
    acc = np.zeros((h, w, 3), np.float32)
    for r in renders:
        add_exposure(r, sums)
        if absorbance:
            acc -= r[::-1]
            acc += back.astype(np.float32)
        else:
            acc += r[::-1]
    want = (acc / n).astype(np.uint8)
    got = mean_exposure(sums, n, tuple(float(b) for b in back) if absorbance else None)
    np.testing.assert_array_equal(got, want)


def test_summed_sub_exposures_refuse_bad_input():
    sums = np.zeros((4, 4, 3), np.uint16)
    with pytest.raises(ValueError, match="uint16 sums"):
        add_exposure(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint16))
    with pytest.raises(ValueError, match="sub-exposures"):
        mean_exposure(sums, 0)
    with pytest.raises(ValueError, match="grey levels"):
        mean_exposure(sums, 2, (240.5, 240.0, 240.0))
    add_exposure(np.full((4, 4, 3), 200, np.uint8), sums)
    with pytest.raises(ValueError, match="above n x backlight"):
        mean_exposure(sums, 1, (150.0, 150.0, 150.0))  # a render brighter than B
