"""SimBackend: the MuJoCo twin of the rig behind the :class:`~ufsmm_sim.backend.Backend`
interface.

The magnetic force ``(m . grad) B`` and torque ``m x B`` on the Ni body are applied as a
*hold* over ``k`` physics steps (``rig.timestep_s``, 0.5 ms by default), which MuJoCo then
advances natively (``mj_step(m, d, nstep=k)``): the force through ``xfrc_applied`` at the
body's centre of mass (with the lever arm of the Ni centre), evaluated at the hold's
predicted mid-point from the precomputed field map (:mod:`ufsmm_sim.magnetics.fieldmap`); the
aligning torque as a yaw-joint stiffness and spring reference linearised there, so that the
``discrete`` integrator treats it implicitly. ``k`` keeps the evaluation pose within
:data:`HOLD_POSITION_M` and :data:`HOLD_HEADING_RAD` of the true pose at every step of the hold
(from the velocity at its start; checked at its end, and a hold that broke the bound is undone
and redone shorter). The loop over holds runs compiled (:mod:`ufsmm_sim.hold_loop`); the
error bound and the measured cost are in :mod:`ufsmm_sim.magnetics` ("Speed") and
benchmarks/results/physics.md.
``magnetics_mode = "per_step"`` restores the previous scheme (the wrench recomputed in Python
every step from per-coil unit fields cached every :data:`FIELD_CACHE_RADIUS_M` and extrapolated
linearly; the torque explicit), kept as the benchmark's reference.

All public methods take and return SI; :mod:`ufsmm_sim.units` converts at this boundary.
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np

from ufsmm_sim import units as U
from ufsmm_sim.backend import N_COILS, PartState, State, validate_currents
from ufsmm_sim.catalog import Rig, Robot, load_rig, load_robot
from ufsmm_sim.geometry import check_deflection, ni_magnet
from ufsmm_sim.hold_loop import DONE, NEED_BLOCKS, run_holds

# the held magnetics' bounds, re-exported (their definitions live with the loop)
from ufsmm_sim.hold_loop import HOLD_HEADING_RAD as HOLD_HEADING_RAD
from ufsmm_sim.hold_loop import HOLD_MAX_STEPS as HOLD_MAX_STEPS
from ufsmm_sim.hold_loop import HOLD_POSITION_M as HOLD_POSITION_M
from ufsmm_sim.hold_loop import steps_within as _steps_within  # noqa: F401 (tests)
from ufsmm_sim.magnetics import magnetic_wrench_planar
from ufsmm_sim.magnetics.fieldmap import BLOCK, shared_field_map
from ufsmm_sim.model import ModelInfo, build_model, compile_model
from ufsmm_sim.scene import SceneSpec

FIELD_CACHE_RADIUS_M = 50e-6
"""``per_step`` mode: refresh radius of the per-coil unit-field cache, m."""

HOLD_DAMPING_FACTOR = 1e6
"""How much a held robot's in-plane film damping is raised (``apply_probe_force``)."""


def _locked(method):
    """Run ``method`` under the backend's data lock. The console steps the twin in its loop
    thread while other threads read its state, reset it or grab a frame; MuJoCo's ``mjData``
    is not safe to read while ``mj_step`` writes it (a contact list read mid-step raised
    IndexError). ``set_currents`` stays unlocked: the watchdog's zeroing must not wait for a
    step, and replacing the currents array is atomic."""

    @functools.wraps(method)
    def run(self, *args, **kwargs):
        with self._data_lock:
            return method(self, *args, **kwargs)

    return run


class SimBackend:
    """The digital twin: MuJoCo physics, coil magnetics and (lazily) the camera twin.

    Parameters
    ----------
    robot : int or Robot
        Catalog id (1-7) or a :class:`~ufsmm_sim.catalog.Robot` (e.g. recalibrated).
    rig : Rig, str, Path or None
        Rig configuration, a rig YAML path, or None for the default rig.
    seed : int
        Seeds the camera noise; the physics itself is deterministic.
    scene : SceneSpec, optional
        Parts and obstacles.
    ni_moment_scale : float
        Multiplies the Ni body's volume (hence its moment), the parameter ``fit`` identifies
        when the real body is thicker or more magnetic than Fig. 2 suggests. Defaults to the
        rig file's ``fitted.ni_moment_scale`` or 1.

    Examples
    --------
    >>> sim = SimBackend(robot=3)
    >>> sim.reset(pose=(0.0, 0.0, 0.0))
    >>> sim.set_currents([0.0, 0.0, 1.0, 0.0])   # pull towards the +y coil
    >>> sim.step(0.5)
    >>> sim.state().robot_pose   # moved towards +y
    """

    n_coils = N_COILS
    has_truth = True

    def __init__(
        self,
        robot: int | Robot = 3,
        rig: Rig | str | None = None,
        seed: int = 0,
        scene: SceneSpec | None = None,
        ni_moment_scale: float | None = None,
    ) -> None:
        import mujoco

        self._data_lock = threading.RLock()
        self._mj = mujoco
        self.robot: Robot = robot if isinstance(robot, Robot) else load_robot(robot)
        self.rig: Rig = rig if isinstance(rig, Rig) else load_rig(rig)
        self.scene = scene or SceneSpec()
        self.seed = int(seed)
        scale = self.rig.fitted.ni_moment_scale if ni_moment_scale is None else ni_moment_scale
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"ni_moment_scale must be finite and > 0, got {scale!r}")
        self.magnet = ni_magnet(self.robot, scale)
        self.info: ModelInfo = build_model(self.robot, self.rig, self.scene)
        self.model = compile_model(self.info)
        self.data = mujoco.MjData(self.model)
        self._ids()
        self._currents = np.zeros(N_COILS)
        self._cache_p = None
        self._camera = None
        # external test forces (apply_probe_force / apply_robot_force), sim units; reset() clears
        self._extra_force = np.zeros(3)
        self._extra_torque = np.zeros(3)
        self._init_magnetics()
        self.reset()

    # ---------------------------------------------------------------------------------- set-up
    def _ids(self) -> None:
        mj, m = self._mj, self.model

        def jadr(name: str) -> int:
            return int(m.jnt_qposadr[mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)])

        def vadr(name: str) -> int:
            return int(m.jnt_dofadr[mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)])

        self._q_robot = [jadr(n) for n in ("robot_x", "robot_y", "robot_z", "robot_yaw")]
        self._v_robot = [vadr(n) for n in ("robot_x", "robot_y", "robot_z", "robot_yaw")]
        self._q_spring = [jadr("spring_x"), jadr("spring_y")]
        self._v_spring = [vadr("spring_x"), vadr("spring_y")]
        self._body_robot = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "robot")
        self._body_probe = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "probe")
        self._hinge = np.array(self.info.robot_hinge_m)  # body frame, m
        self._com = np.asarray(m.body_ipos[self._body_robot][:2]) / U.LENGTH  # body frame, m
        self._ni = np.array(self.info.ni_centre_m)
        self._parts = []
        for name in self.info.part_names:
            bid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, f"part_{name}")
            q = [jadr(f"part_{name}_{a}") for a in ("x", "y", "yaw")]  # planar: no z joint
            p0 = np.asarray(m.body_pos[bid]) / U.LENGTH
            spec = next(p for p in self.scene.parts if p.name == name)
            self._parts.append((name, bid, q, p0, spec.pose[2]))
        self._k = self.robot.k_N_per_m
        self._free_damping = m.dof_damping[[self._v_robot[i] for i in (0, 1, 3)]].copy()

    # ------------------------------------------------------------------------------ interface
    @_locked
    def reset(
        self,
        pose: tuple[float, float, float] | None = None,
        parts: dict[str, tuple[float, float, float]] | None = None,
    ) -> None:
        """Zero the coils and every external force, put the robot at ``pose`` (default: dish
        centre, heading 0) with an undeflected spring, resting on the floor, and the parts at
        their scene poses (or the given ``parts`` poses, name -> ``(x_m, y_m, theta_rad)``)."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        pose = (0.0, 0.0, 0.0) if pose is None else tuple(float(v) for v in pose)
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be 3 finite numbers (x_m, y_m, theta_rad), got {pose!r}")
        self._check_in_dish(pose[:2], "robot pose")
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        hx, hy = self._hinge
        # hinge at h (body frame): world(p) = q + h + R (p - h)  =>  origin = q + h - R h
        qx = x - hx + (c * hx - s * hy)
        qy = y - hy + (s * hx + c * hy)
        qa = self._q_robot
        d.qpos[qa[0]], d.qpos[qa[1]], d.qpos[qa[2]], d.qpos[qa[3]] = (
            qx * U.LENGTH,
            qy * U.LENGTH,
            0.0,
            th,
        )
        unknown = set(parts or {}) - {p[0] for p in self._parts}
        if unknown:
            raise KeyError(
                f"unknown part(s) {sorted(unknown)}; parts are {[p[0] for p in self._parts]}"
            )
        for name, _bid, q, p0, th0 in self._parts:
            if parts and name in parts:
                px, py, pth = (float(v) for v in parts[name])
                d.qpos[q[0]] = (px - p0[0]) * U.LENGTH
                d.qpos[q[1]] = (py - p0[1]) * U.LENGTH
                d.qpos[q[2]] = pth - th0
        self._currents = np.zeros(N_COILS)
        self._extra_force = np.zeros(3)
        self._extra_torque = np.zeros(3)
        self._hold(False)
        self._cache_p = None
        self._hold_keep = False
        mj.mj_forward(m, d)

    def set_currents(self, currents_A) -> None:
        """Command coil currents (+x, -x, +y, -y), A.

        Raises
        ------
        ValueError
            Wrong shape, NaN/inf, above a coil's ``max_current_A`` or the rig's
            ``total_max_current_A``. Nothing is clamped.
        """
        coils = self.rig.coils
        cur = validate_currents(currents_A, coils.max_current_A, coils.total_max_current_A)
        if np.array_equal(cur, self._currents):
            return  # the same currents: the held magnetics' state (hold length) stays valid
        # A small change (< 10 % of the largest current) keeps part of the hold length: the
        # velocity it was sized from changes little (the end-of-hold check still decides).
        scale = float(np.max(np.abs(self._currents)))
        self._hold_keep = scale > 0.0 and float(np.max(np.abs(cur - self._currents))) < 0.1 * scale
        self._currents = cur
        self._cache_p = None

    @_locked
    def step(self, dt_s: float) -> None:
        """Integrate the physics for ``dt_s`` seconds.

        ``dt_s`` must be a positive multiple of the rig time step (within 1e-6 of a step);
        a camera period of 25 ms is 50 steps of 0.5 ms.
        """
        ts = self.rig.timestep_s
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        n = round(dt_s / ts)
        if n < 1 or abs(n * ts - dt_s) > 1e-6 * ts:
            raise ValueError(f"dt_s = {dt_s} s is not a multiple of the time step {ts} s")
        if self.magnetics_mode not in ("hold", "per_step"):
            raise ValueError(
                f"magnetics_mode = {self.magnetics_mode!r}; allowed: 'hold', 'per_step'"
            )
        if self.magnetics_mode == "per_step":
            mj, m, d = self._mj, self.model, self.data
            for _ in range(n):
                self._apply_magnetics()
                mj.mj_step(m, d)
        else:
            self._run_held(n)
        self._check_finite()

    @_locked
    def state(self) -> State:
        """Ground truth now (SI; see :class:`~ufsmm_sim.backend.State`)."""
        d = self.data
        x, y, th = self.robot_pose()
        va = self._v_robot
        c, s = math.cos(th), math.sin(th)
        w = d.qvel[va[3]]
        hx, hy = self._hinge
        # origin velocity = slide velocity + w x (origin - hinge), origin - hinge = -R h
        rhx, rhy = -(c * hx - s * hy), -(s * hx + c * hy)
        vx = d.qvel[va[0]] / U.LENGTH - w * rhy
        vy = d.qvel[va[1]] / U.LENGTH + w * rhx
        defl = np.array([d.qpos[self._q_spring[0]], d.qpos[self._q_spring[1]]]) / U.LENGTH
        F, tau, B = self._last_wrench
        parts = tuple(PartState(name, self.part_pose(name)) for name, *_ in self._parts)
        return State(
            t_s=float(d.time),
            robot_pose=np.array([x, y, th]),
            robot_vel=np.array([vx, vy, w]),
            deflection_m=defl,
            probe_force_N=-self._k * defl,
            contact_force_N=self._probe_contact_force(c, s),
            magnetic_force_N=np.array(F),
            magnetic_torque_Nm=np.array(tau),
            field_T=np.array(B),
            currents_A=self._currents.copy(),
            parts=parts,
        )

    @_locked
    def grab_frame(self, roi=None):
        """Render the overhead camera at the current instant, the full sensor or only the
        window ``roi`` = ``(col0, row0, w, h)`` (see :mod:`ufsmm_sim.camera`)."""
        return self.camera.grab(roi)

    @property
    def camera(self):
        """The camera twin (created on first use: rendering needs an OpenGL context)."""
        if self._camera is None:
            from ufsmm_sim.camera import CameraTwin

            self._camera = CameraTwin(self, seed=self.seed)
        return self._camera

    def close(self) -> None:
        """Zero the coils and free the renderer. Safe to call twice."""
        self._currents = np.zeros(N_COILS)
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    def __enter__(self) -> SimBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------- twin-only API
    @property
    def timestep_s(self) -> float:
        return self.rig.timestep_s

    def robot_pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, theta_rad)`` of the robot frame origin, from the joint positions."""
        d, qa = self.data, self._q_robot
        th = float(d.qpos[qa[3]])
        c, s = math.cos(th), math.sin(th)
        hx, hy = self._hinge
        x = d.qpos[qa[0]] / U.LENGTH + hx - (c * hx - s * hy)
        y = d.qpos[qa[1]] / U.LENGTH + hy - (s * hx + c * hy)
        return float(x), float(y), th

    def part_pose(self, name: str) -> np.ndarray:
        """``(x_m, y_m, theta_rad)`` of a part's centroid."""
        for pname, _bid, q, p0, th0 in self._parts:
            if pname == name:
                d = self.data
                return np.array(
                    [
                        p0[0] + d.qpos[q[0]] / U.LENGTH,
                        p0[1] + d.qpos[q[1]] / U.LENGTH,
                        th0 + d.qpos[q[2]],
                    ]
                )
        raise KeyError(f"no part {name!r}; parts are {[p[0] for p in self._parts]}")

    def part_height(self, name: str) -> float:
        """Height of a part's base above the floor, m (negative: sunk in), read from the
        body's world position (parts are planar, so 0 unless the model changes)."""
        return float(self.data.xpos[self._part_body(name)][2] / U.LENGTH)

    def part_tilt(self, name: str) -> float:
        """Angle between a part's axis and the vertical, rad (from the body's orientation)."""
        return _tilt(self.data.xmat[self._part_body(name)])

    def robot_height(self) -> float:
        """Height of the robot's base above the floor, m."""
        return float(self.data.qpos[self._q_robot[2]] / U.LENGTH)

    def robot_tilt(self) -> float:
        """Angle between the robot's axis and the vertical, rad."""
        return _tilt(self.data.xmat[self._body_robot])

    def _part_body(self, name: str) -> int:
        for pname, bid, *_ in self._parts:
            if pname == name:
                return bid
        raise KeyError(f"no part {name!r}; parts are {[p[0] for p in self._parts]}")

    @_locked
    def set_deflection(self, deflection_m) -> None:
        """Set the spring deflection kinematically (robot frame, m), e.g. for rendering a
        given force; must lie within the hard stops."""
        dx, dy = check_deflection(self.robot, deflection_m)
        self.data.qpos[self._q_spring[0]] = dx * U.LENGTH
        self.data.qpos[self._q_spring[1]] = dy * U.LENGTH
        self.data.qvel[self._v_spring] = 0.0
        self._mj.mj_forward(self.model, self.data)

    def apply_probe_force(self, force_N, hold_robot: bool = False) -> None:
        """Apply a constant external force on the probe, robot frame at the current heading,
        N (until changed).

        With ``hold_robot`` the robot is held as by a calibration fixture while the probe
        pushes its end-effector: its body receives the equal and opposite force on the same
        line of action (through the probe's centre of mass at the deflection the force will
        reach, F / K within the hard stops, so the pair has no net force or torque at
        equilibrium), and its in-plane film damping is raised :data:`HOLD_DAMPING_FACTOR`-fold
        until the next ``reset`` or unheld call, so the spring's loading transient (the body
        takes the whole reaction before the spring has) cannot slide or turn it (it did, by
        ~4 um and ~7 mrad, once the robot had one honest floor contact).
        """
        mj, m, d = self._mj, self.model, self.data
        fx, fy = (float(v) for v in force_N)
        th = self.robot_pose()[2]
        c, s = math.cos(th), math.sin(th)
        fw = np.array([c * fx - s * fy, s * fx + c * fy, 0.0])
        d.xfrc_applied[self._body_probe, :3] = fw * U.FORCE
        self._hold(hold_robot)
        if hold_robot:
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            lim = self.robot.deflection_limit_m
            d_eq = np.clip(np.array([fx, fy]) / self._k, -lim, lim)
            d_now = np.array([d.qpos[q] for q in self._q_spring]) / U.LENGTH
            dd = d_eq - d_now
            shift = np.array([c * dd[0] - s * dd[1], s * dd[0] + c * dd[1], 0.0])
            lever = (d.xipos[self._body_probe] - d.xipos[self._body_robot]) / U.LENGTH + shift
            self._extra_force = -fw * U.FORCE
            self._extra_torque = np.cross(lever, -fw) * U.TORQUE
        else:
            self._extra_force = np.zeros(3)
            self._extra_torque = np.zeros(3)

    def _hold(self, on: bool) -> None:
        """Raise (or restore) the robot's x, y and yaw damping for a held robot."""
        dofs = [self._v_robot[i] for i in (0, 1, 3)]
        self.model.dof_damping[dofs] = self._free_damping * (HOLD_DAMPING_FACTOR if on else 1.0)

    def apply_robot_force(
        self, force_N, at_centroid: bool = False, torque_z_Nm: float = 0.0
    ) -> None:
        """Apply a constant external force (world frame, N) on the robot in addition to the
        magnetic one (tests: drag, friction and pushing laws). It acts at the centre of mass,
        or with ``at_centroid`` at the footprint centroid, where the film drag acts (no
        turning); ``torque_z_Nm`` adds a torque about the vertical (e.g. a heading hold
        standing in for the field's aligning torque)."""
        vals = [float(v) for v in force_N]
        if not 2 <= len(vals) <= 3 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"force_N must be 2 or 3 finite numbers (N), got {force_N!r}")
        if not math.isfinite(torque_z_Nm):
            raise ValueError(f"torque_z_Nm must be finite, got {torque_z_Nm!r}")
        f = np.array(vals + [0.0] * (3 - len(vals)))
        self._hold(False)
        self._extra_force = f * U.FORCE
        self._extra_torque = np.array([0.0, 0.0, torque_z_Nm * U.TORQUE])
        if at_centroid:
            mj, m, d = self._mj, self.model, self.data
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            x, y, th = self.robot_pose()
            c, s = math.cos(th), math.sin(th)
            hx, hy = self._hinge
            centroid = np.array([x + c * hx - s * hy, y + s * hx + c * hy, 0.0])
            lever = centroid - d.xipos[self._body_robot] / U.LENGTH
            lever[2] = 0.0
            self._extra_torque = self._extra_torque + np.cross(lever, f) * U.TORQUE

    def drag_centre_position(self) -> np.ndarray:
        """Dish-frame position of the footprint centroid (the drag centre), m (2,)."""
        x, y, th = self.robot_pose()
        c, s = math.cos(th), math.sin(th)
        hx, hy = self._hinge
        return np.array([x + c * hx - s * hy, y + s * hx + c * hy])

    def centroid_velocity(self) -> np.ndarray:
        """Velocity of the footprint centroid (the drag centre), world frame, m/s (2,)."""
        va = self._v_robot
        return np.array([self.data.qvel[va[0]], self.data.qvel[va[1]]]) / U.LENGTH

    def magnetic_wrench(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Force (N), torque (N*m) and field (T) on the Ni body at the current pose and
        currents, world frame (computed afresh, no cache)."""
        x, y, th = self.robot_pose()
        c, s = math.cos(th), math.sin(th)
        nx, ny, nz = self._ni
        p = np.array([x + c * nx - s * ny, y + s * nx + c * ny, nz + self.robot_height()])
        B, G = self.rig.coils.field_gradient(p[None, :], self._currents)
        F, tau = magnetic_wrench_planar(self.magnet, th, B[0].tolist(), G[0].tolist())
        return np.array(F), np.array(tau), B[0]

    # ------------------------------------------------------------------------------- physics
    magnetics_mode: str = "hold"
    """``"hold"`` (default: wrench held over sub-steps, torque implicit) or ``"per_step"``
    (the previous scheme, the benchmark's reference)."""

    def _init_magnetics(self) -> None:
        """Field map, yaw-joint handles and counters of the held magnetics."""
        mj, m = self._mj, self.model
        self._fieldmap = shared_field_map(self.rig.coils, float(self._ni[2]))
        self._field = self._fieldmap.cursor()  # this simulator's evaluator of the shared map
        self._amps = np.zeros(self.rig.coils.n_sheets)
        j = mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, "robot_yaw")
        self._j_yaw = j
        self._qs_yaw = int(m.jnt_qposadr[j])
        self._k0_yaw = float(m.jnt_stiffness[j])  # the model's own (0 for the default build)
        self._r0_yaw = float(m.qpos_spring[self._qs_yaw])
        sig = mj.mjtState.mjSTATE_INTEGRATION
        self._state_sig = int(sig)
        self._hold_state = np.empty(mj.mj_stateSize(m, sig))
        self._hold_keep = False  # set_currents: keep part of the hold length (small change)
        self._hold_extra = None
        # the compiled loop's state (ufsmm_sim.hold_loop: layout in its docstring)
        self._hold_i = np.zeros(11, dtype=np.int64)
        self._hold_i[0] = 1
        self._hold_i[5] = self._hold_i[6] = -1
        self._hold_f = np.zeros(16)
        self._hold_rec = np.zeros((0, 16))  # tests: rows to record (hold_loop.run_holds)
        self._k_ext = np.zeros(12)
        self._k_tile = np.zeros((16, 16))
        self._k_scratch = np.zeros(32)
        # addresses and views the loop works on (the model and data live as long as self)
        self._m_addr, self._d_addr = int(m._address), int(self.data._address)
        self._hold_state_addr = int(self._hold_state.ctypes.data)
        self._opt_dt = float(m.opt.timestep)
        self._qpos_v, self._qvel_v = self.data.qpos, self.data.qvel
        self._xfrc_v = self.data.xfrc_applied[self._body_robot]
        self._k_qi = np.array([*self._q_robot, *self._v_robot], dtype=np.int64)
        self._k_hinge = np.array(self._hinge, dtype=float)[:2]
        self._k_ni = np.array(self._ni, dtype=float)[:3]
        self._k_com = np.array(self._com, dtype=float)[:2]
        mg = self.magnet
        self._k_magnet = np.array([*mg.n_eff, mg.Ms, mg.volume_m3], dtype=float)
        fm = self._fieldmap
        self._k_map = np.array([fm.x0, fm._inv_h, fm._lim, fm.z_m, fm.max_dz_m])

    def _run_held(self, n: int) -> None:
        """``n`` physics steps with the held magnetics (:func:`ufsmm_sim.hold_loop.run_holds`;
        this builds the field map's blocks and supplies exact fields where it asks)."""
        ist = self._hold_i
        if self._cache_p is None or self._hold_extra is not self._extra_force:
            # new currents, reset or new external force: amplitudes, and restart small
            self._amps = np.ascontiguousarray(self.rig.coils.amplitudes(self._currents)[0])
            self._cache_p = ()
            self._hold_extra = self._extra_force
            ist[0] = max(1, int(ist[0]) // 4) if self._hold_keep else 1
            self._hold_keep = False
            ist[1] = 0  # no previous hold to estimate the velocity from
            ist[5] = ist[6] = -1  # the cached cell's tile holds other amplitudes
            ist[7] = 0
        fm, d, m = self._fieldmap, self.data, self.model
        idle = not self._currents.any()
        left = n
        while left > 0:
            code, left = run_holds(
                left, self._m_addr, self._d_addr, self._hold_state_addr, self._state_sig,
                float(d.time), self._opt_dt, self.rig.timestep_s,
                self._qpos_v, self._qvel_v, self._xfrc_v, m.jnt_stiffness, m.qpos_spring,
                self._k_qi, self._j_yaw, self._qs_yaw, self._k0_yaw, self._r0_yaw,
                self._k_hinge, self._k_ni, self._k_com, self._k_magnet,
                self._extra_force, self._extra_torque, idle, self._amps,
                fm._data, fm._done, self._k_map, BLOCK,
                self._k_tile, self._k_scratch, ist, self._hold_f, self._k_ext, self._hold_rec,
            )  # fmt: skip
            if code == NEED_BLOCKS:
                fm._ensure(int(ist[8]), int(ist[9]))
            elif code != DONE:  # outside the map: the exact coil model at the point
                fm.exact_evaluations += 1
                bs, gs = fm.system.sheet_fields_and_gradients(self._hold_f[13:16].tolist())
                self._k_ext[:3] = self._amps @ bs[0]
                self._k_ext[3:] = self._amps @ gs[0].reshape(-1, 9)
                ist[7] = 1

    @property
    def hold_stats(self) -> dict[str, int]:
        """Counters of the held magnetics: holds run, steps covered, holds undone."""
        ist = self._hold_i
        return {"holds": int(ist[2]), "steps": int(ist[3]), "rejected": int(ist[4])}

    @property
    def _last_wrench(self) -> tuple[tuple[float, ...], ...]:
        """The last magnetic force (N), torque (N m) and field (T) applied, world frame."""
        f = self._hold_f[4:13].tolist()
        return tuple(f[:3]), tuple(f[3:6]), tuple(f[6:9])

    @_last_wrench.setter
    def _last_wrench(self, value) -> None:
        F, tau, B = value
        self._hold_f[4:13] = [*F, *tau, *B]

    def _apply_magnetics(self) -> None:
        """``per_step`` mode: the wrench for the next step (explicit torque), from per-coil
        unit fields cached every :data:`FIELD_CACHE_RADIUS_M` and extrapolated linearly."""
        d, qa = self.data, self._q_robot
        m = self.model
        m.jnt_stiffness[self._j_yaw] = self._k0_yaw
        m.qpos_spring[self._qs_yaw] = self._r0_yaw
        th = d.qpos[qa[3]]
        c, s = math.cos(th), math.sin(th)
        hx, hy = self._hinge
        ox = d.qpos[qa[0]] / U.LENGTH + hx - (c * hx - s * hy)
        oy = d.qpos[qa[1]] / U.LENGTH + hy - (s * hx + c * hy)
        oz = d.qpos[qa[2]] / U.LENGTH
        nx, ny, nz = self._ni
        px, py, pz = ox + c * nx - s * ny, oy + s * nx + c * ny, oz + nz
        cp = self._cache_p
        if (
            not cp
            or (px - cp[0]) ** 2 + (py - cp[1]) ** 2 + (pz - cp[2]) ** 2 > FIELD_CACHE_RADIUS_M**2
        ):
            Bk, Gk = self.rig.coils.unit_fields(np.array([px, py, pz]), self._currents)
            self._cache_p = (px, py, pz)
            self._cache_B = (self._currents @ Bk).tolist()
            self._cache_G = np.tensordot(self._currents, Gk, axes=1).tolist()
            cp = self._cache_p
        G = self._cache_G
        dx, dy, dz = px - cp[0], py - cp[1], pz - cp[2]
        B0 = self._cache_B
        B = [B0[i] + G[i][0] * dx + G[i][1] * dy + G[i][2] * dz for i in range(3)]
        F, tau = magnetic_wrench_planar(self.magnet, th, B, G)
        self._last_wrench = (F, tau, B)
        # xfrc_applied acts at the body's centre of mass: add the lever arm of the Ni centre
        cx, cy = self._com
        comx, comy = ox + c * cx - s * cy, oy + s * cx + c * cy
        rx, ry = px - comx, py - comy
        tz = tau[2] + rx * F[1] - ry * F[0]
        fs, ts, e, et = U.FORCE, U.TORQUE, self._extra_force, self._extra_torque
        xf = d.xfrc_applied[self._body_robot]
        xf[0], xf[1], xf[2] = F[0] * fs + e[0], F[1] * fs + e[1], F[2] * fs + e[2]
        xf[3], xf[4], xf[5] = tau[0] * ts + et[0], tau[1] * ts + et[1], tz * ts + et[2]

    def _probe_contact_force(self, c: float, s: float) -> np.ndarray:
        """Sum of contact forces on the probe from other bodies, robot frame, N."""
        mj, m, d = self._mj, self.model, self.data
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            b1, b2 = m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]
            if self._body_probe not in (b1, b2):
                continue
            mj.mj_contactForce(m, d, i, f6)
            fw = con.frame.reshape(3, 3).T @ f6[:3]  # contact frame -> world
            # MuJoCo's contact force acts on geom2 (normal from geom1 to geom2)
            total += fw if b2 == self._body_probe else -fw
        fx, fy = total[0] / U.FORCE, total[1] / U.FORCE
        return np.array([c * fx + s * fy, -s * fx + c * fy])

    def _check_in_dish(self, xy, what: str) -> None:
        r = math.hypot(*xy)
        if r > self.rig.dish.radius_m:
            raise ValueError(
                f"{what} {tuple(xy)} m lies outside the dish (radius {self.rig.dish.radius_m} m)"
            )

    def _check_finite(self) -> None:
        if not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError(
                f"simulation diverged at t = {self.data.time:.4f} s (non-finite state); "
                "check the rig time step and stiffness"
            )


def _tilt(xmat) -> float:
    """Angle of a body's z axis from the world vertical, rad (``xmat`` row-major 3 x 3)."""
    return float(math.acos(max(-1.0, min(1.0, float(xmat[8])))))
