"""Physics-identity tests of ufsmm_sim.magnetics (fields, cores, demag, saturation, force,
allocation, the field map and the default coil design).

Each test states the physics it checks and the independent number it compares against.
"""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ufsmm_sim.backend import validate_currents
from ufsmm_sim.catalog import load_robot, rig_from_dict
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.geometry import film_drag_N_s_m
from ufsmm_sim.magnetics import (
    MU0,
    Coil,
    CoilSystem,
    IronCore,
    SoftMagnet,
    allocate_currents,
    core_magnetisation,
    cylinder_demag_factor,
    demag_factors_box,
    force_at,
    loop_field,
    magnetic_wrench,
    magnetic_wrench_planar,
    nagaoka_coefficient,
    planar_wrench,
    rot_z,
    winding_average_field_per_A,
)
from ufsmm_sim.magnetics.allocation import _project_limits
from ufsmm_sim.magnetics.fieldmap import FieldMap
from ufsmm_sim.magnetics.softmagnet import saturated_lambda

RIG = Path(__file__).resolve().parents[1] / "models" / "rig_default.yaml"
Z_NI = 130e-6  # Ni centre above the floor at rest (80 um frame + half the 100 um Ni body)
VIEW_HALF_M = (3.95e-3, 3.15e-3)  # camera: 1280 x 1024 px at 6.17 um, centred on the dish


def _rig_dict() -> dict:
    with RIG.open() as fh:
        return yaml.safe_load(fh)


@pytest.fixture(scope="module")
def rig() -> CoilSystem:
    cfg = _rig_dict()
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


def solenoid_axis_field(z, length, radius, k_sheet):
    """On-axis B_z of a current sheet of surface current k_sheet (A/m), centred at z = 0:
    mu0 K / 2 [(z + L/2)/sqrt((z + L/2)^2 + a^2) - (z - L/2)/sqrt((z - L/2)^2 + a^2)] (the
    textbook finite solenoid; for a uniformly magnetised cylinder K = M)."""
    zp, zm = z + length / 2, z - length / 2
    return MU0 * k_sheet / 2 * (zp / np.hypot(zp, radius) - zm / np.hypot(zm, radius))


def solenoid_axis_gradient(z, length, radius, k_sheet):
    """d/dz of :func:`solenoid_axis_field`: mu0 K / 2 a^2 [s+^-3 - s-^-3], s = hypot(z +- L/2, a)."""
    zp, zm = z + length / 2, z - length / 2
    a2 = radius * radius
    return MU0 * k_sheet / 2 * a2 * (np.hypot(zp, radius) ** -3 - np.hypot(zm, radius) ** -3)


def _vertices(cap: float, total: float) -> np.ndarray:
    """Vertices of {|I_k| <= cap, sum |I_k| <= total} for 4 coils with 2 cap < total < 3 cap:
    the signed permutations of (cap, cap, total - 2 cap, 0) (96 of them)."""
    base = (cap, cap, total - 2 * cap, 0.0)
    out = set()
    for perm in set(itertools.permutations(base)):
        for sg in itertools.product((1.0, -1.0), repeat=4):
            out.add(tuple(p * s for p, s in zip(perm, sg, strict=True)))
    return np.array(sorted(out))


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
    """On the axis of a finite solenoid (n = N/L): B = mu0 n I / 2 (cos a1 - cos a2). The
    16-loop Gauss-Legendre winding stays within 1 % at the centre (1/sqrt(2) of mu0 n I for
    L = 2R), at the end face, just outside it and far away, and within 0.3 % beyond the
    winding's end."""
    coil = _coil(turns=600.0, max_current_A=3.0, gain=1.0)
    system = CoilSystem([coil])
    L, a, nI = coil.length_m, coil.radius_m, coil.turns * 1.0
    z = np.array([0.0, 0.005, 0.01, 0.0105, 0.012, 0.018, 0.028, 0.05, -0.03])
    b = system.field(np.column_stack([np.zeros_like(z), np.zeros_like(z), z]), [1.0])
    expected = solenoid_axis_field(z, L, a, nI / L)
    assert expected[0] / (MU0 * nI / L) == pytest.approx(1 / math.sqrt(2), rel=1e-12)
    np.testing.assert_allclose(b[:, 2], expected, rtol=0.01)
    np.testing.assert_allclose(b[z >= 0.018, 2], expected[z >= 0.018], rtol=3e-3)


def test_far_field_is_dipole():
    """At 20x the coil size the field is a dipole m = gain N I pi R^2 along the axis:
    B = mu0/(4 pi) (3 (m.r) r/r^5 - m/r^3). Checked in direction and magnitude (1 %) at
    off-axis points in several directions, for a tilted, displaced coil with a gain."""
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


def test_sheet_quadrature_converges(rig):
    """Each current sheet is a Gauss-Legendre sum over coaxial loops; for observers off the
    sheet the integrand is analytic and the rule converges geometrically. The default 16
    nodes give every sheet's B and G within 1e-6 (relative) of 200 nodes at random points of
    the dish (r <= 17.5 mm, the closest a body gets to a pole)."""
    rng = np.random.default_rng(11)
    r = 17.5e-3 * np.sqrt(rng.uniform(0, 1, 40))
    ph = rng.uniform(0, 2 * math.pi, 40)
    pts = np.column_stack([r * np.cos(ph), r * np.sin(ph), np.full(40, Z_NI)])
    fine = CoilSystem(rig.coils, rig.total_max_current_A, n_loops=200)
    b16, g16 = rig.sheet_fields_and_gradients(pts)
    b200, g200 = fine.sheet_fields_and_gradients(pts)
    eb = np.linalg.norm(b16 - b200, axis=-1) / np.linalg.norm(b200, axis=-1)
    eg = np.linalg.norm(g16 - g200, axis=(-2, -1)) / np.linalg.norm(g200, axis=(-2, -1))
    assert eb.max() < 1e-6 and eg.max() < 1e-6


# ------------------------------------------------------------------------------ superposition


def test_air_coils_are_linear_and_superpose(rig):
    """Without cores the field is linear in current: B(2I) = 2 B(I), B(I1 + I2) = B(I1) +
    B(I2), and the per-ampere unit fields reproduce B and G (the rig's coils, cores removed)."""
    air = CoilSystem(
        [
            Coil(c.name, c.centre_m, c.axis, c.radius_m, c.length_m, c.turns, c.max_current_A)
            for c in rig.coils
        ],
        rig.total_max_current_A,
    )
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.01, 0.01, size=(5, 3)) * np.array([1, 1, 0.1])
    i1, i2 = rng.uniform(-3, 3, 4), rng.uniform(-3, 3, 4)
    b1, g1 = air.field_gradient(pts, i1)
    b2, g2 = air.field_gradient(pts, i2)
    b12, g12 = air.field_gradient(pts, i1 + i2)
    b1x2, _ = air.field_gradient(pts, 2 * i1)
    np.testing.assert_allclose(b1x2, 2 * b1, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(b12, b1 + b2, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(g12, g1 + g2, rtol=1e-10, atol=1e-12)
    bk, gk = air.unit_fields(pts[0])
    np.testing.assert_allclose(i1 @ bk, b1[0], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.tensordot(i1, gk, 1), g1[0], rtol=1e-12, atol=1e-15)
    b0, g0 = air.field_gradient(pts[0], i1)
    assert b0.shape == (1, 3) and g0.shape == (1, 3, 3)


def test_cored_coils_superpose_but_saturate(rig):
    """With cores each coil's field is nonlinear in its own current (the core saturates) but
    the coils superpose (separable model): B(I on coils 0, 2) = B(I0 on 0) + B(I2 on 2)
    exactly; the unit fields at given currents are secants, so currents @ Bk is the exact
    field; far below saturation (0.05 A) the field is linear to 1e-3, while from 1.5 A to
    3 A it grows by less than 2x (the core's response falls as it saturates)."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.004, 0.004, size=(4, 3)) * np.array([1, 1, 0.05])
    b_a, g_a = rig.field_gradient(pts, [2.5, 0, 0, 0])
    b_b, g_b = rig.field_gradient(pts, [0, 0, -1.7, 0])
    b_ab, g_ab = rig.field_gradient(pts, [2.5, 0, -1.7, 0])
    np.testing.assert_allclose(b_ab, b_a + b_b, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(g_ab, g_a + g_b, rtol=1e-12, atol=1e-14)
    cur = rng.uniform(-3, 3, 4)
    bk, gk = rig.unit_fields(pts[0], cur)
    b, g = rig.field_gradient(pts[0], cur)
    np.testing.assert_allclose(cur @ bk, b[0], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.tensordot(cur, gk, 1), g[0], rtol=1e-12, atol=1e-14)
    small = rig.field(pts[0], [0.05, 0, 0, 0])[0]
    bk0, _ = rig.unit_fields(pts[0])  # small-signal per ampere
    np.testing.assert_allclose(small, 0.05 * bk0[0], rtol=1e-3)
    half = rig.field(pts[0], [1.5, 0, 0, 0])[0]
    full = rig.field(pts[0], [3.0, 0, 0, 0])[0]
    assert np.linalg.norm(full) < 2.0 * np.linalg.norm(half)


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


# ------------------------------------------------------------------------------ iron cores


def test_cylinder_demag_factor_against_published_values():
    """Magnetometric demagnetising factor of a cylinder = 1 - Nagaoka's coefficient:
    k_N = 0.6884 for length = diameter (Nagaoka's table), so N_m(1) = 0.3116 (Chen, Brug &
    Goldfarb 1991, chi = 0); the long-cylinder series N_m = 4/(3 pi g) - 1/(8 g^2) + O(g^-4)
    (g = length/diameter) to 1e-4 relative at g = 20 and 50; the thin-disc limit
    1 - (2g/pi)(ln(4/g) - 1/2) at g = 1e-3 to 1e-5; decreasing in g throughout."""
    assert nagaoka_coefficient(1.0, 1.0) == pytest.approx(0.6884, abs=5e-5)
    assert cylinder_demag_factor(0.02, 0.02) == pytest.approx(0.3116, abs=5e-5)
    for g in (20.0, 50.0):
        series = 4 / (3 * math.pi * g) - 1 / (8 * g * g)
        assert cylinder_demag_factor(g, 1.0) == pytest.approx(series, rel=1e-4)
    g = 1e-3
    disc = 1 - (2 * g / math.pi) * (math.log(4 / g) - 0.5)
    assert cylinder_demag_factor(g, 1.0) == pytest.approx(disc, abs=1e-5)
    gs = np.geomspace(0.01, 100, 40)
    nm = [cylinder_demag_factor(x, 1.0) for x in gs]
    assert np.all(np.diff(nm) < 0) and 0 < nm[-1] < nm[0] < 1


def test_winding_average_field_limits():
    """The winding's field averaged over the core's volume: (a) a core filling its winding
    (same length, radius -> the winding's) sees n I k_N (the solenoid's own flux linkage,
    Nagaoka), to 1e-3 at a_c = 0.9999 a_w; (b) a short thin core in the middle of a long
    winding sees the uniform interior field n I, to 1e-3; (c) a core far outside the winding
    sees almost nothing."""
    n_turns, lw, aw = 500.0, 0.02, 0.01
    n = n_turns / lw
    filled = winding_average_field_per_A(aw, lw, n_turns, 0.9999 * aw, lw, 0.0)
    assert filled == pytest.approx(n * nagaoka_coefficient(lw, 2 * aw), rel=1e-3)
    long_w = winding_average_field_per_A(aw, 100 * aw, n_turns, 0.2 * aw, 2 * aw, 0.0)
    assert long_w == pytest.approx(n_turns / (100 * aw), rel=1e-3)
    far = winding_average_field_per_A(aw, lw, n_turns, 0.5 * aw, lw, 20 * lw)
    assert 0 < far < 1e-4 * n


def test_core_law_froehlich_kennelly():
    """The core law M(H_a) is Froehlich-Kennelly in the internal field H_in = H_a - N M:
    plugging M back gives M = chi H_in / (1 + chi |H_in| / Ms) to 1e-12; M is odd, strictly
    increasing and below Ms; its slope at 0 is chi_eff = chi/(1 + chi N) from both sides and
    the returned dM/dH matches central differences (1e-6); as chi -> inf it becomes
    min(H_a / N, Ms) (the shape-limited, then saturated response); it is continuous."""
    chi, nd, ms = 1999.0, 0.083, 1.95 / MU0
    h = np.concatenate([-np.geomspace(1e6, 1.0, 60), [0.0], np.geomspace(1.0, 1e6, 60)])
    m, dm = core_magnetisation(h, chi, nd, ms)
    h_in = h - nd * m
    np.testing.assert_allclose(m, chi * h_in / (1 + chi * np.abs(h_in) / ms), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(m, -core_magnetisation(-h, chi, nd, ms)[0], rtol=0, atol=0)
    assert np.all(np.diff(m) > 0) and np.all(np.abs(m) < ms)
    chi_eff = chi / (1 + chi * nd)
    eps = 1e-3
    assert core_magnetisation(eps, chi, nd, ms)[0] / eps == pytest.approx(chi_eff, rel=1e-6)
    assert core_magnetisation(-eps, chi, nd, ms)[0] / -eps == pytest.approx(chi_eff, rel=1e-6)
    assert dm[60] == pytest.approx(chi_eff, rel=1e-12)
    for hh in (1e2, 3e4, 1.2e5, 5e5):
        d = 1e-5 * hh
        fd = (
            core_magnetisation(hh + d, chi, nd, ms)[0] - core_magnetisation(hh - d, chi, nd, ms)[0]
        ) / (2 * d)
        assert core_magnetisation(hh, chi, nd, ms)[1] == pytest.approx(fd, rel=1e-6)
    big = 1e12
    for hh in (0.3 * nd * ms, 0.9 * nd * ms, 1.5 * nd * ms, 10 * nd * ms):
        assert core_magnetisation(hh, big, nd, ms)[0] == pytest.approx(min(hh / nd, ms), rel=1e-5)
    # continuity: a step of 1e-6 of the knee field moves M by at most 1/N times it
    hs = np.linspace(0.8, 1.2, 4001) * nd * ms
    assert np.max(np.abs(np.diff(core_magnetisation(hs, chi, nd, ms)[0]))) <= np.diff(hs)[0] / nd


def test_core_gain_is_bounded_by_its_demagnetising_factor():
    """Core gain (dipole of winding + core over the winding's) <= 1 + (a_c/a_w)^2 / N_c <=
    1 + 1/N_c for random cores inside random windings (any length, offset, permeability):
    the bound follows from Ampere's law (V_c H_a <= N I pi a_c^2) and M <= H_a / N_c. A core
    filling its winding with chi -> inf reaches 1/N_c (its own winding field is n I k_N,
    k_N = 1 - N_c): FACTS' 20 x 20 mm core filling its winding, N_c = 0.31, gain 3.2."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        aw = rng.uniform(0.005, 0.03)
        lw = aw * rng.uniform(0.5, 10)
        ac = aw * rng.uniform(0.3, 0.95)
        lc = ac * rng.uniform(0.2, 20)
        off = rng.uniform(-1, 1) * 0.5 * (lw + lc)
        core = IronCore(
            ac, lc, off, saturation_T=1.9, relative_permeability=10 ** rng.uniform(2, 6)
        )
        coil = _coil(radius_m=aw, length_m=lw, turns=1000.0, core=core)
        g = coil.core_gain(0.0)
        assert 1.0 < g <= coil.core_gain_bound * (1 + 1e-9)
        assert coil.core_gain_bound <= 1 + 1 / core.demag_factor
        assert coil.core_gain(0.5) <= g + 1e-12  # saturation only lowers it
        checked += 1
    assert checked == 40
    aw, lw = 0.01, 0.02
    full = _coil(
        radius_m=aw,
        length_m=lw,
        core=IronCore(0.9999 * aw, lw, 0.0, saturation_T=1.9, relative_permeability=1e12),
    )
    assert full.core_gain(0.0) == pytest.approx(1 / full.core.demag_factor, rel=1e-3)
    facts = IronCore(0.00999, 0.02, relative_permeability=5000)
    assert facts.demag_factor == pytest.approx(0.31, abs=0.005)
    facts_coil = _coil(radius_m=0.01, length_m=0.02, core=facts)
    assert facts_coil.core_gain(0.0) == pytest.approx(3.2, abs=0.02)
    assert (
        facts_coil.core_gain(0.0) < facts_coil.core_gain_bound < 1 + 1 / facts.demag_factor + 1e-12
    )


def test_core_field_saturates(rig):
    """The core's magnetisation stays below Ms at any current and approaches it: at 1000 A
    M > 0.99 Ms; the core's share of the field at the dish centre is then within 1 % of that
    of a sheet with K = Ms (the cap), and the coil's field grows with current only through
    its winding (dB/dI within 2 % of the winding's field per ampere)."""
    coil = rig.coils[0]
    ms = coil.core.ms_A_m
    cur = np.linspace(-3000, 3000, 601)
    m, _ = coil.core_magnetisation(cur)
    assert np.all(np.abs(m) < ms) and m[-1] > 0.99 * ms
    single = CoilSystem([coil])
    bs, _ = single.sheet_fields_and_gradients([0.0, 0.0, Z_NI])  # (1, 2 sheets, 3)
    b_core = float(single.amplitudes([1000.0])[0][1]) * bs[0, 1, 0]
    assert b_core == pytest.approx(ms * bs[0, 1, 0], rel=0.01)
    b1, b2 = (single.field([0.0, 0.0, Z_NI], [i])[0, 0] for i in (1000.0, 1010.0))
    assert (b2 - b1) / 10.0 == pytest.approx(bs[0, 0, 0], rel=0.02)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(400)


def _cel_quad(kc: float, p: float, c: float, s: float) -> float:
    """Bulirsch's generalised complete elliptic integral by direct quadrature of its
    definition (400-node Gauss-Legendre on [0, pi/2]; the integrand is smooth for the kc
    >= 0.1 of points a few mm off the sheet), independent of scipy's K and E."""
    t = 0.25 * math.pi * (_GL_X + 1.0)
    c2, s2 = np.cos(t) ** 2, np.sin(t) ** 2
    f = (c * c2 + s * s2) / ((c2 + p * s2) * np.sqrt(c2 + kc * kc * s2))
    return 0.25 * math.pi * float(_GL_W @ f)


def _derby_olbert(rho: float, z: float, a: float, half: float, m: float) -> tuple[float, float]:
    """Field of a uniformly magnetised cylinder (radius a, half-length b, magnetisation M
    along its axis), Derby & Olbert, Am. J. Phys. 78, 229 (2010), with B0 = mu0 M / pi:
    B_rho = B0 a [alpha+ C(k+, 1, 1, -1) - alpha- C(k-, 1, 1, -1)] and
    B_z = B0 a / (a + rho) [beta+ C(k+, g^2, 1, g) - beta- C(k-, g^2, 1, g)]: (B_rho, B_z)."""
    b0 = MU0 * m / math.pi
    out_r = out_z = 0.0
    g = (a - rho) / (a + rho)
    for sign, zz in ((1.0, z + half), (-1.0, z - half)):
        alpha = 1.0 / math.sqrt(zz * zz + (rho + a) ** 2)
        beta = zz * alpha
        k = math.sqrt((zz * zz + (a - rho) ** 2) / (zz * zz + (a + rho) ** 2))
        out_r += sign * alpha * _cel_quad(k, 1.0, 1.0, -1.0)
        out_z += sign * beta * _cel_quad(k, g * g, 1.0, g)
    return b0 * a * out_r, b0 * a / (a + rho) * out_z


def test_uniformly_magnetised_cylinder_matches_closed_forms():
    """A core's field is its current sheet K = M: it matches (a) the on-axis closed form of a
    uniformly magnetised cylinder, mu0 M / 2 (cos a1 - cos a2), to 1e-8; (b) Derby & Olbert's
    off-axis closed form (their generalised elliptic integrals evaluated here by quadrature)
    to 1e-8 at random points outside the cylinder; (c) magpylib's Cylinder magnet, if
    installed, to 1e-8."""
    ac, lc, m = 0.0125, 0.12, 8.5e5
    core = IronCore(ac, lc, 0.0)
    coil = Coil("c", (0, 0, 0), (0, 0, 1), 0.0235, 0.09, 1.0, 1.0, core=core)
    # 200 nodes: points here come to 0.5 mm of the sheet (the default 16 suffice >= 7 mm
    # away, test_sheet_quadrature_converges)
    system = CoilSystem([coil], n_loops=200)

    def core_field(pts):
        bs, _ = system.sheet_fields_and_gradients(pts)
        return bs[:, 1] * m  # the core sheet per unit amplitude, times M

    z = np.array([-0.2, -0.09, -0.0605, 0.07, 0.085, 0.15])
    pts = np.column_stack([np.zeros_like(z), np.zeros_like(z), z])
    np.testing.assert_allclose(
        core_field(pts)[:, 2], solenoid_axis_field(z, lc, ac, m), rtol=1e-8, atol=1e-12
    )
    rng = np.random.default_rng(2)
    pts = []
    while len(pts) < 12:
        p = rng.uniform(-1, 1, 3) * np.array([0.06, 0.06, 0.15])
        rho = math.hypot(p[0], p[1])
        if rho > ac + 3e-3 or abs(p[2]) > lc / 2 + 3e-3:  # outside, not on the sheet
            pts.append(p)
    pts = np.array(pts)
    b = core_field(pts)
    for p, bb in zip(pts, b, strict=True):
        rho = math.hypot(p[0], p[1])
        br, bz = _derby_olbert(rho, p[2], ac, lc / 2, m)
        expect = np.array([br * p[0] / rho, br * p[1] / rho, bz])
        np.testing.assert_allclose(bb, expect, rtol=1e-8, atol=1e-9 * np.linalg.norm(expect))
    magpy = pytest.importorskip("magpylib", reason="magpylib not installed (optional check)")
    cyl = magpy.magnet.Cylinder(polarization=(0, 0, MU0 * m), dimension=(2 * ac, lc))
    np.testing.assert_allclose(b, cyl.getB(pts), rtol=1e-8, atol=1e-9 * np.abs(b).max())


def test_default_coil_at_centre(rig):
    """One coil of the default rig at full current (3 A) at the dish centre, against the
    on-axis closed forms of its winding (a finite solenoid, n I = 3200 x 3 A / 90 mm) and its
    core (a uniformly magnetised cylinder, M from the core law), to 1e-6: 62.4 mT along the
    axis and dB_x/dx = 4.14 T/m (the design numbers of rig_default.yaml, 1 %), with
    dB_y/dy = dB_z/dz = -dB_x/dx / 2 by symmetry."""
    c = rig.coils[0]
    B, G = rig.field_gradient([0, 0, 0], [3.0, 0, 0, 0])
    z = -float(c.centre_m @ c.axis)  # the dish centre on the coil's axis, from its centre
    m = float(c.core_magnetisation(3.0)[0])
    bw = solenoid_axis_field(z, c.length_m, c.radius_m, c.turns * 3.0 / c.length_m)
    bc = solenoid_axis_field(z - c.core.offset_m, c.core.length_m, c.core.radius_m, m)
    gw = solenoid_axis_gradient(z, c.length_m, c.radius_m, c.turns * 3.0 / c.length_m)
    gc = solenoid_axis_gradient(z - c.core.offset_m, c.core.length_m, c.core.radius_m, m)
    assert B[0, 0] == pytest.approx(bw + bc, rel=1e-6)
    assert G[0, 0, 0] == pytest.approx(gw + gc, rel=1e-6)
    assert B[0, 0] == pytest.approx(0.0624, rel=0.01)
    assert G[0, 0, 0] == pytest.approx(4.14, rel=0.01)
    assert abs(B[0, 1]) < 1e-12 and abs(B[0, 2]) < 1e-12
    np.testing.assert_allclose(np.diag(G[0])[1:], -G[0, 0, 0] / 2, rtol=1e-6)


def test_default_coils_fit_around_the_dish(rig):
    """The design is buildable: every pole face lies outside the 17.5 mm dish (25 mm from
    the centre, 7.5 mm clear), each core passes through its winding, and no winding reaches
    into a neighbour's: the winding (outer radius 33.5 mm for its 20 mm build-up around a
    13.5 mm bobbin) starts 40 mm from the centre, beyond the 33.5 mm of the perpendicular
    coils."""
    dish_r = 0.0175
    for c in rig.coils:
        centre = float(c.centre_m @ c.axis)
        pole = centre + c.core.offset_m - c.core.length_m / 2
        assert pole == pytest.approx(0.025) and pole - dish_r > 5e-3
        winding_start = centre - c.length_m / 2
        outer = 2 * c.radius_m - (c.core.radius_m + 1e-3)  # mean radius = (inner + outer) / 2
        assert c.core.radius_m < c.radius_m
        assert winding_start > outer  # perpendicular windings do not intersect
        assert outer == pytest.approx(0.0335) and winding_start == pytest.approx(0.040)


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
    m = V B / (mu0 Ny); in 1 T the moment is V Ms = 1.665e-11 * 4.85e5 = 8.075e-6 A m^2 and
    satisfies the energy-minimising condition (N + lambda) M = H with lambda > 0."""
    assert ni.volume_m3 == pytest.approx(300e-6 * 555e-6 * 100e-6)
    m = ni.moment_body([0, 0.01, 0])
    assert m[1] == pytest.approx(ni.volume_m3 * 0.01 / (MU0 * ni.N[1]), rel=1e-12)
    b = np.array([0.3, 1.0, 0.0])
    m_sat = ni.moment_body(b)
    assert np.linalg.norm(m_sat) == pytest.approx(8.07525e-6, rel=1e-9)
    lam = ni.saturation_lambda(b)
    assert lam > 0
    np.testing.assert_allclose((np.array(ni.N) + lam) * m_sat / ni.volume_m3, b / MU0, rtol=1e-9)
    finite = SoftMagnet(chi_intrinsic=100.0).moment_body([0, 0.01, 0])
    assert finite[1] == pytest.approx(m[1] * ni.N[1] / (ni.N[1] + 0.01), rel=1e-12)


def test_energy_min_saturation_along_principal_axes(ni):
    """Along a principal axis the energy-minimising moment is exactly min(H_i/N_i, Ms) along
    that axis (closed form), on both sides of the onset B_i = mu0 N_i Ms (75 mT along the
    long axis, 143 mT across, 393 mT through the thickness)."""
    for i in range(3):
        onset = MU0 * ni.N[i] * ni.Ms
        assert onset == pytest.approx((0.1418, 0.0746, 0.3930)[i], rel=1e-3)
        for f in (0.5, 0.999, 1.001, 2.0, 10.0):
            b = np.zeros(3)
            b[i] = f * onset
            expected = np.zeros(3)
            expected[i] = ni.volume_m3 * min(b[i] / (MU0 * ni.N[i]), ni.Ms)
            np.testing.assert_allclose(ni.moment_body(b), expected, rtol=1e-12, atol=1e-22)


def test_energy_min_saturation_2d_by_hand(ni):
    """A 2D case solved by hand. With N = (0.3, 0.1, 0.6), Ms = 1 and H = (0.36, 0.32, 0):
    |N^-1 H| = |(1.2, 3.2)| > 1, so lambda > 0 solves (0.36/(0.3+l))^2 + (0.32/(0.1+l))^2 = 1.
    l = 0.3 gives (0.6)^2 + (0.8)^2 = 1, and the left side decreases in l, so l = 0.3 and
    M = (0.36/0.6, 0.32/0.4) = (0.6, 0.8): |M| = Ms, turned from the linear (1.2, 3.2) (69.4
    deg from x) to 53.1 deg, towards H (41.6 deg). The same construction on the Ni body (its
    own N, l = 0.05, M at 40 deg in its plane) is recovered, and that M has the lowest
    energy mu0 V (M.N M/2 - M.H) of 2000 random moments with |M| <= Ms."""
    assert saturated_lambda(0.36, 0.32, 0.0, 0.3, 0.1, 0.6, 1.0) == pytest.approx(0.3, abs=1e-13)
    assert saturated_lambda(0.1, 0.02, 0.0, 0.3, 0.1, 0.6, 1.0) == 0.0  # |N^-1 H| = 0.39
    n = np.array(ni.N)
    lam = 0.05
    m_hand = ni.Ms * np.array([math.cos(math.radians(40)), math.sin(math.radians(40)), 0.0])
    h = (n + lam) * m_hand
    np.testing.assert_allclose(ni.moment_body(MU0 * h), ni.volume_m3 * m_hand, rtol=1e-12)

    def energy(mm):
        return MU0 * ni.volume_m3 * (0.5 * np.sum(mm * n * mm, axis=-1) - mm @ h)

    rng = np.random.default_rng(4)
    trial = rng.normal(size=(2000, 3))
    trial *= (ni.Ms * rng.uniform(0, 1, 2000) ** (1 / 3) / np.linalg.norm(trial, axis=1))[:, None]
    assert energy(m_hand) < energy(trial).min()


def test_torque_is_continuous_through_saturation(ni):
    """The energy-minimising moment is continuous at the onset of saturation (lambda -> 0),
    so the aligning torque m x B is too: sweeping |B| across the onset at 30 deg from the long
    axis, neighbouring samples 1e-7 of the field apart differ by no more than the torque's
    slope allows (no jump), and the torque just below and just above the onset agree to
    1e-6."""
    direction = np.array([math.sin(math.radians(30)), math.cos(math.radians(30)), 0.0])
    lin = (ni.kappa * direction) / ni.m_sat  # |m_lin| = |B| * |lin|
    onset = 1.0 / float(np.linalg.norm(lin))
    bs = onset * np.linspace(0.9, 1.1, 20001)
    tau = np.array([np.cross(ni.moment_body(b * direction), b * direction)[2] for b in bs])
    assert all(ni.saturation_lambda(b * direction) == 0 for b in bs[bs < onset])
    assert all(ni.saturation_lambda(b * direction) > 0 for b in bs[bs > onset * (1 + 1e-9)])
    slope = np.max(np.abs(np.gradient(tau, bs)))
    assert np.max(np.abs(np.diff(tau))) <= 1.01 * slope * (bs[1] - bs[0])
    below = np.cross(ni.moment_body(onset * (1 - 1e-9) * direction), onset * direction)[2]
    above = np.cross(ni.moment_body(onset * (1 + 1e-9) * direction), onset * direction)[2]
    assert above == pytest.approx(below, rel=1e-6)


def test_saturation_model_vs_scaled_linear_moment(rig, ni):
    """FACTS: scaling the linear moment down to Ms (the earlier model) overstates the aligning
    torque against the energy-minimising moment: x1.16 at 104 mT and x1.50 at 150 mT (field
    30 deg from the long axis), x2.6-2.8 at 300 mT (20-60 deg); with one coil's gradient
    along the long axis the force magnitude agrees within 5 % and its direction within 5 deg
    (field within 30 deg of the axis)."""

    def scaled(b):
        m = ni.kappa * b
        return m * min(1.0, ni.m_sat / np.linalg.norm(m))

    _, g = rig.field_gradient([0, 0, Z_NI], [0, 0, 3.0, 0])  # +y coil: gradient along body y
    g = g[0]

    def ratio(bmag, deg):
        b = bmag * np.array([math.sin(math.radians(deg)), math.cos(math.radians(deg)), 0.0])
        m1, m2 = scaled(b), ni.moment_body(b)
        f1, f2 = g @ m1, g @ m2
        ang = math.degrees(math.acos(f1 @ f2 / (np.linalg.norm(f1) * np.linalg.norm(f2))))
        return np.cross(m1, b)[2] / np.cross(m2, b)[2], np.linalg.norm(f1) / np.linalg.norm(f2), ang

    assert ratio(0.104, 30)[0] == pytest.approx(1.16, abs=0.01)
    assert ratio(0.150, 30)[0] == pytest.approx(1.50, abs=0.01)
    for deg in (20, 30, 45, 60):
        assert 2.6 <= ratio(0.300, deg)[0] <= 2.85
    for bmag in (0.104, 0.150, 0.300):
        for deg in (10, 20, 30):
            _, fr, ang = ratio(bmag, deg)
            assert abs(fr - 1) < 0.05 and ang < 5.0


def test_moment_jacobian_and_stiffness_match_finite_differences(ni):
    """The moment's Jacobian dm/dB (used by the allocation) and d tau_z / d theta (the hold's
    implicit yaw stiffness) match central differences to 1e-6, below and above saturation;
    the stiffness is positive (stable) with the long axis near the field."""
    rng = np.random.default_rng(8)
    for bmag in (0.02, 0.07, 0.12, 0.3):
        b = bmag * rng.normal(size=3) * np.array([1, 1, 0.2])
        b *= bmag / np.linalg.norm(b)
        jac = ni.moment_jacobian_body(b)
        h = 1e-7 * bmag
        fd = np.column_stack(
            [(ni.moment_body(b + h * e) - ni.moment_body(b - h * e)) / (2 * h) for e in np.eye(3)]
        )
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-9 * np.abs(jac).max())
        G = rng.normal(size=(3, 3))
        G = G + G.T
        for th in (0.1, 1.0, 2.5):
            _, tau, dtau = planar_wrench(ni, th, b.tolist(), G.tolist(), stiffness=True)
            d = 1e-6
            tp = planar_wrench(ni, th + d, b.tolist(), G.tolist())[1][2]
            tm = planar_wrench(ni, th - d, b.tolist(), G.tolist())[1][2]
            assert dtau == pytest.approx(
                (tp - tm) / (2 * d), rel=1e-5, abs=1e-9 * abs(tau[2]) + 1e-22
            )
    b = [0.05, 0.0, 0.0]
    assert (
        planar_wrench(ni, -math.pi / 2 + 0.1, b, np.zeros((3, 3)).tolist(), stiffness=True)[2] < 0
    )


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
        ((0, 0, 0), -math.pi / 2, (3, 0, 0, 0), False),  # one coil, 62 mT: below saturation
        ((0.004, -0.003, 0), 0.3, (0.5, -0.2, 1.0, 0.0), False),
        ((0.002, 0.001, 0), 0.2, (3, 0, 3, 0), False),  # two coils: 86 mT, 43 deg off-axis
        ((0, 0, 0), -1.25, (3, -3, 2, 0), True),  # x pair + y coil, 132 mT along the body
        ((-0.006, 0.005, 0), 2.0, (-3, 1.0, 2.0, -2.0), False),
        ((-0.006, 0.005, 0), 2.0, (0, -3, 3, 0), True),
    ],
)
def test_force_matches_independent_m_grad_b(rig, ni, pos, theta, cur, saturated):
    """F = (m . grad) B: the module's G @ m equals |m| dB/ds along m (finite differences of B
    in the test, step 20 um) within 2 %, below and at saturation (|m| = 8.075e-6 A m^2);
    torque is m x B; the plain-float planar path gives the same numbers."""
    pos = np.array(pos, dtype=float)
    F, tau = force_at(rig, ni, pos, theta, cur)
    f_ind, m_ind, b = _independent_force(rig, ni, pos, theta, cur)
    assert (np.linalg.norm(m_ind) >= ni.m_sat * (1 - 1e-12)) == saturated
    np.testing.assert_allclose(F, f_ind, rtol=0.02, atol=0.02 * np.linalg.norm(f_ind))
    np.testing.assert_allclose(tau, np.cross(m_ind, b), rtol=1e-9, atol=1e-20)
    B, G = rig.field_gradient(pos, cur)
    Fp, taup = magnetic_wrench_planar(ni, theta, B[0].tolist(), G[0].tolist())
    np.testing.assert_allclose(Fp, F, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(taup, tau, rtol=1e-12, atol=1e-24)


def test_default_rig_single_coil_pull(rig, ni):
    """Default rig, one coil at 3 A, Ni body facing it at the dish centre: 62.4 mT is below
    the long-axis onset (75 mT), so F = m dB/dx with m = V B/(mu0 Ny) = 6.76e-6 A m^2 and
    dB/dx = 4.14 T/m -> 28.0 uN (from the on-axis closed forms of test_default_coil_at_centre
    and Aharoni's Ny, to 1e-5); toward the coil, whatever the current's sign, no torque."""
    c = rig.coils[0]
    z = -float(c.centre_m @ c.axis)
    m_core = float(c.core_magnetisation(3.0)[0])
    bx = solenoid_axis_field(z, c.length_m, c.radius_m, c.turns * 3 / c.length_m)
    bx += solenoid_axis_field(z, c.core.length_m, c.core.radius_m, m_core)
    gx = solenoid_axis_gradient(z, c.length_m, c.radius_m, c.turns * 3 / c.length_m)
    gx += solenoid_axis_gradient(z, c.core.length_m, c.core.radius_m, m_core)
    expected = ni.volume_m3 * bx / (MU0 * ni.N[1]) * gx
    assert expected == pytest.approx(28.0e-6, rel=0.01)
    for k, (heading, sign) in enumerate(
        [(-math.pi / 2, (1, 0)), (math.pi / 2, (-1, 0)), (0.0, (0, 1)), (math.pi, (0, -1))]
    ):
        for s in (1.0, -1.0):
            cur = np.zeros(4)
            cur[k] = 3.0 * s
            F, tau = force_at(rig, ni, np.zeros(3), heading, cur)
            assert F[:2] @ np.array(sign) == pytest.approx(expected, rel=1e-5)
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
        ((0, 0, 0), 0.0, 30e-6),
        ((0, 0, 0), -math.pi / 2, 50e-6),
        ((0, 0, 0), math.pi / 4, 10e-6),
        ((0, 0, 0), 1.0, 10e-6),
        ((0.005, -0.003, 0), -math.pi / 2, 10e-6),
        ((0.005, -0.003, 0), math.pi / 4, 10e-6),
        ((-0.004, 0.006, 0), 0.0, 10e-6),
        ((-0.006, -0.004, 0), math.pi / 2, 10e-6),
    ],
)
def test_allocation_meets_feasible_request(rig, ni, pos, theta, fmag):
    """A feasible request along the robot's facing direction (-sin t, cos t) is produced
    within 2 % in magnitude and 1 deg in direction, with the field along the body's long
    axis to 1 deg (so the robot keeps facing the pull), within every limit. (Feasible with
    the field within 1 deg of the axis, from a constrained optimiser: up to 52 uN on a coil
    axis at the centre, 19 uN diagonally, ~17 uN 5-7 mm off-centre.)"""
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


def test_allocation_reaches_the_papers_forces(rig, ni):
    """The paper's operating forces are reachable: at the dish centre, along each coil axis,
    the allocation's largest pull (a 1 mN request) exceeds 50 uN (the unguided transport's
    ~50 uN; FACTS) with the field along the robot's axis, and a 25 uN request (the guided
    push) is met within 2 % anywhere on the coil axes within 2 mm of the centre."""
    for theta in (0.0, math.pi / 2, math.pi, -math.pi / 2):
        u = np.array([-math.sin(theta), math.cos(theta)])
        cur = allocate_currents(rig, ni, np.zeros(3), theta, 1e-3 * u)
        validate_currents(cur, rig.max_current_A, rig.total_max_current_A)
        F, _ = force_at(rig, ni, np.zeros(3), theta, cur)
        assert F[:2] @ u > 50e-6
        B = rig.field([0, 0, 0], cur)[0]
        assert abs(B[:2] @ u) > math.cos(math.radians(1.0)) * np.linalg.norm(B[:2])
    for s in (-2e-3, -1e-3, 1e-3, 2e-3):
        for pos, theta in (((0.0, s, Z_NI), 0.0), ((s, 0.0, Z_NI), -math.pi / 2)):
            u = np.array([-math.sin(theta), math.cos(theta)])
            cur = allocate_currents(rig, ni, np.array(pos), theta, 25e-6 * u)
            F, _ = force_at(rig, ni, np.array(pos), theta, cur)
            assert np.linalg.norm(F[:2]) == pytest.approx(25e-6, rel=0.02)


def test_allocation_infeasible_request_saturates(rig, ni):
    """1 mN is far beyond the rig (about 52 uN at most along a coil axis at the centre):
    the answer sits on the limits (a coil at 3 A or the 8 A total), stays within them, and
    pushes in the requested direction with more than one coil's 28.0 uN."""
    want = np.array([0.0, 1e-3])
    cur = allocate_currents(rig, ni, np.zeros(3), 0.0, want)
    validate_currents(cur, rig.max_current_A, rig.total_max_current_A)
    on_limit = np.isclose(np.abs(cur), 3.0).any() or np.isclose(np.abs(cur).sum(), 8.0)
    assert on_limit
    F, _ = force_at(rig, ni, np.zeros(3), 0.0, cur)
    single, _ = force_at(rig, ni, np.zeros(3), 0.0, [0, 0, 3.0, 0])
    assert single[1] == pytest.approx(28.0e-6, rel=0.01)
    assert F[1] > single[1] and abs(F[0]) < 1e-3 * F[1]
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


# ------------------------------------------------------------------------------ speed design


def _aligned_pull(rig, ni, bs, gs, currents):
    """In-plane pull (N) at each point for a current vector, the body turned to its field
    (where the aligning torque puts it within milliseconds). bs, gs: per-sheet basis."""
    a, _ = rig.amplitudes(currents)
    B = np.einsum("psi,s->pi", bs, a)
    G = np.einsum("psij,s->pij", gs, a)
    out = np.empty(len(B))
    for i in range(len(B)):
        th = math.atan2(B[i, 1], B[i, 0]) - math.pi / 2
        F, _ = magnetic_wrench_planar(ni, th, B[i].tolist(), G[i].tolist())
        out[i] = math.hypot(F[0], F[1])
    return out


def _min_drag():
    rig = rig_from_dict(_rig_dict(), "rig_default.yaml")
    return min(film_drag_N_s_m(load_robot(r), rig) for r in range(1, 8))


def test_speed_at_full_current_is_at_most_12_mm_s_over_the_camera_view(rig, ni):
    """Robot speed = pull / film drag (quasi-static; inertial time ~0.1 ms) must stay <= 12
    mm/s (the paper's tracker bound; FACTS) anywhere in the camera's view (7.9 x 6.3 mm) at
    full current, i.e. for every current vector the limits allow (3 A per coil, 8 A in
    total). Checked on a 17 x 13 grid over the whole view (edges and corners included) at all
    96 vertices of that set with the body turned to its field, at 12 headings at the vertices
    (any heading), and at 300 random points of the set's boundary, where the maximum of a
    nonlinear force can also lie. Drag from geometry.film_drag_N_s_m (the smallest of the 7
    robots); design target 11 mm/s (found: 9.6 mm/s, 80 uN at the view's corners)."""
    xs = np.linspace(-VIEW_HALF_M[0], VIEW_HALF_M[0], 17)
    ys = np.linspace(-VIEW_HALF_M[1], VIEW_HALF_M[1], 13)
    pts = np.array([[x, y, Z_NI] for x in xs for y in ys])
    bs, gs = rig.sheet_fields_and_gradients(pts)
    drag = _min_drag()
    verts = _vertices(3.0, 8.0)
    assert len(verts) == 96
    fmax = max(float(_aligned_pull(rig, ni, bs, gs, v).max()) for v in verts)
    rng = np.random.default_rng(6)
    for _ in range(300):
        x = rng.normal(size=4)
        x = _project_limits(x * (12.0 / np.abs(x).sum()), rig.max_current_A, 8.0)
        fmax = max(fmax, float(_aligned_pull(rig, ni, bs, gs, x).max()))
    edge = [
        i
        for i, p in enumerate(pts)
        if abs(abs(p[0]) - xs[-1]) < 1e-9 or abs(abs(p[1]) - ys[-1]) < 1e-9
    ]
    any_heading = 0.0
    for v in verts:
        a, _ = rig.amplitudes(v)
        B = np.einsum("psi,s->pi", bs[edge], a)
        G = np.einsum("psij,s->pij", gs[edge], a)
        for i in range(len(edge)):
            for th in np.linspace(0, math.pi, 12, endpoint=False):
                F, _ = magnetic_wrench_planar(ni, th, B[i].tolist(), G[i].tolist())
                any_heading = max(any_heading, math.hypot(F[0], F[1]))
    assert fmax / drag <= 11e-3
    assert any_heading / drag <= 12e-3
    assert fmax > 70e-6  # the design's headroom is real, not an empty grid


def test_workspace_ends_at_the_dish_wall_without_runaway(rig, ni):
    """Outside the view the pull grows towards the poles, but the dish wall (17.5 mm) stops
    the robot 7.5 mm short of a pole face: on the ring r = 17 mm (the body's centre against
    the wall) the largest aligned pull of any current vertex is finite, ~224 uN, i.e. < 40
    mm/s, while 8 mm from the centre it is < 15 mm/s."""
    drag = _min_drag()
    ang = np.linspace(0, 2 * math.pi, 73)[:-1]
    for r, limit in ((8e-3, 15e-3), (17e-3, 40e-3)):
        pts = np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full(len(ang), Z_NI)])
        bs, gs = rig.sheet_fields_and_gradients(pts)
        fmax = max(float(_aligned_pull(rig, ni, bs, gs, v).max()) for v in _vertices(3.0, 8.0))
        assert fmax / drag < limit
    assert fmax == pytest.approx(224e-6, rel=0.03)


# ------------------------------------------------------------------------------ field map


def test_field_map_interpolation_error_below_1e4(rig):
    """The physics step's field map (cubic Lagrange on a 0.5 mm grid in the Ni plane, plus the
    first-order height term) reproduces every sheet's B and G within 1e-4 of that sheet's
    |B| and |G| at random points of the dish (r <= 17.5 mm) and heights within +-20 um of the
    plane (measured: < 1e-5); with amplitudes it returns the combined field; points off the
    map are evaluated exactly."""
    fm = FieldMap(rig, Z_NI)
    rng = np.random.default_rng(9)
    n = 150
    r = 17.5e-3 * np.sqrt(rng.uniform(0, 1, n))
    ph = rng.uniform(0, 2 * math.pi, n)
    pts = np.column_stack([r * np.cos(ph), r * np.sin(ph), Z_NI + rng.uniform(-20e-6, 20e-6, n)])
    bs, gs = rig.sheet_fields_and_gradients(pts)
    worst_b = worst_g = 0.0
    for k, p in enumerate(pts):
        b, g = fm.sheet_fields(*p)
        worst_b = max(
            worst_b,
            float(np.max(np.linalg.norm(b - bs[k], axis=1) / np.linalg.norm(bs[k], axis=1))),
        )
        worst_g = max(
            worst_g,
            float(
                np.max(np.linalg.norm(g - gs[k], axis=(1, 2)) / np.linalg.norm(gs[k], axis=(1, 2)))
            ),
        )
    assert worst_b < 1e-4 and worst_g < 1e-4
    a, _ = rig.amplitudes([2.0, -1.0, 0.5, 3.0])
    B, G = fm.field_gradient(*pts[0], a)
    b, g = fm.sheet_fields(*pts[0])
    np.testing.assert_allclose(B, a @ b, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(G, np.einsum("s,sij->ij", a, g), rtol=1e-12, atol=1e-12)
    before = fm.exact_evaluations
    far = (0.0, 0.0, Z_NI + 1e-3)
    np.testing.assert_allclose(
        fm.field_gradient(*far, a)[0], rig.field(far, [2.0, -1.0, 0.5, 3.0])[0], rtol=1e-12
    )
    assert fm.exact_evaluations == before + 1


def test_field_map_is_continuous_across_cells(rig):
    """The interpolant is continuous across cell boundaries (the force has no jumps as the
    robot moves): just left and right of a grid line the field agrees to 1e-9 relative."""
    fm = FieldMap(rig, Z_NI)
    a, _ = rig.amplitudes([3.0, 0.0, 1.0, 0.0])
    xg = fm.x0 + fm.h * (fm.n // 2 + 3)
    for y in (0.3e-3, -1.7e-3):
        b1, g1 = fm.field_gradient(xg - 1e-12, y, Z_NI, a)
        b2, g2 = fm.field_gradient(xg + 1e-12, y, Z_NI, a)
        np.testing.assert_allclose(b1, b2, rtol=1e-9)
        np.testing.assert_allclose(g1, g2, rtol=1e-9, atol=1e-9 * np.abs(g1).max())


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
    """A valid entry builds; the axis is normalised to unit length; gain defaults to 1; a
    missing core is an air coil."""
    c = Coil.from_dict(GOOD, "rig.yaml: coils[0]")
    np.testing.assert_array_equal(c.axis, [1.0, 0.0, 0.0])
    assert c.core is None and c.core_gain(1.0) == 1.0
    d = {k: v for k, v in GOOD.items() if k != "gain"}
    assert Coil.from_dict(d, "x").gain == 1.0
    with pytest.raises(ValueError, match="axis"):
        _coil(axis=(0.0, 0.0, 0.0))
    cored = Coil.from_dict(dict(GOOD, core={"radius_m": 0.008, "length_m": 0.05}), "x")
    assert cored.core.offset_m == 0.0 and cored.core.saturation_T > 1.5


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
        ({"core": {"radius_m": 0.01, "length_m": 0.05}}, "core: radius_m"),  # not inside
        ({"core": {"radius_m": 0.005}}, "core: missing key 'length_m'"),
        ({"core": {"radius_m": 0.005, "length_m": 0.05, "mu": 3}}, "core: unknown key 'mu'"),
        (
            {"core": {"radius_m": 0.005, "length_m": 0.05, "relative_permeability": 0.5}},
            "relative_permeability",
        ),
        ({"core": {"radius_m": 0.005, "length_m": 0.05, "saturation_T": -1}}, "saturation_T"),
        ({"core": [0.005, 0.05]}, "core: expected a mapping"),
    ],
)
def test_bad_coil_config_names_key(change, key):
    """Missing, unknown, non-finite or non-positive entries (also inside a core, or a core
    wider than its winding) raise ConfigError naming the location and the key."""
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


def test_gain_scales_the_whole_coil_field(rig):
    """The per-coil calibration factor ``gain`` (what ``ufsmm-sim fit`` identifies) multiplies
    that coil's whole field, winding and core, at any current and point, and nothing else."""
    cfg = copy.deepcopy(_rig_dict())
    cfg["coils"][2]["gain"] = 0.8
    scaled = CoilSystem.from_config(cfg["coils"], cfg["total_max_current_A"], "x")
    pts = np.array([[0.001, -0.002, Z_NI], [0.003, 0.002, Z_NI]])
    for cur in ([0, 0, 2.7, 0], [0, 0, -0.3, 0]):
        np.testing.assert_allclose(scaled.field(pts, cur), 0.8 * rig.field(pts, cur), rtol=1e-12)
    np.testing.assert_allclose(
        scaled.field(pts, [1.0, 0, 0, 2.0]), rig.field(pts, [1.0, 0, 0, 2.0]), rtol=1e-12
    )
    assert scaled.geometry_key == rig.geometry_key  # maps are shared across gains
