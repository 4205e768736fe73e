"""The autopilot checks its own work, end to end through the vision loop.

The autopilot sees camera frames only (tracker + part detector); the twin's truth scores.
A part knocked off the probe mid-push (an external force on it in the twin, which the
autopilot is not told about) must be pushed again and end within tolerance; a goal the robot
cannot reach (a pocket narrower than the robot) must fail with a reason at planning time
instead of being reported done.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

import ufsmm_sim.scenario as scenario_mod
from ufsmm_sim import units as U
from ufsmm_sim.scenario import run_scenario
from ufsmm_sim.scenario_spec import load_scenario
from ufsmm_sim.sim import SimBackend

PUSH = """\
schema_version: 1
name: knock
robot: 3
seed: 0
duration_s: 45
threshold_uN: 3.0
start_pose: {x_um: 0, y_um: -1300, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: 0, y_um: 0, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: 0, y_um: 1200}, tolerance_um: 50}
outputs: {video: false, session: false}
"""


class ShovingSim(SimBackend):
    """The twin, plus one shove on part ``part`` once part ``trigger`` has been pushed 0.3 mm
    (along +y): a force that would move it ``shove_m`` in 0.1 s along ``direction`` (its film
    drag times that speed), then nothing. The autopilot is not told. ``before`` / ``after``:
    the shoved part's pose when the shove starts and ends."""

    def __init__(self, *a, part: str, trigger: str, shove_m: float, direction, **kw) -> None:
        import mujoco  # after ufsmm_sim (it selects the EGL backend)

        super().__init__(*a, **kw)
        self.part, self.trigger = part, trigger
        self.shove_m = shove_m
        self.direction = np.asarray(direction, dtype=float)
        self.before: np.ndarray | None = None
        self.after: np.ndarray | None = None
        self._t: float | None = None
        self._bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"part_{part}")

    def step(self, dt_s: float) -> None:
        t = float(self.data.time)
        if self._t is None and self.part_pose(self.trigger)[1] > 0.3e-3:
            self._t = t
            self.before = self.part_pose(self.part).copy()
            f = self.info.part_drag_N_s_m[self.part] * self.shove_m / 0.1
            self.data.xfrc_applied[self._bid, :2] = f * self.direction * U.FORCE
        elif self._t is not None and self.after is None and t - self._t >= 0.1:
            self.data.xfrc_applied[self._bid, :] = 0.0
            self.after = self.part_pose(self.part).copy()
        super().step(dt_s)


def run_shoved(tmp_path, monkeypatch, text: str, **shove):
    """Run the scenario ``text`` on a :class:`ShovingSim` (``shove``: its keywords); returns
    the summary, the sim and the autopilot's log."""
    (tmp_path / "s.yaml").write_text(text)
    sc = load_scenario(tmp_path / "s.yaml")
    made = {}

    def backend(sc_, seed, *args, **kw):
        sim = ShovingSim(
            robot=sc_.robot_config, rig=sc_.rig_config, seed=seed, scene=sc_.scene, **shove
        )
        sim.reset(pose=sc_.start_pose)
        made["sim"] = sim
        return sim

    monkeypatch.setattr(scenario_mod, "build_backend", backend)
    res = run_scenario(sc, tmp_path / "out")
    return res.summary, made["sim"], (tmp_path / "out" / "autopilot.log").read_text()


@pytest.mark.slow
def test_part_knocked_off_the_probe_is_pushed_again(tmp_path, monkeypatch):
    # a sideways shove of P itself once pushed 0.3 mm: ~450 um in 0.1 s (4.5 mm/s)
    s, sim, log = run_shoved(
        tmp_path, monkeypatch, PUSH, part="P", trigger="P", shove_m=450e-6, direction=(1, 0)
    )
    # the knock happened mid-push and moved the part well off the 300 um probe face
    assert sim.before is not None and sim.after is not None
    assert sim.after[0] - sim.before[0] > 300e-6
    assert "slipped off the probe" in log or "behind the probe" in log, log
    assert s["attempts"][0] >= 2, log
    assert s["success"], (s, log)
    assert s["failure_reasons"] == []
    assert s["placement_error_um"]["P"] <= 50.0
    assert s["violations"] == 0


POCKET = """\
schema_version: 1
name: pocket
robot: 3
seed: 0
duration_s: 30
threshold_uN: 3.0
start_pose: {x_um: 0, y_um: -2200, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: 0, y_um: -1000, theta_deg: 0}}
obstacles:
  - {name: left, size_um: [200, 900], pose: {x_um: -350, y_um: 450, theta_deg: 0}}
  - {name: right, size_um: [200, 900], pose: {x_um: 350, y_um: 450, theta_deg: 0}}
  - {name: back, size_um: [900, 100], pose: {x_um: 0, y_um: 950, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: 0, y_um: 800}, tolerance_um: 50}
outputs: {video: false, session: false}
"""


def test_unreachable_goal_fails_with_a_reason(tmp_path):
    """The goal lies at the bottom of a 500 um wide pocket: the scenario is valid (the part
    fits there), but the 730 um robot cannot follow the part in. The autopilot refuses at
    planning time, retries its bounded number of attempts after backing off, and reports
    the task failed with the planner's reason, well before the time limit; the part has not
    been pushed (still ~1.8 mm from the goal)."""
    (tmp_path / "s.yaml").write_text(textwrap.dedent(POCKET))
    sc = load_scenario(tmp_path / "s.yaml")
    s = run_scenario(sc, tmp_path / "out").summary
    assert not s["success"]
    assert s["tasks_done"] == 0
    assert len(s["failure_reasons"]) == 1
    reason = s["failure_reasons"][0]
    assert reason.startswith("task 1 (push P to (0, 800) um) failed after 4 attempt(s)")
    assert "no straight push reaches the goal" in reason
    assert s["attempts"] == [4]
    assert s["sim_time_s"] < 10.0
    assert abs(s["placement_error_um"]["P"] - 1800.0) < 30.0


@pytest.mark.slow
def test_a_push_into_an_unknown_wall_stalls_backs_off_and_fails_with_the_reason(
    tmp_path, monkeypatch
):
    """The twin has a 600 x 150 um wall across the push line (y 975-1125 um; goal 1200 um) that
    the scenario (so the autopilot and the part detector) does not know: the part is pushed
    against it and stops. The autopilot sees no progress for 2 s (stall), backs off, finds
    the part off its goal, re-plans and pushes again, and after its 4 attempts fails the
    task with the stall in the reason; the guiding limiter keeps the true force under the
    3 uN threshold throughout."""
    from ufsmm_sim.scene import ObstacleSpec, SceneSpec

    (tmp_path / "s.yaml").write_text(PUSH)
    sc = load_scenario(tmp_path / "s.yaml")
    hidden = ObstacleSpec("hidden", (600e-6, 150e-6), (0.0, 1050e-6, 0.0))

    def backend(sc_, seed, *args, **kw):
        scene = SceneSpec(parts=sc_.scene.parts, obstacles=(*sc_.scene.obstacles, hidden))
        sim = SimBackend(robot=sc_.robot_config, rig=sc_.rig_config, seed=seed, scene=scene)
        sim.reset(pose=sc_.start_pose)
        return sim

    monkeypatch.setattr(scenario_mod, "build_backend", backend)
    s = run_scenario(sc, tmp_path / "out").summary
    log = (tmp_path / "out" / "autopilot.log").read_text()
    assert not s["success"] and s["attempts"] == [4], log
    assert len(s["failure_reasons"]) == 1
    assert "stalled" in s["failure_reasons"][0] and "no progress for 2 s" in s["failure_reasons"][0]
    assert log.count("stalled") >= 4
    # the part stopped at the wall: its far edge at the wall's face, 300 um short of the goal
    assert abs(s["placement_error_um"]["P"] - 300.0) < 40.0
    assert s["violations"] == 0 and s["max_true_force_uN"] < 3.0
    assert s["sim_time_s"] < sc.duration_s


TWO = """\
schema_version: 1
name: recheck
robot: 3
seed: 0
duration_s: 80
threshold_uN: 3.0
start_pose: {x_um: -600, y_um: -1300, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: -600, y_um: 0, theta_deg: 0}}
  - {name: Q, shape: square, size_um: [150], pose: {x_um: 700, y_um: 0, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: -600, y_um: 900}, tolerance_um: 50}
  - {push: Q, to: {x_um: 700, y_um: 900}, tolerance_um: 50}
outputs: {video: false, session: false}
"""


@pytest.mark.slow
def test_a_placed_part_disturbed_later_is_found_at_the_re_check_and_pushed_again(
    tmp_path, monkeypatch
):
    """P is pushed and verified, then shoved 100-220 um (a random draw, any direction away
    from Q's lane; beyond its 50 um tolerance, within the part detector's 250 um gate
    between full frames) while Q is pushed. Before the change the run reported both tasks done
    with P off its goal; now the re-check after Q's task finds P more than its tolerance
    off, pushes it again (a second attempt of task 1) and the run ends with both parts
    within tolerance by the twin's truth, no frame above the threshold."""
    rng = np.random.default_rng(13)
    shove = float(rng.uniform(100e-6, 220e-6))
    ang = float(rng.uniform(math.radians(100), math.radians(260)))  # towards -x: not Q's lane
    d = np.array([math.cos(ang), math.sin(ang)])
    s, sim, log = run_shoved(
        tmp_path, monkeypatch, TWO, part="P", trigger="Q", shove_m=shove, direction=d
    )
    # the shove happened after P was verified and moved it beyond its 50 um tolerance
    assert sim.before is not None and sim.after is not None
    assert log.index("verified: P") < log.index("task 2/2 Q: plan")
    moved = float(np.hypot(*(sim.after[:2] - sim.before[:2])))
    assert 80e-6 < moved < 250e-6, moved
    assert "P was placed, then moved" in log, log
    assert s["attempts"][0] >= 2, log
    assert s["success"], (s, log)
    assert s["failure_reasons"] == [] and s["tasks_done"] == 2
    assert s["placement_error_um"]["P"] <= 50.0 and s["placement_error_um"]["Q"] <= 50.0
    assert s["violations"] == 0
