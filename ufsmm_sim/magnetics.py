"""Coil fields and gradients, the soft-magnet Ni body, magnetic force/torque, current allocation.

Pure numpy/scipy, SI units at every boundary (m, A, T, T/m, A*m^2, N, N*m).

Layers, bottom to top (as in magpylib: vectorised functions below, objects above):

* :func:`loop_field` -- exact off-axis field of coaxial circular current loops (complete
  elliptic integrals), vectorised over observers and loops.
* :class:`Coil`, :class:`CoilSystem` -- finite solenoids as ``n_loops`` loops each; field and
  gradient at points for given currents, and per-ampere unit fields for the physics cache.
* :func:`demag_factors_box`, :class:`SoftMagnet` -- the nickel body as a uniformly magnetised
  soft-magnetic prism with shape anisotropy and a saturation cap.
* :func:`magnetic_wrench`, :func:`magnetic_wrench_planar` -- force ``(m . grad) B`` and torque
  ``m x B`` on the body's point moment.
* :func:`allocate_currents`, :func:`force_at` -- inverse map: requested in-plane force at a pose
  -> coil currents within the rig's limits.

Conventions: ``G[..., i, j] = dB_i / dx_j``. The robot heading ``theta`` rotates the body frame
from the dish frame about +z: body +x = ``(cos t, sin t)``, body +y = ``(-sin t, cos t)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import ellipe, ellipk

from ufsmm_sim.errors import ConfigError

MU0: float = 4e-7 * math.pi
"""Vacuum permeability, T*m/A (the pre-2019 exact value; the 2019 SI value differs by 1e-10)."""

NI_MS_A_M: float = 4.85e5
"""Saturation magnetisation of nickel at room temperature, A/m (FACTS "Standard constants")."""

DEFAULT_N_LOOPS: int = 12
"""Loops per finite solenoid (midpoint rule over the winding: loop j at the centre of the j-th
of n equal slices). On the axis of the default coil (R = 10 mm, L = 20 mm) 12 loops are within
0.09 % of the analytic finite-solenoid field inside the winding, 0.24 % 8 mm past its end face
and 0.17 % at the dish centre (8: 0.54 %, 16: 0.14 % worst), a bias the fitted core gain
absorbs; the 4-coil, 7-point stencil stays one numpy pass of 336 elliptic evaluations."""

FD_STEP_M: float = 1e-5
"""Central-difference step for the gradient, m. Truncation error is ``h^2/6 * d3B/dx3``, about
``(h / L)^2 / 6 ~ 1e-7`` relative for field length scales L ~ 1 cm; round-off is
``eps * L / h ~ 1e-13`` relative. 10 um also keeps stencil points at the dish centre (on the
coil axes) inside the on-axis series branch of :func:`loop_field`."""

# Below this value of rho^2 / (a^2 + z^2) the loop field uses its on-axis Taylor series: there
# the elliptic-integral bracket of B_rho cancels to second order (relative error ~ eps / m^2),
# while the series' truncation error is ~ (rho^2 / (a^2 + z^2))^2. Both are ~1e-10 here.
_SERIES_X = 1e-6


# --------------------------------------------------------------------------------------------
# Bottom layer: circular loops
# --------------------------------------------------------------------------------------------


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
        ``mu0 * N * I`` (times any gain) per loop, T*m.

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
        ``mu0 * turns * current * gain`` per loop, T*m.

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


# --------------------------------------------------------------------------------------------
# Coils
# --------------------------------------------------------------------------------------------

_COIL_REQUIRED = ("name", "centre_m", "axis", "radius_m", "length_m", "turns", "max_current_A")
_COIL_OPTIONAL = ("gain",)


def _vec3(value: Any, where: str, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{where}: {key} = {value!r} is invalid; allowed: 3 finite numbers")
    return arr


def _positive(value: Any, where: str, key: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(value, bool) or not math.isfinite(x) or x <= 0.0:
        raise ConfigError(f"{where}: {key} = {value!r} is invalid; allowed: a finite number > 0")
    return x


@dataclass(frozen=True, eq=False)
class Coil:
    """One electromagnet: a finite air-core solenoid times a linear core gain.

    Attributes
    ----------
    name : str
        Label (e.g. ``"+x"``).
    centre_m : ndarray, shape (3,)
        Centre of the winding, m (read-only).
    axis : ndarray, shape (3,)
        Unit axis; a positive current's field points along it at the coil centre (normalised
        on construction; a zero or non-finite axis is a ValueError).
    radius_m : float
        Winding radius, m (a thin-walled winding: the rig file gives one radius).
    length_m : float
        Winding length along the axis, m.
    turns : float
        Number of turns.
    max_current_A : float
        Magnitude limit of this coil's current, A.
    gain : float
        Multiplies the air-core field everywhere, standing in for a soft-iron core. Linear
        (no core saturation) and uniform in space: a real core also reshapes the field near
        the coil, which a single factor cannot; at the dish (several coil radii away) the
        core's main effect is a larger equivalent dipole, which this captures.
    """

    name: str
    centre_m: np.ndarray
    axis: np.ndarray
    radius_m: float
    length_m: float
    turns: float
    max_current_A: float
    gain: float = 1.0

    def __post_init__(self) -> None:
        centre = np.array(self.centre_m, dtype=float).reshape(3)
        axis = np.array(self.axis, dtype=float).reshape(3)
        norm = float(np.linalg.norm(axis))
        if not np.all(np.isfinite(axis)) or norm == 0.0:
            raise ValueError(f"coil {self.name!r}: axis {axis.tolist()} must be finite, non-zero")
        axis = axis / norm
        centre.flags.writeable = False
        axis.flags.writeable = False
        object.__setattr__(self, "centre_m", centre)
        object.__setattr__(self, "axis", axis)
        for key in ("radius_m", "length_m", "turns", "max_current_A", "gain"):
            value = float(getattr(self, key))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"coil {self.name!r}: {key} = {value!r} must be finite and > 0")
            object.__setattr__(self, key, value)

    @property
    def dipole_moment_per_A(self) -> float:
        """Far-field dipole moment per ampere, ``gain * turns * pi * radius^2``, A*m^2/A."""
        return self.gain * self.turns * math.pi * self.radius_m**2

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> Coil:
        """Build a coil from one entry of a rig file's ``coils`` list.

        Parameters
        ----------
        d : mapping
            Keys ``name, centre_m, axis, radius_m, length_m, turns, max_current_A`` and
            optionally ``gain`` (default 1).
        where : str
            Location for error messages, e.g. ``"rig.yaml: coils[2]"``.

        Raises
        ------
        ConfigError
            Not a mapping, missing or unknown key, non-finite or non-positive number, zero
            axis; the message names ``where``, the key, the value and what is allowed.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"{where}: expected a mapping of coil keys, got {d!r}")
        missing = [k for k in _COIL_REQUIRED if k not in d]
        if missing:
            raise ConfigError(
                f"{where}: missing key {missing[0]!r}; required keys: {list(_COIL_REQUIRED)}"
            )
        unknown = sorted(str(k) for k in d if k not in _COIL_REQUIRED + _COIL_OPTIONAL)
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r}; "
                f"allowed keys: {list(_COIL_REQUIRED + _COIL_OPTIONAL)}"
            )
        name = d["name"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: name = {name!r} is invalid; allowed: a non-empty string")
        centre = _vec3(d["centre_m"], where, "centre_m")
        axis = _vec3(d["axis"], where, "axis")
        if not np.any(axis):
            raise ConfigError(f"{where}: axis = {d['axis']!r} is invalid; allowed: non-zero")
        values = {
            k: _positive(d[k], where, k) for k in ("radius_m", "length_m", "turns", "max_current_A")
        }
        gain = _positive(d.get("gain", 1.0), where, "gain")
        return cls(name=name, centre_m=centre, axis=axis, gain=gain, **values)


@dataclass(frozen=True, eq=False)
class _LoopArrays:
    """All loops of all coils, shape (ncoils, n_loops, ...), per ampere."""

    centres: np.ndarray  # (C, L, 3)
    axes: np.ndarray  # (C, L, 3)
    radii: np.ndarray  # (C, L)
    scale: np.ndarray  # (C, L): mu0 * turns/n_loops * gain, T*m per A


# Central-difference stencil: centre, then +h and -h along x, y, z.
_STENCIL = np.array(
    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)


class CoilSystem:
    """The rig's electromagnets; field and gradient are superpositions linear in current.

    Parameters
    ----------
    coils : sequence of Coil
        Coils in command order (the rig's order is +x, -x, +y, -y).
    total_max_current_A : float, optional
        Supply limit on the sum of ``|I|`` over coils, A. None: no total limit.
    n_loops : int
        Loops per solenoid (:data:`DEFAULT_N_LOOPS`).
    fd_step_m : float
        Central-difference step for gradients (:data:`FD_STEP_M`).
    """

    def __init__(
        self,
        coils: Sequence[Coil],
        total_max_current_A: float | None = None,
        *,
        n_loops: int = DEFAULT_N_LOOPS,
        fd_step_m: float = FD_STEP_M,
    ) -> None:
        self.coils: tuple[Coil, ...] = tuple(coils)
        if not self.coils:
            raise ValueError("a coil system needs at least one coil")
        if n_loops < 1:
            raise ValueError(f"n_loops must be >= 1, got {n_loops}")
        if not (math.isfinite(fd_step_m) and fd_step_m > 0.0):
            raise ValueError(f"fd_step_m must be finite and > 0, got {fd_step_m}")
        self.n: int = len(self.coils)
        self.max_current_A: np.ndarray = np.array([c.max_current_A for c in self.coils])
        self.max_current_A.flags.writeable = False
        if total_max_current_A is not None:
            total_max_current_A = float(total_max_current_A)
            if not (math.isfinite(total_max_current_A) and total_max_current_A > 0.0):
                raise ValueError(f"total_max_current_A must be > 0, got {total_max_current_A}")
        self.total_max_current_A: float | None = total_max_current_A
        self.n_loops = int(n_loops)
        self.fd_step_m = float(fd_step_m)

        # Midpoint rule over the winding: loop j sits at the centre of the j-th of n_loops equal
        # slices and carries turns / n_loops turns.
        frac = (np.arange(self.n_loops) + 0.5) / self.n_loops - 0.5  # (L,)
        centres = np.array(
            [c.centre_m + np.outer(frac * c.length_m, c.axis) for c in self.coils]
        )  # (C, L, 3)
        axes = np.broadcast_to(
            np.array([c.axis for c in self.coils])[:, None, :], centres.shape
        ).copy()
        radii = np.array([[c.radius_m] * self.n_loops for c in self.coils])
        scale = np.array(
            [[MU0 * c.turns / self.n_loops * c.gain] * self.n_loops for c in self.coils]
        )
        self._loops = _LoopArrays(centres, axes, radii, scale)
        self._stencil = _STENCIL * self.fd_step_m  # (7, 3)

    @classmethod
    def from_config(
        cls,
        coils: Sequence[Mapping[str, Any]],
        total_max_current_A: float | None,
        where: str,
        **kwargs: Any,
    ) -> CoilSystem:
        """Build from a rig file's ``coils`` list and ``total_max_current_A``.

        Raises
        ------
        ConfigError
            Any bad coil entry (message names ``where: coils[i]``) or a bad total limit.
        """
        if not isinstance(coils, Sequence) or isinstance(coils, str) or not coils:
            raise ConfigError(f"{where}: coils = {coils!r} is invalid; allowed: a non-empty list")
        built = [Coil.from_dict(d, f"{where}: coils[{i}]") for i, d in enumerate(coils)]
        if total_max_current_A is not None:
            total_max_current_A = _positive(total_max_current_A, where, "total_max_current_A")
        return cls(built, total_max_current_A, **kwargs)

    # ---------------------------------------------------------------------------- evaluation

    def _unit_fields_at(self, points: np.ndarray) -> np.ndarray:
        """Per-coil field per ampere at points (P, 3) -> (P, C, 3), T/A."""
        lp = self._loops
        b = loop_field(points[:, None, None, :], lp.centres, lp.axes, lp.radii, lp.scale)
        return b.sum(axis=2)

    def _unit_fields_and_gradients(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) points -> Bk (P, C, 3) T/A and Gk (P, C, 3, 3) T/(m*A), one numpy pass."""
        p = points.shape[0]
        stencil_pts = (points[:, None, :] + self._stencil).reshape(-1, 3)  # (P*7, 3)
        b = self._unit_fields_at(stencil_pts).reshape(p, 7, self.n, 3)
        bk = b[:, 0]
        # d/dx_j from the (+h, -h) pair along axis j: rows 1,3,5 are +h, rows 2,4,6 are -h.
        diff = (b[:, 1::2] - b[:, 2::2]) / (2.0 * self.fd_step_m)  # (P, 3_j, C, 3_i)
        gk = np.transpose(diff, (0, 2, 3, 1))  # (P, C, i, j)
        return bk, gk

    def _check_currents(self, currents_A: Any) -> np.ndarray:
        cur = np.asarray(currents_A, dtype=float)
        if cur.shape != (self.n,):
            raise ValueError(f"currents_A must have shape ({self.n},), got {cur.shape}")
        if not np.all(np.isfinite(cur)):
            raise ValueError(f"currents_A must be finite, got {cur.tolist()}")
        return cur

    @staticmethod
    def _check_points(points_m: Any) -> np.ndarray:
        pts = np.asarray(points_m, dtype=float)
        if pts.ndim == 1:
            pts = pts[None, :]
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points_m must have shape (n, 3) or (3,), got {np.shape(points_m)}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points_m must be finite")
        return pts

    def field(self, points_m: Any, currents_A: Any) -> np.ndarray:
        """Flux density only (no gradient stencil).

        Parameters
        ----------
        points_m : array_like, shape (n, 3) or (3,)
            Observer positions, m.
        currents_A : array_like, shape (ncoils,)
            Coil currents, A.

        Returns
        -------
        ndarray, shape (n, 3)
            Flux density, T.
        """
        pts = self._check_points(points_m)
        cur = self._check_currents(currents_A)
        return np.einsum("pci,c->pi", self._unit_fields_at(pts), cur)

    def field_gradient(self, points_m: Any, currents_A: Any) -> tuple[np.ndarray, np.ndarray]:
        """Flux density and its gradient at points for given currents.

        Parameters
        ----------
        points_m : array_like, shape (n, 3) or (3,)
            Observer positions, m ((3,) is treated as n = 1).
        currents_A : array_like, shape (ncoils,)
            Coil currents, A (limits are not checked here: field maps may exceed them).

        Returns
        -------
        B : ndarray, shape (n, 3)
            Flux density, T.
        G : ndarray, shape (n, 3, 3)
            Gradient, T/m, ``G[k, i, j] = dB_i/dx_j`` at point k (central differences with
            step :attr:`fd_step_m`).

        Raises
        ------
        ValueError
            Wrong shape or non-finite points or currents.
        """
        pts = self._check_points(points_m)
        cur = self._check_currents(currents_A)
        bk, gk = self._unit_fields_and_gradients(pts)
        return np.einsum("pci,c->pi", bk, cur), np.einsum("pcij,c->pij", gk, cur)

    def unit_fields(self, point_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-coil field and gradient per ampere at one point, for caching in the physics loop.

        Parameters
        ----------
        point_m : array_like, shape (3,)
            Observer position, m.

        Returns
        -------
        Bk : ndarray, shape (ncoils, 3)
            Field per ampere of each coil, T/A: ``B = currents @ Bk``.
        Gk : ndarray, shape (ncoils, 3, 3)
            Gradient per ampere, T/(m*A), ``Gk[c, i, j] = dB_i/dx_j``:
            ``G = np.tensordot(currents, Gk, 1)``.
        """
        pt = np.asarray(point_m, dtype=float).reshape(1, 3)
        if not np.all(np.isfinite(pt)):
            raise ValueError(f"point_m must be finite, got {pt.ravel().tolist()}")
        bk, gk = self._unit_fields_and_gradients(pt)
        return bk[0], gk[0]


# --------------------------------------------------------------------------------------------
# The soft-magnetic Ni body
# --------------------------------------------------------------------------------------------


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

    Notes
    -----
    Below saturation, along the principal (body) axes, ``M_i = H_i / (N_i + 1/chi)`` with
    ``H = B / mu0`` the applied field. If ``|M| > Ms``, ``M`` is scaled to ``|M| = Ms`` keeping
    the linear-response direction. This is exact along a principal axis and continuous at the
    onset of saturation; off-axis in strong fields the real saturated moment turns further
    towards the field than this, so the model slightly overstates the aligning torque and the
    sideways force in fields well above saturation. It also makes the moment direction a
    function of the field direction only, so scaling all currents by s scales the force by
    s^2 (unsaturated) or s (saturated) without turning it, which :func:`allocate_currents` uses.
    """

    size_m: tuple[float, float, float] = (300e-6, 555e-6, 100e-6)
    Ms: float = NI_MS_A_M
    chi_intrinsic: float = math.inf
    volume_scale: float = 1.0
    """Multiplies the magnetic volume (hence moment) at fixed shape: the identifiable
    "effective Ni moment" of twin-vs-real fitting (the real body's thickness, purity and
    glue-line are unknown). Demagnetising factors stay those of ``size_m``."""
    N: tuple[float, float, float] = field(init=False)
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
        kappa = np.array([vol / (MU0 * (ni + 1.0 / self.chi_intrinsic)) for ni in n])
        kappa.flags.writeable = False
        object.__setattr__(self, "size_m", size)
        object.__setattr__(self, "N", n)
        object.__setattr__(self, "volume_m3", vol)
        object.__setattr__(self, "kappa", kappa)

    @property
    def m_sat(self) -> float:
        """Saturated moment ``V * Ms``, A*m^2."""
        return self.volume_m3 * self.Ms

    def moment_body(self, B_body: Any) -> np.ndarray:
        """Induced moment for an applied field, both in the body frame.

        Parameters
        ----------
        B_body : array_like, shape (3,)
            Applied flux density in body axes, T.

        Returns
        -------
        ndarray, shape (3,)
            Moment ``V * M``, A*m^2, body axes.
        """
        m = self.kappa * np.asarray(B_body, dtype=float)
        mag = float(np.sqrt(m @ m))
        cap = self.m_sat
        return m * (cap / mag) if mag > cap else m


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
        Force ``(m . grad) B = G @ m``, N (equal to ``grad(m . B)`` at fixed m because
        ``curl B = 0`` in the coil-free workspace).
    tau : ndarray, shape (3,)
        Torque ``m x B``, N*m.
    m_world : ndarray, shape (3,)
        Induced moment, world frame, A*m^2.
    """
    R = np.asarray(R, dtype=float)
    B = np.asarray(B, dtype=float)
    m_world = R @ magnet.moment_body(R.T @ B)
    return np.asarray(G, dtype=float) @ m_world, np.cross(m_world, B), m_world


def magnetic_wrench_planar(
    magnet: SoftMagnet, heading_rad: float, B: Sequence[float], G: Sequence[Sequence[float]]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Plain-float :func:`magnetic_wrench` for a body rotated about z only (the physics step).

    Same physics and results as ``magnetic_wrench(magnet, Rz(heading), B, G)[:2]``, written
    in Python floats because numpy's per-call overhead dominates for 3-vectors (see
    benchmarks/bench_magnetics.py).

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
    c = math.cos(heading_rad)
    s = math.sin(heading_rad)
    bx, by, bz = B
    kx, ky, kz = magnet.kappa.tolist()
    # body-frame field: R^T B with body x = (c, s), body y = (-s, c)
    mxb = kx * (c * bx + s * by)
    myb = ky * (-s * bx + c * by)
    mz = kz * bz
    mag2 = mxb * mxb + myb * myb + mz * mz
    cap = magnet.m_sat
    if mag2 > cap * cap:
        f = cap / math.sqrt(mag2)
        mxb *= f
        myb *= f
        mz *= f
    mx = c * mxb - s * myb
    my = s * mxb + c * myb
    g0, g1, g2 = G
    force = (
        g0[0] * mx + g0[1] * my + g0[2] * mz,
        g1[0] * mx + g1[1] * my + g1[2] * mz,
        g2[0] * mx + g2[1] * my + g2[2] * mz,
    )
    tau = (my * bz - mz * by, mz * bx - mx * bz, mx * by - my * bx)
    return force, tau


def rot_z(theta_rad: float) -> np.ndarray:
    """Rotation matrix body -> world for a heading about +z, shape (3, 3)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# Forward model at a pose, and inverse allocation
# --------------------------------------------------------------------------------------------


def force_at(
    system: CoilSystem,
    magnet: SoftMagnet,
    position_m: Any,
    heading_rad: float,
    currents_A: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Magnetic force and torque on the body at a pose for given currents.

    Parameters
    ----------
    system : CoilSystem
    magnet : SoftMagnet
    position_m : array_like, shape (3,)
        Body centre, dish frame, m.
    heading_rad : float
        Body heading about +z, rad.
    currents_A : array_like, shape (ncoils,)
        Coil currents, A.

    Returns
    -------
    F : ndarray, shape (3,)
        Force, N.
    tau : ndarray, shape (3,)
        Torque, N*m.
    """
    B, G = system.field_gradient(position_m, currents_A)
    F, tau, _ = magnetic_wrench(magnet, rot_z(heading_rad), B[0], G[0])
    return F, tau


def _project_limits(y: np.ndarray, cap: np.ndarray, total: float | None) -> np.ndarray:
    """Euclidean projection onto ``{|x_k| <= cap_k, sum |x_k| <= total}``.

    The solution is ``x_k = sign(y_k) * clip(|y_k| - lam, 0, cap_k)`` with the smallest
    ``lam >= 0`` meeting the total; ``sum`` is piecewise linear in ``lam``, so ``lam`` is found
    exactly between breakpoints.
    """
    ay = np.abs(y)
    x = np.minimum(ay, cap)
    if total is None or x.sum() <= total:
        return np.sign(y) * x
    bps = np.unique(np.concatenate([np.maximum(ay - cap, 0.0), ay, [0.0]]))
    phi = np.clip(ay[None, :] - bps[:, None], 0.0, cap[None, :]).sum(axis=1)  # decreasing
    k = int(np.searchsorted(-phi, -total))  # first breakpoint with phi <= total
    lo, hi = bps[k - 1], bps[k]
    flo, fhi = phi[k - 1], phi[k]
    lam = hi if flo == fhi else lo + (flo - total) * (hi - lo) / (flo - fhi)
    return np.sign(y) * np.clip(ay - lam, 0.0, cap)


def _initial_guess(
    bk: np.ndarray,
    gk: np.ndarray,
    R: np.ndarray,
    magnet: SoftMagnet,
    cap: np.ndarray,
    f_req: np.ndarray,
) -> np.ndarray:
    """Adjacent-pair policy: split the request between the two coils whose single-coil pulls
    bracket it (force ~ I^2 below saturation, cross terms ignored); positive currents, so the
    pair's fields add towards the pull. ``R`` is unused: see the comment below."""
    n = len(cap)
    dirs = np.zeros((n, 2))
    eff = np.zeros(n)
    # Each coil's pull on a body already turned to its field (m = kappa_long B, unsaturated),
    # i.e. where the robot will face: pulls point at the coils whatever the current heading.
    k_long = float(np.max(magnet.kappa))
    for k in range(n):
        F = k_long * cap[k] ** 2 * (gk[k] @ bk[k])
        norm = float(np.hypot(F[0], F[1]))
        if norm > 0.0:
            dirs[k] = F[:2] / norm
            eff[k] = norm / cap[k] ** 2
    best: tuple[float, np.ndarray] | None = None
    for a in range(n):
        for b in range(a + 1, n):
            mat = np.column_stack([dirs[a], dirs[b]])
            if eff[a] == 0.0 or eff[b] == 0.0 or abs(np.linalg.det(mat)) < 1e-6:
                continue
            alpha, beta = np.linalg.solve(mat, f_req)
            if alpha < 0.0 or beta < 0.0:
                continue
            x = np.zeros(n)
            x[a] = math.sqrt(alpha / eff[a])
            x[b] = math.sqrt(beta / eff[b])
            if best is None or x.sum() < best[0]:
                best = (float(x.sum()), x)
    if best is not None:
        return best[1]
    # No bracketing pair: the single coil best aligned with the request.
    k = int(np.argmax(dirs @ f_req))
    x = np.zeros(n)
    if eff[k] > 0.0:
        x[k] = math.sqrt(float(np.hypot(*f_req)) / eff[k])
    return x


def allocate_currents(
    system: CoilSystem,
    magnet: SoftMagnet,
    position_m: Any,
    heading_rad: float,
    force_N: Any,
    *,
    max_fraction: float = 1.0,
    torque_weight: float = 3.0,
    cross_weight: float = 10.0,
    current_weight: float = 1e-3,
    max_iter: int = 40,
    n_starts: int = 2,
    unit_fields: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Coil currents that best produce a requested in-plane force on the body at a pose.

    Parameters
    ----------
    system : CoilSystem
    magnet : SoftMagnet
    position_m : array_like, shape (3,)
        Body (Ni) centre, dish frame, m.
    heading_rad : float
        Body heading, rad: body +y (the long, easy axis and the push direction) is
        ``(-sin t, cos t)``.
    force_N : array_like, shape (2,)
        Requested force in the dish plane, N.
    max_fraction : float
        Use at most this fraction (0, 1] of the per-coil and total current limits.
    torque_weight : float
        Weight of the field component across the body's long axis, relative to the field one
        coil makes there at full current. That component is what makes the aligning torque
        (and a zero one with the field along the short axis is an unstable balance, which a
        plain torque term would accept); keeping it zero keeps the robot facing its heading.
    cross_weight : float
        Weight of the force error across the requested direction relative to the error along
        it. > 1 makes an infeasible request keep its direction and lose magnitude.
    current_weight : float
        Weight of ``I_k / I_max_k``: picks the smallest currents among equivalent solutions.
    max_iter : int
        Iteration cap of the solver, per start.
    n_starts : int
        Number of starting points the solver runs from (see Notes).
    unit_fields : (Bk, Gk), optional
        Cached :meth:`CoilSystem.unit_fields` at ``position_m``, to skip recomputing them.

    Returns
    -------
    ndarray, shape (ncoils,)
        Currents, A, within ``max_fraction`` of every limit (they pass
        :func:`ufsmm_sim.backend.validate_currents`).

    Raises
    ------
    ValueError
        Non-finite or wrongly shaped request, pose or ``max_fraction`` outside (0, 1].

    Notes
    -----
    Method: bounded nonlinear least squares over the currents ``I``, solved by a projected
    Levenberg-Marquardt iteration (deterministic; analytic Jacobian; Euclidean projection
    onto the per-coil box intersected with the total-current L1 ball). Starts: the
    adjacent-pair policy and the sign patterns of equal currents, each moved onto the
    aligned set and scaled to the request; the ``n_starts`` cheapest are refined and the best
    result returned. Residuals, all dimensionless::

        (F . u - |F_req|) / |F_req|                along-track force error
        cross_weight  * (F . v) / |F_req|          cross-track error (v = u turned 90 deg)
        torque_weight * B_xbody / B_ref            field across the body's long axis
        current_weight * I_k / I_max_k             regularisation

    The forward model is the full one (:class:`SoftMagnet` with shape anisotropy and
    saturation, fields from the unit fields at the body). Below saturation every force is a
    quadratic form in ``I`` (``F_i = I^T Q_i I``), which is precomputed per call so that each
    iteration costs a few 4 x 4 products; saturation rescales it by ``m_sat / |m_lin|``.
    Requests along the body's +/-y axis can be met with zero torque; requests across it are
    traded against the torque term (the robot would otherwise turn). A request beyond the
    coils' reach ends on the limits with the largest force near the requested direction (the
    "saturated" answer). The out-of-plane force (into the floor) is not controlled. A zero
    request returns zero currents.
    """
    f_req = np.asarray(force_N, dtype=float)
    if f_req.shape != (2,) or not np.all(np.isfinite(f_req)):
        raise ValueError(f"force_N must be 2 finite numbers (N), got {np.asarray(force_N)!r}")
    pos = np.asarray(position_m, dtype=float)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise ValueError(f"position_m must be 3 finite numbers (m), got {pos!r}")
    if not math.isfinite(float(heading_rad)):
        raise ValueError(f"heading_rad must be finite, got {heading_rad!r}")
    if not (0.0 < max_fraction <= 1.0):
        raise ValueError(f"max_fraction must be in (0, 1], got {max_fraction!r}")
    n = system.n
    f_mag = float(np.hypot(f_req[0], f_req[1]))
    if f_mag == 0.0:
        return np.zeros(n)

    bk, gk = system.unit_fields(pos) if unit_fields is None else unit_fields
    R = rot_z(float(heading_rad))
    cap = system.max_current_A * max_fraction
    total = system.total_max_current_A
    total = None if total is None else total * max_fraction
    u = f_req / f_mag
    v = np.array([-u[1], u[0]])

    # Quadratic forms of the unsaturated model: m_lin = P I, F = sum_k I_k Gk m_lin.
    P = (R * magnet.kappa) @ R.T @ bk.T  # (3, C)
    Q = np.einsum("kij,jl->ikl", gk[:, :2, :], P)  # (2, C, C): F_i = I^T Q_i I
    qu = u[0] * Q[0] + u[1] * Q[1]
    qv = v[0] * Q[0] + v[1] * Q[1]
    qu = (qu + qu.T) / f_mag
    qv = cross_weight * (qv + qv.T) / f_mag
    b_ref = float(np.max(np.linalg.norm(bk, axis=1) * cap))
    c_align = (torque_weight / b_ref) * (bk @ R[:, 0])  # body-x field component per A
    reg = current_weight / cap
    m_sat = magnet.m_sat
    rows = np.empty((3 + n, n))
    rows[3:] = np.diag(reg)

    def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        qux = qu @ x
        qvx = qv @ x
        fu = 0.5 * float(x @ qux)
        fv = 0.5 * float(x @ qvx)
        px = P @ x
        mlin = math.sqrt(float(px @ px))
        if mlin > m_sat:  # saturated: F = (m_sat / |P I|) * F_lin
            sc = m_sat / mlin
            dsc = (-sc / (mlin * mlin)) * (px @ P)
            rows[0] = sc * qux + fu * dsc
            rows[1] = sc * qvx + fv * dsc
            fu *= sc
            fv *= sc
        else:
            rows[0] = qux
            rows[1] = qvx
        rows[2] = c_align
        r = np.concatenate([[fu - 1.0, fv, float(c_align @ x)], reg * x])
        return r, rows.copy()

    def start_from(x: np.ndarray) -> np.ndarray:
        # Move a guess onto the aligned set {B_xbody = 0} (nearest point) and rescale it to
        # the requested magnitude (F ~ I^2): starting off that set lets the torque term drag
        # the currents towards I = 0, a stationary point of every force residual.
        cc = float(c_align @ c_align)
        if cc > 0.0:
            x_al = x - c_align * (float(c_align @ x) / cc)
            fu_al = 0.5 * float(x_al @ qu @ x_al)
            if fu_al > 0.0:
                x = x_al / math.sqrt(fu_al)
        return _project_limits(x, cap, total)

    def solve(x: np.ndarray) -> tuple[float, np.ndarray]:
        r, J = residual(x)
        cost = float(r @ r)
        # Levenberg-Marquardt in scaled variables x / cap, so the damping treats coils alike.
        Js = J * cap
        mu = 1e-3 * float(np.max(np.sum(Js * Js, axis=0))) + 1e-12
        eye = np.eye(n)
        for _ in range(max_iter):
            Js = J * cap
            step = np.linalg.solve(Js.T @ Js + mu * eye, -(Js.T @ r)) * cap
            x_new = x + step
            if np.any(np.abs(x_new) > cap) or (total is not None and np.abs(x_new).sum() > total):
                x_new = _project_limits(x_new, cap, total)
            r_new, J_new = residual(x_new)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                done = cost - cost_new <= 1e-10 * cost + 1e-16
                x, r, J, cost = x_new, r_new, J_new, cost_new
                mu *= 0.3
                if done:
                    break
            else:
                mu *= 10.0
                if mu > 1e10:
                    break
        return cost, x

    # Deterministic multi-start (the force is quadratic in I, so there are local minima): the
    # pair policy and the 2^(n-1) sign patterns of equal currents (I and -I are equivalent),
    # each put on the aligned set; LM runs from the n_starts cheapest of them.
    cands = [start_from(_initial_guess(bk, gk, R, magnet, cap, f_req))]
    for k in range(2 ** (n - 1)):
        signs = np.array([1.0] + [-1.0 if (k >> j) & 1 else 1.0 for j in range(n - 1)])
        cands.append(start_from(0.5 * signs * cap))
    costs = [float(np.sum(residual(c)[0] ** 2)) for c in cands]
    order = np.argsort(costs, kind="stable")[:n_starts]
    best = min((solve(cands[i]) for i in order), key=lambda t: t[0])
    x = best[1]
    return x
