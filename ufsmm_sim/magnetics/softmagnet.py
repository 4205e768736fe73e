"""The robot's nickel body: a uniformly magnetised soft-magnetic prism, and its wrench.

Magnetisation model
-------------------
With the body's demagnetising tensor ``N`` (diagonal in body axes: Aharoni's prism factors;
plus ``1/chi`` per axis for a finite intrinsic susceptibility) and the applied field
``H = B / mu0``, the magnetostatic energy of a uniform magnetisation is
``E(M) = mu0 V (M.N M / 2 - M.H)``. A soft magnet takes the ``M`` that minimises ``E`` subject
to ``|M| <= Ms`` (Abbott et al., IEEE T-RO 23(6), 2007, their soft-magnet model). The KKT
conditions give::

    M = (N + lambda I)^-1 H,   lambda >= 0,   lambda (|M| - Ms) = 0

so below saturation ``M = N^-1 H`` (``lambda = 0``, the linear response) and above it
``lambda > 0`` is the root of ``|(N + lambda I)^-1 H| = Ms``, a 1D monotone equation solved
here by safeguarded Newton iteration on ``1/|M(lambda)| - 1/Ms`` inside the bracket
``[max(0, |H|/Ms - N_max), |H|/Ms - N_min]``. ``lambda`` is continuous in ``H`` and zero at the
onset, so ``M``, the force and the torque are continuous through saturation. Along a
principal axis ``M = min(H_i / N_i, Ms)`` exactly. Off-axis the saturated moment turns further
towards the field than the linear one: scaling the linear moment down to ``Ms`` (the model used
before) overstates the aligning torque by x1.16 at 104 mT, x1.5 at 150 mT and x2.6-2.8 at
300 mT (tests/test_magnetics.py) with the same force magnitude.

Wrench on the point moment ``m = V M``: ``F = (m . grad) B = G m`` (equal to ``grad(m.B)`` at
fixed ``m`` because ``curl B = 0`` in the coil-free workspace; for the energy-minimising ``m``
this is also ``-grad E`` by the envelope theorem) and ``tau = m x B``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from ufsmm_sim.magnetics.loops import MU0

NI_MS_A_M: float = 4.85e5
"""Saturation magnetisation of nickel at room temperature, A/m (FACTS "Standard constants")."""

_LAMBDA_RTOL = 1e-14  # relative tolerance on |M| in the saturated root find
_LAMBDA_MAXIT = 60


def _aharoni_nz(a: float, b: float, c: float) -> float:
    """Aharoni's magnetometric N along the side ``c`` of an ``a x b x c`` prism.

    Aharoni, J. Appl. Phys. 83, 3432 (1998), eq. (1), written for half-sides; the expression
    is homogeneous of degree zero, so full sides give the same value.
    """
    abc = a * b * c
    r = math.sqrt(a * a + b * b + c * c)
    rab = math.sqrt(a * a + b * b)
    rbc = math.sqrt(b * b + c * c)
    rac = math.sqrt(a * a + c * c)
    pi_d = (
        (b * b - c * c) / (2 * b * c) * math.log((r - a) / (r + a))
        + (a * a - c * c) / (2 * a * c) * math.log((r - b) / (r + b))
        + b / (2 * c) * math.log((rab + a) / (rab - a))
        + a / (2 * c) * math.log((rab + b) / (rab - b))
        + c / (2 * a) * math.log((rbc - b) / (rbc + b))
        + c / (2 * b) * math.log((rac - a) / (rac + a))
        + 2 * math.atan(a * b / (c * r))
        + (a**3 + b**3 - 2 * c**3) / (3 * abc)
        + (a * a + b * b - 2 * c * c) / (3 * abc) * r
        + c / (a * b) * (rac + rbc)
        - (rab**3 + rbc**3 + rac**3) / (3 * abc)
    )
    return pi_d / math.pi


def demag_factors_box(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Magnetometric demagnetising factors of a rectangular prism.

    Parameters
    ----------
    a, b, c : float
        Full side lengths along x, y, z (any common unit; only ratios matter).

    Returns
    -------
    (Nx, Ny, Nz) : tuple of float
        Volume-averaged demagnetising factors of the uniformly magnetised prism (Aharoni 1998),
        each in (0, 1), summing to 1.
    """
    for name, v in (("a", a), ("b", b), ("c", c)):
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"prism side {name} = {v!r} must be finite and > 0")
    # The formula is symmetric in its first two arguments; the third is the field direction.
    return _aharoni_nz(b, c, a), _aharoni_nz(c, a, b), _aharoni_nz(a, b, c)


@njit(cache=True, nogil=True)
def saturated_lambda(
    hx: float, hy: float, hz: float, nx: float, ny: float, nz: float, ms: float
) -> float:
    """The multiplier ``lambda >= 0`` of the energy-minimising magnetisation (plain floats).

    Returns 0 below saturation (``|N^-1 H| <= Ms``), else the root of
    ``|(N + lambda)^-1 H| = Ms`` to ~1e-14 relative in ``|M|`` (3-6 Newton steps). Compiled
    (Numba): the physics calls it per hold and the allocation's compiled solver
    (:mod:`~ufsmm_sim.magnetics.allocation_kernel`) from inside its loop.
    """
    h2 = hx * hx + hy * hy + hz * hz
    mx, my, mz = hx / nx, hy / ny, hz / nz
    if mx * mx + my * my + mz * mz <= ms * ms:
        return 0.0
    hmag = math.sqrt(h2)
    n_min = min(nx, ny, nz)
    n_max = max(nx, ny, nz)
    lo = max(0.0, hmag / ms - n_max)
    hi = hmag / ms - n_min
    lam = lo
    inv_ms = 1.0 / ms
    for _ in range(_LAMBDA_MAXIT):
        ax, ay, az = 1.0 / (nx + lam), 1.0 / (ny + lam), 1.0 / (nz + lam)
        m2 = hx * hx * ax * ax + hy * hy * ay * ay + hz * hz * az * az
        m = math.sqrt(m2)
        phi = 1.0 / m - inv_ms  # increasing in lambda; root where |M| = Ms
        if phi < 0.0:
            lo = lam
        else:
            hi = lam
        if abs(m - ms) <= _LAMBDA_RTOL * ms:
            return lam
        dphi = (hx * hx * ax**3 + hy * hy * ay**3 + hz * hz * az**3) / (m2 * m)
        new = lam - phi / dphi
        if not lo < new < hi:  # Newton left the bracket: bisect
            new = 0.5 * (lo + hi)
        if new == lam:
            return lam
        lam = new
    return lam


@njit(cache=True, nogil=True)
def planar_wrench_core(
    c: float,
    s: float,
    bx: float,
    by: float,
    bz: float,
    g00: float,
    g01: float,
    g02: float,
    g10: float,
    g11: float,
    g12: float,
    g20: float,
    g21: float,
    g22: float,
    nx: float,
    ny: float,
    nz: float,
    ms: float,
    v: float,
    stiffness: bool,
) -> tuple[float, float, float, float, float, float, float]:
    """:func:`planar_wrench` on plain floats, compiled (the one implementation: the Python
    function and the physics' compiled hold loop, :mod:`ufsmm_sim.hold_loop`, call it).

    ``c, s`` are the heading's cosine and sine, ``b*`` the field (T), ``gij`` its gradient
    ``dB_i/dx_j`` (T/m), ``n*`` the effective demagnetising factors, ``ms`` the saturation
    magnetisation (A/m), ``v`` the volume (m^3). Returns force (N, 3), torque (N m, 3) and
    ``d tau_z / d theta`` (N m/rad; 0.0 unless ``stiffness``).
    """
    # body-frame field b = R^T B with body x = (c, s), body y = (-s, c); H = b / mu0
    hx = (c * bx + s * by) / MU0
    hy = (-s * bx + c * by) / MU0
    hz = bz / MU0
    lam = saturated_lambda(hx, hy, hz, nx, ny, nz, ms)
    ax, ay, az = 1.0 / (nx + lam), 1.0 / (ny + lam), 1.0 / (nz + lam)
    mxb, myb, mz = v * hx * ax, v * hy * ay, v * hz * az
    mx = c * mxb - s * myb
    my = s * mxb + c * myb
    fx = g00 * mx + g01 * my + g02 * mz
    fy = g10 * mx + g11 * my + g12 * mz
    fz = g20 * mx + g21 * my + g22 * mz
    tx, ty, tz = my * bz - mz * by, mz * bx - mx * bz, mx * by - my * bx
    if not stiffness:
        return fx, fy, fz, tx, ty, tz, 0.0
    # q = J f(b) - Df(b) (J b), body frame; J (x, y, z) = (-y, x, 0); Df = (V/mu0) dM/dH
    jbx, jby = -hy, hx  # J applied to H (Df acts on H = b / mu0, the V/mu0 folds in below)
    dx, dy, dz = ax * jbx, ay * jby, 0.0  # A^-1 (J H)
    if lam > 0.0:
        ux, uy, uz = ax * (mxb / v), ay * (myb / v), az * (mz / v)  # A^-1 M
        den = (mxb * ux + myb * uy + mz * uz) / v
        proj = (ux * jbx + uy * jby) / den
        dx, dy, dz = dx - ux * proj, dy - uy * proj, dz - uz * proj
    qx = -myb - v * dx
    qy = mxb - v * dy
    # (dm/dtheta)_z = -v dz does not enter tau_z = m_x B_y - m_y B_x
    dmx = c * qx - s * qy
    dmy = s * qx + c * qy
    return fx, fy, fz, tx, ty, tz, dmx * by - dmy * bx


@dataclass(frozen=True, eq=False)
class SoftMagnet:
    """Uniformly magnetised soft-magnetic prism (the robot's nickel body), point-moment model.

    Parameters
    ----------
    size_m : tuple of float
        Full sides ``(w, h, t)`` along body x, y, z, m (default Ni body 300 x 555 x 100 um).
    Ms : float
        Saturation magnetisation, A/m.
    chi_intrinsic : float
        Intrinsic susceptibility; ``inf`` (default) makes the response purely shape-limited,
        ``M_i = H_i / N_i``, a good approximation for nickel (chi ~ 100-600 >> 1/N_i ~ 1-10).
    volume_scale : float
        Multiplies the magnetic volume (hence moment) at fixed shape (see below).

    Notes
    -----
    Energy-minimising magnetisation (module docstring): ``M = (N_eff + lambda I)^-1 H`` with
    ``N_eff,i = N_i + 1/chi`` and ``lambda >= 0`` set by ``|M| <= Ms``. Below saturation this
    is the linear response ``M_i = H_i / N_eff,i``, so scaling all currents by ``s`` scales the
    force by ``s^2`` there; above saturation the moment turns towards the field.
    """

    size_m: tuple[float, float, float] = (300e-6, 555e-6, 100e-6)
    Ms: float = NI_MS_A_M
    chi_intrinsic: float = math.inf
    volume_scale: float = 1.0
    """Multiplies the magnetic volume (hence moment) at fixed shape: the identifiable
    "effective Ni moment" of twin-vs-real fitting (the real body's thickness, purity and
    glue-line are unknown). Demagnetising factors stay those of ``size_m``."""
    N: tuple[float, float, float] = field(init=False)
    n_eff: tuple[float, float, float] = field(init=False)
    """Per-axis ``N_i + 1/chi`` of the linear response ``M_i = H_i / n_eff_i``."""
    volume_m3: float = field(init=False)
    kappa: np.ndarray = field(init=False)
    """Per-axis moment per tesla below saturation, ``V / (mu0 (N_i + 1/chi))``, A*m^2/T."""

    def __post_init__(self) -> None:
        size = tuple(float(s) for s in self.size_m)
        if len(size) != 3 or not all(math.isfinite(s) and s > 0 for s in size):
            raise ValueError(f"size_m must be 3 finite positive lengths, got {self.size_m!r}")
        if not (math.isfinite(self.Ms) and self.Ms > 0):
            raise ValueError(f"Ms must be finite and > 0, got {self.Ms!r}")
        if not (self.chi_intrinsic > 0):
            raise ValueError(f"chi_intrinsic must be > 0 (inf allowed), got {self.chi_intrinsic!r}")
        n = demag_factors_box(*size)
        if not (math.isfinite(self.volume_scale) and self.volume_scale > 0):
            raise ValueError(f"volume_scale must be finite and > 0, got {self.volume_scale!r}")
        vol = size[0] * size[1] * size[2] * self.volume_scale
        n_eff = tuple(ni + 1.0 / self.chi_intrinsic for ni in n)
        kappa = np.array([vol / (MU0 * ne) for ne in n_eff])
        kappa.flags.writeable = False
        object.__setattr__(self, "size_m", size)
        object.__setattr__(self, "N", n)
        object.__setattr__(self, "n_eff", n_eff)
        object.__setattr__(self, "volume_m3", vol)
        object.__setattr__(self, "kappa", kappa)

    @property
    def m_sat(self) -> float:
        """Saturated moment ``V * Ms``, A*m^2."""
        return self.volume_m3 * self.Ms

    def saturation_lambda(self, B_body: Any) -> float:
        """The multiplier ``lambda`` (0 below saturation) for a body-frame field (T)."""
        bx, by, bz = (float(v) / MU0 for v in B_body)
        nx, ny, nz = self.n_eff
        return saturated_lambda(bx, by, bz, nx, ny, nz, self.Ms)

    def moment_body(self, B_body: Any) -> np.ndarray:
        """Induced moment for an applied field, both in the body frame.

        Parameters
        ----------
        B_body : array_like, shape (3,)
            Applied flux density in body axes, T.

        Returns
        -------
        ndarray, shape (3,)
            Moment ``V * M``, A*m^2, body axes (energy-minimising, ``|M| <= Ms``).
        """
        b = np.asarray(B_body, dtype=float)
        lam = self.saturation_lambda(b)
        return self.volume_m3 * (b / MU0) / (np.asarray(self.n_eff) + lam)

    def moment_jacobian_body(self, B_body: Any) -> np.ndarray:
        """``d m / d B`` in body axes, A*m^2/T, shape (3, 3) (symmetric).

        Below saturation ``diag(kappa)``. Above it, from ``(N + lambda) M = H`` and
        ``M . dM = 0``: ``dM/dH = A^-1 - (A^-1 M)(A^-1 M)^T / (M . A^-1 M)`` with
        ``A = N + lambda I``.
        """
        b = np.asarray(B_body, dtype=float)
        lam = self.saturation_lambda(b)
        a_inv = 1.0 / (np.asarray(self.n_eff) + lam)
        jac = np.diag(a_inv)
        if lam > 0.0:
            mvec = (b / MU0) * a_inv
            u = a_inv * mvec
            jac = jac - np.outer(u, u) / float(mvec @ u)
        return jac * (self.volume_m3 / MU0)


def magnetic_wrench(
    magnet: SoftMagnet, R: Any, B: Any, G: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Force and torque on the body's induced point moment.

    Parameters
    ----------
    magnet : SoftMagnet
    R : array_like, shape (3, 3)
        Rotation body -> world.
    B : array_like, shape (3,)
        Applied flux density at the body centre, world frame, T.
    G : array_like, shape (3, 3)
        Its gradient, T/m, ``G[i, j] = dB_i/dx_j``.

    Returns
    -------
    F : ndarray, shape (3,)
        Force ``(m . grad) B = G @ m``, N.
    tau : ndarray, shape (3,)
        Torque ``m x B``, N*m.
    m_world : ndarray, shape (3,)
        Induced moment, world frame, A*m^2.
    """
    R = np.asarray(R, dtype=float)
    B = np.asarray(B, dtype=float)
    m_world = R @ magnet.moment_body(R.T @ B)
    return np.asarray(G, dtype=float) @ m_world, np.cross(m_world, B), m_world


def planar_wrench(
    magnet: SoftMagnet,
    heading_rad: float,
    B: Sequence[float],
    G: Sequence[Sequence[float]],
    *,
    stiffness: bool = False,
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """Plain-float wrench for a body rotated about z only, and optionally ``d tau_z / d theta``.

    Same physics as :func:`magnetic_wrench` with ``R = rot_z(heading)``, in Python floats
    (numpy's per-call overhead dominates for 3-vectors).

    Parameters
    ----------
    magnet : SoftMagnet
    heading_rad : float
        Body heading about +z, rad.
    B : sequence of 3 float
        Field, world frame, T.
    G : sequence of 3 sequences of 3 float
        Gradient, T/m.
    stiffness : bool
        Also return ``d tau_z / d theta`` at fixed ``B`` (N*m/rad): with ``m = R f(R^T B)``,
        ``dm/dtheta = R (J f(b) - Df(b) J b)`` where ``J`` is the 90-degree rotation about z
        and ``Df`` the moment's Jacobian (:meth:`SoftMagnet.moment_jacobian_body`).

    Returns
    -------
    F : tuple of 3 float
        Force, N.
    tau : tuple of 3 float
        Torque, N*m.
    dtau_dtheta : float
        ``d tau_z / d theta`` (0.0 unless ``stiffness``).
    """
    g0, g1, g2 = G
    nx, ny, nz = magnet.n_eff
    fx, fy, fz, tx, ty, tz, dtau = planar_wrench_core(
        math.cos(heading_rad),
        math.sin(heading_rad),
        *B,
        *g0,
        *g1,
        *g2,
        nx,
        ny,
        nz,
        magnet.Ms,
        magnet.volume_m3,
        stiffness,
    )
    return (fx, fy, fz), (tx, ty, tz), dtau


def magnetic_wrench_planar(
    magnet: SoftMagnet, heading_rad: float, B: Sequence[float], G: Sequence[Sequence[float]]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Plain-float :func:`magnetic_wrench` for a body rotated about z only.

    Same physics and results as ``magnetic_wrench(magnet, rot_z(heading), B, G)[:2]``.

    Parameters
    ----------
    magnet : SoftMagnet
    heading_rad : float
        Body heading about +z, rad.
    B : sequence of 3 float
        Field, world frame, T (pass ``B.tolist()`` for an ndarray).
    G : sequence of 3 sequences of 3 float
        Gradient, T/m (``G.tolist()``).

    Returns
    -------
    F, tau : tuple of 3 float
        Force (N) and torque (N*m), world frame.
    """
    force, tau, _ = planar_wrench(magnet, heading_rad, B, G)
    return force, tau


def rot_z(theta_rad: float) -> np.ndarray:
    """Rotation matrix body -> world for a heading about +z, shape (3, 3)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
