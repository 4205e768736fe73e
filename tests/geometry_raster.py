"""An independent footprint of a robot: a fine raster of its outline (test helper).

The outline is rebuilt here from the laid-out dimensions (:class:`ufsmm_sim.catalog.
RobotGeometry`: rear plate, rails, probe base, stem, end effector, disc) with plain
point-in-rectangle and point-in-circle tests; only the drawn spring meander is taken from
:func:`ufsmm_sim.geometry.robot_shape` (it is a drawing, not a derived quantity). Nothing of
the polygon union or of its moment formulas is used, so the raster checks both.

Error bound: sampling pixel centres on a grid of pitch ``p`` misclassifies at most a strip of
half a pixel along the outline, so ``|dA| <= P p / 2`` for an outline of perimeter ``P``.
"""

from __future__ import annotations

import numpy as np

from ufsmm_sim.geometry import robot_shape


def outline_rects(robot) -> tuple[list[tuple[float, float, float, float]], tuple]:
    """Rectangles ``(x0, x1, y0, y1)`` and the disc ``(x, y, r)`` of the robot's footprint,
    robot frame, m."""
    g = robot.geometry
    w2, xi = g.width / 2, g.width / 2 - g.rail_width
    rects = [
        (-w2, w2, g.rear_plate_y[0], g.rear_plate_y[1]),
        (-w2, -xi, g.rails_y[0], g.rails_y[1]),
        (xi, w2, g.rails_y[0], g.rails_y[1]),
        (
            -g.probe_base_half_width,
            g.probe_base_half_width,
            g.probe_base_y,
            g.probe_base_y + g.probe_base_height,
        ),
        (
            -g.probe_stem_width / 2,
            g.probe_stem_width / 2,
            g.probe_base_y + g.probe_base_height,
            g.probe_front_y - g.probe_depth,
        ),
    ]
    eff = g.end_effectors[robot.end_effector]
    hw, f, dp = float(eff["width_um"]) / 2, g.probe_front_y, g.probe_depth
    if eff["kind"] == "bar":
        rects.append((-hw, hw, f - dp, f))
    else:
        bar, prong, notch = 0.4 * dp, float(eff["prong_um"]), float(eff["notch_um"])
        rects.append((-hw, hw, f - dp, f - dp + bar))
        rects.append((-notch / 2 - prong, -notch / 2, f - dp + bar, f))
        rects.append((notch / 2, notch / 2 + prong, f - dp + bar, f))
    for b in robot_shape(robot).spring:
        (cx, cy, _), (hx, hy, _) = b.centre, b.half
        rects.append((cx - hx, cx + hx, cy - hy, cy + hy))
    disc = (g.probe_fiducial[0], g.probe_fiducial[1], g.probe_disc_diameter / 2)
    return rects, disc


def raster_moments(robot, pitch_m: float = 0.5e-6) -> tuple[float, np.ndarray, float, float]:
    """Area (m^2), centroid (2,), polar moment about the centroid (m^4) of the footprint by
    sampling pixel centres, and the area error bound ``P p / 2`` (m^2)."""
    rects, (dx, dy, dr) = outline_rects(robot)
    x0 = min(r[0] for r in rects) - 2 * pitch_m
    x1 = max(r[1] for r in rects) + 2 * pitch_m
    y0 = min(r[2] for r in rects) - 2 * pitch_m
    y1 = max(r[3] for r in rects) + 2 * pitch_m
    xs = np.arange(x0 + pitch_m / 2, x1, pitch_m)
    ys = np.arange(y0 + pitch_m / 2, y1, pitch_m)
    area = sx = sy = sxx = syy = 0.0
    cell = pitch_m * pitch_m
    for ys_chunk in np.array_split(ys, max(1, len(ys) // 256)):
        yy, xx = np.meshgrid(ys_chunk, xs, indexing="ij")
        inside = (xx - dx) ** 2 + (yy - dy) ** 2 <= dr * dr
        for a, b, c, d in rects:
            inside |= (xx >= a) & (xx <= b) & (yy >= c) & (yy <= d)
        px, py = xx[inside], yy[inside]
        area += px.size * cell
        sx, sy = sx + px.sum() * cell, sy + py.sum() * cell
        sxx, syy = sxx + (px * px).sum() * cell, syy + (py * py).sum() * cell
    cen = np.array([sx / area, sy / area])
    j = sxx + syy - area * float(cen @ cen)
    # perimeter bound: every rectangle's and the disc's own perimeter (overlaps only shorten it)
    perim = sum(2 * ((b - a) + (d - c)) for a, b, c, d in rects) + 2 * np.pi * dr
    return area, cen, j, perim * pitch_m / 2
