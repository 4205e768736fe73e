"""Compiled inner loop of the current allocation (issue 18: env speed).

The allocation (:mod:`ufsmm_sim.magnetics.allocation`) solves a 4-unknown nonlinear least
squares problem every control step. In numpy each forward evaluation is ~30 operations on
arrays of 3-12 numbers, so a call cost ~0.4 ms warm-started and ~2-4 ms from scratch,
almost all of it interpreter and array overhead. These functions are the same model and the
same Levenberg-Marquardt iteration written as loops over plain floats and compiled with
Numba (``nogil``, cached on disk after the first compile): the kernel's share of a call is
a few microseconds, and a whole call (basis, model arrays, glue) ~0.1 ms warm-started and
~0.2-0.5 ms from scratch (benchmarks/results/envs.md for what that buys an env step).

Conventions of every function here: SI units; ``C`` coils; per-coil rows ``wbg`` / ``cbg``
(C, 12) hold the field (3) and the row-major gradient ``dB_i/dx_j`` (9) per unit amplitude of
the coil's windings (amplitude ``g I``) and of its core (amplitude ``g M(I)``) at the body's
point; the body frame is ``R`` (3, 3) (columns: body axes in the dish frame); ``total < 0``
means no total-current limit. The reference implementation these are tested against is the
physics' forward model (:func:`ufsmm_sim.magnetics.allocation.force_at`), not this module.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ufsmm_sim.magnetics.loops import MU0
from ufsmm_sim.magnetics.softmagnet import saturated_lambda

_JIT = {"cache": True, "nogil": True, "fastmath": False}


@njit(**_JIT)
def _core_law(h, chi, n_demag, ms):  # pragma: no cover - compiled
    """:func:`ufsmm_sim.magnetics.core.core_magnetisation` for one core: ``(M, dM/dH)`` at
    the applied field ``h``, A/m (the physical root in its cancellation-free form)."""
    x = abs(h)
    y = chi * x / ms
    b = 1.0 + chi * n_demag + y
    t = 1.0 + chi * n_demag - y
    m_abs = 2.0 * chi * x / (b + math.sqrt(t * t + 4.0 * y))
    dm = chi * (1.0 - m_abs / ms) / (b - 2.0 * chi * n_demag * m_abs / ms)
    return math.copysign(m_abs, h), dm


@njit(**_JIT)
def _matvec(A, x):  # pragma: no cover - compiled
    """``A @ x`` as loops (no BLAS; these arrays are 3 x 3)."""
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            out[i] += A[i, j] * x[j]
    return out


@njit(**_JIT)
def _matmul(A, B):  # pragma: no cover - compiled
    """``A @ B`` as loops (no BLAS)."""
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            for j in range(B.shape[1]):
                out[i, j] += a * B[k, j]
    return out


@njit(**_JIT)
def evaluate(x, g, h_a, chi, n_core, ms_core, wbg, cbg, R, n_eff, Ms, volume):  # pragma: no cover
    """Field B (3,), force F (3,), dB/dI (C, 3) and dF/dI (C, 3) at currents x (C,).

    The core law is :func:`ufsmm_sim.magnetics.core.core_magnetisation` (Froehlich-Kennelly
    with demagnetisation); the body is the energy-minimising soft magnet
    (:class:`~ufsmm_sim.magnetics.softmagnet.SoftMagnet`): ``M = (N + lambda)^-1 H``.
    """
    n = x.shape[0]
    aw = np.empty(n)
    ac = np.empty(n)
    dac = np.empty(n)
    for k in range(n):
        m_k, dm = _core_law(h_a[k] * x[k], chi[k], n_core[k], ms_core[k])
        aw[k] = g[k] * x[k]
        ac[k] = g[k] * m_k
        dac[k] = g[k] * dm * h_a[k]
    bg = np.zeros(12)
    for k in range(n):
        for j in range(12):
            bg[j] += aw[k] * wbg[k, j] + ac[k] * cbg[k, j]
    B = bg[:3].copy()
    G = bg[3:].copy().reshape(3, 3)
    # body-frame applied H and the soft magnet's response
    h = np.empty(3)
    for i in range(3):
        h[i] = (R[0, i] * B[0] + R[1, i] * B[1] + R[2, i] * B[2]) / MU0
    lam = saturated_lambda(h[0], h[1], h[2], n_eff[0], n_eff[1], n_eff[2], Ms)
    a_inv = np.empty(3)
    mb = np.empty(3)
    for i in range(3):
        a_inv[i] = 1.0 / (n_eff[i] + lam)
        mb[i] = h[i] * a_inv[i]
    jac = np.zeros((3, 3))
    for i in range(3):
        jac[i, i] = a_inv[i]
    if lam > 0.0:
        u = a_inv * mb
        den = mb[0] * u[0] + mb[1] * u[1] + mb[2] * u[2]
        for i in range(3):
            for j in range(3):
                jac[i, j] -= u[i] * u[j] / den
    m = _matvec(R, mb) * volume
    dm_dB = _matmul(_matmul(R, jac), R.T.copy()) * (volume / MU0)
    F = _matvec(G, m)
    Gd = _matmul(G, dm_dB)
    dB = np.empty((n, 3))
    dF = np.empty((n, 3))
    for k in range(n):
        for i in range(3):
            dB[k, i] = g[k] * wbg[k, i] + dac[k] * cbg[k, i]
        for i in range(3):
            s = 0.0
            for j in range(3):
                dg = g[k] * wbg[k, 3 + 3 * i + j] + dac[k] * cbg[k, 3 + 3 * i + j]
                s += dg * m[j] + Gd[i, j] * dB[k, j]
            dF[k, i] = s
    return B, F, dB, dF


@njit(**_JIT)
def project_limits(y, cap, total):  # pragma: no cover - compiled
    """Euclidean projection onto ``{|x_k| <= cap_k, sum |x_k| <= total}`` (``total < 0``: no
    total limit), as :func:`ufsmm_sim.magnetics.allocation._project_limits`: ``x_k =
    sign(y_k) clip(|y_k| - lam, 0, cap_k)`` with the smallest ``lam >= 0`` meeting the total,
    found exactly between the breakpoints of the piecewise-linear sum."""
    n = y.shape[0]
    ay = np.abs(y)
    x = np.minimum(ay, cap)
    if total < 0.0 or x.sum() <= total:
        return np.sign(y) * x
    bps = np.unique(np.concatenate((np.maximum(ay - cap, 0.0), ay, np.zeros(1))))
    nb = bps.shape[0]
    phi = np.empty(nb)
    for i in range(nb):
        s = 0.0
        for k in range(n):
            s += min(max(ay[k] - bps[i], 0.0), cap[k])
        phi[i] = s
    k = 0
    while k < nb and phi[k] > total:
        k += 1
    lo, hi = bps[k - 1], bps[k]
    flo, fhi = phi[k - 1], phi[k]
    lam = hi if flo == fhi else lo + (flo - total) * (hi - lo) / (flo - fhi)
    out = np.empty(n)
    for i in range(n):
        out[i] = np.sign(y[i]) * min(max(ay[i] - lam, 0.0), cap[i])
    return out


@njit(**_JIT)
def residual(x, model, u, v, ex, f_mag, cw, tw, reg):  # pragma: no cover - compiled
    """The allocation's residuals r (3 + C,) and Jacobian J (3 + C, C) at currents x:
    along-track force error / |F|, ``cw`` x cross-track error / |F|, ``tw`` x the field
    across the body's long axis, ``reg_k I_k`` (see ``allocate_currents``)."""
    g, h_a, chi, n_core, ms_core, wbg, cbg, R, n_eff, Ms, volume = model
    B, F, dB, dF = evaluate(x, g, h_a, chi, n_core, ms_core, wbg, cbg, R, n_eff, Ms, volume)
    n = x.shape[0]
    r = np.zeros(3 + n)
    J = np.zeros((3 + n, n))
    r[0] = (F[0] * u[0] + F[1] * u[1]) / f_mag - 1.0
    r[1] = cw * (F[0] * v[0] + F[1] * v[1]) / f_mag
    r[2] = tw * (B[0] * ex[0] + B[1] * ex[1] + B[2] * ex[2])
    for k in range(n):
        J[0, k] = (dF[k, 0] * u[0] + dF[k, 1] * u[1]) / f_mag
        J[1, k] = cw * (dF[k, 0] * v[0] + dF[k, 1] * v[1]) / f_mag
        J[2, k] = tw * (dB[k, 0] * ex[0] + dB[k, 1] * ex[1] + dB[k, 2] * ex[2])
        r[3 + k] = reg[k] * x[k]
        J[3 + k, k] = reg[k]
    return r, J


@njit(**_JIT)
def _dot(a, b):  # pragma: no cover - compiled
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(**_JIT)
def _solve_spd(A, b):  # pragma: no cover - compiled
    """x with ``A x = b`` for a small symmetric positive definite A (Cholesky)."""
    n = b.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    z = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * z[k]
        z[i] = s / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = z[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@njit(**_JIT)
def refine_lm(x, model, u, v, ex, f_mag, cw, tw, reg, cap, total, max_iter):  # pragma: no cover
    """Projected Levenberg-Marquardt from ``x`` in scaled variables ``x / cap`` (see
    :func:`ufsmm_sim.magnetics.allocation._refine_lm`: the same steps, damping and stopping
    rule). Returns ``(cost, x, r)``."""
    n = x.shape[0]
    nr = n + 3
    r, J = residual(x, model, u, v, ex, f_mag, cw, tw, reg)
    cost = _dot(r, r)
    mu = 0.0
    for k in range(n):
        s = 0.0
        for i in range(nr):
            s += (J[i, k] * cap[k]) ** 2
        mu = max(mu, s)
    mu = 1e-3 * mu + 1e-12
    A = np.empty((n, n))
    rhs = np.empty(n)
    for _ in range(max_iter):
        # normal equations of the scaled problem: (Js^T Js + mu I) d = -Js^T r, Js = J cap
        for a in range(n):
            s = 0.0
            for i in range(nr):
                s -= J[i, a] * r[i]
            rhs[a] = s * cap[a]
            for b in range(a + 1):
                s = 0.0
                for i in range(nr):
                    s += J[i, a] * J[i, b]
                A[a, b] = A[b, a] = s * cap[a] * cap[b]
            A[a, a] += mu
        step = _solve_spd(A, rhs) * cap
        x_new = x + step
        out = False
        for k in range(n):
            if abs(x_new[k]) > cap[k]:
                out = True
        if out or (total >= 0.0 and np.abs(x_new).sum() > total):
            x_new = project_limits(x_new, cap, total)
        r_new, J_new = residual(x_new, model, u, v, ex, f_mag, cw, tw, reg)
        cost_new = _dot(r_new, r_new)
        if cost_new < cost:
            gain = cost - cost_new
            worst = max(abs(r_new[0]), max(abs(r_new[1]), abs(r_new[2])))
            done = gain <= 1e-7 * cost + 1e-16 or (gain <= 1e-2 * cost and worst < 1e-4)
            x, r, J, cost = x_new, r_new, J_new, cost_new
            mu *= 0.3
            if done:
                break
        else:
            mu *= 10.0
            if mu > 1e10:
                break
    return cost, x, r


@njit(**_JIT)
def prepare_starts(
    cands, c_lin, model, u, v, ex, f_mag, cw, tw, reg, cap, total
):  # pragma: no cover
    """The full solver's starts and their costs, for candidate currents ``cands`` (K, C).

    Each candidate is moved onto the small-signal aligned set ``{c_lin . I = 0}`` (nearest
    point; ``c_lin`` (C,) is dB_xbody/dI at I = 0), rescaled twice towards the requested
    magnitude (``F ~ I^2`` below saturation, ~ I above) and projected onto the limits; its
    cost is the residuals' sum of squares there. Returns ``(starts (K, C), costs (K,))``."""
    k_n, n = cands.shape
    starts = np.empty((k_n, n))
    costs = np.empty(k_n)
    g, h_a, chi, n_core, ms_core, wbg, cbg, R, n_eff, Ms, volume = model
    cc = _dot(c_lin, c_lin)
    for c in range(k_n):
        x = cands[c].copy()
        if cc > 0.0:
            x = x - c_lin * (_dot(c_lin, x) / cc)
        for _ in range(2):
            F = evaluate(x, g, h_a, chi, n_core, ms_core, wbg, cbg, R, n_eff, Ms, volume)[1]
            fu = F[0] * u[0] + F[1] * u[1]
            if fu <= 0.0:
                break
            x = x * math.sqrt(f_mag / fu)
        x = project_limits(x, cap, total)
        r = residual(x, model, u, v, ex, f_mag, cw, tw, reg)[0]
        starts[c] = x
        costs[c] = _dot(r, r)
    return starts, costs


@njit(**_JIT)
def single_coil_fields(g, h_a, chi, n_core, ms_core, wbg, cbg, cap):  # pragma: no cover
    """Field and gradient (C, 12) of each coil alone at its current ``cap`` (C,), A."""
    n = cap.shape[0]
    out = np.empty((n, 12))
    for k in range(n):
        aw = g[k] * cap[k]
        ac = g[k] * _core_law(h_a[k] * cap[k], chi[k], n_core[k], ms_core[k])[0]
        for j in range(12):
            out[k, j] = aw * wbg[k, j] + ac * cbg[k, j]
    return out


@njit(**_JIT)
def initial_guess(single, cap, f_req, k_long, m_sat):  # pragma: no cover - compiled
    """The adjacent-pair start of ``allocate_currents`` (see ``_initial_guess`` there) from
    the single-coil fields ``single`` (C, 12) at full current ``cap`` (C,), for the request
    ``f_req`` (2,), N; ``k_long`` is the body's long-axis moment per field (A m^2 / T) and
    ``m_sat`` its saturation moment (A m^2)."""
    n = cap.shape[0]
    dirs = np.zeros((n, 2))
    eff = np.zeros(n)
    for k in range(n):
        m0, m1, m2 = k_long * single[k, 0], k_long * single[k, 1], k_long * single[k, 2]
        mm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if mm > m_sat:
            s = m_sat / mm
            m0, m1, m2 = m0 * s, m1 * s, m2 * s
        f0 = single[k, 3] * m0 + single[k, 4] * m1 + single[k, 5] * m2
        f1 = single[k, 6] * m0 + single[k, 7] * m1 + single[k, 8] * m2
        norm = math.hypot(f0, f1)
        if norm > 0.0:
            dirs[k, 0], dirs[k, 1] = f0 / norm, f1 / norm
            eff[k] = norm / cap[k] ** 2
    best = -1.0
    x_best = np.zeros(n)
    for a in range(n):
        for b in range(a + 1, n):
            det = dirs[a, 0] * dirs[b, 1] - dirs[b, 0] * dirs[a, 1]
            if eff[a] == 0.0 or eff[b] == 0.0 or abs(det) < 1e-6:
                continue
            alpha = (f_req[0] * dirs[b, 1] - dirs[b, 0] * f_req[1]) / det
            beta = (dirs[a, 0] * f_req[1] - f_req[0] * dirs[a, 1]) / det
            if alpha < 0.0 or beta < 0.0:
                continue
            xa, xb = math.sqrt(alpha / eff[a]), math.sqrt(beta / eff[b])
            if best < 0.0 or xa + xb < best:
                best = xa + xb
                x_best[:] = 0.0
                x_best[a], x_best[b] = xa, xb
    if best >= 0.0:
        return x_best
    # no bracketing pair: the single coil best aligned with the request
    k_best, d_best = 0, -np.inf
    for k in range(n):
        d = dirs[k, 0] * f_req[0] + dirs[k, 1] * f_req[1]
        if d > d_best:
            k_best, d_best = k, d
    if eff[k_best] > 0.0:
        x_best[k_best] = math.sqrt(math.hypot(f_req[0], f_req[1]) / eff[k_best])
    return x_best
