"""Electromagnets: a thin winding plus an optional soft-iron core, and the rig's coil system.

Each coil's field is the sum of two current sheets on its axis (:mod:`.loops`): the winding,
with surface current ``N I / L_w``, and the core, with surface current ``M(I)``
(:mod:`.core`), times the coil's calibration factor ``gain``::

    B_k(p, I_k) = gain_k * [ I_k * u_k(p) + M_k(I_k) * c_k(p) ]

``u_k`` (T/A) and ``c_k`` (T per A/m) are fixed spatial fields; ``M_k`` is nonlinear and
saturating, so each coil's field is nonlinear in its own current but the coils superpose
(separable model). The two fields of each coil are called its *sheets*; everything that is
evaluated at points (the exact evaluation here, the field map, the allocation) works per
sheet with per-sheet *amplitudes* ``a_s`` (``gain I`` for a winding, ``gain M(I)`` for a
core) and combines them linearly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.magnetics.core import IronCore, core_magnetisation, winding_average_field_per_A
from ufsmm_sim.magnetics.loops import MU0, loop_field, sheet_nodes

DEFAULT_N_LOOPS: int = 16
"""Gauss-Legendre loops per current sheet (winding or core). For the default rig (cores
100 mm long, pole faces 25 mm from the dish centre) 16 nodes give B and G within 1e-6 of a
converged 200-node sum everywhere in the dish (the integrand along a sheet is analytic for an
observer off the sheet; tests/test_magnetics.py checks the convergence); the midpoint rule
with 12 loops used before was 1e-3 off at the dish centre."""

FD_STEP_M: float = 1e-5
"""Central-difference step for the gradient, m. Truncation error is ``h^2/6 * d3B/dx3``, about
``(h / L)^2 / 6 ~ 1e-7`` relative for field length scales L ~ 1 cm; round-off is
``eps * L / h ~ 1e-13`` relative. 10 um also keeps stencil points at the dish centre (on the
coil axes) inside the on-axis series branch of :func:`~.loops.loop_field`."""

_COIL_REQUIRED = ("name", "centre_m", "axis", "radius_m", "length_m", "turns", "max_current_A")
_COIL_OPTIONAL = ("gain", "core")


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
    """One electromagnet: a thin-walled winding, optionally on a soft-iron core.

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
        Mean winding radius, m (the winding is modelled as one current sheet there).
    length_m : float
        Winding length along the axis, m.
    turns : float
        Number of turns.
    max_current_A : float
        Magnitude limit of this coil's current, A.
    gain : float
        The coil's calibration factor: multiplies its whole field (winding and core). 1 means
        "as the winding and core model predict"; ``ufsmm-sim fit`` identifies it per coil.
    core : IronCore or None
        The soft-iron core, or None for an air coil.
    """

    name: str
    centre_m: np.ndarray
    axis: np.ndarray
    radius_m: float
    length_m: float
    turns: float
    max_current_A: float
    gain: float = 1.0
    core: IronCore | None = None
    _h_a: float = field(init=False, repr=False, default=0.0)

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
        if self.core is not None and not self.core.radius_m < self.radius_m:
            raise ValueError(
                f"coil {self.name!r}: core radius {self.core.radius_m} m must be smaller than "
                f"the winding radius {self.radius_m} m (the core passes through the winding)"
            )
        h_a = 0.0
        if self.core is not None:
            c = self.core
            h_a = winding_average_field_per_A(
                self.radius_m, self.length_m, self.turns, c.radius_m, c.length_m, c.offset_m
            )
        object.__setattr__(self, "_h_a", h_a)

    # ------------------------------------------------------------------------- core model
    @property
    def core_field_per_A(self) -> float:
        """Winding field averaged over the core volume per ampere, ``h_a``, A/m/A (0 without
        a core): the core's applied field is ``h_a * I``."""
        return float(self._h_a)

    def core_magnetisation(self, current_A: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Core magnetisation ``M(I)`` (A/m) and ``dM/dI`` (A/m/A); zeros without a core."""
        cur = np.asarray(current_A, dtype=float)
        if self.core is None:
            return np.zeros_like(cur), np.zeros_like(cur)
        m, dm = self.core.magnetisation(self._h_a * cur)
        return m, dm * self._h_a

    def core_gain(self, current_A: float = 0.0) -> float:
        """Far-field dipole of winding plus core over that of the winding alone at a current
        (1 without a core; at 0 A the small-signal value ``1 + chi_eff h_a V_c / (N pi a^2)``).
        Independent of ``gain``, which scales both."""
        if self.core is None:
            return 1.0
        i = float(current_A)
        if i == 0.0:
            per_a = self.core.chi_eff * self._h_a
        else:
            per_a = float(self.core_magnetisation(i)[0]) / i
        return 1.0 + per_a * self.core.volume_m3 / (self.turns * math.pi * self.radius_m**2)

    @property
    def core_gain_bound(self) -> float:
        """Upper bound of :meth:`core_gain`: ``1 + (a_c / a_w)^2 / N_c`` (<= ``1 + 1/N_c``).

        Ampere's law gives ``integral B_z dz = mu0 N I`` along any line threading the winding,
        and ``B_z > 0`` inside the winding's radius, so ``V_c H_a <= N I pi a_c^2``; with
        ``M <= H_a / N_c`` the core's dipole ``M V_c`` is at most ``N I pi a_c^2 / N_c``.
        """
        if self.core is None:
            return 1.0
        return 1.0 + (self.core.radius_m / self.radius_m) ** 2 / self.core.demag_factor

    @property
    def dipole_moment_per_A(self) -> float:
        """Small-signal far-field dipole moment per ampere,
        ``gain * core_gain(0) * turns * pi * radius^2``, A*m^2/A (exact for an air coil; a
        cored coil's moment per ampere falls as the core saturates)."""
        return self.gain * self.core_gain(0.0) * self.turns * math.pi * self.radius_m**2

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str) -> Coil:
        """Build a coil from one entry of a rig file's ``coils`` list.

        Parameters
        ----------
        d : mapping
            Keys ``name, centre_m, axis, radius_m, length_m, turns, max_current_A`` and
            optionally ``gain`` (default 1) and ``core`` (a mapping for
            :meth:`IronCore.from_dict`, or null/absent for an air coil).
        where : str
            Location for error messages, e.g. ``"rig.yaml: coils[2]"``.

        Raises
        ------
        ConfigError
            Not a mapping, missing or unknown key, non-finite or non-positive number, zero
            axis, a core wider than its winding; the message names ``where``, the key, the
            value and what is allowed.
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
        core = None
        if d.get("core") is not None:
            core = IronCore.from_dict(d["core"], f"{where}: core")
            if not core.radius_m < values["radius_m"]:
                raise ConfigError(
                    f"{where}: core: radius_m = {core.radius_m!r} is invalid; allowed: smaller "
                    f"than the winding radius_m = {values['radius_m']!r}"
                )
        return cls(name=name, centre_m=centre, axis=axis, gain=gain, core=core, **values)


@dataclass(frozen=True, eq=False)
class _SheetArrays:
    """All loops of all sheets, shape (n_sheets, n_loops, ...), per unit amplitude."""

    centres: np.ndarray  # (S, L, 3)
    axes: np.ndarray  # (S, L, 3)
    radii: np.ndarray  # (S, L)
    scale: np.ndarray  # (S, L): mu0 * ampere-turns of the loop per unit amplitude, T*m


@dataclass(frozen=True, eq=False)
class CoilBasis:
    """Per-sheet field and gradient at one point, per unit amplitude (see the module notes).

    Attributes
    ----------
    B : ndarray, shape (S, 3)
        Field per unit amplitude, T per A (windings) or T per A/m (cores).
    G : ndarray, shape (S, 3, 3)
        Gradient per unit amplitude, ``G[s, i, j] = dB_i/dx_j``.
    """

    B: np.ndarray
    G: np.ndarray


# Central-difference stencil: centre, then +h and -h along x, y, z.
_STENCIL = np.array(
    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)


class CoilSystem:
    """The rig's electromagnets: separable, saturating per-coil fields that superpose.

    Parameters
    ----------
    coils : sequence of Coil
        Coils in command order (the rig's order is +x, -x, +y, -y).
    total_max_current_A : float, optional
        Supply limit on the sum of ``|I|`` over coils, A. None: no total limit.
    n_loops : int
        Gauss-Legendre loops per current sheet (:data:`DEFAULT_N_LOOPS`).
    fd_step_m : float
        Central-difference step for gradients (:data:`FD_STEP_M`).

    Notes
    -----
    Sheets are numbered coil by coil: coil k's winding, then its core if it has one.
    :attr:`sheet_coil` gives each sheet's coil and :attr:`sheet_is_core` its kind.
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
        self.gains: np.ndarray = np.array([c.gain for c in self.coils])
        self.gains.flags.writeable = False

        centres, axes, radii, scale, owner, is_core = [], [], [], [], [], []
        for k, c in enumerate(self.coils):
            sheets = [(c.radius_m, -0.5 * c.length_m, 0.5 * c.length_m, MU0 * c.turns / c.length_m)]
            if c.core is not None:
                o, h = c.core.offset_m, 0.5 * c.core.length_m
                sheets.append((c.core.radius_m, o - h, o + h, MU0))
            for j, (rad, z0, z1, k_per_amp) in enumerate(sheets):
                z, w = sheet_nodes(z0, z1, self.n_loops)
                centres.append(c.centre_m + np.outer(z, c.axis))
                axes.append(np.broadcast_to(c.axis, (self.n_loops, 3)))
                radii.append(np.full(self.n_loops, rad))
                scale.append(k_per_amp * w)
                owner.append(k)
                is_core.append(j == 1)
        self._loops = _SheetArrays(
            np.array(centres), np.array(axes), np.array(radii), np.array(scale)
        )
        # Vectorised core law per coil (air coils: chi = 0 gives M = 0).
        cores = [c.core for c in self.coils]
        self._h_a = np.array([c.core_field_per_A for c in self.coils])
        self._chi = np.array([0.0 if k is None else k.chi for k in cores])
        self._n_core = np.array([0.5 if k is None else k.demag_factor for k in cores])
        self._ms_core = np.array([1.0 if k is None else k.ms_A_m for k in cores])
        self.sheet_coil: np.ndarray = np.array(owner, dtype=int)
        self.sheet_is_core: np.ndarray = np.array(is_core, dtype=bool)
        self.n_sheets: int = len(owner)
        for a in (self.sheet_coil, self.sheet_is_core):
            a.flags.writeable = False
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

    @property
    def geometry_key(self) -> tuple:
        """Hashable signature of the sheets' geometry and numerics (not of gains, limits or
        core materials): equal keys give equal per-sheet fields (used to share field maps)."""
        lp = self._loops
        return (
            lp.centres.tobytes(),
            lp.axes.tobytes(),
            lp.radii.tobytes(),
            lp.scale.tobytes(),
            self.fd_step_m,
        )

    # ---------------------------------------------------------------------------- amplitudes
    def _check_currents(self, currents_A: Any) -> np.ndarray:
        cur = np.asarray(currents_A, dtype=float)
        if cur.shape != (self.n,):
            raise ValueError(f"currents_A must have shape ({self.n},), got {cur.shape}")
        if not np.all(np.isfinite(cur)):
            raise ValueError(f"currents_A must be finite, got {cur.tolist()}")
        return cur

    def core_magnetisation(self, currents_A: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-coil core magnetisation ``M_k(I_k)`` (A/m) and ``dM_k/dI_k`` (A/m/A), (C,) each
        (zeros for air coils)."""
        cur = self._check_currents(currents_A)
        m, dm = core_magnetisation(self._h_a * cur, self._chi, self._n_core, self._ms_core)
        return m, dm * self._h_a

    def amplitudes(self, currents_A: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-sheet amplitudes and their derivatives with respect to their coil's current.

        Returns
        -------
        a : ndarray, shape (S,)
            ``gain I`` (windings, A) and ``gain M(I)`` (cores, A/m).
        da : ndarray, shape (S,)
            ``d a_s / d I_coil(s)``: ``gain`` (windings) and ``gain dM/dI`` (cores).
        """
        cur = self._check_currents(currents_A)
        m, dm = self.core_magnetisation(cur)
        own = self.sheet_coil
        g = self.gains[own]
        a = np.where(self.sheet_is_core, m[own], cur[own]) * g
        da = np.where(self.sheet_is_core, dm[own], 1.0) * g
        return a, da

    # ---------------------------------------------------------------------------- evaluation
    def _sheet_fields_at(self, points: np.ndarray) -> np.ndarray:
        """Per-sheet field per unit amplitude at points (P, 3) -> (P, S, 3)."""
        lp = self._loops
        b = loop_field(points[:, None, None, :], lp.centres, lp.axes, lp.radii, lp.scale)
        return b.sum(axis=2)

    def sheet_fields_and_gradients(self, points_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-sheet field and gradient per unit amplitude at points, exact (one numpy pass).

        Parameters
        ----------
        points_m : array_like, shape (P, 3) or (3,)

        Returns
        -------
        B : ndarray, shape (P, S, 3)
        G : ndarray, shape (P, S, 3, 3), ``G[p, s, i, j] = dB_i/dx_j``
        """
        points = self._check_points(points_m)
        p = points.shape[0]
        stencil_pts = (points[:, None, :] + self._stencil).reshape(-1, 3)  # (P*7, 3)
        b = self._sheet_fields_at(stencil_pts).reshape(p, 7, self.n_sheets, 3)
        bk = b[:, 0]
        # d/dx_j from the (+h, -h) pair along axis j: rows 1,3,5 are +h, rows 2,4,6 are -h.
        diff = (b[:, 1::2] - b[:, 2::2]) / (2.0 * self.fd_step_m)  # (P, 3_j, S, 3_i)
        gk = np.transpose(diff, (0, 2, 3, 1))  # (P, S, i, j)
        return bk, gk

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
        a, _ = self.amplitudes(currents_A)
        return np.einsum("psi,s->pi", self._sheet_fields_at(pts), a)

    def field_gradient(self, points_m: Any, currents_A: Any) -> tuple[np.ndarray, np.ndarray]:
        """Flux density and its gradient at points for given currents (exact model).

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
        a, _ = self.amplitudes(currents_A)
        bs, gs = self.sheet_fields_and_gradients(points_m)
        return np.einsum("psi,s->pi", bs, a), np.einsum("psij,s->pij", gs, a)

    def basis(self, point_m: Any) -> CoilBasis:
        """Per-sheet field and gradient per unit amplitude at one point (for the allocation).

        Parameters
        ----------
        point_m : array_like, shape (3,)
        """
        pt = np.asarray(point_m, dtype=float).reshape(1, 3)
        if not np.all(np.isfinite(pt)):
            raise ValueError(f"point_m must be finite, got {pt.ravel().tolist()}")
        bs, gs = self.sheet_fields_and_gradients(pt)
        return CoilBasis(bs[0], gs[0])

    def per_coil(self, sheet_values: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Sum per-sheet arrays (S, ...) times per-sheet weights (S,) into per-coil arrays
        (C, ...)."""
        out = np.zeros((self.n, *sheet_values.shape[1:]))
        np.add.at(
            out, self.sheet_coil, sheet_values * weights.reshape(-1, *[1] * (sheet_values.ndim - 1))
        )
        return out

    def unit_fields(
        self, point_m: Any, currents_A: Any | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-coil field and gradient per ampere at one point, at given currents.

        Because the cores saturate, "per ampere" depends on the current: the result is each
        coil's field at its current divided by that current (the secant), so that
        ``currents @ Bk`` is the exact field for those currents. Where a coil's current is 0
        (and for ``currents_A=None``: all coils) it is the small-signal value
        ``dB_k/dI_k`` at 0, which is also the per-ampere field of any current well below
        core saturation.

        Parameters
        ----------
        point_m : array_like, shape (3,)
            Observer position, m.
        currents_A : array_like, shape (ncoils,), optional

        Returns
        -------
        Bk : ndarray, shape (ncoils, 3)
            Field per ampere of each coil, T/A: ``B = currents @ Bk``.
        Gk : ndarray, shape (ncoils, 3, 3)
            Gradient per ampere, T/(m*A), ``Gk[c, i, j] = dB_i/dx_j``:
            ``G = np.tensordot(currents, Gk, 1)``.
        """
        basis = self.basis(point_m)
        cur = np.zeros(self.n) if currents_A is None else self._check_currents(currents_A)
        a, da = self.amplitudes(cur)
        own = cur[self.sheet_coil]
        # secant a_s / I where I != 0, tangent da_s/dI where I == 0
        w = np.where(own != 0.0, a / np.where(own != 0.0, own, 1.0), da)
        return self.per_coil(basis.B, w), self.per_coil(basis.G, w)
