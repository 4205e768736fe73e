"""Synthetic "real" sessions: the twin under hidden parameters, recorded in the session
format (for tests and demos of compare/fit without a rig)."""

from __future__ import annotations

import numpy as np

from ufsmm_sim.twin.params import TwinParams, apply_params

BASELINE_FRAMES = 5
"""Full frames at the start: the colour tracker's calibration frames search the whole image."""


def schedule_commands(schedule, fps: float) -> np.ndarray:
    """``[(currents_A (4,), duration_s), ...]`` -> per-frame commands, shape (n, 4)."""
    rows = []
    for cmd, dur in schedule:
        rows += [list(map(float, cmd))] * int(round(dur * fps))
    return np.array(rows, dtype=float)


def _roi_around(px, size: int, cam) -> tuple[int, int, int, int]:
    """A ``size`` square window centred near ``px`` on a 16 px grid, clipped to the sensor
    (a steady background for the tracker between frames)."""
    c0 = int(np.clip(round((px[0] - size / 2) / 16) * 16, 0, cam.width_px - size))
    r0 = int(np.clip(round((px[1] - size / 2) / 16) * 16, 0, cam.height_px - size))
    return (c0, r0, size, size)


def record_synthetic_session(
    path,
    commands_A,
    *,
    robot=3,
    rig_dict: dict | None = None,
    hidden: TwinParams | None = None,
    scene=None,
    pose=(0.0, 0.0, 0.0),
    fps: float = 40.0,
    seed: int = 0,
    effects=None,
    tracker_factory=None,
    rig_name: str = "hidden-rig",
    store_frames: bool | int = True,
    roi_px: int | None = None,
    max_frames: int = 4000,
) -> None:
    """Run the twin under ``hidden`` scales on ``rig_dict`` with per-frame ``commands_A`` and
    record every frame (rendered with the camera effects, default: noise on).

    The session's ``meta.rig.file`` is ``rig_name`` (not a file): the hidden values are not
    written anywhere a comparison could read them. With ``tracker_factory`` the tracker runs
    on each frame and its readings fill the ``track_*`` columns, as on the rig.

    Parameters
    ----------
    commands_A : array (n, 4) or callable
        Per-frame commands, or a policy ``policy(t_s, reading) -> currents or None`` (e.g.
        :class:`~ufsmm_sim.twin.excite.ExcitationPolicy`) called with each frame's tracker
        reading; None ends the session (at most ``max_frames`` frames).
    store_frames : bool or int
        Write every frame's PNG (True), none (False: the rows, readings and truth only), or
        every N-th (an int): lossless PNG of a noisy full frame costs ~80 ms here.
    roi_px : int, optional
        After the tracker's full-frame calibration frames, render only a ``roi_px`` square
        window around the last tracked pose (the tracker reads the window's origin; 384 px
        renders ~5x faster than the full sensor). Needs a tracker, and ``store_frames=False``
        (a session's frames are full frames).
    """
    from ufsmm_sim.catalog import rig_from_dict
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.session import SessionWriter
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.twin.replay import load_rig_dict

    if roi_px is not None and (tracker_factory is None or store_frames is not False):
        raise ConfigError("roi_px needs a tracker_factory and store_frames=False")
    if isinstance(store_frames, bool):
        stride = 1 if store_frames else 0
    elif isinstance(store_frames, int) and store_frames >= 1:
        stride = store_frames
    else:
        raise ConfigError(
            f"store_frames must be True, False or a stride >= 1, got {store_frames!r}"
        )
    base = rig_dict if rig_dict is not None else load_rig_dict(None)[0]
    rig = rig_from_dict(apply_params(base, hidden or TwinParams()), rig_name)
    sim = SimBackend(robot=robot, rig=rig, seed=seed, scene=scene)
    if effects is not None:
        sim.camera.effects = effects
    tracker = tracker_factory(sim.robot, rig.camera) if tracker_factory else None
    period = 1.0 / fps
    n_steps = round(period / sim.timestep_s)
    policy = commands_A if callable(commands_A) else None
    if policy is not None and tracker is None:
        raise ConfigError("a command policy reads the tracker: pass tracker_factory")
    cmds = None if policy is not None else np.asarray(commands_A, dtype=float)
    n_max = max_frames if policy is not None else len(cmds)
    last_px = None
    try:
        sim.reset(pose=pose)
        with SessionWriter(path, sim=sim, source="twin", command="record_synthetic_session") as w:
            for i in range(n_max):
                st = sim.state()
                if roi_px is not None and i >= BASELINE_FRAMES and last_px is not None:
                    frame = sim.camera.grab(_roi_around(last_px, roi_px, rig.camera))
                else:
                    frame = sim.grab_frame()
                reading = tracker.update(frame) if tracker is not None else None
                if reading is not None and np.isfinite(reading.x_px) and np.isfinite(reading.y_px):
                    last_px = (reading.x_px, reading.y_px)
                c = policy(st.t_s, reading) if policy is not None else cmds[i]
                if c is None:
                    break
                keep = stride > 0 and i % stride == 0
                w.write(frame if keep else None, st, reading=reading, commanded_A=c, t_s=st.t_s)
                sim.set_currents(c)
                sim.step(n_steps * sim.timestep_s)
    finally:
        sim.close()
