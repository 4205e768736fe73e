"""MJCF builder: robot catalog entry + rig + scene -> MuJoCo model, in sim units.

The model is authored here in SI and converted with :mod:`ufsmm_sim.units` on the way out
(mm / mg / s; see that module for why). Design choices, each derived in the README's physics
section:

* **Planar bodies.** The robot and every part have world-aligned x/y/z slide joints and a yaw
  hinge: they slide and turn on the dish floor and can lift off it, but do not tip (the film
  and their own flatness keep them flat; tipping is outside the paper's scope).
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
  catalog stiffness ``Kx, Ky`` and joint limits at the hard stop (``range / K``). The probe's
  real mass (~8 ug) makes the spring mode ~3e4 rad/s, which an explicit stiffness update
  cannot follow at 0.5 ms steps (PITFALLS).
* **Contacts.** Bits: floor 1, rigid objects 2, probe 4. The probe touches parts and
  obstacles but not the floor (friction on the probe would bias the force reading) nor its
  own robot. Contact softness is set by ``solref``/``solimp`` below, chosen so a pushed part
  sinks < 2 um into the probe at the largest forces of the experiments (tests check it).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from ufsmm_sim import units as U
from ufsmm_sim.catalog import Rig, Robot
from ufsmm_sim.geometry import Box, robot_shape
from ufsmm_sim.scene import PartSpec, SceneSpec

SILICON_DENSITY = 2329.0
NICKEL_DENSITY = 8908.0
PDMS_DENSITY = 970.0
GRAVITY = 9.81

# Colours of the twin's rendered scene as transmittance x backlight (RGB 0-1, before the
# camera twin's vignetting and noise). Transmitted light can be no brighter than the bare
# backlight, so every colour stays at or below BACKGROUND_RGB. OpenCV HSV (H 0-179) of each
# is in the comment; ufsmm_sim.tracking.colours holds the tracker's ranges around them and a
# test checks every one of them on rendered frames.
BACKGROUND_RGB = (0.78, 0.78, 0.78)  # V 199
SPRING_RGB = {
    "light_red": (0.78, 0.36, 0.45),  # H 174 S 137 V 199  (pink, as on the real rig)
    "dark_red": (0.55, 0.07, 0.14),  # H 176 S 223 V 140
    "light_blue": (0.40, 0.55, 0.80),  # H 109 S 128 V 204
    "dark_blue": (0.10, 0.20, 0.60),  # H 114 S 212 V 153
}
FIDUCIAL_RGB = {
    "red": (0.80, 0.24, 0.02),  # H 8 S 249 V 204: orange-red, ~12 hue units from the springs
    "green": (0.10, 0.65, 0.25),  # H 68 S 216 V 166
}
SILICON_RGB = (0.07, 0.07, 0.08)
NICKEL_RGB = (0.04, 0.04, 0.04)
PART_RGBA = (0.16, 0.16, 0.18, 1.0)  # SU-8 parts: dark, slightly lighter than silicon
OBSTACLE_RGBA = (0.05, 0.05, 0.06, 1.0)

# Where each fiducial colour sits. Fig. 6c's spring mask also picks up the probe fiducial
# (the dot between the meanders), so the probe fiducial shares the spring's red family; the
# body fiducial (3) is drawn green. FACTS: "which colour sits where is not stated".
PROBE_FIDUCIAL = "red"
BODY_FIDUCIAL = "green"

# Contact softness (sim units: s, dimensionless). solref[0] must be >= 2 timesteps.
OBJECT_FRICTION = 0.15  # Si / SU-8 side walls in liquid; not measured in the paper
CONTACT_SOLIMP = "0.99 0.9999 0.0005 0.5 2"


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


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def _mm(v) -> str:
    return _fmt(np.asarray(v, dtype=float) * U.LENGTH)


def _geom_box(parent: ET.Element, b: Box, **attrs) -> ET.Element:
    return ET.SubElement(
        parent, "geom", name=b.name, type="box", pos=_mm(b.centre), size=_mm(b.half), **attrs
    )


def _rgba(rgb, a=1.0) -> str:
    return _fmt([*rgb, a])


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
    g = robot.geometry
    dt = rig.timestep_s
    mu, h = rig.dish.fluid_viscosity_Pa_s, rig.substrate.film_gap_m
    rho_f = rig.dish.fluid_density_kg_m3
    fric = rig.substrate.friction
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
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size=_mm([dish_half, dish_half, 1e-3]),
        material="floor",
        contype="1",
        conaffinity="0",
        priority="1",
        friction=_fmt([fric, 0.0, 0.0]),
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

    # dish wall: a ring of static boxes keeps every body inside the dish
    n_wall, r_wall, wall_t = 48, rig.dish.radius_m, 1e-3
    half_len = 1.1 * math.pi * (r_wall + wall_t / 2) / n_wall
    for i in range(n_wall):
        a = 2 * math.pi * i / n_wall
        rc = r_wall + wall_t / 2
        ET.SubElement(
            world,
            "geom",
            name=f"dish_wall{i}",
            type="box",
            pos=_mm([rc * math.cos(a), rc * math.sin(a), rig.dish.liquid_depth_m / 2]),
            euler=_fmt([0, 0, a]),
            size=_mm([wall_t / 2, half_len, rig.dish.liquid_depth_m / 2]),
            material="obstacle",
            contype="2",
            conaffinity="6",
            group="2",
        )

    # ---- robot -----------------------------------------------------------------------------
    shape = robot_shape(robot)
    frame, probe, disc = shape.frame, shape.probe, shape.probe_disc
    centroid = shape.centroid_m
    c_lin = shape.film_drag_N_s_m(mu, h)
    c_rot = mu * shape.polar_moment_m4 / h
    rb = ET.SubElement(world, "body", name="robot", pos="0 0 0")
    for ax, name in ((0, "robot_x"), (1, "robot_y"), (2, "robot_z")):
        axis = [0, 0, 0]
        axis[ax] = 1
        ET.SubElement(
            rb, "joint", name=name, type="slide", axis=_fmt(axis), damping=_fmt(c_lin * U.DAMPING)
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
    col = {"contype": "2", "conaffinity": "3", "group": "0"}
    for b in frame:
        _geom_box(rb, b, material="silicon", density=_fmt(SILICON_DENSITY * U.DENSITY), **col)
    ni_c, ni = shape.ni_centre_m, shape.ni
    _geom_box(rb, ni, material="nickel", density=_fmt(NICKEL_DENSITY * U.DENSITY), **col)
    vis = {"contype": "0", "conaffinity": "0", "group": "1"}
    springs = shape.spring
    for b in springs:
        _geom_box(rb, b, material="spring", density=_fmt(PDMS_DENSITY * U.DENSITY), **vis)
    fr = g.fiducial_diameter / 2
    _fiducial(rb, "fiducial_body", g.body_fiducial, fr, "fid_body", g.thickness, vis)
    ET.SubElement(rb, "site", name="ni_centre", pos=_mm(ni_c), size="0.01")
    fid_vol = math.pi * fr**2 * FIDUCIAL_HEIGHT_M
    body_mv = [
        (SILICON_DENSITY, sum(_vol(b) for b in frame)),
        (NICKEL_DENSITY, _vol(ni)),
        (PDMS_DENSITY, sum(_vol(b) for b in springs) + fid_vol),
    ]
    rb.set("gravcomp", _fmt(_buoyancy(body_mv, rho_f)))

    # probe on the two spring joints (robot frame axes)
    pb = ET.SubElement(rb, "body", name="probe", pos="0 0 0")
    probe_geoms_vol = (
        sum(8 * b.half[0] * b.half[1] * b.half[2] for b in probe)
        + math.pi * disc[2] ** 2 * g.thickness
    )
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
    pcol = {"contype": "4", "conaffinity": "0", "group": "0"}
    for b in probe:
        _geom_box(pb, b, material="silicon", density=_fmt(SILICON_DENSITY * U.DENSITY), **pcol)
    ET.SubElement(
        pb,
        "geom",
        name="probe_disc",
        type="cylinder",
        pos=_mm([disc[0], disc[1], g.thickness / 2]),
        size=_mm([disc[2], g.thickness / 2]),
        material="silicon",
        density=_fmt(SILICON_DENSITY * U.DENSITY),
        **pcol,
    )
    _fiducial(pb, "fiducial_probe", g.probe_fiducial, fr, "fid_probe", g.thickness, vis)
    pb.set(
        "gravcomp",
        _fmt(_buoyancy([(SILICON_DENSITY, probe_geoms_vol), (PDMS_DENSITY, fid_vol)], rho_f)),
    )
    ET.SubElement(
        pb, "site", name="probe_tip", pos=_mm([0, g.probe_front_y, g.thickness / 2]), size="0.01"
    )

    # ---- parts -----------------------------------------------------------------------------
    part_drag = {}
    for p in scene.parts:
        part_drag[p.name] = _add_part(world, asset, p, mu, h, rho_f)
    # ---- obstacles -------------------------------------------------------------------------
    for o in scene.obstacles:
        x, y, th = o.pose
        ET.SubElement(
            world,
            "geom",
            name=f"obstacle_{o.name}",
            type="box",
            pos=_mm([x, y, o.thickness_m / 2]),
            euler=_fmt([0, 0, th]),
            size=_mm([o.size_m[0] / 2, o.size_m[1] / 2, o.thickness_m / 2]),
            material="obstacle",
            contype="2",
            conaffinity="6",
        )

    xml = ET.tostring(root, encoding="unicode")
    return ModelInfo(
        xml=xml,
        robot_drag_N_s_m=c_lin,
        robot_rot_drag_N_m_s=c_rot,
        robot_hinge_m=(float(centroid[0]), float(centroid[1])),
        ni_centre_m=tuple(float(v) for v in ni_c),
        spring_damping_N_s_m=(damp[0], damp[1]),
        part_drag_N_s_m=part_drag,
        part_names=tuple(p.name for p in scene.parts),
        obstacle_names=tuple(o.name for o in scene.obstacles),
    )


def _add_part(
    world: ET.Element, asset: ET.Element, p: PartSpec, mu: float, h: float, rho_f: float
) -> float:
    x, y, th = p.pose
    body = ET.SubElement(
        world, "body", name=f"part_{p.name}", pos=_mm([x, y, 0]), euler=_fmt([0, 0, th])
    )
    body.set("gravcomp", _fmt(rho_f / p.density_kg_m3))
    c_lin = mu * p.area_m2 / h
    c_rot = mu * p.polar_area_moment_m4 / h
    # slides are declared in the body frame: rotate them back so they stay world-aligned
    rot = np.array([[math.cos(th), math.sin(th), 0], [-math.sin(th), math.cos(th), 0], [0, 0, 1]])
    for ax, name in ((0, "x"), (1, "y"), (2, "z")):
        axis = rot[:, ax] if ax < 2 else np.array([0, 0, 1.0])
        ET.SubElement(
            body,
            "joint",
            name=f"part_{p.name}_{name}",
            type="slide",
            axis=_fmt(axis),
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
    attrs = {
        "material": "part",
        "density": _fmt(p.density_kg_m3 * U.DENSITY),
        "contype": "2",
        "conaffinity": "7",
    }
    t = p.thickness_m
    if p.shape in ("square", "rectangle"):
        sx = p.size_m[0]
        sy = p.size_m[1] if p.shape == "rectangle" else sx
        ET.SubElement(
            body,
            "geom",
            name=f"part_{p.name}_geom",
            type="box",
            pos=_mm([0, 0, t / 2]),
            size=_mm([sx / 2, sy / 2, t / 2]),
            **attrs,
        )
    elif p.shape == "disk":
        ET.SubElement(
            body,
            "geom",
            name=f"part_{p.name}_geom",
            type="cylinder",
            pos=_mm([0, 0, t / 2]),
            size=_mm([p.size_m[0] / 2, t / 2]),
            **attrs,
        )
    else:
        from ufsmm_sim.convex import convex_pieces

        v = p.outline_m()
        v = v - _polygon_centroid(v)
        # MuJoCo meshes collide as their convex hull: a non-convex part (an L) is its convex
        # pieces, one mesh each (a convex polygon is one piece, named as before)
        pieces = convex_pieces(v)
        for k, piece in enumerate(pieces):
            sfx = "" if len(pieces) == 1 else f"_{k}"
            verts = np.concatenate(
                [np.c_[piece, np.zeros(len(piece))], np.c_[piece, np.full(len(piece), t)]]
            )
            ET.SubElement(asset, "mesh", name=f"mesh_{p.name}{sfx}", vertex=_mm(verts.ravel()))
            ET.SubElement(
                body,
                "geom",
                name=f"part_{p.name}_geom{sfx}",
                type="mesh",
                mesh=f"mesh_{p.name}{sfx}",
                **attrs,
            )
    return c_lin


FIDUCIAL_HEIGHT_M = 2e-6  # a thin PDMS disc on top of the silicon


def _fiducial(
    parent: ET.Element, name: str, centre, radius: float, material: str, z0: float, attrs: dict
) -> None:
    """A circular PDMS fiducial disc (Fig. 2: diameter d2) at ``centre``, on top of ``z0``."""
    ET.SubElement(
        parent,
        "geom",
        name=name,
        type="cylinder",
        pos=_mm([*centre, z0 + FIDUCIAL_HEIGHT_M / 2]),
        size=_mm([radius, FIDUCIAL_HEIGHT_M / 2]),
        material=material,
        density=_fmt(PDMS_DENSITY * U.DENSITY),
        **attrs,
    )


def _vol(b: Box) -> float:
    return b.volume_m3


def _buoyancy(mass_volume: list[tuple[float, float]], rho_fluid: float) -> float:
    """gravcomp of a body made of (density, volume) pieces: displaced / actual mass."""
    mass = sum(rho * v for rho, v in mass_volume)
    return rho_fluid * sum(v for _, v in mass_volume) / mass


def _polygon_centroid(v: np.ndarray) -> np.ndarray:
    x, y = v.T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([np.sum((x + x1) * c), np.sum((y + y1) * c)]) / (6 * a)


def compile_model(info: ModelInfo):
    """Compile the MJCF text of :func:`build_model`.

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    return mujoco.MjModel.from_xml_string(info.xml)
