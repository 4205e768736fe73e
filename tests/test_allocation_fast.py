"""WarmAllocator (issue 18, env speed) against the full solver ``allocate_currents``.

Request sequences are drawn at random like an env's: robot 2's Ni centre in a 2 mm disc around
the dish centre, a random walk of 25 um and 0.05 rad per 40 Hz step, pulls of 1-18 uN along
the body's long axis (the only direction the actuation law requests), now and then from the
other end. Forces are checked with the physics' own forward model (:func:`force_at`: the coil
fields and the soft magnet's wrench), not with the solver's residuals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.geometry import ni_magnet, robot_shape
from ufsmm_sim.magnetics import allocate_currents, force_at
from ufsmm_sim.magnetics.allocation import WarmAllocator

ACCEPT_TOL = 1e-4  # WarmAllocator's default: along-track error / |F|
CROSS_WEIGHT = 10.0  # the solvers' weight of the cross-track error


@pytest.fixture(scope="module")
def setup():
    rig = load_rig()
    robot = load_robot(2)
    magnet = ni_magnet(robot, rig.fitted.ni_moment_scale)
    return rig.coils, magnet, robot_shape(robot).ni_centre_m[2]


def _sequences(z: float, n_seq: int, n_steps: int, seed: int):
    """Yield lists of (position (3,), heading, force (2,)) like an env's requests."""
    rng = np.random.default_rng(seed)
    for _ in range(n_seq):
        r, a = 2e-3 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        p = np.array([r * math.cos(a), r * math.sin(a), z])
        th, f, end = rng.uniform(-math.pi, math.pi), rng.uniform(1e-6, 18e-6), 1.0
        seq = []
        for _ in range(n_steps):
            p = p.copy()
            p[:2] += rng.normal(0.0, 25e-6, 2)
            th += rng.normal(0.0, 0.05)
            f = float(np.clip(f + rng.normal(0.0, 1e-6), 1e-6, 18e-6))
            if rng.uniform() < 0.05:
                end = -end  # back up: a pull from the other end of the body
            seq.append((p, th, end * f * np.array([-math.sin(th), math.cos(th)])))
        yield seq


def _force_errors(coils, magnet, p, th, req, currents) -> tuple[float, float]:
    """(along-track error, cross-track error) / |F| of ``currents`` by the forward model."""
    F, _ = force_at(coils, magnet, p, th, currents)
    n = float(np.hypot(*req))
    u = req / n
    v = np.array([-u[1], u[0]])
    return abs(float(F[:2] @ u) / n - 1.0), abs(float(F[:2] @ v)) / n


def test_warm_answers_meet_the_request_and_fallbacks_equal_the_full_solver(setup):
    coils, magnet, z = setup
    cap, total = coils.max_current_A, coils.total_max_current_A
    alloc = WarmAllocator(coils, magnet, n_starts=2, max_iter=10)
    n_warm = n_calls = 0
    worst_along = worst_cross = 0.0
    for seq in _sequences(z, n_seq=6, n_steps=30, seed=11):
        alloc.reset()
        for p, th, req in seq:
            before = dict(alloc.stats)
            x = alloc(p, th, req)
            n_calls += 1
            assert np.all(np.abs(x) <= cap + 1e-12) and np.abs(x).sum() <= total * (1 + 1e-12)
            if alloc.stats["warm"] > before["warm"]:
                n_warm += 1
                along, cross = _force_errors(coils, magnet, p, th, req, x)
                worst_along, worst_cross = max(worst_along, along), max(worst_cross, cross)
                assert along < ACCEPT_TOL, (along, p, th, req)
                assert cross < ACCEPT_TOL / CROSS_WEIGHT, (cross, p, th, req)
            else:
                full = allocate_currents(
                    coils, magnet, p, th, req, n_starts=2, max_iter=10, basis=alloc.basis(p)
                )
                np.testing.assert_array_equal(x, full)
    print(
        f"\nwarm {n_warm}/{n_calls}; worst warm errors: along {worst_along:.1e}, "
        f"cross {worst_cross:.1e}"
    )
    # first calls (6) and reversals (~5 %) take the full solver; nearly all others are warm
    assert n_warm >= 0.8 * n_calls
    assert alloc.stats["calls"] == n_calls


def test_first_call_reversal_and_infeasible_requests_take_the_full_solver(setup):
    coils, magnet, z = setup
    alloc = WarmAllocator(coils, magnet, n_starts=2, max_iter=10)
    p, th = np.array([0.4e-3, -0.3e-3, z]), 0.7
    axis = np.array([-math.sin(th), math.cos(th)])

    def full(req):
        return allocate_currents(
            coils, magnet, p, th, req, n_starts=2, max_iter=10, basis=alloc.basis(p)
        )

    np.testing.assert_array_equal(alloc(p, th, 8e-6 * axis), full(8e-6 * axis))  # first call
    assert alloc.stats == {"calls": 1, "warm": 0, "fallback": 1}
    alloc(p, th, 9e-6 * axis)
    assert alloc.stats["warm"] == 1  # a nearby request: warm
    np.testing.assert_array_equal(alloc(p, th, -6e-6 * axis), full(-6e-6 * axis))  # reversal
    assert alloc.stats["fallback"] == 2
    alloc(p, th, 7e-6 * axis)  # back to the first end: its own warm start
    assert alloc.stats["warm"] == 2
    # 80 uN is beyond the 8 A supply here (it reaches ~11-39 uN along the heading within
    # 2.5 mm of the centre): the warm refinement cannot meet it, the full solver's
    # saturated answer is returned
    alloc(p, th, -7e-6 * axis)
    assert alloc.stats["warm"] == 3
    big = -80e-6 * axis
    x = alloc(p, th, big)
    assert alloc.stats["fallback"] == 3
    np.testing.assert_array_equal(x, full(big))
    along, _ = _force_errors(coils, magnet, p, th, big, x)
    assert along > ACCEPT_TOL  # really infeasible
    np.testing.assert_array_equal(alloc(p, th, big), full(big))  # again: straight to it
    assert alloc.stats["fallback"] == 4
    assert np.array_equal(alloc(p, th, np.zeros(2)), np.zeros(coils.n))  # zero request


def test_deterministic_per_call_sequence_and_reset(setup):
    coils, magnet, z = setup
    seq = next(_sequences(z, n_seq=1, n_steps=20, seed=5))
    a = WarmAllocator(coils, magnet, n_starts=2, max_iter=10)
    b = WarmAllocator(coils, magnet, n_starts=2, max_iter=10)
    xa = [a(*req) for req in seq]
    xb = [b(*req) for req in seq]
    a.reset()
    xa2 = [a(*req) for req in seq]
    for u, v, w in zip(xa, xb, xa2, strict=True):
        np.testing.assert_array_equal(u, v)
        np.testing.assert_array_equal(u, w)


def test_bad_input_is_refused(setup):
    coils, magnet, z = setup
    alloc = WarmAllocator(coils, magnet)
    with pytest.raises(ValueError, match="force_N"):
        alloc(np.array([0.0, 0.0, z]), 0.0, [np.nan, 1e-6])
    with pytest.raises(ValueError, match="position_m"):
        alloc(np.array([0.0, 0.0]), 0.0, [0.0, 1e-6])
    with pytest.raises(ValueError, match="heading_rad"):
        alloc(np.array([0.0, 0.0, z]), math.inf, [0.0, 1e-6])
    with pytest.raises(ValueError, match="accept_tol"):
        WarmAllocator(coils, magnet, accept_tol=0.0)
    with pytest.raises(ValueError, match="max_fraction"):
        WarmAllocator(coils, magnet, max_fraction=1.5)


def _random_pose_currents(rng, coils, z):
    """A point within 3 mm of the dish centre, a heading, and currents within the limits
    (some cores saturating: up to the per-coil cap, scaled into the total)."""
    r, a = 3e-3 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
    p = np.array([r * math.cos(a), r * math.sin(a), z])
    x = rng.uniform(-1.0, 1.0, coils.n) * coils.max_current_A
    total = coils.total_max_current_A
    if total is not None and np.abs(x).sum() > total:
        x *= total / np.abs(x).sum()
    return p, rng.uniform(-math.pi, math.pi), x


def test_solver_model_equals_the_physics_forward_model_and_its_jacobian(setup):
    """The solver's per-coil precombined model (:class:`_Model`) against the physics' own
    forward model (:func:`force_at`: per-sheet fields, core law, soft magnet) at random poses
    and currents, and its analytic Jacobian against central differences of that model."""
    from ufsmm_sim.magnetics.allocation import _Model
    from ufsmm_sim.magnetics.softmagnet import rot_z

    coils, magnet, z = setup
    rng = np.random.default_rng(23)
    for _ in range(20):
        p, th, x = _random_pose_currents(rng, coils, z)
        model = _Model(coils, magnet, coils.basis(p), rot_z(th))
        B, F, dB, dF = model.evaluate(x)
        F_ref, _ = force_at(coils, magnet, p, th, x)
        B_ref, _ = coils.field_gradient(p, x)
        np.testing.assert_allclose(F, F_ref, rtol=0, atol=1e-9 * np.linalg.norm(F_ref))
        np.testing.assert_allclose(B, B_ref[0], rtol=0, atol=1e-9 * np.linalg.norm(B_ref))
        Bk, Fk = model.forces(np.stack([x, 0.5 * x]))
        np.testing.assert_allclose(Fk[0], F, rtol=0, atol=1e-12 * np.linalg.norm(F))
        np.testing.assert_allclose(Bk[0], B, rtol=0, atol=1e-12 * np.linalg.norm(B))
        h = 1e-4  # A
        for k in range(coils.n):
            e = np.zeros(coils.n)
            e[k] = h
            Bp, Fp = model.forces(np.stack([x + e, x - e]))
            fd_F, fd_B = (Fp[0] - Fp[1]) / (2 * h), (Bp[0] - Bp[1]) / (2 * h)
            np.testing.assert_allclose(dF[k], fd_F, rtol=0, atol=1e-5 * np.abs(dF).max())
            np.testing.assert_allclose(dB[k], fd_B, rtol=0, atol=1e-6 * np.abs(dB).max())


def test_warm_basis_from_the_field_map_is_within_its_stated_error(setup):
    """WarmAllocator reads the per-sheet basis from the physics' field map: within 1e-5 of
    each sheet's |B| and |G| of the exact model (the map's stated accuracy) at random points
    of the camera view."""
    coils, magnet, z = setup
    alloc = WarmAllocator(coils, magnet)
    rng = np.random.default_rng(4)
    for _ in range(30):
        p = np.array([*rng.uniform(-3e-3, 3e-3, 2), z])
        got, exact = alloc.basis(p), coils.basis(p)
        for s in range(coils.n_sheets):
            b, g = np.linalg.norm(exact.B[s]), np.linalg.norm(exact.G[s])
            assert np.max(np.abs(got.B[s] - exact.B[s])) <= 1e-5 * b
            assert np.max(np.abs(got.G[s] - exact.G[s])) <= 1e-5 * g


def test_compiled_projection_equals_the_numpy_projection():
    """The kernel's projection onto the current limits against the numpy one (which
    tests/test_magnetics.py checks against its definition) on random points, inside and
    outside the per-coil box and the total-current ball."""
    from ufsmm_sim.magnetics import allocation_kernel
    from ufsmm_sim.magnetics.allocation import _project_limits

    rng = np.random.default_rng(8)
    cap = np.array([3.0, 3.0, 2.5, 3.0])
    for _ in range(300):
        y = rng.normal(0.0, rng.choice([0.5, 2.0, 6.0]), 4)
        for total in (None, 8.0, 4.0):
            want = _project_limits(y, cap, total)
            got = allocation_kernel.project_limits(y, cap, -1.0 if total is None else total)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
