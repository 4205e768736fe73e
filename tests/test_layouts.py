"""Generated layouts: deterministic, valid, feasible for the planner, inside the documented
ranges, and each kind has the geometry its name promises (checked independently of the
generator: collinear equally spaced rows, square corners, right-angled L's, goals flush with
a block face, a gap of 850-1300 um crossed by the push)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import ufsmm_sim.layouts as layouts
from tests.conftest import REPO
from ufsmm_sim import convex as cv
from ufsmm_sim.catalog import load_robot
from ufsmm_sim.layouts import KINDS, LayoutError, draw_layout, plan_check, to_yaml
from ufsmm_sim.scenario_spec import load_scenario

UM = 1e-6


def _load(tmp_path, doc):
    p = tmp_path / f"{doc['name']}.yaml"
    p.write_text(to_yaml(doc))
    return load_scenario(p)


def _outline(spec) -> np.ndarray:
    v = cv.ccw(np.asarray(spec.outline_m()))
    return v - cv.centroid(v)


def _check_ranges(doc, sc) -> None:
    """The documented ranges (module docstring of ufsmm_sim.layouts)."""
    assert 1 <= len(sc.scene.parts) <= 6
    r = load_robot(doc["robot"])
    rng_y, res_y = r.range_N[1] * 1e6, r.resolution_N[1] * 1e6
    lo, hi = max(0.15 * rng_y, 3 * res_y, 1.5), 0.5 * rng_y
    assert lo - 0.25 <= doc["threshold_uN"] <= hi + 0.25
    assert doc["threshold_axis"] in ("y", "magnitude")
    assert 1000 <= doc["controller"]["travel_speed_um_s"] <= 2000
    assert 300 <= doc["controller"]["push_speed_um_s"] <= 1000
    for p in sc.scene.parts:
        assert p.thickness_m == pytest.approx(70e-6) and p.density_kg_m3 == 1190.0
        v = _outline(p)
        if p.shape == "square":
            assert 150e-6 <= p.size_m[0] <= 300e-6
        elif p.shape == "rectangle":
            assert all(150e-6 <= a <= 300e-6 for a in p.size_m)
            assert abs(p.size_m[0] - p.size_m[1]) >= 40e-6 - 0.2e-6
        elif len(v) == 3:  # equilateral triangle, side 180-300 um
            sides = np.hypot(*(np.roll(v, -1, 0) - v).T)
            assert np.ptp(sides) < 0.5e-6 and 180e-6 - 0.5e-6 <= sides[0] <= 300e-6 + 0.5e-6
        else:  # an L: six vertices, bounding box 180-300 um a side
            assert len(v) == 6 and not cv.is_convex(v)
            ext = np.ptp(v, 0)
            assert np.all((ext >= 180e-6 - 0.5e-6) & (ext <= 300e-6 + 0.5e-6))
    for t in sc.tasks:
        if t.kind == "push":
            # um -> m in the loader: 40 um reads as 3.9999999999999996e-05 m
            assert 40e-6 - 1e-15 <= t.tolerance_m <= 60e-6 + 1e-15


def _check_kind(kind, sc) -> None:
    goals = [np.array(t.goal_m) for t in sc.tasks if t.kind == "push"]
    blocks = {o.name: o for o in sc.scene.obstacles}
    if kind == "row":
        assert 2 <= len(goals) <= 5
        d = np.diff(np.array(goals), axis=0)
        assert np.allclose(np.hypot(*d.T), np.hypot(*d[0]), atol=0.5e-6)
        u = d[0] / np.hypot(*d[0])
        assert np.all(np.abs(d[:, 0] * u[1] - d[:, 1] * u[0]) < 0.5e-6)  # collinear
    elif kind == "square":
        g = np.array(goals)
        assert len(g) == 4
        dist = sorted(np.hypot(*(g[i] - g[j])) for i in range(4) for j in range(i + 1, 4))
        side = dist[0]
        assert 450e-6 - 1e-6 <= side
        assert np.allclose(dist[:4], side, atol=1e-6)
        assert np.allclose(dist[4:], side * math.sqrt(2), atol=1e-6)
    elif kind == "l_shape":
        c, a, b = goals
        # right angle at the corner part, to the file's 0.1 um rounding of the goals (an
        # angle error up to ~0.1 um / 400 um = 2.5e-4 rad; an absolute 1e-12 m^2 on the dot
        # product was tighter than that rounding and failed on an l_shape draw)
        cos = np.dot(a - c, b - c) / (np.hypot(*(a - c)) * np.hypot(*(b - c)))
        assert abs(cos) < 1e-3
        assert np.hypot(*(a - c)) == pytest.approx(np.hypot(*(b - c)), abs=1e-6)
        assert np.hypot(*(a - c)) >= 400e-6 - 1e-6
    elif kind in ("against_obstacle", "transport"):
        name = "block" if kind == "against_obstacle" else "dock"
        o = blocks[name]
        box = cv.transform(
            np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array(o.size_m) / 2, o.pose
        )
        by_name = {p.name: p for p in sc.scene.parts}
        for t in sc.tasks:
            if t.kind != "push":
                continue
            # flush with the face (part heading along the block's): 3-15 um clear
            part = cv.transform(_outline(by_name[t.part]), (*t.goal_m, o.pose[2]))
            gap = cv.separation(part, box)
            assert 2.9e-6 <= gap <= 15.1e-6, gap
            if kind == "transport":
                start = np.array(by_name[t.part].pose[:2])
                assert 2.0e-3 - 1e-6 <= np.hypot(*(np.array(t.goal_m) - start)) <= 4.0e-3 + 1e-6
    elif kind == "through_gap":
        b1, b2 = blocks["block1"], blocks["block2"]
        p1 = cv.transform(
            np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array(b1.size_m) / 2, b1.pose
        )
        p2 = cv.transform(
            np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array(b2.size_m) / 2, b2.pose
        )
        gap = cv.separation(p1, p2)
        assert 850e-6 - 1e-6 <= gap <= 1300e-6 + 1e-6
        (t,) = [t for t in sc.tasks if t.kind == "push"]
        part = next(p for p in sc.scene.parts if p.name == t.part)
        seg = np.array([part.pose[:2], t.goal_m])
        # the push line crosses the line joining the blocks' centres between them
        c1, c2 = np.array(b1.pose[:2]), np.array(b2.pose[:2])
        m = (c1 + c2) / 2
        axis = np.array([-(c2 - c1)[1], (c2 - c1)[0]])
        assert np.dot(seg[0] - m, axis) * np.dot(seg[1] - m, axis) < 0


def test_same_kind_and_seed_give_the_same_file():
    a, b = to_yaml(draw_layout("transport", 7)), to_yaml(draw_layout("transport", 7))
    assert a == b
    assert to_yaml(draw_layout("transport", 8)) != a


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["row", "through_gap"])
def test_generated_layout_is_valid_feasible_and_in_range(tmp_path, kind):
    doc = draw_layout(kind, 0)
    sc = _load(tmp_path, doc)
    assert plan_check(sc) is None
    _check_ranges(doc, sc)
    _check_kind(kind, sc)


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_on_many_seeds(tmp_path, kind):
    """Five seeds of every kind: loads (the geometry checks), the planner finds every push
    and route, the ranges hold, the kind's geometry holds."""
    for seed in range(1, 6):
        doc = draw_layout(kind, seed)
        sc = _load(tmp_path, doc)
        assert plan_check(sc) is None
        _check_ranges(doc, sc)
        _check_kind(kind, sc)


def test_infeasible_draws_are_rejected_not_written(monkeypatch):
    """The generator redraws when the planner refuses (here: the first three draws), and
    gives up with a reason after MAX_TRIES refusals."""
    calls = []

    def refuse_three(sc):
        calls.append(sc.name)
        return "refused for the test" if len(calls) <= 3 else None

    monkeypatch.setattr(layouts, "plan_check", refuse_three)
    doc = draw_layout("row", 0)
    assert len(calls) == 4
    assert doc["_comment"].endswith("(draw " + doc["_comment"].split("(draw ")[1])
    draw_no = int(doc["_comment"].split("(draw ")[1].rstrip(")"))
    assert draw_no >= 4
    monkeypatch.setattr(layouts, "plan_check", lambda sc: "never feasible")
    monkeypatch.setattr(layouts, "MAX_TRIES", 5)
    with pytest.raises(LayoutError, match="no feasible row layout for seed 0 in 5 draws"):
        draw_layout("row", 0)


def test_plan_check_refuses_a_goal_the_robot_cannot_reach(tmp_path):
    from tests.test_autopilot import POCKET

    p = tmp_path / "pocket.yaml"
    p.write_text(POCKET)
    why = plan_check(load_scenario(p))
    assert why is not None and why.startswith("task 1: no straight push reaches the goal")


@pytest.mark.slow
def test_generate_cli(tmp_path):
    out = tmp_path / "g.yaml"
    cmd = [sys.executable, "-m", "ufsmm_sim.cli", "generate"]
    r = subprocess.run(
        [*cmd, "through_gap", "--seed", "3", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert r.returncode == 0, r.stderr
    assert out.read_text() == to_yaml(draw_layout("through_gap", 3))
    assert load_scenario(out).name == "through_gap_3"
    r = subprocess.run(
        [*cmd, "hexagon", "--out", str(out)], capture_output=True, text=True, cwd=REPO
    )
    assert r.returncode == 2 and "invalid choice: 'hexagon'" in r.stderr
    r = subprocess.run(
        [*cmd, "row", "--out", str(tmp_path / "g.txt")], capture_output=True, text=True, cwd=REPO
    )
    assert r.returncode == 2 and "does not end in .yaml or .yml" in r.stderr
