"""MJCF builder: robot catalog entry + rig + scene -> MuJoCo model, in sim units.

The model is authored here in SI and converted with :mod:`ufsmm_sim.units` on the way out
(mm / mg / s; see that module for why). Design choices, each derived in the README's physics
section:

* **Visual and collision geometry apart** (MuJoCo Menagerie style). Every geom belongs to one
  default class: ``visual`` (drawn, no contacts, no mass: density 0), ``collision`` (contacts,
  invisible: alpha 0), ``foot`` (the robot's floor contact point). Mass and inertia come
  from the material pieces of :mod:`ufsmm_sim.geometry` (explicit ``<inertial>`` for robot
  and probe, the collision prism for a part), so redrawing the visual side (the spring, the
  frame's outline, the parts' look) changes neither contacts nor dynamics.
* **Planar parts.** A part has x/y slides and a yaw hinge, no z joint and no floor contact:
  it cannot climb, tip or pass under the probe. Its floor friction is left out: Coulomb on its
  apparent weight in water (an SU-8 150 x 150 x 70 um part weighs ~3 nN, so mu W' ~ 1 nN) is
  <= 1% of its film drag at 1 mm/s and ~10% at the slowest push of 0.1 mm/s. The first wave
  gave parts a z joint and box floor contacts: friction at the vertical probe face (mu N ~
  2.5 nN at 0.5 mm/s, comparable to that weight) pulled the part up whenever the robot bobbed
  up, the floor stopped it going down, and the part ratcheted up the probe at 30-40 um per mm.
* **The robot** keeps x/y/z slides and a yaw hinge (no tilt): it rests on the floor through
  one contact point at its footprint centroid (``foot`` class: elliptic cone over sliding and
  spin, so Coulomb friction is isotropic and turning friction is a uniformly loaded
  footprint's; :func:`floor_contact`), carrying its real apparent weight, with a vertical
  film damping that keeps it there (:data:`VERTICAL_FILM_FACTOR`); its frame and spring
  envelope collide with parts and obstacles but not with the floor.
* **Integrator ``discrete``** (MuJoCo >= 3.13): the constraint solve and the velocity update
  happen in the metric ``M + h D + h^2 K``, i.e. joint damping and stiffness are implicit
  *and the contact solver sees them*. Every body here is overdamped by a factor ~100 per step
  (a 1.9 ug part with 1e-4 N s/m of film drag relaxes in 2e-5 s): with ``implicitfast`` the
  solver treated parts as nearly massless and the probe went 60 um into a part before the
  contact held; with ``discrete`` it holds to < 0.5 um. Its implicit-Euler damping of the
  spring mode is physical here (the spring is quasi-static at the camera rate).
* **Thin-film drag as joint damping.** A body lying on the floor shears the liquid film
  beneath it (Couette flow): ``F = -mu A / h v`` and ``tau = -mu J / h omega`` with footprint
  area ``A`` and polar area moment ``J`` about the footprint centroid, where the yaw hinge
  sits. MuJoCo's own fluid model is off: it has no wall correction and would add a wrong,
  ~100x smaller free-space drag.
* **Buoyancy** as body ``gravcomp = rho_fluid V / m``.
* **The PDMS spring** as two slide joints of the probe body in the robot frame with the
  catalog stiffness ``Kx, Ky`` and joint limits at the hard stop (``range / K``), where the
  layout puts the rigid stop faces (:func:`ufsmm_sim.geometry.layout`). The probe's real mass
  (~8 ug) makes the spring mode ~3e4 rad/s, which an explicit stiffness update cannot follow
  at 0.5 ms steps (PITFALLS).
* **Contacts.** Bits: floor 1, rigid objects 2, probe 4. Feet touch only the floor; robot
  frame, spring envelope, parts, obstacles and dish wall touch each other; the probe touches
  parts and obstacles but not the floor (friction on the probe would bias the force reading)
  nor its own robot. Contact softness is set by ``solref``/``solimp`` below, chosen so a
  pushed part sinks < 2 um into the probe at the largest forces of the experiments (tests).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from ufsmm_sim import units as U
from ufsmm_sim.catalog import Rig, Robot
from ufsmm_sim.geometry import Box, robot_shape
from ufsmm_sim.scene import PartSpec, SceneSpec, polygon_centroid
from ufsmm_sim.spring_drawing import box_mesh, spring_drawing

SILICON_DENSITY = 2329.0
NICKEL_DENSITY = 8908.0
PDMS_DENSITY = 970.0
GRAVITY = 9.81

# Colours of the twin's rendered scene as transmittance x backlight (RGB 0-1, before the
# camera twin's vignetting and noise). Transmitted light can be no brighter than the bare
# backlight, so every colour stays at or below BACKGROUND_RGB. OpenCV HSV (H 0-179) of each
# is in the comment; ufsmm_sim.tracking.colours holds the tracker's ranges around them and a
# test checks every one of them on rendered frames.
# The backlight: 0.94 (grey 240) as the paper's Fig. 6c rig frame (239; ufsmm_sim.appearance,
# tests/test_appearance.py); it was 0.78 (199).
BACKGROUND_RGB = (0.94, 0.94, 0.94)  # V 240
SPRING_RGB = {
    # pink, as on the real rig; Beer-Lambert x1.2 the absorbance of (0.78, 0.36, 0.45)
    # (H 174 S 137 V 199) since the defocus became 1.2 px: the wider blur lightens the thin
    # meander (spring contrast 0.47 -> 0.45 against Fig. 6c's 0.52; now 0.50)
    "light_red": (0.751, 0.297, 0.388),  # H 174 S 154 V 192
    "dark_red": (0.55, 0.07, 0.14),  # H 176 S 223 V 140
    "light_blue": (0.40, 0.55, 0.80),  # H 109 S 128 V 204
    "dark_blue": (0.10, 0.20, 0.60),  # H 114 S 212 V 153
}
FIDUCIAL_RGB = {
    "red": (0.80, 0.24, 0.02),  # H 8 S 249 V 204: orange-red, ~12 hue units from the springs
    # 0.62 x the absorbance (Beer-Lambert) of (0.12, 0.70, 0.28), grey 122, which gave 0.51
    # below the backlight at the 0.6 px defocus; at 1.2 px the dark silicon round the dot
    # bleeds into it (0.57), and this gives 0.46-0.49 as Fig. 6c's green fiducial (0.46)
    "green": (0.262, 0.783, 0.444),  # H 70 S 170 V 200
}
SILICON_RGB = (0.07, 0.07, 0.08)
NICKEL_RGB = (0.04, 0.04, 0.04)
PART_RGBA = (0.16, 0.16, 0.18, 1.0)  # SU-8 parts: dark, slightly lighter than silicon
OBSTACLE_RGBA = (0.05, 0.05, 0.06, 1.0)
HOLE_RISE_M = 1e-6  # a part's drawn hole stands this far above its top face (drawn over it)

# Where each fiducial colour sits. Fig. 6c's spring mask also picks up the probe fiducial
# (the dot between the meanders), so the probe fiducial shares the spring's red family; the
# body fiducial (3) is drawn green. FACTS: "which colour sits where is not stated".
PROBE_FIDUCIAL = "red"
BODY_FIDUCIAL = "green"

# Contact softness (sim units: s, dimensionless). solref[0] must be >= 2 timesteps.
OBJECT_FRICTION = 0.15  # Si / SU-8 side walls in liquid; not measured in the paper
CONTACT_SOLIMP = "0.99 0.9999 0.0005 0.5 2"

FOOT_RADIUS_M = 10e-6
"""Radius of the robot's floor contact sphere (its lowest point at z = 0, where the frame's
underside is). Only its position and friction matter (see :func:`floor_contact`)."""

FIDUCIAL_HEIGHT_M = 2e-6  # a thin PDMS disc on top of the silicon
SPRING_MESH = "spring_drawn"  # the drawn spring's mesh and its geom (ufsmm_sim.camera bends it)

VERTICAL_FILM_FACTOR = 1e4
"""The robot's vertical (z) damping as a multiple of its Couette drag ``mu A / h``. Lifting a
plate off a film of gap h is resisted by the Reynolds squeeze film, ~``mu L W^3 / h^3`` ~1e4
N s/m for the 730 x 590 um rear plate on 0.2 um, i.e. ~1e7 x ``mu A / h``. With the Couette
value on z (the first wave) MuJoCo's sliding contacts lift the robot (its convex friction
model separates sliding surfaces at ~mu |v_t|): the base bobbed +-0.3-0.7 um, and the
probe-part contact ran in 35 ms cycles up to 9 um deep at 10 mm/s. From ~1e3 x up (measured
3-300 N s/m alike) the base stays within 1 nm and the probe-part penetration <= 0.13 um;
1e4 x (~29 N s/m for robot 3) sits in the middle of that range, well below the squeeze film,
because the soft floor contact's force scales with the effective vertical mass (``h c_z``)
and grows stiff for much larger values.

The floor contact then rests at picometres: it is active on 83% of the steps at 0.1 mm/s,
34% at 1 mm/s and 5% at 10 mm/s, each active step carrying the weight of the others, and the
friction it gives (heading held) is 1.00 mu W' up to 3 mm/s and 0.97 at 10 mm/s. A softer
floor contact (time constant 0.1 s) kept it active but softened its friction rows, which made
replays non-smooth in the parameters (finite differences at 0.5% and 1% disagreed by 2.4x)
and broke the twin fit."""

# contact bits (contype / conaffinity)
_FLOOR, _RIGID, _PROBE = 1, 2, 4


@dataclass(frozen=True)
class ModelInfo:
    """SI facts about the built model that the backend needs (no MuJoCo objects)."""

    xml: str
    robot_drag_N_s_m: float
    robot_rot_drag_N_m_s: float
    robot_hinge_m: tuple[float, float]
    ni_centre_m: tuple[float, float, float]
    spring_damping_N_s_m: tuple[float, float]
    part_drag_N_s_m: dict[str, float]
    part_names: tuple[str, ...]
    obstacle_names: tuple[str, ...]
    floor_contact_m: tuple[float, float] = (0.0, 0.0)
    """The robot's floor contact point, robot frame (see :func:`floor_contact`)."""


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def _mm(v) -> str:
    return _fmt(np.asarray(v, dtype=float) * U.LENGTH)


def _geom_box(parent: ET.Element, b: Box, name: str | None = None, **attrs) -> ET.Element:
    return ET.SubElement(
        parent,
        "geom",
        name=name or b.name,
        type="box",
        pos=_mm(b.centre),
        size=_mm(b.half),
        **attrs,
    )


def _quat_z(angle_rad: float) -> str:
    """MJCF quaternion of a rotation by ``angle_rad`` about z."""
    return _fmt([math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)])


def _rgba(rgb, a=1.0) -> str:
    return _fmt([*rgb, a])


# ---------------------------------------------------------------------------------------------
# Mass properties of material pieces (SI)
# ---------------------------------------------------------------------------------------------


def _piece_box(rho: float, b: Box) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre (3,), inertia about the centre (3, 3)) of a solid box."""
    m = rho * b.volume_m3
    a, bb, c = (2 * h for h in b.half)
    inertia = m / 12 * np.diag([bb * bb + c * c, a * a + c * c, a * a + bb * bb])
    return m, np.array(b.centre, float), inertia


def _piece_cylinder(rho: float, centre, r: float, h: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Solid vertical cylinder of radius ``r`` and height ``h``."""
    m = rho * math.pi * r * r * h
    ixx = m * (3 * r * r + h * h) / 12
    return m, np.asarray(centre, float), np.diag([ixx, ixx, m * r * r / 2])


def _mass_properties(pieces) -> tuple[float, np.ndarray, np.ndarray, float]:
    """Total mass, centre of mass (3,), inertia tensor about it (3, 3) and volume of
    ``pieces`` = [(mass, centre, inertia_about_centre, volume), ...]."""
    mass = sum(p[0] for p in pieces)
    com = sum(p[0] * p[1] for p in pieces) / mass
    inertia = np.zeros((3, 3))
    for m, c, i0, _v in pieces:
        d = c - com
        inertia += i0 + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return mass, com, inertia, sum(p[3] for p in pieces)


def _inertial(parent: ET.Element, pieces) -> tuple[float, float]:
    """Write ``<inertial>`` for ``pieces`` (see :func:`_mass_properties`); returns (mass, V)."""
    mass, com, inertia, vol = _mass_properties(pieces)
    i = inertia * U.INERTIA
    ET.SubElement(
        parent,
        "inertial",
        pos=_mm(com),
        mass=_fmt(mass * U.MASS),
        fullinertia=_fmt([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]),
    )
    return mass, vol


def _with_volume(piece, volume: float):
    return (*piece, volume)


def floor_contact(
    shape, friction: float, com_xy: tuple[float, float]
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The robot's one floor contact: its point (robot frame, m) and its friction
    ``(sliding mu, torsional mu r_mean)``.

    The point is under the centre of mass of robot + probe (``com_xy``): a rigid plate on a
    flat floor carries its weight at the centre of pressure, which statics puts under the
    centre of mass (the Ni body makes it ~0.1 mm rearward of the footprint centroid, where
    the film drag acts, so friction turns a robot pushed through its centroid, as it would
    on the rig). The torsional coefficient makes the largest turning friction
    ``mu W' r_mean`` with ``r_mean`` the footprint's mean distance from the centroid, a
    uniformly loaded footprint's; MuJoCo's elliptic cone over (two sliding directions, spin)
    is the ellipsoidal limit surface of planar sliding. One point, not several: the robot
    cannot tip, so several points' normal forces would be indeterminate (the solver shares
    them however its regularisation says, not as the centre of mass does)."""
    from ufsmm_sim.geometry import mean_distance_m

    return com_xy, (friction, friction * mean_distance_m(shape))


# ---------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------


def build_model(robot: Robot, rig: Rig, scene: SceneSpec | None = None) -> ModelInfo:
    """Build the MJCF text and the SI facts of the model.

    Parameters
    ----------
    robot : Robot
        Catalog entry (stiffness, geometry).
    rig : Rig
        Coils (not used here: magnetics act through ``xfrc_applied``), dish, substrate,
        camera, time step.
    scene : SceneSpec, optional
        Parts and obstacles.
    """
    scene = scene or SceneSpec()
    dt = rig.timestep_s
    cam = rig.camera

    root = ET.Element("mujoco", model=f"ufsmm_robot{robot.robot_id}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(
        root,
        "option",
        timestep=_fmt(dt),
        integrator="discrete",
        gravity=_fmt([0, 0, -GRAVITY * U.ACCELERATION]),
        density="0",
        viscosity="0",
        # elliptic friction cones: Coulomb friction the same in every direction on the floor
        cone="elliptic",
        impratio="10",
    )
    solref = _fmt([max(2 * dt, 1e-3), 1.0])
    default = ET.SubElement(root, "default")
    ET.SubElement(
        default,
        "geom",
        solref=solref,
        solimp=CONTACT_SOLIMP,
        # object-object faces; floor contacts take the substrate friction (floor priority)
        friction=_fmt([OBJECT_FRICTION, 0.0, 0.0]),
        condim="3",
    )
    vis = ET.SubElement(default, "default", {"class": "visual"})
    ET.SubElement(vis, "geom", contype="0", conaffinity="0", group="2", density="0")
    col = ET.SubElement(default, "default", {"class": "collision"})
    ET.SubElement(
        col,
        "geom",
        contype=str(_RIGID),
        conaffinity=str(_RIGID | _PROBE),
        group="3",
        rgba="0 0 0 0",
        density="0",
    )
    ET.SubElement(
        ET.SubElement(col, "default", {"class": "robot_collision"}),
        "geom",
        contype=str(_RIGID),
        conaffinity=str(_RIGID),
    )
    ET.SubElement(
        ET.SubElement(col, "default", {"class": "probe_collision"}),
        "geom",
        contype=str(_PROBE),
        conaffinity="0",
    )
    ET.SubElement(
        ET.SubElement(col, "default", {"class": "foot"}),
        "geom",
        type="sphere",
        size=_mm(FOOT_RADIUS_M),
        contype="0",
        conaffinity=str(_FLOOR),
        # sliding + torsional friction, and the foot's friction over the floor's
        condim="4",
        priority="2",
    )
    # Visual quality settings: PITFALLS (llvmpipe): shadows/multisampling dominate cost.
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "quality", shadowsize="0", offsamples="0")
    ET.SubElement(visual, "global", offwidth=str(cam.width_px), offheight=str(cam.height_px))
    ET.SubElement(visual, "headlight", ambient="0 0 0", diffuse="0 0 0", specular="0 0 0")
    ET.SubElement(visual, "map", znear="0.001", zfar="100")
    ET.SubElement(root, "statistic", extent="10", center="0 0 0")
    asset = ET.SubElement(root, "asset")

    def material(name: str, rgba: str) -> None:
        # emission=1 with all lights off renders the exact rgba: the camera twin adds the
        # backlight, vignetting and noise itself (ufsmm_sim.camera).
        ET.SubElement(
            asset,
            "material",
            name=name,
            rgba=rgba,
            emission="1",
            specular="0",
            shininess="0",
            reflectance="0",
        )

    material("floor", _rgba(BACKGROUND_RGB))
    material("silicon", _rgba(SILICON_RGB))
    material("nickel", _rgba(NICKEL_RGB))
    material("spring", _rgba(SPRING_RGB[robot.spring_colour]))
    material("fid_probe", _rgba(FIDUCIAL_RGB[PROBE_FIDUCIAL]))
    material("fid_body", _rgba(FIDUCIAL_RGB[BODY_FIDUCIAL]))
    material("part", _fmt(PART_RGBA))
    material("obstacle", _fmt(OBSTACLE_RGBA))

    world = ET.SubElement(root, "worldbody")
    dish_half = rig.dish.radius_m * 1.2
    floor_size = _mm([dish_half, dish_half, 1e-3])
    ET.SubElement(
        world, "geom", {"class": "visual"}, name="floor_vis", type="plane", size=floor_size,
        material="floor",
    )  # fmt: skip
    ET.SubElement(
        world,
        "geom",
        {"class": "collision"},
        name="floor",
        type="plane",
        size=floor_size,
        contype=str(_FLOOR),
        conaffinity="0",
        priority="1",
        friction=_fmt([rig.substrate.friction, 0.0, 0.0]),
    )
    fovy = cam.height_px * cam.pixel_size_m
    ET.SubElement(
        world,
        "camera",
        name="overhead",
        pos=_mm([0, 0, cam.height_above_dish_m]),
        projection="orthographic",
        fovy=_mm(fovy),
        resolution=f"{cam.width_px} {cam.height_px}",
    )
    _add_dish_wall(world, rig)
    info = _add_robot(world, asset, robot, rig, solref)
    part_drag = {}
    for p in scene.parts:
        part_drag[p.name] = _add_part(world, asset, p, rig)
    for o in scene.obstacles:
        x, y, th = o.pose
        half_xy, euler = [o.size_m[0] / 2, o.size_m[1] / 2], _fmt([0, 0, th])
        # collision box as far below the floor as above (see _add_dish_wall)
        ET.SubElement(
            world,
            "geom",
            {"class": "collision"},
            name=f"obstacle_{o.name}",
            type="box",
            pos=_mm([x, y, 0.0]),
            euler=euler,
            size=_mm([*half_xy, o.thickness_m]),
        )
        ET.SubElement(
            world,
            "geom",
            {"class": "visual"},
            name=f"obstacle_{o.name}_vis",
            type="box",
            pos=_mm([x, y, o.thickness_m / 2]),
            euler=euler,
            size=_mm([*half_xy, o.thickness_m / 2]),
            material="obstacle",
        )

    return ModelInfo(
        xml=ET.tostring(root, encoding="unicode"),
        part_drag_N_s_m=part_drag,
        part_names=tuple(p.name for p in scene.parts),
        obstacle_names=tuple(o.name for o in scene.obstacles),
        **info,
    )


def _add_dish_wall(world: ET.Element, rig: Rig) -> None:
    """A ring of static boxes keeps every body inside the dish (collision only: it lies far
    outside the camera's view). The boxes reach as far below the floor as above it, so a deep
    impact is never resolved along the vertical (a box-box contact separates along its
    shallowest axis, which for a wall ending at the floor would be "down" once a robot is in
    deeper than its own 80 um thickness)."""
    n_wall, r_wall, wall_t = 48, rig.dish.radius_m, 1e-3
    half_len = 1.1 * math.pi * (r_wall + wall_t / 2) / n_wall
    for i in range(n_wall):
        a = 2 * math.pi * i / n_wall
        rc = r_wall + wall_t / 2
        ET.SubElement(
            world,
            "geom",
            {"class": "collision"},
            name=f"dish_wall{i}",
            type="box",
            pos=_mm([rc * math.cos(a), rc * math.sin(a), 0.0]),
            euler=_fmt([0, 0, a]),
            size=_mm([wall_t / 2, half_len, rig.dish.liquid_depth_m]),
        )


def _add_robot(world: ET.Element, asset: ET.Element, robot: Robot, rig: Rig, solref: str) -> dict:
    g = robot.geometry
    mu, h = rig.dish.fluid_viscosity_Pa_s, rig.substrate.film_gap_m
    rho_f = rig.dish.fluid_density_kg_m3
    shape = robot_shape(robot)
    frame, probe, disc = shape.frame, shape.probe, shape.probe_disc
    centroid = shape.centroid_m
    c_lin = shape.film_drag_N_s_m(mu, h)
    c_rot = mu * shape.polar_moment_m4 / h
    fr = g.fiducial_diameter / 2
    t = g.thickness

    rb = ET.SubElement(world, "body", name="robot", pos="0 0 0")
    # mass: silicon frame, Ni body, PDMS meander and body fiducial
    body_fid_c = (*g.body_fiducial, t + FIDUCIAL_HEIGHT_M / 2)
    fid_vol = math.pi * fr**2 * FIDUCIAL_HEIGHT_M
    pieces = [_with_volume(_piece_box(SILICON_DENSITY, b), b.volume_m3) for b in frame]
    pieces.append(_with_volume(_piece_box(NICKEL_DENSITY, shape.ni), shape.ni.volume_m3))
    pieces += [_with_volume(_piece_box(PDMS_DENSITY, b), b.volume_m3) for b in shape.spring]
    pieces.append(
        _with_volume(_piece_cylinder(PDMS_DENSITY, body_fid_c, fr, FIDUCIAL_HEIGHT_M), fid_vol)
    )
    mass, vol = _inertial(rb, pieces)
    rb.set("gravcomp", _fmt(rho_f * vol / mass))
    probe_pieces = _probe_pieces(shape, g)
    com_all = _mass_properties(pieces + probe_pieces)[1]
    com_xy = (float(com_all[0]), float(com_all[1]))
    for ax, name in ((0, "robot_x"), (1, "robot_y"), (2, "robot_z")):
        axis = [0, 0, 0]
        axis[ax] = 1
        c = c_lin * (VERTICAL_FILM_FACTOR if ax == 2 else 1.0)
        ET.SubElement(
            rb, "joint", name=name, type="slide", axis=_fmt(axis), damping=_fmt(c * U.DAMPING)
        )
    ET.SubElement(
        rb,
        "joint",
        name="robot_yaw",
        type="hinge",
        axis="0 0 1",
        pos=_mm([*centroid, 0]),
        damping=_fmt(c_rot * U.ROT_DAMPING),
    )
    # -- visual
    visual = {"class": "visual"}
    for b in frame:
        _geom_box(rb, b, material="silicon", **visual)
    _geom_box(rb, shape.ni, material="nickel", **visual)
    # the drawn spring (ufsmm_sim.spring_drawing): every piece (the outer legs bonded to the
    # frame, the U-turns, the corners and arms the probe carries) as the top faces of one
    # mesh on the body (spring_drawing.TOP_FACES says why the top suffices), at rest; the camera twin moves its vertices to the probe's deflection before
    # each render. One mesh is one draw call: as ~80 box geoms the spring cost llvmpipe ~10 us
    # each per render, ~0.8 ms of a 512 px window's ~3 ms
    drawing = spring_drawing(shape.spring_meander)
    verts, faces = box_mesh(drawing.corners((0.0, 0.0)), drawing.z[0] + drawing.z[1])
    ET.SubElement(
        asset,
        "mesh",
        name=SPRING_MESH,
        vertex=_mm(verts.ravel()),
        face=" ".join(str(int(i)) for i in faces.ravel()),
        inertia="shell",  # a surface (the pieces' top faces): no volume
    )
    ET.SubElement(
        rb, "geom", name=SPRING_MESH, type="mesh", mesh=SPRING_MESH, material="spring", **visual
    )
    _fiducial(rb, "fiducial_body", g.body_fiducial, fr, "fid_body", t)
    # -- collision: the frame and the spring's envelope meet parts and obstacles
    for b in (*frame, shape.spring_region):
        _geom_box(rb, b, name=f"{b.name}_col", **{"class": "robot_collision"})
    (fx, fy), (mu_slide, mu_spin) = floor_contact(shape, rig.substrate.friction, com_xy)
    ET.SubElement(
        rb,
        "geom",
        {"class": "foot"},
        name="foot",
        pos=_mm([fx, fy, FOOT_RADIUS_M]),
        friction=_fmt([mu_slide, mu_spin * U.LENGTH, 0.0]),
    )
    ET.SubElement(rb, "site", name="ni_centre", pos=_mm(shape.ni_centre_m), size="0.01")

    # probe on the two spring joints (robot frame axes)
    pb = ET.SubElement(rb, "body", name="probe", pos="0 0 0")
    disc_c = (disc[0], disc[1], t / 2)
    pmass, pvol = _inertial(pb, probe_pieces)
    pb.set("gravcomp", _fmt(rho_f * pvol / pmass))
    # Spring damping: the film drag of the probe on its own (mu A_probe / h), acting on the
    # probe's motion relative to the body (the probe's drag while translating with the body is
    # lumped into the body's slide damping). It sets the spring's relaxation time D / K.
    damp = [mu * shape.probe_area_m2 / h] * 2
    for k, lim, name, axis in zip(
        robot.k_N_per_m,
        robot.deflection_limit_m,
        ("spring_x", "spring_y"),
        ("1 0 0", "0 1 0"),
        strict=True,
    ):
        ET.SubElement(
            pb,
            "joint",
            name=name,
            type="slide",
            axis=axis,
            stiffness=_fmt(k * U.STIFFNESS),
            damping=_fmt(damp[0] * U.DAMPING),
            range=_mm([-lim, lim]),
            # the hard stop is silicon on silicon: as stiff as the contacts
            solreflimit=solref,
            solimplimit=CONTACT_SOLIMP,
        )
    for b in probe:
        _geom_box(pb, b, material="silicon", **visual)
    ET.SubElement(
        pb,
        "geom",
        visual,
        name="probe_disc",
        type="cylinder",
        pos=_mm(disc_c),
        size=_mm([disc[2], t / 2]),
        material="silicon",
    )
    _fiducial(pb, "fiducial_probe", g.probe_fiducial, fr, "fid_probe", t)
    # -- collision: what a part can reach (stem and end effector; the base and the disc lie
    # in the window behind the spring's envelope)
    for b in probe:
        if b.name != "probe_base":
            _geom_box(pb, b, name=f"{b.name}_col", **{"class": "probe_collision"})
    ET.SubElement(pb, "site", name="probe_tip", pos=_mm([0, g.probe_front_y, t / 2]), size="0.01")
    return {
        "robot_drag_N_s_m": c_lin,
        "robot_rot_drag_N_m_s": c_rot,
        "robot_hinge_m": (float(centroid[0]), float(centroid[1])),
        "ni_centre_m": tuple(float(v) for v in shape.ni_centre_m),
        "spring_damping_N_s_m": (damp[0], damp[1]),
        "floor_contact_m": (float(fx), float(fy)),
    }


def _probe_pieces(shape, g) -> list:
    """Material pieces of the probe: silicon boxes, the disc's part outside them (its area
    from the exact union, as a disc at its centre, so the mass is the material's), and the
    PDMS fiducial."""
    t = g.thickness
    fr = g.fiducial_diameter / 2
    pieces = [_with_volume(_piece_box(SILICON_DENSITY, b), b.volume_m3) for b in shape.probe]
    disc = shape.probe_disc
    disc_only_area = shape.probe_area_m2 - sum(4 * b.half[0] * b.half[1] for b in shape.probe)
    disc_r_eff = math.sqrt(max(disc_only_area, 0.0) / math.pi)
    pieces.append(
        _with_volume(
            _piece_cylinder(SILICON_DENSITY, (disc[0], disc[1], t / 2), disc_r_eff, t),
            disc_only_area * t,
        )
    )
    fid_c = (*g.probe_fiducial, t + FIDUCIAL_HEIGHT_M / 2)
    fid_vol = math.pi * fr**2 * FIDUCIAL_HEIGHT_M
    pieces.append(
        _with_volume(_piece_cylinder(PDMS_DENSITY, fid_c, fr, FIDUCIAL_HEIGHT_M), fid_vol)
    )
    return pieces


def _add_part(world: ET.Element, asset: ET.Element, p: PartSpec, rig: Rig) -> float:
    """A planar part (x/y slides and a yaw hinge about its centroid, film drag as damping, no
    floor contact); its collision prism carries its mass."""
    mu, h = rig.dish.fluid_viscosity_Pa_s, rig.substrate.film_gap_m
    x, y, th = p.pose
    body = ET.SubElement(
        world, "body", name=f"part_{p.name}", pos=_mm([x, y, 0]), euler=_fmt([0, 0, th])
    )
    body.set("gravcomp", _fmt(rig.dish.fluid_density_kg_m3 / p.density_kg_m3))
    c_lin = mu * p.area_m2 / h
    c_rot = mu * p.polar_area_moment_m4 / h
    # slides are declared in the body frame: rotate them back so they stay world-aligned
    rot = np.array([[math.cos(th), math.sin(th), 0], [-math.sin(th), math.cos(th), 0], [0, 0, 1]])
    for ax, name in ((0, "x"), (1, "y")):
        ET.SubElement(
            body,
            "joint",
            name=f"part_{p.name}_{name}",
            type="slide",
            axis=_fmt(rot[:, ax]),
            damping=_fmt(c_lin * U.DAMPING),
        )
    ET.SubElement(
        body,
        "joint",
        name=f"part_{p.name}_yaw",
        type="hinge",
        axis="0 0 1",
        damping=_fmt(c_rot * U.ROT_DAMPING),
    )
    t = p.thickness_m
    if p.shape in ("square", "rectangle"):
        sx = p.size_m[0]
        sy = p.size_m[1] if p.shape == "rectangle" else sx
        shapes = [{"type": "box", "pos": _mm([0, 0, t / 2]), "size": _mm([sx / 2, sy / 2, t / 2])}]
    elif p.shape == "disk":
        shapes = [
            {
                "type": "cylinder",
                "pos": _mm([0, 0, t / 2]),
                "size": _mm([p.size_m[0] / 2, t / 2]),
            }
        ]
    else:
        from ufsmm_sim.convex import convex_pieces

        v = p.outline_m()
        v = v - polygon_centroid(v)
        # MuJoCo meshes collide as their convex hull: a non-convex part (an L) is its convex
        # pieces, one mesh each (a convex polygon is one piece, named as before)
        pieces = convex_pieces(v)
        shapes = []
        for k, piece in enumerate(pieces):
            sfx = "" if len(pieces) == 1 else f"_{k}"
            verts = np.concatenate(
                [np.c_[piece, np.zeros(len(piece))], np.c_[piece, np.full(len(piece), t)]]
            )
            ET.SubElement(asset, "mesh", name=f"mesh_{p.name}{sfx}", vertex=_mm(verts.ravel()))
            shapes.append({"type": "mesh", "mesh": f"mesh_{p.name}{sfx}"})
    for k, shape in enumerate(shapes):
        sfx = "" if len(shapes) == 1 else f"_{k}"
        ET.SubElement(
            body,
            "geom",
            {"class": "collision"},
            name=f"part_{p.name}_geom{sfx}",
            density=_fmt(p.density_kg_m3 * U.DENSITY),
            **shape,
        )
        ET.SubElement(
            body,
            "geom",
            {"class": "visual"},
            name=f"part_{p.name}_vis{sfx}",
            material="part",
            **shape,
        )
    # drawn through-holes: backlight-coloured discs through the part and 1 um above it (the
    # renderer draws exact material colours, so they read as the bare backlight); visual
    # class only, so contacts and mass are those of the solid outline (PartSpec.holes_m)
    for k, (hx, hy, hd) in enumerate(p.holes_m):
        ET.SubElement(
            body,
            "geom",
            {"class": "visual"},
            name=f"part_{p.name}_hole{k}",
            type="cylinder",
            pos=_mm([hx, hy, (t + HOLE_RISE_M) / 2]),
            size=_mm([hd / 2, (t + HOLE_RISE_M) / 2]),
            material="floor",
        )
    return c_lin


def _fiducial(
    parent: ET.Element, name: str, centre, radius: float, material: str, z0: float
) -> None:
    """A circular PDMS fiducial disc (Fig. 2: diameter d2) at ``centre``, on top of ``z0``."""
    ET.SubElement(
        parent,
        "geom",
        {"class": "visual"},
        name=name,
        type="cylinder",
        pos=_mm([*centre, z0 + FIDUCIAL_HEIGHT_M / 2]),
        size=_mm([radius, FIDUCIAL_HEIGHT_M / 2]),
        material=material,
    )


def compile_model(info: ModelInfo):
    """Compile the MJCF text of :func:`build_model`.

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    return mujoco.MjModel.from_xml_string(info.xml)
