"""Scenario runner: a validated scenario -> backend + camera + tracker + autopilot -> outputs.

One loop at the camera rate (40 Hz): grab a frame, track the robot and its spring force,
detect the parts, let the controller choose a force, turn it into currents at the *tracked*
pose, command the backend, advance one frame. Ground truth (twin only) is read for scoring
and logging, never by the controller. Outputs in the run folder:

* ``summary.json``  the result (keys listed in :data:`SUMMARY_KEYS`)
* ``log.csv``       per frame: phase, commands, tracked and true pose/force, ok flag
* ``video.mp4``     the live overlay (force readout green below the threshold, red above)
* ``force.png``     force vs frame with the threshold line (like Fig. 7 and 8)
* ``session/``      the session recording (see :mod:`ufsmm_sim.session`): every frame's
  commands, readings and truth; lossless frames every ``session_frame_stride``-th frame
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufsmm_sim import __version__
from ufsmm_sim.control.actuation import Actuator
from ufsmm_sim.control.autopilot import (
    Autopilot,
    AutopilotSettings,
    Observation,
    PressTask,
    PushTask,
    ScriptedCommands,
)
from ufsmm_sim.scenario_spec import Scenario

SUMMARY_KEYS = (
    "success",
    "placement_error_um",
    "max_tracked_force_uN",
    "max_true_force_uN",
    "threshold_uN",
    "violations",
    "time_above_threshold_s",
    "sim_time_s",
    "wall_time_s",
    "tracker_hz",
    "seed",
    "version",
)
LOG_COLUMNS = (
    "frame",
    "t_s",
    "phase",
    "cmd_A_0",
    "cmd_A_1",
    "cmd_A_2",
    "cmd_A_3",
    "req_fx_uN",
    "req_fy_uN",
    "track_ok",
    "track_x_um",
    "track_y_um",
    "track_theta_deg",
    "track_fx_uN",
    "track_fy_uN",
    "true_x_um",
    "true_y_um",
    "true_theta_deg",
    "true_fx_uN",
    "true_fy_uN",
)
BASELINE_FRAMES = 5
SESSION_FRAME_STRIDE = 16
"""Lossless full frames are rendered and stored every 16th frame (2.5 Hz): PNG of a noisy
1280 x 1024 frame takes ~80 ms on this CPU (on a writer thread) and its render and effects
~45 ms, against a 25 ms camera period. Every frame's commands, readings and truth are logged;
``ufsmm-sim twin --record`` stores every frame."""
VIDEO_SCALE = 0.5
ROI_PX = 384
"""Side of the window rendered around the robot between full frames (2.4 mm: the robot's
1.45 mm diagonal plus the part being pushed; a 512 px window cost ~1.8x as much)."""


def _roi_around(px, size: int, cam) -> tuple[int, int, int, int]:
    """A ``size`` square sensor window centred near ``px``, on a 16 px grid (a steady
    background for the tracker), clipped to the sensor."""
    c0 = int(np.clip(round((px[0] - size / 2) / 16) * 16, 0, cam.width_px - size))
    r0 = int(np.clip(round((px[1] - size / 2) / 16) * 16, 0, cam.height_px - size))
    return (c0, r0, size, size)


class VideoComposer:
    """The overlay video at ``scale``: the last full frame, downscaled once, with each ROI
    frame pasted in (parts outside the ROI are not moving), and the tracker overlay drawn at
    the video's own resolution so its text stays legible."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.canvas = None

    def compose(self, frame, full: bool) -> np.ndarray:
        import cv2

        s = self.scale
        small = cv2.resize(frame.rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        if full or self.canvas is None:
            self.canvas = small
            return small.copy()
        img = self.canvas.copy()
        c0, r0 = round(frame.origin_px[0] * s), round(frame.origin_px[1] * s)
        h, w = min(small.shape[0], img.shape[0] - r0), min(small.shape[1], img.shape[1] - c0)
        img[r0 : r0 + h, c0 : c0 + w] = small[:h, :w]
        return img


@dataclass
class RunResult:
    summary: dict
    out_dir: Path


def _force_metric(f_xy, axis: str) -> float:
    return float(abs(f_xy[1])) if axis == "y" else float(np.hypot(f_xy[0], f_xy[1]))


def build_backend(
    sc: Scenario, seed: int, backend: str | None = None, port: str | None = None, camera=None
):
    """The scenario's backend: the twin (default) or the rig."""
    kind = backend or sc.backend
    if kind == "sim":
        from ufsmm_sim.camera import CameraEffects
        from ufsmm_sim.sim import SimBackend

        sim = SimBackend(robot=sc.robot, rig=sc.rig, seed=seed, scene=sc.scene)
        sim.reset(pose=sc.start_pose)
        sim.camera.effects = (
            CameraEffects.clean() if sc.camera_effects == "clean" else CameraEffects()
        )
        return sim
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.rig.backend import RigBackend

    if port is None:
        raise ConfigError("--backend rig needs --port URL (serial device or emulator pty)")
    if camera is None:
        raise ConfigError(
            "--backend rig needs --camera SOURCE (device index, video file or PNG folder)"
        )
    return RigBackend(port=port, camera=open_rig_camera(camera), rig=sc.rig)


def open_rig_camera(source):
    """A rig camera from a CLI-style source: a PNG folder (replay), a video file or a
    device index (OpenCV VideoCapture); objects with ``read()`` pass through."""
    if hasattr(source, "read"):
        return source
    from ufsmm_sim.rig.camera import ReplayCamera, VideoCaptureCamera

    src = str(source)
    if Path(src).is_dir():
        return ReplayCamera(src, live_clock=True)
    return VideoCaptureCamera(int(src) if src.isdigit() else src)


def make_controller(
    sc: Scenario, robot, settings: AutopilotSettings, drag_centre_m=(0.0, 0.0), cam=None
):
    if sc.controller["type"] == "scripted":
        return ScriptedCommands.from_csv(sc.controller["commands"])
    tasks = []
    for t in sc.tasks:
        if t.kind == "push":
            tasks.append(PushTask(t.part, t.goal_m, t.tolerance_m))
        else:
            tasks.append(PressTask(t.goal_m, t.heading_rad, t.force_N, t.repeat))
    radii = {}
    for p in sc.scene.parts:
        radii[p.name] = float(np.max(np.hypot(*p.outline_m().T))) * 0.75
    obstacles = [o.pose[:2] for o in sc.scene.obstacles]
    return Autopilot(
        tasks,
        robot.geometry.probe_front_y,
        radii,
        settings,
        obstacles=obstacles,
        drag_centre_m=drag_centre_m,
        workspace_m=_workspace(cam, robot),
    )


def _workspace(cam, robot):
    """Camera view less the robot's half-length on each side: the robot stays in sight."""
    if cam is None:
        return ((-3e-3, 3e-3), (-2.4e-3, 2.4e-3))
    hx = cam.width_px * cam.pixel_size_m / 2 - robot.geometry.height * 0.6
    hy = cam.height_px * cam.pixel_size_m / 2 - robot.geometry.height * 0.6
    return ((-hx, hx), (-hy, hy))


def run_scenario(
    sc: Scenario,
    out_dir: Path,
    seed: int | None = None,
    guiding: bool | None = None,
    backend: str | None = None,
    port: str | None = None,
    progress=None,
    max_frames: int | None = None,
    camera=None,
    shadow: str | bool | None = None,
) -> RunResult:
    """Run a scenario and write its outputs into ``out_dir``.

    Parameters
    ----------
    sc : Scenario
    out_dir : Path
    seed : int, optional
        Overrides the scenario's seed.
    guiding : bool, optional
        Overrides ``controller.guiding`` (force limiting on the tracked force).
    backend, port : str, optional
        ``"sim"`` or ``"rig"`` (with the rig's serial URL).
    camera : str or camera object, optional
        The rig's camera (``backend="rig"``): device index, video file or PNG folder.
    shadow : str or True, optional
        Run a twin beside the backend on the same commands (live shadow mode): True for the
        scenario's rig, or a (fitted) rig file. Its discrepancy goes to ``summary.json``
        under ``shadow`` and per frame to ``shadow.csv``.
    progress : callable, optional
        Called as ``progress(t_s, phase, max_tracked_uN)`` once per frame.
    """
    import cv2

    from ufsmm_sim.control.perception import Perception
    from ufsmm_sim.session import SessionWriter

    seed = sc.seed if seed is None else int(seed)
    guiding = sc.controller["guiding"] if guiding is None else bool(guiding)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.model import drag_centre_m, film_drag_N_s_m, ni_centre_m, ni_magnet

    # what the controller knows comes from the catalog and the rig file, not the backend:
    # the same code drives the twin and the rig
    robot = load_robot(sc.robot)
    rig = load_rig(sc.rig)
    cam = rig.camera
    period = rig.timestep_s * max(1, round(1 / cam.fps / rig.timestep_s))
    settings = AutopilotSettings(
        travel_speed_m_s=sc.controller["travel_speed_m_s"],
        push_speed_m_s=sc.controller["push_speed_m_s"],
        max_pull_N=sc.controller["max_pull_N"],
        drag_N_s_m=film_drag_N_s_m(robot, rig),
        guiding=guiding,
        threshold_N=sc.threshold_N,
    )
    ctrl = make_controller(sc, robot, settings, drag_centre_m(robot), cam)
    moment = (rig.extra.get("fitted") or {}).get("ni_moment_scale", 1.0)
    actuator = Actuator(rig.coils, ni_magnet(robot, moment), ni_centre_m(robot))
    be = build_backend(sc, seed, backend, port, camera)
    is_twin = hasattr(be, "model")
    perception = Perception(robot, cam, sc.scene, tracker=sc.tracker)
    stride = SESSION_FRAME_STRIDE
    session = (
        SessionWriter(
            out_dir / "session",
            sim=be if is_twin else None,
            source="twin" if is_twin else "rig",
            meta={
                "scenario": sc.name,
                "scenario_file": str(sc.path),
                "guiding": guiding,
                "session_frame_stride": stride,
            },
        )
        if sc.outputs["session"]
        else None
    )
    video = None
    if sc.outputs["video"]:
        vw, vh = round(cam.width_px * VIDEO_SCALE), round(cam.height_px * VIDEO_SCALE)
        video = cv2.VideoWriter(
            str(out_dir / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), cam.fps, (vw, vh)
        )
        if not video.isOpened():
            raise OSError(f"cannot open {out_dir / 'video.mp4'} for writing (OpenCV mp4v)")
    log_fh = open(out_dir / "log.csv", "w", newline="")  # noqa: SIM115
    log = csv.writer(log_fh)
    log.writerow(LOG_COLUMNS)

    n_max = int(math.ceil(sc.duration_s / period)) if max_frames is None else max_frames
    thr = sc.threshold_N
    tracked_f, true_f, ok_flags, times = [], [], [], []
    violations = 0
    tracker_time = 0.0
    wall0 = time.perf_counter()
    currents = np.zeros(4)
    phase = "baseline"
    last_ok, last_px = True, (cam.width_px / 2, cam.height_px / 2)
    roi_px = ROI_PX
    composer = VideoComposer(VIDEO_SCALE)
    twin_camera = be.camera if is_twin else None
    shadow_twin = None
    shadow_log = None
    if shadow:
        from ufsmm_sim.twin.shadow import Shadow

        shadow_twin = Shadow(
            robot, rig=sc.rig if shadow is True else shadow, scene=sc.scene, pose=sc.start_pose
        )
        shadow_log = open(out_dir / "shadow.csv", "w", newline="")  # noqa: SIM115
        shadow_writer = csv.writer(shadow_log)
        shadow_writer.writerow(
            ["t_s", "twin_fx_uN", "twin_fy_uN", "discrepancy_uN", "rmse_uN", "alarm"]
        )
    stopped_by: BaseException | None = None  # why the loop ended early, if it did
    try:
        for i in range(n_max):
            # Full frames while the tracker acquires (baseline, after a loss) and for the
            # strided session; else a window around the tracked robot: parts away from the
            # robot are not moving (nothing touches them), and the window costs ~1/4.
            full = i < BASELINE_FRAMES or i % stride == 0 or twin_camera is None or not last_ok
            if full:
                frame = be.grab_frame()
            else:
                frame = twin_camera.grab(_roi_around(last_px, roi_px, cam))
            t0 = time.perf_counter()
            t0 = time.perf_counter()
            reading, parts = perception.update(frame)
            tracker_time += time.perf_counter() - t0
            last_ok = bool(reading.ok) or i < BASELINE_FRAMES
            if np.isfinite(reading.x_px) and np.isfinite(reading.y_px):
                # baseline readings are not ok (no force yet) but carry the pose: the first
                # window must be cut around the robot, not around the image centre
                last_px = (reading.x_px, reading.y_px)
            st = be.state()
            pose_est = np.array([reading.x_m, reading.y_m, reading.theta_rad])
            f_est = np.array([reading.fx_uN, reading.fy_uN]) * 1e-6
            if i < BASELINE_FRAMES or not reading.ok:
                # the tracker's first frames record the undeformed spring: hold still
                req, hd = np.zeros(2), float(pose_est[2]) if reading.ok else 0.0
                phase = "baseline" if i < BASELINE_FRAMES else "lost"
                currents = np.zeros(4)
            else:
                obs = Observation(frame.t_s, reading.ok, pose_est, f_est, parts)
                req, hd = ctrl.act(obs)
                phase = ctrl.describe()
                currents = actuator.currents(pose_est, req, hd)
            be.set_currents(currents)
            if shadow_twin is not None:
                rep = shadow_twin.update(currents, reading, frame.t_s)
                shadow_writer.writerow(
                    [
                        f"{rep.t_s:.4f}",
                        f"{rep.twin_force_uN[0]:.4f}",
                        f"{rep.twin_force_uN[1]:.4f}",
                        "" if rep.discrepancy_uN is None else f"{rep.discrepancy_uN:.4f}",
                        f"{rep.rmse_uN:.4f}",
                        int(rep.alarm),
                    ]
                )
            true_xy = st.probe_force_N
            tf = _force_metric(true_xy, sc.threshold_axis) if is_twin else math.nan
            trk = _force_metric(f_est, sc.threshold_axis) if reading.ok else math.nan
            violations += int(tf > thr) if is_twin else 0
            tracked_f.append(trk)
            true_f.append(tf)
            ok_flags.append(reading.ok)
            times.append(frame.t_s)
            log.writerow(
                [
                    i,
                    f"{frame.t_s:.4f}",
                    phase,
                    *(f"{c:.5f}" for c in currents),
                    f"{req[0] * 1e6:.4f}",
                    f"{req[1] * 1e6:.4f}",
                    int(reading.ok),
                    f"{reading.x_m * 1e6:.2f}",
                    f"{reading.y_m * 1e6:.2f}",
                    f"{math.degrees(reading.theta_rad):.3f}",
                    f"{reading.fx_uN:.4f}",
                    f"{reading.fy_uN:.4f}",
                    f"{st.robot_pose[0] * 1e6:.2f}",
                    f"{st.robot_pose[1] * 1e6:.2f}",
                    f"{math.degrees(st.robot_pose[2]):.3f}",
                    f"{true_xy[0] * 1e6:.4f}",
                    f"{true_xy[1] * 1e6:.4f}",
                ]
            )
            if video is not None:
                view = composer.compose(frame, full)
                img = perception.overlay(
                    view, reading, thr, parts, scale=VIDEO_SCALE, mode=sc.threshold_axis
                )
                video.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            if session is not None:
                stored = frame if (full and i % stride == 0) else None
                session.write(
                    stored, state=st, reading=reading, commanded_A=currents, t_s=frame.t_s
                )
            if progress is not None:
                progress(
                    frame.t_s,
                    phase,
                    np.nanmax(tracked_f) * 1e6 if np.any(np.isfinite(tracked_f)) else 0.0,
                )
            if getattr(ctrl, "done", False) and i >= BASELINE_FRAMES:
                break
            be.step(period)
    except BaseException as exc:
        stopped_by = exc
        raise
    finally:
        # Zero the coils and close the outputs. After an error a clean-up failure (a tripped
        # rig refusing the command, a lost link) rides on that error as a note and never
        # replaces it; without one it is the error.
        try:
            be.set_currents(np.zeros(4))
        except Exception as cleanup:
            if stopped_by is None:
                raise
            stopped_by.add_note(f"then, zeroing the coils: {type(cleanup).__name__}: {cleanup}")
        finally:
            log_fh.close()
            if video is not None:
                video.release()
            if session is not None:
                session.close()
            if shadow_log is not None:
                shadow_log.close()
            if stopped_by is not None:
                try:
                    be.close()
                except Exception as cleanup:
                    stopped_by.add_note(
                        f"then, closing the backend: {type(cleanup).__name__}: {cleanup}"
                    )
    wall = time.perf_counter() - wall0
    st = be.state()
    # placement is scored on the twin's truth; on the rig (no truth) on the detector's view
    final = {p.name: p.pose for p in st.parts} if is_twin else perception.parts.parts
    placement = {}
    for t in sc.tasks:
        if t.kind == "push":
            p = final[t.part]
            placement[t.part] = float(np.hypot(p[0] - t.goal_m[0], p[1] - t.goal_m[1]) * 1e6)
    tol = {t.part: t.tolerance_m * 1e6 for t in sc.tasks if t.kind == "push"}
    placed = all(placement[k] <= tol[k] for k in placement)
    tracked = np.array(tracked_f)
    if not is_twin:  # no true force on the rig: count the tracked one, and say so
        violations = int(np.sum(np.nan_to_num(tracked) > thr))
    summary = {
        "success": bool(placed and violations == 0 and getattr(ctrl, "done", False)),
        "placement_error_um": {k: round(v, 2) for k, v in placement.items()},
        "max_tracked_force_uN": float(np.nanmax(tracked) * 1e6)
        if np.any(np.isfinite(tracked))
        else None,
        "max_true_force_uN": float(np.max(true_f) * 1e6) if is_twin else None,
        "threshold_uN": thr * 1e6,
        "violations": int(violations),
        "time_above_threshold_s": float(violations * period),
        "sim_time_s": float(st.t_s),
        "wall_time_s": round(wall, 3),
        "tracker_hz": round(len(times) / tracker_time, 1) if tracker_time > 0 else None,
        "seed": seed,
        "version": __version__,
        # more than the contract asks:
        "scenario": sc.name,
        "guiding": guiding,
        "tasks_done": getattr(ctrl, "task_i", None),
        "tasks_total": len(sc.tasks),
        "frames": len(times),
        "tracking_lost_frames": int(len(ok_flags) - sum(ok_flags)),
        "threshold_axis": sc.threshold_axis,
        "backend": backend or sc.backend,
        "scored_on": "twin truth"
        if is_twin
        else "tracked force and detected parts (rig: no truth)",
    }
    if shadow_twin is not None:
        summary["shadow"] = shadow_twin.summary()
        shadow_twin.close()
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "autopilot.log").write_text("\n".join(getattr(ctrl, "log", [])) + "\n")
    plot_forces(out_dir / "force.png", np.array(tracked_f), np.array(true_f), thr, sc)
    be.close()
    return RunResult(summary, out_dir)


def plot_forces(
    path: Path, tracked: np.ndarray, true: np.ndarray, thr: float, sc: Scenario
) -> None:
    """Force vs frame with the threshold line, like Fig. 7 and 8 of the paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    frames = np.arange(len(true))
    ax.plot(frames, true * 1e6, color="0.6", lw=1.0, label="twin truth")
    ax.plot(frames, tracked * 1e6, color="tab:blue", lw=1.2, label="tracked (vision)")
    ax.axhline(thr * 1e6, color="tab:red", ls="--", lw=1.2, label=f"threshold {thr * 1e6:g} uN")
    what = "|F_y|" if sc.threshold_axis == "y" else "|F|"
    ax.set_xlabel("frame (40 Hz)")
    ax.set_ylabel(f"{what} (uN)")
    ax.set_title(f"{sc.name}: spring force")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
