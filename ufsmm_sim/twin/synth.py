"""Synthetic "real" sessions: the twin under hidden parameters, recorded in the session
format (for tests and demos of compare/fit without a rig)."""

from __future__ import annotations

import numpy as np

from ufsmm_sim.twin.replay import TwinParams, apply_params


def schedule_commands(schedule, fps: float) -> np.ndarray:
    """``[(currents_A (4,), duration_s), ...]`` -> per-frame commands, shape (n, 4)."""
    rows = []
    for cmd, dur in schedule:
        rows += [list(map(float, cmd))] * int(round(dur * fps))
    return np.array(rows, dtype=float)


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
) -> None:
    """Run the twin under ``hidden`` scales on ``rig_dict`` with per-frame ``commands_A`` and
    record every frame (rendered with the camera effects, default: noise on).

    The session's ``meta.rig.file`` is ``rig_name`` (not a file): the hidden values are not
    written anywhere a comparison could read them. With ``tracker_factory`` the tracker runs
    on each frame and its readings fill the ``track_*`` columns, as on the rig.
    """
    from ufsmm_sim.catalog import rig_from_dict
    from ufsmm_sim.session import SessionWriter
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.twin.replay import load_rig_dict

    base = rig_dict if rig_dict is not None else load_rig_dict(None)[0]
    rig = rig_from_dict(apply_params(base, hidden or TwinParams()), rig_name)
    sim = SimBackend(robot=robot, rig=rig, seed=seed, scene=scene)
    if effects is not None:
        sim.camera.effects = effects
    tracker = tracker_factory(sim.robot, rig.camera) if tracker_factory else None
    period = 1.0 / fps
    n_steps = round(period / sim.timestep_s)
    cmds = np.asarray(commands_A, dtype=float)
    try:
        sim.reset(pose=pose)
        with SessionWriter(path, sim=sim, source="twin", command="record_synthetic_session") as w:
            for c in cmds:
                st = sim.state()
                frame = sim.grab_frame()
                reading = tracker.update(frame) if tracker is not None else None
                w.write(frame, st, reading=reading, commanded_A=c)
                sim.set_currents(c)
                sim.step(n_steps * sim.timestep_s)
    finally:
        sim.close()
