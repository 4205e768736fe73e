"""Soft-iron cylindrical cores: demagnetising factor, magnetisation law, winding-average field.

Model (derived in the README's physics section, "Magnetics")
-------------------------------------------------------------
The core is a cylinder of radius ``a_c`` and length ``L_c`` on the winding's axis, taken as
**uniformly magnetised** along that axis with magnetisation ``M`` (A/m). Then:

* its field everywhere equals that of a surface current ``K = M`` on its mantle (a current
  sheet; ``curl M`` is zero inside and ``M x n = M`` on the mantle, zero on the end faces), so
  the exact loop machinery of :mod:`ufsmm_sim.magnetics.loops` carries it;
* its self-field averaged over its volume is ``-N_c M``, with ``N_c`` the magnetometric
  demagnetising factor of the cylinder, which for a uniformly magnetised cylinder is one minus
  Nagaoka's inductance coefficient (:func:`cylinder_demag_factor`): the volume average of the
  sheet's own ``B_z`` is ``mu0 M k_N`` because the flux linkage of a thin solenoid is
  ``L_self I = mu0 n^2 pi a^2 L k_N I``;
* the applied field is the winding's, averaged over the core volume, ``H_a = h_a I``
  (:func:`winding_average_field_per_A`, a 1D quadrature of Maxwell's loop-loop mutual
  inductance; for a core filling the winding ``h_a = n k_N``);
* the material follows the Froehlich-Kennelly law ``M = chi H_in / (1 + chi |H_in| / Ms)``
  in the internal field ``H_in = H_a - N_c M`` (``chi = mu_r - 1``, ``Ms = B_sat / mu0``).
  Eliminating ``H_in`` gives a quadratic in ``M`` whose root in ``[0, min(H_a/N_c, Ms))`` is
  :func:`core_magnetisation`: odd in ``H_a``, strictly increasing, bounded by ``Ms``, C-infinity
  for ``H_a != 0`` and C1 at 0 with slope ``chi_eff = chi / (1 + chi N_c) < 1 / N_c``.

Consequences the tests check: the core's far-field dipole ``M V_c`` per ampere-turn of the
winding is at most ``(a_c/a_w)^2 / N_c`` (Ampere's law bounds ``V_c H_a <= N I pi a_c^2``), so
the dipole gain of the coil is at most ``1 + (a_c / a_w)^2 / N_c <= 1 + 1 / N_c``; and the core
field saturates: ``|M| < Ms`` at any current.

Approximations (stated where they matter): a real cylinder in a non-uniform field is not
uniformly magnetised (its ends carry less ``M`` than its middle); the volume-averaged response
gets the total moment right to first order, and the per-coil calibration factor ``gain``
(:class:`ufsmm_sim.magnetics.Coil`) absorbs the rest. Each core sees only its own winding
(the field of the other coils at a core is neglected: the "separable" model).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import ellipe, ellipk

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.magnetics.loops import MU0


def nagaoka_coefficient(length_m: float, diameter_m: float) -> float:
    """Nagaoka's coefficient ``k_N`` of a thin solenoid (its inductance over the long-solenoid
    value ``mu0 n^2 pi a^2 L``).

    Closed form (Nagaoka 1909), with ``k^2 = D^2 / (D^2 + L^2)`` and ``k' = sqrt(1 - k^2)``::

        k_N = 4 / (3 pi k') [ (k'^2 / k^2) (K(k) - E(k)) + E(k) - k ]

    For ``L = D`` it is 0.6884 (the classical table value). Only the ratio matters.
    """
    if not (
        math.isfinite(length_m) and length_m > 0 and math.isfinite(diameter_m) and diameter_m > 0
    ):
        raise ValueError(f"length {length_m!r} and diameter {diameter_m!r} must be finite and > 0")
    k2 = diameter_m * diameter_m / (diameter_m * diameter_m + length_m * length_m)
    k = math.sqrt(k2)
    kp = math.sqrt(1.0 - k2)
    kk = float(ellipk(k2))
    ee = float(ellipe(k2))
    return 4.0 / (3.0 * math.pi * kp) * ((kp * kp / k2) * (kk - ee) + ee - k)


def cylinder_demag_factor(length_m: float, diameter_m: float) -> float:
    """Axial magnetometric demagnetising factor of a uniformly magnetised cylinder,
    ``N_m = 1 - k_N`` (zero-susceptibility factor of Chen, Brug & Goldfarb, IEEE T-Mag 27,
    3601, 1991). 0.3116 for length = diameter; ``4 / (3 pi g) - 1 / (8 g^2) + O(g^-4)`` for a
    long cylinder of length/diameter ``g``; -> 1 for a thin disc."""
    return 1.0 - nagaoka_coefficient(length_m, diameter_m)


def core_magnetisation(
    h_applied: np.ndarray | float,
    chi: np.ndarray | float,
    n_demag: np.ndarray | float,
    ms: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Magnetisation of a core with demagnetising factor ``N`` in an applied field ``H_a``.

    Froehlich-Kennelly material ``M = chi H_in / (1 + chi |H_in| / Ms)`` with
    ``H_in = H_a - N M``. For ``H_a >= 0`` this is the quadratic
    ``(chi N / Ms) M^2 - b M + chi H_a = 0`` with ``b = 1 + chi N + chi H_a / Ms``, whose
    physical root is taken in the cancellation-free form ``M = 2 chi H_a / (b + sqrt(disc))``
    (``disc = b^2 - 4 chi^2 N H_a / Ms = (1 + chi N - y)^2 + 4 y >= 0``, ``y = chi H_a / Ms``);
    odd extension to ``H_a < 0``.

    Parameters
    ----------
    h_applied : float or ndarray
        Applied field averaged over the core, A/m.
    chi : float or ndarray
        Intrinsic initial susceptibility ``mu_r - 1`` (>= 0).
    n_demag : float or ndarray
        Magnetometric demagnetising factor of the core, in (0, 1).
    ms : float or ndarray
        Saturation magnetisation, A/m (all four broadcast together).

    Returns
    -------
    M : ndarray
        Magnetisation, A/m, ``|M| < Ms``.
    dM_dH : ndarray
        Its derivative with respect to ``H_a`` (> 0; ``chi / (1 + chi N)`` at 0), from
        implicit differentiation of the quadratic:
        ``chi (1 - |M|/Ms) / (b - 2 chi N |M| / Ms)``.
    """
    h = np.asarray(h_applied, dtype=float)
    x = np.abs(h)
    y = chi * x / ms  # (chi = 0, an ideal non-magnetic core, gives M = 0 and dM/dH = 0)
    b = 1.0 + chi * n_demag + y
    disc = (1.0 + chi * n_demag - y) ** 2 + 4.0 * y
    m_abs = 2.0 * chi * x / (b + np.sqrt(disc))
    dm = chi * (1.0 - m_abs / ms) / (b - 2.0 * chi * n_demag * m_abs / ms)
    return np.copysign(m_abs, h), dm


_AVG_NODES = 48  # Gauss-Legendre nodes per smooth piece of the winding-average integral


def _mutual(a: float, b: float, dz: np.ndarray) -> np.ndarray:
    """Vectorised :func:`~ufsmm_sim.magnetics.loops.loop_mutual_over_mu0` over ``dz``."""
    k2 = 4.0 * a * b / ((a + b) ** 2 + dz * dz)
    k = np.sqrt(k2)
    return math.sqrt(a * b) * ((2.0 / k - k) * ellipk(k2) - 2.0 / k * ellipe(k2))


def winding_average_field_per_A(
    winding_radius_m: float,
    winding_length_m: float,
    turns: float,
    core_radius_m: float,
    core_length_m: float,
    core_offset_m: float,
) -> float:
    """Axial field of a thin winding averaged over a coaxial core's volume, per ampere, A/m/A.

    ``h_a = (N / L_w) / (pi a_c^2 L_c) * integral w(u) m(u) du`` where ``m(u)`` is the loop-loop
    mutual inductance over ``mu0`` (:func:`~ufsmm_sim.magnetics.loops.loop_mutual_over_mu0`,
    the flux of a winding loop through a core cross-section at axial distance ``u``) and
    ``w(u)`` the length of the set of (winding, core) axial position pairs ``u`` apart (the
    overlap of the two intervals). Gauss-Legendre quadrature (48 nodes) on the pieces between
    the kinks of ``w`` and on geometric pieces around ``u = 0``, where ``m`` peaks (width
    ``~ a_w - a_c``); relative accuracy ~1e-10 for ``a_c < a_w`` (tested against the
    Nagaoka and long-solenoid limits).

    Parameters
    ----------
    winding_radius_m, winding_length_m, turns : float
        The winding (centred at axial position 0).
    core_radius_m, core_length_m : float
        The core (``core_radius_m < winding_radius_m``).
    core_offset_m : float
        Axial position of the core's centre relative to the winding's centre, m.
    """
    aw, lw = winding_radius_m, winding_length_m
    ac, lc, off = core_radius_m, core_length_m, core_offset_m
    w0, w1 = -0.5 * lw, 0.5 * lw
    c0, c1 = off - 0.5 * lc, off + 0.5 * lc

    lo, hi = c0 - w1, c1 - w0
    # Breakpoints: the kinks of w, and geometric ones around u = 0, where m(u) peaks with a
    # width ~(a_w - a_c) (log-singular as a_c -> a_w); each piece is then smooth for quad.
    pts = {lo, hi, c0 - w0, c1 - w1}
    gap = max(aw - ac, 1e-9 * aw)
    step = gap
    while step < hi - lo:
        pts.update((-step, step))
        step *= 8.0
    pts.add(0.0)
    pts = sorted(p for p in pts if lo <= p <= hi)
    x, wq = np.polynomial.legendre.leggauss(_AVG_NODES)
    total = 0.0
    for p0, p1 in zip(pts[:-1], pts[1:], strict=False):
        if p1 > p0:
            u = 0.5 * (p0 + p1) + 0.5 * (p1 - p0) * x
            f = np.minimum(w1, c1 - u) - np.maximum(w0, c0 - u)  # overlap length w(u)
            total += 0.5 * (p1 - p0) * float(wq @ (np.maximum(f, 0.0) * _mutual(aw, ac, u)))
    return (turns / lw) * total / (math.pi * ac * ac * lc)


_CORE_KEYS = ("radius_m", "length_m", "offset_m", "saturation_T", "relative_permeability")


@dataclass(frozen=True, eq=False)
class IronCore:
    """A soft-iron cylindrical core on a coil's axis (see the module docstring for the model).

    Attributes
    ----------
    radius_m : float
        Core radius, m (smaller than the winding's radius: the winding sits on a bobbin).
    length_m : float
        Core length, m.
    offset_m : float
        Axial position of the core's centre relative to the winding's centre, along the coil
        axis, m (negative: towards the dish for the rig's outward-pointing axes).
    saturation_T : float
        ``mu0 Ms`` of the material's Froehlich-Kennelly law, T (soft iron: ~1.9-2.1).
    relative_permeability : float
        Initial relative permeability ``mu_r`` of the material (>= 1; soft iron ~1e3-5e3).
        The core's response to its winding is shape-limited: ``chi_eff = chi / (1 + chi N_c)``
        is within 1 / (chi N_c) of ``1 / N_c``, so this number barely matters once >> 1/N_c.
    """

    radius_m: float
    length_m: float
    offset_m: float = 0.0
    saturation_T: float = 1.95
    relative_permeability: float = 2000.0
    demag_factor: float = field(init=False)
    """Axial magnetometric demagnetising factor :func:`cylinder_demag_factor`."""

    def __post_init__(self) -> None:
        for key in ("radius_m", "length_m", "saturation_T"):
            v = float(getattr(self, key))
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"core {key} = {v!r} must be finite and > 0")
            object.__setattr__(self, key, v)
        off = float(self.offset_m)
        if not math.isfinite(off):
            raise ValueError(f"core offset_m = {off!r} must be finite")
        object.__setattr__(self, "offset_m", off)
        mur = float(self.relative_permeability)
        if not (math.isfinite(mur) and mur >= 1.0):
            raise ValueError(f"core relative_permeability = {mur!r} must be finite and >= 1")
        object.__setattr__(self, "relative_permeability", mur)
        object.__setattr__(
            self, "demag_factor", cylinder_demag_factor(self.length_m, 2.0 * self.radius_m)
        )

    @property
    def chi(self) -> float:
        """Intrinsic initial susceptibility ``mu_r - 1``."""
        return self.relative_permeability - 1.0

    @property
    def ms_A_m(self) -> float:
        """Saturation magnetisation ``saturation_T / mu0``, A/m."""
        return self.saturation_T / MU0

    @property
    def chi_eff(self) -> float:
        """Small-signal response to the applied (winding) field, ``chi / (1 + chi N_c)``,
        bounded by ``1 / N_c``."""
        return self.chi / (1.0 + self.chi * self.demag_factor)

    @property
    def volume_m3(self) -> float:
        return math.pi * self.radius_m**2 * self.length_m

    def magnetisation(self, h_applied: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """``(M, dM/dH_a)`` for an applied field (A/m): :func:`core_magnetisation`."""
        return core_magnetisation(h_applied, self.chi, self.demag_factor, self.ms_A_m)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> IronCore:
        """Build from a rig file's ``core`` mapping (keys ``radius_m, length_m`` required,
        ``offset_m, saturation_T, relative_permeability`` optional).

        Raises
        ------
        ConfigError
            Not a mapping, missing or unknown key, bad number (message names ``where``).
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where}: expected a mapping of core keys, got {d!r}")
        unknown = sorted(str(k) for k in d if k not in _CORE_KEYS)
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r}; allowed keys: {list(_CORE_KEYS)}"
            )
        for k in ("radius_m", "length_m"):
            if k not in d:
                raise ConfigError(f"{where}: missing key {k!r}; required: radius_m, length_m")
        kw = {}
        for k in _CORE_KEYS:
            if k not in d:
                continue
            v = d[k]
            try:
                x = float(v)
            except (TypeError, ValueError):
                x = math.nan
            if isinstance(v, bool) or not math.isfinite(x):
                raise ConfigError(f"{where}: {k} = {v!r} is invalid; allowed: a finite number")
            if k == "relative_permeability" and x < 1.0:
                raise ConfigError(f"{where}: {k} = {v!r} is invalid; allowed: a number >= 1")
            if k in ("radius_m", "length_m", "saturation_T") and x <= 0.0:
                raise ConfigError(f"{where}: {k} = {v!r} is invalid; allowed: a number > 0")
            kw[k] = x
        return cls(**kw)
