"""Circular current loops and current sheets: the exact field machinery under every coil.

A thin-walled winding (a solenoid) and a uniformly magnetised cylinder (an iron core, whose
field equals that of a surface current ``K = M`` on its mantle) are both *current sheets* on a
cylinder. Each sheet is integrated along its axis with Gauss-Legendre nodes, one coaxial loop
per node, and each loop's field is the exact off-axis closed form (complete elliptic
integrals), so a sheet costs ``n`` loop evaluations.

SI units throughout: m, A, T.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ellipe, ellipk

MU0: float = 4e-7 * math.pi
"""Vacuum permeability, T*m/A (the pre-2019 exact value; the 2019 SI value differs by 1e-10)."""

# Below this value of rho^2 / (a^2 + z^2) the loop field uses its on-axis Taylor series: there
# the elliptic-integral bracket of B_rho cancels to second order (relative error ~ eps / m^2),
# while the series' truncation error is ~ (rho^2 / (a^2 + z^2))^2. Both are ~1e-10 here.
_SERIES_X = 1e-6


def loop_field_cyl(
    rho: np.ndarray, z: np.ndarray, radius: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Axial field and ``B_rho / rho`` of circular loops in the loops' cylindrical frames.

    Parameters
    ----------
    rho, z : ndarray, any broadcastable shape
        Radial distance from and position along each loop's axis, m.
    radius : ndarray, broadcastable
        Loop radius ``a``, m.
    scale : ndarray, broadcastable
        ``mu0 * (ampere-turns)`` per loop, T*m.

    Returns
    -------
    bz : ndarray
        Axial field, T.
    brho_over_rho : ndarray
        Radial field divided by ``rho``, T/m. Returned this way so that the on-axis limit
        (``rho -> 0``, where the radial direction is undefined) is finite: the Cartesian radial
        field is ``brho_over_rho * rho_vec``.

    Notes
    -----
    Exact closed form (e.g. Jackson 5.37; Simpson et al., NASA TM 2001), with
    ``m = k^2 = 4 a rho / ((a + rho)^2 + z^2)``::

        alpha^2 = (a - rho)^2 + z^2,   beta^2 = (a + rho)^2 + z^2
        B_z   = s / (2 pi beta)       * [ K(m) + (a^2 - rho^2 - z^2) / alpha^2 * E(m)]
        B_rho = s z / (2 pi rho beta) * [-K(m) + (a^2 + rho^2 + z^2) / alpha^2 * E(m)]

    Near the axis the series ``B_z = B0 - rho^2 B0''/4``, ``B_rho = -rho B0'/2 + rho^3 B0'''/16``
    of the on-axis field ``B0 = s a^2 / (2 (a^2+z^2)^1.5)`` is used instead (see ``_SERIES_X``).
    On the wire itself (``rho = a, z = 0``) the field is infinite; observers never go there.
    """
    a2 = radius * radius
    z2 = z * z
    rho2 = rho * rho
    s_ax = a2 + z2
    near_axis = rho2 < _SERIES_X * s_ax

    # Elliptic branch; near-axis entries get a harmless stand-in radius (2a: off the axis and
    # off the wire) so that no 0/0 is formed; np.where below discards those values.
    rho_e = np.where(near_axis, 2.0 * radius, rho)
    rho2_e = rho_e * rho_e
    alpha2 = (radius - rho_e) ** 2 + z2
    beta2 = (radius + rho_e) ** 2 + z2
    beta = np.sqrt(beta2)
    m = 4.0 * radius * rho_e / beta2
    kk = ellipk(m)
    ee = ellipe(m)
    c = scale / (2.0 * math.pi * beta)
    bz_e = c * (kk + (a2 - rho2_e - z2) / alpha2 * ee)
    br_e = c * z / rho2_e * (-kk + (a2 + rho2_e + z2) / alpha2 * ee)

    if not near_axis.any():  # the common case off the coil axes: skip the series
        return bz_e, br_e
    # On-axis series: B0 = C a^2 s^-1.5 with C = scale / 2, and its z-derivatives.
    inv_s = 1.0 / s_ax
    b0 = 0.5 * scale * a2 * inv_s * np.sqrt(inv_s)
    d1 = -3.0 * z * inv_s * b0  # B0'
    d2 = 3.0 * (4.0 * z2 - a2) * inv_s * inv_s * b0  # B0''
    d3 = 15.0 * z * (3.0 * a2 - 4.0 * z2) * inv_s**3 * b0  # B0'''
    bz_s = b0 - 0.25 * rho2 * d2
    br_s = -0.5 * d1 + rho2 * d3 / 16.0

    return np.where(near_axis, bz_s, bz_e), np.where(near_axis, br_s, br_e)


def loop_field(
    points_m: np.ndarray,
    centres_m: np.ndarray,
    axes: np.ndarray,
    radii_m: np.ndarray,
    scale: np.ndarray,
) -> np.ndarray:
    """Flux density of circular current loops at observer points (Cartesian).

    Parameters
    ----------
    points_m : ndarray, shape (..., 3)
        Observer positions, m. Must broadcast against the loop arrays' leading shape.
    centres_m : ndarray, shape (..., 3)
        Loop centres, m.
    axes : ndarray, shape (..., 3)
        Unit loop normals; a positive ``scale`` gives a field along ``+axis`` at the centre.
    radii_m : ndarray, shape (...)
        Loop radii, m.
    scale : ndarray, shape (...)
        ``mu0 * (ampere-turns)`` per loop, T*m.

    Returns
    -------
    ndarray, shape (broadcast of ..., 3)
        Flux density of each (observer, loop) pair, T (not summed).
    """
    r = points_m - centres_m
    z = np.einsum("...i,...i->...", r, axes)
    rho_vec = r - z[..., None] * axes
    rho = np.sqrt(np.einsum("...i,...i->...", rho_vec, rho_vec))
    bz, br = loop_field_cyl(rho, z, radii_m, scale)
    return bz[..., None] * axes + br[..., None] * rho_vec


def sheet_nodes(z0_m: float, z1_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights of a current sheet spanning ``[z0, z1]`` on its axis.

    A sheet of surface current density ``K`` (A/m) is the integral over its length of loops
    carrying ``K dz``; with these nodes it is ``sum_j`` of loops at ``z_j`` carrying
    ``K * w_j``. For an observer outside the sheet the integrand is analytic along the axis
    and the rule converges geometrically (see :data:`ufsmm_sim.magnetics.DEFAULT_N_LOOPS`).

    Returns
    -------
    z : ndarray, shape (n,)
        Node positions along the axis, m.
    w : ndarray, shape (n,)
        Weights, m (they sum to ``z1 - z0``).
    """
    x, w = np.polynomial.legendre.leggauss(int(n))
    half = 0.5 * (z1_m - z0_m)
    return 0.5 * (z0_m + z1_m) + half * x, half * w


def loop_mutual_over_mu0(a_m: float, b_m: float, dz_m: float) -> float:
    """Mutual inductance of two coaxial circular loops divided by ``mu0``, m.

    Maxwell's formula: ``M / mu0 = sqrt(a b) [(2/k - k) K(k^2) - (2/k) E(k^2)]`` with
    ``k^2 = 4 a b / ((a + b)^2 + dz^2)``. It is also the flux through the disc of radius ``b``
    of a unit current in the loop of radius ``a`` (over ``mu0``), which is how the iron-core
    model averages the winding's field over the core (:mod:`ufsmm_sim.magnetics.core`).
    Finite unless ``a = b`` and ``dz = 0`` (coincident loops).
    """
    k2 = 4.0 * a_m * b_m / ((a_m + b_m) ** 2 + dz_m * dz_m)
    k = math.sqrt(k2)
    return math.sqrt(a_m * b_m) * ((2.0 / k - k) * float(ellipk(k2)) - 2.0 / k * float(ellipe(k2)))
