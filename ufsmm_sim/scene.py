"""What lies in the dish besides the robot: SU-8 micro-parts and fixed obstacles (SI units).

Pure data with validation; :mod:`ufsmm_sim.model` turns it into MJCF.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.errors import ConfigError

PART_SHAPES = ("square", "rectangle", "disk", "polygon")
SU8_DENSITY = 1190.0  # kg/m^3 (FACTS, standard constants)


@dataclass(frozen=True)
class PartSpec:
    """A free micro-part lying on the dish floor.

    Attributes
    ----------
    name : str
    shape : str
        ``square`` (size = (side,)), ``rectangle`` (size = (width, height)), ``disk``
        (size = (diameter,), e.g. a cell), ``polygon`` (``vertices``: a simple polygon in the
        part frame, convex or not, e.g. a triangle or an L-part; the model builds a
        non-convex one from convex pieces).
    size_m : tuple of float
    pose : tuple of float
        ``(x_m, y_m, theta_rad)`` on the dish.
    thickness_m : float
        Height of the extruded part (SU-8 parts of Fig. 8: 70 um).
    density_kg_m3 : float
    vertices_m : tuple of (float, float)
        Polygon vertices (``shape="polygon"`` only).
    holes_m : tuple of (float, float, float)
        Round through-holes ``(x, y, diameter)`` in the part frame (about the outline's
        centroid for a polygon, as the model places it), m: **drawn only** (the backlight shows
        through them, as through the SU-8 parts of the paper's Fig. 6a). Contacts, mass and
        film drag stay those of the solid outline: a hole inside the footprint changes no
        contact, and its mass (a few %) and drag area are left out. Each hole lies wholly
        inside the outline and apart from the others.
    """

    name: str
    shape: str
    size_m: tuple[float, ...] = ()
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thickness_m: float = 70e-6
    density_kg_m3: float = SU8_DENSITY
    vertices_m: tuple[tuple[float, float], ...] = ()
    holes_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        where = f"part {self.name!r}"
        if self.shape not in PART_SHAPES:
            raise ConfigError(f"{where}: shape {self.shape!r} is not one of {list(PART_SHAPES)}")
        need = {"square": 1, "rectangle": 2, "disk": 1, "polygon": 0}[self.shape]
        if len(self.size_m) != need:
            raise ConfigError(
                f"{where}: shape {self.shape} needs {need} size value(s), got {self.size_m}"
            )
        vals = [*self.size_m, self.thickness_m, self.density_kg_m3]
        if not all(np.isfinite(v) and v > 0 for v in vals):
            raise ConfigError(f"{where}: sizes, thickness and density must be finite and > 0")
        if not all(np.isfinite(v) for v in self.pose) or len(self.pose) != 3:
            raise ConfigError(f"{where}: pose must be 3 finite numbers (x_m, y_m, theta_rad)")
        if self.shape == "polygon":
            v = np.asarray(self.vertices_m, dtype=float)
            if v.ndim != 2 or v.shape[0] < 3 or v.shape[1] != 2 or not np.all(np.isfinite(v)):
                raise ConfigError(f"{where}: polygon needs >= 3 finite (x, y) vertices")
            if not _is_simple(v):
                raise ConfigError(
                    f"{where}: polygon vertices must form a simple polygon (convex, or not, "
                    "like an L-part; no crossing edges, no zero-length edges)"
                )

        if self.holes_m:
            self._check_holes(where)

    def _check_holes(self, where: str) -> None:
        h = np.asarray(self.holes_m, dtype=float)
        if h.ndim != 2 or h.shape[1] != 3 or not np.all(np.isfinite(h)) or np.any(h[:, 2] <= 0):
            raise ConfigError(f"{where}: holes_m must be finite (x, y, diameter > 0) triples")
        v = self.outline_m()
        if self.shape == "polygon":
            v = v - polygon_centroid(v)
        for x, y, d in h:
            inside = _point_in_polygon(np.array([x, y]), v)
            if not inside or _distance_to_outline(np.array([x, y]), v) < d / 2:
                raise ConfigError(
                    f"{where}: hole at ({x * 1e6:.1f}, {y * 1e6:.1f}) um, diameter "
                    f"{d * 1e6:.1f} um, is not wholly inside the part's outline"
                )
        for i in range(len(h)):
            for j in range(i + 1, len(h)):
                if np.hypot(*(h[i, :2] - h[j, :2])) < (h[i, 2] + h[j, 2]) / 2:
                    raise ConfigError(f"{where}: holes {i} and {j} overlap")

    def outline_m(self) -> np.ndarray:
        """Footprint outline in the part frame, shape (k, 2), metres (disk: 32-gon)."""
        if self.shape == "square":
            a = self.size_m[0] / 2
            return np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
        if self.shape == "rectangle":
            a, b = self.size_m[0] / 2, self.size_m[1] / 2
            return np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
        if self.shape == "disk":
            t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
            return self.size_m[0] / 2 * np.stack([np.cos(t), np.sin(t)], 1)
        v = np.asarray(self.vertices_m, dtype=float)
        # counter-clockwise by the signed area (a local turn misleads at a reflex vertex)
        x, y = v.T
        return v if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0 else v[::-1]

    @property
    def area_m2(self) -> float:
        """Footprint area, m^2."""
        if self.shape == "disk":
            return float(np.pi * self.size_m[0] ** 2 / 4)
        x, y = self.outline_m().T
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    @property
    def polar_area_moment_m4(self) -> float:
        """Polar second moment of the footprint about its centroid, m^4 (rotational drag)."""
        if self.shape == "disk":
            r = self.size_m[0] / 2
            return float(np.pi * r**4 / 2)
        v = self.outline_m()
        x, y = v.T
        x1, y1 = np.roll(x, -1), np.roll(y, -1)
        c = x * y1 - x1 * y
        ixx = np.sum(c * (y**2 + y * y1 + y1**2)) / 12
        iyy = np.sum(c * (x**2 + x * x1 + x1**2)) / 12
        return float(abs(ixx + iyy))

    @property
    def mass_kg(self) -> float:
        return self.area_m2 * self.thickness_m * self.density_kg_m3


def polygon_centroid(v: np.ndarray) -> np.ndarray:
    """Area centroid of the simple polygon ``v`` (k, 2), same units."""
    x, y = np.asarray(v, float).T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([np.sum((x + x1) * c), np.sum((y + y1) * c)]) / (6 * a)


def _point_in_polygon(p: np.ndarray, v: np.ndarray) -> bool:
    """Even-odd ray test of point ``p`` (2,) against polygon ``v`` (k, 2)."""
    x, y = v.T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    crosses = (y > p[1]) != (y1 > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x + (p[1] - y) * (x1 - x) / (y1 - y)
    return bool(np.count_nonzero(crosses & (p[0] < xc)) % 2)


def _distance_to_outline(p: np.ndarray, v: np.ndarray) -> float:
    """Least distance from ``p`` (2,) to the closed polyline ``v`` (k, 2)."""
    a, b = v, np.roll(v, -1, 0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


FIG6A_UM_PER_PX = 21.0
"""Scale of the paper's Fig. 6a view as stored in ``../shared/reference``: the robot in the
green box is ~34 px across (W1 = 719-735 um), i.e. ~21 um per px (+-10 %)."""


def fig6a_part(kind: str, name: str, pose=(0.0, 0.0, 0.0), scale: float = 1.0) -> PartSpec:
    """One of the SU-8 parts of the paper's Fig. 6a, outline and holes as measured there.

    Measured on ``../shared/reference/fig6-trackers-on-rig-frames.png`` (panel a, each part
    de-rotated; px at ``FIG6A_UM_PER_PX``):

    ``"u"``
        47 x 56 px (~1.0 x 1.2 mm) with a 7 px slot up the middle from the open side to 0.57
        of the height, and three ~5 px holes (~110 um): one in the closed end's left corner,
        one in each leg near its end.
    ``"l"``
        an L of 58 x 42 px (~1.2 x 0.9 mm): an 18 px bar and a 22 px leg down from its right
        end, with three ~6 px holes (~125 um): at the bar's free end, where the bar meets the
        leg, and at the leg's foot.

    Parameters
    ----------
    kind : {"u", "l"}
    name : str
    pose : (x_m, y_m, theta_rad)
    scale : float
        Size factor on the measured part (1: as Fig. 6a; 150 um / 1.2 mm ~ 0.13 gives the
        150 um footprint of the experiments of Fig. 8).

    Returns
    -------
    PartSpec
        A ``polygon`` part with ``holes_m``.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ConfigError(f"fig6a_part: scale must be finite and > 0, got {scale!r}")
    k = FIG6A_UM_PER_PX * 1e-6 * scale  # m per Fig. 6a px
    if kind == "u":
        w, h, slot, depth = 47.0, 56.0, 7.0, 0.57 * 56.0
        # closed end up (+y), the slot opens at -y
        verts = [
            (-w / 2, -h / 2),
            (-slot / 2, -h / 2),
            (-slot / 2, -h / 2 + depth),
            (slot / 2, -h / 2 + depth),
            (slot / 2, -h / 2),
            (w / 2, -h / 2),
            (w / 2, h / 2),
            (-w / 2, h / 2),
        ]
        holes = [
            (-w / 2 + 10, h / 2 - 9, 5.0),
            (-w / 2 + 10, -h / 2 + 9, 5.0),
            (w / 2 - 8, -h / 2 + 9, 5.0),
        ]
    elif kind == "l":
        w, h, bar, leg = 58.0, 42.0, 18.0, 22.0
        verts = [
            (-w / 2, h / 2),
            (-w / 2, h / 2 - bar),
            (w / 2 - leg, h / 2 - bar),
            (w / 2 - leg, -h / 2),
            (w / 2, -h / 2),
            (w / 2, h / 2),
        ]
        holes = [
            (-w / 2 + 8, h / 2 - 9, 6.0),
            (w / 2 - 11, h / 2 - 9, 6.0),
            (w / 2 - 10, -h / 2 + 9, 6.0),
        ]
    else:
        raise ConfigError(f"fig6a_part: kind {kind!r} is not one of ['u', 'l']")
    v = np.array(verts) * k
    c = polygon_centroid(v)
    return PartSpec(
        name=name,
        shape="polygon",
        pose=tuple(float(a) for a in pose),
        vertices_m=tuple(tuple(float(a) for a in p) for p in v),
        holes_m=tuple(
            (float(x * k - c[0]), float(y * k - c[1]), float(d * k)) for x, y, d in holes
        ),
    )


def _is_simple(v: np.ndarray) -> bool:
    """Whether the closed polyline ``v`` (k, 2) is a simple polygon: non-zero edges, no two
    non-adjacent edges touching, non-zero area."""
    n = len(v)
    e = np.roll(v, -1, 0) - v
    if np.any(np.hypot(*e.T) == 0):
        return False
    x, y = v.T
    if abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) == 0:
        return False

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            c, d = v[j], v[(j + 1) % n]
            d1, d2 = cross(a, b, c), cross(a, b, d)
            d3, d4 = cross(c, d, a), cross(c, d, b)
            if d1 == 0 and d2 == 0:
                # collinear (e.g. the two leg ends of a U): they touch only if they overlap
                u = b - a
                t = sorted((np.dot(c - a, u), np.dot(d - a, u)))
                if t[1] >= 0 and t[0] <= np.dot(u, u):
                    return False
            elif d1 * d2 <= 0 and d3 * d4 <= 0:
                return False
    return True


@dataclass(frozen=True)
class ObstacleSpec:
    """A fixed obstacle (glued to the dish): a box of ``size_m = (width, height)``."""

    name: str
    size_m: tuple[float, float]
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thickness_m: float = 100e-6

    def __post_init__(self) -> None:
        vals = [*self.size_m, self.thickness_m]
        if len(self.size_m) != 2 or not all(np.isfinite(v) and v > 0 for v in vals):
            raise ConfigError(f"obstacle {self.name!r}: size_m must be 2 finite numbers > 0")
        if len(self.pose) != 3 or not all(np.isfinite(v) for v in self.pose):
            raise ConfigError(f"obstacle {self.name!r}: pose must be 3 finite numbers")


@dataclass(frozen=True)
class SceneSpec:
    """Parts and obstacles of one run."""

    parts: tuple[PartSpec, ...] = ()
    obstacles: tuple[ObstacleSpec, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        names = [p.name for p in self.parts] + [o.name for o in self.obstacles]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"scene: duplicate part/obstacle names {sorted(dup)}")
