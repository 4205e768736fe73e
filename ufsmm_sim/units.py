"""SI <-> MuJoCo simulation units: the one place where rescaling happens.

MuJoCo's checks are tuned for bodies of everyday size: a robot of about 0.3 mg and
1e-14 kg*m^2 sits at the edge of its mass/inertia thresholds in SI, and an SU-8 micro-part
(1.9e-9 kg, 4e-18 kg*m^2) fails to compile ("inertia must have positive eigenvalues").
The model is therefore compiled in millimetre / milligram / second units, where
the same bodies have masses ~0.3 and inertias ~1e-6 and compile cleanly.

Derived sim units (base: mm, mg, s)::

    length     1 m        = 1e3  mm
    mass       1 kg       = 1e6  mg
    force      1 N        = 1e9  mg*mm/s^2   (1 sim force unit = 1 nN)
    torque     1 N*m      = 1e12 mg*mm^2/s^2
    stiffness  1 N/m      = 1e6
    damping    1 N*s/m    = 1e6
    density    1 kg/m^3   = 1e-3 mg/mm^3     (water 998 kg/m^3 -> 0.998)
    viscosity  1 Pa*s     = 1e3  mg/(mm*s)   (water 1e-3 Pa*s -> 1.0)
    inertia    1 kg*m^2   = 1e12 mg*mm^2

Everything outside :mod:`ufsmm_sim.model` and :mod:`ufsmm_sim.sim` speaks SI; those two
modules convert with the functions below and nowhere else.
"""

from __future__ import annotations

from typing import Final

import numpy as np

LENGTH: Final = 1e3  # sim length units per metre
MASS: Final = 1e6  # sim mass units per kilogram
TIME: Final = 1.0  # sim time units per second

FORCE: Final = MASS * LENGTH / TIME**2  # 1e9
TORQUE: Final = FORCE * LENGTH  # 1e12
STIFFNESS: Final = FORCE / LENGTH  # 1e6
DAMPING: Final = FORCE / (LENGTH / TIME)  # 1e6
ROT_DAMPING: Final = TORQUE * TIME  # 1e12  (N*m*s/rad)
DENSITY: Final = MASS / LENGTH**3  # 1e-3
VISCOSITY: Final = MASS / (LENGTH * TIME)  # 1e3
INERTIA: Final = MASS * LENGTH**2  # 1e12
ACCELERATION: Final = LENGTH / TIME**2  # 1e3
VELOCITY: Final = LENGTH / TIME  # 1e3


def to_sim(value, unit: float):
    """Convert an SI quantity to sim units.

    Parameters
    ----------
    value : float or array_like
        Quantity in SI.
    unit : float
        One of the scale constants of this module (e.g. :data:`FORCE`).
    """
    return np.asarray(value, dtype=float) * unit if np.ndim(value) else float(value) * unit


def from_sim(value, unit: float):
    """Convert a sim-unit quantity back to SI (inverse of :func:`to_sim`)."""
    return np.asarray(value, dtype=float) / unit if np.ndim(value) else float(value) / unit
