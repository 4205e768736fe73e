"""Recorded sessions (twin or rig), one format.

A session folder holds::

    meta.json     robot, rig (name, file, coil geometry, the rig file's content), camera,
                  scene, software versions, source (twin / rig), seed (twin), frame count;
                  paths absolute
    frames/       000000.png, 000001.png, ...  lossless RGB frames (PNG)
    frames.csv    one row per frame: timestamps, commanded and measured coil currents,
                  tracked force/pose (when a tracker ran) and, in the twin, ground truth
    video.mp4     optional lossy copy for viewing only (never read back)

Columns of ``frames.csv`` (SI unless the name says otherwise; empty = not available)::

    frame, t_s, file,
    cmd_A_0..cmd_A_3           commanded currents (+x, -x, +y, -y)
    meas_A_0..meas_A_3         measured currents (rig status; the twin repeats the command)
    track_ok, track_fx_uN, track_fy_uN, track_dx_um, track_dy_um,
    track_x_px, track_y_px, track_theta_deg
    truth_x_m, truth_y_m, truth_theta_rad, truth_dx_m, truth_dy_m, truth_fx_N, truth_fy_N,
    truth_parts                JSON {name: [x_m, y_m, theta_rad]}

:class:`SessionReader` reads it back with validation; ``ufsmm-sim track DIR/frames`` runs the
tracker on the frames, ``ufsmm-sim compare DIR`` replays the commands through the twin.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from ufsmm_sim import __version__
from ufsmm_sim.backend import Frame
from ufsmm_sim.errors import ConfigError

SCHEMA_VERSION = 1
COLUMNS = (
    ["frame", "t_s", "file"]
    + [f"cmd_A_{i}" for i in range(4)]
    + [f"meas_A_{i}" for i in range(4)]
    + [
        "track_ok",
        "track_fx_uN",
        "track_fy_uN",
        "track_dx_um",
        "track_dy_um",
        "track_x_px",
        "track_y_px",
        "track_theta_deg",
    ]
    + [
        "truth_x_m",
        "truth_y_m",
        "truth_theta_rad",
        "truth_dx_m",
        "truth_dy_m",
        "truth_fx_N",
        "truth_fy_N",
        "truth_parts",
    ]
)


def _num(v) -> str:
    if v is None:
        return ""
    v = float(v)
    return "" if math.isnan(v) else repr(v)


TRACK_COLUMNS = tuple(c for c in COLUMNS if c.startswith("track_"))


def track_fields(reading) -> list[str]:
    """The ``track_*`` fields of one row from a tracker reading (empty when None)."""
    if reading is None:
        return [""] * len(TRACK_COLUMNS)
    return [
        str(int(bool(reading.ok))),
        _num(reading.fx_uN),
        _num(reading.fy_uN),
        _num(reading.dx_um),
        _num(reading.dy_um),
        _num(reading.x_px),
        _num(reading.y_px),
        _num(math.degrees(reading.theta_rad)),
    ]


def write_session_tracks(path, readings: dict, tracker_name: str) -> None:
    """Put tracker readings (``{row_index: reading}``) into a session's ``track_*`` columns
    (rows not in ``readings`` are emptied) and record the tracker in ``meta.json``
    (``tracked_by``). ``frames.csv`` is rewritten atomically (a temporary file renamed
    over it)."""
    rd = SessionReader(path)
    csv_p = rd.path / "frames.csv"
    tmp = csv_p.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i, r in enumerate(rd.rows):
            row = [r[c] for c in COLUMNS]
            for c, v in zip(TRACK_COLUMNS, track_fields(readings.get(i)), strict=True):
                row[COLUMNS.index(c)] = v
            w.writerow(row)
    tmp.replace(csv_p)
    meta = dict(rd.meta)
    meta["tracked_by"] = {
        "tracker": tracker_name,
        "software": f"ufsmm-sim {__version__}",
        "created_unix_s": time.time(),
    }
    (rd.path / "meta.json").write_text(json.dumps(meta, indent=2))


def track_session(path, tracker=None, *, write: bool = True, progress=None) -> dict:
    """Run a tracker over a session's stored frames and (``write``) put its readings into
    the ``track_*`` columns of ``frames.csv`` (rows without an image are left empty).

    Parameters
    ----------
    path : str or Path
        Session folder.
    tracker : object, optional
        ``update(frame) -> reading``; default: the colour tracker for the session's robot and
        camera (from ``meta.json``).
    write : bool
        Rewrite ``frames.csv`` (atomically: a temporary file renamed over it) and record
        the tracker in ``meta.json`` (``tracked_by``).

    Returns
    -------
    dict
        ``{"frames": n_tracked, "ok": n_ok, "readings": {row_index: reading}}``.
    """
    rd = SessionReader(path)
    if tracker is None:
        from ufsmm_sim.tracking.color import ColorTracker
        from ufsmm_sim.twin.replay import _camera_from_meta, _robot_from_meta

        tracker = ColorTracker(_robot_from_meta(rd.meta, str(rd.path)), _camera_from_meta(rd.meta))
    index = {int(r["frame"]): i for i, r in enumerate(rd.rows)}
    readings = {}
    for n, frame in enumerate(rd.frames(), start=1):
        readings[index[frame.index]] = tracker.update(frame)
        if progress is not None:
            progress(n)
    if write:
        write_session_tracks(
            rd.path, readings, type(tracker).__module__ + "." + type(tracker).__name__
        )
    return {
        "frames": len(readings),
        "ok": sum(bool(r.ok) for r in readings.values()),
        "readings": readings,
    }


class SessionWriter:
    """Write a session folder (see module docstring).

    Parameters
    ----------
    path : str or Path
        Folder to create (must not contain a session already).
    sim : SimBackend, optional
        Shortcut for the twin: fills ``robot``, ``rig``, ``scene`` (and the camera-noise
        seed) from it.
    meta : dict, optional
        Extra metadata (scenario, tracker settings, ...). Values of keys ending in ``_file``
        that name an existing relative path are made absolute.
    source : str
        ``"twin"`` or ``"rig"``.
    command : str
        The command line or function that recorded the session.
    robot : Robot or int, optional
        The catalog robot (its calibrated stiffness goes into ``meta.json``).
    rig : Rig, str or Path, optional
        The rig configuration (a :class:`~ufsmm_sim.catalog.Rig` or a rig YAML path): name,
        file (absolute), coil geometry, camera and time step go into ``meta.json``, and the
        rig file's content when it is a readable file.
    scene : SceneSpec, optional
        Parts and obstacles in the dish, when known (``meta.scene``; absent: ``null``).

    A session from :class:`~ufsmm_sim.rig.RigBackend` is self-describing when the caller
    passes ``robot``, ``rig`` and (if any) ``scene``: :func:`ufsmm_sim.twin.load_session`
    needs the robot and camera, ``compare`` and ``fit`` the scene.
    """

    def __init__(
        self,
        path,
        sim=None,
        meta: dict | None = None,
        source: str = "twin",
        command: str = "",
        *,
        robot=None,
        rig=None,
        scene=None,
    ) -> None:
        if source not in ("twin", "rig"):
            raise ConfigError(f"session source must be 'twin' or 'rig', got {source!r}")
        self.path = Path(path)
        if (self.path / "meta.json").exists():
            raise ConfigError(
                f"{self.path}: already holds a session (meta.json exists); choose a new folder"
            )
        if sim is not None:
            robot = sim.robot if robot is None else robot
            rig = sim.rig if rig is None else rig
            scene = sim.scene if scene is None else scene
        (self.path / "frames").mkdir(parents=True, exist_ok=True)
        self.meta = {
            "schema_version": SCHEMA_VERSION,
            "software": f"ufsmm-sim {__version__}",
            "versions": _versions(),
            "source": source,
            "created_unix_s": time.time(),
            "command": command,
            "n_frames": 0,
        }
        self.meta.update(describe_setup(robot=robot, rig=rig, scene=scene))
        if sim is not None:
            self.meta["seed"] = sim.seed
        extra = dict(meta or {})
        for k, v in extra.items():
            if k.endswith("_file") and isinstance(v, str) and v and Path(v).exists():
                extra[k] = str(Path(v).resolve())
        self.meta.update(extra)
        self._csv = open(self.path / "frames.csv", "w", newline="")  # noqa: SIM115 - closed in close()
        self._w = csv.writer(self._csv)
        self._w.writerow(COLUMNS)
        self._n = 0
        self._queue = None
        self._thread = None
        self._writer_error: OSError | None = None
        self._write_meta()

    def write(
        self,
        frame: Frame | None,
        state=None,
        reading=None,
        commanded_A=None,
        measured_A=None,
        t_s: float | None = None,
    ) -> None:
        """Append one frame with its commands, optional tracker reading and (twin) state.

        ``frame=None`` logs the row without storing an image (a strided recording: lossless
        PNG of a noisy 1280 x 1024 frame costs ~100 ms here, more than a 25 ms frame period).
        """

        if frame is not None:
            name = f"frames/{self._n:06d}.png"
            self._save(self.path / name, frame.rgb)
            t = frame.t_s
        else:
            name = ""
            t = t_s if t_s is not None else (state.t_s if state is not None else math.nan)
        cmd = (
            commanded_A
            if commanded_A is not None
            else (state.currents_A if state is not None else [math.nan] * 4)
        )
        meas = measured_A if measured_A is not None else cmd
        row = [self._n, repr(float(t)), name, *map(_num, cmd), *map(_num, meas)]
        row += track_fields(reading)
        if state is not None and np.all(np.isfinite(state.robot_pose)):
            parts = {p.name: [float(v) for v in p.pose] for p in state.parts}
            row += [
                *map(_num, state.robot_pose),
                *map(_num, state.deflection_m),
                *map(_num, state.probe_force_N),
                json.dumps(parts),
            ]
        else:
            row += [""] * 8
        self._w.writerow(row)
        self._n += 1

    def _write_meta(self) -> None:
        self.meta["n_frames"] = self._n
        (self.path / "meta.json").write_text(json.dumps(self.meta, indent=2))

    def _save(self, path: Path, rgb: np.ndarray) -> None:
        """Encode a PNG on the writer thread (cv2 releases the GIL, so it runs on another
        core beside the simulation); at most 8 frames wait, then the caller blocks."""
        if self._writer_error is not None:
            raise self._writer_error
        if self._queue is None:
            import queue
            import threading

            self._queue = queue.Queue(maxsize=8)
            self._thread = threading.Thread(target=self._drain, name="session-png", daemon=True)
            self._thread.start()
        self._queue.put((path, rgb))

    def _drain(self) -> None:
        import cv2

        while True:
            item = self._queue.get()
            if item is None:
                return
            path, rgb = item
            # PNG compression 1: lossless and ~2x faster to write than the default level 3
            ok = cv2.imwrite(
                str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
            )
            if not ok and self._writer_error is None:
                self._writer_error = OSError(f"could not write {path}")

    def close(self) -> None:
        """Finish writing the frames, the CSV and ``meta.json``. Safe to call twice."""
        if self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._queue = None
        if not self._csv.closed:
            self._csv.close()
            self._write_meta()
        if self._writer_error is not None:
            err, self._writer_error = self._writer_error, None
            raise err

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _versions() -> dict:
    """Versions of the software a session was recorded with."""
    import platform
    import sys

    out = {"ufsmm_sim": __version__, "python": platform.python_version(), "numpy": np.__version__}
    for mod in ("mujoco", "cv2"):
        m = sys.modules.get(mod)
        if m is not None:
            out[mod] = getattr(m, "__version__", "?")
    return out


_COIL_GEOMETRY = ("name", "centre_m", "axis", "radius_m", "length_m", "turns", "max_current_A")


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def describe_rig(rig) -> dict:
    """Rig metadata: name, file (absolute when it is a file), time step, the coils' geometry
    and limits (not their gains: those are what ``fit`` identifies, and a synthetic session
    must not leak its hidden values), and the rig file's content when it is a readable file."""
    from ufsmm_sim.catalog import Rig, load_rig, read_yaml

    if not isinstance(rig, Rig):
        rig = load_rig(rig)
    src = Path(str(rig.source))
    is_file = src.is_file()
    coils = []
    for c in getattr(rig.coils, "coils", ()):
        coils.append({k: _plain(getattr(c, k)) for k in _COIL_GEOMETRY if hasattr(c, k)})
    out = {
        "name": rig.name,
        "file": str(src.resolve()) if is_file else str(rig.source),
        "timestep_s": rig.timestep_s,
        "coils": coils,
        "total_max_current_A": _plain(getattr(rig.coils, "total_max_current_A", None)),
        "dish_radius_m": rig.dish.radius_m,
    }
    if is_file:
        out["config"] = read_yaml(src, "rig")
    return out


def describe_scene(scene) -> dict:
    """Parts and obstacles of a SceneSpec as JSON-able metadata."""
    return {
        "parts": [
            {
                "name": p.name,
                "shape": p.shape,
                "size_m": list(p.size_m),
                "pose": list(p.pose),
                "thickness_m": p.thickness_m,
                "vertices_m": [list(v) for v in p.vertices_m],
            }
            for p in scene.parts
        ],
        "obstacles": [
            {
                "name": o.name,
                "size_m": list(o.size_m),
                "pose": list(o.pose),
                "thickness_m": o.thickness_m,
            }
            for o in scene.obstacles
        ],
    }


def describe_setup(robot=None, rig=None, scene=None) -> dict:
    """Robot, rig, camera and scene as JSON-able metadata (each only when given; the
    camera comes with the rig)."""
    from ufsmm_sim.catalog import Robot, load_robot

    out: dict = {}
    if robot is not None:
        r = robot if isinstance(robot, Robot) else load_robot(robot)
        out["robot"] = {
            "id": r.robot_id,
            "spring_colour": r.spring_colour,
            "kx_N_per_m": float(r.k_N_per_m[0]),
            "ky_N_per_m": float(r.k_N_per_m[1]),
            "range_x_uN": float(r.range_N[0] * 1e6),
            "range_y_uN": float(r.range_N[1] * 1e6),
            "end_effector": r.end_effector,
        }
    if rig is not None:
        from ufsmm_sim.catalog import Rig, load_rig

        rig = rig if isinstance(rig, Rig) else load_rig(rig)
        out["rig"] = describe_rig(rig)
        cam = rig.camera
        out["camera"] = {
            "width_px": cam.width_px,
            "height_px": cam.height_px,
            "pixel_size_m": cam.pixel_size_m,
            "fps": cam.fps,
            "exposure_s": cam.exposure_s,
            "height_above_dish_m": cam.height_above_dish_m,
        }
    out["scene"] = describe_scene(scene) if scene is not None else None
    return out


def describe_twin(sim) -> dict:
    """Robot, rig, camera, scene and seed of a SimBackend as JSON-able metadata."""
    return {**describe_setup(robot=sim.robot, rig=sim.rig, scene=sim.scene), "seed": sim.seed}


class SessionReader:
    """Read a session folder written by :class:`SessionWriter` (twin) or the rig recorder.

    Raises
    ------
    ConfigError
        Missing ``meta.json``/``frames.csv``, unknown schema, wrong columns, missing frame
        files, or a frame count that does not match ``meta.json`` (truncated session).
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        meta_p, csv_p = self.path / "meta.json", self.path / "frames.csv"
        for p in (meta_p, csv_p):
            if not p.exists():
                raise ConfigError(f"{self.path}: not a session folder ({p.name} is missing)")
        try:
            self.meta = json.loads(meta_p.read_text())
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{meta_p}: not valid JSON ({exc})") from exc
        if self.meta.get("schema_version") != SCHEMA_VERSION:
            raise ConfigError(
                f"{meta_p}: schema_version {self.meta.get('schema_version')!r} unsupported; use 1"
            )
        with open(csv_p, newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows or rows[0] != COLUMNS:
            raise ConfigError(f"{csv_p}: header does not match the session columns {COLUMNS}")
        self.rows = []
        for ln, row in enumerate(rows[1:], start=2):
            if len(row) != len(COLUMNS):
                raise ConfigError(
                    f"{csv_p}:{ln}: {len(row)} fields, expected {len(COLUMNS)} (truncated row?)"
                )
            self.rows.append(dict(zip(COLUMNS, row, strict=True)))
        n_meta = self.meta.get("n_frames")
        if n_meta is not None and n_meta != len(self.rows):
            raise ConfigError(
                f"{self.path}: meta.json says {n_meta} frames, frames.csv has {len(self.rows)} (truncated?)"
            )
        if not self.rows:
            raise ConfigError(f"{csv_p}: no frames")
        for r in self.rows:
            if r["file"] and not (self.path / r["file"]).exists():
                raise ConfigError(
                    f"{self.path}: frame file {r['file']} listed in frames.csv is missing"
                )

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, name: str) -> np.ndarray:
        """One numeric column as float array (NaN where empty)."""
        if name not in COLUMNS or name in ("file", "truth_parts"):
            raise KeyError(f"{name!r} is not a numeric session column")
        return np.array([float(r[name]) if r[name] != "" else math.nan for r in self.rows])

    def commands(self) -> np.ndarray:
        """Commanded currents, shape (n, 4), A."""
        return np.stack([self.column(f"cmd_A_{i}") for i in range(4)], axis=1)

    def times(self) -> np.ndarray:
        return self.column("t_s")

    def frames(self):
        """Yield the stored frames (no truth attached: trackers must not see it). Rows of a
        strided recording without an image are skipped."""
        import cv2

        for r in self.rows:
            if not r["file"]:
                continue
            bgr = cv2.imread(str(self.path / r["file"]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ConfigError(f"{self.path / r['file']}: cannot be read as an image")
            yield Frame(
                rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), t_s=float(r["t_s"]), index=int(r["frame"])
            )
