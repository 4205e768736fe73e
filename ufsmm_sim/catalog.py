"""Robot catalog (Table I + Fig. 2 geometry) and rig configuration, loaded and validated.

Data live in ``models/`` (shipped inside the package as :mod:`ufsmm_sim.models`):

* ``robots.yaml``          the seven robots of Table I,
* ``robot_geometry.yaml``  the Fig. 2 geometry and its interpretation,
* ``rig_default.yaml``     the default coils, dish, substrate, camera and time step.

Everything returned here is SI. Published micro-units (uN, um) are converted on load.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ufsmm_sim.errors import ConfigError

SPRING_COLOURS = ("light_red", "dark_red", "light_blue", "dark_blue")
END_EFFECTORS = ("t_bar", "fork", "paddle")
UM = 1e-6
UN = 1e-6
PIXEL_SIZE_M = 6.17e-6
"""Camera pixel size at the sample, m (FACTS, Sec. III-B): Table I's resolution is K x this."""


def shipped_dir(folder: str) -> Path:
    """Folder of data shipped with the package: ``models`` or ``scenarios``.

    In a source checkout these are the top-level folders beside ``ufsmm_sim/``; in an
    installed wheel they are the package data ``ufsmm_sim.models`` / ``ufsmm_sim.scenarios``
    (pyproject maps one onto the other).
    """
    here = Path(__file__).resolve().parent
    source = here.parent / folder
    if (source / ".shipped").exists():
        return source
    # installed: pyproject maps the folder to the package data ufsmm_sim/<folder>/ (a plain
    # directory, so no importlib.resources: a namespace package there would give a
    # MultiplexedPath that does not survive str())
    return here / folder


def data_path(name: str) -> Path:
    """Path of a file shipped in ``models/``."""
    return shipped_dir("models") / name


def read_yaml(path: Path | str, what: str) -> dict[str, Any]:
    """Read a YAML mapping, turning I/O and syntax problems into :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{what} file {path}: cannot be read ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{what} file {path}:{where} is not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(
            f"{what} file {path}: top level must be a mapping, got {type(data).__name__}"
        )
    return data


def check_keys(d: Any, where: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    """Require a mapping with exactly the allowed keys; name the culprit otherwise."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping, got {d!r}")
    missing = required - d.keys()
    if missing:
        raise ConfigError(f"{where}: missing key(s) {sorted(missing)}")
    unknown = d.keys() - required - optional
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(required | optional)}"
        )
    return d


def positive(d: dict, key: str, where: str, *, allow_zero: bool = False) -> float:
    """Fetch ``d[key]`` as a finite positive float or raise a ConfigError saying so."""
    v = d[key]
    ok = isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
    ok = ok and (v >= 0 if allow_zero else v > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(
            f"{where}: {key} = {v!r} is not allowed; it must be a finite number {bound}"
        )
    return float(v)


# ---------------------------------------------------------------------------------------------
# Robots
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GeometryDesign:
    """The Fig. 2 reading and the layout rules of ``models/robot_geometry.yaml``, SI (m).

    Robot-independent: :func:`ufsmm_sim.geometry.layout` turns it, with one robot's hard-stop
    travel (Table I range / K) and end effector, into that robot's :class:`RobotGeometry`.
    Positions along y are measured from the robot's rear edge (``*_from_rear``).
    """

    thickness: float
    width: float
    height_range: tuple[float, float]
    rail_width: float
    ledge_ahead_of_ni: float
    ni_width: float
    ni_height: float
    ni_thickness: float
    ni_rear_inset: float
    fiducial_diameter: float
    body_fiducial_from_rear: tuple[float, float]
    spring_beam_width: float
    spring_beam_gap: float
    spring_beam_length: float
    spring_meander_width: float
    probe_base_height: float
    probe_disc_diameter: float
    probe_stem_width: float
    probe_depth: float
    stop_clearance: float
    stop_engagement: float
    stop_front_margin: float
    end_effectors: dict[str, dict[str, float | str]]


@dataclass(frozen=True)
class RobotGeometry:
    """One robot's laid-out geometry in metres, robot frame (origin at the centre of its
    W1 x H1 footprint; see ``models/robot_geometry.yaml``). Built by
    :func:`ufsmm_sim.geometry.layout`; :class:`ufsmm_sim.geometry.RobotShape` derives the
    shapes from it.

    Attributes (beyond the Fig. 2 dimensions)
    -----------------------------------------
    height : float
        H1 of this robot (the shortest footprint that holds its travel, >= 1144 um).
    travel : tuple of float
        The hard-stop travel ``(x, y)`` the layout was built for (range / K), m.
    rear_plate_y : (y0, y1)
        The rear plate; ``y1`` is the ledge, the -y stop face.
    rails_y : (y0, y1)
        The side rails (the x stop faces are their inner sides).
    spring_region_y : (y0, y1)
        The spring's region in front of the probe base: the meander is drawn in it and it is
        the spring's collision envelope for parts.
    probe_base_y : float
        Rear face of the probe base (and of the probe disc) at zero deflection.
    probe_base_half_width : float
        Half-width of the probe base: window half-width minus the x travel.
    """

    thickness: float
    width: float
    height: float
    travel: tuple[float, float]
    rear_plate_x: tuple[float, float]
    rear_plate_y: tuple[float, float]
    rail_width: float
    rails_y: tuple[float, float]
    ni_width: float
    ni_height: float
    ni_thickness: float
    ni_rear_inset: float
    fiducial_diameter: float
    body_fiducial: tuple[float, float]
    probe_fiducial: tuple[float, float]
    spring_beam_width: float
    spring_beam_gap: float
    spring_beam_length: float
    spring_meander_width: float
    spring_y_centre: float
    spring_region_y: tuple[float, float]
    probe_base_y: float
    probe_base_height: float
    probe_base_half_width: float
    probe_disc_diameter: float
    probe_stem_width: float
    probe_front_y: float
    probe_depth: float
    end_effectors: dict[str, dict[str, float | str]]

    @property
    def window_half_width(self) -> float:
        """Half-width of the spring window between the rails' inner faces, m."""
        return self.width / 2 - self.rail_width

    @property
    def ni_centre(self) -> tuple[float, float]:
        """Centre of the Ni body, robot frame, m."""
        y0 = self.rear_plate_y[0] + self.ni_rear_inset
        return (0.0, y0 + self.ni_height / 2)


@dataclass(frozen=True)
class Robot:
    """One catalog robot: calibrated spring and geometry. SI units.

    Attributes
    ----------
    robot_id : int
        Table I number (1-7).
    spring_colour : str
        One of :data:`SPRING_COLOURS`.
    k_N_per_m : ndarray, shape (2,)
        Spring stiffness ``(Kx, Ky)`` in the robot frame, N/m.
    range_N : ndarray, shape (2,)
        Sensing range per axis, N (force at which the spring meets the frame).
    published_resolution_N : ndarray, shape (2,)
        Table I resolution, kept for validation only.
    end_effector : str
        One of :data:`END_EFFECTORS`.
    design : GeometryDesign
        The Fig. 2 reading shared by all robots (``models/robot_geometry.yaml``).
    pixel_size_m : float
        Camera pixel size at the sample used to define resolution (6.17 um).
    geometry : RobotGeometry
        This robot's layout, derived from ``design``, its hard-stop travel
        (:attr:`deflection_limit_m`) and its end effector by
        :func:`ufsmm_sim.geometry.layout` (recomputed by ``dataclasses.replace``, so a copy
        with another stiffness or end effector has stop faces that match its joint limits).
    """

    robot_id: int
    spring_colour: str
    k_N_per_m: np.ndarray
    range_N: np.ndarray
    published_resolution_N: np.ndarray
    end_effector: str
    design: GeometryDesign
    pixel_size_m: float = PIXEL_SIZE_M
    geometry: RobotGeometry = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from ufsmm_sim.geometry import layout

        if self.end_effector not in END_EFFECTORS:
            raise ConfigError(
                f"robot {self.robot_id}: end_effector {self.end_effector!r} is not one of "
                f"{list(END_EFFECTORS)}"
            )
        travel = self.range_N / self.k_N_per_m
        geometry = layout(self.design, (float(travel[0]), float(travel[1])), self.end_effector)
        object.__setattr__(self, "geometry", geometry)

    @property
    def deflection_limit_m(self) -> np.ndarray:
        """Hard-stop deflection per axis, m: sensing range / stiffness."""
        return self.range_N / self.k_N_per_m

    @property
    def resolution_N(self) -> np.ndarray:
        """Force of a one-pixel deflection per axis, N (K x pixel size)."""
        return self.k_N_per_m * self.pixel_size_m

    def with_stiffness(self, kx: float, ky: float) -> Robot:
        """A copy with other calibrated stiffness (e.g. from ``ufsmm-sim calibrate``); its hard
        stop stays range / K, so its layout follows the new travel."""
        return replace(self, k_N_per_m=np.array([kx, ky], dtype=float))


_ROBOT_KEYS = {"spring_colour", "kx_N_per_m", "ky_N_per_m", "range_x_uN", "range_y_uN"}
_ROBOT_OPT = {"res_x_uN", "res_y_uN", "end_effector"}


@cache
def _design() -> GeometryDesign:
    path = data_path("robot_geometry.yaml")
    g = read_yaml(path, "robot geometry")
    where = f"robot geometry file {path}"
    if g.get("schema_version") != 2:
        raise ConfigError(f"{where}: schema_version {g.get('schema_version')!r}; expected 2")
    try:
        f, n, fid, sp, pr, st = (
            g[k] for k in ("frame", "nickel", "fiducials", "spring", "probe", "stops")
        )

        def m(v):
            return float(v) * UM

        def pair(v):
            return (m(v[0]), m(v[1]))

        effectors = {
            name: {k: (m(v) if k.endswith("_um") else v) for k, v in spec.items()}
            for name, spec in g["end_effectors"].items()
        }
        return GeometryDesign(
            thickness=m(g["thickness_um"]),
            width=m(g["footprint"]["width_um"]),
            height_range=pair(g["footprint"]["height_um"]),
            rail_width=m(f["rails_width_um"]),
            ledge_ahead_of_ni=m(f["ledge_ahead_of_ni_um"]),
            ni_width=m(n["width_um"]),
            ni_height=m(n["height_um"]),
            ni_thickness=m(n["thickness_um"]),
            ni_rear_inset=m(n["rear_inset_um"]),
            fiducial_diameter=m(fid["diameter_um"]),
            body_fiducial_from_rear=pair(fid["body_centre_from_rear_um"]),
            spring_beam_width=m(sp["beam_width_um"]),
            spring_beam_gap=m(sp["beam_gap_um"]),
            spring_beam_length=m(sp["beam_length_um"]),
            spring_meander_width=m(sp["meander_width_um"]),
            probe_base_height=m(pr["base_height_um"]),
            probe_disc_diameter=m(pr["disc_diameter_um"]),
            probe_stem_width=m(pr["stem_width_um"]),
            probe_depth=m(pr["depth_um"]),
            stop_clearance=m(st["clearance_um"]),
            stop_engagement=m(st["engagement_um"]),
            stop_front_margin=m(st["front_margin_um"]),
            end_effectors=effectors,
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ConfigError(f"{where}: malformed or missing entry ({exc!r})") from exc


def robot_from_entry(
    robot_id: int, entry: dict, where: str, pixel_size_m: float = PIXEL_SIZE_M
) -> Robot:
    """Build a :class:`Robot` from one catalog mapping (as in ``robots.yaml`` or a
    calibration's catalog entry), validating every field."""
    check_keys(entry, where, _ROBOT_KEYS, _ROBOT_OPT)
    colour = entry["spring_colour"]
    if colour not in SPRING_COLOURS:
        raise ConfigError(f"{where}: spring_colour {colour!r} is not one of {list(SPRING_COLOURS)}")
    eff = entry.get("end_effector", "t_bar")
    if eff not in END_EFFECTORS:
        raise ConfigError(f"{where}: end_effector {eff!r} is not one of {list(END_EFFECTORS)}")
    k = np.array([positive(entry, "kx_N_per_m", where), positive(entry, "ky_N_per_m", where)])
    rng = np.array([positive(entry, "range_x_uN", where), positive(entry, "range_y_uN", where)])
    res = np.array([float(entry.get("res_x_uN", np.nan)), float(entry.get("res_y_uN", np.nan))])
    return Robot(
        robot_id=int(robot_id),
        spring_colour=colour,
        k_N_per_m=k,
        range_N=rng * UN,
        published_resolution_N=res * UN,
        end_effector=eff,
        design=_design(),
        pixel_size_m=pixel_size_m,
    )


@cache
def _catalog() -> tuple[dict[int, dict], float]:
    data = read_yaml(data_path("robots.yaml"), "robot catalog")
    robots = {int(k): v for k, v in data["robots"].items()}
    return robots, float(data.get("pixel_size_um", 6.17)) * UM


def robot_ids() -> list[int]:
    """Valid robot ids of the catalog."""
    return sorted(_catalog()[0])


def load_robot(robot_id: int | str) -> Robot:
    """Load robot ``robot_id`` (1-7) of Table I.

    Raises
    ------
    ConfigError
        Unknown id; the message lists the valid ids.
    """
    robots, pixel = _catalog()
    rid = None
    if isinstance(robot_id, int) and not isinstance(robot_id, bool):
        rid = robot_id
    elif isinstance(robot_id, str) and robot_id.strip().isdigit():
        rid = int(robot_id)
    if rid not in robots:
        raise ConfigError(f"unknown robot id {robot_id!r}; valid ids are {robot_ids()}")
    return robot_from_entry(rid, robots[rid], f"robots.yaml: robots[{rid}]", pixel)


# ---------------------------------------------------------------------------------------------
# Rig
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dish:
    radius_m: float
    liquid_depth_m: float
    fluid_density_kg_m3: float
    fluid_viscosity_Pa_s: float


@dataclass(frozen=True)
class Substrate:
    film_gap_m: float
    friction: float


@dataclass(frozen=True)
class CameraConfig:
    """Overhead camera. Pixel (col, row) <-> dish (x, y): see :mod:`ufsmm_sim.camera`."""

    width_px: int
    height_px: int
    pixel_size_m: float
    fps: float
    exposure_s: float
    height_above_dish_m: float


@dataclass(frozen=True)
class Fitted:
    """Identified values with no other home in the rig file (its ``fitted:`` section, written
    by ``ufsmm-sim fit``; coil gains, film gap and friction are fitted in place).

    Attributes
    ----------
    ni_moment_scale : float
        Multiplies the Ni body's magnetic volume at fixed shape (its effective moment), > 0.
    """

    ni_moment_scale: float = 1.0


@dataclass(frozen=True)
class Rig:
    """A rig configuration: coils (a :class:`ufsmm_sim.magnetics.CoilSystem`), dish,
    substrate contact, camera, simulation step and fitted values. SI units."""

    name: str
    coils: Any
    dish: Dish
    substrate: Substrate
    camera: CameraConfig
    timestep_s: float
    source: str = "<default>"
    fitted: Fitted = field(default_factory=Fitted)


_RIG_KEYS = {"schema_version", "name", "coils", "dish", "substrate", "camera", "sim"}
_RIG_OPT = {"total_max_current_A", "fitted"}


def rig_from_dict(data: dict, source: str) -> Rig:
    """Validate a rig mapping (the content of a rig YAML file) and build a :class:`Rig`."""
    from ufsmm_sim.magnetics import CoilSystem

    check_keys(data, source, _RIG_KEYS, _RIG_OPT)
    if data["schema_version"] != 1:
        raise ConfigError(f"{source}: schema_version {data['schema_version']!r} unsupported; use 1")
    if not isinstance(data["coils"], list) or len(data["coils"]) != 4:
        raise ConfigError(f"{source}: coils must be a list of 4 coils (+x, -x, +y, -y)")
    total = data.get("total_max_current_A")
    coils = CoilSystem.from_config(data["coils"], total, f"{source}: coils")

    d = check_keys(
        data["dish"],
        f"{source}: dish",
        {"radius_m", "liquid_depth_m", "fluid_density_kg_m3", "fluid_viscosity_Pa_s"},
    )
    dish = Dish(**{k: positive(d, k, f"{source}: dish") for k in d})
    s = check_keys(data["substrate"], f"{source}: substrate", {"film_gap_m", "friction"})
    substrate = Substrate(
        film_gap_m=positive(s, "film_gap_m", f"{source}: substrate"),
        friction=positive(s, "friction", f"{source}: substrate", allow_zero=True),
    )
    c = check_keys(
        data["camera"],
        f"{source}: camera",
        {"width_px", "height_px", "pixel_size_m", "fps", "exposure_s", "height_above_dish_m"},
    )
    cw = f"{source}: camera"
    for key in ("width_px", "height_px"):
        if not isinstance(c[key], int) or isinstance(c[key], bool) or not 16 <= c[key] <= 8192:
            raise ConfigError(f"{cw}: {key} = {c[key]!r}; must be an integer 16-8192")
    camera = CameraConfig(
        width_px=c["width_px"],
        height_px=c["height_px"],
        pixel_size_m=positive(c, "pixel_size_m", cw),
        fps=positive(c, "fps", cw),
        exposure_s=positive(c, "exposure_s", cw, allow_zero=True),
        height_above_dish_m=positive(c, "height_above_dish_m", cw),
    )
    if camera.exposure_s > 1 / camera.fps:
        raise ConfigError(f"{cw}: exposure_s {camera.exposure_s} exceeds the frame period 1/fps")
    sim = check_keys(data["sim"], f"{source}: sim", {"timestep_s"})
    dt = positive(sim, "timestep_s", f"{source}: sim")
    if not 1e-5 <= dt <= 2e-3:
        raise ConfigError(f"{source}: sim: timestep_s {dt} outside the supported 1e-5 .. 2e-3 s")
    return Rig(
        name=str(data["name"]),
        coils=coils,
        dish=dish,
        substrate=substrate,
        camera=camera,
        timestep_s=dt,
        source=source,
        fitted=_fitted(data.get("fitted"), f"{source}: fitted"),
    )


def _fitted(d, where: str) -> Fitted:
    if d is None:
        return Fitted()
    check_keys(d, where, set(), {"ni_moment_scale"})
    return Fitted(**{k: positive(d, k, where) for k in d})


def load_rig(path: str | Path | None = None) -> Rig:
    """Load a rig YAML file (``None``: the default rig shipped in ``models/``).

    Raises
    ------
    ConfigError
        Unreadable or malformed file, unknown or missing keys, bad values.
    """
    p = data_path("rig_default.yaml") if path is None else Path(path)
    return rig_from_dict(read_yaml(p, "rig"), str(p))
