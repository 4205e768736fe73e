"""Load a recorded session into arrays and replay its coil commands through the twin.

Conventions
-----------
* Commands: row ``i``'s ``cmd_A_0..3`` act from ``t_i`` to ``t_{i+1}`` (zero-order hold, as
  the recorder writes the currents in effect when frame ``i`` is taken). Frame intervals are
  rounded to whole physics steps; the rounding is cumulative, so no drift builds up.
* The twin is sampled at every frame time, before that frame's command is applied.
* Observations (what the twin is compared with) come from the tracker's columns
  (``track_*``) when the session has them, else from the ground-truth columns (``truth_*``,
  twin-made sessions only). :attr:`SessionData.obs_source` says which; the caller may insist
  on one (``observe="track"`` raises if there are no tracker readings).
* Twin parameters are multiplicative scales on a base rig mapping
  (:class:`~ufsmm_sim.twin.params.TwinParams`, :func:`~ufsmm_sim.twin.params.apply_params`),
  so a fitted rig file keeps the base file's schema.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.twin.params import TwinParams, apply_params, scaled_robot

N_INIT_FRAMES = 5
"""Frames averaged (median) for the initial pose: the tracker's calibration frames, robot
at rest and undeformed (paper III-B)."""


# ------------------------------------------------------------------------------ parameters
def load_rig_dict(path: str | Path | None) -> tuple[dict, str]:
    """Rig mapping and its source name (None: the shipped default rig)."""
    from ufsmm_sim.catalog import data_path, read_yaml, rig_from_dict

    p = data_path("rig_default.yaml") if path is None else Path(path)
    d = read_yaml(p, "rig")
    rig_from_dict(d, str(p))  # validate now, with the file's name in any error
    return d, str(p)


# -------------------------------------------------------------------------------- sessions
@dataclass
class SessionData:
    """A session as arrays (SI). ``n`` frames.

    Attributes
    ----------
    path : Path
    meta : dict
    t_s : ndarray (n,)
    cmd_A : ndarray (n, 4)
    obs_source : str
        ``"track"`` (tracker columns) or ``"truth"`` (twin ground truth).
    obs_ok : ndarray of bool (n,)
        Frames with a valid observation.
    obs_pose : ndarray (n, 3)
        Observed robot pose ``(x_m, y_m, theta_rad)`` (NaN where not ok).
    obs_force_N : ndarray (n, 2)
        Observed spring force, robot frame, N.
    truth_pose, truth_force_N : ndarray or None
        Ground truth when the session has it (twin-made), for reference only.
    init_pose : tuple
        Replay start pose; ``init_source`` says where it came from.
    init_parts : dict
        Part name -> pose at the start (truth_parts of frame 0, else the metadata scene).
    robot : Robot
    scene : SceneSpec
    rig_file : str or None
        The rig file named in the metadata, resolved against the session folder when
        relative (None when it names no file).
    source : str
        ``meta.source``: ``"twin"`` or ``"rig"`` (a rig session has no ground truth and is
        never compared or fitted against one).
    """

    path: Path
    meta: dict
    t_s: np.ndarray
    cmd_A: np.ndarray
    obs_source: str
    obs_ok: np.ndarray
    obs_pose: np.ndarray
    obs_force_N: np.ndarray
    truth_pose: np.ndarray | None
    truth_force_N: np.ndarray | None
    init_pose: tuple[float, float, float]
    init_source: str
    init_parts: dict
    robot: object
    scene: object
    rig_file: str | None = None
    source: str = "twin"
    has_frames: bool = True
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.t_s)


def _robot_from_meta(meta: dict, where: str):
    from ufsmm_sim.catalog import load_robot

    r = meta.get("robot")
    if not isinstance(r, dict) or "id" not in r:
        raise ConfigError(f"{where}: meta.json has no robot.id (which Table I robot is this?)")
    robot = load_robot(r["id"])
    try:
        kx, ky = (
            float(r.get("kx_N_per_m", robot.k_N_per_m[0])),
            float(r.get("ky_N_per_m", robot.k_N_per_m[1])),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: meta.json robot stiffness is not a number ({exc})") from exc
    if not (kx > 0 and ky > 0 and math.isfinite(kx) and math.isfinite(ky)):
        raise ConfigError(f"{where}: meta.json robot stiffness ({kx}, {ky}) must be > 0")
    return robot.with_stiffness(kx, ky)


def _scene_from_meta(meta: dict, where: str):
    from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec

    s = meta.get("scene") or {}
    try:
        parts = tuple(
            PartSpec(
                name=p["name"],
                shape=p["shape"],
                size_m=tuple(p["size_m"]),
                pose=tuple(p["pose"]),
                thickness_m=p.get("thickness_m", 70e-6),
                vertices_m=tuple(tuple(v) for v in p.get("vertices_m", ())),
            )
            for p in s.get("parts", ())
        )
        obstacles = tuple(
            ObstacleSpec(
                name=o["name"],
                size_m=tuple(o["size_m"]),
                pose=tuple(o["pose"]),
                thickness_m=o.get("thickness_m", 100e-6),
            )
            for o in s.get("obstacles", ())
        )
        return SceneSpec(parts=parts, obstacles=obstacles)
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{where}: meta.json scene is malformed ({exc!r})") from exc


def _camera_from_meta(meta: dict):
    from ufsmm_sim.catalog import CameraConfig, load_rig

    c = meta.get("camera")
    if isinstance(c, dict) and {"width_px", "height_px", "pixel_size_m"} <= c.keys():
        return CameraConfig(
            width_px=int(c["width_px"]),
            height_px=int(c["height_px"]),
            pixel_size_m=float(c["pixel_size_m"]),
            fps=float(c.get("fps", 40.0)),
            exposure_s=float(c.get("exposure_s", 0.0)),
            height_above_dish_m=float(c.get("height_above_dish_m", 0.05)),
        )
    return load_rig(None).camera


def _session_path(folder: Path, name) -> str | None:
    """A path from session metadata: absolute, or relative to the session folder (how
    :class:`~ufsmm_sim.session.SessionWriter` writes them). Names that are not files
    (e.g. ``"hidden-rig"``) come back unchanged."""
    if not isinstance(name, str) or not name:
        return None
    p = Path(name)
    if not p.is_absolute() and (folder / p).exists():
        return str((folder / p).resolve())
    return name


def load_session(
    path, observe: str = "auto", check_frames: bool = True, tracks: dict | None = None
) -> SessionData:
    """Read and validate a session folder for replay.

    Parameters
    ----------
    path : str or Path
    observe : {"auto", "track", "truth"}
        Where the observations come from; ``auto``: tracker columns when any frame has them,
        else ground truth.
    check_frames : bool
        Require every frame file (:class:`~ufsmm_sim.session.SessionReader` does).
    tracks : dict, optional
        ``{row_index: reading}`` replacing the ``track_*`` columns (a tracker just run on
        the frames, :func:`ufsmm_sim.session.track_session` with ``write=False``).

    Raises
    ------
    ConfigError
        Not a session, truncated, malformed columns, non-increasing timestamps, missing or
        non-finite commands, no usable observations.
    """
    from ufsmm_sim.camera import px_to_world
    from ufsmm_sim.session import SessionReader

    if observe not in ("auto", "track", "truth"):
        raise ConfigError(f"observe must be auto, track or truth, got {observe!r}")
    rd = SessionReader(path)
    where = str(rd.path)
    if tracks:
        from ufsmm_sim.session import TRACK_COLUMNS, track_fields

        for i, reading in tracks.items():
            rd.rows[int(i)].update(zip(TRACK_COLUMNS, track_fields(reading), strict=True))
    try:
        t = rd.times()
        cmd = rd.commands()
    except ValueError as exc:
        raise ConfigError(f"{where}: frames.csv has a non-numeric time or command ({exc})") from exc
    if len(t) < 2:
        raise ConfigError(f"{where}: only {len(t)} frame(s); a replay needs at least 2")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{where}: t_s must be finite and strictly increasing")
    if not np.all(np.isfinite(cmd)):
        bad = int(np.argmax(~np.all(np.isfinite(cmd), axis=1)))
        raise ConfigError(f"{where}: frame {bad} has a missing or non-finite cmd_A column")

    def col(name):
        try:
            return rd.column(name)
        except ValueError as exc:
            raise ConfigError(f"{where}: column {name} is not numeric ({exc})") from exc

    meta = rd.meta
    robot = _robot_from_meta(meta, where)
    scene = _scene_from_meta(meta, where)
    cam = _camera_from_meta(meta)

    tr = np.stack([col("truth_x_m"), col("truth_y_m"), col("truth_theta_rad")], axis=1)
    tf = np.stack([col("truth_fx_N"), col("truth_fy_N")], axis=1)
    has_truth = bool(np.all(np.isfinite(tr)) and np.all(np.isfinite(tf)))
    tok = col("track_ok")
    has_track = bool(np.any(tok == 1))
    origin = str(meta.get("source", "twin"))
    if observe == "track" and not has_track:
        raise ConfigError(
            f"{where}: observe='track' but the session has no tracker readings (run: "
            "ufsmm-sim track SESSION_DIR --write-session)"
        )
    if observe == "truth" and origin != "twin":
        raise ConfigError(
            f"{where}: observe='truth' on a {origin} session: only twin-made sessions have "
            "ground truth; a real session is compared and fitted against its tracker"
        )
    if observe == "truth" and not has_truth:
        raise ConfigError(f"{where}: observe='truth' but the session has no ground truth")
    source = "track" if (observe == "track" or (observe == "auto" and has_track)) else "truth"
    if source == "truth" and not has_truth:
        raise ConfigError(
            f"{where}: no tracker readings and no ground truth; run the tracker on the frames "
            "first (ufsmm-sim track SESSION_DIR --write-session) or let compare track them"
        )
    if source == "track":
        px = np.stack([col("track_x_px"), col("track_y_px")], axis=1)
        xy = px_to_world(px, cam)
        th = np.radians(col("track_theta_deg"))
        pose = np.column_stack([xy, th])
        force = np.stack([col("track_fx_uN"), col("track_fy_uN")], axis=1) * 1e-6
        ok = (tok == 1) & np.all(np.isfinite(pose), axis=1) & np.all(np.isfinite(force), axis=1)
    else:
        pose, force = tr, tf
        ok = np.ones(len(t), dtype=bool)

    notes = []
    if source == "track":
        # the tracker's calibration frames (robot at rest) are not "ok" (no force yet) but
        # carry a pose: use the first frames with a pose
        first = np.flatnonzero(np.all(np.isfinite(pose), axis=1))[:N_INIT_FRAMES]
        if len(first) == 0:
            raise ConfigError(f"{where}: no frame has a tracked pose for the initial state")
        p0 = np.median(pose[first], axis=0)
        init_source = f"tracker (median pose of frames {first.tolist()})"
    else:
        p0 = tr[0]
        init_source = "ground truth of frame 0 (twin-made session)"
    parts0 = {p.name: tuple(p.pose) for p in scene.parts}
    raw_parts = rd.rows[0].get("truth_parts", "")
    if raw_parts:
        try:
            parts0.update({k: tuple(v) for k, v in json.loads(raw_parts).items()})
        except (json.JSONDecodeError, AttributeError, TypeError) as exc:
            raise ConfigError(f"{where}: frame 0 truth_parts is not valid JSON ({exc})") from exc
    rig_file = _session_path(rd.path, (meta.get("rig") or {}).get("file"))
    return SessionData(
        path=rd.path,
        meta=meta,
        t_s=t,
        cmd_A=cmd,
        obs_source=source,
        obs_ok=ok,
        obs_pose=pose,
        obs_force_N=force,
        truth_pose=tr if has_truth else None,
        truth_force_N=tf if has_truth else None,
        init_pose=(float(p0[0]), float(p0[1]), float(p0[2])),
        init_source=init_source,
        init_parts=parts0,
        robot=robot,
        scene=scene,
        rig_file=rig_file,
        source=origin,
        notes=notes,
    )


# ---------------------------------------------------------------------------------- replay
@dataclass
class ReplayResult:
    """Twin trajectory at the session's frame times (SI).

    ``tracked_*`` are filled only when a tracker ran on rendered frames.
    """

    t_s: np.ndarray
    pose: np.ndarray  # (n, 3)
    force_N: np.ndarray  # (n, 2) spring force, robot frame (ground truth of the twin)
    tracked_ok: np.ndarray | None = None
    tracked_pose: np.ndarray | None = None
    tracked_force_N: np.ndarray | None = None
    diverged_at: int | None = None


def make_twin(session: SessionData, rig_dict: dict, params: TwinParams, seed: int = 0):
    """A SimBackend for ``session`` with ``params`` applied to ``rig_dict``."""
    from ufsmm_sim.catalog import rig_from_dict
    from ufsmm_sim.sim import SimBackend

    rig = rig_from_dict(apply_params(rig_dict, params), "replay rig")
    robot = scaled_robot(session.robot, params)
    return SimBackend(robot=robot, rig=rig, seed=seed, scene=session.scene)


def _frame_steps(session: SessionData, dt: float) -> np.ndarray:
    """Physics steps from frame 0 to each frame (cumulative rounding: no drift)."""
    steps = np.round((session.t_s - session.t_s[0]) / dt).astype(int)
    bad = np.flatnonzero(np.diff(steps) < 1)
    if len(bad):
        i = int(bad[0])
        raise ConfigError(
            f"{session.path}: frames {i} and {i + 1} are less than one physics step ({dt} s) apart"
        )
    return steps


def _advance(sim, session: SessionData, i: int, n_steps: int) -> bool:
    """Apply frame ``i``'s command for ``n_steps`` physics steps; False if the twin diverged
    or left the dish."""
    try:
        sim.set_currents(session.cmd_A[i])
    except ValueError as exc:
        raise ConfigError(
            f"{session.path}: frame {i} command {session.cmd_A[i].tolist()} A is not "
            f"allowed by the twin's rig ({exc})"
        ) from exc
    try:
        sim.step(n_steps * sim.timestep_s)
        x, y, _ = sim.robot_pose()
        return math.hypot(x, y) <= sim.rig.dish.radius_m
    except FloatingPointError:
        return False


def _place(sim, session: SessionData, pose, deflection_m=None) -> None:
    """Reset the twin at ``pose`` with the session's initial part poses and, optionally,
    a spring deflection (clipped to 98 % of the hard stops, where the tracker's noise may
    put a reading taken at the stop)."""
    try:
        sim.reset(pose=tuple(float(v) for v in pose), parts=session.init_parts)
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"{session.path}: cannot place the twin at {pose} ({exc})") from exc
    if deflection_m is not None:
        lim = 0.98 * sim.robot.deflection_limit_m
        sim.set_deflection(np.clip(deflection_m, -lim, lim))


def replay(
    session: SessionData,
    rig_dict: dict,
    params: TwinParams | None = None,
    *,
    tracker=None,
    seed: int = 0,
) -> ReplayResult:
    """Replay ``session``'s commands through the twin from its initial state (free run).

    Parameters
    ----------
    session : SessionData
    rig_dict : dict
        Base rig mapping (see :func:`load_rig_dict`).
    params : TwinParams, optional
        Scales on the base rig (default: none).
    tracker : object, optional
        Something with ``update(frame) -> reading`` (``ok, fx_uN, fy_uN, x_m, y_m,
        theta_rad``). When given, every frame is rendered and tracked (slow); without it the
        replay is physics only.

    A replay that leaves the dish or diverges stops there: the remaining samples hold the
    last state and ``diverged_at`` gives the frame (fits see a large but finite residual).
    """
    params = params or TwinParams()
    sim = make_twin(session, rig_dict, params, seed=seed)
    n = session.n
    pose = np.empty((n, 3))
    force = np.empty((n, 2))
    tr_ok = np.zeros(n, dtype=bool) if tracker is not None else None
    tr_pose = np.full((n, 3), np.nan) if tracker is not None else None
    tr_force = np.full((n, 2), np.nan) if tracker is not None else None
    steps = _frame_steps(session, sim.timestep_s)
    diverged = None
    try:
        _place(sim, session, session.init_pose)
        for i in range(n):
            if diverged is not None:
                pose[i], force[i] = pose[i - 1], force[i - 1]
                continue
            st = sim.state()
            pose[i] = st.robot_pose
            force[i] = st.probe_force_N
            if tracker is not None:
                rd = tracker.update(sim.grab_frame())
                if rd is not None and rd.ok:
                    tr_ok[i] = True
                    tr_pose[i] = (rd.x_m, rd.y_m, rd.theta_rad)
                    tr_force[i] = (rd.fx_uN * 1e-6, rd.fy_uN * 1e-6)
            if i < n - 1 and not _advance(sim, session, i, int(steps[i + 1] - steps[i])):
                diverged = i + 1
    finally:
        sim.close()
    return ReplayResult(
        t_s=session.t_s.copy(),
        pose=pose,
        force_N=force,
        tracked_ok=tr_ok,
        tracked_pose=tr_pose,
        tracked_force_N=tr_force,
        diverged_at=diverged,
    )


@dataclass(frozen=True)
class Segment:
    """A stretch of one session replayed on its own (multiple shooting).

    Attributes
    ----------
    session : int
        Index of the session in the list being fitted.
    start, stop : int
        The twin is placed at frame ``start`` and compared at frames ``start + 1 .. stop``
        (inclusive).
    restart : bool
        True: placed on the observation of frame ``start`` (tracked pose and deflection);
        False: the session's initial state (``start == 0``).
    kind : str
        ``"contact"`` when an observed force in the segment exceeds
        :data:`CONTACT_FRACTION` of the robot's resolution, else ``"free"``.
    coils : str
        Which coils the segment drives, e.g. ``"+y"`` or ``"+x-x"`` (its stratum with
        ``kind`` for the bootstrap).
    """

    session: int
    start: int
    stop: int
    restart: bool
    kind: str
    coils: str

    @property
    def stratum(self) -> str:
        return f"{self.kind}:{self.coils or 'off'}"


COIL_NAMES = ("+x", "-x", "+y", "-y")

CONTACT_FRACTION = 0.75
"""A segment is in contact when a tracked force exceeds this share of the robot's (finer)
resolution. The colour tracker reads up to ~0.6 resolution in free motion (blur, noise);
a push, or a deflection held by static friction after one, reads more."""


def split_segments(
    session: SessionData, index: int = 0, max_frames: int = 24, min_frames: int = 3
) -> tuple[list[Segment], list[str]]:
    """Segments of a session for a multiple-shooting fit, and notes.

    A new segment starts where the command changes and after every ``max_frames`` frames of
    a constant command, provided the frame has a complete observation (tracked pose and
    force; the tracker's calibration frames count as undeflected) and the scene has no
    movable parts (whose poses mid-session nobody observes: such sessions are replayed as
    one segment from their start). Segments shorter than ``min_frames`` join the previous one.
    """
    n = session.n
    notes = []
    complete = session.obs_ok & np.all(np.isfinite(session.obs_pose), axis=1)
    can_restart = len(session.scene.parts) == 0
    if not can_restart:
        notes.append(
            f"{session.path}: the scene has movable parts, whose poses are not observed "
            "mid-session: replayed as one segment from the session start (free run)"
        )
    cuts = [0]
    if can_restart:
        last = 0
        for i in range(1, n - 1):
            changed = not np.array_equal(session.cmd_A[i], session.cmd_A[i - 1])
            if (changed or i - last >= max_frames) and complete[i] and i - last >= min_frames:
                if n - 1 - i >= min_frames:
                    cuts.append(i)
                    last = i
    cuts.append(n - 1)
    res = float(np.min(session.robot.resolution_N))
    segs = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        f = session.obs_force_N[a + 1 : b + 1]
        ok = session.obs_ok[a + 1 : b + 1]
        contact = bool(np.any(np.hypot(*f[ok].T) > CONTACT_FRACTION * res)) if ok.any() else False
        driven = np.any(np.abs(session.cmd_A[a:b]) > 0, axis=0)
        coils = "".join(c for c, d in zip(COIL_NAMES, driven, strict=True) if d)
        segs.append(
            Segment(index, a, b, restart=a > 0, kind="contact" if contact else "free", coils=coils)
        )
    return segs, notes


def replay_segments(
    session: SessionData, rig_dict: dict, params: TwinParams, segments: list[Segment]
) -> list[tuple[np.ndarray, np.ndarray, int | None]]:
    """Replay each segment of ``session`` (physics only).

    Returns
    -------
    list of (pose (m, 3), force_N (m, 2), diverged_at)
        Twin pose and spring force at the segment's compared frames ``start + 1 .. stop``;
        ``diverged_at`` is the frame where the twin diverged or left the dish (later samples
        repeat the last state), else None.
    """
    sim = make_twin(session, rig_dict, params)
    steps = _frame_steps(session, sim.timestep_s)
    k_obs = session.robot.k_N_per_m  # the stiffness the tracker converted with
    out = []
    try:
        for sg in segments:
            if sg.restart:
                _place(
                    sim, session, session.obs_pose[sg.start], -session.obs_force_N[sg.start] / k_obs
                )
            else:
                _place(sim, session, session.init_pose)
            m = sg.stop - sg.start
            pose, force = np.empty((m, 3)), np.empty((m, 2))
            diverged = None
            for j, i in enumerate(range(sg.start, sg.stop)):
                if diverged is None and not _advance(sim, session, i, int(steps[i + 1] - steps[i])):
                    diverged = i + 1
                if diverged is None:
                    st = sim.state()
                    pose[j], force[j] = st.robot_pose, st.probe_force_N
                else:
                    pose[j], force[j] = (
                        (pose[j - 1], force[j - 1])
                        if j
                        else (session.obs_pose[sg.start], session.obs_force_N[sg.start])
                    )
            out.append((pose, force, diverged))
    finally:
        sim.close()
    return out


def with_params(p: TwinParams, **changes) -> TwinParams:
    return replace(p, **changes)
