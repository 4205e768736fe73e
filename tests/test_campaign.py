"""Campaigns: generated layouts on the process pool (CI: 20 runs, every kind) and on Ray (4 of
them through a local instance), with the contract's records, aggregates and outputs.

A run is a function of (kind, seed) only, so the same pairs give the same records on the pool
and on Ray, wall time aside. The success-rate acceptance (>= 95% over 200 layouts) is the
benchmark ``benchmarks/campaign_acceptance.py`` (result in ``benchmarks/results/``); here the
20-run slice must reach 90%: with a true rate of 95%, 3 or more failures in 20 happen 7.5% of
the time (binomial), 4 or more 1.6%.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tests.conftest import REPO
from ufsmm_sim.campaign import (
    RECORD_KEYS,
    merge_campaigns,
    parse_kinds,
    parse_seeds,
    run_campaign,
    wilson,
)
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.layouts import KINDS

PAIRS = [(k, s) for s in (0, 1, 2) for k in KINDS] + [("row", 3), ("l_shape", 3)]
RAY_PAIRS = [("row", 0), ("through_gap", 1), ("transport", 0), ("square", 1)]


def test_wilson_interval_by_hand():
    """Wilson 95% for 19/20: centre (p + z^2/2n) / (1 + z^2/n) = 0.8776, half-width
    z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n) = 0.1137: (0.7639, 0.9911)."""
    lo, hi = wilson(19, 20)
    assert lo == pytest.approx(0.7639, abs=1e-4) and hi == pytest.approx(0.9911, abs=1e-4)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)
    assert wilson(190, 200)[0] == pytest.approx(0.9104, abs=1e-4)


def test_seed_and_kind_arguments():
    assert parse_seeds("0:200") == list(range(200))
    assert parse_seeds("7") == [7] and parse_seeds("1,5") == [1, 5]
    for bad in ("5:3", "-1:2", "a:b", ""):
        with pytest.raises(ConfigError, match="expected A:B"):
            parse_seeds(bad)
    assert parse_kinds("all") == list(KINDS)
    with pytest.raises(ConfigError, match="'rows'"):
        parse_kinds("row,rows")
    r = subprocess.run(
        [sys.executable, "-m", "ufsmm_sim.cli", "campaign", "--seeds", "3:1", "--out", "x"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert r.returncode == 2 and "argument --seeds: '3:1' is not a seed range" in r.stderr


@pytest.fixture(scope="module")
def pool_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign_pool")
    return out, run_campaign([], [], out, pairs=PAIRS)


@pytest.mark.slow
def test_campaign_on_the_process_pool(pool_campaign):
    out, c = pool_campaign
    runs = c["runs"]
    assert c["engine"] == "processes" and len(runs) == 20
    assert [(r["kind"], r["seed"]) for r in runs] == PAIRS
    assert json.loads((out / "campaign.json").read_text())["runs"] == runs
    for r in runs:
        assert tuple(r)[: len(RECORD_KEYS)] == RECORD_KEYS
        if r["success"]:
            assert r["failure_reasons"] == [] and r["violations"] == 0
            assert r["placement_error_um"] <= 60.0  # tolerances are 40-60 um
            assert r["max_true_force_uN"] < r["threshold_uN"]
            # passing runs stay light: the scenario and its summary
            kept = {p.name for p in (out / r["run_dir"]).iterdir()}
            assert kept == {"scenario.yaml", "summary.json"}
        else:
            assert r["failure_reasons"], r  # every failure has a reason
            kept = {p.name for p in (out / r["run_dir"]).iterdir()}
            assert {"scenario.yaml", "summary.json", "log.csv", "autopilot.log"} <= kept
        size = sum(p.stat().st_size for p in (out / r["run_dir"]).rglob("*") if p.is_file())
        assert size < 5e6  # light outputs: no session, no video
    agg = c["aggregate"]
    k = sum(r["success"] for r in runs)
    assert agg["overall"]["successes"] == k and agg["overall"]["runs"] == 20
    assert agg["overall"]["ci95"] == [round(v, 4) for v in wilson(k, 20)]
    assert set(agg["by_kind"]) == set(KINDS)
    assert sum(g["runs"] for g in agg["by_kind"].values()) == 20
    assert agg["overall"]["failures_without_reason"] == 0
    assert k >= 18, [r["failure_reasons"] for r in runs if not r["success"]]
    md = (out / "campaign.md").read_text()
    assert all(f"| {kind} |" in md for kind in KINDS) and "| **all** |" in md
    assert (out / "campaign.png").stat().st_size > 10_000


@pytest.mark.slow
def test_ray_gives_the_same_records_as_the_pool(pool_campaign, tmp_path):
    ray = pytest.importorskip("ray", reason="needs ray (pip install 'ufsmm-sim[ray]')")
    _, c = pool_campaign
    by_pair = {(r["kind"], r["seed"]): r for r in c["runs"]}
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        cr = run_campaign([], [], tmp_path, pairs=RAY_PAIRS, ray_address="auto")
    finally:
        ray.shutdown()
    assert cr["engine"] == "ray" and len(cr["runs"]) == 4
    for r in cr["runs"]:
        p = by_pair[(r["kind"], r["seed"])]
        a = {k: v for k, v in r.items() if k != "wall_time_s"}
        b = {k: v for k, v in p.items() if k != "wall_time_s"}
        assert a == b, (r["kind"], r["seed"])
        assert math.isfinite(r["wall_time_s"])


@pytest.mark.slow
def test_slices_merged_are_judged_as_one_campaign(pool_campaign):
    """The pool campaign cut into two slices and merged back: the same runs and the same
    aggregate as the campaign run whole; a pair in two slices, or slices of two versions,
    are refused."""
    _, c = pool_campaign
    half = len(c["runs"]) // 2
    slices = [{**c, "runs": c["runs"][:half]}, {**c, "runs": c["runs"][half:]}]
    m = merge_campaigns(slices)
    assert m["runs"] == c["runs"] and m["aggregate"] == c["aggregate"]
    assert m["wall_time_s"] == pytest.approx(2 * c["wall_time_s"], abs=0.02)
    with pytest.raises(ValueError, match="occurs in two slices"):
        merge_campaigns([c, slices[0]])
    with pytest.raises(ValueError, match="different versions"):
        merge_campaigns([slices[0], {**slices[1], "version": "0.0.9"}])
