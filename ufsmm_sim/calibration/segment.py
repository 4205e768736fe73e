"""Segmentation of one push into pre-contact, contact and post-knee (see
:mod:`ufsmm_sim.calibration`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.calibration.data import CONTACT, MIN_CONTACT_POINTS, POST_KNEE, PRE_CONTACT


@dataclass(frozen=True)
class Segmentation:
    """Result of :func:`segment_push` for one push.

    Attributes
    ----------
    labels : ndarray of int, shape (n,)
        PRE_CONTACT / CONTACT / POST_KNEE per point, in the input order.
    model : str
        Chosen structure: "contact", "pre+contact", "contact+post" or "pre+contact+post".
    contact_m : float
        Displacement at contact onset: where the contact line meets the pre-contact line
        (clamped between the last pre-contact and first contact point), or its zero-force
        crossing if there is no pre-contact segment.
    knee_m : float or None
        Displacement of the hard-stop knee (contact line meets post-knee line), clamped between
        the last contact point and the first post-knee point; None without a post segment.
    slopes_N_per_m : tuple of (float or None)
        Slope of each segment (pre, contact, post) from its own line fit.
    """

    labels: np.ndarray
    model: str
    contact_m: float
    knee_m: float | None
    slopes_N_per_m: tuple[float | None, float, float | None]


def _prefix(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    z = np.zeros(1)
    return tuple(
        np.concatenate([z, np.cumsum(v)]) for v in (np.ones_like(x), x, y, x * x, y * y, x * y)
    )


def _seg(pre: tuple[np.ndarray, ...], a, b):
    """Line-fit statistics of segments [a, b) (broadcasting): sse, slope, mean x, mean y."""
    c1, cx, cy, cxx, cyy, cxy = pre
    m = c1[b] - c1[a]
    with np.errstate(divide="ignore", invalid="ignore"):
        sx, sy = cx[b] - cx[a], cy[b] - cy[a]
        sxx = cxx[b] - cxx[a] - sx * sx / m
        syy = cyy[b] - cyy[a] - sy * sy / m
        sxy = cxy[b] - cxy[a] - sx * sy / m
        slope = sxy / sxx
        sse = np.maximum(syy - sxy * slope, 0.0)
        ok = sxx > 1e-12 * (cxx[-1] + 1.0)
        sse = np.where(ok, sse, np.inf)
        slope = np.where(ok, slope, np.nan)
        return sse, slope, sx / m, sy / m


def _tstat(pre: tuple[np.ndarray, ...], a, b) -> np.ndarray:
    """t statistic (slope / its standard error) of segments [a, b); nan below 3 points."""
    c1, cx, _, cxx, _, _ = pre
    m = c1[b] - c1[a]
    sse, slope, _, _ = _seg(pre, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        sx = cx[b] - cx[a]
        sxx = cxx[b] - cxx[a] - sx * sx / m
        se = np.sqrt(sse / (m - 2) / sxx)
        t = np.where(m > 2, slope / se, np.nan)
        return np.where(np.isnan(t) & (m > 2), np.inf, t)  # exact line: infinitely sure


def _intersect(k1, x1, y1, k2, x2, y2) -> float:
    """x where lines y = y1 + k1 (x - x1) and y = y2 + k2 (x - x2) cross."""
    return float((y2 - y1 + k1 * x1 - k2 * x2) / (k1 - k2))


def segment_push(
    displacement_m: Sequence[float],
    force_N: Sequence[float],
    *,
    min_contact: int = MIN_CONTACT_POINTS,
    min_side: int = 2,
    pre_slope_ratio: float = 0.5,
    knee_slope_ratio: float = 2.0,
    t_min: float = 4.0,
) -> Segmentation:
    """Split one push into pre-contact, contact and post-knee points (module docstring).

    Parameters
    ----------
    displacement_m, force_N : array_like, shape (n,)
        One push, displacement non-decreasing (it is sorted stably if not).
    min_contact : int
        Fewest contact points.
    min_side : int
        Fewest points of a non-empty pre-contact or post-knee segment.
    pre_slope_ratio, knee_slope_ratio : float
        A pre-contact segment must be flatter than ``pre_slope_ratio`` x the contact slope, a
        post-knee segment steeper than ``knee_slope_ratio`` x the contact slope.
    t_min : float
        A contact segment's slope must exceed ``t_min`` standard errors, a pre-contact
        segment's must not: this is what tells an approach (force ~ 0) from a contact region
        and a contact region from the steeper post-knee one when only two segments are present.

    Raises
    ------
    ValueError
        Fewer than ``min_contact`` points, or no split with a positive contact slope.
    """
    d_in = np.asarray(displacement_m, dtype=float)
    f_in = np.asarray(force_N, dtype=float)
    n = d_in.size
    if n < min_contact:
        raise ValueError(f"{n} points, need at least {min_contact}")
    order = np.argsort(d_in, kind="stable")
    # Work in um / uN, centred: well-conditioned prefix sums.
    x_off, y_off = float(np.mean(d_in)), float(np.mean(f_in))
    x = (d_in[order] - x_off) * 1e6
    y = (f_in[order] - y_off) * 1e6
    pre = _prefix(x, y)

    candidates: list[tuple[float, str, int, int]] = []  # (bic, model, i, j)

    def rising(a, b, k_c):  # a contact segment rises significantly
        return (k_c > 0) & (_tstat(pre, a, b) > t_min)

    def flat(a, b, k_p, k_c):  # a pre-contact segment does not
        t = _tstat(pre, a, b)
        return (k_p < pre_slope_ratio * k_c) & ~(t >= t_min)  # nan (< 3 points) passes

    def bic(sse: np.ndarray, n_seg: int) -> np.ndarray:
        p = 3 * n_seg - 1  # slope + intercept per segment, one position per breakpoint
        floor = 1e-18 * (pre[4][-1] + 1e-30)
        return n * np.log(np.maximum(sse, floor) / n) + p * np.log(n)

    # contact only
    sse_c, k_c, _, _ = _seg(pre, 0, n)
    if k_c > 0:
        candidates.append((float(bic(sse_c, 1)), "contact", 0, n))
    # pre + contact: i = first contact index
    i = np.arange(min_side, n - min_contact + 1)
    if i.size:
        s_p, k_p, _, _ = _seg(pre, 0, i)
        s_c, k_c, _, _ = _seg(pre, i, n)
        ok = rising(i, n, k_c) & flat(0, i, k_p, k_c)
        tot = np.where(ok, s_p + s_c, np.inf)
        if np.isfinite(tot).any():
            b = int(np.argmin(tot))
            candidates.append((float(bic(tot[b], 2)), "pre+contact", int(i[b]), n))
    # contact + post: j = first post index
    j = np.arange(min_contact, n - min_side + 1)
    if j.size:
        s_c, k_c, _, _ = _seg(pre, 0, j)
        s_q, k_q, _, _ = _seg(pre, j, n)
        ok = rising(0, j, k_c) & (k_q > knee_slope_ratio * k_c)
        tot = np.where(ok, s_c + s_q, np.inf)
        if np.isfinite(tot).any():
            b = int(np.argmin(tot))
            candidates.append((float(bic(tot[b], 2)), "contact+post", 0, int(j[b])))
    # pre + contact + post: one row of j per i (O(n) memory, O(n^2) time)
    best = (np.inf, -1, -1)
    for ii in range(min_side, n - min_contact - min_side + 1):
        jj = np.arange(ii + min_contact, n - min_side + 1)
        s_p, k_p, _, _ = _seg(pre, 0, ii)
        s_c, k_c, _, _ = _seg(pre, ii, jj)
        s_q, k_q, _, _ = _seg(pre, jj, n)
        ok = rising(ii, jj, k_c) & flat(0, ii, k_p, k_c) & (k_q > knee_slope_ratio * k_c)
        tot = np.where(ok, s_p + s_c + s_q, np.inf)
        b = int(np.argmin(tot))
        if tot[b] < best[0]:
            best = (float(tot[b]), ii, int(jj[b]))
    if np.isfinite(best[0]):
        candidates.append((float(bic(np.float64(best[0]), 3)), "pre+contact+post", *best[1:]))
    if not candidates:
        raise ValueError("no segmentation with a positive contact slope")

    _, model, i0, j0 = min(candidates, key=lambda c: c[0])
    has_pre, has_post = i0 > 0, j0 < n

    def boundaries(i0: int, j0: int):
        _, kc, xc, yc = (float(v) for v in _seg(pre, i0, j0))
        k_pre = k_post = None
        if has_pre:
            _, k_pre, xp, yp = (float(v) for v in _seg(pre, 0, i0))
            if i0 < 3 or not np.isfinite(k_pre):  # too short for a slope: use its level
                k_pre, yp = 0.0, float(np.mean(y[:i0]))
            contact = _intersect(kc, xc, yc, k_pre, xp, yp)
        else:
            contact = xc - yc / kc - y_off * 1e6 / kc  # zero crossing of the absolute force
        knee = None
        if has_post:
            _, k_post, xq, yq = (float(v) for v in _seg(pre, j0, n))
            knee = _intersect(kc, xc, yc, k_post, xq, yq)
        return contact, knee, (k_pre, kc, k_post)

    # Refine: the discontinuous split may hand a boundary point whose force is within noise of
    # the other segment's line to the wrong side. Relabel by position against the crossings
    # of the fitted lines (estimated from all points of both segments) until stable.
    for _ in range(10):
        contact, knee, _slopes = boundaries(i0, j0)
        ni = int(np.searchsorted(x, contact, side="left")) if has_pre else 0
        nj = int(np.searchsorted(x, knee, side="right")) if has_post else n
        if has_pre:
            ni = max(ni, min_side)
        if has_post:
            nj = min(nj, n - min_side)
        if nj - ni < min_contact or (ni, nj) == (i0, j0):
            break
        i0, j0 = ni, nj
    contact, knee, slopes = boundaries(i0, j0)
    if has_pre:
        contact = min(max(contact, x[i0 - 1]), x[i0])
    if has_post:
        knee = min(max(knee, x[j0 - 1]), x[j0]) * 1e-6 + x_off

    labels_sorted = np.full(n, CONTACT, dtype=int)
    labels_sorted[:i0] = PRE_CONTACT
    labels_sorted[j0:] = POST_KNEE
    labels = np.empty(n, dtype=int)
    labels[order] = labels_sorted
    return Segmentation(
        labels=labels,
        model=model,
        contact_m=contact * 1e-6 + x_off,
        knee_m=knee,
        slopes_N_per_m=slopes,
    )
