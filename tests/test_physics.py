"""Physics of the twin core: each test states the law it checks and the analytic number.

Notation: K spring stiffness, F force, c = mu_f A / h thin-film (Couette) drag of a body of
footprint area A on a liquid film of thickness h, W' apparent weight in water.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_raster import raster_moments

from ufsmm_sim import magnetics
from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend

G = 9.81


def robot_footprint_area_m2(robot_id: int = 3) -> float:
    """Footprint of frame + spring + probe, from a fine raster of the laid-out outline
    (tests/geometry_raster.py: independent of the model builder's polygon union). Until the
    per-robot layout (issues 13/14) this was a hand sum of the Fig. 2 boxes that left out the
    spring (7.6%) and counted the stem/disc overlap twice."""
    return raster_moments(load_robot(robot_id))[0]


def apparent_weight_N(sim: SimBackend) -> float:
    """Weight minus buoyancy of robot + probe: sum of m (1 - rho_f V / m) g over bodies."""
    m = sim.model
    w = 0.0
    for name in ("robot", "probe"):
        b = sim._mj.mj_name2id(m, sim._mj.mjtObj.mjOBJ_BODY, name)
        w += m.body_mass[b] * 1e-6 * (1 - m.body_gravcomp[b]) * G
    return w


def settle(sim: SimBackend, seconds: float) -> None:
    sim.step(round(seconds / sim.timestep_s) * sim.timestep_s)


@pytest.mark.parametrize("robot_id", [2, 3])
def test_spring_statics_deflection_is_force_over_k(robot_id):
    """Spring statics: a constant force F on the probe of a held robot deflects the spring
    by F / K per axis (Hooke), within 1%."""
    sim = SimBackend(robot=robot_id)
    k = sim.robot.k_N_per_m
    for f in (
        [0.5 * sim.robot.range_N[0], 0.0],
        [0.0, -0.5 * sim.robot.range_N[1]],
        [0.3 * sim.robot.range_N[0], 0.4 * sim.robot.range_N[1]],
    ):
        sim.reset()
        sim.apply_probe_force(f, hold_robot=True)
        settle(sim, 0.3)
        d = sim.state().deflection_m
        for axis in (0, 1):
            expected = f[axis] / k[axis]
            if expected == 0:
                assert abs(d[axis]) < 0.01 * max(abs(np.asarray(f) / k))
            else:
                assert d[axis] == pytest.approx(expected, rel=0.01)
        np.testing.assert_allclose(
            sim.state().probe_force_N, -np.asarray(f), atol=0.01 * np.abs(f).max()
        )


@pytest.mark.parametrize("robot_id", [2, 3])
def test_force_beyond_range_stops_at_hard_stop(robot_id):
    """A force of 1.5x the sensing range drives the probe into the frame: the deflection
    stops at range / K (the hard stop), not at 1.5 range / K."""
    sim = SimBackend(robot=robot_id)
    lim = sim.robot.deflection_limit_m
    sim.apply_probe_force([0.0, -1.5 * sim.robot.range_N[1]], hold_robot=True)
    settle(sim, 0.3)
    dy = sim.state().deflection_m[1]
    assert -lim[1] * 1.02 <= dy <= -lim[1] * 0.98


def test_film_drag_terminal_velocity():
    """Drag law (Couette flow in the film under the robot, FACTS 'What the numbers imply'):
    terminal speed v = (F - mu W') / (mu_f A / h). Robot 3, F = 20 uN, A from the Fig. 2
    geometry, h = 0.2 um, mu_f = 1e-3 Pa s. Within 10%."""
    sim = SimBackend(robot=3)
    rig = sim.rig
    c = rig.dish.fluid_viscosity_Pa_s * robot_footprint_area_m2() / rig.substrate.film_gap_m
    f = 20e-6
    v_expected = (f - rig.substrate.friction * apparent_weight_N(sim)) / c
    sim.apply_robot_force([f, 0.0, 0.0], at_centroid=True)
    settle(sim, 0.05)
    # soft-contact chatter modulates the speed by ~4% step to step: average 0.1 s
    vs = []
    for _ in range(200):
        sim.step(sim.timestep_s)
        vs.append(np.hypot(*sim.centroid_velocity()))
    v = float(np.mean(vs))
    assert v == pytest.approx(v_expected, rel=0.10)
    assert 1e-3 < v < 1e-2  # mm/s regime of the rig's videos, not Stokes' 2 m/s


def test_static_friction_holds_below_threshold():
    """Coulomb friction: a pull of 0.5 mu W' does not slide the robot (free-drag motion would
    be F / c * 0.5 s ~ 60 um); 2 mu W' slides it at (F - mu W') / c within 20%."""
    sim = SimBackend(robot=3)
    mu_w = sim.rig.substrate.friction * apparent_weight_N(sim)
    settle(sim, 0.05)
    x0 = np.array(sim.robot_pose()[:2])
    sim.apply_robot_force([0.5 * mu_w, 0.0, 0.0], at_centroid=True)
    settle(sim, 0.5)
    moved = np.hypot(*(np.array(sim.robot_pose()[:2]) - x0))
    assert moved < 1e-6
    sim.apply_robot_force([2 * mu_w, 0.0, 0.0], at_centroid=True)
    settle(sim, 0.1)
    x1 = np.array(sim.robot_pose()[:2])
    settle(sim, 0.2)
    v = np.hypot(*(np.array(sim.robot_pose()[:2]) - x1)) / 0.2
    c = sim.info.robot_drag_N_s_m
    assert v == pytest.approx(mu_w / c, rel=0.2)


def test_coil_pulls_robot_and_turns_it_to_the_field():
    """A soft magnet is pulled toward the energised coil and turns its long axis (robot y)
    to the field: +y coil at 2 A -> the robot moves to +y and theta -> 0 from 0.4 rad.
    (2 A and 200 um since the iron-core rig of issue 14: ~13 uN and ~1.5 mm/s here.)"""
    sim = SimBackend(robot=3)
    sim.reset(pose=(0.0, 0.0, 0.4))
    sim.set_currents([0.0, 0.0, 2.0, 0.0])
    settle(sim, 0.3)
    x, y, th = sim.robot_pose()
    assert y > 200e-6 and abs(x) < 0.2 * y
    assert abs(th) < math.radians(1)


def test_spring_force_balances_magnetic_pull_against_wall():
    """Robot 2 pulled into a fixed wall by the +y coil: at rest, spring force K * deflection
    equals the magnetic pull less at most the Coulomb friction mu W' (force balance).
    (3 A for 1 s since the iron-core rig of issue 14: ~30 uN, at the wall after ~0.3 s.)"""
    scene = SceneSpec(obstacles=(ObstacleSpec("wall", (2e-3, 200e-6), (0.0, 1.4e-3, 0.0)),))
    sim = SimBackend(robot=2, scene=scene)
    sim.set_currents([0.0, 0.0, 3.0, 0.0])
    settle(sim, 1.0)
    st = sim.state()
    fmag = st.magnetic_force_N[1]
    fspring = st.probe_force_N[1]
    mu_w = sim.rig.substrate.friction * apparent_weight_N(sim)
    assert fspring > 10e-6
    assert fmag - mu_w - 0.02 * fmag <= fspring <= fmag + 0.02 * fmag
    np.testing.assert_allclose(st.probe_force_N, -sim.robot.k_N_per_m * st.deflection_m)


def test_magnetic_force_in_sim_matches_magnetics_module():
    """The force applied in the physics step (cached, extrapolated field) equals the
    magnetics module's (m . grad) B evaluated afresh at the Ni centre, within 0.5%."""
    sim = SimBackend(robot=3)
    sim.reset(pose=(1e-3, -0.5e-3, 0.3))
    sim.set_currents([0.5, 0.0, 1.2, 0.0])
    sim.step(0.0405)  # 81 steps: the cache has been refreshed and extrapolated
    applied = np.array(sim._last_wrench[0])
    fresh, _, _ = sim.magnetic_wrench()
    # one step of motion separates the two evaluations (~3 um), negligible at this scale
    np.testing.assert_allclose(applied[:2], fresh[:2], atol=5e-3 * np.hypot(*fresh[:2]))
    assert np.hypot(*fresh[:2]) > 1e-6


def pushing_scene() -> SceneSpec:
    return SceneSpec(
        parts=(PartSpec("p1", "square", (150e-6,), (0.0, 0.9e-3, 0.0)),),
        obstacles=(ObstacleSpec("wall", (1e-3, 100e-6), (0.0, 1.2e-3, 0.0)),),
    )


def test_contacts_do_not_sink_more_than_2um():
    """Robot 2 pushes a 150 um SU-8 square into a wall with 50 uN (its experiments' top
    force): at rest every contact (probe-part, part-wall, bodies-floor) penetrates < 2 um,
    and the spring carries the 50 uN."""
    sim = SimBackend(robot=2, scene=pushing_scene())
    sim.apply_robot_force([0.0, 50e-6, 0.0])
    settle(sim, 0.3)
    d, m = sim.data, sim.model
    assert d.ncon > 0
    for i in range(d.ncon):
        assert d.contact[i].dist > -2e-3, sim._mj.mj_id2name(
            m, sim._mj.mjtObj.mjOBJ_GEOM, d.contact[i].geom2
        )
    assert sim.state().probe_force_N[1] == pytest.approx(50e-6, rel=0.03)
    assert -2e-6 < sim.part_height("p1") < 5e-6


def random_run(seed: int, seconds: float) -> tuple[np.ndarray, float, float, SimBackend]:
    """Random currents every 25 ms (up to 1.5 A per coil) with four parts. Returns the
    trajectory, the deepest penetration between movable bodies (robot, probe, parts) and
    the deepest into the 1 mm dish wall, in metres."""
    rng = np.random.default_rng(seed)
    scene = SceneSpec(
        parts=tuple(
            PartSpec(
                f"p{i}",
                "square",
                (150e-6,),
                (rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), 0.0),
            )
            for i in range(3)
        )
        + (
            PartSpec(
                "tri",
                "polygon",
                vertices_m=((0, 0), (200e-6, 0), (100e-6, 170e-6)),
                pose=(1.5e-3, 0, 0),
            ),
        )
    )
    sim = SimBackend(robot=3, scene=scene)
    sim.reset(pose=(0.0, -1.5e-3, 0.0))
    worst_bodies = worst_wall = 0.0
    traj = []
    names = sim.model.names
    wall_geoms = {
        i
        for i in range(sim.model.ngeom)
        if names[sim.model.name_geomadr[i] :].split(b"\0", 1)[0].startswith(b"dish_wall")
    }
    floor = sim._mj.mj_name2id(sim.model, sim._mj.mjtObj.mjOBJ_GEOM, "floor")
    for _ in range(int(seconds / 0.025)):
        sim.set_currents(rng.uniform(-1, 1, 4) * 1.5)
        for _ in range(10):
            sim.step(0.0025)
            d = sim.data
            for k in range(d.ncon):
                con = d.contact[k]
                if floor in (con.geom1, con.geom2):
                    continue
                dist = con.dist / 1e3
                if con.geom1 in wall_geoms or con.geom2 in wall_geoms:
                    worst_wall = min(worst_wall, dist)
                else:
                    worst_bodies = min(worst_bodies, dist)
        traj.append(d.qpos.copy())
    return np.array(traj), worst_bodies, worst_wall, sim


def test_determinism_same_inputs_same_trajectory():
    """Same seed and commands -> bitwise identical trajectories (no hidden global state)."""
    a = random_run(7, 1.0)[0]
    b = random_run(7, 1.0)[0]
    np.testing.assert_array_equal(a, b)


def test_ten_seconds_of_random_currents_no_nan_no_tunnelling():
    """10 s of random currents with four parts: the state stays finite, no contact between
    robot, probe and parts penetrates deeper than 10 um (a 150 um part would have to be
    crossed to tunnel), the 1 mm dish wall is never entered deeper than 100 um even when the
    robot hits it near a coil (up to ~15 mm/s at these currents), and every body ends inside
    the dish."""
    traj, worst_bodies, worst_wall, sim = random_run(3, 10.0)
    assert np.all(np.isfinite(traj))
    assert worst_bodies > -10e-6
    assert worst_wall > -100e-6
    r = sim.rig.dish.radius_m
    assert np.hypot(*sim.robot_pose()[:2]) < r
    for p in sim.state().parts:
        assert np.hypot(*p.pose[:2]) < r


def test_no_mujoco_warnings():
    """MuJoCo counts warnings (bad inertia, contact buffer, instability) in data.warning;
    after a contact-rich push none may have fired."""
    sim = SimBackend(robot=2, scene=pushing_scene())
    sim.set_currents([0.0, 0.0, 2.0, 0.0])
    settle(sim, 0.5)
    assert [int(w.number) for w in sim.data.warning] == [0] * len(sim.data.warning)


@pytest.mark.parametrize(
    "currents, match",
    [
        ([math.nan, 0, 0, 0], "finite"),
        ([math.inf, 0, 0, 0], "finite"),
        ([3.5, 0, 0, 0], "exceeds its limit"),
        ([2.9, 2.9, 2.9, 0], "supply limit"),
        ([1, 2, 3], "shape"),
    ],
)
def test_bad_currents_are_errors(currents, match):
    sim = SimBackend(robot=3)
    with pytest.raises(ValueError, match=match):
        sim.set_currents(currents)


def test_bad_step_and_pose_are_errors():
    sim = SimBackend(robot=3)
    with pytest.raises(ValueError, match="multiple of the time step"):
        sim.step(0.00073)
    with pytest.raises(ValueError, match="outside the dish"):
        sim.reset(pose=(0.05, 0.0, 0.0))
    with pytest.raises(ValueError, match="hard stops"):
        sim.set_deflection((0.0, 1e-3))
    with pytest.raises(ConfigError, match="valid ids"):
        SimBackend(robot=9)


def test_magnetic_model_is_divergence_and_curl_free_at_robot():
    """Sanity at the robot's working point: the default rig's gradient has zero trace and is
    symmetric (div B = 0, curl B = 0 in the coil-free dish). The gradient is a 10 um central
    difference (~1e-6 relative error), so 1e-5 of |G| is the bound; a model that is not
    solenoidal would be off at order 1."""
    rig = load_rig()
    _, g = rig.coils.field_gradient(np.array([[1e-3, 2e-3, 1e-4]]), [1.0, 0.3, 2.0, 0.0])
    scale = np.abs(g).max()
    assert abs(np.trace(g[0])) < 1e-5 * scale
    assert np.abs(g[0] - g[0].T).max() < 1e-5 * scale
    assert magnetics.SoftMagnet().m_sat == pytest.approx(300e-6 * 555e-6 * 100e-6 * 4.85e5)
    assert load_robot(3).geometry.ni_thickness == pytest.approx(100e-6)


@pytest.mark.parametrize("effector", ["t_bar", "fork", "paddle"])
def test_end_effector_variants_build_and_push(effector):
    """The three end-effector designs of Sec. II compile, render no warnings, and their
    spring obeys Hooke's law like the default (F / K within 1%)."""
    import dataclasses

    robot = dataclasses.replace(load_robot(3), end_effector=effector)
    sim = SimBackend(robot=robot)
    f = [0.0, -0.4 * robot.range_N[1]]
    sim.apply_probe_force(f, hold_robot=True)
    settle(sim, 0.3)
    assert sim.state().deflection_m[1] == pytest.approx(f[1] / robot.k_N_per_m[1], rel=0.01)
    names = {sim.model.geom(i).name for i in range(sim.model.ngeom)}
    assert ("probe_prong_l" in names) == (effector == "fork")
    assert [int(w.number) for w in sim.data.warning] == [0] * len(sim.data.warning)


# ------------------------------------------------------------------------------ held magnetics


class _StepRecorder:
    """Records every physics step the held magnetics take (the compiled loop's ``rec`` rows,
    :func:`ufsmm_sim.hold_loop.run_holds`; steps of holds it undid are dropped): before each
    step the Ni centre's pose, the currents, the wrench MuJoCo applies in the step
    (xfrc_applied, and the yaw spring at the true heading) and the pose the hold evaluated
    it at."""

    def __init__(self, sim: SimBackend, n: int) -> None:
        self._sim = sim
        sim._hold_rec = np.zeros((n, 16))
        self.rows: list[tuple] = []

    def step(self, dt: float) -> None:
        sim = self._sim
        i0 = int(sim._hold_i[10])
        sim.step(dt)
        for r in sim._hold_rec[i0 : int(sim._hold_i[10])]:
            px, py, pz, th = r[:4]
            k_yaw = r[10] / 1e12  # sim torque units per N m
            force = r[4:7] / 1e9
            tz = r[9] / 1e12 - k_yaw * (th - r[11])  # total z moment about the centre of mass
            pred = tuple(r[12:15])
            self.rows.append(((px, py, pz, th), sim._currents.copy(), force, tz, pred, int(r[15])))


def _exact_wrench(sim, currents, px, py, pz, th):
    """Force (N) and total z moment about the centre of mass (N m) from the exact coil model
    at a pose (no map, no hold)."""
    B, G = sim.rig.coils.field_gradient([px, py, pz], currents)
    F, tau = magnetics.magnetic_wrench_planar(sim.magnet, th, B[0].tolist(), G[0].tolist())
    c, s = math.cos(th), math.sin(th)
    nx, ny, _ = sim._ni
    cx, cy = sim._com
    rx, ry = c * (nx - cx) - s * (ny - cy), s * (nx - cx) + c * (ny - cy)
    return np.array(F), tau[2] + rx * F[1] - ry * F[0]


def test_held_magnetics_stay_within_their_error_bound():
    """The held wrench (evaluated once per hold of up to 32 steps; the aligning torque as an
    implicit yaw spring) against the exact per-step wrench at the body's true pose, with
    random currents (up to 1.8 A per coil, a new command every 100 ms) and four parts, every
    step recorded: (1) in holds
    of 2 or more steps the evaluation pose lies within HOLD_POSITION_M = 5 um and
    HOLD_HEADING_RAD = 2 mrad of the true pose at every step (single steps are evaluated at
    the step's predicted mid-point, like a per-step scheme); (2) at 150 random steps the
    force error is within what the pose deviation allows, |dF/dp| dp + |dF/dtheta| dtheta +
    1e-5 |F| (field map) with dp, dtheta the bounds (holds) or 1.1 x the actual deviation
    (single steps), derivatives by differences of the exact model at the true pose; the z
    moment about the centre of mass likewise. (This schedule keeps the robot turning and
    twisting against four parts, so most holds are short; see the next test for the steady
    case.)"""
    from ufsmm_sim.sim import HOLD_HEADING_RAD, HOLD_POSITION_M

    rng = np.random.default_rng(12)
    parts = tuple(
        PartSpec(
            f"p{i}",
            "square",
            (150e-6,),
            (rng.uniform(-1e-3, 1e-3), rng.uniform(0.3e-3, 1.2e-3), 0.0),
        )
        for i in range(4)
    )
    sim = SimBackend(robot=2, scene=SceneSpec(parts=parts))
    sim.reset(pose=(0.0, -0.6e-3, 0.0))
    rec = _StepRecorder(sim, 1200)
    for _ in range(6):  # 0.6 s: turns, free runs, pushes; commands held for 4 frames
        sim.set_currents(rng.uniform(-1.8, 1.8, 4))
        for _ in range(4):
            rec.step(0.025)
    rows = rec.rows
    assert len(rows) == 1200

    def dev(r):
        return math.hypot(r[0][0] - r[4][0], r[0][1] - r[4][1]), abs(r[0][3] - r[4][2])

    held = [r for r in rows if r[5] > 1]
    assert len(held) > 900, len(held)
    assert max(dev(r)[0] for r in held) <= HOLD_POSITION_M
    assert max(dev(r)[1] for r in held) <= HOLD_HEADING_RAD
    h, ht = 1e-5, 1e-3
    for i in rng.choice(len(rows), 150, replace=False):
        (px, py, pz, th), cur, f_app, tz_app, _, k = rows[i]
        dp, dth = (HOLD_POSITION_M, HOLD_HEADING_RAD) if k > 1 else (1.1 * d for d in dev(rows[i]))

        def w(dx=0.0, dy=0.0, dt=0.0, cur=cur, px=px, py=py, pz=pz, th=th):
            return _exact_wrench(sim, cur, px + dx, py + dy, pz, th + dt)

        f_ex, tz_ex = w()
        (fxp, txp), (fxm, txm) = w(dx=h), w(dx=-h)
        (fyp, typ), (fym, tym) = w(dy=h), w(dy=-h)
        (ftp, ttp), (ftm, ttm) = w(dt=ht), w(dt=-ht)
        grad_f = math.hypot(np.linalg.norm(fxp - fxm), np.linalg.norm(fyp - fym)) / (2 * h)
        bound_f = grad_f * dp + np.linalg.norm(ftp - ftm) / (2 * ht) * dth
        assert np.linalg.norm(f_app - f_ex) <= bound_f + 1e-5 * np.linalg.norm(f_ex) + 1e-13
        grad_t = math.hypot(txp - txm, typ - tym) / (2 * h)
        bound_t = grad_t * dp + abs(ttp - ttm) / (2 * ht) * dth
        assert abs(tz_app - tz_ex) <= bound_t + 1e-5 * abs(tz_ex) + 1e-19


def test_held_magnetics_outside_the_field_map_use_the_exact_coil_model():
    """Where the field map does not reach, the compiled hold loop stops, the backend
    evaluates the exact coil model at the hold's mid-point and the loop goes on with it
    (ufsmm_sim.hold_loop.NEED_EXACT). With the map's reach cut to nothing every hold takes
    that path: the robot's path over 0.3 s of a pull and turn matches the map-served run
    within what the map's interpolation error (< 1e-5 of |B| and |G|) allows over ~0.1 mm
    of travel (a few nm), and every hold counted one exact evaluation."""
    paths = []
    for exact in (False, True):
        sim = SimBackend(robot=2)
        sim.reset(pose=(0.3e-3, -0.2e-3, 0.4))
        fm = sim._fieldmap
        if exact:
            sim._k_map[2] = 1.0  # the map's last usable cell index: no cell qualifies
        n0 = fm.exact_evaluations
        sim.set_currents([0.0, 0.9, 1.4, 0.0])
        for _ in range(12):
            sim.step(0.025)
        st = sim.hold_stats
        evaluations = fm.exact_evaluations - n0
        if exact:
            assert evaluations == st["holds"] + st["rejected"], (evaluations, st)
        else:
            assert evaluations == 0
        paths.append(sim.state().robot_pose)
    travel = np.hypot(*(paths[0][:2] - np.array([0.3e-3, -0.2e-3])))
    assert travel > 50e-6, travel  # the pull moved it
    assert np.hypot(*(paths[1][:2] - paths[0][:2])) < 1e-5 * travel + 1e-9
    assert abs(paths[1][2] - paths[0][2]) < 1e-6


def test_held_magnetics_save_work_when_settled():
    """Holds save work where the robot spends its time: pushing a row of parts into a wall
    (the benchmark scene: ~0.45 s of approach at ~1 mm/s, then the push), more than 10
    physics steps per evaluation of the magnetics over 1 s."""
    parts = tuple(
        PartSpec(f"p{i}", "square", (150e-6,), (0.0, 0.9e-3 + i * 160e-6, 0.0)) for i in range(4)
    )
    wall = ObstacleSpec(
        "wall", (1e-3, 100e-6), (0.0, 0.9e-3 + 3 * 160e-6 + 75e-6 + 10e-6 + 50e-6, 0.0)
    )
    sim = SimBackend(robot=2, scene=SceneSpec(parts=parts, obstacles=(wall,)))
    sim.reset(pose=(0.0, -0.3e-3, 0.0))
    sim.set_currents([0.0, 0.0, 1.5, 0.0])
    settle(sim, 1.0)
    st = sim.hold_stats
    assert st["steps"] == 2000 and st["steps"] / st["holds"] > 10
    assert sim.state().probe_force_N[1] > 3e-6  # in contact: pushing


def test_held_magnetics_follow_the_exact_per_step_motion(monkeypatch):
    """The held magnetics (default) move the robot as the exact model recomputed at every
    step does (the per-step scheme with its unit-field cache refreshed every step): a pull
    and turn, then a push of a part into a wall, 0.6 s, ~1.1 mm of travel; the robot's path
    agrees within 2 um (a 1e-3 force error over the travel) and the final probe force
    within the hold's stated bound, 2e-3 of the force (README: the held pose stays within
    5 um and 2 mrad of the true one). With the single-point floor contact of the planar
    pushing model (which opens and closes from step to step) it was 1.4e-3 here; with the
    first wave's contacts under 1e-3."""
    import ufsmm_sim.sim as sim_module

    scene = SceneSpec(
        parts=(PartSpec("p1", "square", (150e-6,), (0.0, 0.9e-3, 0.0)),),
        obstacles=(ObstacleSpec("wall", (1e-3, 100e-6), (0.0, 1.2e-3, 0.0)),),
    )
    out = {}
    for mode in ("hold", "per_step"):
        if mode == "per_step":
            monkeypatch.setattr(sim_module, "FIELD_CACHE_RADIUS_M", 0.0)
        sim = SimBackend(robot=2, scene=scene)
        sim.magnetics_mode = mode
        sim.reset(pose=(0.2e-3, -0.5e-3, 0.3))
        path = []
        for cur in ([0.0, 0.0, 2.0, 0.0], [0.5, 0.0, 2.5, 0.0], [0.0, 0.0, 3.0, 0.0]):
            sim.set_currents(cur)
            for _ in range(8):
                sim.step(0.025)
                path.append(sim.robot_pose()[:2])
        out[mode] = (np.array(path), sim.state().probe_force_N[1])
    assert out["hold"][1] > 20e-6
    assert np.max(np.linalg.norm(out["hold"][0] - out["per_step"][0], axis=1)) < 2e-6
    assert out["hold"][1] == pytest.approx(out["per_step"][1], rel=2e-3)


@pytest.mark.parametrize(
    "bound, rate, dt, expected",
    [
        (3.75e-6, 1e-3, 5e-4, 7),  # 1 mm/s, 0.5 ms steps: 0.5 um a step, 7 whole steps
        (7.5e-3, 0.5, 5e-4, 30),  # 0.5 rad/s: 0.25 mrad a step
        (3.75e-6, 0.0, 5e-4, 10**9),  # at rest: no bound from the motion
        (7.5e-3, 1e-321, 5e-4, 10**9),  # denormal rate: rate * dt underflows to 0.0
        (7.5e-3, 5e-310, 5e-4, 10**9),  # denormal rate: the quotient overflows
    ],
)
def test_hold_length_bound_survives_denormal_rates(bound, rate, dt, expected):
    """The held magnetics' step count within a travel bound (``sim._steps_within``): the
    whole steps of the quotient, and no ZeroDivisionError or OverflowError when the rate is
    a denormal float (the console's twin at rest produced one: a heading rate that made
    ``rate * dt`` exactly zero and killed its loop in CI)."""
    from ufsmm_sim.sim import _steps_within

    assert _steps_within(bound, rate, dt) == expected
