"""``fit`` end to end on hidden parameters it never sees (issue 15).

Each draw (:func:`ufsmm_sim.twin.study.identification_draw`): hidden scales drawn from the
documented prior (:data:`ufsmm_sim.twin.params.PRIOR`: Ni moment x0.6-1.5, film gap x0.5-2,
friction x0.5-1.5, every coil gain but the reference x0.85-1.15; log-uniform), robot 6, the
wall and post sessions of :func:`ufsmm_sim.twin.excite.identification_plans` recorded on noisy
frames and tracked by the colour tracker (the fit sees tracked pose and force only), the fit
started from the default rig, and a held-out "check" session replayed free-running with the
fitted rig.

The draws are seeds 3000-3019 (:data:`SEEDS`), chosen after the code was frozen (commit
e2748e4, stage D's re-fitted friction profile): they were never used while the fit was
developed (seeds 0-19 and 700-719 were), and the test's first run on them is the acceptance
batch reported in the CHANGELOG (issue 15). Before, the test ran seeds 0-19, on which the fit
had been tuned, and six fresh draws (700-705) showed that its friction coverage did not hold
beyond them.

Oracles, all independent of the fit: the hidden truth, the objective's value at the truth
(the fit must not be worse than it by more than the objective's own jitter there), and the
robot's resolution (Table I: K x 6.17 um).
"""

from __future__ import annotations

import numpy as np
import pytest

from ufsmm_sim.parallel import map_tasks
from ufsmm_sim.twin import default_tracker_factory
from ufsmm_sim.twin.study import DrawConfig, identification_draw

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        default_tracker_factory() is None, reason="needs the colour tracker (ufsmm_sim.tracking)"
    ),
]

N_DRAWS = 20
SEEDS = range(3000, 3000 + N_DRAWS)  # chosen after the code was frozen: see the docstring
ISSUE_HIDDEN = {  # issue 15's case: Ni x0.8, film gap x1.3, friction x1.25, one gain x0.93
    "ni_moment_scale": 0.8,
    "coil_gain": (1.0, 1.0, 0.93, 1.0),
    "drag_scale": 1 / 1.3,
    "friction_scale": 1.25,
}


def _table(recs) -> str:
    lines = []
    for r in recs:
        errs = " ".join(f"{100 * e:+5.1f}" for e in r["rel_error"])
        cov = "".join("." if c else "X" for c in r["covered"])
        lines.append(
            f"seed {r['seed']:2d} err% {errs} cover {cov} cost {r['cost_fit']:.1f}/"
            f"{r['cost_truth']:.1f}+-{r['cost_truth_jitter']:.1f} held-out "
            f"{r['heldout_rmse_uN']:.2f} uN, {r['fit_seconds']:.0f} s"
        )
    return "\n".join(lines)


@pytest.fixture(scope="module")
def draws():
    # draws in parallel on every core, each fit inline: no nested pools
    return map_tasks(identification_draw, [DrawConfig(seed=s) for s in SEEDS])


def test_random_draws_are_identified_within_5_percent(draws):
    print(_table(draws))
    names = draws[0]["names"]
    assert names == [
        "ni_moment_scale", "coil_gain_1", "coil_gain_2", "coil_gain_3", "drag_scale", "friction"
    ]  # fmt: skip
    # every parameter is identifiable from these sessions, in every draw
    assert all(all(r["identifiable"]) for r in draws)
    good = [r["seed"] for r in draws if all(_within_5_percent_or_flagged(r))]
    assert len(good) >= 18, _table(draws)


def _within_5_percent_or_flagged(r) -> list[bool]:
    """Per parameter: within 5 % of the hidden value, or (friction only) reported by the fit
    as not determined to 5 % (a note and an interval wider than x0.95-1.05). Since the 60 nm
    film free motion sees friction only through mu W' / c (robot 6: ~1.9 um per frame per
    unit of log friction), below the objective's stick-slip jitter at 5 %; the Ni moment, the
    gains and the drag are held to 5 % without exception."""
    out = []
    for n, e, (lo, hi), f in zip(r["names"], r["rel_error"], r["ci95"], r["fitted"], strict=True):
        flagged = (
            n == "friction"
            and max(f / lo, hi / f) > 1.05
            and any(x.startswith("friction: 95 % interval") for x in r["notes"])
        )
        out.append(abs(e) < 0.05 or flagged)
    return out


def _coverage(draws) -> dict[str, int]:
    """Draws whose 95 % interval covers the hidden value, per parameter. At least 17 of 20
    is asserted: with a true 95 % coverage, 16 or fewer happen with probability ~1.6 %."""
    covered = np.array([r["covered"] for r in draws])  # (draws, parameters)
    return dict(zip(draws[0]["names"], covered.sum(axis=0).tolist(), strict=True))


def test_95_percent_intervals_cover_the_truth(draws):
    cov = _coverage(draws)
    cov.pop("friction")  # its own test below
    assert all(n >= 17 for n in cov.values()), (cov, _table(draws))


def test_friction_interval_covers_the_truth(draws):
    """Friction on its own: the weakest parameter (free motion sees it only through the speed
    offset mu W' / c, so it trades against the Ni / drag ratio at ~F_mag / (mu W') to one).
    Before the fit's stage D (a grid along friction's linearised profile) it came out biased
    upwards by 9.7-37.6 % in 9 draws and its interval covered the truth in 15 of 20; with a
    grid along the linearised profile (seeds 0-19): 18 of 20, errors -1.0 to +30.3 %, but
    on fresh draws (700-705) 3 of 6 missed (+28 to +50 %). With the others re-fitted at each
    grid point (measured 2026-12-17 on seeds 3000-3019, the acceptance batch): 20 of 20,
    errors +0.0 to +15.3 % (median +2.9 %), median interval half-width 15 %."""
    cov = _coverage(draws)
    assert cov["friction"] >= 17, (cov, _table(draws))


def test_fit_is_never_worse_than_the_truth_beyond_the_objectives_noise(draws):
    """The global-optimum oracle: the fit's cost <= the cost at the hidden truth + 3 x the
    objective's jitter there (its spread under 0.3 % perturbations of the truth: the twin's
    stick-slip roughness). The fit of issue 15 stopped at 18 x the truth's cost."""
    for r in draws:
        assert r["cost_fit"] <= r["cost_truth"] + 3 * r["cost_truth_jitter"], _table([r])


def test_heldout_force_rmse_is_below_the_resolution(draws):
    for r in draws:
        assert r["heldout_frames"] > 30
        assert r["heldout_rmse_uN"] < r["resolution_uN"], _table([r])
    # and the default rig was not already there
    assert np.median([r["heldout_rmse_default_uN"] for r in draws]) > 1.0


def test_the_issues_local_minimum_is_escaped():
    """Issue 15's hidden values: the staged fit reaches the truth's cost, every parameter
    within 5 % and covered by its interval, the held-out force under the resolution.

    Until the 60 nm film this also asserted that the joint fit from the default rig (the
    first version's method) stops in the Ni / drag / friction valley at > 3 x the truth's
    cost. On the current physics and the re-sized plans it does not: measured (seed 100)
    cost 2.19 against the truth's 2.14 +- 0.5, Ni +2.1 %, drag +2.0 %, friction +9.0 %
    (staged: +0.3 %, +0.7 %, -3.4 %), stopping on its own tolerance after 9 iterations, so
    that contrast is no longer a property of the problem and is not asserted."""
    r = identification_draw(DrawConfig(seed=100, hidden=ISSUE_HIDDEN, workers=2))
    print(_table([r]))
    assert np.all(np.abs(r["rel_error"]) < 0.05)
    assert all(r["covered"])
    assert r["cost_fit"] <= r["cost_truth"] + 3 * r["cost_truth_jitter"]
    assert r["heldout_rmse_uN"] < r["resolution_uN"]
