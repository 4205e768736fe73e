"""Identify twin parameters from recorded sessions (``ufsmm-sim fit``).

What is fitted
--------------
Multiplicative scales on a base rig (:mod:`ufsmm_sim.twin.params`): the Ni body's moment,
each coil's gain but a reference coil's, the film drag and the floor friction (optionally the
spring stiffness). Observations are the session's tracked pose and force (or, for a
twin-made session without tracker readings, its ground truth; :attr:`FitResult.observations`
says which, and a rig session is never fitted against anything but its tracker).

Objective (multiple shooting)
-----------------------------
Each session is cut into segments (:func:`~ufsmm_sim.twin.replay.split_segments`: at every
command change and every 24 frames); each segment is replayed on its own from the *observed*
state at its first frame (tracked pose and spring deflection), physics only, and compared at
its other frames: the displacement between successive frames / ``pos_sigma_m`` (one pixel),
heading error / ``heading_sigma_rad`` (1 degree), spring force error per robot axis / the
robot's resolution (:func:`segment_residuals`). A contact segment's residuals are weighted
by ``1 / sqrt(frames)`` (one observation of a push level), and all pass a soft-L1 robust
loss (:func:`robust`, scale 3). The cost is half the sum of squares of the pseudo-residuals.
Why these choices: a free-running replay of a whole session (the first version) turns a
small parameter error into a different contact history later on; absolute positions carry
the random step at which a robot at rest breaks static friction through a whole segment;
and a push's frames share one resting offset. Each made the objective rough (its jitter
under 0.3 % parameter changes fell from ~6 to ~0.7 with displacements).

Why staged (the local minimum of issue 15)
------------------------------------------
In free motion the robot is overdamped: its speed is ``(F_mag - mu W) / c``, so scaling the
Ni moment, the drag and the friction by one common factor ``s`` leaves every free trajectory
unchanged. Only pushes against something fixed, where the spring measures the force, see
``s``; and a push's resting force carries a history-dependent static-friction offset (in the
twin too: the stuck state jumps by up to ~mu W between neighbouring parameter values), so the
cost along ``s`` is rough at the 1 % scale where finite differences probe it. A least-squares
start from the default rig then crawls along the ``s`` valley and stops (Ni +9 %, drag +11 %,
friction +11 % at cost 95 against 5.2 at the truth in the issue's case). Hence:

* **Stage A, free motion**: fit everything but the Ni moment (held: the free-motion
  invariance leaves it undetermined) on the segments without contact. Trajectories are smooth
  in the parameters; this fixes the coil gains and the drag / friction ratios to the moment.
* **Stage B, the force scale**: a grid over ``s`` from x0.4 to x2.5 of the start (coarse 20 %
  steps, then 6 % around the best, then a parabola through the best points) on the contact
  segments, moving Ni, drag and friction together. A grid has no basin to be caught in, and
  the free-motion cost cannot change along this line.
* **Stage C, joint polish**: trust-region least squares (scipy ``trf``, log parameters, forward
  differences with a 3 % step, larger than the stick-slip roughness) on all segments from
  stage B's point.
* **Stage D, the friction profile**: free motion sees friction only through the speed offset
  ``mu W' / c``, a few % of the speed, so friction trades against the Ni / drag ratio (a
  speed scale) at about ``F_mag / (mu W')`` to one: a 0.6 % error of that ratio holds friction
  20 % off (issue 15's draws, seed 1: cost 2.21 at stage C's point, 2.07 at the truth, and
  the cost along friction with the others at the truth is smallest at the truth). Stage C's
  3 % differences do not follow that narrow valley. A grid along friction's profile does
  (:func:`_profile_scan`): friction stepped over x0.5-1.5 of stage C's along the linearised
  profile direction (:func:`profile_direction`, from C's Jacobian with friction's column by
  +-10 % central differences), and at every grid point the other parameters re-fitted by one
  Gauss-Newton step on the residuals there; then one Gauss-Newton step with a
  forward-difference Jacobian (5 % step). The re-fit matters: the linearised direction alone
  missed the valley's Ni / drag components on fresh draws (seeds 700-705: friction +28 to
  +50 % in 3 of 6, intervals missed; with the re-fit -1 to +20 %, all covered).

Sessions without both free and contact segments, or fits that do not include the Ni moment
and the drag, go straight to stage C from the start; the identifiability report then says
which combination the data leave open.

Uncertainty and identifiability
-------------------------------
* 95 % intervals from a **stratified bootstrap over segments** (strata: contact / free x the
  coils driven): each resample re-weights the segments' Gauss-Newton normal equations at the
  solution (one linearised step, recentred on the full-sample step). Residuals within a
  segment are strongly correlated (a push's friction offset is shared by all its frames), so
  the i.i.d. Gauss-Newton covariance ``s^2 (J^T J)^-1`` (also reported, ``sigma_iid``)
  understates the error many times over; resampling whole segments does not assume
  independence within them. Intervals are percentile intervals in log space, widened by the
  small-sample factor ``t(0.975, N-S) / 1.96 * sqrt(N / (N-S))`` for the ``N`` segments in
  ``S`` strata that inform a parameter, and combined in quadrature with
  (a) systematic errors of the observations propagated through the Gauss-Newton response
  (:func:`systematic_shifts`: the tracker's deflection bias in contact, independent per
  session, :data:`TRACKER_OFFSET_SIGMA_PX`; a rig session's stiffness drift, :data:`STIFFNESS_DRIFT_N`)
  and (b) the objective's roughness: the cost is evaluated 0.3 % away from the solution, and
  parameters whose cost differs by less than twice that jitter are indistinguishable (the
  profile half-width ``sqrt(4 jitter (J^T J)^-1_kk)``).
* **Identifiability**: eigen-decomposition of the Fisher information ``J^T J`` (log scales,
  weighted residuals) including the reference coil's gain; a direction's standard deviation
  is the larger of the i.i.d. and the bootstrap one; above 100 % it is degenerate (above 5 %
  weak), and each degenerate one is matched against the known
  degeneracies (common coil gain vs Ni moment below saturation; Ni / drag / friction scale
  without pushes; friction vs force at a single current level; stiffness vs forces) with the
  measurement that would separate it.

Cost
----
One evaluation replays every segment once (the sessions' length of physics, ~0.07 s per
simulated second per core on a quiet machine here); a fit takes ~115-170 evaluations
(A ~45, B 15, C ~25, D 34, polish and uncertainty 14), those of one stage in one parallel batch
(:mod:`ufsmm_sim.parallel`: all cores, or Ray). ``benchmarks/bench_fit.py`` times it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.twin.params import (
    DEFAULT_PARAMS,
    PARAM_GROUPS,
    TwinParams,
    apply_params,
    params_from_vector,
)
from ufsmm_sim.twin.replay import (
    Segment,
    SessionData,
    replay,
    replay_segments,
    split_segments,
)

SCALE_DIRECTION = ("ni_moment_scale", "drag_scale", "friction")
"""Scaling these together leaves free (overdamped) motion unchanged: see the module docstring."""


def expand_params(
    groups, sessions: list[SessionData], ref_coil: int | None = 0
) -> tuple[list[str], list[str]]:
    """Parameter names (``coil_gain`` -> ``coil_gain_k`` for every driven coil but the
    reference coil when the Ni moment is fitted too) and notes."""
    names, notes = [], []
    groups = list(groups)
    if ref_coil is not None and not (isinstance(ref_coil, int) and 0 <= ref_coil < 4):
        raise ConfigError(f"ref_coil must be a coil index 0-3 or None, got {ref_coil!r}")
    gauge = "coil_gain" in groups and "ni_moment_scale" in groups
    if gauge and ref_coil is None:
        raise ConfigError(
            "ni_moment_scale and all four coil gains cannot be fitted together: below "
            "saturation the force is ~ gain^2 x Ni moment, so a common gain factor trades "
            "against the Ni moment; hold one coil's gain (ref_coil / --ref-coil; the fit's "
            "identifiability report says whether the sessions would separate them)"
        )
    for g in groups:
        if g not in PARAM_GROUPS:
            raise ConfigError(f"unknown fit parameter {g!r}; choose from {list(PARAM_GROUPS)}")
        if g == "coil_gain":
            driven = np.any(np.concatenate([np.abs(s.cmd_A) > 0 for s in sessions]), axis=0)
            for k in range(4):
                if gauge and k == ref_coil:
                    notes.append(
                        f"coil {k} is the gain reference (held at the base rig's value): with the "
                        "Ni moment fitted, only gains relative to it are identifiable"
                    )
                elif driven[k]:
                    names.append(f"coil_gain_{k}")
                else:
                    notes.append(
                        f"coil {k} is never driven: its gain is not identifiable, left at 1"
                    )
        else:
            names.append(g)
    if not names:
        raise ConfigError("nothing to fit")
    if len(set(names)) != len(names):
        raise ConfigError(f"fit parameter listed twice: {names}")
    return names, notes


@dataclass(frozen=True)
class Weights:
    """Residual scales (what counts as one unit of discrepancy) and the robust loss.

    ``robust_scale``: residuals (in these units) beyond which the loss grows linearly rather
    than quadratically (soft L1; None: plain least squares). A frame where the twin and the
    session part ways (a robot left across the field turns either way) then costs ~|r|,
    not r^2, and cannot dominate the fit.
    """

    pos_sigma_m: float = 6.17e-6
    heading_sigma_rad: float = math.radians(1.0)
    force_sigma_N: tuple[float, float] | None = None  # None: the robot's resolution
    robust_scale: float | None = 3.0
    contact_per_segment: bool = True
    """Weight a contact segment's frames by ``1 / sqrt(frames)``: a push comes to rest with
    one static-friction offset shared by all its frames (in the twin too, where it jumps
    between neighbouring parameter values), so its frames are one observation of the push
    level, not dozens; weighted per frame they make the objective rough."""


def segment_weight(sg: Segment, n_frames: int, w: Weights) -> float:
    """Factor on a segment's residuals (:attr:`Weights.contact_per_segment`)."""
    if w.contact_per_segment and sg.kind == "contact" and n_frames > 1:
        return 1.0 / math.sqrt(n_frames)
    return 1.0


def robust(r: np.ndarray, scale: float | None) -> np.ndarray:
    """Pseudo-residuals whose squares are the soft-L1 loss:
    ``sign(r) f sqrt(2 (sqrt(1 + (r/f)^2) - 1))`` (= r for |r| << f, ~ sqrt(2 f |r|) for
    |r| >> f), so every least-squares tool downstream minimises the robust cost."""
    if scale is None:
        return r
    z = (r / scale) ** 2
    # sqrt(1 + z) - 1 written as z / (sqrt(1 + z) + 1): no cancellation for small residuals
    return np.sign(r) * scale * np.sqrt(2.0 * z / (np.sqrt(1.0 + z) + 1.0))


def robust_slope(rt: np.ndarray, scale: float | None) -> np.ndarray:
    """``d robust(r) / dr`` as a function of the pseudo-residual ``rt = robust(r)``."""
    if scale is None:
        return np.ones_like(rt)
    a = rt**2 / (2.0 * scale**2)
    q = 1.0 + a  # = sqrt(1 + z)
    z = a * (q + 1.0)  # = q^2 - 1 without cancellation
    r = np.sign(rt) * scale * np.sqrt(z)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = r / (rt * q)
    return np.where(np.abs(rt) < 1e-9, 1.0, out)


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def segment_residuals(
    s: SessionData, sg: Segment, pose: np.ndarray, force: np.ndarray, w: Weights
) -> np.ndarray:
    """Weighted residuals of one replayed segment at its observed frames (module docstring)."""
    sl = slice(sg.start + 1, sg.stop + 1)
    ok = s.obs_ok[sl]
    fs = np.asarray(w.force_sigma_N if w.force_sigma_N else s.robot.resolution_N)
    op, of = s.obs_pose[sl][ok], s.obs_force_N[sl][ok]
    # position: the displacement between successive observed frames (twin minus session),
    # starting from the segment's start, where the twin was placed. A robot leaving rest
    # breaks static friction a step earlier or later on the slightest change; absolute
    # positions would carry that offset through the whole segment, displacements once.
    p0 = np.asarray(s.obs_pose[sg.start] if sg.restart else s.init_pose, float)[:2]
    tw = np.vstack([p0, pose[ok, :2]])
    ob = np.vstack([p0, op[:, :2]])
    dpos = (np.diff(tw, axis=0) - np.diff(ob, axis=0)) / w.pos_sigma_m
    dth = wrap_angle(pose[ok, 2] - op[:, 2]) / w.heading_sigma_rad
    df = (force[ok] - of) / fs
    raw = np.concatenate([dpos.ravel(), dth, df.ravel()]) * segment_weight(sg, len(op), w)
    return robust(raw, w.robust_scale)


@dataclass(frozen=True)
class _Task:
    """One unit of parallel work: some segments of one session under one parameter vector."""

    session: SessionData
    segments: tuple[Segment, ...]
    rig_dict: dict
    names: tuple[str, ...]
    x: tuple[float, ...]  # log scales
    weights: Weights


def _run_task(task: _Task) -> list[np.ndarray]:
    p = params_from_vector(list(task.names), np.exp(task.x))
    out = replay_segments(task.session, task.rig_dict, p, list(task.segments))
    return [
        segment_residuals(task.session, sg, pose, force, task.weights)
        for sg, (pose, force, _div) in zip(task.segments, out, strict=True)
    ]


def session_errors(s: SessionData, rig_dict: dict, p: TwinParams) -> dict:
    """Plain-unit error summary of one session under ``p`` (free-running physics replay from
    the session start, the twin's true spring force: what ``compare`` reports)."""
    r = replay(s, rig_dict, p)
    ok = s.obs_ok
    dpos = np.hypot(*(r.pose[ok, :2] - s.obs_pose[ok, :2]).T)
    df = r.force_N[ok] - s.obs_force_N[ok]
    return {
        "session": str(s.path),
        "observations": s.obs_source,
        "frames": int(ok.sum()),
        "position_rms_um": float(np.sqrt(np.mean(dpos**2)) * 1e6),
        "position_max_um": float(dpos.max() * 1e6),
        "heading_rms_deg": float(
            np.degrees(np.sqrt(np.mean(wrap_angle(r.pose[ok, 2] - s.obs_pose[ok, 2]) ** 2)))
        ),
        "force_rmse_x_uN": float(np.sqrt(np.mean(df[:, 0] ** 2)) * 1e6),
        "force_rmse_y_uN": float(np.sqrt(np.mean(df[:, 1] ** 2)) * 1e6),
        "force_rmse_uN": float(np.sqrt(np.mean(np.sum(df**2, axis=1))) * 1e6),
        "diverged_at_frame": r.diverged_at,
    }


def _session_errors_task(args) -> dict:
    s, rig_dict, p = args
    return session_errors(s, rig_dict, p)


class FitProblem:
    """The fit's objective over a set of sessions: segments, residuals, cost.

    Parameters
    ----------
    sessions : list of SessionData
    rig_dict : dict
        Base rig mapping.
    names : list of str
        Parameter names (:func:`expand_params`); the vector ``x`` holds their log scales.
    weights : Weights, optional
    pool : TaskPool, optional
        Where replays run (default: inline).
    max_segment_frames : int
        Longest segment (frames) of a constant command.
    """

    def __init__(
        self,
        sessions: list[SessionData],
        rig_dict: dict,
        names: list[str],
        weights: Weights | None = None,
        pool=None,
        max_segment_frames: int = 24,
    ) -> None:
        self.sessions = sessions
        self.rig_dict = rig_dict
        self.names = list(names)
        self.weights = weights or Weights()
        self.pool = pool
        self.segments: list[Segment] = []
        self.notes: list[str] = []
        for k, s in enumerate(sessions):
            segs, notes = split_segments(s, k, max_frames=max_segment_frames)
            self.segments += segs
            self.notes += notes
        self.evaluations = 0
        self.simulated_s = 0.0

    def select(self, kinds=None) -> list[int]:
        """Indices of the segments of the given kinds (None: all)."""
        return [i for i, sg in enumerate(self.segments) if kinds is None or sg.kind in kinds]

    def _duration(self, sg: Segment) -> float:
        t = self.sessions[sg.session].t_s
        return float(t[sg.stop] - t[sg.start])

    def blocks(self, xs, which: list[int] | None = None) -> list[list[np.ndarray]]:
        """Per-segment residual blocks for each log-scale vector in ``xs``.

        Returns ``out[j][i]`` for vector ``j`` and segment ``which[i]``.
        """
        which = list(range(len(self.segments))) if which is None else list(which)
        xs = [tuple(float(v) for v in x) for x in xs]
        par = 1 if self.pool is None else self.pool.parallelism
        groups: dict[int, list[int]] = {}
        for i in which:
            groups.setdefault(self.segments[i].session, []).append(i)
        # enough tasks to keep every worker busy, each long enough (>= 4 segments) that its
        # twin's construction (~40 ms) stays a small share
        want = max(1, math.ceil(2 * par / max(1, len(xs) * len(groups))))
        chunks = []
        for k, idx in groups.items():
            n_chunks = max(1, min(want, len(idx) // 4))
            for c in np.array_split(np.array(idx), n_chunks):
                chunks.append((k, [int(i) for i in c]))
        tasks = [
            _Task(
                self.sessions[k],
                tuple(self.segments[i] for i in idx),
                self.rig_dict,
                tuple(self.names),
                x,
                self.weights,
            )
            for x in xs
            for k, idx in chunks
        ]
        if self.pool is None:
            results = [_run_task(t) for t in tasks]
        else:
            results = self.pool.map(_run_task, tasks)
        self.evaluations += len(xs)
        self.simulated_s += len(xs) * sum(self._duration(self.segments[i]) for i in which)
        out = []
        pos = {i: n for n, i in enumerate(which)}
        for j in range(len(xs)):
            row: list = [None] * len(which)
            for (_k, idx), res in zip(
                chunks, results[j * len(chunks) : (j + 1) * len(chunks)], strict=True
            ):
                for i, r in zip(idx, res, strict=True):
                    row[pos[i]] = r
            out.append(row)
        return out

    def residuals(self, xs, which: list[int] | None = None) -> list[np.ndarray]:
        """Stacked residual vector for each vector in ``xs`` (see :meth:`blocks`)."""
        return [np.concatenate(b) if b else np.zeros(0) for b in self.blocks(xs, which)]

    def observation_directions(self, i: int) -> dict[str, np.ndarray]:
        """How segment ``i``'s raw residuals change per unit of each systematic error of the
        observations (layout of :func:`segment_residuals`):

        * ``tracker_offset_px``: the tracker reads the deflection 1 px short along the force
          on frames in contact (its bias in contact is an offset, not a scale),
        * ``stiffness``: the forces are read with a stiffness 1 (100 %) too high.
        """
        from ufsmm_sim.twin.replay import CONTACT_FRACTION

        sg = self.segments[i]
        s = self.sessions[sg.session]
        sl = slice(sg.start + 1, sg.stop + 1)
        ok = s.obs_ok[sl]
        w = self.weights
        fs = np.asarray(w.force_sigma_N if w.force_sigma_N else s.robot.resolution_N)
        of = s.obs_force_N[sl][ok]
        mag = np.hypot(*of.T) if len(of) else np.zeros(0)
        contact = mag > CONTACT_FRACTION * float(np.min(s.robot.resolution_N))
        unit = np.zeros_like(of)
        unit[contact] = of[contact] / mag[contact, None]
        pad = np.zeros(3 * len(of))
        k = s.robot.k_N_per_m
        sw = segment_weight(sg, len(of), w)
        return {
            "tracker_offset_px": sw
            * np.concatenate([pad, (s.robot.pixel_size_m * k * unit / fs).ravel()]),
            "stiffness": sw * np.concatenate([pad, (-of / fs).ravel()]),
        }

    def x_of(self, params: TwinParams) -> np.ndarray:
        """Log-scale vector of ``params`` in this problem's parameter order."""
        return np.log([params.scale_of(n) for n in self.names])

    def cost(self, params: TwinParams) -> float:
        """The fit's objective ``0.5 |r|^2`` at ``params`` (e.g. the hidden truth)."""
        r = self.residuals([self.x_of(params)])[0]
        return 0.5 * float(r @ r)


# ----------------------------------------------------------------------------------- stages
class _Cached:
    """Residual function of a subset of the parameters, caching the last evaluations."""

    def __init__(self, prob: FitProblem, x_full, free: list[int], which, h: float) -> None:
        self.prob, self.x_full = prob, np.array(x_full, float)
        self.free, self.which, self.h = list(free), which, h
        self.cache: dict[bytes, np.ndarray] = {}

    def full(self, z) -> np.ndarray:
        x = self.x_full.copy()
        x[self.free] = z
        return x

    def _eval(self, zs) -> list[np.ndarray]:
        todo = [z for z in zs if np.asarray(z, float).tobytes() not in self.cache]
        if todo:
            for z, r in zip(
                todo, self.prob.residuals([self.full(z) for z in todo], self.which), strict=True
            ):
                self.cache[np.asarray(z, float).tobytes()] = r
        return [self.cache[np.asarray(z, float).tobytes()] for z in zs]

    def fun(self, z) -> np.ndarray:
        return self._eval([np.asarray(z, float)])[0]

    def jac(self, z, *_a) -> np.ndarray:
        z = np.asarray(z, float)
        f0 = self.fun(z)
        steps = [z + self.h * e for e in np.eye(len(z))]
        return np.stack([(c - f0) / self.h for c in self._eval(steps)], axis=1)


def _least_squares(prob, x, free, which, h, max_nfev, bounds, xtol=3e-3, ftol=1e-3):
    from scipy.optimize import least_squares

    f = _Cached(prob, x, free, which, h)
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    z0 = np.clip(np.asarray(x, float)[free], lo + 1e-9, hi - 1e-9)
    sol = least_squares(
        f.fun,
        z0,
        jac=f.jac,
        bounds=(np.full(len(free), lo), np.full(len(free), hi)),
        x_scale="jac",
        max_nfev=max_nfev,
        xtol=xtol,
        ftol=ftol,
        gtol=1e-8,
    )
    return f.full(sol.x), sol


def _coarse_then_fine(evaluate, lo: float, hi: float, n_coarse: int):
    """The grid both line searches use: ``n_coarse`` points over ``[lo, hi]``, then the 4
    midway and third-way points either side of the best (each set one call of ``evaluate``,
    i.e. one parallel batch).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(ss) -> (costs (len(ss),), extras (len(ss) items))`` at the grid points
        ``ss`` (log scales along the search direction).

    Returns
    -------
    grid, cost : ndarray
        Every point evaluated and its cost, sorted by grid position.
    extras : list
        ``evaluate``'s extras in the same order.
    at_edge : bool
        Whether the coarse grid's best point was one of its ends.
    """
    coarse = np.linspace(lo, hi, n_coarse)
    c_coarse, ex_coarse = evaluate(coarse)
    j = int(np.argmin(c_coarse))
    step = coarse[1] - coarse[0]
    fine = coarse[j] + np.linspace(-step, step, 7)[[1, 2, 4, 5]]
    c_fine, ex_fine = evaluate(fine)
    grid = np.concatenate([coarse, fine])
    cost = np.concatenate([c_coarse, c_fine])
    extras = list(ex_coarse) + list(ex_fine)
    order = np.argsort(grid)
    return grid[order], cost[order], [extras[i] for i in order], bool(j in (0, n_coarse - 1))


def _scan(
    prob, x, direction, which, bounds, span=(0.4, 2.5), n_coarse: int = 11
) -> tuple[np.ndarray, dict]:
    """Grid search along ``direction`` (log scales) on segments ``which``: ``n_coarse``
    points over ``span`` (factors of the start), then 4 around the best
    (:func:`_coarse_then_fine`), then the parabola through the best points."""
    x = np.asarray(x, float)

    def costs(ss):
        blocks = prob.blocks([x + direction * s for s in ss], which)
        per_seg = np.array([[0.5 * float(r @ r) for r in b] for b in blocks])
        return per_seg.sum(axis=1), list(per_seg)

    grid, cost, per_seg, at_edge = _coarse_then_fine(
        costs, math.log(span[0]), math.log(span[1]), n_coarse
    )
    s_best = _parabola_min(grid, cost)
    bl, bh = math.log(bounds[0]), math.log(bounds[1])
    # keep every moved parameter inside the bounds
    moved = direction != 0
    ends = np.sort(np.stack([(bl - x[moved]), (bh - x[moved])]) / direction[moved], axis=0)
    s_lo, s_hi = np.max(ends[0]), np.min(ends[1])
    s_best = float(np.clip(s_best, s_lo, s_hi))
    info = {
        "grid_log_scale": grid.tolist(),
        "cost": cost.tolist(),
        "best_scale": math.exp(s_best),
        "per_segment_cost": np.array(per_seg),
        "at_edge": at_edge,
    }
    return x + direction * s_best, info


def _profile_scan(
    prob,
    x,
    direction: np.ndarray,
    J: np.ndarray,
    k: int,
    bounds,
    span=(0.5, 1.5),
    n_coarse: int = 11,
) -> tuple[np.ndarray, dict]:
    """Grid along parameter ``k``'s profile: at each point ``x + s direction`` every other
    parameter is re-fitted by one Gauss-Newton step on the residuals there (Jacobian ``J``'s
    other columns), and the profile cost is the cost at the re-fitted point. ``n_coarse``
    points over ``span`` (factors of parameter ``k``), then 4 around the best
    (:func:`_coarse_then_fine`), then the parabola through the best points, whose re-fitted
    point is kept if it is no worse than the best grid point's. Every pass is two parallel
    batches (the grid, its re-fits).

    Why the re-fit: the linearised direction alone (:func:`profile_direction`) is only as
    good as the Jacobian it comes from, and friction's column is at the objective's
    roughness; on issue 15's fresh draws (seeds 700-704) the valley towards the truth moved
    the Ni moment and the drag by ~+0.08 and ~+0.07 per unit of log friction, the
    linearised direction by +0.01-0.05 and -0.08-+0.02, so the grid along it stopped
    short (seed 702: cost 2.45 on the line, 2.35 at the truth, friction +50 %); with the
    re-fits the grid's best point was within 0.3-4.6 % of the truth's friction in 3 of 4."""
    n = len(x)
    o = [j for j in range(n) if j != k]
    P = np.linalg.pinv(J[:, o], rcond=1e-10) if o else np.zeros((0, J.shape[0]))
    lo_b, hi_b = math.log(bounds[0]), math.log(bounds[1])
    x = np.asarray(x, float)

    def refit(ss):
        pts = [np.clip(x + direction * s, lo_b, hi_b) for s in ss]
        res = prob.residuals(pts)
        out = []
        for pt, r in zip(pts, res, strict=True):
            y = pt.copy()
            if o and len(r):
                y[o] = np.clip(y[o] - P @ r, lo_b, hi_b)
            out.append(y)
        res2 = prob.residuals(out)
        return out, np.array([0.5 * float(r @ r) for r in res2])

    def evaluate(ss):
        pts, cost = refit(ss)
        return cost, pts

    grid, cost, pts, at_edge = _coarse_then_fine(
        evaluate, math.log(span[0]), math.log(span[1]), n_coarse
    )
    ib = int(np.argmin(cost))
    best, best_cost = pts[ib], float(cost[ib])
    s_par = _parabola_min(grid, cost)
    if s_par != grid[ib]:
        (y,), (c,) = refit([s_par])
        if c <= best_cost:
            best, best_cost = y, float(c)
    info = {
        "grid_log_scale": grid.tolist(),
        "cost": cost.tolist(),
        "best_scale": math.exp(float(best[k] - x[k])),
        "best_cost": best_cost,
        "at_edge": at_edge,
    }
    return best, info


def profile_direction(J: np.ndarray, k: int) -> np.ndarray:
    """Direction of the linearised profile of parameter ``k``: a unit change of log scale
    ``k`` with every other parameter re-fitted to first order,
    ``d_o = -(J_o^T J_o)^-1 J_o^T J_k``.

    Parameters
    ----------
    J : ndarray (m, n)
        Jacobian of the (pseudo-)residuals in log scales.
    k : int

    Returns
    -------
    ndarray (n,)
        ``d[k] = 1``; the others' log-scale changes per unit of log scale ``k``.
    """
    n = J.shape[1]
    d = np.zeros(n)
    d[k] = 1.0
    o = [j for j in range(n) if j != k]
    if o:
        d[o] = -np.linalg.lstsq(J[:, o], J[:, k], rcond=1e-12)[0]
    return d


def _parabola_min(grid: np.ndarray, cost: np.ndarray) -> float:
    """Minimiser of a parabola through the lowest grid point and its neighbours (the grid
    point itself when the fit is not convex or lands outside them)."""
    j = int(np.argmin(cost))
    lo, hi = max(0, j - 2), min(len(grid), j + 3)
    g, c = grid[lo:hi], cost[lo:hi]
    if len(g) >= 3:
        a, b, _ = np.polyfit(g, c, 2)
        if a > 0:
            s = -b / (2 * a)
            if g.min() <= s <= g.max():
                return float(s)
    return float(grid[j])


def _jacobian(
    prob, x, h: float, extra_names=(), central: bool = False
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-segment residual blocks at ``x`` and per-segment finite-difference Jacobian blocks
    (log scales, step ``h``, forward or central), in one parallel batch. ``extra_names`` adds
    columns for parameters the fit holds (the reference coil's gain, at its base value), for
    the identifiability report."""
    names = prob.names + list(extra_names)
    wide = prob
    if extra_names:
        wide = FitProblem(prob.sessions, prob.rig_dict, names, prob.weights, prob.pool)
        wide.segments = prob.segments
    xw = np.concatenate([np.asarray(x, float), np.zeros(len(extra_names))])
    n = len(names)
    steps = [(k, sgn) for k in range(n) for sgn in ((1.0, -1.0) if central else (1.0,))]
    xs = [xw] + [xw + sgn * h * np.eye(n)[k] for k, sgn in steps]
    blocks = wide.blocks(xs)
    if wide is not prob:
        prob.evaluations += wide.evaluations
        prob.simulated_s += wide.simulated_s
    r0 = blocks[0]
    J = []
    for i in range(len(r0)):
        if not len(r0[i]):
            J.append(np.zeros((0, n)))
            continue
        if central:
            cols = [(blocks[1 + 2 * k][i] - blocks[2 + 2 * k][i]) / (2 * h) for k in range(n)]
        else:
            cols = [(blocks[1 + k][i] - r0[i]) / h for k in range(n)]
        J.append(np.stack(cols, axis=1))
    return r0, J


# ------------------------------------------------------------------------------ uncertainty
def _strata(segments: list[Segment], min_size: int = 3) -> list[str]:
    """Stratum label of each segment; strata smaller than ``min_size`` merge into their kind."""
    lab = [sg.stratum for sg in segments]
    counts: dict[str, int] = {}
    for s in lab:
        counts[s] = counts.get(s, 0) + 1
    return [s if counts[s] >= min_size else s.split(":")[0] for s in lab]


def bootstrap_steps(
    J_blocks: list[np.ndarray],
    r_blocks: list[np.ndarray],
    strata: list[str],
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Linearised stratified bootstrap over segments.

    For each resample (segments drawn with replacement within their stratum) the
    Gauss-Newton step ``-(sum w J^T J)^-1 sum w J^T r`` is taken and recentred on the
    full-sample step.

    Returns
    -------
    steps : ndarray (n_boot, n)
        Bootstrap deviations of the log scales from the estimate.
    full_step : ndarray (n,)
        The full-sample Gauss-Newton step (the polish).
    """
    n = J_blocks[0].shape[1] if J_blocks else 0
    A = np.array([J.T @ J if len(J) else np.zeros((n, n)) for J in J_blocks])
    g = np.array(
        [J.T @ r if len(J) else np.zeros(n) for J, r in zip(J_blocks, r_blocks, strict=True)]
    )
    full = -np.linalg.lstsq(A.sum(0), g.sum(0), rcond=1e-12)[0]
    rng = np.random.default_rng(seed)
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(strata):
        groups.setdefault(s, []).append(i)
    out = np.empty((n_boot, n))
    for b in range(n_boot):
        w = np.zeros(len(J_blocks))
        for idx in groups.values():
            np.add.at(w, rng.choice(idx, size=len(idx), replace=True), 1.0)
        Ab = np.tensordot(w, A, axes=1)
        gb = w @ g
        out[b] = -np.linalg.lstsq(Ab, gb, rcond=1e-12)[0] - full
    return out, full


def _informing(J_blocks: list[np.ndarray], strata: list[str], k: int) -> tuple[int, int]:
    """Segments carrying at least 1 % of parameter ``k``'s Fisher information, and how many
    strata they fall in."""
    info = np.array([float(J[:, k] @ J[:, k]) if len(J) else 0.0 for J in J_blocks])
    if info.sum() <= 0:
        return 0, 0
    idx = np.flatnonzero(info / info.sum() >= 0.01)
    return len(idx), len({strata[i] for i in idx})


def _small_sample_factor(counts: tuple[int, int]) -> float:
    """Widening of bootstrap percentiles for ``N`` informing segments in ``S`` strata:
    ``t(0.975, N - S) / 1.96 * sqrt(N / (N - S))``. A stratified bootstrap understates the
    variance by ``(n_h - 1) / n_h`` in each stratum, and normal quantiles are too narrow for
    a variance estimated from few clusters."""
    from scipy.stats import t

    n, s = counts
    if n - s < 1:
        return math.inf
    return float(t.ppf(0.975, n - s) / 1.959964 * math.sqrt(n / (n - s)))


def systematic_shifts(
    prob: FitProblem,
    J_blocks: list[np.ndarray],
    r_blocks: list[np.ndarray],
    sigmas: dict,
    per_session: tuple[str, ...] = (),
) -> dict[str, np.ndarray]:
    """Log-scale shift of the estimate per 1-sigma systematic error of the observations.

    ``sigmas`` maps an error of :meth:`FitProblem.observation_directions` to its 1-sigma
    size: a scalar (common to all sessions) or a list per session. The shift is the
    Gauss-Newton response ``-(J^T J)^+ J^T dr`` to the residual change ``dr`` (through the
    robust loss' slope); the shifts of different sources add in quadrature. An error named
    in ``per_session`` is independent from session to session: one shift per session
    (``"name[k]"``), which add in quadrature too (a common error of the same size partly
    cancels between sessions; independent ones do not).
    """
    n = J_blocks[0].shape[1]
    A = sum(J.T @ J for J in J_blocks if len(J))
    Ainv = np.linalg.pinv(A, rcond=1e-12)
    out = {}
    for name, sig in sigmas.items():
        per = np.broadcast_to(np.asarray(sig, float), (len(prob.sessions),))
        if not np.any(per):
            continue
        g = np.zeros((len(prob.sessions), n))
        for i, (J, rt) in enumerate(zip(J_blocks, r_blocks, strict=True)):
            if not len(J):
                continue
            v = prob.observation_directions(i)[name]
            v = v * robust_slope(rt, prob.weights.robust_scale)
            k = prob.segments[i].session
            g[k] += per[k] * (J.T @ v)
        if name in per_session:
            for k in range(len(prob.sessions)):
                if per[k]:
                    out[f"{name}[{k}]"] = -Ainv @ g[k]
        else:
            out[name] = -Ainv @ g.sum(axis=0)
    return out


PROFILE_FRICTION_STEP = 0.1
"""Log step of the central difference for friction's Jacobian column in stage D."""

PROFILE_SPAN = (0.5, 1.5)
"""Stage D's friction grid, factors of stage C's friction. Stage C left friction up to +75 %
above the truth on issue 15's fresh draws (seed 702), outside the former x0.67-1.5."""

ROUGHNESS_PROBE = 0.003
"""Log-scale size of the perturbations that measure the objective's roughness (0.3 %: well
inside the basin, where the smooth part of the cost changes by ~1e-3)."""

TRACKER_OFFSET_SIGMA_PX = 0.2
"""1-sigma systematic deflection error of the colour tracker in contact, px, independent from
session to session. Measured on the twin's noisy frames of robot 6 (pushes of 1-14 px): the
mean error along the force was -0.25 to +0.02 px per session (mean -0.13 px), an offset
rather than a scale; on the identification sessions of issue 15 (4 draws) +0.14 to +0.16 px
on the wall session and -0.06 to -0.02 px on the post session: the offset depends on the
session (push direction, obstacle), so it is propagated per session
(:func:`systematic_shifts` ``per_session``), not as one error common to all."""

STIFFNESS_DRIFT_N = 0.08e-6
"""Table I's repeatability: the 8-day spread of a spring's stiffness changes the force of a
one-pixel deflection by at most 0.08 uN (FACTS). Taken as 1 sigma of the stiffness of a rig
session (relative: 0.08 uN / the robot's resolution; the twin's spring is exact)."""


# ---------------------------------------------------------------------------- identifiability
_DEGENERACIES = [
    (
        "common coil gain vs Ni moment",
        {"ni_moment_scale": 2.0, "coil_gain_*": -1.0},
        "below saturation the force goes ~ gain^2 x Ni moment, so a common factor on all coil "
        "gains trades against the Ni moment. Separated by: a Hall-probe (gaussmeter) reading of "
        "one coil's field at the dish centre (pins that coil's gain: make it --ref-coil), or "
        "pulls in a saturating field (where the Ni body saturates the force goes ~ gain x "
        "moment instead)",
    ),
    (
        "force scale (Ni moment, drag, friction together)",
        {"ni_moment_scale": 1.0, "drag_scale": 1.0, "friction": 1.0},
        "in free (overdamped) motion the speed is (F_mag - mu W) / c, unchanged when the "
        "magnetic force, the drag and the friction scale together. Separated by: pushes "
        "against a fixed obstacle (a wall, a post), where the spring measures the force itself",
    ),
    (
        "friction vs magnetic force",
        {"ni_moment_scale": 1.0, "friction": -1.0},
        "at a single current level the friction offset mu W and the magnetic force are seen "
        "only as their difference. Separated by: pulls or pushes at two or more current levels "
        "(F_mag ~ I^2 below saturation, friction constant)",
    ),
    (
        "drag vs friction",
        {"drag_scale": 1.0, "friction": 1.0},
        "at a single speed the drag c v and the friction mu W are seen only as their sum. "
        "Separated by: free pulls at two or more speeds",
    ),
    (
        "spring stiffness vs forces",
        {"stiffness": 1.0, "ni_moment_scale": 1.0, "drag_scale": 1.0, "friction": 1.0},
        "a stiffer spring reads the same deflection as a larger force. Separated by: a "
        "calibration of the spring against a force probe (ufsmm-sim calibrate)",
    ),
]


def _direction(template: dict, names: list[str]) -> np.ndarray:
    v = np.zeros(len(names))
    for i, n in enumerate(names):
        key = "coil_gain_*" if n.startswith("coil_gain_") else n
        v[i] = template.get(key, 0.0)
    return v


def identifiability(
    J: np.ndarray,
    r: np.ndarray,
    names: list[str],
    *,
    threshold: float = 1.0,
    boot_steps: np.ndarray | None = None,
    weak: float = 0.05,
) -> dict:
    """Degenerate parameter combinations from the Fisher information ``J^T J``.

    Parameters
    ----------
    J : ndarray (m, n)
        Jacobian of the weighted residuals w.r.t. the log scales.
    r : ndarray (m,)
        Residuals (for the noise scale ``s^2 = |r|^2 / (m - n)``).
    names : list of str
    threshold : float
        A direction whose standard deviation (log scale) exceeds this is degenerate (1.0: the
        data cannot tell a factor e from 1).
    boot_steps : ndarray (n_boot, n), optional
        Bootstrap deviations (:func:`bootstrap_steps`); each direction's standard deviation
        is then the larger of the i.i.d. one and the bootstrap's along it.
    weak : float
        Directions with a standard deviation above this (but under ``threshold``) are listed
        as ``weak``.

    Returns
    -------
    dict
        ``eigenvalues``, ``directions`` (eigenvectors as ``{name: weight}``, weakest first),
        ``sd_log`` per direction, ``rank`` (non-degenerate directions), ``degenerate`` (list of
        ``{combination, sd_log, known_as, separate_by}``).
    """
    m, n = J.shape
    s2 = float(r @ r) / max(m - n, 1)
    F = J.T @ J
    lam, V = np.linalg.eigh(F)
    lam = np.clip(lam, 0.0, None)
    with np.errstate(divide="ignore"):
        sd = np.sqrt(s2 / lam)
    if boot_steps is not None and len(boot_steps):
        sd = np.maximum(sd, (boot_steps @ V).std(axis=0))
    degenerate, weak_dirs = [], []
    for k in range(n):
        if weak < sd[k] <= threshold:
            v = V[:, k] / np.max(np.abs(V[:, k]))
            weak_dirs.append(
                {
                    "combination": {
                        nm: round(float(w), 3)
                        for nm, w in zip(names, v, strict=True)
                        if abs(w) > 0.15
                    },
                    "sd_log": float(sd[k]),
                }
            )
        if not sd[k] > threshold:
            continue
        v = V[:, k] / np.max(np.abs(V[:, k]))
        combo = {nm: round(float(w), 3) for nm, w in zip(names, v, strict=True) if abs(w) > 0.15}
        best, best_cos = None, 0.0
        for label, tmpl, why in _DEGENERACIES:
            d = _direction(tmpl, names)
            if not d.any():
                continue
            c = abs(float(d @ V[:, k])) / float(np.linalg.norm(d))
            if c > best_cos:
                best, best_cos = (label, why), c
        entry = {"combination": combo, "sd_log": float(sd[k])}
        if best is not None and best_cos > 0.9:
            entry["known_as"], entry["separate_by"] = best
        else:
            entry["known_as"] = None
            entry["separate_by"] = (
                "excite what moves this combination: drive the coils it involves at several "
                "current levels, in free motion and in pushes against a fixed obstacle"
            )
        degenerate.append(entry)
    return {
        "names": list(names),
        "eigenvalues": lam.tolist(),
        "sd_log": [float(v) for v in sd],
        "directions": [
            {nm: float(w) for nm, w in zip(names, V[:, k], strict=True)} for k in range(n)
        ],
        "rank": int(np.sum(~(sd > threshold))),
        "degenerate": degenerate,
        "weak": weak_dirs,
    }


# ------------------------------------------------------------------------------------ result
@dataclass
class FitResult:
    """Outcome of :func:`fit`. Scales are relative to the base rig.

    ``ci95`` holds the 95 % bootstrap intervals (NaN where not identifiable), ``sigma`` the
    1-sigma of each scale (bootstrap, systematic and roughness terms in quadrature, as in the
    interval), ``sigma_iid`` the i.i.d. Gauss-Newton value
    (for comparison only: it ignores the correlation of residuals within a segment).
    """

    names: list[str]
    scales: np.ndarray
    sigma: np.ndarray
    ci95: np.ndarray
    sigma_iid: np.ndarray
    params: TwinParams
    cost_before: float
    cost_after: float
    before: list[dict]
    after: list[dict]
    validation_before: list[dict] = field(default_factory=list)
    validation_after: list[dict] = field(default_factory=list)
    observations: list[dict] = field(default_factory=list)
    stages: list[dict] = field(default_factory=list)
    identifiability: dict = field(default_factory=dict)
    budget: dict = field(default_factory=dict)
    segments: dict = field(default_factory=dict)
    evaluations: int = 0
    simulated_s: float = 0.0
    seconds: float = 0.0
    success: bool = False
    message: str = ""
    notes: list[str] = field(default_factory=list)
    correlation: np.ndarray | None = None
    parallel: str = "inline"
    cost_jitter: float = math.nan
    """Standard deviation of the cost over points 0.3 % from the solution: the objective's
    roughness (what "the fit's cost is at the truth's, within noise" means)."""

    @property
    def nfev(self) -> int:
        """Parameter vectors evaluated (each replays every segment it needs once)."""
        return self.evaluations

    def fitted_rig(self, rig_dict: dict) -> dict:
        """The base rig mapping with the fitted scales applied."""
        return apply_params(rig_dict, self.params)

    def identifiable(self, name: str) -> bool:
        """Whether ``name`` got a finite interval (no degenerate direction loads on it)."""
        return bool(np.all(np.isfinite(self.ci95[self.names.index(name)])))

    def to_dict(self) -> dict:
        return {
            "parameters": {
                n: {
                    "scale": float(v),
                    "sigma": float(s),
                    "ci95": [float(c[0]), float(c[1])],
                    "sigma_iid": float(si),
                }
                for n, v, s, c, si in zip(
                    self.names, self.scales, self.sigma, self.ci95, self.sigma_iid, strict=True
                )
            },
            "twin_params": self.params.as_dict(),
            "observations": self.observations,
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
            "cost_jitter": self.cost_jitter,
            "stages": self.stages,
            "identifiability": self.identifiability,
            "uncertainty_budget": self.budget,
            "segments": self.segments,
            "before": self.before,
            "after": self.after,
            "validation_before": self.validation_before,
            "validation_after": self.validation_after,
            "evaluations": self.evaluations,
            "simulated_s": self.simulated_s,
            "seconds": self.seconds,
            "parallel": self.parallel,
            "success": self.success,
            "message": self.message,
            "notes": self.notes,
            "correlation": None if self.correlation is None else self.correlation.tolist(),
        }


def _observations(sessions: list[SessionData]) -> tuple[list[dict], list[str]]:
    obs, notes = [], []
    for s in sessions:
        if s.obs_source == "truth" and s.source != "twin":
            raise ConfigError(
                f"{s.path}: a {s.source} session must be fitted against its tracked force; it "
                "has no tracker readings (run: ufsmm-sim track SESSION_DIR --write-session)"
            )
        obs.append(
            {
                "session": str(s.path),
                "source": s.source,
                "force": "tracked (track_* columns)"
                if s.obs_source == "track"
                else "ground truth (twin-made session without tracker readings)",
            }
        )
        if s.obs_source == "truth":
            notes.append(
                f"{s.path}: no tracker readings; fitted against the session's ground truth "
                "(twin-made session), not against a tracked force"
            )
    return obs, notes


def fit(
    sessions: list[SessionData],
    rig_dict: dict,
    groups=DEFAULT_PARAMS,
    *,
    validate: list[SessionData] | None = None,
    bounds: tuple[float, float] = (0.2, 5.0),
    weights: Weights | None = None,
    max_nfev: int = 8,
    workers: int | None = None,
    ray_address: str | None = None,
    pool=None,
    x0: dict[str, float] | None = None,
    ref_coil: int | None = 0,
    n_boot: int = 2000,
    seed: int = 0,
    staged: bool = True,
    friction_profile: bool = True,
    errors: bool = True,
    max_segment_frames: int = 24,
    tracker_offset_sigma_px: float | None = None,
    stiffness_sigma: float | None = None,
    progress=None,
) -> FitResult:
    """Fit twin parameters to sessions (see module docstring).

    Parameters
    ----------
    sessions : list of SessionData
        Training sessions (:func:`~ufsmm_sim.twin.replay.load_session`).
    rig_dict : dict
        Base rig mapping; the fitted scales multiply its values.
    groups : iterable of str
        Any of ``ni_moment_scale, coil_gain, drag_scale, friction, stiffness``.
    validate : list of SessionData, optional
        Held-out sessions, scored before and after (not fitted).
    bounds : (lo, hi)
        Bounds on every scale.
    max_nfev : int
        Iterations cap of each least-squares stage.
    workers, ray_address : optional
        Where replays run (:class:`~ufsmm_sim.parallel.TaskPool`: default all local cores;
        ``ray_address`` for Ray). Ignored when ``pool`` is given.
    x0 : dict, optional
        Starting scales by name (default 1).
    ref_coil : int or None
        Coil whose gain is held when both the Ni moment and the coil gains are fitted (the
        gauge: see :func:`expand_params`); pin it independently, e.g. with a Hall probe.
    n_boot : int
        Bootstrap resamples for the intervals.
    staged : bool
        Stages A and B before the joint fit (default; False: the joint fit from ``x0``).
    friction_profile : bool
        Stage D, the grid along friction's linearised profile after the joint fit (default;
        False: the fit as before issue 15's friction bias was traced, for comparison).
    tracker_offset_sigma_px : float, optional
        1-sigma systematic deflection error of the tracker in contact (default
        :data:`TRACKER_OFFSET_SIGMA_PX`), propagated into the intervals.
    stiffness_sigma : float, optional
        Relative 1-sigma error of the sessions' spring stiffness (default: 0 for twin-made
        sessions, :data:`STIFFNESS_DRIFT_N` / resolution for rig sessions).
    errors : bool
        Score every session with a free-running replay before and after (``before``,
        ``after``, validation); False skips them (tests that only need the scales).
    progress : callable, optional
        ``progress(stage_name, evaluations, cost)`` after each stage.
    """
    from ufsmm_sim.parallel import TaskPool

    if not sessions:
        raise ConfigError("fit needs at least one session")
    lo, hi = bounds
    if not (0 < lo < 1 < hi):
        raise ConfigError(f"bounds must satisfy 0 < lo < 1 < hi, got {bounds}")
    t_start = time.perf_counter()
    names, notes = expand_params(list(groups), sessions, ref_coil)
    observations, obs_notes = _observations(sessions)
    notes += obs_notes
    if "friction" in names and float(rig_dict["substrate"]["friction"]) == 0:
        raise ConfigError("the base rig's friction is 0: a friction scale cannot be fitted")
    x = np.zeros(len(names))
    for k, n in enumerate(names):
        if x0 and n in x0:
            v = float(x0[n])
            if not (lo < v < hi):
                raise ConfigError(f"x0[{n!r}] = {v} outside the bounds {bounds}")
            x[k] = math.log(v)
    own_pool = pool is None
    if own_pool:
        pool = TaskPool(workers=workers, ray_address=ray_address)
    try:
        prob = FitProblem(
            sessions, rig_dict, names, weights, pool, max_segment_frames=max_segment_frames
        )
        notes += prob.notes
        stages: list[dict] = []

        def log_stage(name, x_now, cost, t0, extra=None):
            d = {
                "stage": name,
                "seconds": time.perf_counter() - t0,
                "evaluations": prob.evaluations,
                "cost": cost,
                "scales": dict(zip(names, np.exp(x_now).tolist(), strict=True)),
            }
            d.update(extra or {})
            stages.append(d)
            if progress is not None:
                progress(name, prob.evaluations, cost)

        t0 = time.perf_counter()
        r0 = prob.residuals([x])[0]
        cost_before = 0.5 * float(r0 @ r0)
        log_stage("start", x, cost_before, t0)
        free_idx = prob.select(("free",))
        contact_idx = prob.select(("contact",))
        use_stages = (
            staged
            and {"ni_moment_scale", "drag_scale"} <= set(names)
            and bool(free_idx)
            and bool(contact_idx)
        )
        if staged and not use_stages:
            notes.append(
                "stages A/B skipped (they need the Ni moment and the drag in the fit and both "
                "free and contact segments): joint fit from the start only"
            )
        if use_stages:
            # --- stage A: free motion, everything but the Ni moment (held)
            t0 = time.perf_counter()
            driven_free = set()
            for i in free_idx:
                driven_free |= {
                    k for k, c in enumerate(("+x", "-x", "+y", "-y")) if c in prob.segments[i].coils
                }
            active = [
                k
                for k, n in enumerate(names)
                if n != "ni_moment_scale"
                and (not n.startswith("coil_gain_") or int(n[-1]) in driven_free)
            ]
            # a coarse grid on the drag first: far from the truth the speeds are off by up
            # to x4 and a least-squares start there costs several iterations
            dd = np.array([1.0 if n == "drag_scale" else 0.0 for n in names])
            x, info_a = _scan(prob, x, dd, free_idx, bounds, span=(0.25, 4.0), n_coarse=7)
            info_a.pop("per_segment_cost")
            x, sol = _least_squares(
                prob, x, active, free_idx, 0.03, min(max_nfev, 6), bounds, xtol=1e-2, ftol=1e-3
            )
            log_stage(
                "A: free motion",
                x,
                float(sol.cost),
                t0,
                {
                    "message": str(sol.message),
                    "nfev": int(sol.nfev),
                    "njev": int(sol.njev or 0),
                    "drag_scan": info_a,
                },
            )
            # --- stage B: the force scale on the contact segments
            t0 = time.perf_counter()
            d = np.array([1.0 if n in SCALE_DIRECTION else 0.0 for n in names])
            x, info = _scan(prob, x, d, contact_idx, bounds)
            info.pop("per_segment_cost")
            if info["at_edge"]:
                notes.append(
                    "stage B: the force scale's best grid point is at the edge of x0.4-2.5 of "
                    "the start; the result may lie outside the scanned range"
                )
            log_stage("B: force scale", x, float(min(info["cost"])), t0, {"scan": info})
        # --- stage C: joint least squares on all segments
        t0 = time.perf_counter()
        x, sol = _least_squares(
            prob, x, list(range(len(names))), None, 0.03, max_nfev, bounds, xtol=1e-2, ftol=3e-3
        )
        log_stage(
            "C: joint",
            x,
            float(sol.cost),
            t0,
            {"message": str(sol.message), "nfev": int(sol.nfev), "njev": int(sol.njev or 0)},
        )
        # --- stage D: the friction profile. Free motion sees friction only through the speed
        # offset mu W' / c, so friction trades against the Ni / drag ratio (a speed scale) at
        # ~F_mag / (mu W') : 1: in the 20 draws of issue 15 a +0.6 % Ni / drag error held
        # friction +20 % off, in a valley stage C's 3 % differences do not follow (cost at
        # the truth 2.07, at C's point 2.21). A grid along the valley (the linearised profile:
        # friction stepped, every other parameter re-fitted to first order with C's Jacobian)
        # has no basin to be caught in.
        if friction_profile and "friction" in names and len(names) > 1 and sol.jac is not None:
            t0 = time.perf_counter()
            kf = names.index("friction")
            # friction's column by central differences of +-10 %: at stage C's 3 % forward
            # step it is at the objective's roughness, and the direction with it
            J_d = np.array(sol.jac, float)
            e_f = np.eye(len(names))[kf] * PROFILE_FRICTION_STEP
            r_pm = prob.residuals([x + e_f, x - e_f])
            J_d[:, kf] = (r_pm[0] - r_pm[1]) / (2 * PROFILE_FRICTION_STEP)
            d_prof = profile_direction(J_d, kf)
            x, info_d = _profile_scan(prob, x, d_prof, J_d, kf, bounds, span=PROFILE_SPAN)
            info_d["direction"] = dict(zip(names, d_prof.tolist(), strict=True))
            if info_d["at_edge"]:
                notes.append(
                    f"stage D: the friction profile's best grid point is at the edge of "
                    f"x{PROFILE_SPAN[0]:.2f}-{PROFILE_SPAN[1]:.2f} of stage C's friction; the "
                    "result may lie outside the scanned range"
                )
            log_stage("D: friction profile", x, info_d["best_cost"], t0, {"scan": info_d})
        # --- polish and uncertainty from a Jacobian with a 5 % step (wider than the 3 % of the
        # least-squares stages: it averages over more of the stick-slip roughness)
        t0 = time.perf_counter()
        gauge_extra = []
        if "ni_moment_scale" in names and ref_coil is not None and "coil_gain" in groups:
            gauge_extra = [f"coil_gain_{ref_coil}"]
        r_blocks, J_blocks = _jacobian(prob, x, 0.05, gauge_extra)
        n = len(names)
        Jn = [J[:, :n] for J in J_blocks]
        strata = _strata(prob.segments)
        steps, full = bootstrap_steps(Jn, r_blocks, strata, n_boot=n_boot, seed=seed)
        cost_c = 0.5 * float(sum(float(r @ r) for r in r_blocks))
        # one batch: the Gauss-Newton step (and its half), and four points 0.3 % away whose
        # costs measure the objective's roughness (the twin's stick-slip jitter)
        jit = np.random.default_rng(seed + 7).normal(0.0, ROUGHNESS_PROBE, (4, n))
        cands = [np.clip(x + a * full, math.log(lo), math.log(hi)) for a in (1.0, 0.5)]
        res_c = prob.residuals(cands + [x + j for j in jit])
        costs_c = [0.5 * float(r @ r) for r in res_c]
        cost_jitter = float(np.std([cost_c, *costs_c[2:]], ddof=1))
        best = int(np.argmin(costs_c[:2]))
        polished = costs_c[best] < cost_c
        if polished:
            x, cost_after = cands[best], costs_c[best]
        else:
            cost_after = cost_c
        log_stage("polish + uncertainty", x, cost_after, t0, {"gauss_newton_step_taken": polished})
        J_all = np.concatenate(J_blocks) if J_blocks else np.zeros((0, n))
        r_all = np.concatenate(r_blocks) if r_blocks else np.zeros(0)
        steps_wide = steps
        if gauge_extra:
            steps_wide, _ = bootstrap_steps(J_blocks, r_blocks, strata, n_boot=n_boot, seed=seed)
        ident = identifiability(J_all, r_all, names + gauge_extra, boot_steps=steps_wide)
        ident_fit = identifiability(J_all[:, :n], r_all, names, boot_steps=steps)
        # intervals: bootstrap percentiles, widened for the number of segments each parameter
        # depends on; none for parameters on a degenerate direction
        degenerate_names = set()
        for dg in ident_fit["degenerate"]:
            degenerate_names |= {k for k, w in dg["combination"].items() if abs(w) > 0.3}
        sizes: dict[str, int] = {}
        for s in strata:
            sizes[s] = sizes.get(s, 0) + 1
        # systematic errors of the observations, in quadrature with the bootstrap
        sig_sys = {
            "tracker_offset_px": TRACKER_OFFSET_SIGMA_PX
            if tracker_offset_sigma_px is None
            else tracker_offset_sigma_px,
            "stiffness": [
                (STIFFNESS_DRIFT_N / float(np.min(s_.robot.resolution_N)))
                if s_.source != "twin"
                else 0.0
                for s_ in sessions
            ]
            if stiffness_sigma is None
            else stiffness_sigma,
        }
        shifts = systematic_shifts(prob, Jn, r_blocks, sig_sys, per_session=("tracker_offset_px",))
        sys_sd = np.sqrt(sum(v**2 for v in shifts.values())) if shifts else np.zeros(n)
        # roughness: parameters whose cost differs from the optimum's by less than twice the
        # objective's jitter are indistinguishable (profile half-width of the quadratic model)
        H = sum(J.T @ J for J in Jn if len(J))
        rough = np.sqrt(2.0 * 2.0 * cost_jitter * np.clip(np.diag(np.linalg.pinv(H)), 0, None))
        ci = np.full((n, 2), np.nan)
        sd_log = steps.std(axis=0)
        factors = []
        for k, nm in enumerate(names):
            fac = _small_sample_factor(_informing(Jn, strata, k))
            factors.append(fac)
            if nm in degenerate_names:
                continue
            q = np.percentile(steps[:, k], [2.5, 97.5]) * fac
            half = np.sqrt(q**2 + (1.959964 * sys_sd[k]) ** 2 + rough[k] ** 2)
            ci[k] = np.exp(x[k] + np.sign(q) * half)
        budget = {
            "relative_sd_bootstrap": sd_log.tolist(),
            "small_sample_factor": factors,
            "relative_sd_systematic": {k: np.abs(v).tolist() for k, v in shifts.items()},
            "cost_jitter": cost_jitter,
            "roughness_half_width": rough.tolist(),
            "systematic_sigmas": {
                k: (v if np.isscalar(v) else list(v)) for k, v in sig_sys.items()
            },
        }
        scales = np.exp(x)
        # the 1-sigma carries the roughness term too (as the interval does): without it a
        # parameter the objective cannot resolve (friction at the 60 nm film: a 5 % change
        # moves the robot 0.05 um per frame, below the stick-slip jitter) reported 2.6 % for
        # a 19 % error
        sigma = scales * np.sqrt(sd_log**2 + sys_sd**2 + (rough / 1.959964) ** 2)
        for k, nm in enumerate(names):
            lo_k, hi_k = ci[k]
            if (
                np.isfinite(lo_k)
                and np.isfinite(hi_k)
                and max(scales[k] / lo_k, hi_k / scales[k]) > 1.05
            ):
                notes.append(
                    f"{nm}: 95 % interval {lo_k:.3g}-{hi_k:.3g} (x{lo_k / scales[k]:.3f}-"
                    f"{hi_k / scales[k]:.3f}): these sessions do not determine it to 5 %"
                )
        m = len(r_all)
        s2 = float(r_all @ r_all) / max(m - n, 1)
        try:
            sigma_iid = scales * np.sqrt(np.diag(s2 * np.linalg.inv(J_all[:, :n].T @ J_all[:, :n])))
        except np.linalg.LinAlgError:
            sigma_iid = np.full(n, np.nan)
        corr = np.corrcoef(steps.T) if n > 1 else None
        at_bound = [
            nm
            for nm, v in zip(names, x, strict=True)
            if min(v - math.log(lo), math.log(hi) - v) < 1e-3
        ]
        if at_bound:
            notes.append(f"at a bound (result unreliable): {at_bound}")
        for dg in ident["degenerate"]:
            notes.append(
                "not identifiable from these sessions: "
                + ", ".join(f"{w:+g} x log {k}" for k, w in dg["combination"].items())
                + (f" ({dg['known_as']})" if dg.get("known_as") else "")
                + f"; {dg['separate_by']}"
            )
        p = params_from_vector(names, scales)
        before, after, vb, va = [], [], [], []
        if errors:
            p0 = params_from_vector(names, [float((x0 or {}).get(nm, 1.0)) for nm in names])
            jobs = [
                (s, rig_dict, q) for q in (p0, p) for s in list(sessions) + list(validate or [])
            ]
            res = pool.map(_session_errors_task, jobs)
            k = len(sessions) + len(validate or [])
            before, after = res[: len(sessions)], res[k : k + len(sessions)]
            vb, va = res[len(sessions) : k], res[k + len(sessions) :]
        seg_summary = {
            "count": len(prob.segments),
            "free": len(free_idx),
            "contact": len(contact_idx),
            "strata": {s: sizes[s] for s in sorted(sizes)},
            "max_frames": max_segment_frames,
        }
        return FitResult(
            names=names,
            scales=scales,
            sigma=sigma,
            ci95=ci,
            sigma_iid=sigma_iid,
            params=p,
            cost_before=cost_before,
            cost_after=cost_after,
            before=before,
            after=after,
            validation_before=vb,
            validation_after=va,
            observations=observations,
            stages=stages,
            identifiability=ident,
            budget=budget,
            segments=seg_summary,
            evaluations=prob.evaluations,
            simulated_s=prob.simulated_s,
            seconds=time.perf_counter() - t_start,
            success=bool(sol.success) and not at_bound,
            message=str(sol.message),
            notes=notes,
            correlation=corr,
            parallel=f"{pool.kind} ({pool.parallelism})",
            cost_jitter=cost_jitter,
        )
    finally:
        if own_pool:
            pool.close()


def write_fitted_rig(path, rig_dict: dict, result: FitResult, base_source: str = "") -> dict:
    """Write the fitted rig YAML (the base rig's schema, values replaced; a comment header
    records the fit) and return the mapping. The file loads with
    :func:`ufsmm_sim.catalog.load_rig` and ``--rig``."""
    from pathlib import Path

    import yaml

    from ufsmm_sim.catalog import rig_from_dict

    d = result.fitted_rig(rig_dict)
    d["name"] = f"{rig_dict.get('name', 'rig')}-fitted"
    rig_from_dict(d, str(path))  # never write a file that would not load
    head = [
        f"# Fitted by ufsmm-sim fit from {len(result.before) or len(result.observations)} "
        f"session(s); base rig {base_source}",
        "# scale [95 % bootstrap interval] relative to the base rig:",
    ]
    head += [
        f"#   {n}: {v:.5f} [{c[0]:.5f}, {c[1]:.5f}]"
        for n, v, c in zip(result.names, result.scales, result.ci95, strict=True)
    ]
    head += [f"# note: {n}" for n in result.notes]
    Path(path).write_text("\n".join(head) + "\n" + yaml.safe_dump(d, sort_keys=False))
    return d
