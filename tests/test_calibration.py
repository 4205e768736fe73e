"""Stiffness calibration (ufsmm_sim.calibration, ``ufsmm-sim calibrate``).

Ground truth comes from :func:`synthetic_push` (known K, contact point, knee, and the true
segment of every point) and from Table I of Guix et al. (models/robots.yaml).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ufsmm_sim import calibration as cal
from ufsmm_sim import cli
from ufsmm_sim.catalog import load_robot
from ufsmm_sim.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CATALOG = yaml.safe_load((ROOT / "models" / "robots.yaml").read_text())
ROBOTS = CATALOG["robots"]
FIXTURE = ROOT / "tests" / "data" / "calibration" / "robot7_three_days.csv"
TABLE_I = [(n, a) for n in sorted(ROBOTS) for a in ("x", "y")]
NOISE_UN = 0.05  # FT-S1000 force resolution order (0.05 uN); 1 sigma per reading


def _push_csv(tmp_path: Path, pushes: dict[str, cal.SyntheticPush], name="p.csv") -> Path:
    axes, d, f = [], [], []
    for a, p in pushes.items():
        axes += [a] * p.force_N.size
        d += list(p.displacement_m)
        f += list(p.force_N)
    path = tmp_path / name
    path.write_text(cal.probe_csv_from_arrays(axes, d, f))
    return path


def _counts(fit: cal.AxisFit) -> tuple[int, int, int]:
    return fit.count(cal.PRE_CONTACT), fit.fit.n_used, fit.count(cal.POST_KNEE)


# ------------------------------------------------------------------ fit against ground truth


@pytest.mark.parametrize(("robot", "axis"), TABLE_I)
def test_table1_stiffness_recovered_from_noisy_push(robot, axis):
    """Each Table I stiffness, pushed with 0.05 uN noise, a 30 um approach and a hard stop at
    the Table I range (frame 20x stiffer), is recovered within 2 %.

    Expected statistical error: sigma / (K L) sqrt(12 / n) with L = range / K, n = 60, i.e.
    at worst 0.05 / 4 uN x 0.45 = 0.56 % (robot 3, x), so 2 % is > 3.5 sigma. Excluded counts
    equal the generator's truth within one point per boundary: the first contact point's force
    is K x step / 2 (0.03-0.9 uN), within noise of zero for the soft robots, so it may be
    called pre-contact (or the last pre-contact point contact); the segmenter relabels by the
    crossing of the fitted lines, which fixes most such cases (a sweep over 420 fresh seeds:
    410 exact, 10 off by one, none by two). The first post-knee point is (20 - 1) x K x step/2
    above the contact line, far above noise (420/420 exact in that sweep), so +/- 1 is loose.
    The range (K x knee deflection) is within one step (1/60 of the range) + 2 %.
    """
    k = ROBOTS[robot][f"k{axis}_N_per_m"]
    rng_uN = ROBOTS[robot][f"range_{axis}_uN"]
    for seed in range(3):
        p = cal.synthetic_push(k, rng_uN, NOISE_UN, 30.0, n_contact=60, seed=100 * robot + seed)
        data = cal.parse_probe_csv(
            cal.probe_csv_from_arrays(axis, p.displacement_m, p.force_N), "synthetic.csv", (axis,)
        )
        fit = cal.calibrate(data).axes[axis]
        assert fit.k_N_per_m == pytest.approx(k, rel=0.02)
        n_pre, n_used, n_post = _counts(fit)
        truth = p.counts
        assert abs(n_pre - truth["pre_contact"]) <= 1
        assert abs(n_post - truth["post_knee"]) <= 1
        assert n_pre + n_used + n_post == p.force_N.size
        assert fit.range_source == "knee"
        assert fit.range_N * 1e6 == pytest.approx(rng_uN, rel=1 / 60 + 0.02)
        assert fit.fit.r2 > 0.99
        # Residual RMS: the generator's noise (n = 60, so within about +/- 30 %).
        assert 0.6 * NOISE_UN < fit.fit.rms_N * 1e6 < 1.4 * NOISE_UN


def test_ci95_covers_true_stiffness_about_95_percent():
    """The 95 % interval (t on the slope SE) covers the true K in >= 85 % of 42 independent
    noisy pushes (binomial at p = 0.95: expected 39.9, P(< 36) ~ 1 %; a sweep of 840 pushes
    gave 95.4 % coverage, z-scores with std 1.03)."""
    hits, total = 0, 0
    for case, (robot, axis) in enumerate(TABLE_I):
        k = ROBOTS[robot][f"k{axis}_N_per_m"]
        for seed in range(3):
            p = cal.synthetic_push(
                k,
                ROBOTS[robot][f"range_{axis}_uN"],
                NOISE_UN,
                30.0,
                n_contact=60,
                seed=7000 + 10 * case + seed,
            )
            text = cal.probe_csv_from_arrays(axis, p.displacement_m, p.force_N)
            data = cal.parse_probe_csv(text, axes=(axis,))
            lo, hi = cal.calibrate(data).axes[axis].fit.ci95_N_per_m
            hits += lo <= k <= hi
            total += 1
    assert hits / total >= 0.85


def test_noise_free_push_is_segmented_exactly():
    """Without noise the segments are straight lines: K exact to rounding (CSV writes 6
    significant digits) and every point in its true segment."""
    p = cal.synthetic_push(0.2, 10.0, 0.0, 25.0, n_contact=30, n_post_knee=4, seed=0)
    seg = cal.segment_push(p.displacement_m, p.force_N)
    np.testing.assert_array_equal(seg.labels, p.labels)
    assert seg.model == "pre+contact+post"
    assert seg.contact_m == pytest.approx(p.contact_m, abs=1e-9)
    assert seg.knee_m == pytest.approx(p.knee_m, abs=1e-9)
    fit = cal.pooled_slope_fit([(p.displacement_m[p.labels == 1], p.force_N[p.labels == 1])])
    assert fit.k_N_per_m == pytest.approx(0.2, rel=1e-9)


def test_pure_contact_push_excludes_nothing():
    """A push that starts in contact and stops before the frame: no pre/post segment (BIC
    rejects splitting noise), range comes from the model limit."""
    p = cal.synthetic_push(0.131, 16.0, NOISE_UN, 0.0, n_contact=40, n_post_knee=0, seed=3)
    data = cal.parse_probe_csv(
        cal.probe_csv_from_arrays("x", p.displacement_m, p.force_N), axes="x"
    )
    fit = cal.calibrate(data, deflection_limit_m={"x": 120e-6}).axes["x"]
    assert _counts(fit) == (0, 40, 0)
    assert fit.range_source == "model"
    # Model range = fitted K x deflection limit.
    assert fit.range_N == pytest.approx(fit.k_N_per_m * 120e-6, rel=1e-12)
    no_limit = cal.calibrate(data).axes["x"]
    assert no_limit.range_source == "none" and no_limit.range_N is None


def test_push_starting_in_contact_with_knee_is_not_read_as_approach():
    """Contact from the first reading, then the hard stop: 'pre-contact + contact' (the
    contact line as the approach, the knee as contact) fits as well by least squares; the
    flatness test must reject it. K within 2 %, the 5 knee points excluded, at most the first
    2 contact points (force 0.025-0.075 uN, within noise of 0) called pre-contact."""
    for seed in range(10):
        p = cal.synthetic_push(0.2, 10.0, NOISE_UN, 0.0, n_contact=40, seed=seed)
        seg = cal.segment_push(p.displacement_m, p.force_N)
        assert np.sum(seg.labels == cal.POST_KNEE) == 5
        assert np.sum(seg.labels == cal.PRE_CONTACT) <= 2
        m = seg.labels == cal.CONTACT
        fit = cal.pooled_slope_fit([(p.displacement_m[m], p.force_N[m])])
        assert fit.k_N_per_m == pytest.approx(0.2, rel=0.02)


def test_several_pushes_with_offsets_share_one_slope(tmp_path):
    """Three pushes of one axis starting at different positions and with a +0.5 uN tare
    offset: pooled within-push regression recovers K within 1 % (3 x 40 contact points,
    expected error ~0.3 %), and each push's range is measured from its own contact point."""
    k, r = 0.369, 60.0
    rows = []
    for i in range(3):
        p = cal.synthetic_push(k, r, NOISE_UN, 20.0 + 15 * i, start_um=40.0 * i, seed=10 + i)
        rows.append(p)
    d = np.concatenate([p.displacement_m for p in rows])
    f = np.concatenate([p.force_N for p in rows]) + 0.5e-6
    data = cal.parse_probe_csv(cal.probe_csv_from_arrays("y", d, f), axes=("y",))
    fit = cal.calibrate(data).axes["y"]
    assert len(fit.pushes) == 3
    assert fit.k_N_per_m == pytest.approx(k, rel=0.01)
    assert fit.range_N * 1e6 == pytest.approx(r, rel=0.03)
    assert fit.fit.dof == fit.fit.n_used - 3 - 1


# ------------------------------------------------------------------ derived figures


@pytest.mark.parametrize(("robot", "axis"), TABLE_I)
def test_table1_resolution_from_table1_stiffness(robot, axis):
    """Resolution = K x 6.17 um (one pixel). Table I prints K to 0.001 N/m and the resolution
    to 0.01 uN and rounds inconsistently, so the honest tolerance is half a unit of each:
    0.005 uN + 0.0005 N/m x 6.17 um = 0.0081 uN."""
    k = ROBOTS[robot][f"k{axis}_N_per_m"]
    published = ROBOTS[robot][f"res_{axis}_uN"]
    res_uN = cal.resolution_N(k, 6.17e-6) * 1e6
    assert abs(res_uN - published) <= 0.005 + 0.0005 * 6.17


def test_multi_session_drift_matches_independent_std(tmp_path):
    """Eight daily sessions (the paper's 8 days) of one y push each, K scaled per day. The
    drift statistic must equal std(K_day, ddof=1) x 6.17 um where K_day is computed here
    independently with numpy.polyfit on the generator's true contact points. Low noise
    (0.005 uN) makes the segmentation exact, so the two agree to rounding of the CSV."""
    scales = [0.99, 1.01, 1.0, 0.985, 1.015, 1.005, 0.995, 1.0]
    axes, d, f, sess, k_indep = [], [], [], [], []
    for day, s in enumerate(scales):
        p = cal.synthetic_push(0.186 * s, 31.0, 0.005, 20.0, seed=day)
        m = p.labels == cal.CONTACT
        k_indep.append(np.polyfit(p.displacement_m[m], p.force_N[m], 1)[0])
        axes += ["y"] * p.force_N.size
        d += list(p.displacement_m)
        f += list(p.force_N)
        sess += [f"day{day + 1}"] * p.force_N.size
    data = cal.parse_probe_csv(cal.probe_csv_from_arrays(axes, d, f, session=sess), axes="y")
    fit = cal.calibrate(data).axes["y"]
    s = fit.sessions
    assert s is not None and len(s.names) == 8
    np.testing.assert_allclose(s.k_N_per_m, k_indep, rtol=1e-5)
    expected_std = float(np.std(k_indep, ddof=1))
    assert s.std_N_per_m == pytest.approx(expected_std, rel=1e-3)
    assert s.drift_N_per_px == pytest.approx(expected_std * 6.17e-6, rel=1e-3)
    assert s.mean_N_per_m == pytest.approx(np.mean(k_indep), rel=1e-5)
    # The paper's bound: ~1 % day-to-day drift of a 0.19 N/m spring is 0.012 uN per pixel,
    # well under 0.08 uN.
    assert s.drift_N_per_px * 1e6 < 0.08


def test_fixture_three_days_robot7():
    """The committed fixture (robot 7, three days at K x 0.985/1.000/1.015, header of the
    file): mean K within 1 % of Table I, the day-to-day std near 0.015 x K (sample std of
    three scales is exactly 0.015 K; noise adds ~0.5 %), 3 + 3 points excluded per push."""
    res = cal.calibrate(cal.read_probe_csv(FIXTURE))
    for a, k in (("x", 0.087), ("y", 0.171)):
        fit = res.axes[a]
        assert fit.sessions.mean_N_per_m == pytest.approx(k, rel=0.01)
        assert fit.sessions.std_N_per_m == pytest.approx(0.015 * k, rel=0.5)
        assert fit.count(cal.PRE_CONTACT) == pytest.approx(9, abs=3)
        assert fit.count(cal.POST_KNEE) == 9
    assert res.summary()["excluded_points"] == pytest.approx(36, abs=6)


# ------------------------------------------------------------------ input validation


def _bad(tmp_path: Path, text: str, name="bad.csv", **kw) -> str:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        cal.calibrate(cal.read_probe_csv(path, **kw))
    return str(exc.value)


GOOD_ROWS = "".join(f"x,{i * 2.0},{0.1 * i * 2.0}\n" for i in range(8)) + "".join(
    f"y,{i * 2.0},{0.2 * i * 2.0}\n" for i in range(8)
)


@pytest.mark.parametrize(
    ("text", "line", "problem"),
    [
        ("", 1, "empty file"),
        ("# only a comment\n\n", 1, "empty file"),
        ("axis,displacement_um,force_uN\n", 1, "no data rows"),
        ("axis,displacement_um,force_uN,temp_C\nx,1,1,20\n", 1, "unknown column 'temp_C'"),
        ("axis,force_uN\nx,1\n", 1, "missing required column 'displacement_um'"),
        ("axis,axis,displacement_um,force_uN\n", 1, "duplicate column"),
        ("axis,displacement_um,force_uN\n" + GOOD_ROWS + "x,abc,1\n", 18, "not a number"),
        ("axis,displacement_um,force_uN\nx,1,1\nx,2,nan\n", 3, "not a finite number"),
        ("axis,displacement_um,force_uN\nx,1,1\nz,2,1\n", 3, "'z' is not x or y"),
        ("axis,displacement_um,force_uN\nx,1,1\nx,2\n", 3, "2 fields"),
        ("axis,displacement_um,force_uN,session\nx,1,1,\n", 2, "session: empty"),
        (
            "axis,displacement_um,force_uN\n" + "".join(f"x,{i},{0.1 * i}\n" for i in range(8)),
            2,
            "no rows for axis 'y'",
        ),
        (
            "axis,displacement_um,force_uN\n" + GOOD_ROWS + "x,0,0\nx,1,0.1\nx,2,0.2\n",
            18,
            "has 3 points",
        ),
    ],
)
def test_bad_input_names_file_line_and_problem(tmp_path, text, line, problem):
    """Every malformed file raises ConfigError '<file>:<line>: <problem>'."""
    msg = _bad(tmp_path, text)
    assert f"bad.csv:{line}" in msg
    assert problem in msg


def test_too_few_contact_points(tmp_path):
    """A push of 4 readings cannot hold the 5 contact points a fit needs: ConfigError naming
    the push's first line."""
    rows = (
        "axis,displacement_um,force_uN\n"
        + GOOD_ROWS
        + "".join(f"y,{i},{0.2 * i}\n" for i in range(4))
    )
    msg = _bad(tmp_path, rows)
    assert "bad.csv:18:" in msg and "has 4 points" in msg and "at least 5" in msg


def test_no_contact_slope(tmp_path):
    """Readings that never rise above noise (the probe never touched): the fitted slope is not
    significantly positive (its 95 % interval includes 0), so there is no stiffness to report;
    the error names the lines of the axis."""
    flat = "".join(f"x,{i},{0.01 * ((i * 7) % 3 - 1)}\n" for i in range(12))
    rows = "axis,displacement_um,force_uN\n" + flat + GOOD_ROWS[GOOD_ROWS.index("y") :]
    msg = _bad(tmp_path, rows)
    assert "bad.csv:2-13" in msg and "axis x" in msg and "not significantly positive" in msg


def test_single_axis_allowed_when_asked(tmp_path):
    """One axis is allowed when the caller asks for it (axes=('x',)); y rows are then
    ignored and the catalog entry needs a base robot for y."""
    text = "axis,displacement_um,force_uN\n" + "".join(f"x,{i},{0.1 * i}\n" for i in range(8))
    path = tmp_path / "x.csv"
    path.write_text(text)
    res = cal.calibrate(cal.read_probe_csv(path, axes=("x",)), deflection_limit_m={"x": 50e-6})
    assert set(res.axes) == {"x"}
    assert res.axes["x"].k_N_per_m == pytest.approx(0.1, rel=1e-9)  # 0.1 uN/um = 0.1 N/m
    with pytest.raises(ConfigError, match="no y data"):
        cal.catalog_entry(res)
    entry = cal.catalog_entry(res, ROBOTS[4])
    assert entry["ky_N_per_m"] == ROBOTS[4]["ky_N_per_m"]


def test_csv_round_trip():
    """probe_csv_from_arrays writes what parse_probe_csv reads back (6 significant digits)."""
    p = cal.synthetic_push(0.2, 10.0, 0.05, 20.0, seed=5)
    t = np.arange(p.force_N.size) * 0.1
    text = cal.probe_csv_from_arrays("x", p.displacement_m, p.force_N, time_s=t, session="d1")
    back = cal.parse_probe_csv(text, axes=("x",))
    np.testing.assert_allclose(back.displacement_m, p.displacement_m, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(back.force_N, p.force_N, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(back.time_s, t, rtol=1e-5, atol=1e-9)
    assert set(back.session) == {"d1"}
    np.testing.assert_array_equal(back.line, np.arange(2, 2 + t.size))


def test_push_schedule():
    """0 to 100 um in 2.5 um steps: 41 positions, both ends included."""
    s = cal.push_schedule_m(100e-6, 2.5e-6)
    assert s.size == 41 and s[0] == 0.0 and s[-1] == pytest.approx(100e-6)


# ------------------------------------------------------------------ outputs and CLI


def _main(monkeypatch, argv):
    # The dispatcher imports every COMMAND_MODULES entry; restrict it to this one so the test
    # does not depend on sibling subcommands being present in this checkout.
    assert "calibrate" in cli.COMMAND_MODULES
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("calibrate",))
    return cli.main(argv)


def test_cli_json_has_keys_and_files(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    rc = _main(
        monkeypatch, ["calibrate", str(FIXTURE), "--robot", "7", "--out", str(out), "--json"]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    for key in (
        "kx_N_per_m",
        "ky_N_per_m",
        "kx_ci95",
        "ky_ci95",
        "range_x_uN",
        "range_y_uN",
        "res_x_uN",
        "res_y_uN",
        "excluded_points",
    ):
        assert key in summary
    lo, hi = summary["kx_ci95"]
    assert lo < summary["kx_N_per_m"] < hi
    assert summary["res_y_uN"] == pytest.approx(summary["ky_N_per_m"] * 6.17, rel=1e-9)
    assert summary["range_source_x"] == "knee"
    assert json.loads((out / "calibration.json").read_text())["kx_N_per_m"] == summary["kx_N_per_m"]
    png = (out / "calibration.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

    # The catalog entry loads with exactly the keys of a robots.yaml robot and can replace one.
    entry = yaml.safe_load((out / "catalog_entry.yaml").read_text())
    assert set(entry) == set(ROBOTS[7])
    assert entry["spring_colour"] == ROBOTS[7]["spring_colour"]
    assert entry["end_effector"] == ROBOTS[7]["end_effector"]
    for key in entry:
        if key not in ("spring_colour", "end_effector"):
            assert isinstance(entry[key], float)
    assert entry["kx_N_per_m"] == pytest.approx(0.087, rel=0.02)
    robots = dict(ROBOTS)
    robots[7] = entry
    yaml.safe_load(yaml.safe_dump({"robots": robots}))


def test_cli_without_robot_uses_unknown_colour(tmp_path, monkeypatch, capsys):
    rc = _main(monkeypatch, ["calibrate", str(FIXTURE), "--out", str(tmp_path)])
    assert rc == 0
    assert "Kx = " in capsys.readouterr().out
    entry = yaml.safe_load((tmp_path / "catalog_entry.yaml").read_text())
    assert entry["spring_colour"] == "unknown" and entry["end_effector"] == "t_bar"


def test_cli_bad_file_exit_2(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("axis,displacement_um,force_uN,colour\n")
    assert _main(monkeypatch, ["calibrate", str(bad), "--json"]) == 2
    err = capsys.readouterr()
    assert f"{bad}:1: unknown column 'colour'" in err.err and err.out == ""


def test_cli_no_knee_needs_model_limit(tmp_path, monkeypatch, capsys):
    """Pushes that stop short of the frame: --robot 5 supplies the twin's hard stop
    (range / K from the catalog) and the range is K_fit x that deflection; without it the
    catalog entry cannot be written (exit 2)."""
    px = cal.synthetic_push(0.131, 16.0, NOISE_UN, 20.0, n_post_knee=0, seed=1)
    py = cal.synthetic_push(0.196, 44.0, NOISE_UN, 20.0, n_post_knee=0, seed=2)
    path = _push_csv(tmp_path, {"x": px, "y": py})
    assert _main(monkeypatch, ["calibrate", str(path), "--robot", "5", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["range_source_x"] == "model" and s["range_source_y"] == "model"
    assert s["range_x_uN"] == pytest.approx(s["kx_N_per_m"] * 16.0 / 0.131, rel=1e-9)
    rc = _main(monkeypatch, ["calibrate", str(path), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "never reach the hard stop" in capsys.readouterr().err


@pytest.mark.parametrize("robot", [2, 3])
def test_twin_calibration_round_trip(robot, tmp_path, monkeypatch, capsys):
    """``calibrate --twin --robot N``: a servoed rigid probe pushes the held robot's
    end-effector in x then y in the MuJoCo twin; fitting the probe CSV recovers the catalog
    K (the MJCF spring) within 1 % and the range from the knee (the joint limit, range / K)
    within 1 %; the 8 approach points are excluded as pre-contact."""
    out = tmp_path / "twin"
    rc = _main(
        monkeypatch, ["calibrate", "--twin", "--robot", str(robot), "--out", str(out), "--json"]
    )
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    r = load_robot(robot)
    for i, a in enumerate("xy"):
        assert s[f"k{a}_N_per_m"] == pytest.approx(r.k_N_per_m[i], rel=0.01)
        assert s[f"range_source_{a}"] == "knee"
        assert s[f"range_{a}_uN"] == pytest.approx(r.range_N[i] * 1e6, rel=0.01)
        assert s["excluded"][a]["pre_contact"] == 8
    for name in ("twin_probe.csv", "catalog_entry.yaml", "calibration.json", "calibration.png"):
        assert (out / name).exists()
    data = cal.read_probe_csv(out / "twin_probe.csv")
    assert set(data.axis) == {"x", "y"}


def test_cli_twin_needs_a_robot(monkeypatch, capsys):
    assert _main(monkeypatch, ["calibrate", "--twin"]) == 2
    assert "--twin needs --robot" in capsys.readouterr().err
