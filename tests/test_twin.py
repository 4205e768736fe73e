"""Twin-vs-real round trip without a rig (issue 9).

"Real" sessions are made by the twin under hidden parameters (Ni moment x1.4, friction
x0.7, coil 2 (+y) gain x0.9), camera noise on (the default camera effects), with commands
that excite them: pushes against a fixed wall at two current levels (force, saturation of
nothing: F ~ gain^2 x Ni), free pulls at two levels (drag: speed ~ force; friction: the
offset mu W' = 0.36 uN, 5-10 % of these pulls' force), diagonal pulls (two coils at once:
relative gains, unambiguous turns). The schedules are sized for the 60 nm film (see
TRAIN); friction is the weakly determined parameter (test_fit_recovers_...).

Identifiability (checked by the Jacobian's singular values): below saturation the force is
~ gain^2 x kappa(Ni), so the Ni moment trades against a common factor on all gains; the fit
holds coil 0's gain (the reference) and the hidden values leave coil 0 at 1. The Ni moment is
then seen through kappa (the Ni thickness scale changes the moment per tesla by ~1.16 for
x1.4), hence it is the least well determined value.
"""

from __future__ import annotations

import json
import math
import shutil
from collections import namedtuple

import numpy as np
import pytest

from ufsmm_sim.catalog import data_path, load_rig
from ufsmm_sim.cli import main
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.scene import ObstacleSpec, SceneSpec
from ufsmm_sim.twin import (
    Shadow,
    TwinParams,
    compare_session,
    default_tracker_factory,
    fit,
    load_rig_dict,
    load_session,
    record_synthetic_session,
    schedule_commands,
    write_fitted_rig,
)
from ufsmm_sim.twin.fit import expand_params

ROBOT = 5  # Table I robot 5: K = 0.131 / 0.196 N/m, resolution 0.81 / 1.21 uN, range 16 / 44 uN
HIDDEN = TwinParams(ni_moment_scale=1.4, coil_gain=(1.0, 1.0, 0.9, 1.0), friction_scale=0.7)
HIDDEN_SCALES = {
    "ni_moment_scale": 1.4,
    "coil_gain_1": 1.0,
    "coil_gain_2": 0.9,
    "coil_gain_3": 1.0,
    "drag_scale": 1.0,
    "friction": 0.7,
}
# Sized from the free speed v = (|F_mag| - mu W') / c (ufsmm_sim.twin.excite.free_speed_m_s):
# the 60 nm film gives c = 9.6e-3 N s/m for robot 5, so the ~1 uN pulls that once crossed
# the dish now creep at ~0.1 mm/s; below 1 A, F ~ 3 uN x I^2 and mu W' = 0.52 uN (0.36
# hidden). The wall's face stands 1.0 mm from the centre, 363 um ahead of the probe at rest:
# +y 1.5 A (0.62 mm/s default, 0.73 hidden) reaches it in ~0.5-0.6 s.
WALL_FACE_Y_M = 1.0e-3
SCENE = SceneSpec(
    obstacles=(ObstacleSpec("wall", (3e-3, 200e-6), (0.0, WALL_FACE_Y_M + 100e-6, 0.0)),)
)
TRAIN = [  # (currents +x, -x, +y, -y in A, seconds)
    ((0, 0, 0, 0), 0.15),  # at rest: the tracker's calibration frames
    ((0, 0, 1.5, 0), 0.7),  # pull +y onto the wall, push ~7 uN
    ((0, 0, 2.2, 0), 0.4),  # harder push, ~15 uN (robot 5's y range: 44 uN)
    ((0, 0, 0, 0), 0.15),  # release (static friction holds part of the deflection)
    ((0, 0, 0, 1.3), 0.3),  # pull back: 0.45 mm/s default, 0.75 hidden
    ((0, 0, 0, 0.9), 0.3),  # weak pull (0.2 / 0.3 mm/s): friction a larger share
    ((1.0, 0, 0, 0.8), 0.3),  # diagonal
    ((0, 0, 0, 1.1), 0.2),
    ((0, 1.1, 0.9, 0), 0.35),  # other diagonal
    ((0, 0, 1.8, 0), 0.6),  # push again elsewhere on the wall
]
VALIDATE = [
    ((0, 0, 0, 0), 0.15),
    ((0, 0, 1.8, 0), 0.8),
    ((0, 0, 0, 1.1), 0.4),
    ((0, 0.9, 0.7, 0), 0.3),
    ((0, 0, 1.6, 0), 0.6),
]

# every test but the last reads the recorded sessions (~30 s) and the fit (~20 s)
pytestmark = pytest.mark.slow


def _frames(schedule) -> int:
    return sum(round(d * 40.0) for _, d in schedule)


@pytest.fixture(scope="session")
def sessions(tmp_path_factory):
    """Train and validation sessions under the hidden parameters (recorded once)."""
    root = tmp_path_factory.mktemp("twinreal")
    out = {}
    for name, sched, seed in (("train", TRAIN, 1), ("validate", VALIDATE, 2)):
        record_synthetic_session(
            root / name,
            schedule_commands(sched, 40.0),
            robot=ROBOT,
            hidden=HIDDEN,
            scene=SCENE,
            seed=seed,
            tracker_factory=default_tracker_factory(),
        )
        out[name] = root / name
    out["root"] = root
    return out


@pytest.fixture(scope="session")
def fitted(sessions):
    """Fit on the train session, validate on the other; write rig_fitted.yaml."""
    base, src = load_rig_dict(None)
    # observations: the tracker's readings on the noisy frames (ground truth only if no
    # tracker is installed, and then load_session says so)
    train = [load_session(sessions["train"])]
    val = [load_session(sessions["validate"])]
    res = fit(train, base, validate=val, max_nfev=25, workers=2)
    path = sessions["root"] / "rig_fitted.yaml"
    write_fitted_rig(path, base, res, base_source=src)
    return res, path


def test_session_meta_does_not_leak_hidden_rig(sessions):
    meta = json.loads((sessions["train"] / "meta.json").read_text())
    assert meta["rig"]["file"] == "hidden-rig"
    s = load_session(sessions["train"])
    assert s.n == _frames(TRAIN)
    if default_tracker_factory() is None:
        assert s.obs_source == "truth" and s.init_pose == (0.0, 0.0, 0.0)
    else:  # the start pose comes from the tracker's first frames, within a pixel
        assert s.obs_source == "track" and "tracker" in s.init_source
        assert np.hypot(*s.init_pose[:2]) < 6.17e-6


def _y_track(schedule, params) -> np.ndarray:
    """The robot's y per frame by the overdamped law alone, for the schedule's opening run
    of +y / -y / no pulls (until its first diagonal): ``y' = +-(|F_mag| - mu W') / c``
    (:func:`~ufsmm_sim.twin.excite.free_speed_m_s` at the pose), stopped where the probe
    meets the wall (its resting deflection ignored), held by static friction at zero
    current. Independent of MuJoCo's integration and of ``compare``."""
    from ufsmm_sim.catalog import load_robot, rig_from_dict
    from ufsmm_sim.geometry import robot_shape
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.twin import apply_params
    from ufsmm_sim.twin.excite import free_speed_m_s

    base, _ = load_rig_dict(None)
    sim = SimBackend(robot=ROBOT, rig=rig_from_dict(apply_params(base, params), "y"))
    y_stop = WALL_FACE_Y_M - robot_shape(load_robot(ROBOT)).probe_front_m
    y, out = 0.0, []
    try:
        for cmd, dur in schedule:
            if cmd[0] or cmd[1]:
                break
            sign = 1.0 if cmd[2] else (-1.0 if cmd[3] else 0.0)
            for _ in range(round(dur * 40.0)):
                out.append(y)
                v = free_speed_m_s(sim, cmd, (0.0, y, 0.0)) if sign else 0.0
                y = min(y + sign * v / 40.0, y_stop)
    finally:
        sim.close()
    return np.array(out)


def test_compare_with_default_rig_shows_clear_discrepancy(sessions, tmp_path):
    r = compare_session(sessions["train"], tmp_path, rig=data_path("rig_default.yaml"))
    res = min(r["robot"]["resolution_uN"])
    fm = r["forces"]["session_vs_twin_true"]
    # hidden: +y pulls x1.4 (Ni) x0.81 (gain^2) = 1.13, others x1.4, friction x0.7. The
    # expected discrepancy: the overdamped law's y under the hidden and the default values
    # over the opening +y / -y runs; those frames alone give the RMS (over all compared
    # frames) a floor, the later diagonals add to it. (This asserted > 50 um before the
    # 60 nm film, a measurement of the older, faster robot.)
    e = np.abs(_y_track(TRAIN, HIDDEN) - _y_track(TRAIN, TwinParams())) * 1e6
    floor_um = math.sqrt(np.sum(e**2) / r["trajectory"]["frames"])
    assert floor_um > 3 * 6.17  # the schedule makes a clear (3 px) difference
    assert r["trajectory"]["position_rms_um"] > 0.8 * floor_um
    assert fm["rmse_uN"] > res
    assert not r["force_rmse_below_resolution"]
    assert fm["contact_frames"] > 20
    for f in ("report.md", "comparison.json", "trajectory.png", "forces.png", "errors.png"):
        assert (tmp_path / f).stat().st_size > 500, f
    j = json.loads((tmp_path / "comparison.json").read_text())
    assert j["rig"]["chosen_by"] == "--rig"
    if r["tracker"] is None:
        assert (
            "ground truth" in j["initial_pose"]["source"]
        )  # never a silent stand-in for the tracker
        assert "session ground truth" in j["session_trace"]
        assert any("twin-tracked trace is missing" in n for n in j["notes"])
        assert "twin_true_vs_twin_tracked" not in j["forces"]
    else:
        assert "twin_true_vs_twin_tracked" in j["forces"]
        assert "tracker" in j["initial_pose"]["source"]
    assert "Twin vs session" in (tmp_path / "report.md").read_text()


def test_fit_recovers_hidden_parameters_within_5_percent(fitted, sessions):
    """The Ni moment, the coil gains and the drag within 5 % of the hidden values; friction
    within 5 % or reported as not determined to 5 % (its 95 % interval wider than x0.95-1.05
    and a note saying so); every finite 95 % interval covers the truth.

    Friction needs the exception since the 60 nm film: the session's free frames see it only
    through mu W' / c (0.36 uN / 9.6e-3 N s/m: 0.9 um per frame per unit of log friction, so
    a 5 % change costs ~0.002 against the objective's stick-slip jitter of ~0.08), and a
    push's resting force F - mu W' cannot tell it from a 0.5 % force-scale change (fitted
    here: 0.83 for 0.7, interval 0.68-1.01)."""
    res, _ = fitted
    got = dict(zip(res.names, res.scales, strict=True))
    assert set(got) == set(HIDDEN_SCALES)
    for name, want in HIDDEN_SCALES.items():
        lo, hi = res.ci95[res.names.index(name)]
        if np.isfinite(lo) and np.isfinite(hi):
            assert lo <= want <= hi, (name, want, (lo, hi))
        if name == "friction" and max(got[name] / lo, hi / got[name]) > 1.05:
            assert any(n.startswith("friction: 95 % interval") for n in res.notes), res.notes
            continue
        assert got[name] == pytest.approx(want, rel=0.05), (name, got)
    assert np.all(np.isfinite(res.sigma)) and np.all(res.sigma > 0)
    # the global-optimum oracle: not worse than the hidden truth beyond the objective's own
    # jitter (the truth's cost is ~0.6 % of the default rig's on this session: tracker noise;
    # this asserted cost_after < 1e-3 cost_before before the 60 nm film)
    from ufsmm_sim.twin import FitProblem

    base, _ = load_rig_dict(None)
    c_truth = FitProblem([load_session(sessions["train"])], base, res.names).cost(HIDDEN)
    assert res.cost_after <= c_truth + 3 * res.cost_jitter, (res.cost_after, c_truth)
    for b, a in zip(res.validation_before, res.validation_after, strict=True):
        assert a["position_rms_um"] < 0.2 * b["position_rms_um"]
        assert a["force_rmse_uN"] < b["force_rmse_uN"]
    assert any("coil 0 is the gain reference" in n for n in res.notes)


def test_compare_with_fitted_rig_is_below_resolution(fitted, sessions, tmp_path):
    _, path = fitted
    rig = load_rig(path)  # the written file is a valid rig
    assert rig.fitted.ni_moment_scale == pytest.approx(1.4, rel=0.05)
    for name in ("train", "validate"):
        r = compare_session(  # render + track the twin once (train); validate: physics only
            sessions[name],
            tmp_path / name,
            rig=path,
            plots=name == "train",
            tracker_factory="default" if name == "train" else None,
        )
        fm = r["forces"]["session_vs_twin_true"]
        assert fm["rmse_uN"] < min(r["robot"]["resolution_uN"]), name
        assert r["force_rmse_below_resolution"]
        assert r["trajectory"]["position_rms_um"] < 3 * 6.17  # within 3 px (tracker bias)


def test_cli_compare_and_fit(sessions, tmp_path):
    v = str(sessions["validate"])
    assert main(["compare", v, "--out", str(tmp_path / "c"), "--no-tracker"]) == 0
    assert (tmp_path / "c" / "report.md").exists()
    out = tmp_path / "rig.yaml"
    rc = main(
        ["fit", v, "--params", "friction", "--out", str(out), "--max-iter", "3",
         "--workers", "1", "--report", str(tmp_path / "fit.json")]
    )  # fmt: skip
    assert rc == 0 and load_rig(out).substrate.friction < 0.4
    assert json.loads((tmp_path / "fit.json").read_text())["parameters"]["friction"]["scale"] < 1


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_malformed_and_truncated_sessions_are_config_errors(sessions, tmp_path):
    with pytest.raises(ConfigError, match="not a session"):
        load_session(tmp_path)
    s = _copy(sessions["validate"], tmp_path / "trunc")
    lines = (s / "frames.csv").read_text().splitlines()
    (s / "frames.csv").write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(ConfigError, match="truncated"):
        load_session(s)
    (s / "frames.csv").write_text("\n".join(lines[:-1] + [lines[-1][:40]]) + "\n")
    with pytest.raises(ConfigError, match="truncated row"):
        load_session(s)
    s2 = _copy(sessions["validate"], tmp_path / "badcmd")
    rows = [ln.split(",") for ln in lines]
    rows[3][3] = "nan"
    (s2 / "frames.csv").write_text("\n".join(",".join(r) for r in rows) + "\n")
    with pytest.raises(ConfigError, match="cmd_A"):
        load_session(s2)
    s3 = _copy(sessions["validate"], tmp_path / "nometa")
    meta = json.loads((s3 / "meta.json").read_text())
    del meta["robot"]
    (s3 / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="robot"):
        load_session(s3)
    assert main(["compare", str(s3), "--no-tracker"]) == 2
    assert main(["fit", str(s), "--out", str(tmp_path / "x.yaml")]) == 2
    if default_tracker_factory() is None:  # sessions have no tracker readings yet
        with pytest.raises(ConfigError, match="no tracker readings"):
            load_session(sessions["validate"], observe="track")


def test_gauge_and_bad_parameter_names_are_errors(sessions):
    s = [load_session(sessions["validate"])]
    with pytest.raises(ConfigError, match="hold one coil"):
        expand_params(["ni_moment_scale", "coil_gain"], s, ref_coil=None)
    with pytest.raises(ConfigError, match="unknown fit parameter"):
        expand_params(["gain"], s)
    names, notes = expand_params(["coil_gain"], s, ref_coil=0)  # no Ni: no gauge needed
    assert "coil_gain_0" not in names  # coil 0 is never driven in VALIDATE
    assert any("never driven" in n for n in notes)


Reading = namedtuple("Reading", "ok fx_uN fy_uN")


@pytest.mark.parametrize("hidden_rig", [True, False])
def test_shadow_reports_force_discrepancy_live(sessions, tmp_path, hidden_rig):
    """Shadow on the validation session's commands and (true) forces: with the hidden rig
    it agrees to ~0; with the default rig the discrepancy exceeds the resolution."""
    from ufsmm_sim.catalog import rig_from_dict
    from ufsmm_sim.twin import apply_params

    s = load_session(sessions["validate"], observe="truth")
    base, _ = load_rig_dict(None)
    rig = rig_from_dict(apply_params(base, HIDDEN if hidden_rig else TwinParams()), "shadow")
    sh = Shadow(s.robot, rig=rig, scene=s.scene, pose=s.init_pose)
    for i in range(s.n):
        f = s.truth_force_N[i] * 1e6
        rep = sh.update(s.cmd_A[i], Reading(True, f[0], f[1]), s.t_s[i])
    sh.close()
    summ = sh.summary()
    assert summ["frames_compared"] == s.n and rep.rmse_uN == summ["rmse_uN"]
    res = float(min(s.robot.resolution_N)) * 1e6
    if hidden_rig:
        assert summ["rmse_uN"] < 0.01 * res and summ["alarms"] == 0
    else:
        assert summ["rmse_uN"] > 0.5 * res and summ["peak_discrepancy_uN"] > 2 * res


def test_shadow_bad_input_is_config_error():
    sh = Shadow(ROBOT)
    rep = sh.update([0, 0, 0, 0], None, 1.0)
    assert rep.discrepancy_uN is None and math.isnan(rep.rmse_uN)
    with pytest.raises(ConfigError, match="backwards"):
        sh.update([0, 0, 0, 0], None, 0.5)
    with pytest.raises(ConfigError, match="bad command"):
        sh.update([0, 0, 99.0, 0], None, 1.1)
    sh.close()
