"""The closed loop's shared parts: the force limiter, the actuation law and the loop itself
(baseline and lost-tracking holds, the safety gate, sinks, stopping when done), each against
the law it states; plus the bugs the three earlier copies of the loop had."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.control.actuation import ActuationConfig, Actuator
from ufsmm_sim.control.controller import ForceRequest, Observation, heading_of, push_axis, wrap
from ufsmm_sim.control.limiter import ForceLimiter, ramp
from ufsmm_sim.control.loop import ClosedLoop, ExternalCommands
from ufsmm_sim.forces import force_metric, over_threshold
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.magnetics import force_at

UN = 1e-6


# ------------------------------------------------------------------------------- limiter
def test_ramp_and_force_metric():
    assert ramp(1.0, 2.0, 4.0) == 1.0
    assert ramp(3.0, 2.0, 4.0) == pytest.approx(0.5)
    assert ramp(4.0, 2.0, 4.0) == 0.0 and ramp(9.0, 2.0, 4.0) == 0.0
    assert force_metric((3.0, -4.0), "magnitude") == pytest.approx(5.0)
    assert force_metric((3.0, -4.0), "y") == pytest.approx(4.0)
    with pytest.raises(ValueError, match="threshold axis"):
        force_metric((1.0, 1.0), "x")
    # the console's and the scoring's verdict: |F| or |Fy| against the threshold
    assert over_threshold((10.0, 1.0), 5.0, "magnitude") is True
    assert over_threshold((10.0, 1.0), 5.0, "y") is False
    assert over_threshold((math.nan, math.nan), 5.0, "magnitude") is False


def test_limiter_low_pass_follows_its_law():
    """s_n = s* + (1 - g)^n (s_0 - s*) for a constant force inside the ramp."""
    thr = 10 * UN
    lim = ForceLimiter(thr, "magnitude", 0.5, 0.8, smoothing=0.3)
    f = (0.0, 6.5 * UN)  # halfway up the 5-8 uN ramp: s* = 0.5
    for n in range(1, 8):
        s = lim.update(f)
        assert s == pytest.approx(0.5 + 0.7**n * 0.5, rel=1e-12)
    assert lim.update((0.0, 8.0 * UN)) == 0.0  # at hi: released at once
    assert lim.update((0.0, math.nan)) == 0.0  # unknown force: no pushing blind
    lim.reset()
    assert lim.scale == 1.0


def test_limiter_scales_pushes_only_and_caps_them():
    thr, fric = 3 * UN, 0.8 * UN
    lim = ForceLimiter.guiding(thr, "magnitude", fric)
    heading = 0.3
    push = ForceRequest(8 * UN * push_axis(heading), heading)
    out = lim.apply(push, heading, (0.0, 0.0))  # no contact: only the cap acts
    assert np.hypot(*out.force_N) == pytest.approx(0.8 * thr + fric)
    assert wrap(heading_of(out.force_N) - heading) == pytest.approx(0.0, abs=1e-12)
    back = ForceRequest(-8 * UN * push_axis(heading), heading)
    assert lim.apply(back, heading, (0.0, 5 * thr)) is back  # backing off: never limited
    for _ in range(3):
        out = lim.apply(push, heading, (0.0, 0.9 * thr))  # above hi: nothing pushes
    assert np.allclose(out.force_N, 0.0)


def test_limiter_axis_y_ignores_lateral_force():
    thr = 10 * UN
    f_lateral = (12 * UN, 2 * UN)  # |F| > thr but |Fy| well below
    req = ForceRequest(np.array([0.0, 5 * UN]), 0.0)
    by_y = ForceLimiter(thr, "y", 0.5, 0.8, smoothing=1.0).apply(req, 0.0, f_lateral)
    by_mag = ForceLimiter(thr, "magnitude", 0.5, 0.8, smoothing=1.0).apply(req, 0.0, f_lateral)
    assert np.allclose(by_y.force_N, req.force_N)
    assert np.allclose(by_mag.force_N, 0.0)


def test_limiter_rejects_bad_settings():
    with pytest.raises(ValueError, match="threshold"):
        ForceLimiter(0.0)
    with pytest.raises(ValueError, match="axis"):
        ForceLimiter(1e-6, "x")
    with pytest.raises(ValueError, match="lo_fraction"):
        ForceLimiter(1e-6, "magnitude", 0.9, 0.8)


# ------------------------------------------------------------------------- actuation law
@pytest.fixture(scope="module")
def robot_rig():
    return load_robot(2), load_rig()


def _force(act: Actuator, robot, pose, currents) -> np.ndarray:
    """The forward model's in-plane force on the Ni body for ``currents`` at ``pose``."""
    p = robot_shape(robot).ni_position(pose)
    F, _ = force_at(act.coils, act.magnet, p, float(pose[2]), currents)
    return F[:2]


def test_actuation_pulls_along_the_commanded_heading(robot_rig):
    """A request along the heading is met by the forward model within 3 %."""
    robot, rig = robot_rig
    act = Actuator.for_robot(robot, rig, ActuationConfig.autopilot())
    for th in (0.0, 1.0, -2.5):
        pose = np.array([0.4e-3, -0.3e-3, th])
        req = ForceRequest(10 * UN * push_axis(th), th)
        cur = act.currents(pose, req)
        F = _force(act, robot, pose, cur)
        np.testing.assert_allclose(F, req.force_N, atol=0.03 * 10 * UN)


def test_actuation_rate_limits_turns_and_steers(robot_rig):
    robot, rig = robot_rig
    cfg = ActuationConfig.console()
    act = Actuator.for_robot(robot, rig, cfg)
    pose = np.zeros(3)
    # sideways request (dish +x: heading -90 deg): the commanded heading turns by max_turn
    act.currents(pose, ForceRequest(np.array([5 * UN, 0.0])))
    assert act.heading_cmd == pytest.approx(-cfg.max_turn_rad)
    # a request behind the robot (beyond the reverse cone): back up without turning
    cur = act.currents(pose, ForceRequest(np.array([0.0, -5 * UN])))
    assert act.heading_cmd == pytest.approx(0.0)
    F = _force(act, robot, pose, cur)
    assert F[1] < -4.5 * UN and abs(F[0]) < 0.3 * UN


def test_actuation_zero_nan_and_bad_requests(robot_rig):
    robot, rig = robot_rig
    act = Actuator.for_robot(robot, rig)
    assert np.all(act.currents(np.zeros(3), ForceRequest.zero(0.0)) == 0)
    assert np.all(act.currents(np.full(3, np.nan), ForceRequest(np.array([0, 5e-6]), 0.0)) == 0)
    with pytest.raises(ValueError, match="finite"):
        act.currents(np.zeros(3), ForceRequest(np.array([np.nan, 0.0]), 0.0))
    with pytest.raises(ValueError, match="max_fraction"):
        ActuationConfig(max_fraction=1.5)


def test_rotation_mode_makes_a_uniform_field_along_the_heading(robot_rig):
    """A weak pull (below ``weak_pull_N``) gives the opposed-pair field of ``turn_field_T``
    along the commanded axis at the robot."""
    robot, rig = robot_rig
    cfg = ActuationConfig.autopilot()
    act = Actuator.for_robot(robot, rig, cfg)
    th = 0.5
    pose = np.array([0.0, 0.0, 0.0])
    cur = act.currents(pose, ForceRequest(0.3 * UN * push_axis(th), th))
    h = act.heading_cmd
    p = robot_shape(robot).ni_position(pose)
    B = rig.coils.field(p[None, :], cur)[0]
    assert float(B[:2] @ push_axis(h)) == pytest.approx(cfg.turn_field_T, rel=1e-6)
    # across the axis: < 1e-3 of the field (the Ni centre sits 0.3 mm off the dish centre,
    # where the pair's field is not exactly uniform): the heading it sets is off < 0.06 deg
    assert abs(float(B[:2] @ np.array([math.cos(h), math.sin(h)]))) < 1e-3 * cfg.turn_field_T


# ------------------------------------------------------------------------------- the loop
class _FakeBackend:
    """A backend that records commands and time (no physics): enough for the loop's logic."""

    has_truth = True
    n_coils = 4

    def __init__(self):
        self.rig = load_rig()
        self.t = 0.0
        self.commands: list[np.ndarray] = []

    def grab_frame(self, roi=None):
        return None

    def state(self):
        from ufsmm_sim.backend import State

        z2, z3 = np.zeros(2), np.zeros(3)
        return State(self.t, z3, z3, z2, z2, z2, z3, z3, z3, np.zeros(4))

    def set_currents(self, c):
        self.commands.append(np.asarray(c, dtype=float))

    def step(self, dt):
        self.t += dt


class _ScriptedPerception:
    """Readings ok or not, frame by frame, at the origin (``needs_frames`` False)."""

    needs_frames = False

    def __init__(self, ok_flags):
        self.ok = list(ok_flags)
        self.i = 0

    def update(self, frame):
        from ufsmm_sim.tracking.reading import ForceReading

        ok = self.ok[min(self.i, len(self.ok) - 1)]
        self.i += 1
        return (
            ForceReading(self.i, 0.0, ok, fx_uN=0.0, fy_uN=0.0, x_m=0.0, y_m=0.0, theta_rad=0.0),
            {},
        )


class _ConstActuator:
    config = None

    def currents(self, pose, request):
        return np.full(4, 0.5) if not request.is_zero else np.zeros(4)


class _Collect:
    def __init__(self):
        self.records = []
        self.closed = False

    def write(self, rec):
        self.records.append(rec)

    def close(self):
        self.closed = True


def test_loop_holds_coils_during_baseline_and_when_lost_and_stops_when_done():
    be = _FakeBackend()
    ok = [False] * 5 + [True, True, False, True]
    ctrl = ExternalCommands(ForceRequest(np.array([0.0, 5e-6]), 0.0))
    sink = _Collect()
    loop = ClosedLoop(be, _ScriptedPerception(ok), ctrl, _ConstActuator(), sinks=[sink])
    for _ in range(9):
        loop.tick()
    phases = [r.phase for r in sink.records]
    assert phases[:5] == ["baseline"] * 5 and phases[7] == "lost"
    on = [bool(np.any(c)) for c in be.commands]
    assert on == [False] * 5 + [True, True, False, True]
    assert be.t == pytest.approx(9 * loop.period_s)
    ctrl.done = True
    rec = loop.tick()
    assert rec.done and be.t == pytest.approx(9 * loop.period_s)  # done: no step
    loop.close()
    assert sink.closed and not np.any(be.commands[-1])


def test_loop_safety_gate_holds_the_coils():
    be = _FakeBackend()
    reasons = iter([None, "heartbeat lost", None])
    loop = ClosedLoop(
        be,
        _ScriptedPerception([True]),
        ExternalCommands(ForceRequest(np.array([0.0, 5e-6]), 0.0)),
        _ConstActuator(),
        baseline_frames=0,
        safety=lambda obs: next(reasons),
    )
    recs = [loop.tick() for _ in range(3)]
    assert [r.held for r in recs] == [None, "heartbeat lost", None]
    assert [bool(np.any(c)) for c in be.commands] == [True, False, True]
    assert recs[1].applied.is_zero and recs[1].phase == "heartbeat lost"


def test_loop_limits_the_request_on_the_tracked_force():
    """With a limiter, the applied request is the limiter's output for the tracked force."""
    be = _FakeBackend()
    lim = ForceLimiter.guiding(3 * UN, "magnitude", 0.8 * UN)
    req = ForceRequest(np.array([0.0, 10 * UN]), 0.0)
    loop = ClosedLoop(
        be, _ScriptedPerception([True]), ExternalCommands(req), _ConstActuator(),
        limiter=lim, baseline_frames=0,
    )  # fmt: skip
    rec = loop.tick()
    assert np.hypot(*rec.applied.force_N) == pytest.approx(0.8 * 3 * UN + 0.8 * UN)
    assert np.allclose(rec.request.force_N, req.force_N)


# ------------------------------------------------------------------------ the bugs fixed
def test_sim_reset_clears_external_forces():
    """Bug: a force set with ``apply_robot_force`` survived ``reset()`` (a class attribute):
    with zero currents the robot then moved 159 um in 0.1 s."""
    from ufsmm_sim.sim import SimBackend

    sim = SimBackend(robot=3)
    sim.apply_robot_force([5e-6, 0.0, 0.0])
    sim.reset()
    sim.step(0.1)
    x, y, _ = sim.robot_pose()
    assert math.hypot(x, y) < 0.1e-6
    sim.close()


def test_actuator_for_a_rig_needs_no_twin():
    """Bug: the console's rig allocator imported a constant the twin module did not define
    (ImportError on the first rig session). The actuator is built from catalog data alone;
    its Ni moment follows the rig file's fitted scale."""
    from dataclasses import replace

    from ufsmm_sim.catalog import Fitted

    robot, rig = load_robot(3), load_rig()
    a1 = Actuator.for_robot(robot, rig)
    a2 = Actuator.for_robot(robot, replace(rig, fitted=Fitted(ni_moment_scale=1.3)))
    assert a2.magnet.volume_m3 == pytest.approx(1.3 * a1.magnet.volume_m3)
    cur = a1.currents(np.zeros(3), ForceRequest(np.array([0.0, 4e-6]), 0.0))
    assert np.any(cur != 0)


def test_observation_is_what_the_controller_gets():
    obs = Observation(0.0, True, np.zeros(3), np.zeros(2))
    assert obs.parts == {}
