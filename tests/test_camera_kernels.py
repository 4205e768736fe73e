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
from ufsmm_sim.camera_kernels import absorbance_lit, apply_noise, noise_table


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
