"""Physics-identity tests of ufsmm_sim.magnetics (fields, gradients, demag, force, allocation).

Each test states the physics it checks and the analytic number it compares against.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ufsmm_sim.backend import validate_currents
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.magnetics import (
    MU0,
    Coil,
    CoilSystem,
    SoftMagnet,
    allocate_currents,
    demag_factors_box,
    force_at,
    loop_field,
    magnetic_wrench,
    magnetic_wrench_planar,
    rot_z,
)

RIG = Path(__file__).resolve().parents[1] / "models" / "rig_default.yaml"


@pytest.fixture(scope="module")
def rig() -> CoilSystem:
    with RIG.open() as fh:
        cfg = yaml.safe_load(fh)
    return CoilSystem.from_config(cfg["coils"], cfg["total_max_current_A"], "rig_default.yaml")


@pytest.fixture(scope="module")
def ni() -> SoftMagnet:
    return SoftMagnet()


def _coil(**kw) -> Coil:
    base = dict(
        name="c",
        centre_m=(0.0, 0.0, 0.0),
        axis=(0.0, 0.0, 1.0),
        radius_m=0.01,
        length_m=0.02,
        turns=100.0,
        max_current_A=1.0,
    )
    base.update(kw)
    return Coil(**base)


# ------------------------------------------------------------------------------ loop fields


def test_single_loop_on_axis_matches_biot_savart():
    """On the axis of a loop, B_z = mu0 N I R^2 / (2 (R^2 + z^2)^1.5) and B_rho = 0.

    R = 10 mm, N I = 250 A-turns; at z = 0 that is mu0 N I / (2R) = 15.708 mT.
    """
    z = np.array([0.0, 1e-3, 5e-3, 0.01, 0.03, -0.02])
    pts = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    nI, a = 250.0, 0.01
    b = loop_field(pts, np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array(a), np.array(MU0 * nI))
    expected = MU0 * nI * a**2 / (2 * (a**2 + z**2) ** 1.5)
    assert expected[0] == pytest.approx(15.708e-3, rel=1e-4)
    np.testing.assert_allclose(b[:, 2], expected, rtol=1e-6)
    np.testing.assert_array_equal(b[:, :2], 0.0)


def test_loop_near_axis_branches_agree():
    """The near-axis series and the elliptic form are the same field: B is continuous across
    the switch (rho^2 = 1e-6 (a^2 + z^2)) to 1e-8 relative, and off axis it obeys
    B_rho ~ (3/4) mu0 N I a^2 z rho / (a^2 + z^2)^2.5 for small rho."""
    a, z = 0.01, 0.004
    s = a * a + z * z
    rho = math.sqrt(1e-6 * s) * np.array([0.999, 1.001])
    pts = np.column_stack([rho, np.zeros(2), np.full(2, z)])
    b = loop_field(pts, np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array(a), np.array(MU0))
    np.testing.assert_allclose(
        b[0] / rho[0], b[1] / rho[1] * np.array([1, 1, rho[1] / rho[0]]), rtol=1e-8
    )
    br_lin = 0.75 * MU0 * a * a * z * rho[0] / s**2.5
    assert b[0, 0] == pytest.approx(br_lin, rel=1e-5)


def test_finite_solenoid_on_axis_matches_analytic():
    """On the axis of a finite solenoid (n = N/L): B = mu0 n I / 2 (cos a1 - cos a2), i.e.
    mu0 N I / (2L) [(z+L/2)/sqrt((z+L/2)^2+R^2) - (z-L/2)/sqrt((z-L/2)^2+R^2)]. The 12-loop
    model stays within 1 % at the centre (1/sqrt(2) of mu0 n I for L = 2R), at the end face,
    just outside it and far away."""
    coil = _coil(turns=600.0, max_current_A=3.0, gain=1.0)
    system = CoilSystem([coil])
    L, a, nI = coil.length_m, coil.radius_m, coil.turns * 1.0
    z = np.array([0.0, 0.005, 0.01, 0.0105, 0.012, 0.018, 0.028, 0.05, -0.03])
    b = system.field(np.column_stack([np.zeros_like(z), np.zeros_like(z), z]), [1.0])
    zp, zm = z + L / 2, z - L / 2
    expected = MU0 * nI / (2 * L) * (zp / np.hypot(zp, a) - zm / np.hypot(zm, a))
    assert expected[0] / (MU0 * nI / L) == pytest.approx(1 / math.sqrt(2), rel=1e-12)
    np.testing.assert_allclose(b[:, 2], expected, rtol=0.01)
    # Beyond the winding's end the midpoint rule is better still (0.3 % 8 mm past the face).
    np.testing.assert_allclose(b[z >= 0.018, 2], expected[z >= 0.018], rtol=3e-3)


def test_far_field_is_dipole():
    """At 20x the coil size the field is a dipole m = gain N I pi R^2 along the axis:
    B = mu0/(4 pi) (3 (m.r) r/r^5 - m/r^3). Checked in direction and magnitude (1 %) at
    off-axis points in several directions, for a tilted, displaced coil with a core gain."""
    axis = np.array([1.0, 2.0, -0.5])
    coil = _coil(centre_m=(0.003, -0.002, 0.001), axis=axis, gain=7.0, turns=400.0)
    system = CoilSystem([coil])
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(8, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    rvec = dirs * 20 * 0.02  # 20 x the 20 mm coil length
    b = system.field(rvec + coil.centre_m, [2.0])
    m = coil.dipole_moment_per_A * 2.0 * coil.axis
    r = np.linalg.norm(rvec, axis=1, keepdims=True)
    expected = MU0 / (4 * math.pi) * (3 * (rvec @ m)[:, None] * rvec / r**5 - m / r**3)
    np.testing.assert_allclose(
        np.linalg.norm(b, axis=1), np.linalg.norm(expected, axis=1), rtol=0.01
    )
    cosang = np.sum(b * expected, axis=1) / (
        np.linalg.norm(b, axis=1) * np.linalg.norm(expected, axis=1)
    )
    assert np.all(cosang > math.cos(0.01))


def test_superposition_and_linearity(rig):
    """B and G are linear in current and superpose over coils:
    B(2I) = 2 B(I), B(I1 + I2) = B(I1) + B(I2), and unit fields reproduce both."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.01, 0.01, size=(5, 3)) * np.array([1, 1, 0.1])
    i1, i2 = rng.uniform(-3, 3, 4), rng.uniform(-3, 3, 4)
    b1, g1 = rig.field_gradient(pts, i1)
    b2, g2 = rig.field_gradient(pts, i2)
    b12, g12 = rig.field_gradient(pts, i1 + i2)
    b1x2, _ = rig.field_gradient(pts, 2 * i1)
    np.testing.assert_allclose(b1x2, 2 * b1, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(b12, b1 + b2, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(g12, g1 + g2, rtol=1e-10, atol=1e-12)
    bk, gk = rig.unit_fields(pts[0])
    np.testing.assert_allclose(i1 @ bk, b1[0], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.tensordot(i1, gk, 1), g1[0], rtol=1e-12, atol=1e-15)
    # A (3,) point is a single observer.
    b0, g0 = rig.field_gradient(pts[0], i1)
    assert b0.shape == (1, 3) and g0.shape == (1, 3, 3)


def test_bad_currents_and_points_are_value_errors(rig):
    """Shape and finiteness of currents and points are checked with a ValueError."""
    with pytest.raises(ValueError, match="shape"):
        rig.field_gradient([0, 0, 0], [1.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        rig.field_gradient([0, 0, 0], [math.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        rig.field_gradient([[0, 0]], [0, 0, 0, 0])


def test_maxwell_equations_in_workspace(rig):
    """In the source-free workspace div B = trace(G) = 0 and curl B = 0 (G symmetric): both
    below 1e-6 of |G| at random points with |x|, |y| < 10 mm, |z| < 1 mm. Also G agrees with
    central differences of B at a 10x larger step (5e-5 relative: the h^2 error at 100 um)."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(20, 3)) * np.array([0.01, 0.01, 0.001])
    cur = rng.uniform(-3, 3, size=4)
    _, G = rig.field_gradient(pts, cur)
    gnorm = np.linalg.norm(G, axis=(1, 2))
    assert np.all(gnorm > 1.0)  # several T/m: the test is not vacuous
    assert np.max(np.abs(np.trace(G, axis1=1, axis2=2)) / gnorm) < 1e-6
    assert np.max(np.linalg.norm(G - np.transpose(G, (0, 2, 1)), axis=(1, 2)) / gnorm) < 1e-6
    h = 1e-4
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (rig.field(pts + e, cur) - rig.field(pts - e, cur)) / (2 * h)
        err = np.linalg.norm(fd - G[:, :, j], axis=1) / gnorm
        assert np.max(err) < 5e-5


def test_default_coil_at_centre(rig):
    """One coil of the default rig at full current (3 A) at the dish centre: field along its
    axis (73 mT), dB_x/dx = 7.7 T/m (>> the paper's 0.5 T/m) with dB_y/dy = dB_z/dz =
    -dB_x/dx / 2 by symmetry and div B = 0; near face outside the 17.5 mm dish."""
    B, G = rig.field_gradient([0, 0, 0], [3.0, 0, 0, 0])
    assert B[0, 0] == pytest.approx(0.0734, rel=0.01)
    assert abs(B[0, 1]) < 1e-12 and abs(B[0, 2]) < 1e-12
    assert G[0, 0, 0] == pytest.approx(7.74, rel=0.01)
    np.testing.assert_allclose(np.diag(G[0])[1:], -G[0, 0, 0] / 2, rtol=1e-6)
    for c in rig.coils:
        assert np.linalg.norm(c.centre_m) - c.length_m / 2 > 0.0175


# ------------------------------------------------------------------------------ demag + Ni


def test_demag_factors():
    """Aharoni prism factors: cube 1/3 each; they sum to 1 for any box; swapping sides swaps
    factors; a thin plate has Nz -> 1 (> 0.99 at 1000:1); a long square rod has Nz -> 0 and
    Nx = Ny -> 1/2; and the Ni body's long axis has the smallest factor."""
    np.testing.assert_allclose(demag_factors_box(1, 1, 1), [1 / 3] * 3, rtol=1e-12)
    for sides in [(300, 555, 100), (1, 2, 3), (5, 0.1, 0.7)]:
        assert sum(demag_factors_box(*sides)) == pytest.approx(1.0, abs=1e-12)
    nx, ny, nz = demag_factors_box(1, 2, 3)
    np.testing.assert_allclose(demag_factors_box(3, 2, 1), (nz, ny, nx), rtol=1e-12)
    assert nx > ny > nz
    assert demag_factors_box(1, 1, 1e-3)[2] > 0.99
    rod = demag_factors_box(1, 1, 100)
    assert rod[2] < 0.01 and rod[0] == pytest.approx(rod[1]) and rod[0] > 0.49
    n_ni = demag_factors_box(300e-6, 555e-6, 100e-6)
    assert n_ni[1] == min(n_ni)
    with pytest.raises(ValueError):
        demag_factors_box(1, 0, 1)


def test_soft_magnet_moment(ni):
    """Below saturation M_i = H_i / N_i (chi = inf), so a 10 mT field along the long axis gives
    m = V B / (mu0 Ny); in 1 T the moment is V Ms = 1.665e-11 * 4.85e5 = 8.075e-6 A m^2
    along the field direction of the linear response."""
    assert ni.volume_m3 == pytest.approx(300e-6 * 555e-6 * 100e-6)
    m = ni.moment_body([0, 0.01, 0])
    assert m[1] == pytest.approx(ni.volume_m3 * 0.01 / (MU0 * ni.N[1]), rel=1e-12)
    m_sat = ni.moment_body([0.3, 1.0, 0.0])
    assert np.linalg.norm(m_sat) == pytest.approx(8.07525e-6, rel=1e-9)
    lin = ni.kappa * np.array([0.3, 1.0, 0.0])
    np.testing.assert_allclose(m_sat / np.linalg.norm(m_sat), lin / np.linalg.norm(lin))
    finite = SoftMagnet(chi_intrinsic=100.0).moment_body([0, 0.01, 0])
    assert finite[1] == pytest.approx(m[1] * ni.N[1] / (ni.N[1] + 0.01), rel=1e-12)


# ------------------------------------------------------------------------------ force/torque


def _independent_force(rig, magnet, pos, theta, cur, h=2e-5):
    """V (M . grad) B by differencing B along m's direction: F = |m| dB/ds along m-hat."""
    b = rig.field(pos, cur)[0]
    R = rot_z(theta)
    m = R @ magnet.moment_body(R.T @ b)
    mhat = m / np.linalg.norm(m)
    db = (rig.field(pos + h * mhat, cur)[0] - rig.field(pos - h * mhat, cur)[0]) / (2 * h)
    return np.linalg.norm(m) * db, m, b


@pytest.mark.parametrize(
    "pos, theta, cur, saturated",
    [
        ((0, 0, 0), -math.pi / 2, (3, 0, 0, 0), False),  # one coil, just below saturation
        ((0.004, -0.003, 0), 0.3, (0.5, -0.2, 1.0, 0.0), False),
        ((0.002, 0.001, 0), 0.2, (3, 0, 3, 0), True),  # two coils: saturated
        ((-0.006, 0.005, 0), 2.0, (-3, 1.0, 2.0, -2.0), False),
        ((-0.006, 0.005, 0), 2.0, (0, -3, 3, 0), True),
    ],
)
def test_force_matches_independent_m_grad_b(rig, ni, pos, theta, cur, saturated):
    """F = (m . grad) B: the module's G @ m equals |m| dB/ds along m (finite differences of B
    in the test, step 20 um) within 2 %, below and at saturation (|m| = 8.075e-6 A m^2);
    torque is m x B; the plain-float planar path gives the same numbers."""
    pos = np.array(pos, dtype=float)
    F, tau, m = force_at(rig, ni, pos, theta, cur) + (None,)
    f_ind, m_ind, b = _independent_force(rig, ni, pos, theta, cur)
    assert (np.linalg.norm(m_ind) >= ni.m_sat * (1 - 1e-12)) == saturated
    np.testing.assert_allclose(F, f_ind, rtol=0.02, atol=0.02 * np.linalg.norm(f_ind))
    np.testing.assert_allclose(tau, np.cross(m_ind, b), rtol=1e-9, atol=1e-20)
    B, G = rig.field_gradient(pos, cur)
    Fp, taup = magnetic_wrench_planar(ni, theta, B[0].tolist(), G[0].tolist())
    np.testing.assert_allclose(Fp, F, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(taup, tau, rtol=1e-12, atol=1e-24)


def test_default_rig_pulls_about_60uN(rig, ni):
    """Default rig, one coil at 3 A, Ni body facing it at the dish centre: F = m dB/dx with
    m = V B/(mu0 Ny) = 7.95e-6 A m^2 (98 % of V Ms) and dB/dx = 7.74 T/m -> 61.5 uN, within
    the 50-80 uN the twin needs; toward the coil, whatever the current's sign, no torque."""
    for k, (heading, sign) in enumerate(
        [(-math.pi / 2, (1, 0)), (math.pi / 2, (-1, 0)), (0.0, (0, 1)), (math.pi, (0, -1))]
    ):
        for s in (1.0, -1.0):
            cur = np.zeros(4)
            cur[k] = 3.0 * s
            F, tau = force_at(rig, ni, np.zeros(3), heading, cur)
            assert F[:2] @ np.array(sign) == pytest.approx(61.5e-6, rel=0.01)
            assert abs(F[:2] @ np.array(sign[::-1])) < 1e-12
            assert abs(tau[2]) < 1e-15


def test_wrench_torque_aligns_long_axis(rig, ni):
    """A soft magnet turns its long axis (body y, lowest N) toward the field: with the field
    along dish +x, a body at heading -pi/2 + 0.2 (long axis 0.2 rad past +x) feels a torque
    back toward it (tau_z < 0), and -tau at -pi/2 - 0.2."""
    B = np.array([0.02, 0.0, 0.0])
    G = np.zeros((3, 3))
    t_plus = magnetic_wrench(ni, rot_z(-math.pi / 2 + 0.2), B, G)[1][2]
    t_minus = magnetic_wrench(ni, rot_z(-math.pi / 2 - 0.2), B, G)[1][2]
    assert t_plus < 0 and t_minus == pytest.approx(-t_plus, rel=1e-9)
    # magnitude: tau = (kx - ky) Bx_b By_b with body components 0.02 (sin 0.2, cos 0.2)
    kx, ky = ni.kappa[0], ni.kappa[1]
    expected = (ky - kx) * 0.02**2 * math.sin(0.2) * math.cos(0.2)
    assert t_minus == pytest.approx(expected, rel=1e-9)


# ------------------------------------------------------------------------------ allocation


@pytest.mark.parametrize(
    "pos, theta, fmag",
    [
        ((0, 0, 0), 0.0, 20e-6),
        ((0, 0, 0), -math.pi / 2, 50e-6),
        ((0, 0, 0), math.pi / 4, 20e-6),
        ((0, 0, 0), 1.0, 25e-6),
        ((0.005, -0.003, 0), -math.pi / 2, 30e-6),
        ((0.005, -0.003, 0), math.pi / 4, 20e-6),
        ((-0.004, 0.006, 0), 0.0, 15e-6),
        ((-0.006, -0.004, 0), math.pi / 2, 15e-6),
    ],
)
def test_allocation_meets_feasible_request(rig, ni, pos, theta, fmag):
    """A feasible request along the robot's facing direction (-sin t, cos t) is produced
    within 2 % in magnitude and 1 deg in direction, with the field along the body's long
    axis to 1 deg (so the robot keeps facing the pull), within every limit."""
    pos = np.array(pos, dtype=float)
    want = fmag * np.array([-math.sin(theta), math.cos(theta)])
    cur = allocate_currents(rig, ni, pos, theta, want)
    validate_currents(cur, rig.max_current_A, rig.total_max_current_A)
    F, tau = force_at(rig, ni, pos, theta, cur)
    assert np.linalg.norm(F[:2]) == pytest.approx(fmag, rel=0.02)
    ang = math.atan2(want[0] * F[1] - want[1] * F[0], want @ F[:2])
    assert abs(ang) < math.radians(1.0)
    B, _ = rig.field_gradient(pos, cur)
    long_axis = np.array([-math.sin(theta), math.cos(theta)])
    assert abs(B[0, :2] @ long_axis) > math.cos(math.radians(1.0)) * np.linalg.norm(B[0, :2])


def test_allocation_infeasible_request_saturates(rig, ni):
    """1 mN is far beyond the rig (about 113 uN at most along a coil axis at the centre):
    the answer sits on the limits (a coil at 3 A or the 8 A total), stays within them, and
    pushes in the requested direction with more than one coil's 61.5 uN."""
    want = np.array([0.0, 1e-3])
    cur = allocate_currents(rig, ni, np.zeros(3), 0.0, want)
    validate_currents(cur, rig.max_current_A, rig.total_max_current_A)
    on_limit = np.isclose(np.abs(cur), 3.0).any() or np.isclose(np.abs(cur).sum(), 8.0)
    assert on_limit
    F, _ = force_at(rig, ni, np.zeros(3), 0.0, cur)
    assert F[1] > 61.5e-6 and abs(F[0]) < 1e-3 * F[1]
    half = allocate_currents(rig, ni, np.zeros(3), 0.0, want, max_fraction=0.5)
    assert np.all(np.abs(half) <= 1.5 + 1e-12) and np.abs(half).sum() <= 4.0 + 1e-12


def test_allocation_is_deterministic_and_zero_for_zero(rig, ni):
    """Same inputs, same currents (no randomness); a zero request needs zero current."""
    args = (rig, ni, np.array([0.002, 0.001, 0.0]), 0.3, np.array([-10e-6, 30e-6]))
    np.testing.assert_array_equal(allocate_currents(*args), allocate_currents(*args))
    np.testing.assert_array_equal(allocate_currents(rig, ni, np.zeros(3), 0, [0, 0]), 0.0)


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, math.inf], [1e-6]])
def test_allocation_rejects_bad_requests(rig, ni, bad):
    """NaN, inf or a wrongly shaped request is a ValueError, not a silent zero."""
    with pytest.raises(ValueError, match="force_N"):
        allocate_currents(rig, ni, np.zeros(3), 0.0, bad)


# ------------------------------------------------------------------------------ config


GOOD = dict(
    name="+x",
    centre_m=[0.028, 0, 0],
    axis=[2.0, 0, 0],
    radius_m=0.01,
    length_m=0.02,
    turns=600,
    max_current_A=3.0,
    gain=14.0,
)


def test_coil_from_dict_normalises_axis():
    """A valid entry builds; the axis is normalised to unit length; gain defaults to 1."""
    c = Coil.from_dict(GOOD, "rig.yaml: coils[0]")
    np.testing.assert_array_equal(c.axis, [1.0, 0.0, 0.0])
    d = {k: v for k, v in GOOD.items() if k != "gain"}
    assert Coil.from_dict(d, "x").gain == 1.0
    with pytest.raises(ValueError, match="axis"):
        _coil(axis=(0.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "change, key",
    [
        ({"radius_m": None}, "radius_m"),  # missing
        ({"radius_m": -0.01}, "radius_m"),
        ({"turns": 0}, "turns"),
        ({"length_m": math.nan}, "length_m"),
        ({"centre_m": [0, 0]}, "centre_m"),
        ({"axis": [0, 0, 0]}, "axis"),
        ({"colour": "red"}, "colour"),  # unknown key
    ],
)
def test_bad_coil_config_names_key(change, key):
    """Missing, unknown, non-finite or non-positive entries raise ConfigError naming the
    location and the key."""
    d = dict(GOOD)
    for k, v in change.items():
        if v is None:
            del d[k]
        else:
            d[k] = v
    with pytest.raises(ConfigError, match=rf"rig\.yaml: coils\[2\].*{key}"):
        Coil.from_dict(d, "rig.yaml: coils[2]")


def test_system_from_config_locates_bad_entry():
    """CoilSystem.from_config passes 'where: coils[i]' to each entry's check."""
    bad = dict(GOOD, radius_m=-1.0)
    with pytest.raises(ConfigError, match=r"rig\.yaml: coils\[1\]: radius_m"):
        CoilSystem.from_config([GOOD, bad], 8.0, "rig.yaml")
    with pytest.raises(ConfigError, match="total_max_current_A"):
        CoilSystem.from_config([GOOD], -1.0, "rig.yaml")
