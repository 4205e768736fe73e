"""Forward model at a pose, and the inverse map: requested in-plane force -> coil currents."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ufsmm_sim.magnetics import allocation_kernel as _k
from ufsmm_sim.magnetics.coils import CoilBasis, CoilSystem
from ufsmm_sim.magnetics.fieldmap import shared_field_map
from ufsmm_sim.magnetics.softmagnet import SoftMagnet, magnetic_wrench, rot_z


def force_at(
    system: CoilSystem,
    magnet: SoftMagnet,
    position_m: Any,
    heading_rad: float,
    currents_A: Any,
) -> tuple[np.ndarray, np.ndarray]:
    """Magnetic force and torque on the body at a pose for given currents (exact model).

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


class _Model:
    """The forward model ``I -> (B, F)`` at one pose and its Jacobian (cached basis).

    Each coil's sheets are summed once per pose into two rows of field and gradient per unit
    amplitude, its windings' (amplitude ``g I``) and its core's (amplitude ``g M(I)``), so an
    evaluation works on (C, 12) arrays rather than per-sheet sums; the evaluations, the
    refinement and the start selection run in the compiled kernel
    (:mod:`~ufsmm_sim.magnetics.allocation_kernel`), this class holds its arguments."""

    def __init__(
        self, system: CoilSystem, magnet: SoftMagnet, basis: CoilBasis, R: np.ndarray
    ) -> None:
        self.system = system
        self.magnet = magnet
        self.R = R
        n = system.n
        own = system.sheet_coil
        is_core = np.asarray(system.sheet_is_core, dtype=bool)
        bg = np.concatenate([basis.B, basis.G.reshape(-1, 9)], axis=1)  # (S, 12)
        # per coil: windings' and core's field + gradient per unit amplitude, (C, 12) each
        self.wbg = np.zeros((n, 12))
        self.cbg = np.zeros((n, 12))
        np.add.at(self.wbg, own[~is_core], bg[~is_core])
        np.add.at(self.cbg, own[is_core], bg[is_core])
        self.g = system.gains
        self.h_a = system._h_a
        self.chi, self.n_core, self.ms = system._chi, system._n_core, system._ms_core
        # the compiled kernel's model arguments (see allocation_kernel)
        self.kt = (
            np.ascontiguousarray(self.g, dtype=float),
            np.ascontiguousarray(self.h_a, dtype=float),
            np.ascontiguousarray(self.chi, dtype=float),
            np.ascontiguousarray(self.n_core, dtype=float),
            np.ascontiguousarray(self.ms, dtype=float),
            self.wbg,
            self.cbg,
            np.ascontiguousarray(R, dtype=float),
            np.ascontiguousarray(magnet.n_eff, dtype=float),
            float(magnet.Ms),
            float(magnet.volume_m3),
        )

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Field B (3,), force F (3,), dB/dI (C, 3) and dF/dI (C, 3) at currents x (C,)."""
        return _k.evaluate(np.asarray(x, dtype=float), *self.kt)

    def forces(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field B (K, 3) and force F (K, 3) for K current vectors X (K, C)."""
        out = [_k.evaluate(np.asarray(x, dtype=float), *self.kt)[:2] for x in X]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    def refine(
        self,
        x: np.ndarray,
        f_req: np.ndarray,
        cap: np.ndarray,
        total: float | None,
        max_iter: int,
        weights: tuple[float, float, float],
        b_ref: float,
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """The projected Levenberg-Marquardt refinement of :func:`allocate_currents` from
        currents ``x`` (C,) for the request ``f_req`` (2,), N, with ``weights`` = (torque,
        cross, current) and the torque term's scale ``b_ref``, T. Returns ``(cost, x,
        residuals)``; the first three residuals are the force and alignment terms."""
        f_mag = float(np.hypot(f_req[0], f_req[1]))
        u = np.asarray(f_req, dtype=float) / f_mag
        v = np.array([-u[1], u[0]])
        ex = np.ascontiguousarray(self.R[:, 0])
        torque_w, cross_w, current_w = weights
        cap = np.asarray(cap, dtype=float)
        cost, x, r = _k.refine_lm(
            np.asarray(x, dtype=float),
            self.kt,
            u,
            v,
            ex,
            f_mag,
            float(cross_w),
            float(torque_w) / b_ref,
            current_w / cap,
            cap,
            -1.0 if total is None else float(total),
            int(max_iter),
        )
        return float(cost), x, r

    def single_coil(self, cap: np.ndarray) -> np.ndarray:
        """Field and gradient (C, 12) of each coil alone at its current ``cap`` (C,), A."""
        return _k.single_coil_fields(*self.kt[:7], np.asarray(cap, dtype=float))

    def b_ref(self, cap: np.ndarray) -> float:
        """The largest field one coil alone makes here at its full current, T (1 if none)."""
        b = float(np.max(np.linalg.norm(self.single_coil(cap)[:, :3], axis=1)))
        return b if b > 0.0 else 1.0


def _initial_guess(model: _Model, cap: np.ndarray, f_req: np.ndarray) -> np.ndarray:
    """Adjacent-pair policy: split the request between the two coils whose single-coil pulls
    bracket it (force taken ~ I^2 for the split, cross terms ignored); positive currents, so
    the pair's fields add towards the pull. Each coil's pull is taken on a body already
    turned to its field (moment along the field, the long-axis response, capped at
    saturation), i.e. where the robot will face: pulls point at the coils whatever the
    current heading. No bracketing pair: the single coil best aligned with the request."""
    return _k.initial_guess(
        model.single_coil(cap),
        np.asarray(cap, dtype=float),
        np.asarray(f_req, dtype=float),
        float(np.max(model.magnet.kappa)),
        float(model.magnet.m_sat),
    )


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
    basis: CoilBasis | None = None,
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
    basis : CoilBasis, optional
        Cached :meth:`CoilSystem.basis` at ``position_m``, to skip recomputing it.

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
    onto the per-coil box intersected with the total-current L1 ball), compiled
    (:mod:`~ufsmm_sim.magnetics.allocation_kernel`). Starts: the
    adjacent-pair policy and the sign patterns of equal currents, each moved onto the
    aligned set and scaled to the request; the ``n_starts`` cheapest are refined and the best
    result returned. Residuals, all dimensionless::

        (F . u - |F_req|) / |F_req|                along-track force error
        cross_weight  * (F . v) / |F_req|          cross-track error (v = u turned 90 deg)
        torque_weight * B_xbody / B_ref            field across the body's long axis
        current_weight * I_k / I_max_k             regularisation

    The forward model is the full one: each coil's saturating winding-plus-core field
    (:class:`CoilSystem`, per-sheet basis at the body, amplitudes from the core law) and the
    energy-minimising soft magnet (:class:`SoftMagnet`); the Jacobian is exact (core law
    derivative, moment Jacobian). Requests along the body's +/-y axis can be met with zero
    torque; requests across it are traded against the torque term (the robot would otherwise
    turn). A request beyond the coils' reach ends on the limits with the largest force near
    the requested direction (the "saturated" answer). The out-of-plane force (into the floor)
    is not controlled. A zero request returns zero currents.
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

    R = rot_z(float(heading_rad))
    model = _Model(system, magnet, system.basis(pos) if basis is None else basis, R)
    cap = system.max_current_A * max_fraction
    total = system.total_max_current_A
    total = None if total is None else total * max_fraction
    u = f_req / f_mag
    v = np.array([-u[1], u[0]])
    ex_body = R[:, 0]

    # Field one coil makes at full current here (the torque term's scale), and the
    # small-signal across-axis field per ampere (for moving starts onto the aligned set).
    b_ref = model.b_ref(cap)
    c_lin = model.evaluate(np.zeros(n))[2] @ ex_body  # (C,) dB_xbody/dI at I = 0
    weights = (torque_weight, cross_weight, current_weight)

    # Deterministic multi-start (the force is about quadratic in I, so there are local
    # minima): the pair policy and the 2^(n-1) sign patterns of equal currents (I and -I are
    # equivalent), each moved onto the aligned set {B_xbody = 0} (nearest point) and rescaled
    # towards the requested magnitude (starting off that set lets the torque term drag the
    # currents towards I = 0, a stationary point of every force residual); LM runs from the
    # n_starts cheapest of them.
    cands = [_initial_guess(model, cap, f_req)]
    for k in range(2 ** (n - 1)):
        signs = np.array([1.0] + [-1.0 if (k >> j) & 1 else 1.0 for j in range(n - 1)])
        cands.append(0.5 * signs * cap)
    starts, costs = _k.prepare_starts(
        np.array(cands),
        np.ascontiguousarray(c_lin),
        model.kt,
        u,
        v,
        np.ascontiguousarray(ex_body),
        f_mag,
        float(cross_weight),
        float(torque_weight) / b_ref,
        current_weight / cap,
        np.asarray(cap, dtype=float),
        -1.0 if total is None else float(total),
    )
    order = np.argsort(costs, kind="stable")[:n_starts]
    best = min(
        (model.refine(starts[i], f_req, cap, total, max_iter, weights, b_ref)[:2] for i in order),
        key=lambda t: t[0],
    )
    return best[1]


# ---------------------------------------------------------------------------------------------
# Warm-started solves for a sequence of requests (issue 18: env speed)
# ---------------------------------------------------------------------------------------------


class WarmAllocator:
    """:func:`allocate_currents` for a sequence of requests, warm-started from the last answer.

    The full solver spends most of a call choosing a start (nine candidates moved onto the
    aligned set, rescaled and costed: ~30 forward evaluations) and then refining two of them
    (10 iterations each at the envs' cap). Consecutive requests of one robot at 40 Hz lie close
    together in pose, heading and force, so the previous answer, rescaled to the new magnitude
    (``F ~ I^2`` below saturation) and projected onto the limits, is a start from which the
    *same* refinement (the exact forward model :class:`_Model`, the same residuals, weights,
    scaled Levenberg-Marquardt, projection and stopping rule) converges in a few iterations.

    The warm answer is *accepted* only when it meets the request: every one of the solver's
    force and alignment residuals (along-track error / |F|, ``cross_weight`` x cross-track
    error / |F|, the weighted across-axis field) below ``accept_tol``. Otherwise
    :func:`allocate_currents` (``n_starts``, ``max_iter``) answers, and its answer becomes the
    next warm start. Each end of the body keeps its own warm start (a pull towards body +y
    and one towards -y use different coils), so the first request after :meth:`reset` and the
    first pull from each end, and requests beyond the coils' reach (which end on the limits,
    not within ``accept_tol``), take the full solver; after the full solver fell short of a
    request, a request at that end of at least 98 % of the force it reached goes to it
    directly (the refinement could not meet it either).

    The per-sheet basis at the body comes from the physics' shared field map
    (:func:`~ufsmm_sim.magnetics.fieldmap.shared_field_map`, < 1e-5 of each sheet's |B| and
    |G|; exact outside the map) rather than the exact loop sums (~0.2-0.6 ms a point).

    Deterministic: the answer depends only on the call sequence since :meth:`reset`.

    Not the same currents: four coils meet the three force and alignment conditions on a
    family of solutions, and the regularisation that picks the smallest currents is weak, so
    the solver has several local minima. The full solver picks its branch afresh each call
    (from the cheapest starts; consecutive answers can differ 3x in total current); the warm
    one stays on its branch. Measured on 240 random requests in 6 sequences: total current
    within 10 % of the full solver's on 62 %, up to 4.8x apart, with the same force.

    Parameters
    ----------
    system : CoilSystem
    magnet : SoftMagnet
    max_fraction, torque_weight, cross_weight, current_weight : float
        As :func:`allocate_currents`.
    n_starts, max_iter : int
        The full solver's settings, for the fallback.
    warm_iter : int
        Iteration cap of the warm-started refinement.
    accept_tol : float
        Largest accepted |residual| of the force and alignment terms (dimensionless).
    """

    def __init__(
        self,
        system: CoilSystem,
        magnet: SoftMagnet,
        *,
        max_fraction: float = 1.0,
        n_starts: int = 2,
        max_iter: int = 40,
        warm_iter: int = 10,
        accept_tol: float = 1e-4,
        torque_weight: float = 3.0,
        cross_weight: float = 10.0,
        current_weight: float = 1e-3,
    ) -> None:
        if not (0.0 < max_fraction <= 1.0):
            raise ValueError(f"max_fraction must be in (0, 1], got {max_fraction!r}")
        if n_starts < 1 or max_iter < 1 or warm_iter < 1:
            raise ValueError("n_starts, max_iter and warm_iter must be >= 1")
        if not (math.isfinite(accept_tol) and accept_tol > 0.0):
            raise ValueError(f"accept_tol must be finite and > 0, got {accept_tol!r}")
        self.system, self.magnet = system, magnet
        self.max_fraction = float(max_fraction)
        self.n_starts, self.max_iter, self.warm_iter = int(n_starts), int(max_iter), int(warm_iter)
        self.accept_tol = float(accept_tol)
        self.torque_weight = float(torque_weight)
        self.cross_weight = float(cross_weight)
        self.current_weight = float(current_weight)
        self._cap = system.max_current_A * self.max_fraction
        total = system.total_max_current_A
        self._total = None if total is None else total * self.max_fraction
        self._map = None  # the shared field map of the last request's plane
        self.stats = {"calls": 0, "warm": 0, "fallback": 0}
        """Counters: non-zero requests, answered warm, answered by the full solver."""
        self.reset()

    def reset(self) -> None:
        """Forget the warm starts (a new episode)."""
        # per end of the body pulled (+1: towards body +y, -1: -y): (currents, |F| requested,
        # the force they reached along the request if the full solver fell short of it, else
        # None)
        self._warm: dict[float, tuple[np.ndarray, float, float | None]] = {}

    def basis(self, pos: np.ndarray) -> CoilBasis:
        """Per-sheet basis at ``pos`` from the physics' shared field map (interpolation error
        < 1e-5 of each sheet's |B| and |G|, far below ``accept_tol``), exact where the map
        does not serve the point."""
        fm = self._map
        if fm is None or fm.z_m != float(pos[2]):
            fm = self._map = shared_field_map(self.system, float(pos[2]))
        return CoilBasis(*fm.sheet_fields(float(pos[0]), float(pos[1]), float(pos[2])))

    def __call__(self, position_m: Any, heading_rad: float, force_N: Any) -> np.ndarray:
        """Currents (ncoils,), A, for ``force_N`` (2,), N, on the body at ``position_m``
        (3,), m, with heading ``heading_rad``, rad: as :func:`allocate_currents`.

        Raises
        ------
        ValueError
            Non-finite or wrongly shaped request or pose.
        """
        f_req = np.asarray(force_N, dtype=float)
        if f_req.shape != (2,) or not np.all(np.isfinite(f_req)):
            raise ValueError(f"force_N must be 2 finite numbers (N), got {np.asarray(force_N)!r}")
        pos = np.asarray(position_m, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position_m must be 3 finite numbers (m), got {pos!r}")
        th = float(heading_rad)
        if not math.isfinite(th):
            raise ValueError(f"heading_rad must be finite, got {heading_rad!r}")
        f_mag = float(np.hypot(f_req[0], f_req[1]))
        if f_mag == 0.0:
            return np.zeros(self.system.n)
        self.stats["calls"] += 1
        R = rot_z(th)
        end = 1.0 if float(f_req @ R[:2, 1]) >= 0.0 else -1.0  # pulled towards body +y or -y
        basis = self.basis(pos)
        model = _Model(self.system, self.magnet, basis, R)
        x = None
        warm = self._warm.get(end)
        if warm is not None and not (warm[2] is not None and f_mag >= 0.98 * warm[2]):
            # (a request no smaller than ~ the force the full solver could reach at this end
            # last time goes straight to it: the refinement could not meet it either)
            x = self._refine(model, f_req, f_mag, warm)
        reached = None
        if x is None:
            self.stats["fallback"] += 1
            x = allocate_currents(
                self.system,
                self.magnet,
                pos,
                th,
                f_req,
                max_fraction=self.max_fraction,
                torque_weight=self.torque_weight,
                cross_weight=self.cross_weight,
                current_weight=self.current_weight,
                max_iter=self.max_iter,
                n_starts=self.n_starts,
                basis=basis,
            )
            F = model.evaluate(x)[1]
            along = float(F[:2] @ f_req) / f_mag
            if along < (1.0 - self.accept_tol) * f_mag:
                reached = along
        else:
            self.stats["warm"] += 1
        self._warm[end] = (x.copy(), f_mag, reached)
        return x

    def _refine(
        self,
        model: _Model,
        f_req: np.ndarray,
        f_mag: float,
        warm: tuple[np.ndarray, float, float | None],
    ) -> np.ndarray | None:
        """The full solver's refinement from the rescaled last answer; None if not accepted."""
        cap, total = self._cap, self._total
        x_prev, f_prev = warm[:2]
        x = _project_limits(x_prev * math.sqrt(f_mag / f_prev), cap, total)
        weights = (self.torque_weight, self.cross_weight, self.current_weight)
        _, x, r = model.refine(x, f_req, cap, total, self.warm_iter, weights, model.b_ref(cap))
        if float(np.max(np.abs(r[:3]))) < self.accept_tol:
            return x
        return None
