"""The pieces of ``fit`` against independent expectations: the robust loss, the segment
bootstrap against Monte Carlo, the identifiability report against an analytic null direction,
the free-motion scale invariance stage B rests on, segmentation, the excitation policy, and
the replays giving the same numbers inline, on a process pool and on Ray (slow: a Ray start).

The end-to-end claims (random hidden draws, interval coverage, the issue's local minimum,
held-out RMSE, rig sessions) are in tests/test_fit_draws.py and tests/test_session_rig.py.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ufsmm_sim.twin.excite import ExcitationPolicy, Hold, Pull, Push
from ufsmm_sim.twin.fit import (
    FitProblem,
    bootstrap_steps,
    expand_params,
    identifiability,
    profile_direction,
    robust,
    robust_slope,
)
from ufsmm_sim.twin.params import PRIOR, TwinParams, draw_params, params_from_vector
from ufsmm_sim.twin.replay import load_rig_dict, load_session, replay_segments, split_segments

ROBOT = 6


# ---------------------------------------------------------------------------- robust loss
def test_pseudo_residuals_square_to_the_soft_l1_loss():
    f = 3.0
    r = np.array([-50.0, -3.0, -0.1, 0.0, 1e-6, 0.5, 3.0, 40.0])
    rho = 2 * f**2 * (np.sqrt(1 + (r / f) ** 2) - 1)  # scipy's soft_l1, scaled by f^2
    assert np.allclose(robust(r, f) ** 2, rho, rtol=1e-12, atol=1e-15)
    assert np.all(np.sign(robust(r, f)) == np.sign(r))
    assert robust(r, None) is r
    d = 1e-6
    num = (robust(r + d, f) - robust(r - d, f)) / (2 * d)
    assert np.allclose(robust_slope(robust(r, f), f), num, rtol=1e-5)


# ------------------------------------------------------------------------------ bootstrap
def _clustered_problem(rng, n_clusters=24, per=20, u_sd=1.0, e_sd=0.1):
    """y = a + b x + u_cluster + e: a regression whose residuals share a random offset
    within each cluster (as a push shares its static-friction offset)."""
    x = rng.uniform(-1, 1, (n_clusters, per))
    u = rng.normal(0, u_sd, (n_clusters, 1))
    y = 1.0 + 2.0 * x + u + rng.normal(0, e_sd, x.shape)
    return x, y


def test_segment_bootstrap_matches_the_monte_carlo_spread_iid_does_not():
    rng = np.random.default_rng(0)
    est, boot_sd, iid_sd = [], [], []
    for _ in range(60):
        x, y = _clustered_problem(rng)
        J = [np.column_stack([np.ones_like(xi), xi]) for xi in x]
        beta = np.linalg.lstsq(np.concatenate(J), y.ravel(), rcond=None)[0]
        r = [Ji @ beta - yi for Ji, yi in zip(J, y, strict=True)]
        steps, full = bootstrap_steps(J, r, ["all"] * len(J), n_boot=400, seed=1)
        assert np.allclose(full, 0, atol=1e-10)  # the estimate is already the optimum
        est.append(beta[0])
        boot_sd.append(steps[:, 0].std())
        Ja, ra = np.concatenate(J), np.concatenate(r)
        s2 = ra @ ra / (len(ra) - 2)
        iid_sd.append(math.sqrt(s2 * np.linalg.inv(Ja.T @ Ja)[0, 0]))
    mc = np.std(est)  # the true sampling spread of the intercept, ~ u_sd / sqrt(24) = 0.20
    assert mc == pytest.approx(1 / math.sqrt(24), rel=0.25)
    assert np.median(boot_sd) == pytest.approx(mc, rel=0.25)
    assert np.median(iid_sd) < 0.3 * mc  # what the Gauss-Newton covariance alone reports


def test_profile_direction_follows_a_narrow_valley_to_the_least_squares_optimum():
    """Linear residuals r0 + J x with a valley like friction's (parameter 2 trades against
    a small change of parameters 0 and 1): the least-squares optimum over parameter 2 with
    the others re-fitted lies on the line through the others' optimum along
    ``profile_direction``, and a change of parameter 2 alone (the others held) is worse."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(60, 3))
        A[:, 2] = 0.03 * (A[:, 0] - A[:, 1]) + 1e-3 * rng.normal(size=60)  # nearly collinear
        r0 = rng.normal(size=60)
        x_opt = -np.linalg.lstsq(A, r0, rcond=None)[0]
        d = profile_direction(A, 2)
        assert d[2] == 1.0
        # others re-fitted at parameter 2 = 0, then along d: reaches x_opt exactly
        x0 = np.zeros(3)
        x0[:2] = -np.linalg.lstsq(A[:, :2], r0, rcond=None)[0]
        t = x_opt[2]
        assert np.allclose(x0 + t * d, x_opt, atol=1e-8)
        # moving parameter 2 alone from x0 to its optimum (the others held) costs more:
        # the valley is what a one-parameter scan cannot follow
        c_opt = 0.5 * float(np.sum((r0 + A @ x_opt) ** 2))
        c_alone = 0.5 * float(np.sum((r0 + A @ (x0 + t * np.array([0.0, 0.0, 1.0]))) ** 2))
        assert c_alone > c_opt + 1e-3


# ------------------------------------------------------------------------- identifiability
def test_identifiability_finds_the_gain_moment_gauge_and_names_the_tie_breakers():
    """Below saturation log F = log Ni + 2 log g_k: a common factor on every gain trades
    against the Ni moment, the null direction (2, -1, -1, -1, -1) / sqrt(8)."""
    rng = np.random.default_rng(2)
    names = ["ni_moment_scale", "coil_gain_0", "coil_gain_1", "coil_gain_2", "coil_gain_3"]
    rows = []
    for k in range(4):
        for _ in range(30):
            row = np.zeros(5)
            row[0], row[1 + k] = 1.0, 2.0
            rows.append(row * rng.uniform(5, 20))  # force / resolution per unit log
    J = np.array(rows)
    r = rng.normal(0, 0.2, len(J))
    rep = identifiability(J, r, names)
    assert rep["rank"] == 4 and len(rep["degenerate"]) == 1
    d = rep["degenerate"][0]
    assert d["known_as"] == "common coil gain vs Ni moment"
    assert "Hall-probe" in d["separate_by"] and "saturat" in d["separate_by"]
    v = np.array([d["combination"].get(n, 0.0) for n in names])
    want = np.array([2.0, -1, -1, -1, -1])
    assert abs(v @ want) / (np.linalg.norm(v) * np.linalg.norm(want)) > 0.999
    # holding one gain (the reference coil) removes the gauge
    assert identifiability(J[:, [0, 2, 3, 4]], r, [names[i] for i in (0, 2, 3, 4)])["rank"] == 4


def test_identifiability_free_motion_only_leaves_the_force_scale_open():
    """Without pushes only (F_mag - mu W) / c is seen: Ni, drag and friction scale together."""
    names = ["ni_moment_scale", "drag_scale", "friction"]
    rng = np.random.default_rng(3)
    # speed residual per unit log: +F/c for Ni, -v for drag, -mu W / c for friction
    J = np.array([[a, -(a - b), -b] for a, b in rng.uniform([5, 0.5], [9, 1.5], (200, 2))])
    rep = identifiability(J, rng.normal(0, 0.1, 200), names)
    assert [d["known_as"] for d in rep["degenerate"]] == [
        "force scale (Ni moment, drag, friction together)"
    ]
    assert "push" in rep["degenerate"][0]["separate_by"]


# ---------------------------------------------------------------------------- the twin
def test_free_speed_predicts_the_twins_travel():
    """:func:`~ufsmm_sim.twin.excite.free_speed_m_s` (the overdamped law every schedule
    here is sized with) against the twin: random coil, current 0.8-2.5 A, start within
    1 mm of the centre, robot turned along the pull (no turn to make); the travel over
    0.3 s is the mean of the law's speed at both ends times 0.3 s, within 2 %."""
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.twin.excite import free_speed_m_s

    rng = np.random.default_rng(11)
    sim = SimBackend(robot=ROBOT)
    probe = SimBackend(robot=ROBOT)
    try:
        for _ in range(5):
            k = int(rng.integers(4))
            cmd = np.zeros(4)
            cmd[k] = rng.uniform(0.8, 2.5)
            ax = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]][k], float)
            pose = (*rng.uniform(-1e-3, 1e-3, 2), math.atan2(ax[1], ax[0]) - math.pi / 2)
            sim.reset(pose=pose)
            sim.set_currents(cmd)
            sim.step(round(0.3 / sim.timestep_s) * sim.timestep_s)
            x, y, _ = sim.robot_pose()
            travel = math.hypot(x - pose[0], y - pose[1])
            v0 = free_speed_m_s(probe, cmd, pose)
            v1 = free_speed_m_s(probe, cmd, (x, y, pose[2]))
            assert travel == pytest.approx(0.5 * (v0 + v1) * 0.3, rel=0.02), (cmd, pose)
    finally:
        sim.close()
        probe.close()


@pytest.fixture(scope="module")
def free_session(tmp_path_factory):
    """A short truth-observed session: rest, two free pulls at two levels, a push on the
    wall of the identification scene (robot 6).

    Sized from the free speed ``(|F_mag| - mu W') / c`` under the hidden values
    (:func:`~ufsmm_sim.twin.excite.free_speed_m_s`; film drag c = 1.16e-2 N s/m at drag
    x1.2, mu W' = 0.74 uN): -y 2.0 A ~0.9 mm/s x 0.3 s = ~270 um, -y 1.5 A 0.46 mm/s x
    0.3 s = 138 um (both well past the 50 um the invariance test needs; at 12 frames each
    and these speeds a 5 % force error moves the robot 0.1-0.2 px per frame). The probe
    then stands ~690 um from the wall and +y 2.0 A (0.95 mm/s) reaches it after ~0.72 s
    (29 frames): the push's first 24-frame segment ends ~5 frames short of the wall (free,
    not pressed on it). The push lasts 1.5 s = 60 frames: its last segment (11 frames)
    starts ~0.5 s into contact and the replay relaxes from the observed deflection over
    3 spring-drag time constants c / Ky (86 ms at the test's x1.6 drag); the resting force,
    ~12 uN (half of robot 6's 25 uN y range; x1.6: ~20 uN, inside it), is read settled."""
    from ufsmm_sim.twin import record_synthetic_session, schedule_commands
    from ufsmm_sim.twin.excite import identification_scene

    path = tmp_path_factory.mktemp("fitunit") / "s"
    sched = [((0, 0, 0, 0), 0.1), ((0, 0, 0, 2.0), 0.3), ((0, 0, 0, 1.5), 0.3),
             ((0, 0, 2.0, 0), 1.5)]  # fmt: skip
    record_synthetic_session(
        path,
        schedule_commands(sched, 40.0),
        robot=ROBOT,
        scene=identification_scene(),
        pose=(0.0, 0.55e-3, 0.0),
        store_frames=False,
        hidden=TwinParams(ni_moment_scale=0.9, drag_scale=1.2),
    )
    return load_session(path, observe="truth")


def test_free_motion_is_invariant_under_the_common_force_scale(free_session):
    """Overdamped motion: v = (F_mag - mu W) / c does not change when F_mag (Ni), c (drag)
    and mu (friction) scale together; a push (the spring as force sensor) does. This is why
    stage B scans that one direction on the contact segments."""
    base, _ = load_rig_dict(None)
    segs, _ = split_segments(free_session)
    free = [g for g in segs if g.kind == "free" and g.coils]
    push = [g for g in segs if g.kind == "contact"]
    assert free and push
    out = {}
    for s in (1.0, 1.6):
        p = TwinParams(ni_moment_scale=s, drag_scale=s, friction_scale=s)
        out[s] = replay_segments(free_session, base, p, free + push)
    for k, sg in enumerate(free):
        a, b = out[1.0][k][0], out[1.6][k][0]
        travel = np.hypot(*(a[-1, :2] - free_session.obs_pose[sg.start, :2]))
        assert travel > 50e-6
        # same path to 2 % of the distance travelled (probe drag and inertia break it weakly)
        assert np.max(np.hypot(*(a[:, :2] - b[:, :2]).T)) < 0.02 * travel
    f1 = np.abs(out[1.0][-1][1][-1, 1])
    f16 = np.abs(out[1.6][-1][1][-1, 1])
    assert f16 == pytest.approx(1.6 * f1, rel=0.1)  # the resting push force scales with s


def test_segments_cut_at_command_changes_and_restart_on_observations(free_session):
    segs, notes = split_segments(free_session, max_frames=8)
    assert segs[0].start == 0 and not segs[0].restart and not notes
    assert all(g.restart for g in segs[1:])
    assert all(a.stop == b.start for a, b in zip(segs, segs[1:], strict=False))
    assert segs[-1].stop == free_session.n - 1
    changes = {i for i in range(1, free_session.n)
               if not np.array_equal(free_session.cmd_A[i], free_session.cmd_A[i - 1])}  # fmt: skip
    assert changes <= {g.start for g in segs}
    assert max(g.stop - g.start for g in segs) <= 8 + 3
    assert {g.kind for g in segs} == {"free", "contact"}
    # movable parts: their mid-session poses are not observed, so no restarts
    from ufsmm_sim.scene import PartSpec, SceneSpec

    part = PartSpec("p", "square", (150e-6,), (2e-3, 2e-3, 0.0))
    with_part = dataclasses.replace(free_session, scene=SceneSpec(parts=(part,)))
    segs2, notes2 = split_segments(with_part)
    assert len(segs2) == 1 and not segs2[0].restart and "movable parts" in notes2[0]


def _blocks_on(session, pool):
    base, _ = load_rig_dict(None)
    names, _ = expand_params(["drag_scale", "friction"], [session])
    xs = [np.zeros(2), np.log([1.2, 0.8])]
    return FitProblem([session], base, names, pool=pool).blocks(xs)


def _identical(a, b):
    pairs = [(ra, rb) for xa, xb in zip(a, b, strict=True) for ra, rb in zip(xa, xb, strict=True)]
    return len(pairs) > 0 and all(np.array_equal(ra, rb) for ra, rb in pairs)


def test_replays_agree_inline_and_on_a_process_pool(free_session):
    from ufsmm_sim.parallel import TaskPool

    ref = _blocks_on(free_session, None)
    with TaskPool(workers=2) as pool:
        # bit-identical: a replay is a pure function of its inputs
        assert _identical(ref, _blocks_on(free_session, pool))


@pytest.mark.slow
def test_replays_agree_on_ray(free_session):
    pytest.importorskip("ray", reason="the Ray path needs the 'ray' package (ufsmm-sim[ray])")
    from ufsmm_sim.parallel import TaskPool

    with TaskPool(workers=2, ray_address="local") as pool:
        assert pool.kind == "ray"
        assert _identical(_blocks_on(free_session, None), _blocks_on(free_session, pool))


def _free_motion_cost_gain(session, base, p, q) -> float:
    """Expected rise of the objective from parameters ``q`` to ``p`` from the free frames
    alone, by the overdamped law: each frame of a free segment moves the robot
    ``v dt`` with ``v = (|F_mag| - mu W') / c`` (:func:`~ufsmm_sim.twin.excite.free_speed_m_s`
    at the observed pose), so a frame's displacement residual is ``(v_p - v_q) dt`` over
    the fit's one-pixel scale, and the cost rises by half the sum of their squares. Contact
    segments (which add more) are left out: a lower estimate, independent of the replay."""
    from ufsmm_sim.catalog import rig_from_dict
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.twin import apply_params
    from ufsmm_sim.twin.excite import free_speed_m_s
    from ufsmm_sim.twin.fit import Weights

    segs, _ = split_segments(session)
    sims = [SimBackend(robot=session.robot, rig=rig_from_dict(apply_params(base, r), "r"))
            for r in (p, q)]  # fmt: skip
    dt = float(np.median(np.diff(session.t_s)))
    total = 0.0
    try:
        for g in segs:
            if g.kind != "free" or not g.coils:
                continue
            for i in range(g.start, g.stop):
                cmd, pose = session.cmd_A[i], session.obs_pose[i]
                dv = free_speed_m_s(sims[0], cmd, pose) - free_speed_m_s(sims[1], cmd, pose)
                total += 0.5 * (dv * dt / Weights().pos_sigma_m) ** 2
    finally:
        for sm in sims:
            sm.close()
    return total


def test_cost_of_the_truth_is_the_oracle_on_truth_observations(free_session):
    """Observations from the twin itself (ground truth): the hidden parameters reproduce
    them to the restart's rounding, and the objective is larger anywhere else, by at least
    half of what the overdamped law predicts from the free frames alone.

    (Until the 60 nm film gap this asserted a rise of 1.0 for each case. At 8.3-9.6e-3 N s/m
    of drag a 20 % friction change, 0.15 uN, moves the robot 0.32 um = 0.05 px per frame:
    ~0.07 of cost over this session's ~50 free frames; a fixed margin measured the old
    physics, the prediction does not.)"""
    base, _ = load_rig_dict(None)
    names, _ = expand_params(["ni_moment_scale", "drag_scale", "friction"], [free_session])
    prob = FitProblem([free_session], base, names)
    truth = TwinParams(ni_moment_scale=0.9, drag_scale=1.2)
    c_truth = prob.cost(truth)
    assert c_truth < 0.5
    for p in (TwinParams(), TwinParams(ni_moment_scale=0.95, drag_scale=1.2),
              TwinParams(ni_moment_scale=0.9, drag_scale=1.2, friction_scale=1.2)):  # fmt: skip
        want = _free_motion_cost_gain(free_session, base, p, truth)
        assert want > 5 * c_truth  # the design separates p from the truth's own rounding
        got = prob.cost(p) - c_truth
        assert got > 0.5 * want, (p, got, want)


# ------------------------------------------------------------------------- parameters
def test_prior_draws_stay_inside_the_documented_ranges():
    rng = np.random.default_rng(4)
    for _ in range(200):
        p = draw_params(rng, ref_coil=0)
        assert p.coil_gain[0] == 1.0
        assert PRIOR["ni_moment_scale"][0] <= p.ni_moment_scale <= PRIOR["ni_moment_scale"][1]
        assert PRIOR["drag_scale"][0] <= p.drag_scale <= PRIOR["drag_scale"][1]
        assert PRIOR["friction"][0] <= p.friction_scale <= PRIOR["friction"][1]
        assert all(PRIOR["coil_gain"][0] <= g <= PRIOR["coil_gain"][1] for g in p.coil_gain[1:])
    names = ["ni_moment_scale", "coil_gain_2", "drag_scale", "friction"]
    q = params_from_vector(names, [1.1, 0.9, 1.3, 0.7])
    assert [q.scale_of(n) for n in names] == [1.1, 0.9, 1.3, 0.7]


# ---------------------------------------------------------------------- excitation policy
def _reading(x=0.0, y=0.0, f=0.0, ok=True):
    return SimpleNamespace(ok=ok, x_m=x, y_m=y, fx_uN=0.0, fy_uN=f)


def test_excitation_policy_holds_pulls_to_a_travel_and_pushes_until_contact():
    plan = [Hold((0, 0, 0, 0), 0.05), Pull((0, 0, 0, 1.0), 1.0, 100e-6),
            Push((0, 0, 1.0, 0), 0.05, 1.0)]  # fmt: skip
    pol = ExcitationPolicy(plan, contact_N=2e-6)
    t = 0.0
    assert pol(t, _reading()) == (0, 0, 0, 0)
    t += 0.025
    assert pol(t, _reading()) == (0, 0, 0, 0)
    t += 0.025  # hold done: the pull starts here
    assert pol(t, _reading()) == (0, 0, 0, 1.0)
    t += 0.025
    assert pol(t, _reading(y=-60e-6)) == (0, 0, 0, 1.0)
    t += 0.025
    assert pol(t, _reading(y=-110e-6)) == (0, 0, 1.0, 0)  # travelled 110 um: push now
    t += 0.025
    assert pol(t, _reading(y=-50e-6, f=1.0)) == (0, 0, 1.0, 0)  # 1 uN: not contact yet
    t += 0.025
    assert pol(t, _reading(y=-40e-6, f=3.0)) == (0, 0, 1.0, 0)  # contact at this frame
    t += 0.025
    assert pol(t, _reading(y=-40e-6, f=3.0)) == (0, 0, 1.0, 0)
    t += 0.025
    assert pol(t, _reading(y=-40e-6, f=3.0)) is None  # held 0.05 s after contact: done


@pytest.mark.parametrize(
    "f_uN, gain", [(2.0, math.sqrt(8.7 / 2.7)), (4.5, math.sqrt(8.7 / 5.2)), (40.0, 0.6)]
)
def test_excitation_adapts_later_currents_to_the_first_push(f_uN, gain):
    """The spring reads F_mag - mu W and F_mag ~ I^2: gain^2 = (target + f0) / (F + f0),
    f0 = 0.7 uN, clipped to 0.6-2 and to the coil limit."""
    plan = [Push((0, 0, 0.8, 0), 0.05, 1.0), Hold((0, 0, 1.1, 0), 0.1), Hold((0, 0, 2.0, 0), 0.1)]
    pol = ExcitationPolicy(plan, contact_N=1e-6, target_N=8e-6, max_A=3.0)
    t = 0.0
    for _ in range(2):  # contact at t = 0, held until t = 0.05 s
        assert pol(t, _reading(f=f_uN)) == (0, 0, 0.8, 0)
        t += 0.025
    got = pol(t, _reading(f=f_uN))
    assert pol.gain == pytest.approx(gain)
    assert got == pytest.approx((0, 0, 1.1 * gain, 0))
    for _ in range(4):
        t += 0.025
        got = pol(t, _reading(f=f_uN))
    assert got == pytest.approx((0, 0, min(3.0, 2.0 * gain), 0))  # never above max_A


def test_excitation_gives_a_robot_that_never_touched_the_largest_gain():
    plan = [Push((0, 0, 0.8, 0), 0.05, 0.1), Hold((0, 0, 1.0, 0), 0.1)]
    pol = ExcitationPolicy(plan, contact_N=1e-6, target_N=8e-6, max_A=3.0)
    for k in range(4):  # 0.5 uN, below the contact threshold, until the push times out
        got = pol(k * 0.025, _reading(f=0.5))
    assert got == (0, 0, 0.8, 0)
    assert pol(0.1, _reading(f=0.5)) == pytest.approx((0, 0, 2.0, 0)) and pol.gain == 2.0
