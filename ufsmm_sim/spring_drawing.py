"""The drawn spring that bends with the probe's deflection (visual only; issue 14, item 4).

The spring's physics is the probe's two calibrated slide joints (:mod:`ufsmm_sim.model`);
this module only says where the meander's pixels are for a deflection ``d = (dx, dy)``
(robot frame, m). Topology (:func:`ufsmm_sim.geometry._spring_boxes`): on each side the
outermost beam lies flush against the rail (its whole length bonded to the frame: it never
moves), the innermost beam is joined at its front end by the arm to the probe stem, and
connectors alternately at the rear and the front join neighbouring beams.

Deformation
-----------
* The inner beam and the arm move rigidly with the probe. In this layout the probe disc
  sits 15 um from the inner beam and the base's front 13 um behind its rear end, so any
  lag of the inner beam behind the probe would put the disc or the base over the spring
  (the rigid drawing's fault: a deflected base covered up to a fifth of its pixels).
* Beam ``i`` between them translates by ``w_i d``, ``w_i`` the fraction of the connectors'
  length between it and the outer beam (1 for the inner beam, 0 for the outer one).
* A connector (a beam along x from ``w_a`` to ``w_b``) carries the difference: along x it
  stretches uniformly (axial strain, ``u_x = dx (w_a + (w_b - w_a) t)``), along y it bends as
  a beam clamped at both ends with parallel end tangents (clamped-guided,
  ``u_y = dy (w_a + (w_b - w_a) (3 t^2 - 2 t^3))``), so it meets both beams square and the
  meander stays continuous. It is drawn as :data:`CONNECTOR_SEGMENTS` straight pieces along
  that curve; a piece stretched by ``lambda`` narrows by ``lambda^-1/2`` (PDMS is
  incompressible: uniaxial stretch thins width and thickness alike), so the top-view area of
  a connector grows as ``lambda^1/2`` and is kept under x deflection to second order (one
  side stretches as much as the other shortens).

The spring is drawn :data:`SPRING_LIFT_M` above the silicon (and below the fiducials' top),
so where the probe base passes under the stretched connectors at +y it never covers them;
nothing of the meander reaches the probe disc or its fiducial (they move together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.geometry import Box

__all__ = [
    "CONNECTOR_SEGMENTS",
    "SPRING_LIFT_M",
    "SpringDrawing",
    "spring_drawing",
]

CONNECTOR_SEGMENTS = 8
"""Straight pieces per drawn connector (the bent curve's chord error at the full y range of
Table I, 225 um over a 180 um connector, is ~1.5 um, a quarter pixel)."""

SPRING_LIFT_M = 0.5e-6
"""Height of the drawn spring above the silicon's top: over the probe base, under the
fiducials (2 um thick). The depth buffer resolves ~10 nm at the model's depth range."""


@dataclass(frozen=True)
class _Connector:
    outer: tuple[float, float]  # rest centreline end at the beam nearer the frame, m
    inner: tuple[float, float]  # rest centreline end at the beam nearer the probe, m
    w_outer: float  # deflection weights of those two ends
    w_inner: float
    half_width: float


@dataclass(frozen=True)
class SpringDrawing:
    """One robot's drawn meander split by how each piece moves (robot frame, SI).

    Attributes
    ----------
    fixed : tuple of Box
        Pieces bonded to the frame (the outer beams): drawn on the robot body.
    probe : tuple of Box
        Pieces that move rigidly with the probe (inner beams and arms): drawn on the probe
        body, so MuJoCo carries them.
    driven_names : tuple of str
        Names of the visual geoms :meth:`driven` places each frame, in its order: the
        connector pieces (:data:`CONNECTOR_SEGMENTS` per connector), then the beams between
        the inner and the outer beam.
    driven_rest : tuple of Box
        Those geoms at zero deflection (what the model is built with).
    z : (float, float)
        Centre height and half-thickness of every drawn piece, m.
    """

    fixed: tuple[Box, ...]
    probe: tuple[Box, ...]
    driven_names: tuple[str, ...]
    driven_rest: tuple[Box, ...]
    z: tuple[float, float]
    _connectors: tuple[_Connector, ...]
    _middle: tuple[tuple[Box, float], ...]  # (rest box, weight) of in-between beams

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
        dx, dy = (float(v) for v in deflection_m)
        k = CONNECTOR_SEGMENTS
        t = np.linspace(0.0, 1.0, k + 1)
        bend = 3 * t**2 - 2 * t**3
        cs, an, hs = [], [], []
        for c in self._connectors:
            a, b = np.asarray(c.outer), np.asarray(c.inner)
            dw = c.w_inner - c.w_outer
            nodes = a + t[:, None] * (b - a)
            nodes[:, 0] += dx * (c.w_outer + dw * t)
            nodes[:, 1] += dy * (c.w_outer + dw * bend)
            seg = np.diff(nodes, axis=0)
            length = np.hypot(seg[:, 0], seg[:, 1])
            ang = np.arctan2(seg[:, 1], seg[:, 0])
            stretch = length / (np.hypot(*(b - a)) / k)
            hw = c.half_width / np.sqrt(stretch)
            # overlap at inner joints, to close the wedge between two pieces meeting at an
            # angle (half-width x tan(half the turn)); the ends stop at the beams' centre lines
            turn = np.abs(np.remainder(np.diff(ang) + math.pi, 2 * math.pi) - math.pi)
            ext = np.zeros(k + 1)
            ext[1:-1] = hw[:-1].clip(min=hw[1:]) * np.tan(turn / 2) + 0.1e-6
            half_len = length / 2 + (ext[:-1] + ext[1:]) / 2
            mid = (nodes[:-1] + nodes[1:]) / 2 + (ext[1:] - ext[:-1])[:, None] / 2 * (
                seg / length[:, None]
            )
            cs.append(mid)
            an.append(ang)
            hs.append(np.c_[half_len, hw])
        for box, w in self._middle:
            cs.append(np.array([[box.centre[0] + w * dx, box.centre[1] + w * dy]]))
            an.append(np.zeros(1))
            hs.append(np.array([[box.half[0], box.half[1]]]))
        if not cs:
            return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
        return np.concatenate(cs), np.concatenate(an), np.concatenate(hs)


def spring_drawing(spring: tuple[Box, ...]) -> SpringDrawing:
    """Split :attr:`~ufsmm_sim.geometry.RobotShape.spring` (its boxes, named
    ``spring_{side}{i}`` for beam ``i`` from the inside, ``spring_{side}c{i}`` for the
    connector between beams ``i`` and ``i + 1``, ``spring_{side}arm``) into a
    :class:`SpringDrawing`."""
    by_name = {b.name: b for b in spring}
    t = max(b.half[2] for b in spring) * 2
    z = (t / 2 + SPRING_LIFT_M, t / 2)
    fixed: list[Box] = []
    probe: list[Box] = []
    conns: list[_Connector] = []
    middle: list[tuple[Box, float]] = []
    names: list[str] = []
    rest: list[Box] = []
    for side in ("l", "r"):
        beams = []
        while f"spring_{side}{len(beams)}" in by_name:
            beams.append(by_name[f"spring_{side}{len(beams)}"])
        if not beams or f"spring_{side}arm" not in by_name:
            raise ValueError(f"spring boxes lack the {side!r} side's beams or arm")
        cons = [by_name[f"spring_{side}c{i}"] for i in range(len(beams) - 1)]
        # weight of beam i: fraction of the connector length between it and the outer beam
        lengths = np.array([2 * c.half[0] for c in cons])
        total = lengths.sum()
        w = [float(lengths[i:].sum() / total) if total > 0 else 1.0 for i in range(len(beams))]
        w[0], w[-1] = 1.0, 0.0
        probe.append(by_name[f"spring_{side}arm"])
        probe.append(beams[0])
        if len(beams) > 1:
            fixed.append(beams[-1])
        for i, c in enumerate(cons):
            xa, xb = beams[i + 1].centre[0], beams[i].centre[0]
            yy = c.centre[1]
            conns.append(_Connector((xa, yy), (xb, yy), w[i + 1], w[i], c.half[1]))
            for k in range(CONNECTOR_SEGMENTS):
                names.append(f"{c.name}_{k}")
        for i in range(1, len(beams) - 1):
            middle.append((beams[i], w[i]))
    drawing = SpringDrawing(
        fixed=tuple(_lift(b, z) for b in fixed),
        probe=tuple(_lift(b, z) for b in probe),
        driven_names=(),
        driven_rest=(),
        z=z,
        _connectors=tuple(conns),
        _middle=tuple(middle),
    )
    names += [b.name for b, _ in middle]
    cen, ang, half = drawing.driven((0.0, 0.0))
    for n, c, h in zip(names, cen, half, strict=True):
        rest.append(Box(n, (float(c[0]), float(c[1]), z[0]), (float(h[0]), float(h[1]), z[1])))
    # rest pieces lie along x (angle 0 or pi: the same box)
    assert np.allclose(np.sin(ang), 0.0)
    return SpringDrawing(
        fixed=drawing.fixed,
        probe=drawing.probe,
        driven_names=tuple(names),
        driven_rest=tuple(rest),
        z=z,
        _connectors=drawing._connectors,
        _middle=drawing._middle,
    )


def _lift(b: Box, z: tuple[float, float]) -> Box:
    return Box(b.name, (b.centre[0], b.centre[1], z[0]), (b.half[0], b.half[1], z[1]))
