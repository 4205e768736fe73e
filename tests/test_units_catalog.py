"""Units and the robot catalog (Table I of Guix et al.)."""

from __future__ import annotations

import numpy as np
import pytest

from ufsmm_sim import units as U
from ufsmm_sim.catalog import load_rig, load_robot, robot_ids
from ufsmm_sim.errors import ConfigError

# Table I, verbatim: robot -> (Kx, Ky N/m, range x, y uN, resolution x, y uN)
TABLE_I = {
    1: (0.220, 0.369, 11, 60, 1.36, 2.28),
    2: (0.652, 0.526, 61, 110, 4.02, 3.24),
    3: (0.059, 0.047, 4, 10, 0.36, 0.29),
    4: (0.062, 0.186, 8, 31, 0.38, 1.15),
    5: (0.131, 0.196, 16, 44, 0.81, 1.21),
    6: (0.164, 0.215, 13, 25, 1.01, 1.33),
    7: (0.087, 0.171, 13, 26, 0.53, 1.05),
}


def test_sim_units_match_pitfalls_values():
    """mm/mg/s: 1 uN = 1000 force units, 1 N/m = 1e6, water density 1 (0.998), viscosity
    1e-3 Pa s = 1.0, gravity 9810 (PITFALLS, MuJoCo at micro scale)."""
    assert U.to_sim(1e-6, U.FORCE) == pytest.approx(1000.0)
    assert U.to_sim(1.0, U.STIFFNESS) == pytest.approx(1e6)
    assert U.to_sim(998.0, U.DENSITY) == pytest.approx(0.998)
    assert U.to_sim(1e-3, U.VISCOSITY) == pytest.approx(1.0)
    assert U.to_sim(9.81, U.ACCELERATION) == pytest.approx(9810.0)
    x = np.array([1e-6, 2e-3])
    np.testing.assert_allclose(U.from_sim(U.to_sim(x, U.TORQUE), U.TORQUE), x)


def test_catalog_has_table_one():
    assert robot_ids() == list(range(1, 8))
    for rid, (kx, ky, rx, ry, _, _) in TABLE_I.items():
        r = load_robot(rid)
        np.testing.assert_allclose(r.k_N_per_m, [kx, ky])
        np.testing.assert_allclose(r.range_N, [rx * 1e-6, ry * 1e-6])


def test_resolution_reproduces_table_one():
    """Resolution = K x 6.17 um. Table I prints K to 3 decimals and the resolution to 2, and
    rounds inconsistently (robot 2 y: 0.526 x 6.17 = 3.2454 printed 3.24), so the honest
    tolerance is half a unit of the resolution's last digit plus K's rounding times 6.17 um:
    0.005 + 0.0005 * 6.17 = 0.0081 uN."""
    tol = 0.005 + 0.0005 * 6.17
    for rid, (*_, resx, resy) in TABLE_I.items():
        res = load_robot(rid).resolution_N * 1e6
        assert abs(res[0] - resx) <= tol, (rid, res[0], resx)
        assert abs(res[1] - resy) <= tol, (rid, res[1], resy)


def test_hard_stop_is_range_over_k():
    r = load_robot(3)
    np.testing.assert_allclose(r.deflection_limit_m, [4e-6 / 0.059, 10e-6 / 0.047])


@pytest.mark.parametrize("bad", [0, 8, "x", None, 3.5])
def test_unknown_robot_lists_valid_ids(bad):
    with pytest.raises(ConfigError, match=r"valid ids are \[1, 2, 3, 4, 5, 6, 7\]"):
        load_robot(bad)


def test_default_rig_loads():
    rig = load_rig()
    assert rig.coils.n == 4
    assert rig.camera.width_px == 1280 and rig.camera.pixel_size_m == pytest.approx(6.17e-6)


@pytest.mark.parametrize(
    "text, match",
    [
        ("schema_version: 1\n: :\n", "not valid YAML"),
        ("- a list\n", "top level must be a mapping"),
        ("schema_version: 1\nname: x\n", "missing key"),
    ],
)
def test_malformed_rig_files(tmp_path, text, match):
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_rig(p)


def test_rig_bad_values_named(tmp_path):
    import yaml

    from ufsmm_sim.catalog import data_path

    base = yaml.safe_load(data_path("rig_default.yaml").read_text())
    cases = [
        (("substrate", "film_gap_m"), -1.0, "film_gap_m"),
        (("camera", "width_px"), 12.5, "width_px"),
        (("sim", "timestep_s"), 0.1, "timestep_s"),
        (("dish", "colour"), "blue", "unknown key"),
    ]
    for (sec, key), val, match in cases:
        data = yaml.safe_load(yaml.safe_dump(base))
        data[sec][key] = val
        p = tmp_path / "rig.yaml"
        p.write_text(yaml.safe_dump(data))
        with pytest.raises(ConfigError, match=match):
            load_rig(p)
    data = yaml.safe_load(yaml.safe_dump(base))
    del data["coils"][0]["radius_m"]
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="radius_m"):
        load_rig(p)
