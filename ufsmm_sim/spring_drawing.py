"""The drawn spring: a rounded meander that bends with the probe's deflection (visual only;
issue 14, items 4-5).

The spring's physics is the probe's two calibrated slide joints (:mod:`ufsmm_sim.model`), and
its footprint in the film drag and the mass stays the calibrated two-beam outline
(:attr:`ufsmm_sim.geometry.RobotShape.spring`, 39 300 um^2; the drawn meander covers
38 300 um^2, 0.18 % of the robot's footprint less). This module says where the drawn
meander's pixels are for a deflection ``d = (dx, dy)`` (robot frame, m).

The rig's meander, measured
---------------------------
On the paper's Fig. 6c rig frame (``shared/reference/fig6-trackers-on-rig-frames.png``,
columns 2-129, rows 250-426; the robot's silhouette 78 px wide = W1 = 730 um, so
9.36 um per px) through the rig's pink class (:data:`ufsmm_sim.tracking.colours.RIG_FIG6_HSV`)
and on the paper's own spring mask (panel 1 of Fig. 6c) the meander is, per side of the stem,
**four legs** (runs along the robot's y) joined by **three rounded U-turns** (tops, bottom,
top, semicircular, outer radius ~6 px = 55 um), strokes 4-5 px (37-47 um, Fig. 2's
d1 = 45 um) wide, the legs at a **pitch of 8.8-9.3 px = 83-87 um = 0.115-0.12 W1**, the
meander 19-22 px = 180-205 um (0.25-0.28 W1) deep and 88 px = 824 um = 1.13 W1 across: it
reaches past the frame's sides (Fig. 6b shows the outer legs standing beside the frame).

The twin's meander (:func:`ufsmm_sim.geometry.spring_meander`)
-------------------------------------------------------------
The twin must keep its meander inside its spring window (the rails are its x hard stops)
and its layout (Table I's travel sets H1; the band in front of the probe base is l2 = 122 um
deep), with the inner leg 15 um clear of the probe disc. That leaves x3 = 225 um per side:
**three legs per side at a 90 um pitch** (0.123 W1; 45 um strokes, 45 um gaps; four legs
would leave 15 um gaps, which the x travel of every robot would close), joined by two
**half-elliptic U-turns** (semi-axes 45 x 38.5 um, apex at the front, then at the rear: the
band is shallower than the rig's, 122 against ~190 um), then a quarter-circle corner into
the arm along the band's front to the stem. Five U's across the robot against the rig's
seven, at the rig's pitch.

Deformation
-----------
* The outer leg (its flank up to where the strip leaves the 25 um margin along the rail that
  the trackers take as rigid) is bonded to the frame and never moves; the arm and its
  corner move rigidly with the probe (the disc lies 9 um behind the arm: a lag would cover
  it).
* U-turn ``k`` of ``n - 1`` carries the deflection from ``k / (n - 1)`` to
  ``(k + 1) / (n - 1)`` of ``d``: each point moves by ``w d`` with
  ``w = w_a + (w_b - w_a) (3 t^2 - 2 t^3)``, ``t`` its arc-length fraction along the turn
  (clamped-guided: the weight's slope vanishes at both ends, so the turns meet the bonded
  leg, each other and the corner with continuous tangents and the meander stays one
  continuous strip). Equal turns share the deflection equally.
* The strip keeps its width (a meander deforms by bending; its material hardly strains).
* Where the robots with an x travel of more than half the meander's width (4, 5, 7) crush
  the turns against the rail at full travel, the moving pieces lie along the rigid margin
  (pushed back inside it): the spring touching the frame is what Table I's range means.
* Each turn is drawn as straight pieces (:data:`ufsmm_sim.geometry.MEANDER_TURN_PIECES`)
  that reach past their joints by the mitre of the joint's turn, so the outline has no
  gaps; at rest it lies within 0.2 um of the ideal rounded outline.

The spring is drawn :data:`SPRING_LIFT_M` above the silicon (and below the fiducials' top),
so where the probe base passes under the turns at +y it never covers them; nothing of the
meander reaches the probe disc or its fiducial.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ufsmm_sim.geometry import Box, SpringMeander

__all__ = [
    "JOINT_OVERLAP_M",
    "MAX_MITRE_TURN_RAD",
    "SPRING_LIFT_M",
    "TOP_FACES",
    "SpringDrawing",
    "box_corners",
    "box_mesh",
    "spring_drawing",
]

SPRING_LIFT_M = 0.5e-6
"""Height of the drawn spring above the silicon's top: over the probe base, under the
fiducials (2 um thick). The depth buffer resolves ~10 nm at the model's depth range."""

JOINT_OVERLAP_M = 0.1e-6
"""Extra length each piece reaches past a joint beyond the mitre (no hairline gap)."""

MAX_MITRE_TURN_RAD = math.pi / 2
"""Largest joint turn whose wedge a mitre closes fully. At rest the pieces turn by at most
~12 degrees; only a turn crushed at the full x travel of the softest robots folds sharper,
where a longer mitre would reach past the folded strip (a half-width at most)."""


@dataclass(frozen=True)
class _Chain:
    """One side's bending strokes as one polyline between its two rigid pieces."""

    nodes: np.ndarray  # (m, 2) rest centreline, m
    weights: np.ndarray  # (m,) fraction of the deflection each node moves by
    dir_in: np.ndarray  # (2,) direction of the bonded leg where the chain leaves it
    dir_out: np.ndarray  # (2,) direction of the arm where the chain enters it
    x_max: float  # |x| of the bonded leg's centreline: no turn node goes past it
    x_max_signed: float  # the same with the side's sign
    bends: np.ndarray  # (m - 1,) bool: the piece moves with the deflection (not bonded)
    moving: np.ndarray  # (m - 1,) bool: the piece bends (neither bonded nor probe-borne)
    rigid: np.ndarray  # (m - 1,) bool: the piece moves rigidly with the probe
    rail_margin: float  # only bonded pieces enter this strip along the rail, m


@dataclass(frozen=True)
class SpringDrawing:
    """One robot's drawn meander split by how each piece moves (robot frame, SI).

    Attributes
    ----------
    fixed : tuple of Box
        Pieces bonded to the frame (the outer legs and the outer turns' bonded flanks), at
        rest, each turned about z by ``fixed_angles``.
    fixed_angles : tuple of float
        Rotation of each fixed piece about z from the robot's x axis, rad.
    probe : tuple of Box
        Pieces that move rigidly with the probe (the inner corners and the arms), at rest,
        turned by ``probe_angles``; :meth:`corners` moves them by the deflection.
    probe_angles : tuple of float
    driven_names : tuple of str
        Names of the bending pieces (per side the U-turns' pieces), in :meth:`driven`'s order.
    driven_rest : tuple of Box
        Those pieces at zero deflection, each turned about z by the matching
        ``driven_rest_angles``.
    driven_rest_angles : tuple of float
        Rotation of each rest piece about z from the robot's x axis, rad.
    z : (float, float)
        Centre height and half-thickness of every drawn piece, m.
    half_width : float
        Half-width of every drawn piece (d1 / 2), m.
    """

    fixed: tuple[Box, ...]
    fixed_angles: tuple[float, ...]
    probe: tuple[Box, ...]
    probe_angles: tuple[float, ...]
    driven_names: tuple[str, ...]
    driven_rest: tuple[Box, ...]
    driven_rest_angles: tuple[float, ...]
    z: tuple[float, float]
    half_width: float
    _chains: tuple[_Chain, ...]

    def driven(self, deflection_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The driven pieces at deflection ``(dx, dy)`` m, robot frame.

        Returns
        -------
        centres : ndarray, shape (n, 2)
            Box centres, m.
        angles : ndarray, shape (n,)
            Rotation of each box about z from the robot's x axis, rad.
        half : ndarray, shape (n, 2)
            Half-length (along its rotated x) and half-width, m.
        """
        d = np.asarray([float(v) for v in deflection_m], dtype=float)
        cs, an, hs = [], [], []
        for c in self._chains:
            mid, ang, half = _chain_pieces(c, d, self.half_width)
            cs.append(mid[c.moving])
            an.append(ang[c.moving])
            hs.append(half[c.moving])
        return np.concatenate(cs), np.concatenate(an), np.concatenate(hs)

    @property
    def n_pieces(self) -> int:
        """Every drawn piece: bonded, probe-borne and bending."""
        return len(self.fixed) + len(self.probe) + len(self.driven_names)

    @cached_property
    def _rigid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centres (k, 2), angles (k,), half sizes (k, 2) of the bonded then the probe-borne
        pieces at rest, and which are probe-borne (k,)."""
        boxes = (*self.fixed, *self.probe)
        cen = np.array([b.centre[:2] for b in boxes], dtype=float).reshape(-1, 2)
        half = np.array([b.half[:2] for b in boxes], dtype=float).reshape(-1, 2)
        ang = np.array((*self.fixed_angles, *self.probe_angles), dtype=float)
        on_probe = np.r_[np.zeros(len(self.fixed), bool), np.ones(len(self.probe), bool)]
        return cen, ang, half, on_probe

    def corners(self, deflection_m) -> np.ndarray:
        """Outline of every drawn piece at deflection ``(dx, dy)`` m, robot frame: the bonded
        pieces at rest, the probe-borne ones moved by the deflection, then the bending ones
        (:meth:`driven`), each counter-clockwise; shape (:attr:`n_pieces`, 4, 2), m."""
        d = np.asarray([float(v) for v in deflection_m], dtype=float)
        cen, ang, half, on_probe = self._rigid
        dc, da, dh = self.driven(d)
        return box_corners(
            np.concatenate([cen + on_probe[:, None] * d, dc]),
            np.concatenate([ang, da]),
            np.concatenate([half, dh]),
        )

    def vertices(self, deflection_m) -> np.ndarray:
        """The drawn spring as one mesh at deflection ``(dx, dy)``: :func:`box_mesh`'s
        vertices of :meth:`corners` at the pieces' top, (4 :attr:`n_pieces`, 3), m, robot
        frame; its faces are :func:`box_mesh`'s for :attr:`n_pieces` pieces."""
        return box_mesh(self.corners(deflection_m), self.z[0] + self.z[1])[0]


#: the two triangles of a box's top face whose corners 0-3 run counter-clockwise seen from +z
#: (the camera looks straight down through an orthographic projection: a box's sides are
#: edge-on and its bottom hidden, so its top face draws exactly its pixels)
TOP_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def box_corners(centres: np.ndarray, angles: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Corners of boxes in the plane, counter-clockwise, (n, 4, 2).

    Parameters
    ----------
    centres : ndarray, shape (n, 2)
    angles : ndarray, shape (n,)
        Rotation of each box about its centre from the x axis, rad.
    half : ndarray, shape (n, 2)
        Half-length along the rotated x and half-width.
    """
    unit = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    local = unit[None, :, :] * np.asarray(half, dtype=float)[:, None, :]
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    out = np.empty_like(local)
    out[..., 0] = c * local[..., 0] - s * local[..., 1]
    out[..., 1] = s * local[..., 0] + c * local[..., 1]
    return out + np.asarray(centres, dtype=float)[:, None, :]


def box_mesh(corners: np.ndarray, z_top: float):
    """The top faces of boxes of outlines ``corners`` (n, 4, 2), counter-clockwise, at height
    ``z_top``, as one mesh.

    Returns
    -------
    vertices : ndarray, shape (4 n, 3)
    faces : ndarray, shape (2 n, 3), int32
        :data:`TOP_FACES` of each box (normals +z).
    """
    corners = np.asarray(corners, dtype=float)
    n = len(corners)
    v = np.empty((n, 4, 3))
    v[..., :2] = corners
    v[..., 2] = z_top
    faces = (TOP_FACES[None, :, :] + 4 * np.arange(n, dtype=np.int32)[:, None, None]).reshape(-1, 3)
    return v.reshape(-1, 3), faces


def _chain_pieces(c: _Chain, d: np.ndarray, hw: float):
    """Every piece of one side's chain (bonded, bending and probe-borne) at deflection ``d``:
    centres (m, 2), angles (m,), half sizes (m, 2)."""
    nodes = c.nodes + c.weights[:, None] * d
    # a turn pressed against the bonded leg lies along it (never past the rail)
    nodes[:, 0] = np.clip(nodes[:, 0], -c.x_max, c.x_max)
    seg = np.diff(nodes, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    u = seg / length[:, None]
    # each piece reaches past its joints far enough to close the wedge on the outer side of
    # the turn there: half-width x tan(half the turn) between two pieces of the chain (both
    # reach), half-width x tan(turn) against the straight leg or arm (only the chain's piece
    # reaches); the leg's and the arm's ends lie at the joints
    turn = np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1.0, 1.0))
    ext0 = np.zeros(len(seg))
    ext1 = np.zeros(len(seg))
    inner = hw * np.tan(np.minimum(turn, MAX_MITRE_TURN_RAD) / 2) + JOINT_OVERLAP_M
    ext1[:-1], ext0[1:] = inner, inner
    ext0[0] = hw * _tan_turn(c.dir_in, u[0]) + JOINT_OVERLAP_M
    ext1[-1] = hw * _tan_turn(u[-1], c.dir_out) + JOINT_OVERLAP_M
    half_len = length / 2 + (ext0 + ext1) / 2
    mid = (nodes[:-1] + nodes[1:]) / 2 + ((ext1 - ext0) / 2)[:, None] * u
    # a piece pressed against the rail lies along its face: the corners' reach past the
    # bonded leg's outer edge (mitres of a turn folded against it, corners of a chord) moves
    # the piece back inside the window, a moving piece outside the rail's rigid margin
    reach = np.abs(mid[:, 0]) + np.abs(u[:, 0]) * half_len + np.abs(u[:, 1]) * hw
    side = np.sign(c.x_max_signed)
    limit = np.where(c.bends, c.x_max + hw - c.rail_margin, c.x_max + hw)
    mid[:, 0] -= side * np.maximum(reach - limit, 0.0) * (side * mid[:, 0] > 0)
    return mid, np.arctan2(u[:, 1], u[:, 0]), np.c_[half_len, np.full(len(seg), hw)]


def _tan_turn(u: np.ndarray, v: np.ndarray) -> float:
    """tan of the angle between unit vectors ``u`` and ``v``, the angle capped at
    :data:`MAX_MITRE_TURN_RAD` / 2."""
    ang = math.acos(max(-1.0, min(1.0, float(u @ v))))
    return math.tan(min(ang, MAX_MITRE_TURN_RAD / 2))


def spring_drawing(meander: SpringMeander) -> SpringDrawing:
    """Split a :class:`~ufsmm_sim.geometry.SpringMeander`
    (:attr:`~ufsmm_sim.geometry.RobotShape.spring_meander`) into a :class:`SpringDrawing`."""
    hw = meander.half_width
    t = meander.thickness
    z = (t / 2 + SPRING_LIFT_M, t / 2)
    fixed: list[tuple[Box, float]] = []
    probe: list[tuple[Box, float]] = []
    chains: list[_Chain] = []
    names: list[str] = []
    for strokes in meander.sides:
        roles = [s.role for s in strokes]
        if roles[0] != "fixed" or roles[-1] != "probe" or set(roles[1:-1]) != {"turn"}:
            raise ValueError(
                f"a drawn meander side runs fixed, turns..., probe; got {roles} (ufsmm_sim.geometry)"
            )
        nodes, weights, piece_names = [], [], []
        for s in strokes[1:-1]:
            p = np.asarray(s.nodes, dtype=float)
            arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
            tt = arc / arc[-1]
            w0, w1 = s.weights
            # clamped-guided: the weight changes as 3 t^2 - 2 t^3 along the turn's arc, so the
            # turn meets the leg and the arm with their tangents (no kink at either end)
            w = w0 + (w1 - w0) * (3 * tt**2 - 2 * tt**3)
            start = 0 if not nodes else 1
            nodes.append(p[start:])
            weights.append(w[start:])
            piece_names += [f"{s.name}_{k}" for k in range(len(p) - 1)]
        leg, arm = strokes[0].nodes, strokes[-1].nodes
        ws = np.concatenate(weights)
        bends = (ws[:-1] > 0) | (ws[1:] > 0)
        rigid = (ws[:-1] == 1) & (ws[1:] == 1)
        chain = _Chain(
            nodes=np.concatenate(nodes),
            weights=ws,
            dir_in=_unit(leg[-1] - leg[0]),
            dir_out=_unit(arm[-1] - arm[0]),
            x_max=float(abs(leg[0][0])),
            x_max_signed=float(leg[0][0]),
            bends=bends,
            moving=bends & ~rigid,
            rigid=rigid,
            rail_margin=meander.rail_margin,
        )
        chains.append(chain)
        # the chain's bonded and probe-borne pieces are drawn once, where they lie at rest
        mid, ang, half = _chain_pieces(chain, np.zeros(2), hw)
        for k in range(len(ang)):
            if chain.moving[k]:
                continue
            box = Box(
                piece_names[k],
                (float(mid[k, 0]), float(mid[k, 1]), z[0]),
                (float(half[k, 0]), float(half[k, 1]), z[1]),
            )
            (probe if chain.rigid[k] else fixed).append((box, float(ang[k])))
        names += [n for n, mv in zip(piece_names, chain.moving, strict=True) if mv]
        fixed.append((_straight_box(strokes[0], hw, z), 0.0))
        probe.append((_straight_box(strokes[-1], hw, z), 0.0))
    drawing = SpringDrawing(
        fixed=tuple(b for b, _ in fixed),
        fixed_angles=tuple(a for _, a in fixed),
        probe=tuple(b for b, _ in probe),
        probe_angles=tuple(a for _, a in probe),
        driven_names=tuple(names),
        driven_rest=(),
        driven_rest_angles=(),
        z=z,
        half_width=hw,
        _chains=tuple(chains),
    )
    cen, ang, half = drawing.driven((0.0, 0.0))
    rest = tuple(
        Box(n, (float(c[0]), float(c[1]), z[0]), (float(h[0]), float(h[1]), z[1]))
        for n, c, h in zip(names, cen, half, strict=True)
    )
    return dataclasses.replace(
        drawing, driven_rest=rest, driven_rest_angles=tuple(float(a) for a in ang)
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=float) / float(np.hypot(*v))


def _straight_box(stroke, hw: float, z: tuple[float, float]) -> Box:
    """The axis-aligned box of a straight two-node stroke (a leg along y or an arm along x)."""
    (x0, y0), (x1, y1) = stroke.nodes
    if not (math.isclose(x0, x1, abs_tol=1e-12) or math.isclose(y0, y1, abs_tol=1e-12)):
        raise ValueError(f"{stroke.name}: a rigid stroke must run along x or y")
    hx = abs(x1 - x0) / 2 if math.isclose(y0, y1, abs_tol=1e-12) else hw
    hy = abs(y1 - y0) / 2 if math.isclose(x0, x1, abs_tol=1e-12) else hw
    return Box(stroke.name, ((x0 + x1) / 2, (y0 + y1) / 2, z[0]), (hx, hy, z[1]))
