"""Precomputed per-sheet field map in the Ni body's plane, for the physics step.

The exact field of the rig at one point costs ~0.2-0.6 ms (:class:`~.coils.CoilSystem`: 8 sheets
of 16 loops, a 7-point gradient stencil); the physics step needs it every few steps. This map
stores, on a regular square grid of spacing ``h`` in the plane ``z = z0``, each sheet's field
per unit amplitude and the five independent components of its gradient (``G`` is symmetric and
traceless in the source-free workspace), and interpolates them with the tensor-product cubic
Lagrange rule on the 4 x 4 nodes around the point.

Accuracy. Each field component is harmonic in the workspace, with its nearest sources (the
pole-end rims of the core sheets) a distance ``d`` away; the interpolation error is
``<= (9/16)/24 h^4 (|d4f/dx4| + |d4f/dy4|)`` per component, ``~ 15 (h/d)^4`` relative for
fields falling off like ``d^-3``, i.e. ~1e-4 for ``h = 0.5 mm`` at ``d = 10 mm`` (the
closest any point of the default rig's dish comes to a core rim); measured, the error is
smaller: < 1e-5 of each sheet's ``|B|`` and ``|G|`` anywhere in the dish and < 1e-6 over the
camera view (tests/test_magnetics.py asserts < 1e-4 at random points against the exact
model). The interpolant is continuous across cells (C0), so the force is continuous.

Height. The body rides on its contacts a few um above or below ``z0``. Each node also stores
the ``z``-derivative of its eight components (central differences of the exact model at
``z0 +/- DZ_STEP_M``), and the map adds the first-order term ``dz * d/dz``; the neglected
second-order term is ``~ 6 (dz / d)^2``, < 1e-5 for ``|dz| <= max_dz_m``. Points outside the
mapped square or further off the plane are evaluated with the exact model (slow, correct).

Blocks of ``BLOCK x BLOCK`` nodes are computed from the exact model on first use, so a
simulation pays only for the area its robot visits; maps are shared between simulators whose
coil systems have the same geometry (:func:`shared_field_map`): gains, limits, core materials
and currents only change the sheets' amplitudes. Each simulator evaluates the map through its
own :class:`FieldMapCursor`, which caches the current cell's nodes combined with its
amplitudes.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.magnetics.coils import CoilSystem

DEFAULT_SPACING_M: float = 0.5e-3
"""Grid spacing, m (see the module docstring for the error it gives)."""

DEFAULT_HALF_WIDTH_M: float = 18.5e-3
"""Half-width of the mapped square, m: covers the 35 mm dish (radius 17.5 mm) with margin."""

DEFAULT_MAX_DZ_M: float = 20e-6
"""Largest height offset served by the map's first-order ``z`` term, m."""

DZ_STEP_M: float = 10e-6
"""Central-difference step for the stored ``z``-derivatives, m."""

BLOCK: int = 8
"""Nodes per block side (a block of the default grid is 4 x 4 mm: 64 nodes)."""

# Stored components per sheet: Bx, By, Bz, Gxx, Gxy, Gxz, Gyy, Gyz, then their z-derivatives.
_NC = 8


def _components(bs: np.ndarray, gs: np.ndarray) -> np.ndarray:
    """(P, S, 3) fields and (P, S, 3, 3) gradients -> (P, S, 8) stored components
    (the gradient symmetrised: its antisymmetric part is finite-difference noise)."""
    return np.concatenate(
        [
            bs,
            gs[..., 0, 0:1],
            0.5 * (gs[..., 0, 1:2] + gs[..., 1, 0:1]),
            0.5 * (gs[..., 0, 2:3] + gs[..., 2, 0:1]),
            gs[..., 1, 1:2],
            0.5 * (gs[..., 1, 2:3] + gs[..., 2, 1:2]),
        ],
        axis=-1,
    )


def _weights16(fi: float, fj: float) -> list[float]:
    """Tensor-product cubic Lagrange weights (nodes at -1, 0, 1, 2 in each direction) for the
    fractional cell coordinates ``(t, u)``, flattened x-major."""
    t, u = fi, fj
    tp1, tm1, tm2 = t + 1.0, t - 1.0, t - 2.0
    a0 = -t * tm1 * tm2 / 6.0
    a1 = tp1 * tm1 * tm2 / 2.0
    a2 = -tp1 * t * tm2 / 2.0
    a3 = tp1 * t * tm1 / 6.0
    up1, um1, um2 = u + 1.0, u - 1.0, u - 2.0
    b0 = -u * um1 * um2 / 6.0
    b1 = up1 * um1 * um2 / 2.0
    b2 = -up1 * u * um2 / 2.0
    b3 = up1 * u * um1 / 6.0
    return [
        a0 * b0, a0 * b1, a0 * b2, a0 * b3,
        a1 * b0, a1 * b1, a1 * b2, a1 * b3,
        a2 * b0, a2 * b1, a2 * b2, a2 * b3,
        a3 * b0, a3 * b1, a3 * b2, a3 * b3,
    ]  # fmt: skip


class FieldMap:
    """Lazily built, interpolated per-sheet field and gradient in one plane.

    Parameters
    ----------
    system : CoilSystem
        The coils (only their sheet geometry is used).
    z_m : float
        Height of the mapped plane, m (the Ni body's centre at rest).
    spacing_m : float
        Grid spacing ``h``, m.
    half_width_m : float
        The map covers ``|x|, |y| <= half_width_m`` (less two cells at the edges).
    max_dz_m : float
        Largest ``|z - z_m|`` served by the map's first-order height term.
    """

    def __init__(
        self,
        system: CoilSystem,
        z_m: float,
        spacing_m: float = DEFAULT_SPACING_M,
        half_width_m: float = DEFAULT_HALF_WIDTH_M,
        max_dz_m: float = DEFAULT_MAX_DZ_M,
    ) -> None:
        for name, v in (("spacing_m", spacing_m), ("half_width_m", half_width_m)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} = {v!r} must be finite and > 0")
        if not math.isfinite(z_m):
            raise ValueError(f"z_m = {z_m!r} must be finite")
        self.system = system
        self.z_m = float(z_m)
        self.h = float(spacing_m)
        self.max_dz_m = float(max_dz_m)
        nb = max(1, math.ceil((2.0 * half_width_m / self.h + 1.0) / BLOCK))
        self.n = nb * BLOCK
        self.x0 = -0.5 * (self.n - 1) * self.h  # node i at x0 + i h (centred grid)
        self.n_sheets = system.n_sheets
        self._data = np.zeros((self.n, self.n, self.n_sheets, 2 * _NC))
        self._done = np.zeros((nb, nb), dtype=bool)
        self.blocks_built = 0
        self.exact_evaluations = 0
        self._lim = float(self.n - 3)  # cells i with nodes i-1 .. i+2 on the grid
        self._inv_h = 1.0 / self.h
        self._cursor = FieldMapCursor(self)  # for callers of field_gradient on the map

    # ---------------------------------------------------------------------------- building
    def _build_block(self, bi: int, bj: int) -> None:
        i0, j0 = bi * BLOCK, bj * BLOCK
        xs = self.x0 + self.h * np.arange(i0, i0 + BLOCK)
        ys = self.x0 + self.h * np.arange(j0, j0 + BLOCK)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        p = gx.size
        out = []
        for dz in (0.0, DZ_STEP_M, -DZ_STEP_M):
            pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(p, self.z_m + dz)])
            out.append(_components(*self.system.sheet_fields_and_gradients(pts)))
        ddz = (out[1] - out[2]) / (2.0 * DZ_STEP_M)
        comp = np.concatenate([out[0], ddz], axis=-1)  # (P, S, 16)
        self._data[i0 : i0 + BLOCK, j0 : j0 + BLOCK] = comp.reshape(BLOCK, BLOCK, *comp.shape[1:])
        self._done[bi, bj] = True
        self.blocks_built += 1

    def _ensure(self, i: int, j: int) -> None:
        done = self._done
        for bi in range((i - 1) // BLOCK, (i + 2) // BLOCK + 1):
            for bj in range((j - 1) // BLOCK, (j + 2) // BLOCK + 1):
                if not done[bi, bj]:
                    self._build_block(bi, bj)

    def covers(self, x_m: float, y_m: float, z_m: float) -> bool:
        """Whether the map (rather than the exact model) serves this point."""
        fi = (x_m - self.x0) * self._inv_h
        fj = (y_m - self.x0) * self._inv_h
        return (
            1.0 <= fi < self._lim and 1.0 <= fj < self._lim and abs(z_m - self.z_m) <= self.max_dz_m
        )

    # -------------------------------------------------------------------------- evaluation
    def sheet_fields(self, x_m: float, y_m: float, z_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-sheet field (S, 3) and gradient (S, 3, 3) per unit amplitude at a point
        (interpolated if :meth:`covers`, else exact)."""
        if not self.covers(x_m, y_m, z_m):
            self.exact_evaluations += 1
            bs, gs = self.system.sheet_fields_and_gradients([x_m, y_m, z_m])
            return bs[0], gs[0]
        fi = (x_m - self.x0) * self._inv_h
        fj = (y_m - self.x0) * self._inv_h
        i, j = int(fi), int(fj)
        self._ensure(i, j)
        w = np.array(_weights16(fi - i, fj - j))
        tile = self._data[i - 1 : i + 3, j - 1 : j + 3].reshape(16, self.n_sheets, 2 * _NC)
        v = (w @ tile.reshape(16, -1)).reshape(self.n_sheets, 2 * _NC)
        c = v[:, :_NC] + (z_m - self.z_m) * v[:, _NC:]
        return c[:, :3], _unpack_g(c[:, 3:])

    def field_gradient(
        self, x_m: float, y_m: float, z_m: float, amplitudes: np.ndarray
    ) -> tuple[list[float], list[list[float]]]:
        """Field (T) and gradient (T/m) at a point for per-sheet amplitudes, as Python lists
        (see :meth:`FieldMapCursor.field_gradient`; this uses the map's own cursor, so one
        thread at a time: give each simulator its own :meth:`cursor`)."""
        return self._cursor.field_gradient(x_m, y_m, z_m, amplitudes)

    def cursor(self) -> FieldMapCursor:
        """A per-caller evaluator: it caches the last cell's nodes combined with the last
        amplitudes, so simulators sharing a map (and threads) do not disturb each other."""
        return FieldMapCursor(self)


class FieldMapCursor:
    """Evaluates a :class:`FieldMap` for one caller (one simulator), caching the 4 x 4 nodes
    of the last cell combined with the last amplitudes (the robot stays in a 0.5 mm cell for
    many evaluations; currents change at the camera rate)."""

    def __init__(self, fieldmap: FieldMap) -> None:
        self.map = fieldmap
        self._cell: tuple[int, int] | None = None
        self._amp: np.ndarray | None = None
        self._amp_obj: object = None
        self._tile: np.ndarray | None = None

    def field_gradient(
        self, x_m: float, y_m: float, z_m: float, amplitudes: np.ndarray
    ) -> tuple[list[float], list[list[float]]]:
        """Field (T) and gradient (T/m) at a point for per-sheet amplitudes, as Python lists
        (for the plain-float wrench of the physics step).

        Parameters
        ----------
        x_m, y_m, z_m : float
            The point, m.
        amplitudes : ndarray, shape (S,)
            :meth:`CoilSystem.amplitudes` of the currents. Passing the same array object
            again skips comparing it (the caller must not modify it in place).
        """
        fm = self.map
        fi = (x_m - fm.x0) * fm._inv_h
        fj = (y_m - fm.x0) * fm._inv_h
        dz = z_m - fm.z_m
        if not (1.0 <= fi < fm._lim and 1.0 <= fj < fm._lim and -fm.max_dz_m <= dz <= fm.max_dz_m):
            fm.exact_evaluations += 1
            bs, gs = fm.system.sheet_fields_and_gradients([x_m, y_m, z_m])
            g = (amplitudes @ gs[0].reshape(-1, 9)).reshape(3, 3)
            return (amplitudes @ bs[0]).tolist(), g.tolist()
        i, j = int(fi), int(fj)
        if amplitudes is not self._amp_obj:
            if self._amp is None or not np.array_equal(amplitudes, self._amp):
                self._amp = np.array(amplitudes, dtype=float)
                self._cell = None
            self._amp_obj = amplitudes
        if self._cell != (i, j):
            fm._ensure(i, j)
            tile = fm._data[i - 1 : i + 3, j - 1 : j + 3].reshape(16, fm.n_sheets, 2 * _NC)
            self._tile = np.einsum("psc,s->pc", tile, self._amp)  # (16, 16)
            self._cell = (i, j)
        v = (np.array(_weights16(fi - i, fj - j)) @ self._tile).tolist()
        bx, by, bz, gxx, gxy, gxz, gyy, gyz = v[:8]
        if dz != 0.0:
            bx += dz * v[8]
            by += dz * v[9]
            bz += dz * v[10]
            gxx += dz * v[11]
            gxy += dz * v[12]
            gxz += dz * v[13]
            gyy += dz * v[14]
            gyz += dz * v[15]
        return [bx, by, bz], [[gxx, gxy, gxz], [gxy, gyy, gyz], [gxz, gyz, -gxx - gyy]]


def _unpack_g(c: np.ndarray) -> np.ndarray:
    """(S, 5) stored gradient components -> (S, 3, 3) symmetric traceless gradients."""
    gxx, gxy, gxz, gyy, gyz = (c[:, k] for k in range(5))
    return np.stack(
        [
            np.stack([gxx, gxy, gxz], -1),
            np.stack([gxy, gyy, gyz], -1),
            np.stack([gxz, gyz, -gxx - gyy], -1),
        ],
        axis=1,
    )


_SHARED: dict[tuple, FieldMap] = {}
_SHARED_MAX = 8


def shared_field_map(system: CoilSystem, z_m: float) -> FieldMap:
    """The process-wide :class:`FieldMap` for a coil geometry and plane (default grid),
    created on first use. At most a few are kept (oldest dropped first). A map is reused
    by simulators with equal :attr:`CoilSystem.geometry_key`: the per-sheet data does not
    depend on gains, limits, core materials or currents."""
    key = (system.geometry_key, round(float(z_m), 12))
    fm = _SHARED.get(key)
    if fm is None:
        if len(_SHARED) >= _SHARED_MAX:
            _SHARED.pop(next(iter(_SHARED)))
        fm = FieldMap(system, z_m)
        _SHARED[key] = fm
    return fm
