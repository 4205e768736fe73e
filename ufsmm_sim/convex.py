"""Planar convex polygons: hulls, overlap with a margin, Minkowski sums, offsets, areas.

The pure geometry the planner (:mod:`ufsmm_sim.control.planner`), the scenario checks
(:mod:`ufsmm_sim.scenario_checks`) and the layout generator (:mod:`ufsmm_sim.layouts`) share.
A polygon is an ``(k, 2)`` float array of vertices in counter-clockwise order, any length
unit (SI metres everywhere in this package). Only numpy.

Overlap uses the separating-axis theorem: two convex polygons are disjoint exactly when the
projections on one of their edge normals are disjoint. With a ``margin`` the test asks for a
gap of at least ``margin`` along some edge normal; that is conservative (it can report two
polygons whose corners are ``margin``..``margin * sqrt(2)`` apart as overlapping), never the
other way round.
"""

from __future__ import annotations

import math

import numpy as np


def hull(points) -> np.ndarray:
    """Convex hull, counter-clockwise, no repeated or collinear vertices (monotone chain).

    Parameters
    ----------
    points : array_like, shape (n, 2)

    Returns
    -------
    ndarray, shape (k, 2)
    """
    p = np.unique(np.asarray(points, dtype=float).reshape(-1, 2), axis=0)
    if len(p) < 3:
        return p
    p = p[np.lexsort((p[:, 1], p[:, 0]))]

    def half(pts):
        out: list[np.ndarray] = []
        for q in pts:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                if (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) > 0:
                    break
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def area(poly) -> float:
    """Signed area (counter-clockwise positive) of a simple polygon, shape (k, 2)."""
    x, y = np.asarray(poly, dtype=float).T
    return float(0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def centroid(poly) -> np.ndarray:
    """Area centroid (2,) of a simple polygon (convex or not), shape (k, 2)."""
    v = np.asarray(poly, dtype=float)
    x, y = v.T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([np.sum((x + x1) * c), np.sum((y + y1) * c)]) / (6 * a)


def is_convex(poly) -> bool:
    """Whether the vertices form a strictly convex polygon (either orientation)."""
    v = np.asarray(poly, dtype=float)
    if v.ndim != 2 or len(v) < 3:
        return False
    e1, e2 = np.roll(v, -1, 0) - v, np.roll(v, -2, 0) - np.roll(v, -1, 0)
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def ccw(poly) -> np.ndarray:
    """The polygon's vertices in counter-clockwise order."""
    v = np.asarray(poly, dtype=float)
    return v if area(v) >= 0 else v[::-1].copy()


def transform(poly, pose) -> np.ndarray:
    """Polygon (k, 2) in a body frame -> dish frame at ``pose = (x, y, theta)``."""
    x, y, th = (float(t) for t in pose[:3])
    c, s = math.cos(th), math.sin(th)
    v = np.asarray(poly, dtype=float)
    return np.stack([x + c * v[:, 0] - s * v[:, 1], y + s * v[:, 0] + c * v[:, 1]], 1)


def normals(poly) -> np.ndarray:
    """Outward unit edge normals (k, 2) of a counter-clockwise polygon."""
    v = np.asarray(poly, dtype=float)
    e = np.roll(v, -1, 0) - v
    n = np.stack([e[:, 1], -e[:, 0]], 1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def separation(a, b) -> float:
    """Largest gap between the projections of convex polygons ``a`` and ``b`` over their
    edge normals (> 0: disjoint, with at least that gap along some axis; <= 0: overlapping,
    minus the smallest penetration along an edge normal)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    axes = np.concatenate([normals(a), normals(b)])
    pa, pb = a @ axes.T, b @ axes.T
    gap = np.maximum(pb.min(0) - pa.max(0), pa.min(0) - pb.max(0))
    return float(gap.max())


def overlap(a, b, margin: float = 0.0) -> bool:
    """Whether convex polygons ``a`` and ``b`` come closer than ``margin`` (conservative; see
    the module docstring). ``margin = 0``: touching counts as not overlapping."""
    return separation(a, b) < margin


def bounding_circle(poly) -> tuple[np.ndarray, float]:
    """A circle (centre (2,), radius) containing the polygon: its vertex mean and the
    largest vertex distance from it (a quick pre-filter for :func:`overlap`)."""
    v = np.asarray(poly, dtype=float)
    c = v.mean(0)
    return c, float(np.max(np.hypot(*(v - c).T)))


def minkowski_sum(a, b) -> np.ndarray:
    """``a (+) b`` of two convex polygons: the hull of all vertex sums."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return hull((a[:, None, :] + b[None, :, :]).reshape(-1, 2))


def grow(poly, d: float) -> np.ndarray:
    """A convex polygon offset outward by ``d`` (each edge moved out by ``d``, corners
    mitred: a superset of the exact rounded offset, never a subset). ``d`` may be negative
    (shrink) while the polygon stays non-degenerate."""
    v = ccw(poly)
    if d == 0:
        return v.copy()
    n = normals(v)
    n_prev = np.roll(n, 1, 0)
    bis = n + n_prev
    # the vertex between edges with normals n_prev and n moves along their bisector by
    # d / cos(half angle), which keeps both edges at distance d
    cos_half = np.sqrt(np.clip((1 + np.sum(n * n_prev, 1)) / 2, 1e-6, 1))
    bis = bis / np.linalg.norm(bis, axis=1, keepdims=True)
    return v + bis * (d / cos_half)[:, None]


def contains(poly, points, margin: float = 0.0) -> np.ndarray:
    """Which ``points`` (n, 2) lie inside the convex polygon grown by ``margin`` (edges moved
    out by ``margin``), bool (n,)."""
    v = ccw(poly)
    n = normals(v)
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    d = p @ n.T - np.sum(v * n, 1)
    return np.all(d <= margin, axis=1)


def point_distance(poly, p) -> float:
    """Distance from point ``p`` to a convex polygon (0 inside)."""
    v = ccw(poly)
    p = np.asarray(p, dtype=float)
    if contains(v, p[None])[0]:
        return 0.0
    a, b = v, np.roll(v, -1, 0)
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, 1) / np.sum(ab * ab, 1), 0, 1)
    q = a + t[:, None] * ab
    return float(np.min(np.hypot(*(p - q).T)))


def segment_hits(poly, a, b, margin: float = 0.0) -> bool:
    """Whether the segment ``a``-``b`` comes within ``margin`` of the convex polygon
    (conservative like :func:`overlap`)."""
    seg = np.array([a, b], dtype=float)
    return overlap(poly, seg, margin) if np.ptp(seg, 0).any() else point_distance(poly, a) < margin


def convex_pieces(poly) -> list[np.ndarray]:
    """Split a simple polygon (convex or not, either orientation) into convex pieces:
    ear-clipping triangulation, then adjacent pieces merged while the union stays convex
    (Hertel-Mehlhorn; at most four times the optimal count, two for an L).

    Returns
    -------
    list of ndarray, each (k, 2), counter-clockwise
    """
    v = ccw(poly)
    if is_convex(v):
        return [v]
    idx = list(range(len(v)))
    tris: list[list[int]] = []

    def cross(o, a, b) -> float:
        return (v[a][0] - v[o][0]) * (v[b][1] - v[o][1]) - (v[a][1] - v[o][1]) * (v[b][0] - v[o][0])

    guard = 0
    while len(idx) > 3:
        guard += 1
        if guard > 10 * len(v) ** 2:
            raise ValueError("polygon is not simple (ear clipping did not terminate)")
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            if cross(i0, i1, i2) <= 0:
                continue
            tri = v[[i0, i1, i2]]
            others = [j for j in idx if j not in (i0, i1, i2)]
            if others and np.any(contains(tri, v[others], margin=-1e-15)):
                continue
            tris.append([i0, i1, i2])
            idx.pop(k)
            break
        else:
            raise ValueError("polygon is not simple (no ear found)")
    tris.append(idx)
    pieces = [list(t) for t in tris]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                u = _merge(pieces[i], pieces[j])
                if u is not None and is_convex(v[u]):
                    pieces[i] = u
                    pieces.pop(j)
                    merged = True
                    break
            if merged:
                break
    return [ccw(v[p]) for p in pieces]


def _merge(p: list[int], q: list[int]) -> list[int] | None:
    """Vertex-index cycles ``p`` and ``q`` (both CCW) sharing one edge -> their union cycle."""
    for a in range(len(p)):
        i, j = p[a], p[(a + 1) % len(p)]
        for b in range(len(q)):
            if q[b] == j and q[(b + 1) % len(q)] == i:
                # walk p from j round to i, then q from i round to j (excluding shared ends)
                out = [p[(a + 1 + k) % len(p)] for k in range(len(p))]
                rest = [q[(b + 2 + k) % len(q)] for k in range(len(q) - 2)]
                return out + rest
    return None
