"""The held magnetics' step loop, compiled (issue 18).

:class:`~ufsmm_sim.sim.SimBackend` integrates with the magnetic wrench *held* over runs of
physics steps (its module docstring states the scheme and its error bounds). One hold is:
choose its length ``k`` from the body's speed and turn rate, evaluate the wrench once at the
predicted mid-point of the hold's path (field and gradient from the interpolated field map,
the soft magnet's force, torque and aligning stiffness), write it into MuJoCo (force and
lever torque into ``xfrc_applied``, the aligning torque as the yaw joint's spring), step ``k``
times, check the end pose against the bounds and undo the hold (``mj_setState``) if it broke
them. :func:`run_holds` runs that loop in one compiled call (Numba, no GIL), calling
MuJoCo's C ``mj_step`` / ``mj_getState`` / ``mj_setState`` directly (the same shared library
the ``mujoco`` bindings load, on the raw ``mjModel`` / ``mjData`` addresses).

Why: a robot turning fast (random env actions, up to 0.5 rad per 25 ms control step) needs
~37 holds per control step under the 2 mrad heading bound, and the Python loop cost ~39 us
per hold against ~9 us for a one-step ``mj_step`` (measured: 1.44 ms per env step, 696
steps/s). The physics and its bounds are unchanged.

What stays in Python (:meth:`SimBackend.step`): the reset of the hold state on new currents,
a new external force or a reset; building the field map's blocks the loop reaches (the loop
returns :data:`NEED_BLOCKS` with the cell) and the exact field where the map does not reach
(it returns :data:`NEED_EXACT` with the point; the caller evaluates the coil model there and
calls again with it). Both returns leave the loop's state exactly as before the hold.

State arrays shared with the caller (all updated in place):

``ist`` (int64, 11): hold length to try next, previous hold's start valid (0/1), holds run,
steps covered, holds undone, cached cell i, cached cell j (-1: none), exact field supplied
(0/1), the cell whose blocks are needed (i, j), rows recorded.
``fst`` (float64, 16): previous hold's start x, y, heading, time; the last wrench F (3),
tau (3), B (3) (N, N m, T); the point where an exact field is needed (3).
``ext`` (float64, 12): the exact field (3) and gradient (9, row-major) supplied at that point.
``rec`` (float64, (R, 16)): if R > 0, one row per physics step taken (holds undone dropped):
the Ni centre's pose before the step (x, y, z, heading), the robot's ``xfrc_applied`` (6, sim
units), the yaw joint's stiffness and spring reference (sim units), the pose the wrench was
evaluated at (x, y, heading) and the hold's length: what the tests check the stated error
bounds on. Recording stops when R rows are full.
"""

from __future__ import annotations

import glob
import math
import os

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types

from ufsmm_sim import units as U
from ufsmm_sim.magnetics.softmagnet import planar_wrench_core

__all__ = [
    "HOLD_HEADING_RAD",
    "HOLD_MAX_STEPS",
    "HOLD_POSITION_M",
    "NEED_BLOCKS",
    "NEED_EXACT",
    "run_holds",
    "steps_within",
    "weights16",
]

HOLD_POSITION_M = 5e-6
"""Largest distance between the pose the held wrench was evaluated at and the Ni centre's
true position at any step of the hold, m."""

HOLD_HEADING_RAD = 2e-3
"""Largest difference between the heading the held force was evaluated at and the true
heading at any step of the hold, rad."""

HOLD_MAX_STEPS = 32
"""Longest hold, physics steps (16 ms at 0.5 ms): bounds how long an unforeseen change of
velocity (a contact that starts or ends) can go unnoticed before the end-of-hold check."""

HOLD_IDLE_STEPS = 1000  # no current: nothing magnetic to hold, only the loop's granularity
HOLD_PLAN = 0.75  # plan holds for 75 % of the bounds: velocity drifts and chatters within one

DONE, NEED_BLOCKS, NEED_EXACT = 0, 1, 2
""":func:`run_holds` return codes: all steps taken; the field map's blocks around the cell
in ``ist[5:7]`` must be built; the exact field at ``fst[13:16]`` must be supplied."""

# MuJoCo's C entry points, bound by symbol name in the library the bindings themselves load
# (dlopen returns the same handle: one copy of MuJoCo's globals); by name rather than by a
# ctypes pointer so that the compiled loop can be cached on disk. Pointers pass as uintp.
llvm.load_library_permanently(
    sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))[0]
)
_mj_step = types.ExternalFunction("mj_step", types.void(types.uintp, types.uintp))
_mj_get_state = types.ExternalFunction(
    "mj_getState", types.void(types.uintp, types.uintp, types.uintp, types.int32)
)
_mj_set_state = types.ExternalFunction(
    "mj_setState", types.void(types.uintp, types.uintp, types.uintp, types.int32)
)

_LENGTH, _FORCE, _TORQUE = float(U.LENGTH), float(U.FORCE), float(U.TORQUE)


@njit(cache=True, nogil=True)
def steps_within(bound: float, rate: float, dt: float) -> int:
    """Whole steps of ``dt`` over which something changing at ``rate`` moves at most
    ``bound`` (same units), capped at 10**9. A denormal rate makes ``rate * dt`` zero or
    the quotient inf (the console's twin hit both: ZeroDivisionError, OverflowError), so the
    per-step change is compared with the bound before dividing."""
    per_step = rate * dt
    if per_step <= bound * 1e-9:
        return 10**9
    return int(bound / per_step)


@njit(cache=True, nogil=True)
def weights16(t: float, u: float, out: np.ndarray) -> None:
    """Tensor-product cubic Lagrange weights (nodes at -1, 0, 1, 2 in each direction) for the
    fractional cell coordinates ``(t, u)``, flattened x-major, into ``out`` (16,)."""
    tp1, tm1, tm2 = t + 1.0, t - 1.0, t - 2.0
    a = (-t * tm1 * tm2 / 6.0, tp1 * tm1 * tm2 / 2.0, -tp1 * t * tm2 / 2.0, tp1 * t * tm1 / 6.0)
    up1, um1, um2 = u + 1.0, u - 1.0, u - 2.0
    b = (-u * um1 * um2 / 6.0, up1 * um1 * um2 / 2.0, -up1 * u * um2 / 2.0, up1 * u * um1 / 6.0)
    for i in range(4):
        for j in range(4):
            out[4 * i + j] = a[i] * b[j]


@njit(cache=True, nogil=True)
def _pose(qpos, qvel, qi, hinge, ni):
    """Ni centre position and velocity (world, m and m/s), heading and yaw rate."""
    inv_l = 1.0 / _LENGTH
    th = qpos[qi[3]]
    w = qvel[qi[7]]
    c, s = math.cos(th), math.sin(th)
    hx, hy = hinge[0], hinge[1]
    nx, ny, nz = ni[0], ni[1], ni[2]
    # hinge (the footprint centroid, where the yaw joint sits) in the world, then the Ni
    rx, ry = c * (nx - hx) - s * (ny - hy), s * (nx - hx) + c * (ny - hy)
    px = qpos[qi[0]] * inv_l + hx + rx
    py = qpos[qi[1]] * inv_l + hy + ry
    pz = qpos[qi[2]] * inv_l + nz
    vx = qvel[qi[4]] * inv_l - w * ry
    vy = qvel[qi[5]] * inv_l + w * rx
    return px, py, pz, vx, vy, th, w


@njit(cache=True, nogil=True)
def run_holds(
    n,
    m_addr,
    d_addr,
    state_addr,
    state_sig,
    t_now,
    opt_dt,
    dt,
    qpos,
    qvel,
    xfrc,
    stiffness,
    qpos_spring,
    qi,
    j_yaw,
    qs_yaw,
    k0_yaw,
    r0_yaw,
    hinge,
    ni,
    com,
    magnet,
    extra_f,
    extra_t,
    idle,
    amps,
    map_data,
    map_done,
    map_geom,
    block,
    tile,
    wts,
    ist,
    fst,
    ext,
    rec,
):
    """Step ``n`` physics steps in holds of the magnetics (see the module docstring).

    Parameters (SI unless said; arrays are updated in place where the docstring says)
    ----------
    n : int
        Physics steps to take.
    m_addr, d_addr, state_addr : int
        Addresses of ``mjModel``, ``mjData`` and a float64 buffer of
        ``mj_stateSize(m, state_sig)`` for undoing a hold.
    t_now, opt_dt : float
        ``mjData.time`` now and ``mjModel.opt.timestep`` (what ``mj_step`` adds to it).
    dt : float
        The rig's step, s (sizes the holds).
    qpos, qvel, xfrc, stiffness, qpos_spring : ndarray
        Views of ``mjData.qpos``, ``qvel``, the robot's ``xfrc_applied`` row (6,),
        ``mjModel.jnt_stiffness`` and ``qpos_spring``.
    qi : ndarray of int64 (8,)
        The robot's qpos (x, y, z, yaw) then qvel addresses.
    j_yaw, qs_yaw : int
        Yaw joint id and its qpos_spring address; ``k0_yaw``, ``r0_yaw`` its own spring.
    hinge, ni, com : ndarray
        Footprint centroid (2,), Ni centre (3,), centre of mass (2,), robot frame, m.
    magnet : ndarray (5,)
        Effective demagnetising factors (3), Ms (A/m), volume (m^3).
    extra_f, extra_t : ndarray (3,)
        External force and torque on the robot, sim units.
    idle : bool
        No current: no magnetic wrench.
    amps : ndarray (S,)
        Per-sheet amplitudes of the currents.
    map_data, map_done, map_geom, block :
        The field map's per-sheet node data (n, n, S, 16), built blocks (nb, nb), and
        ``(x0, 1/h, lim, z, max_dz)``, block size.
    tile, wts : ndarray (16, 16), (32,)
        The cached cell's nodes combined with ``amps`` (cell in ``ist[5:7]``), scratch.
    ist, fst, ext, rec : ndarray
        Loop state (module docstring).

    Returns
    -------
    code, left : int
        :data:`DONE` (``left == 0``), or why the loop stopped with ``left`` steps to go.
    """
    x0, inv_h, lim, z_map, max_dz = map_geom[0], map_geom[1], map_geom[2], map_geom[3], map_geom[4]
    nsheet = amps.shape[0]
    left = n
    while left > 0:
        px, py, pz, vx, vy, th, w = _pose(qpos, qvel, qi, hinge, ni)
        # Soft contacts chatter: the velocity of a body pressed on parts jumps by tens of %
        # from step to step. Predict with the mean velocity over the previous hold (same
        # wrench regime), size the hold with the larger of mean and instantaneous rates.
        speed, rate = math.hypot(vx, vy), abs(w)
        if ist[1] == 1 and t_now > fst[3]:
            span = t_now - fst[3]
            vx, vy, w = (px - fst[0]) / span, (py - fst[1]) / span, (th - fst[2]) / span
            speed, rate = max(speed, math.hypot(vx, vy)), max(rate, abs(w))
        k = min(left, HOLD_IDLE_STEPS if idle else HOLD_MAX_STEPS, ist[0])
        # evaluate at the mid-point of the predicted path from the hold's start to its end:
        # both ends then lie v k dt / 2 from it, within the bounds if k <= 2 bound / (v dt)
        if k > 1:
            k = max(1, min(k, steps_within(2.0 * HOLD_PLAN * HOLD_POSITION_M, speed, dt)))
        if k > 1:
            k = max(1, min(k, steps_within(2.0 * HOLD_PLAN * HOLD_HEADING_RAD, rate, dt)))
        half = 0.5 * k * dt
        pmx, pmy, thm = px + vx * half, py + vy * half, th + w * half
        if idle:
            fx = fy = fz = tx = ty = tz = bx = by = bz = 0.0
            k_s = 0.0
            tzl = 0.0
            ref = 0.0
        else:
            fi = (pmx - x0) * inv_h
            fj = (pmy - x0) * inv_h
            dz = pz - z_map
            if ist[7] == 1:
                # the exact field the caller supplied for this very hold (nothing changed)
                bx, by, bz = ext[0], ext[1], ext[2]
                g00, g01, g02, g10, g11, g12, g20, g21, g22 = (
                    ext[3], ext[4], ext[5], ext[6], ext[7], ext[8], ext[9], ext[10], ext[11],
                )  # fmt: skip
                ist[7] = 0
            elif not (1.0 <= fi < lim and 1.0 <= fj < lim and -max_dz <= dz <= max_dz):
                fst[13], fst[14], fst[15] = pmx, pmy, pz
                return NEED_EXACT, left
            else:
                i, j = int(fi), int(fj)
                if i != ist[5] or j != ist[6]:
                    for bi in range((i - 1) // block, (i + 2) // block + 1):
                        for bj in range((j - 1) // block, (j + 2) // block + 1):
                            if not map_done[bi, bj]:
                                ist[8], ist[9] = i, j
                                return NEED_BLOCKS, left
                    for p in range(16):
                        pi, pj = i - 1 + p // 4, j - 1 + p % 4
                        for c in range(16):
                            acc = 0.0
                            for sh in range(nsheet):
                                acc += map_data[pi, pj, sh, c] * amps[sh]
                            tile[p, c] = acc
                    ist[5], ist[6] = i, j
                weights16(fi - i, fj - j, wts[:16])
                v = wts[16:]
                v[:] = 0.0
                for p in range(16):
                    wp = wts[p]
                    for c in range(16):
                        v[c] += wp * tile[p, c]
                bx, by, bz = v[0] + dz * v[8], v[1] + dz * v[9], v[2] + dz * v[10]
                gxx, gxy, gxz = v[3] + dz * v[11], v[4] + dz * v[12], v[5] + dz * v[13]
                gyy, gyz = v[6] + dz * v[14], v[7] + dz * v[15]
                g00, g01, g02 = gxx, gxy, gxz
                g10, g11, g12 = gxy, gyy, gyz
                g20, g21, g22 = gxz, gyz, -gxx - gyy
            c, s = math.cos(thm), math.sin(thm)
            fx, fy, fz, tx, ty, tz, dtau = planar_wrench_core(
                c, s, bx, by, bz, g00, g01, g02, g10, g11, g12, g20, g21, g22,
                magnet[0], magnet[1], magnet[2], magnet[3], magnet[4], True,
            )  # fmt: skip
            # xfrc_applied acts at the centre of mass: add the lever arm of the Ni centre
            rx = c * (ni[0] - com[0]) - s * (ni[1] - com[1])
            ry = s * (ni[0] - com[0]) + c * (ni[1] - com[1])
            tzl = rx * fy - ry * fx
            k_s = -dtau
            ref = 0.0
            if k_s > 0.0:
                # tau_z(theta) ~ tau_z(thm) - k_s (theta - thm) = -k_s (theta - ref)
                ref = thm + tz / k_s
            else:
                # near the unstable (across-field) heading the torque curve falls: no implicit
                # spring; apply it explicitly (its rate |k_s| / c_rot is slow there)
                k_s, tzl = 0.0, tzl + tz
        # the hold is committed from here on (the returns above left the state untouched)
        ist[1] = 1
        fst[0], fst[1], fst[2], fst[3] = px, py, th, t_now
        fst[4], fst[5], fst[6] = fx, fy, fz
        fst[7], fst[8], fst[9] = tx, ty, tz
        fst[10], fst[11], fst[12] = bx, by, bz
        xfrc[0] = fx * _FORCE + extra_f[0]
        xfrc[1] = fy * _FORCE + extra_f[1]
        xfrc[2] = fz * _FORCE + extra_f[2]
        xfrc[3] = tx * _TORQUE + extra_t[0]
        xfrc[4] = ty * _TORQUE + extra_t[1]
        xfrc[5] = tzl * _TORQUE + extra_t[2]
        if k_s > 0.0:
            kt = k0_yaw + k_s * _TORQUE
            stiffness[j_yaw] = kt
            qpos_spring[qs_yaw] = (k0_yaw * r0_yaw + k_s * _TORQUE * ref) / kt
        else:
            stiffness[j_yaw] = k0_yaw
            qpos_spring[qs_yaw] = r0_yaw
        t_start = t_now
        mark = ist[10]
        if k > 1:
            _mj_get_state(m_addr, d_addr, state_addr, state_sig)
        for _ in range(k):
            r = ist[10]
            if r < rec.shape[0]:
                qx, qy, qz, _, _, qth, _ = _pose(qpos, qvel, qi, hinge, ni)
                rec[r, 0], rec[r, 1], rec[r, 2], rec[r, 3] = qx, qy, qz, qth
                for c in range(6):
                    rec[r, 4 + c] = xfrc[c]
                rec[r, 10], rec[r, 11] = stiffness[j_yaw], qpos_spring[qs_yaw]
                rec[r, 12], rec[r, 13], rec[r, 14], rec[r, 15] = pmx, pmy, thm, k
                ist[10] = r + 1
            _mj_step(m_addr, d_addr)
            t_now += opt_dt
        # end of hold: its end pose must lie within the bounds of the evaluation pose (its
        # start does by construction; on the near-straight path of an overdamped body the
        # steps in between then do too). A single step is accepted as it is.
        ok = True
        if k > 1:
            qx, qy, _, _, _, qth, _ = _pose(qpos, qvel, qi, hinge, ni)
            ok = (qx - pmx) ** 2 + (qy - pmy) ** 2 <= HOLD_POSITION_M**2 and abs(
                qth - thm
            ) <= HOLD_HEADING_RAD
        if ok:
            ist[2] += 1
            ist[3] += k
            ist[0] = min(2 * ist[0], HOLD_MAX_STEPS)
            left -= k
        else:
            ist[4] += 1
            ist[10] = mark
            _mj_set_state(m_addr, d_addr, state_addr, state_sig)
            t_now = t_start
            ist[0] = max(1, k // 4)
    return DONE, 0
