"""Forward model at a pose, and the inverse map: requested in-plane force -> coil currents."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ufsmm_sim.magnetics.coils import CoilBasis, CoilSystem
from ufsmm_sim.magnetics.core import core_magnetisation
from ufsmm_sim.magnetics.loops import MU0
from ufsmm_sim.magnetics.softmagnet import SoftMagnet, magnetic_wrench, rot_z, saturated_lambda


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

    Written with plain matrix products on small arrays (``np.tensordot`` costs ~10x more per
    call at these sizes): one evaluation is ~30 numpy operations."""

    def __init__(
        self, system: CoilSystem, magnet: SoftMagnet, basis: CoilBasis, R: np.ndarray
    ) -> None:
        self.system = system
        self.magnet = magnet
        self.bs = basis.B  # (S, 3)
        self.gs9 = basis.G.reshape(-1, 9)  # (S, 9)
        self.R = R
        n, ns = system.n, system.n_sheets
        own = system.sheet_coil
        self.win = np.array([s for s in range(ns) if not system.sheet_is_core[s]])
        self.cor = np.array([s for s in range(ns) if system.sheet_is_core[s]], dtype=int)
        self.cor_coil = own[self.cor]
        self.g = system.gains
        self.h_a = system._h_a
        self.chi, self.n_core, self.ms = system._chi, system._n_core, system._ms_core
        # per-sheet -> per-coil selection (C, S): row k has 1 at coil k's sheets
        self.P = np.zeros((n, ns))
        self.P[own, np.arange(ns)] = 1.0
        self.n_eff = np.asarray(magnet.n_eff)
        self.vol_mu0 = magnet.volume_m3 / MU0

    def amplitudes(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, dm = core_magnetisation(self.h_a * x, self.chi, self.n_core, self.ms)
        a = np.empty(len(self.bs))
        da = np.empty(len(self.bs))
        a[self.win] = self.g * x
        da[self.win] = self.g
        if len(self.cor):
            cc = self.cor_coil
            a[self.cor] = self.g[cc] * m[cc]
            da[self.cor] = self.g[cc] * dm[cc] * self.h_a[cc]
        return a, da

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Field B (3,), force F (3,), dB/dI (C, 3) and dF/dI (C, 3) at currents x."""
        a, da = self.amplitudes(x)
        B = a @ self.bs
        G = (a @ self.gs9).reshape(3, 3)
        R = self.R
        h = (R.T @ B) / MU0  # body-frame applied H
        nx, ny, nz = self.n_eff
        lam = saturated_lambda(h[0], h[1], h[2], nx, ny, nz, self.magnet.Ms)
        a_inv = 1.0 / (self.n_eff + lam)
        mb = h * a_inv  # M, body frame
        jac = np.diag(a_inv)
        if lam > 0.0:
            u = a_inv * mb
            jac -= np.outer(u, u) / float(mb @ u)
        m = (R @ mb) * self.magnet.volume_m3
        dm_dB = (R @ jac @ R.T) * self.vol_mu0
        F = G @ m
        w = self.P * da  # (C, S)
        dB = w @ self.bs  # (C, 3)
        dG = (w @ self.gs9).reshape(-1, 3, 3)  # (C, 3, 3)
        dF = dG @ m + dB @ (G @ dm_dB).T  # (C, 3)
        return B, F, dB, dF


def _initial_guess(model: _Model, cap: np.ndarray, f_req: np.ndarray) -> np.ndarray:
    """Adjacent-pair policy: split the request between the two coils whose single-coil pulls
    bracket it (force taken ~ I^2 for the split, cross terms ignored); positive currents, so
    the pair's fields add towards the pull."""
    n = len(cap)
    dirs = np.zeros((n, 2))
    eff = np.zeros(n)
    # Each coil's full-current pull on a body already turned to its field (moment along the
    # field, the long-axis response, capped at saturation), i.e. where the robot will face:
    # pulls point at the coils whatever the current heading.
    k_long = float(np.max(model.magnet.kappa))
    for k in range(n):
        x = np.zeros(n)
        x[k] = cap[k]
        a, _ = model.amplitudes(x)
        B = a @ model.bs
        G = (a @ model.gs9).reshape(3, 3)
        m = k_long * B
        mm = float(np.linalg.norm(m))
        if mm > model.magnet.m_sat:
            m *= model.magnet.m_sat / mm
        F = G @ m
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


def _refine_lm(residual, x: np.ndarray, cap, total, max_iter: int):
    """Levenberg-Marquardt from ``x`` on ``residual(x) -> (r, J)``, in scaled variables
    ``x / cap`` (so the damping treats coils alike), projected onto the current limits.

    Converged when the cost stalls, or when force and alignment (``r[:3]``) are met to 1e-4
    and only the current regularisation still improves slowly (it crawls along the curved
    valley of equivalent solutions, < 1 % per step). Returns ``(cost, x, r)``."""
    cap = np.asarray(cap, dtype=float)
    r, J = residual(x)
    cost = float(r @ r)
    Js = J * cap
    mu = 1e-3 * float(np.max(np.sum(Js * Js, axis=0))) + 1e-12
    eye = np.eye(len(x))
    for _ in range(max_iter):
        Js = J * cap
        step = np.linalg.solve(Js.T @ Js + mu * eye, -(Js.T @ r)) * cap
        x_new = x + step
        if np.any(np.abs(x_new) > cap) or (total is not None and np.abs(x_new).sum() > total):
            x_new = _project_limits(x_new, cap, total)
        r_new, J_new = residual(x_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            gain = cost - cost_new
            done = gain <= 1e-7 * cost + 1e-16 or (
                gain <= 1e-2 * cost and float(np.max(np.abs(r_new[:3]))) < 1e-4
            )
            x, r, J, cost = x_new, r_new, J_new, cost_new
            mu *= 0.3
            if done:
                break
        else:
            mu *= 10.0
            if mu > 1e10:
                break
    return cost, x, r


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
    onto the per-coil box intersected with the total-current L1 ball). Starts: the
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
    b_ref = 0.0
    for k in range(n):
        x = np.zeros(n)
        x[k] = cap[k]
        b_ref = max(b_ref, float(np.linalg.norm(model.evaluate(x)[0])))
    b_ref = b_ref if b_ref > 0.0 else 1.0
    c_lin = model.evaluate(np.zeros(n))[2] @ ex_body  # (C,) dB_xbody/dI at I = 0
    reg = current_weight / cap
    tw = torque_weight / b_ref
    rows = np.empty((3 + n, n))
    rows[3:] = np.diag(reg)

    def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B, F, dB, dF = model.evaluate(x)
        rows[0] = (dF[:, :2] @ u) / f_mag
        rows[1] = cross_weight * (dF[:, :2] @ v) / f_mag
        rows[2] = tw * (dB @ ex_body)
        r = np.concatenate(
            [
                [
                    float(F[:2] @ u) / f_mag - 1.0,
                    cross_weight * float(F[:2] @ v) / f_mag,
                    tw * float(B @ ex_body),
                ],
                reg * x,
            ]
        )
        return r, rows.copy()

    def start_from(x: np.ndarray) -> np.ndarray:
        # Move a guess onto the (small-signal) aligned set {B_xbody = 0} (nearest point) and
        # rescale it towards the requested magnitude: starting off that set lets the torque
        # term drag the currents towards I = 0, a stationary point of every force residual.
        cc = float(c_lin @ c_lin)
        if cc > 0.0:
            x = x - c_lin * (float(c_lin @ x) / cc)
        for _ in range(2):  # F ~ I^2 below saturation, ~ I above: two rescalings suffice
            fu = float(model.evaluate(x)[1][:2] @ u)
            if fu <= 0.0:
                break
            x = x * math.sqrt(f_mag / fu)
        return _project_limits(x, cap, total)

    def solve(x: np.ndarray) -> tuple[float, np.ndarray]:
        cost, x, _ = _refine_lm(residual, x, cap, total, max_iter)
        return cost, x

    # Deterministic multi-start (the force is about quadratic in I, so there are local
    # minima): the pair policy and the 2^(n-1) sign patterns of equal currents (I and -I are
    # equivalent), each put on the aligned set; LM runs from the n_starts cheapest of them.
    cands = [start_from(_initial_guess(model, cap, f_req))]
    for k in range(2 ** (n - 1)):
        signs = np.array([1.0] + [-1.0 if (k >> j) & 1 else 1.0 for j in range(n - 1)])
        cands.append(start_from(0.5 * signs * cap))
    costs = [float(np.sum(residual(c)[0] ** 2)) for c in cands]
    order = np.argsort(costs, kind="stable")[:n_starts]
    best = min((solve(cands[i]) for i in order), key=lambda t: t[0])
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
    next warm start. So the first request after :meth:`reset`, a pull from the other end of
    the body (other coils), and requests beyond the coils' reach (which end on the limits,
    not within ``accept_tol``) always take the full solver; after the full solver fell short
    of a request, a request at least 98 % as large goes to it directly.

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
        self.stats = {"calls": 0, "warm": 0, "fallback": 0}
        """Counters: non-zero requests, answered warm, answered by the full solver."""
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        # (currents, |F|, end of the body pulled, whether they fell short of the request)
        self._warm: tuple[np.ndarray, float, float, bool] | None = None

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
        basis = self.system.basis(pos)
        model = _Model(self.system, self.magnet, basis, R)
        x = None
        warm = self._warm
        if warm is not None and warm[2] == end and not (warm[3] and f_mag >= 0.98 * warm[1]):
            # (a request no smaller than one the full solver just found beyond reach goes
            # straight to it: the refinement could not meet it either)
            x = self._refine(model, f_req, f_mag)
        short = False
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
            short = float(F[:2] @ f_req) / f_mag**2 < 1.0 - self.accept_tol
        else:
            self.stats["warm"] += 1
        self._warm = (x.copy(), f_mag, end, short)
        return x

    def _refine(self, model: _Model, f_req: np.ndarray, f_mag: float) -> np.ndarray | None:
        """The full solver's refinement from the rescaled last answer; None if not accepted."""
        n, cap, total = self.system.n, self._cap, self._total
        u = f_req / f_mag
        v = np.array([-u[1], u[0]])
        ex_body = model.R[:, 0]
        b_ref = 0.0  # as allocate_currents: the largest field one coil makes at full current
        for k in range(n):
            xk = np.zeros(n)
            xk[k] = cap[k]
            a, _ = model.amplitudes(xk)
            b_ref = max(b_ref, float(np.linalg.norm(a @ model.bs)))
        b_ref = b_ref if b_ref > 0.0 else 1.0
        reg = self.current_weight / cap
        tw = self.torque_weight / b_ref
        cw = self.cross_weight
        rows = np.empty((3 + n, n))
        rows[3:] = np.diag(reg)

        def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            B, F, dB, dF = model.evaluate(x)
            rows[0] = (dF[:, :2] @ u) / f_mag
            rows[1] = cw * (dF[:, :2] @ v) / f_mag
            rows[2] = tw * (dB @ ex_body)
            head = [float(F[:2] @ u) / f_mag - 1.0, cw * float(F[:2] @ v) / f_mag]
            r = np.concatenate([head, [tw * float(B @ ex_body)], reg * x])
            return r, rows.copy()

        x_prev, f_prev = self._warm[:2]
        x = _project_limits(x_prev * math.sqrt(f_mag / f_prev), cap, total)
        _, x, r = _refine_lm(residual, x, cap, total, self.warm_iter)
        if float(np.max(np.abs(r[:3]))) < self.accept_tol:
            return x
        return None
