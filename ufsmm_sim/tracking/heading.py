"""The robot's heading from its long straight outer edges, which contact cannot corrupt.

The frame's two sides (rear plate + rails, 930 um) and its rear (730 um) are reached by
nothing the probe presses, and a part lying against them only hides some of their length.
With the robot pinned at its body fiducial, the heading is found in two steps:

1. **Search** (:meth:`EdgeHeading.search`): over a grid of headings, the one whose predicted
   edges (samples 2 px apart, 2.5 px outside and inside each edge) show the most
   dark-inside contrast. Points where something dark touches an edge add no contrast at any
   heading, so they do not bias the choice; at least 40 % of the samples must show a clear
   edge at the best heading.
2. **Fit** (:meth:`EdgeHeading.refine`): sub-pixel crossings of the mid level on profiles
   across each edge every pixel, then a robust line fit per edge whose slope is the heading
   error (1-3 passes). A profile counts only if it starts on clean background (its outer
   2 px well above the mid level), crosses once into the dark and stays dark, so a part or
   obstacle against an edge removes its profiles instead of bending the line; the line
   starts at the median offset and points more than 0.75 px off are dropped. An edge needs
   half its profiles and two edges are needed. About 0.3 mrad on twin frames; a constant
   bias cancels anyway (the undeformed geometry is recorded with the same estimator).

Symmetric motion blur moves no edge's mid-level crossing, so blur costs contrast, not
accuracy. Images are uint8 grey levels (h, w); points are (column, row) of that image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.tracking.imageops import quantile
from ufsmm_sim.tracking.layout import RobotLayout

SEARCH_STEP_RAD = 0.01
"""Heading grid step of the search (the fit then converges from within half a step)."""
TRACKING_SPAN_RAD = 0.06
"""While tracking, the search first covers this much either side of the coarse heading."""
GRID_MARGIN_RAD = 0.03
"""Margin added to the heading range that the deflection limits allow."""
MIN_EDGE_CONTRAST = 40.0
"""Grey levels between background and silicon below which an edge is not used."""
CONVERGED_RAD = 1e-3
"""A fit pass correcting less than this ends the fit (the next pass would move the heading
by ~1 % of it, 1e-5 rad, 0.001 px over the fiducial baseline)."""


class EdgeHeading:
    """Heading estimator on the outer edges of one robot (see the module docstring).

    Parameters
    ----------
    layout : RobotLayout
        The robot in robot-frame pixels.
    """

    def __init__(self, layout: RobotLayout) -> None:
        self.layout = layout
        body = layout.body_fiducial
        # search samples: 2 px apart, 4 px clear of the corners, 2.5 px out / in
        q = np.concatenate([e.points(2.0, 4.0) for e in layout.outer_edges])
        nrm = np.concatenate(
            [np.tile(e.normal, (len(e.points(2.0, 4.0)), 1)) for e in layout.outer_edges]
        )
        self._search_rel = np.stack([q + 2.5 * nrm, q - 2.5 * nrm]) - body  # (2, n, 2)
        # fit profiles: every 1 px, 3 px clear of the corners, s = -6..6 px (s > 0 inside)
        self._ss = np.arange(-6.0, 6.01, 0.5)
        self._n_out = 4  # outer samples (2 px) that must be background
        rel, along, spans, signs = [], [], [], []
        start = 0
        for e in layout.outer_edges:
            pts = e.points(1.0, 3.0)
            rel.append(pts[:, None, :] - self._ss[None, :, None] * e.normal - body)
            along.append((pts - e.start) @ e.direction)
            spans.append(slice(start, start + len(pts)))
            start += len(pts)
            # a turn by d about the body fiducial moves the edge outward by
            # d * n.J(q - body) (J: +90 deg): the fitted slope times n.J.dir is d
            jd = np.array([-e.direction[1], e.direction[0]])
            signs.append(float(e.normal @ jd))
        self._fit_rel = np.concatenate(rel)  # (m, len(ss), 2)
        self._along = np.concatenate(along)  # (m,) position along its edge, px
        self._spans = spans
        self._eid = np.concatenate([np.full(len(a), j) for j, a in enumerate(along)])
        self._need = np.array([0.5 * len(a) for a in along])  # half of an edge's profiles
        self._signs = np.array(signs)
        self._grid_key: tuple[float, ...] | None = None
        self._grid = np.zeros(0)

    # ------------------------------------------------------------------------ public
    def estimate(
        self,
        v: np.ndarray,
        b: np.ndarray,
        phi: float,
        theta_c: float,
        u0,
        theta_pred: float | None = None,
    ) -> tuple[float | None, float]:
        """Heading from the edges, or ``(None, 0)`` if they are not found.

        Parameters
        ----------
        v : ndarray, shape (h, w), uint8
            Grey image, dark robot on a bright background.
        b : ndarray, shape (2,)
            Body fiducial, image pixels.
        phi : float
            Dish-frame angle of the measured body -> probe fiducial vector, rad.
        theta_c : float
            Coarse heading: ``phi`` minus the robot-frame angle of the last deflected vector.
        u0 : ndarray, shape (2,)
            Undeformed body -> probe vector, robot-frame px (for the range of headings).
        theta_pred : float, optional
            Heading predicted from the track (constant turn rate), given while tracking: the
            fit starts from it directly (no search), and its result is kept if the fiducial
            vector's angle in the robot frame is one a deflection within the hard stops
            gives (:meth:`plausible`). Otherwise, the search covers ``theta_c`` +/-
            :data:`TRACKING_SPAN_RAD` (the deflection changes little between frames), then
            every heading the deflection limits allow.

        Returns
        -------
        (theta, quality)
            Heading (rad) and the fraction of edge profiles the fit kept.
        """
        if theta_pred is not None:
            th, q = self.refine(v, b, theta_pred)
            if th is not None and self.plausible(phi - th, u0):
                return th, q
        grids = []
        if theta_pred is not None:
            grids.append(theta_c + np.arange(-TRACKING_SPAN_RAD, TRACKING_SPAN_RAD + 1e-9, 0.01))
        grids.append(phi - self.vector_angles(u0))
        for grid in grids:
            th0 = self.search(v, b, grid)
            if th0 is None:
                continue
            th, q = self.refine(v, b, th0)
            if th is not None:
                return th, q
        return None, 0.0

    def vector_angles(self, u0) -> np.ndarray:
        """Robot-frame angles (rad) of the body -> probe vector ``u0 + d`` over deflections
        ``d`` within the hard stops (+ margin), on the search grid; cached per ``u0``."""
        u0 = np.asarray(u0, dtype=float)
        key = (float(u0[0]), float(u0[1]))
        if self._grid_key != key:
            lx, ly = self.layout.deflection_limit + 2.0
            corners = np.array([(sx * lx, sy * ly) for sx in (-1, 1) for sy in (-1, 1)]) + u0
            if np.all(np.abs(u0) <= (lx, ly)):  # the box holds the origin: any angle
                lo, hi = -math.pi, math.pi
            else:
                a0 = math.atan2(u0[1], u0[0])
                rel = [math.remainder(math.atan2(c[1], c[0]) - a0, 2 * math.pi) for c in corners]
                lo, hi = a0 + min(rel) - GRID_MARGIN_RAD, a0 + max(rel) + GRID_MARGIN_RAD
            self._grid = np.arange(lo, hi + 1e-9, SEARCH_STEP_RAD)
            self._grid_key = key
        return self._grid

    def plausible(self, angle: float, u0) -> bool:
        """Whether ``angle`` (rad), the robot-frame angle of a measured body -> probe vector,
        lies in the range that deflections within the hard stops give."""
        grid = self.vector_angles(u0)
        mid, half = 0.5 * (grid[0] + grid[-1]), 0.5 * (grid[-1] - grid[0])
        return abs(math.remainder(angle - mid, 2 * math.pi)) <= half + SEARCH_STEP_RAD

    def search(self, v: np.ndarray, b: np.ndarray, grid: np.ndarray) -> float | None:
        """The heading in ``grid`` (rad, (g,)) with the most dark-inside edge contrast,
        refined between grid points by a parabola through the best score and its
        neighbours; None if under 40 % of the samples show a clear edge there."""
        H, W = v.shape
        ct, st = np.cos(grid)[None, :, None], np.sin(grid)[None, :, None]
        rx, ry = self._search_rel[:, None, :, 0], self._search_rel[:, None, :, 1]
        mx = (b[0] + rx * ct - ry * st).astype(np.float32)  # (2, g, n)
        my = (b[1] - (rx * st + ry * ct)).astype(np.float32)
        g, n = mx.shape[1:]
        vals = cv2.remap(v, mx.reshape(2 * g, n), my.reshape(2 * g, n), cv2.INTER_LINEAR)
        vals = vals.reshape(2, g, n).astype(np.float32)
        inside = (mx >= 0) & (my >= 0) & (mx <= W - 1) & (my <= H - 1)
        valid = inside[0] & inside[1]
        c = np.where(valid, np.maximum(vals[0] - vals[1], 0.0), 0.0)
        score = c.sum(axis=1)
        k = int(np.argmax(score))
        if np.mean(c[k] > MIN_EDGE_CONTRAST) < 0.4:
            return None
        if 0 < k < g - 1:
            s0, s1, s2 = score[k - 1], score[k], score[k + 1]
            curv = s0 - 2 * s1 + s2
            if curv < 0:
                return float(grid[k] + 0.5 * (s0 - s2) / curv * (grid[1] - grid[0]))
        return float(grid[k])

    def refine(
        self, v: np.ndarray, b: np.ndarray, theta: float, passes: int = 3
    ) -> tuple[float | None, float]:
        """Robust edge fit from ``theta`` (see the module docstring): ``(theta, quality)``,
        quality the fraction of profiles kept, or ``(None, 0)``.

        Each pass re-samples the profiles at the new heading; the fit is linear in the
        heading error, so a pass leaves ~1 % of its correction: passes stop once the
        correction is below :data:`CONVERGED_RAD`."""
        H, W = v.shape
        rx, ry = self._fit_rel[..., 0], self._fit_rel[..., 1]
        frac = 0.0
        for _ in range(passes):
            c, s = math.cos(theta), math.sin(theta)
            mx = (b[0] + rx * c - ry * s).astype(np.float32)
            my = (b[1] - (rx * s + ry * c)).astype(np.float32)
            # a straight profile lies in the image iff both its ends do
            inb = (
                (np.minimum(mx[:, 0], mx[:, -1]) >= 0)
                & (np.minimum(my[:, 0], my[:, -1]) >= 0)
                & (np.maximum(mx[:, 0], mx[:, -1]) <= W - 1)
                & (np.maximum(my[:, 0], my[:, -1]) <= H - 1)
            )
            prof = cv2.remap(v, mx, my, cv2.INTER_LINEAR).astype(np.float32)
            fit = self._fit_edges(prof, inb)
            if fit is None:
                return None, 0.0
            delta, frac = fit
            theta += delta
            if abs(delta) < CONVERGED_RAD:
                break
        return theta, frac

    def _fit_edges(self, prof: np.ndarray, inb: np.ndarray) -> tuple[float, float] | None:
        """Heading correction (rad) from one pass's profiles (m, len(ss)) of all edges, and
        the fraction of profiles kept; None if fewer than two edges are usable.

        Per edge: background and silicon levels (75th percentile of the outer samples,
        median of the inner three), the mid level; per profile the sub-pixel crossing of
        it (see the module docstring for which profiles count); per edge a robust line fit
        of the outward offset against the position along the edge. All edges' profiles are
        handled in one set of array operations."""
        ss, n_out, eid, need = self._ss, self._n_out, self._eid, self._need
        n_e = len(self._spans)
        lev_e = np.full(n_e, np.nan)
        hi_e = np.full(n_e, np.nan)
        for e, sl in enumerate(self._spans):
            ok = inb[sl]
            if ok.sum() < need[e]:
                continue
            p = prof[sl][ok]
            bg, dark = quantile(p[:, :n_out], 0.75), quantile(p[:, -3:], 0.5)
            if bg - dark >= MIN_EDGE_CONTRAST:
                lev_e[e], hi_e[e] = 0.5 * (bg + dark), 0.5 * (bg + dark) + 0.25 * (bg - dark)
        lev, hi = lev_e[eid], hi_e[eid]  # NaN for unusable edges: every test below fails
        below = prof < lev[:, None]
        k = np.argmax(below, axis=1)  # first sample inside going inward
        r = np.arange(len(k))
        good = (
            inb
            & below[r, k]  # it does go dark
            & (k >= n_out)
            & np.all(prof[:, :n_out] > hi[:, None], axis=1)
            & (below.sum(axis=1) == len(ss) - k)  # and stays dark once inside
        )
        r, k, e = r[good], k[good], eid[good]
        a, c = prof[r, k - 1], prof[r, k]  # k >= n_out >= 1; a >= lev > c
        x = self._along[good]
        y = -(ss[k - 1] + (a - lev[good]) / (a - c) * (ss[1] - ss[0]))  # outward offset
        # start each edge's line at its median offset
        med = np.zeros(n_e)
        for j in range(n_e):
            yj = y[e == j]
            if yj.size:
                med[j] = quantile(yj, 0.5)
        keep = np.abs(y - med[e]) < 2.0
        slope = np.zeros(n_e)
        for _ in range(4):  # robust line fits, all edges at once: drop points > 0.75 px off
            x, y, e = x[keep], y[keep], e[keep]
            n = np.bincount(e, minlength=n_e).astype(float)
            sx, sy = np.bincount(e, x, n_e), np.bincount(e, y, n_e)
            sxx, sxy = np.bincount(e, x * x, n_e), np.bincount(e, x * y, n_e)
            nn = np.maximum(n, 1.0)
            var = sxx - sx * sx / nn
            slope = np.where(var > 0, (sxy - sx * sy / nn) / np.where(var > 0, var, 1.0), 0.0)
            icpt = (sy - slope * sx) / nn
            keep = np.abs(y - icpt[e] - slope[e] * x) < 0.75
            if keep.all():
                break
        # as in a sequential fit: the points dropped by the last fit do not count
        x, e = x[keep], e[keep]
        n = np.bincount(e, minlength=n_e).astype(float)
        sx, sxx = np.bincount(e, x, n_e), np.bincount(e, x * x, n_e)
        wts = sxx - sx * sx / np.maximum(n, 1.0)
        used = (n >= need) & (wts > 0)
        if used.sum() < 2:
            return None
        delta = float(np.sum((slope * self._signs * wts)[used]) / np.sum(wts[used]))
        return delta, float(n[used].sum() / len(eid))
