"""Synthetic pushes with their ground truth (tests, the twin's schedules)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.calibration.data import CONTACT, LABEL_NAMES, POST_KNEE, PRE_CONTACT


def push_schedule_m(stop_m: float, step_m: float, start_m: float = 0.0) -> np.ndarray:
    """Probe positions of one displacement-controlled push, start to stop inclusive (m).

    The twin's calibration run (``calibrate --twin``, wired with the SimBackend) steps a rigid
    probe through these positions along x, then along y, reads the force at the probe at each
    and writes the result with :func:`write_probe_csv`.
    """
    if step_m <= 0 or stop_m <= start_m:
        raise ValueError("need step_m > 0 and stop_m > start_m")
    n = int(math.floor((stop_m - start_m) / step_m + 1e-9)) + 1
    return start_m + step_m * np.arange(n)


@dataclass(frozen=True)
class SyntheticPush:
    """A synthetic push with its ground truth (see :func:`synthetic_push`)."""

    displacement_m: np.ndarray
    force_N: np.ndarray
    labels: np.ndarray  # PRE_CONTACT / CONTACT / POST_KNEE per point, ground truth
    contact_m: float  # displacement at first contact (d0)
    knee_m: float  # displacement where the spring meets the frame

    @property
    def counts(self) -> dict[str, int]:
        return {name: int(np.sum(self.labels == i)) for i, name in enumerate(LABEL_NAMES)}


def synthetic_push(
    k_N_per_m: float,
    range_uN: float,
    noise_uN: float,
    pre_contact_um: float,
    *,
    n_contact: int = 40,
    n_post_knee: int = 5,
    knee_slope_ratio: float = 20.0,
    start_um: float = 0.0,
    seed: int | None = None,
) -> SyntheticPush:
    """A displacement-controlled probe push with known ground truth (a test utility).

    The probe steps uniformly by ``step = (range / K) / n_contact``. Contact starts at
    ``d0 = start + pre_contact``; the spring meets the frame at ``d0 + range / K``; beyond it
    the slope is ``knee_slope_ratio x K``. Sample positions sit half a step off ``d0`` and the
    knee, so every point has an unambiguous true segment: ``round(pre_contact / step)``
    pre-contact points, ``n_contact`` contact points, ``n_post_knee`` post-knee points.
    Gaussian force noise of ``noise_uN`` (1 sigma) is added to every point.

    Returns
    -------
    SyntheticPush
        SI arrays plus the per-point true labels.
    """
    rng = np.random.default_rng(seed)
    k = float(k_N_per_m)
    travel_m = range_uN * 1e-6 / k
    step_m = travel_m / n_contact
    n_pre = int(round(pre_contact_um * 1e-6 / step_m))
    d0 = (start_um + pre_contact_um) * 1e-6
    knee = d0 + travel_m
    i = np.arange(-n_pre, n_contact + n_post_knee)
    d = d0 + (i + 0.5) * step_m
    labels = np.where(i < 0, PRE_CONTACT, np.where(i < n_contact, CONTACT, POST_KNEE))
    f = np.where(
        labels == PRE_CONTACT,
        0.0,
        np.where(
            labels == CONTACT,
            k * (d - d0),
            k * travel_m + knee_slope_ratio * k * (d - knee),
        ),
    )
    f = f + rng.normal(0.0, noise_uN * 1e-6, size=d.size)
    return SyntheticPush(d, f, labels.astype(int), d0, knee)
