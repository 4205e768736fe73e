"""Identify twin parameters from recorded sessions (``ufsmm-sim fit``).

Method
------
Parameters are multiplicative scales on a base rig (:class:`~ufsmm_sim.twin.replay.TwinParams`)
fitted in log space with :func:`scipy.optimize.least_squares` (trust-region reflective,
bounds ``[lo, hi]`` on every scale). Each residual evaluation replays every session through
the twin, physics only (no rendering, the twin's true spring force), and stacks per frame:

* robot position error / ``pos_sigma_m`` (default one camera pixel, 6.17 um),
* heading error / ``heading_sigma_rad`` (default 1 degree),
* spring force error per robot axis / the robot's resolution (stiffness x one pixel),

over the frames with a valid observation. The Jacobian is taken by forward differences
(step ``diff_step`` in log scale), its columns evaluated in parallel worker processes.
Uncertainty: ``cov = s^2 (J^T J)^-1`` at the solution with ``s^2 = |r|^2 / (m - n)``; as the
parameters are logs, ``sigma`` of a scale is ``scale * sigma_log`` (relative ``sigma_log``).
Coils never driven in any session cannot be identified: their gains are left at 1 and
reported so.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.twin.replay import SessionData, TwinParams, apply_params, replay

PARAM_GROUPS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction", "stiffness")
DEFAULT_PARAMS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction")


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
            "against the Ni moment; hold one coil's gain (ref_coil / --ref-coil)"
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


def params_from_vector(names: list[str], scales) -> TwinParams:
    """TwinParams with the named scales set (others 1)."""
    kw: dict = {}
    gains = [1.0, 1.0, 1.0, 1.0]
    for n, v in zip(names, scales, strict=True):
        v = float(v)
        if n.startswith("coil_gain_"):
            gains[int(n[-1])] = v
        elif n == "friction":
            kw["friction_scale"] = v
        elif n == "stiffness":
            kw["stiffness_scale"] = v
        else:
            kw[n] = v
    return TwinParams(coil_gain=tuple(gains), **kw)


@dataclass(frozen=True)
class Weights:
    """Residual scales (what counts as one unit of discrepancy)."""

    pos_sigma_m: float = 6.17e-6
    heading_sigma_rad: float = math.radians(1.0)
    force_sigma_N: tuple[float, float] | None = None  # None: the robot's resolution


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def session_residuals(s: SessionData, rig_dict: dict, p: TwinParams, w: Weights) -> np.ndarray:
    """Weighted residual vector of one session (see module docstring)."""
    r = replay(s, rig_dict, p)
    ok = s.obs_ok
    fs = np.asarray(w.force_sigma_N if w.force_sigma_N else s.robot.resolution_N)
    dpos = (r.pose[ok, :2] - s.obs_pose[ok, :2]) / w.pos_sigma_m
    dth = wrap_angle(r.pose[ok, 2] - s.obs_pose[ok, 2]) / w.heading_sigma_rad
    df = (r.force_N[ok] - s.obs_force_N[ok]) / fs
    return np.concatenate([dpos.ravel(), dth, df.ravel()])


def _all_residuals(args) -> np.ndarray:
    sessions, rig_dict, names, x, w = args
    p = params_from_vector(names, np.exp(x))
    return np.concatenate([session_residuals(s, rig_dict, p, w) for s in sessions])


def session_errors(s: SessionData, rig_dict: dict, p: TwinParams) -> dict:
    """Plain-unit error summary of one session under ``p`` (physics replay, true force)."""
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


@dataclass
class FitResult:
    """Outcome of :func:`fit`. Scales are relative to the base rig."""

    names: list[str]
    scales: np.ndarray
    sigma: np.ndarray  # 1-sigma of each scale (same units), NaN if not estimable
    params: TwinParams
    cost_before: float
    cost_after: float
    before: list[dict]
    after: list[dict]
    validation_before: list[dict] = field(default_factory=list)
    validation_after: list[dict] = field(default_factory=list)
    nfev: int = 0
    njev: int = 0
    seconds: float = 0.0
    success: bool = False
    message: str = ""
    notes: list[str] = field(default_factory=list)
    correlation: np.ndarray | None = None

    def fitted_rig(self, rig_dict: dict) -> dict:
        """The base rig mapping with the fitted scales applied."""
        return apply_params(rig_dict, self.params)

    def to_dict(self) -> dict:
        return {
            "parameters": {
                n: {"scale": float(v), "sigma": float(s)}
                for n, v, s in zip(self.names, self.scales, self.sigma, strict=True)
            },
            "twin_params": self.params.as_dict(),
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
            "before": self.before,
            "after": self.after,
            "validation_before": self.validation_before,
            "validation_after": self.validation_after,
            "nfev": self.nfev,
            "njev": self.njev,
            "seconds": self.seconds,
            "success": self.success,
            "message": self.message,
            "notes": self.notes,
            "correlation": None if self.correlation is None else self.correlation.tolist(),
        }


class _Problem:
    """Residuals and a parallel forward-difference Jacobian, sharing evaluations."""

    def __init__(self, sessions, rig_dict, names, w, diff_step, pool) -> None:
        self.args = (sessions, rig_dict, names)
        self.w, self.h, self.pool = w, diff_step, pool
        self._cache: tuple[bytes, np.ndarray] | None = None
        self.nfev = 0

    def _eval(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        self.nfev += len(xs)
        jobs = [(*self.args, x, self.w) for x in xs]
        if self.pool is None or len(xs) == 1:
            return [_all_residuals(j) for j in jobs]
        return list(self.pool.map(_all_residuals, jobs))

    def fun(self, x: np.ndarray) -> np.ndarray:
        key = np.asarray(x).tobytes()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, self._eval([np.asarray(x, float)])[0])
        return self._cache[1]

    def jac(self, x: np.ndarray, *_a) -> np.ndarray:
        f0 = self.fun(x)
        xs = []
        for k in range(len(x)):
            xk = np.array(x, float)
            xk[k] += self.h
            xs.append(xk)
        cols = self._eval(xs)
        return np.stack([(c - f0) / self.h for c in cols], axis=1)


def fit(
    sessions: list[SessionData],
    rig_dict: dict,
    groups=DEFAULT_PARAMS,
    *,
    validate: list[SessionData] | None = None,
    bounds: tuple[float, float] = (0.2, 5.0),
    weights: Weights | None = None,
    diff_step: float = 1e-2,
    xtol: float = 1e-8,
    max_nfev: int = 30,
    workers: int | None = None,
    x0: dict[str, float] | None = None,
    ref_coil: int | None = 0,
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
        Maximum least-squares iterations (each costs ``1 + n_params`` replays per session).
    workers : int, optional
        Processes for the Jacobian columns (default: CPU count, capped at ``n_params``).
    x0 : dict, optional
        Starting scales by name (default 1).
    ref_coil : int or None
        Coil whose gain is held when both the Ni moment and the coil gains are fitted (the
        gauge: see :func:`expand_params`); pin it independently, e.g. with a Hall probe.
    """
    from scipy.optimize import least_squares

    if not sessions:
        raise ConfigError("fit needs at least one session")
    lo, hi = bounds
    if not (0 < lo < 1 < hi):
        raise ConfigError(f"bounds must satisfy 0 < lo < 1 < hi, got {bounds}")
    w = weights or Weights()
    names, notes = expand_params(list(groups), sessions, ref_coil)
    for s in sessions:
        if s.obs_source == "truth":
            notes.append(
                f"{s.path}: no tracker readings; fitted against the session's ground truth "
                "(twin-made session)"
            )
    if "friction" in names and float(rig_dict["substrate"]["friction"]) == 0:
        raise ConfigError("the base rig's friction is 0: a friction scale cannot be fitted")
    start = np.zeros(len(names))
    for k, n in enumerate(names):
        if x0 and n in x0:
            start[k] = math.log(float(x0[n]))
    n_workers = workers or min(os.cpu_count() or 1, len(names))
    t0 = time.perf_counter()
    p_start = params_from_vector(names, np.exp(start))
    before = [session_errors(s, rig_dict, p_start) for s in sessions]
    pool = ProcessPoolExecutor(n_workers) if n_workers > 1 else None
    try:
        prob = _Problem(sessions, rig_dict, names, w, diff_step, pool)
        r0 = prob.fun(start)
        sol = least_squares(
            prob.fun,
            start,
            jac=prob.jac,
            bounds=(np.full(len(names), math.log(lo)), np.full(len(names), math.log(hi))),
            x_scale="jac",
            max_nfev=max_nfev,
            xtol=xtol,
            ftol=1e-10,
            gtol=1e-10,
        )
        J = prob.jac(sol.x)
        nfev = prob.nfev
    finally:
        if pool is not None:
            pool.shutdown()
    scales = np.exp(sol.x)
    m, n = J.shape
    s2 = float(sol.fun @ sol.fun) / max(m - n, 1)
    try:
        cov_log = s2 * np.linalg.inv(J.T @ J)
        sd = np.sqrt(np.clip(np.diag(cov_log), 0, None))
        corr = cov_log / np.outer(sd, sd)
        sigma = scales * sd
    except np.linalg.LinAlgError:
        sigma, corr = np.full(n, np.nan), None
        notes.append("J^T J is singular at the solution: parameters are not all identifiable")
    at_bound = [
        nm
        for nm, x in zip(names, sol.x, strict=True)
        if min(x - math.log(lo), math.log(hi) - x) < 1e-3
    ]
    if at_bound:
        notes.append(f"at a bound (result unreliable): {at_bound}")
    p = params_from_vector(names, scales)
    after = [session_errors(s, rig_dict, p) for s in sessions]
    vb = [session_errors(s, rig_dict, p_start) for s in validate or []]
    va = [session_errors(s, rig_dict, p) for s in validate or []]
    return FitResult(
        names=names,
        scales=scales,
        sigma=sigma,
        params=p,
        cost_before=0.5 * float(r0 @ r0),
        cost_after=float(sol.cost),
        before=before,
        after=after,
        validation_before=vb,
        validation_after=va,
        nfev=nfev,
        njev=int(sol.njev or 0),
        seconds=time.perf_counter() - t0,
        success=bool(sol.success),
        message=str(sol.message),
        notes=notes,
        correlation=corr,
    )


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
        f"# Fitted by ufsmm-sim fit from {len(result.before)} session(s); base rig {base_source}",
        "# scale (1-sigma) relative to the base rig:",
    ]
    head += [
        f"#   {n}: {v:.5f} ({s:.5f})"
        for n, v, s in zip(result.names, result.scales, result.sigma, strict=True)
    ]
    head += [f"# note: {n}" for n in result.notes]
    Path(path).write_text("\n".join(head) + "\n" + yaml.safe_dump(d, sort_keys=False))
    return d
