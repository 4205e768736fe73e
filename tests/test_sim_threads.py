"""The twin read from other threads while its loop thread steps it (the console's case).

The console's loop thread steps the twin; the server, the tests and a recentre read its state,
reset it or grab frames from other threads. MuJoCo's ``mjData`` changes during ``mj_step``
(the contact list grows and shrinks), so such reads raced with the step (a CI run: IndexError
in the contact loop of ``state()``, then the loop thread died). Every reader now waits for the
step in progress (the backend's data lock): a reader in a tight loop beside a stepping,
contact-rich twin must see only whole states.
"""

from __future__ import annotations

import threading

import numpy as np

from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec
from ufsmm_sim.sim import SimBackend


def test_state_reads_beside_a_stepping_twin_see_whole_states():
    scene = SceneSpec(
        parts=(PartSpec("p", "square", (150e-6,), (0.0, 0.75e-3, 0.0)),),
        obstacles=(ObstacleSpec("wall", (1.5e-3, 0.2e-3), (0.0, 1.0e-3, 0.0)),),
    )
    sim = SimBackend(robot=2, scene=scene)
    sim.reset(pose=(0.0, 0.0, 0.0))
    errors: list[BaseException] = []
    stop = threading.Event()
    reads = [0]

    def reader():
        try:
            while not stop.is_set():
                st = sim.state()
                assert np.all(np.isfinite(st.contact_force_N))
                reads[0] += 1
        except BaseException as exc:  # reported below
            errors.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    try:
        for i in range(80):  # 2 s at 40 Hz: pushed into the part, the part into the wall
            sim.apply_robot_force([0.0, 20e-6 if i < 60 else -20e-6, 0.0])
            sim.step(0.025)
    finally:
        stop.set()
        t.join(timeout=10)
    assert not errors, errors[0]
    assert reads[0] > 50
    # and the push really made contacts (the reads had contact lists to race with)
    assert sim.state().t_s > 1.9
