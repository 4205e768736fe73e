"""Scenario files (validation with file/line/key) and the runner end to end.

The acceptance runs are the paper's experiments: square assembly (Fig. 8a) must place four
parts within 50 um with no frame above 3 uN of *true* force on seeds 0-4, and the transport
(Fig. 7) must stay under its 20 uN threshold with guiding and exceed it clearly without.
The autopilot sees only camera frames (tracker + part detector); truth only scores.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap

import cv2
import pytest

from tests.conftest import REPO
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.geometry import film_drag_N_s_m
from ufsmm_sim.scenario import LOG_COLUMNS, SUMMARY_KEYS, run_scenario
from ufsmm_sim.scenario_spec import load_scenario, resolve_scenario_path, shipped_scenarios

MINI = """\
schema_version: 1
name: mini_push
robot: 3
seed: 0
duration_s: 20
threshold_uN: 3.0
start_pose: {x_um: 0, y_um: -1200, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: 0, y_um: 0, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}
"""


def write(tmp_path, text: str, name: str = "s.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_shipped_scenarios_load():
    names = set(shipped_scenarios())
    assert {"square_assembly.yaml", "transport.yaml", "obstacle_assembly.yaml"} <= names
    for path in shipped_scenarios().values():
        sc = load_scenario(path)
        assert sc.tasks and sc.threshold_N > 0


def test_bare_name_resolves_to_shipped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert (
        resolve_scenario_path("square_assembly.yaml") == shipped_scenarios()["square_assembly.yaml"]
    )
    with pytest.raises(ConfigError, match="not found"):
        resolve_scenario_path("nope.yaml")


@pytest.mark.parametrize(
    "change, match",
    [
        (
            ("threshold_uN: 3.0", "threshold_uN: 3.0\ncolour: red"),
            r"s\.yaml:\d+: colour: unknown key 'colour'",
        ),
        (
            ("robot: 3", "robot: 9"),
            r"s\.yaml:3: robot: value 9 is not allowed; expected one of \[1, 2, 3",
        ),
        (("threshold_uN: 3.0", "threshold_uN: -1"), r"s\.yaml:6: threshold_uN: value -1"),
        (
            ("push: P", "push: Q"),
            r"tasks\.0\.push: value 'Q' is not allowed; expected a part name \['P'\]",
        ),
        (("schema_version: 1", "schema_version: 2"), "schema_version: value 2"),
        (("shape: square", "shape: hexagon"), r"parts\.0\.shape: value 'hexagon' is not allowed"),
        (("tolerance_um: 50", "tolerance_um: 50, speed: 3"), r"tasks\.0\.speed: unknown key"),
        (
            ("{x_um: 0, y_um: -1200, theta_deg: 0}", "{x_um: 0}"),
            r"start_pose: missing key\(s\) \['y_um'\]",
        ),
    ],
)
def test_invalid_scenarios_name_file_line_key(tmp_path, change, match):
    p = write(tmp_path, MINI.replace(*change))
    with pytest.raises(ConfigError, match=match):
        load_scenario(p)


@pytest.mark.parametrize(
    "change, match",
    [
        (
            ("pose: {x_um: 0, y_um: 0, theta_deg: 0}", "pose: {x_um: 3900, y_um: 0, theta_deg: 0}"),
            r"s\.yaml:9: parts\.0\.pose: value \{x_um: 3900, y_um: 0, theta_deg: 0\} is not "
            r"allowed: part P's outline reaches \(3975, -75\) um; allowed: inside the camera "
            r"view, \|x\| <= 3949 um and \|y\| <= 3159 um",
        ),
        (
            (
                "pose: {x_um: 0, y_um: 0, theta_deg: 0}",
                "pose: {x_um: 20000, y_um: 0, theta_deg: 0}",
            ),
            r"parts\.0\.pose: .* outside the dish \(radius 17500 um\)",
        ),
        (
            (
                "tasks:",
                "obstacles:\n  - {name: wall, size_um: [600, 200], pose: {x_um: 0, y_um: 500}}\ntasks:",
            ),
            r"s\.yaml:\d+: tasks\.0\.to: value \{x_um: 0, y_um: 500\} is not allowed: part P at "
            r"this goal lies inside obstacle wall; allowed: goals whose part fits beside",
        ),
        (
            (
                "tasks:",
                "  - {name: Q, shape: square, size_um: [150], pose: {x_um: 100, y_um: 0}}\ntasks:",
            ),
            r"s\.yaml:9: parts\.0\.pose: .* part P overlaps part Q; allowed: parts that do not "
            r"overlap",
        ),
        (
            (
                "pose: {x_um: 0, y_um: 0, theta_deg: 0}",
                "pose: {x_um: 0, y_um: -1000, theta_deg: 0}",
            ),
            r"parts\.0\.pose: .* part P overlaps the robot at its start pose",
        ),
        (
            (
                "tasks:",
                "obstacles:\n  - {name: rock, size_um: [300, 300], pose: {x_um: 0, y_um: -1500}}\ntasks:",
            ),
            r"s\.yaml:7: start_pose: .* the robot starts on obstacle rock",
        ),
        (
            (
                "tasks:",
                "obstacles:\n  - {name: far, size_um: [300, 300], pose: {x_um: 3000, y_um: 3100}}\ntasks:",
            ),
            r"obstacles\.0\.pose: .* obstacle far reaches .*; allowed: inside the camera view",
        ),
        (
            (
                "tasks:\n  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}",
                "  - {name: Q, shape: square, size_um: [150], pose: {x_um: 600, y_um: 0}}\n"
                "tasks:\n  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}\n"
                "  - {push: Q, to: {x_um: 50, y_um: 500}}",
            ),
            r"tasks\.1\.to: .* part Q at this goal overlaps part P at its goal \(task 1\)",
        ),
    ],
)
def test_scenario_geometry_is_checked_before_running(tmp_path, change, match):
    """Issue 13: parts, goals and obstacles inside the dish and the camera's view (1280 x
    1024 px of 6.17 um: |x| <= 3949 um, |y| <= 3159 um), goals not inside obstacles, parts
    not overlapping each other or the robot: refused on loading with file:line, key, value
    and what is allowed (the 150 um part at x = 3900 um reaches 3975 um)."""
    p = write(tmp_path, MINI.replace(*change))
    with pytest.raises(ConfigError, match=match):
        load_scenario(p)


def test_cli_exit_codes(tmp_path):
    bad = write(tmp_path, MINI.replace("robot: 3", "robot: 0"))
    r = subprocess.run(
        [sys.executable, "-m", "ufsmm_sim.cli", "scenario", str(bad), "--quiet"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert r.returncode == 2 and "robot: value 0 is not allowed" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "ufsmm_sim.cli", "scenario", "--list"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**__import__("os").environ, "PYTHONPATH": str(REPO)},
    )
    assert r.returncode == 0 and "square_assembly.yaml" in r.stdout


def test_single_push_end_to_end_outputs(tmp_path):
    """One push with the vision loop: the part ends within tolerance, and the four outputs
    exist with the contract's keys and columns."""
    sc = load_scenario(write(tmp_path, MINI))
    res = run_scenario(sc, tmp_path / "out")
    s = res.summary
    assert list(s)[: len(SUMMARY_KEYS)] == list(SUMMARY_KEYS)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(on_disk)
    assert s["success"], s
    assert s["placement_error_um"]["P"] <= 50
    assert s["violations"] == 0 and s["max_true_force_uN"] < 3.0
    with open(tmp_path / "out" / "log.csv") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == LOG_COLUMNS and len(rows) - 1 == s["frames"]
    cap = cv2.VideoCapture(str(tmp_path / "out" / "video.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == s["frames"]
    cap.release()
    assert (tmp_path / "out" / "force.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "session" / "meta.json").exists()


SHIPPED = ("square_assembly", "transport", "obstacle_assembly")
SEEDS = tuple(range(10))


@pytest.fixture(scope="module")
def shipped_runs(tmp_path_factory) -> dict:
    """Every shipped scenario on seeds 0-9 (30 runs, light outputs), in parallel on all
    cores through the process pool (ufsmm_sim.parallel): (name, seed) -> summary."""
    from ufsmm_sim.campaign import ScenarioItem, run_scenario_file
    from ufsmm_sim.parallel import map_tasks

    root = tmp_path_factory.mktemp("shipped")
    items = [
        ScenarioItem(str(REPO / "scenarios" / f"{n}.yaml"), s, str(root / f"{n}_{s}"))
        for n in SHIPPED
        for s in SEEDS
    ]
    out = map_tasks(run_scenario_file, items)
    return {
        (n, s): r for (n, s), r in zip(((n, s) for n in SHIPPED for s in SEEDS), out, strict=True)
    }


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_square_assembly_acceptance(shipped_runs, seed):
    """Fig. 8a: four parts from a line into a square, every part within 50 um of its corner
    and zero frames with the true force above 3 uN, for camera-noise seeds 0-9 (0-4 until
    issue 13; the runs go through the process pool)."""
    s = shipped_runs[("square_assembly", seed)]
    assert s["tasks_done"] == 4
    assert all(err <= 50.0 for err in s["placement_error_um"].values()), s["placement_error_um"]
    assert s["violations"] == 0 and s["max_true_force_uN"] < 3.0
    assert s["success"] and s["failure_reasons"] == []


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_transport_and_obstacle_assembly_on_seeds_0_to_9(shipped_runs, seed):
    """Fig. 7 (guided) and Fig. 8b succeed on seeds 0-9: every pushed part within 50 um by
    the twin's truth, every task verified, no frame above the threshold (20 uN |F|, 10 uN
    |F_y|). Obstacle assembly failed on seed 0 before issue 13 (the robot pressed on the post
    for 58 s; no reason given)."""
    for name in ("transport", "obstacle_assembly"):
        s = shipped_runs[(name, seed)]
        assert s["success"], (name, seed, s["failure_reasons"])
        assert s["failure_reasons"] == [] and s["tasks_done"] == s["tasks_total"]
        assert all(e <= 50.0 for e in s["placement_error_um"].values())
        assert s["violations"] == 0 and s["max_true_force_uN"] < s["threshold_uN"]


@pytest.mark.slow
def test_transport_guiding_keeps_force_under_threshold(shipped_runs, tmp_path):
    """Fig. 7: with guiding the true force stays under the 20 uN threshold; without it the
    same pushes go clearly above (the paper: ~25 uN guided vs ~50 uN unguided). The guided
    run is the shipped runs' seed 0 (the file's own seed)."""
    sc = load_scenario(REPO / "scenarios" / "transport.yaml")
    on = shipped_runs[("transport", sc.seed)]
    off = run_scenario(sc, tmp_path / "off", guiding=False).summary
    assert on["success"] and on["violations"] == 0
    assert 10.0 < on["max_true_force_uN"] < 20.0
    assert off["max_true_force_uN"] > 25.0 and off["violations"] > 0
    assert not off["success"]


@pytest.mark.slow
def test_shadow_mode_reports_discrepancy(tmp_path):
    """--shadow: a second twin on the same commands. Against the twin backend itself the
    discrepancy is the tracker's error only: well under the robot's 3x-resolution bound."""
    sc = load_scenario(write(tmp_path, MINI))
    s = run_scenario(sc, tmp_path / "out", shadow=True, max_frames=200).summary
    assert "shadow" in s
    with open(tmp_path / "out" / "shadow.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == s["frames"] > 50
    assert s["shadow"]["rmse_uN"] < 3 * 0.36


def test_scripted_commands_replay_teleop_inputs(tmp_path):
    """Scripted-command mode replays requested forces (t_s,fx_uN,fy_uN, dish frame, as the
    teleop console records them): 1.5 s of a pull along +x moves the robot towards +x, at
    roughly the film-drag speed (F - friction) / c.

    The pull is sized from the rig's film drag ``c = mu A / h`` for 1.5 mm/s (it was a fixed
    6 uN, sized for the first wave's thicker film; at the rig file's 60 nm gap robot 3's drag
    is ~9.7 mN s/m and 6 uN moved it ~0.5 mm, not the 2 mm it was meant to show). The robot's
    friction (mu W', under 1 uN) takes at most a few percent off the speed. Guiding is off:
    with it the loop's limiter caps a pushing pull at 80% of MINI's 3 uN threshold plus
    friction (~0.3 mm/s), which is the limiter's job, not the replay's."""
    sc0 = load_scenario(write(tmp_path, MINI))
    pull_uN = 1.5e-3 * film_drag_N_s_m(sc0.robot_config, sc0.rig_config) * 1e6
    (tmp_path / "cmds.csv").write_text(f"t_s,fx_uN,fy_uN\n0.0,{pull_uN:.3f},0.0\n1.5,0.0,0.0\n")
    text = MINI.replace(
        "tasks:\n  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}\n",
        "tasks:\n  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}\n"
        "controller: {type: scripted, commands: cmds.csv}\n",
    )
    sc = load_scenario(write(tmp_path, text))
    s = run_scenario(sc, tmp_path / "out", max_frames=80, guiding=False).summary
    with open(tmp_path / "out" / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    x0, x1 = float(rows[5]["true_x_um"]), float(rows[-1]["true_x_um"])
    assert 1000 < x1 - x0 < 4000, (x0, x1)
    assert s["frames"] == 80


# --- issue 17: every field validated by type (file:line: key: the value, what is allowed) ---

OBST = MINI.replace(
    "tasks:\n",
    "obstacles:\n  - {name: W, size_um: [1000, 100], pose: {x_um: 0, y_um: 1500, theta_deg: 0}}\n"
    "tasks:\n",
)


@pytest.mark.parametrize(
    "change, match",
    [
        # size_um must be a list of numbers > 0, one per dimension of the shape
        (("size_um: [150]", "size_um: 150"), r"s\.yaml:9: parts\.0\.size_um: value 150 is not"),
        (("size_um: [150]", "size_um: [abc]"), r"parts\.0\.size_um: value \['abc'\] is not"),
        (("size_um: [150]", 'size_um: "150"'), r"parts\.0\.size_um: value '150' is not allowed"),
        (("size_um: [150]", "size_um: []"), r"size_um: value \[\] .*\[side_um\], e\.g\. size_um"),
        (("size_um: [150]", "size_um: [150, 70]"), r"expected a list of 1 finite number"),
        (("size_um: [150]", "size_um: [.nan]"), r"parts\.0\.size_um: value \[nan\]"),
        (("size_um: [150]", "size_um: [-150]"), r"parts\.0\.size_um: value \[-150\]"),
        (("size_um: [150]", "size_um: [true]"), r"parts\.0\.size_um: value \[True\]"),
        (
            ("shape: square, size_um: [150]", "shape: rectangle, size_um: [150]"),
            r"size_um: value \[150\] is not allowed; expected a list of 2 .*\[width_um, height_um\]",
        ),
        (("shape: square, size_um: [150]", "shape: disk"), r"parts\.0: missing key 'size_um'"),
        (
            ("shape: square, size_um: [150]", "shape: polygon, vertices_um: [[0, 0], [1, 0]]"),
            r"parts\.0\.vertices_um: value \[\[0, 0\], \[1, 0\]\] is not allowed; expected a "
            r"list of >= 3",
        ),
        (
            (
                "shape: square, size_um: [150]",
                "shape: polygon, vertices_um: [[0, 0], [1, a], [0, 1]]",
            ),
            r"parts\.0\.vertices_um: value .*'a'.* is not allowed",
        ),
        (
            ("shape: square, size_um: [150]", "shape: polygon, size_um: [150]"),
            r"parts\.0\.size_um: a polygon part takes vertices_um",
        ),
        # names are non-empty strings, lists are lists
        (("name: P,", "name: 5,"), r"s\.yaml:9: parts\.0\.name: value 5 is not allowed; expected"),
        (("name: P,", "name: '',"), r"parts\.0\.name: value '' is not allowed"),
        (
            (MINI[MINI.index("parts:") : MINI.index("tasks:")], "parts: 5\n"),
            r"s\.yaml:8: parts: value 5 is not allowed; expected a list",
        ),
        (("push: P", "push: [P]"), r"tasks\.0\.push: value \['P'\] is not allowed"),
        (("name: mini_push", "name: [a]"), r"s\.yaml:2: name: value \['a'\] is not allowed"),
        (("robot: 3", "robot: true"), r"s\.yaml:3: robot: value True is not allowed"),
        # a NaN pose names the key once (no repeated "file:line: parts.0:" prefix)
        (
            ("x_um: 0, y_um: 0,", "x_um: .nan, y_um: 0,"),
            r"^[^:]*s\.yaml:9: parts\.0\.pose\.x_um: value nan is not allowed; expected a finite number$",
        ),
    ],
)
def test_scenario_fields_are_checked_by_type(tmp_path, change, match):
    p = write(tmp_path, MINI.replace(*change))
    with pytest.raises(ConfigError, match=match) as e:
        load_scenario(p)
    assert str(e.value).count("s.yaml") == 1, str(e.value)


@pytest.mark.parametrize(
    "change, match",
    [
        (
            ("size_um: [1000, 100]", "size_um: [abc, 100]"),
            r"obstacles\.0\.size_um: value \['abc', 100\]",
        ),
        (("size_um: [1000, 100]", "size_um: 1000"), r"obstacles\.0\.size_um: value 1000 is not"),
        (("size_um: [1000, 100]", "size_um: [1000]"), r"\[width_um, height_um\]"),
        (
            ("name: W,", "name: P,"),
            r"obstacles\.0\.name: value 'P' is not allowed; names must be unique",
        ),
        (
            ("y_um: 1500, theta_deg: 0", "y_um: .inf, theta_deg: 0"),
            r"obstacles\.0\.pose\.y_um: value inf",
        ),
    ],
)
def test_obstacle_fields_are_checked_by_type(tmp_path, change, match):
    p = write(tmp_path, OBST.replace(*change))
    with pytest.raises(ConfigError, match=match) as e:
        load_scenario(p)
    assert str(e.value).count("s.yaml") == 1, str(e.value)


def test_a_valid_polygon_part_loads_in_si(tmp_path):
    p = write(
        tmp_path,
        MINI.replace(
            "shape: square, size_um: [150]",
            "shape: polygon, vertices_um: [[0, 0], [200, 0], [100, 170]]",
        ),
    )
    part = load_scenario(p).scene.parts[0]
    assert part.size_m == ()
    flat = [c for v in part.vertices_m for c in v]
    assert flat == pytest.approx([0, 0, 200e-6, 0, 100e-6, 170e-6])


def test_scenario_path_errors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = shipped_scenarios()
    # bare names with or without .yaml, also scenarios/NAME as the README writes it
    assert resolve_scenario_path("transport") == shipped["transport.yaml"]
    assert resolve_scenario_path("scenarios/square_assembly") == shipped["square_assembly.yaml"]
    (tmp_path / "folder").mkdir()
    with pytest.raises(ConfigError, match=r"'folder' is a folder, not a scenario file; allowed"):
        load_scenario("folder")
    with pytest.raises(ConfigError, match=r"not found here.*allowed: .*transport"):
        load_scenario("transprot")
    (tmp_path / "latin1.yaml").write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(
        ConfigError, match=r"latin1\.yaml: cannot read the scenario file: not UTF-8"
    ):
        load_scenario("latin1.yaml")
    (tmp_path / "broken.yaml").write_text("name: [\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml:2: not valid YAML \(") as e:
        load_scenario("broken.yaml")
    assert "\n" not in str(e.value)
    rigdir = tmp_path / "rigdir"
    rigdir.mkdir()
    p = write(tmp_path, MINI.replace("robot: 3", "robot: 3\nrig: rigdir"))
    with pytest.raises(ConfigError, match=r"s\.yaml:4: rig: rig file .*rigdir is a folder"):
        load_scenario(p)
