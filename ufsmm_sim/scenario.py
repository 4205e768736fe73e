"""Scenario runner: a validated scenario configures the closed loop, runs it, scores it.

The loop (:class:`ufsmm_sim.control.loop.ClosedLoop`) runs at the camera rate (40 Hz): grab a
frame, track the robot and its spring force, detect the parts, let the controller choose a
force, limit it on the *tracked* force (guiding), turn it into currents at the *tracked* pose,
command the backend, advance one frame. This module only chooses the parts: backend (twin or
rig), perception, controller (autopilot or scripted), limiter, actuation preset, view, and the
sinks that write the outputs. Ground truth (twin only) is read by the scoring and logging
sinks, never by the controller. Outputs in the run folder:

* ``summary.json``  the result (keys listed in :data:`SUMMARY_KEYS`)
* ``log.csv``       per frame: phase, commands, tracked and true pose/force, ok flag
* ``video.mp4``     the live overlay (force readout green below the threshold, red above)
* ``force.png``     tracked and true force over time with the threshold and the task phases
  (like Fig. 7 and 8)
* ``session/``      the session recording (see :mod:`ufsmm_sim.session`): every frame's
  commands, readings and truth; with ``outputs.session_frames`` (or ``--session-frames``)
  also lossless full frames every ``session_frame_stride``-th frame (~2 MB each: off by
  default, so a run folder is a few MB)
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufsmm_sim import __version__
from ufsmm_sim.control.actuation import ActuationConfig, Actuator
from ufsmm_sim.control.autopilot import Autopilot, AutopilotSettings
from ufsmm_sim.control.limiter import ForceLimiter
from ufsmm_sim.control.loop import BASELINE_FRAMES, ClosedLoop, camera_period_s
from ufsmm_sim.control.scripted import ScriptedCommands
from ufsmm_sim.control.view import TrackingView
from ufsmm_sim.geometry import film_drag_N_s_m
from ufsmm_sim.outcome import run_failure_reasons
from ufsmm_sim.scenario_spec import Scenario
from ufsmm_sim.sinks import LOG_COLUMNS, ForceStats, LogSink, SessionSink, ShadowSink, VideoSink

__all__ = [
    "LOG_COLUMNS",
    "SUMMARY_KEYS",
    "RunResult",
    "build_backend",
    "make_controller",
    "open_rig_camera",
    "plot_forces",
    "run_scenario",
]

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
    "failure_reasons",
    "attempts",
)
SESSION_FRAME_STRIDE = 16
"""Full frames are rendered every 16th frame (2.5 Hz; the part detector then sees every part,
and the video's background is refreshed) and, when session frames are asked for, stored
lossless: PNG of a noisy 1280 x 1024 frame takes ~80 ms on this CPU (on a writer thread) and
its render and effects ~45 ms, against a 25 ms camera period. Every frame's commands,
readings and truth are logged; ``ufsmm-sim twin --record`` stores every frame."""
VIDEO_SCALE = 0.5
ROI_PX = 384
"""Side of the window rendered around the robot between full frames (2.4 mm: the robot's
1.45 mm diagonal plus the part being pushed; a 512 px window cost ~1.8x as much)."""


@dataclass
class RunResult:
    summary: dict
    out_dir: Path


@dataclass(frozen=True)
class _Options:
    """How one run differs from the scenario file (resolved from :func:`run_scenario`)."""

    seed: int
    guiding: bool
    backend: str
    max_frames: int | None
    progress: object
    shadow: str | bool | None
    session_frames: bool


def build_backend(
    sc: Scenario, seed: int, backend: str | None = None, port: str | None = None, camera=None
):
    """The scenario's backend: the twin (default) or the rig."""
    kind = backend or sc.backend
    if kind == "sim":
        from ufsmm_sim.camera import CameraEffects
        from ufsmm_sim.sim import SimBackend

        sim = SimBackend(robot=sc.robot_config, rig=sc.rig_config, seed=seed, scene=sc.scene)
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
    return RigBackend(port=port, camera=open_rig_camera(camera), rig=sc.rig_config)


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


def autopilot_settings(sc: Scenario, guiding: bool) -> AutopilotSettings:
    """The autopilot's settings from the scenario's controller section, its threshold and
    what the catalog and rig file say about the robot (film drag)."""
    c = sc.controller
    return AutopilotSettings(
        travel_speed_m_s=c.travel_speed_m_s,
        push_speed_m_s=c.push_speed_m_s,
        max_pull_N=c.max_pull_N,
        drag_N_s_m=film_drag_N_s_m(sc.robot_config, sc.rig_config),
        guiding=guiding,
        threshold_N=sc.threshold_N,
    )


def make_controller(sc: Scenario, settings: AutopilotSettings):
    """The scenario's controller: the autopilot on its tasks, or the scripted replay."""
    if sc.controller.type == "scripted":
        return ScriptedCommands.from_csv(sc.controller.commands)
    return Autopilot.for_scenario(sc, settings)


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
    session_frames: bool | None = None,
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
    session_frames : bool, optional
        Overrides ``outputs.session_frames`` (store lossless full frames in the session).
    progress : callable, optional
        Called once per frame as ``progress(t_s, phase, max_tracked_uN, tasks_done,
        tasks_total)``.
    """
    opt = _Options(
        seed=sc.seed if seed is None else int(seed),
        guiding=sc.controller.guiding if guiding is None else bool(guiding),
        backend=backend or sc.backend,
        max_frames=max_frames,
        progress=progress,
        shadow=shadow,
        session_frames=sc.outputs["session_frames"] if session_frames is None else session_frames,
    )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    be = build_backend(sc, opt.seed, opt.backend, port, camera)
    try:
        result = _run(sc, be, out_dir, opt)
    except BaseException as exc:
        _cleanup(exc, "closing the backend", be.close)
        raise
    be.close()
    return result


def _cleanup(error: BaseException | None, what: str, fn) -> None:
    """Run a clean-up step; after ``error`` its failure becomes a note on that error (the
    reason the run stopped stays the reason), without one it raises."""
    try:
        fn()
    except Exception as cleanup:
        if error is None:
            raise
        error.add_note(f"then, {what}: {type(cleanup).__name__}: {cleanup}")


def _run(sc: Scenario, be, out_dir: Path, opt: _Options) -> RunResult:
    """Configure the loop for ``sc`` on the backend ``be``, run it, score it."""
    from ufsmm_sim.control.perception import Perception
    from ufsmm_sim.session import SessionWriter

    # what the controller knows comes from the catalog and the rig file, not the backend:
    # the same code drives the twin and the rig
    robot, rig = sc.robot_config, sc.rig_config
    cam = rig.camera
    settings = autopilot_settings(sc, opt.guiding)
    ctrl = make_controller(sc, settings)
    limiter = (
        ForceLimiter.guiding(sc.threshold_N, sc.threshold_axis, settings.friction_N)
        if opt.guiding
        else None
    )
    actuator = Actuator.for_robot(robot, rig, ActuationConfig.autopilot())
    perception = Perception(robot, cam, sc.scene, tracker=sc.tracker)
    period = camera_period_s(rig)
    n_max = int(math.ceil(sc.duration_s / period)) if opt.max_frames is None else opt.max_frames
    stats = ForceStats(sc.threshold_N, sc.threshold_axis, be.has_truth)
    sinks: list = [stats]
    shadow_sink = None
    loop = None
    wall0 = time.perf_counter()
    stopped_by: BaseException | None = None  # why the loop ended early, if it did
    try:
        sinks.append(LogSink(out_dir / "log.csv"))
        if sc.outputs["video"]:
            sinks.append(
                VideoSink(
                    out_dir / "video.mp4",
                    cam,
                    perception.overlay,
                    sc.threshold_N,
                    sc.threshold_axis,
                    VIDEO_SCALE,
                )
            )
        if sc.outputs["session"]:
            writer = SessionWriter(
                out_dir / "session",
                sim=be if be.has_truth else None,
                robot=robot,
                rig=rig,
                scene=sc.scene,
                source="twin" if be.has_truth else "rig",
                meta={
                    "scenario": sc.name,
                    "scenario_file": str(sc.path),
                    "guiding": opt.guiding,
                    "session_frame_stride": SESSION_FRAME_STRIDE if opt.session_frames else None,
                },
            )
            sinks.append(SessionSink(writer, SESSION_FRAME_STRIDE, store=opt.session_frames))
        if opt.shadow:
            from ufsmm_sim.twin.shadow import Shadow

            rig_file = sc.rig if opt.shadow is True else opt.shadow
            twin = Shadow(robot, rig=rig_file, scene=sc.scene, pose=sc.start_pose)
            shadow_sink = ShadowSink(twin, out_dir / "shadow.csv")
            sinks.append(shadow_sink)
        view = TrackingView(
            cam, ROI_PX, full_every=SESSION_FRAME_STRIDE, baseline_frames=BASELINE_FRAMES
        )
        loop = ClosedLoop(
            be, perception, ctrl, actuator, limiter=limiter, period_s=period, view=view, sinks=sinks
        )

        n_tasks = len(sc.tasks)

        def report(rec) -> None:
            if opt.progress is not None:
                done = getattr(ctrl, "task_i", n_tasks if ctrl.done else 0)
                opt.progress(rec.t_s, rec.phase, stats.max_tracked_uN() or 0.0, done, n_tasks)

        loop.run(n_max, progress=report)
    except BaseException as exc:
        stopped_by = exc
        raise
    finally:
        # Zero the coils and close the outputs. After an error a clean-up failure (a tripped
        # rig refusing the command, a lost link) rides on that error as a note and never
        # replaces it; without one it is the error.
        if loop is not None:
            _cleanup(stopped_by, "zeroing the coils", loop.zero)
            _cleanup(stopped_by, "closing the outputs", loop.close_sinks)
        else:
            _cleanup(stopped_by, "zeroing the coils", lambda: be.set_currents(np.zeros(be.n_coils)))
            for sink in sinks:
                _cleanup(stopped_by, "closing an output", sink.close)
    wall = time.perf_counter() - wall0
    st = be.state()
    # placement is scored on the twin's truth; on the rig (no truth) on the detector's view
    final = {p.name: p.pose for p in st.parts} if be.has_truth else perception.parts.parts
    placement, tol = {}, {}
    for t in sc.tasks:
        if t.kind == "push":
            p = final[t.part]
            placement[t.part] = float(np.hypot(p[0] - t.goal_m[0], p[1] - t.goal_m[1]) * 1e6)
            tol[t.part] = t.tolerance_m * 1e6
    placed = all(placement[k] <= tol[k] for k in placement)
    violations = stats.violations
    frames = len(stats.t_s)
    scored_on = "twin truth" if be.has_truth else "tracked force and detected parts (rig: no truth)"
    reasons = run_failure_reasons(
        ctrl,
        placement,
        tol,
        violations,
        sc.threshold_N * 1e6,
        sc.threshold_axis,
        stats.max_true_uN() if be.has_truth else stats.max_tracked_uN(),
        float(st.t_s),
        scored_on,
        stats.phases,
        stats.t_s,
    )
    summary = {
        "success": bool(placed and violations == 0 and ctrl.done and not reasons),
        "placement_error_um": {k: round(v, 2) for k, v in placement.items()},
        "max_tracked_force_uN": stats.max_tracked_uN(),
        "max_true_force_uN": stats.max_true_uN(),
        "threshold_uN": sc.threshold_N * 1e6,
        "violations": violations,
        "time_above_threshold_s": float(violations * period),
        "sim_time_s": float(st.t_s),
        "wall_time_s": round(wall, 3),
        "tracker_hz": round(frames / loop.perception_s, 1) if loop.perception_s > 0 else None,
        "seed": opt.seed,
        "version": __version__,
        "failure_reasons": reasons,
        "attempts": list(getattr(ctrl, "attempts", [])),
        # more than the contract asks:
        "scenario": sc.name,
        "guiding": opt.guiding,
        "tasks_done": getattr(ctrl, "tasks_done", getattr(ctrl, "task_i", None)),
        "tasks_total": len(sc.tasks),
        "frames": frames,
        "tracking_lost_frames": stats.lost_frames,
        "threshold_axis": sc.threshold_axis,
        "backend": opt.backend,
        "scored_on": scored_on,
    }
    if shadow_sink is not None:
        summary["shadow"] = shadow_sink.summary()
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "autopilot.log").write_text("\n".join(ctrl.log) + "\n")
    plot_forces(out_dir / "force.png", stats, sc)
    return RunResult(summary, out_dir)


def plot_forces(path: Path, stats: ForceStats, sc: Scenario) -> None:
    """Write :func:`force_figure` to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig = force_figure(stats, sc)
    fig.savefig(path)
    plt.close(fig)


def force_figure(stats: ForceStats, sc: Scenario):
    """Tracked and true force over time (s) with the threshold and the task phases shaded,
    like Fig. 7 and 8 of the paper. The truth is drawn above the tracked trace (thin, dark), so
    where the two agree both stay visible.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(stats.t_s, dtype=float)
    tracked = np.asarray(stats.tracked_N, dtype=float) * 1e6
    true = np.asarray(stats.true_N, dtype=float) * 1e6
    thr = stats.threshold_N * 1e6
    fig, ax = plt.subplots(figsize=(9, 3.8), dpi=110)
    for t0, t1, label, k in _phase_spans(t, stats.phases):
        ax.axvspan(t0, t1, color=f"C{k % 10}", alpha=0.08, lw=0)
        ax.text((t0 + t1) / 2, 1.0, label, transform=ax.get_xaxis_transform(), ha="center",
                va="bottom", fontsize=7, clip_on=False)  # fmt: skip
    ax.plot(t, tracked, color="tab:blue", lw=2.0, label="tracked (vision)", zorder=2)
    if np.any(np.isfinite(true)):
        ax.plot(t, true, color="black", lw=0.8, label="twin truth", zorder=3)
    ax.axhline(thr, color="tab:red", ls="--", lw=1.2, label=f"threshold {thr:g} uN", zorder=4)
    what = "|F_y|" if sc.threshold_axis == "y" else "|F|"
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{what} (uN)")
    ax.set_title(f"{sc.name}: spring force", pad=14)
    if t.size:
        ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _phase_spans(t: np.ndarray, phases: list[str]):
    """``(t0, t1, label, index)`` of each run of frames in one task (the phase label up to its
    ``:``, e.g. ``task 2/4 B``); baseline and lost frames join the run before them."""
    spans: list[list] = []
    for ti, ph in zip(t, phases, strict=True):
        key = ph.split(":")[0] if ph.startswith("task ") else None
        if spans and (key is None or spans[-1][2] == key):
            spans[-1][1] = ti
        elif key is not None:
            spans.append([ti, ti, key])
    return [(a, b, label, k) for k, (a, b, label) in enumerate(spans)]
