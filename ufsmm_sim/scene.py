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
    """

    name: str
    shape: str
    size_m: tuple[float, ...] = ()
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thickness_m: float = 70e-6
    density_kg_m3: float = SU8_DENSITY
    vertices_m: tuple[tuple[float, float], ...] = ()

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
            if d1 * d2 <= 0 and d3 * d4 <= 0:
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
