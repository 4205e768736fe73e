"""Twin-vs-session comparison (``ufsmm-sim compare``): metrics, plots, report.

Force traces compared (robot frame, uN):

* **session**: the session's tracked force (``track_*`` columns; or, when the session has
  none and a tracker is available, the tracker run on the session's frames; or, for a
  twin-made session without either, its ground truth, and the report says so),
* **twin true**: the twin's spring force ``-K * deflection`` during the replay,
* **twin tracked**: the same tracker run on the twin's rendered frames (when a tracker is
  available: :func:`default_tracker_factory`; the tracker never sees ground truth).

Definitions (all in :func:`force_metrics`): RMSE per axis and of the force vector; a frame
is *in contact* when the reference trace's magnitude exceeds ``contact_threshold_N``
(default: twice the robot's resolution, i.e. a 2-pixel deflection on its stiffer axis, so
tracker noise of about a pixel is not counted as contact); the mean percentage error is
``100 * |F_b - F_a| / |F_a|`` averaged over those frames; the peak error is
``max|F_b| - max|F_a|``; the lag is the shift of ``|F_b|`` against ``|F_a|`` (mean removed)
that maximises their cross-correlation, positive when ``b`` lags ``a``, searched within
+/- ``max_lag_s``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.twin.fit import wrap_angle
from ufsmm_sim.twin.replay import SessionData, TwinParams, load_rig_dict, load_session, replay

TRACKER_MODULE = "ufsmm_sim.tracking.color"


def default_tracker_factory():
    """``factory(robot, camera_config) -> tracker`` for the colour tracker, or None when the
    tracker module is not installed (the report then says the tracked traces are missing;
    ground truth is never put in their place)."""
    import importlib

    try:
        mod = importlib.import_module(TRACKER_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name and TRACKER_MODULE.startswith(exc.name):
            return None
        raise
    return lambda robot, camera: mod.ColorTracker(robot, camera)


def _finite(v):
    """JSON-safe value (NaN/inf -> None, numpy -> Python)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, np.ndarray):
        return _finite(v.tolist())
    if isinstance(v, np.integer | np.bool_):
        return v.item()
    if isinstance(v, float | np.floating):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


def trajectory_metrics(t_s, ref_pose, pose, ok) -> dict:
    """Position (um) and heading (deg) error of ``pose`` against ``ref_pose`` over ``ok``."""
    d = np.hypot(*(pose[:, :2] - ref_pose[:, :2]).T) * 1e6
    h = np.degrees(wrap_angle(pose[:, 2] - ref_pose[:, 2]))
    d[~ok], h[~ok] = np.nan, np.nan
    return {
        "frames": int(ok.sum()),
        "position_rms_um": float(np.sqrt(np.nanmean(d**2))),
        "position_max_um": float(np.nanmax(d)),
        "position_final_um": float(d[ok][-1]),
        "heading_rms_deg": float(np.sqrt(np.nanmean(h**2))),
        "heading_max_deg": float(np.nanmax(np.abs(h))),
        "position_error_um": d.tolist(),
        "heading_error_deg": h.tolist(),
    }


def xcorr_lag(a: np.ndarray, b: np.ndarray, dt: float, max_lag: int) -> tuple[float, float]:
    """Lag (s, positive: ``b`` lags ``a``) maximising the cross-correlation, and the
    correlation coefficient there; NaN when a trace is constant."""
    a, b = a - a.mean(), b - b.mean()
    if np.std(a) < 1e-15 or np.std(b) < 1e-15:
        return math.nan, math.nan
    n = len(a)
    best, best_k = -np.inf, 0
    for k in range(-max_lag, max_lag + 1):
        if k >= 0:
            x, y = a[: n - k], b[k:]
        else:
            x, y = a[-k:], b[: n + k]
        if len(x) < 3:
            continue
        c = float(np.dot(x, y) / (np.linalg.norm(x) * np.linalg.norm(y) + 1e-300))
        if c > best:
            best, best_k = c, k
    return best_k * dt, best


def force_metrics(t_s, fa, fb, ok, contact_threshold_N: float, max_lag_s: float = 0.5) -> dict:
    """Metrics of force trace ``fb`` against reference ``fa`` (both (n, 2), N) over ``ok``."""
    ok = ok & np.all(np.isfinite(fa), axis=1) & np.all(np.isfinite(fb), axis=1)
    if not ok.any():
        return {"frames": 0}
    a, b = fa[ok] * 1e6, fb[ok] * 1e6
    e = b - a
    ma, mb = np.hypot(*a.T), np.hypot(*b.T)
    contact = ma > contact_threshold_N * 1e6
    dt = float(np.median(np.diff(t_s)))
    lag, corr = xcorr_lag(ma, mb, dt, max(1, min(len(ma) // 4, round(max_lag_s / dt))))
    return {
        "frames": int(ok.sum()),
        "rmse_x_uN": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        "rmse_y_uN": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "rmse_uN": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
        "bias_x_uN": float(e[:, 0].mean()),
        "bias_y_uN": float(e[:, 1].mean()),
        "contact_frames": int(contact.sum()),
        "mean_pct_error_in_contact": float(
            np.mean(np.hypot(*e[contact].T) / ma[contact]) * 100 if contact.any() else math.nan
        ),
        "peak_ref_uN": float(ma.max()),
        "peak_uN": float(mb.max()),
        "peak_error_uN": float(mb.max() - ma.max()),
        "lag_s": lag,
        "lag_correlation": corr,
    }


def _load_tracking_if_needed(path, factory, notes: list[str]) -> SessionData:
    """Load a session; a rig session without tracker readings is tracked first (in memory:
    the session folder is not changed) when a tracker is available."""
    from ufsmm_sim.session import SessionReader, track_session

    meta = SessionReader(path).meta
    try:
        return load_session(path)
    except ConfigError as exc:
        if factory is None or meta.get("source") == "twin" or "no tracker readings" not in str(exc):
            raise
    from ufsmm_sim.twin.replay import _camera_from_meta, _robot_from_meta

    trk = factory(_robot_from_meta(meta, str(path)), _camera_from_meta(meta))
    tracks = track_session(path, trk, write=False)
    notes.append(
        f"the session had no tracker readings: the tracker ran on its {tracks['frames']} "
        f"stored frames ({tracks['ok']} ok; not written back: ufsmm-sim track SESSION_DIR "
        "--write-session does that)"
    )
    return load_session(path, tracks=tracks["readings"])


def compare_session(
    session,
    out_dir=None,
    rig=None,
    params: TwinParams | None = None,
    *,
    tracker_factory="default",
    contact_threshold_N: float | None = None,
    seed: int = 0,
    plots: bool = True,
) -> dict:
    """Replay a session in the twin and compare (see module docstring).

    Parameters
    ----------
    session : str, Path or SessionData
    out_dir : str or Path, optional
        Where ``report.md``, ``comparison.json`` and the PNG plots go (None: nothing written).
    rig : str or Path, optional
        Rig file for the twin (e.g. a fitted rig); default: the shipped default rig, never
        the rig named in the session's metadata (for a twin-made session that would be the
        very rig that made it). The result records which rig was used and why.
    params : TwinParams, optional
        Extra scales on that rig.
    tracker_factory : callable, "default" or None
        ``factory(robot, camera_config) -> tracker`` with ``update(frame) -> reading``;
        ``"default"``: :func:`default_tracker_factory`; None: no tracking.
    contact_threshold_N : float, optional
        Default: 2 x the robot's larger resolution.

    Returns
    -------
    dict
        Everything in ``comparison.json``.
    """
    t0 = time.perf_counter()
    if tracker_factory == "default":
        factory = default_tracker_factory()
        tracker_state = "installed" if factory is not None else "not installed"
    else:
        factory = tracker_factory
        tracker_state = "given" if factory is not None else "off"
    pre_notes = []
    if isinstance(session, SessionData):
        sd = session
    else:
        sd = _load_tracking_if_needed(session, factory, pre_notes)
    notes: list[str] = pre_notes + list(sd.notes)
    if rig is not None:
        rig_dict, rig_src = load_rig_dict(rig)
        rig_how = "--rig"
    else:
        rig_dict, rig_src = load_rig_dict(None)
        rig_how = "shipped default (no --rig given)"
    from ufsmm_sim.catalog import rig_from_dict

    cam = rig_from_dict(rig_dict, rig_src).camera

    # --- the session's force trace
    sess_force, sess_pose, sess_ok = sd.obs_force_N, sd.obs_pose, sd.obs_ok
    if sd.obs_source == "track":
        sess_label = "session tracked (track_* columns)"
    elif factory is not None:
        from ufsmm_sim.session import SessionReader

        trk = factory(sd.robot, cam)
        sess_force = np.full((sd.n, 2), np.nan)
        sess_pose = np.full((sd.n, 3), np.nan)
        sess_ok = np.zeros(sd.n, dtype=bool)
        for i, fr in enumerate(SessionReader(sd.path).frames()):
            rd = trk.update(fr)
            if rd is not None and rd.ok:
                sess_ok[i] = True
                sess_pose[i] = (rd.x_m, rd.y_m, rd.theta_rad)
                sess_force[i] = (rd.fx_uN * 1e-6, rd.fy_uN * 1e-6)
        sess_label = "session tracked (tracker run on the session's frames)"
    else:
        sess_label = "session ground truth (no tracker readings and no tracker run)"
        notes.append(
            "the session has no tracker readings and no tracker ran on its frames "
            f"(tracker {tracker_state}): the session trace is its ground truth (twin-made "
            "session), not a tracked force"
        )
    if factory is None and tracker_state == "not installed":
        notes.append(
            f"no tracker ({TRACKER_MODULE} not installed): the twin-tracked trace is missing"
        )
    elif factory is None:
        notes.append("tracking of the twin's frames is off (--no-tracker): physics only")

    # --- replay
    tracker = factory(sd.robot, cam) if factory is not None else None
    rp = replay(sd, rig_dict, params, tracker=tracker, seed=seed)
    if rp.diverged_at is not None:
        notes.append(f"the twin left the dish or diverged at frame {rp.diverged_at}")
    thr = (
        contact_threshold_N
        if contact_threshold_N is not None
        else 2.0 * float(np.max(sd.robot.resolution_N))
    )
    traj = trajectory_metrics(sd.t_s, sess_pose, rp.pose, sess_ok)
    forces = {"session_vs_twin_true": force_metrics(sd.t_s, sess_force, rp.force_N, sess_ok, thr)}
    if rp.tracked_force_N is not None:
        forces["session_vs_twin_tracked"] = force_metrics(
            sd.t_s, sess_force, rp.tracked_force_N, sess_ok & rp.tracked_ok, thr
        )
        forces["twin_true_vs_twin_tracked"] = force_metrics(
            sd.t_s, rp.force_N, rp.tracked_force_N, rp.tracked_ok, thr
        )
    res = sd.robot.resolution_N * 1e6
    result = {
        "session": str(sd.path),
        "frames": sd.n,
        "duration_s": float(sd.t_s[-1] - sd.t_s[0]),
        "robot": {
            "id": sd.robot.robot_id,
            "k_N_per_m": sd.robot.k_N_per_m.tolist(),
            "resolution_uN": res.tolist(),
        },
        "rig": {
            "file": rig_src,
            "chosen_by": rig_how,
            "params": (params or TwinParams()).as_dict(),
        },
        "initial_pose": {
            "x_m": sd.init_pose[0],
            "y_m": sd.init_pose[1],
            "theta_rad": sd.init_pose[2],
            "source": sd.init_source,
            "parts": {k: list(v) for k, v in sd.init_parts.items()},
        },
        "session_trace": sess_label,
        "observations": sd.obs_source,
        "tracker": None if factory is None else TRACKER_MODULE,
        "tracker_state": tracker_state,
        "contact_threshold_uN": thr * 1e6,
        "trajectory": traj,
        "forces": forces,
        "force_rmse_below_resolution": bool(
            forces["session_vs_twin_true"].get("rmse_uN", math.inf) < float(np.min(res))
        ),
        "diverged_at_frame": rp.diverged_at,
        "notes": notes,
        "traces": {
            "t_s": sd.t_s.tolist(),
            "session_pose": sess_pose.tolist(),
            "session_force_uN": (sess_force * 1e6).tolist(),
            "twin_pose": rp.pose.tolist(),
            "twin_true_force_uN": (rp.force_N * 1e6).tolist(),
            "twin_tracked_force_uN": None
            if rp.tracked_force_N is None
            else (rp.tracked_force_N * 1e6).tolist(),
        },
    }
    result["seconds"] = time.perf_counter() - t0
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        pngs = write_plots(result, sd, out) if plots else []
        result["plots"] = pngs
        (out / "comparison.json").write_text(json.dumps(_finite(result), indent=1))
        (out / "report.md").write_text(report_markdown(result))
    return result


# ------------------------------------------------------------------------------- plots
def write_plots(result: dict, sd: SessionData, out: Path) -> list[str]:
    """trajectory.png, forces.png, errors.png in ``out``; returns their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    tr = result["traces"]
    t = np.array(tr["t_s"])
    sp, tp = np.array(tr["session_pose"]), np.array(tr["twin_pose"])
    sf, tf = np.array(tr["session_force_uN"]), np.array(tr["twin_true_force_uN"])
    kf = None if tr["twin_tracked_force_uN"] is None else np.array(tr["twin_tracked_force_uN"])
    label = result["session_trace"].split(" (")[0]

    fig, ax = plt.subplots(figsize=(6, 5.5))
    for o in sd.scene.obstacles:
        w, h = o.size_m
        c, s = math.cos(o.pose[2]), math.sin(o.pose[2])
        corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
        xy = corners @ np.array([[c, s], [-s, c]]) + o.pose[:2]
        ax.add_patch(Polygon(xy * 1e3, closed=True, color="0.6", label=f"obstacle {o.name}"))
    ax.plot(sp[:, 0] * 1e3, sp[:, 1] * 1e3, "k.-", ms=3, lw=1, label=label)
    ax.plot(tp[:, 0] * 1e3, tp[:, 1] * 1e3, "r.-", ms=3, lw=1, label="twin")
    ax.plot(*(tp[0, :2] * 1e3), "go", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    tm = result["trajectory"]
    ax.set_title(
        f"trajectory: RMS error {tm['position_rms_um']:.1f} um, "
        f"heading {tm['heading_rms_deg']:.2f} deg"
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    thr = result["contact_threshold_uN"]
    for k, (axk, name) in enumerate(zip(axes, ("x", "y"), strict=True)):
        axk.plot(t, sf[:, k], "k-", lw=1.5, label=label)
        axk.plot(t, tf[:, k], "r--", lw=1.2, label="twin true")
        if kf is not None:
            axk.plot(t, kf[:, k], "b:", lw=1.2, label="twin tracked")
        axk.axhline(thr, color="0.7", lw=0.8, ls="-.")
        axk.set_ylabel(f"F{name} (uN)")
        axk.grid(alpha=0.3)
    fm = result["forces"]["session_vs_twin_true"]
    axes[0].set_title(
        f"spring force, robot frame: RMSE twin true {fm.get('rmse_uN', math.nan):.2f} uN "
        f"(resolution {min(result['robot']['resolution_uN']):.2f} uN)"
    )
    axes[0].legend(fontsize=8, loc="upper left")
    axes[1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "forces.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    ok = np.all(np.isfinite(sf), axis=1)
    e = (tf - sf)[ok]
    axes[0].hist(e[:, 0], bins=30, alpha=0.6, label="x")
    axes[0].hist(e[:, 1], bins=30, alpha=0.6, label="y")
    if kf is not None:
        ok2 = ok & np.all(np.isfinite(kf), axis=1)
        ek = (kf - sf)[ok2]
        axes[0].hist(np.hypot(*ek.T), bins=30, histtype="step", color="b", label="|tracked|")
    axes[0].set_xlabel("twin - session force (uN)")
    axes[0].legend(fontsize=8)
    pe = np.array(tm["position_error_um"], dtype=float)
    axes[1].hist(pe[np.isfinite(pe)], bins=30, color="0.4")
    axes[1].set_xlabel("position error (um)")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=110)
    plt.close(fig)
    return ["trajectory.png", "forces.png", "errors.png"]


def _row(name: str, m: dict) -> str:
    if not m.get("frames"):
        return f"| {name} | - | - | - | - | - | - | - |"

    def f(v, fmt=".2f"):
        return "-" if v is None or not math.isfinite(v) else format(v, fmt)

    return (
        f"| {name} | {f(m['rmse_x_uN'])} | {f(m['rmse_y_uN'])} | {f(m['rmse_uN'])} | "
        f"{f(m['mean_pct_error_in_contact'], '.1f')} ({m['contact_frames']}) | "
        f"{f(m['peak_error_uN'])} | {f(m['lag_s'], '.3f')} | {f(m['lag_correlation'], '.3f')} |"
    )


def report_markdown(r: dict) -> str:
    """The Markdown report of a :func:`compare_session` result."""
    tm = r["trajectory"]
    res, ip = r["robot"]["resolution_uN"], r["initial_pose"]
    thr = r["contact_threshold_uN"]
    lines = [
        f"# Twin vs session: {r['session']}",
        "",
        f"- frames: {r['frames']} over {r['duration_s']:.2f} s; robot {r['robot']['id']} "
        f"(K = {r['robot']['k_N_per_m'][0]:.3f}, {r['robot']['k_N_per_m'][1]:.3f} N/m, "
        f"resolution {res[0]:.2f} / {res[1]:.2f} uN)",
        f"- twin rig: `{r['rig']['file']}` (chosen by {r['rig']['chosen_by']})",
        f"- initial pose: ({r['initial_pose']['x_m'] * 1e6:.1f}, "
        f"{r['initial_pose']['y_m'] * 1e6:.1f}) um, "
        f"{math.degrees(ip['theta_rad']):.2f} deg, from {ip['source']}",
        f"- session trace: {r['session_trace']}; tracker: "
        f"{r['tracker'] or r.get('tracker_state', 'none')}",
        f"- contact threshold: |F| > {thr:.2f} uN (default: 2 x the larger resolution)",
        "",
        "## Trajectory",
        "",
        f"Position error RMS {tm['position_rms_um']:.1f} um, max {tm['position_max_um']:.1f} um, "
        f"final {tm['position_final_um']:.1f} um; heading error RMS "
        f"{tm['heading_rms_deg']:.2f} deg, max {tm['heading_max_deg']:.2f} deg.",
        "",
        "![trajectory](trajectory.png)",
        "",
        "## Forces",
        "",
        "| pair (reference vs other) | RMSE x (uN) | RMSE y (uN) | RMSE (uN) | mean % error in "
        "contact (frames) | peak error (uN) | lag (s) | corr |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, m in r["forces"].items():
        lines.append(_row(k.replace("_", " "), m))
    lines += [
        "",
        f"Force RMSE (session vs twin true) below the robot's resolution: "
        f"**{'yes' if r['force_rmse_below_resolution'] else 'no'}**.",
        "",
        "![forces](forces.png)",
        "",
        "![errors](errors.png)",
        "",
    ]
    if r["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in r["notes"]] + [""]
    lines.append(f"Computed in {r['seconds']:.1f} s; every figure is in comparison.json.")
    return "\n".join(lines) + "\n"


def load_compare_rig(path):
    """Validate a ``--rig`` argument early (ConfigError names the file)."""
    if path is not None and not Path(path).is_file():
        raise ConfigError(f"--rig {path}: no such file")
    return path
