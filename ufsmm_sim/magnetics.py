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
"""Loops per finite solenoid. The midpoint rule over the winding length: with 12 loops the
on-axis field of the default coil is within 0.1 % of the analytic finite-solenoid value even at
its end face (tests/test_magnetics.py), and the 4-coil, 7-point stencil stays one numpy pass of
336 elliptic-integral evaluations."""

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

        B_z   = s / (2 pi sqrt((a+rho)^2+z^2)) * [K(m) + (a^2-rho^2-z^2)/((a-rho)^2+z^2) E(m)]
        B_rho = s z / (2 pi rho sqrt((a+rho)^2+z^2)) * [-K(m) + (a^2+rho^2+z^2)/((a-rho)^2+z^2) E(m)]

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
            k: _positive(d[k], where, k)
            for k in ("radius_m", "length_m", "turns", "max_current_A")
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
_STENCIL = np.vstack([np.zeros(3), np.repeat(np.eye(3), 2, axis=0) * np.tile([1.0, -1.0], 3)[:, None]])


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
        vol = size[0] * size[1] * size[2]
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
