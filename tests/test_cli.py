"""The command line as a new user meets it (issue 17, user input).

Expectations: every bad input the issue lists, run as written there (``python -m
ufsmm_sim.cli ...`` from a folder outside the checkout, PYTHONPATH set), exits 2 with one line
on stderr that names what was wrong and what is allowed, and never a traceback; a corrupt
frame in ``track`` is a not-ok row and the run goes on; ``--pose -800,0,0`` works and puts the
robot where the camera model says (column 639.5 - 800 / 6.17); shipped scenarios are found by
bare name. A sweep over every option of every subcommand, read from the parsers themselves,
feeds NaN, inf, -inf, a negative, an empty and a non-numeric value and a folder instead of a
file to each numeric and path option: all are refused (a negative only where it means
nothing) with the same one-line message shape.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import REPO
from ufsmm_sim.cli import build_parser
from ufsmm_sim.commands import args as argtypes

PIXEL_UM = 6.17  # FACTS: the camera's pixel pitch at the dish


def cli(*argv: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python -m ufsmm_sim.cli ARGV`` in ``cwd`` with PYTHONPATH set to this checkout."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "ufsmm_sim.cli", *argv],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_input_error(r: subprocess.CompletedProcess, *wanted: str) -> str:
    """Exit 2, no traceback, one line on stderr holding every ``wanted`` piece and saying
    what is allowed; returns that line."""
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert "error:" in line
    assert "allowed" in line or "expected" in line, line
    for w in wanted:
        assert w in line, (w, line)
    return line


# ------------------------------------------------------------------------ scenario inputs

MINI = """\
schema_version: 1
name: mini_push
robot: 3
threshold_uN: 3.0
start_pose: {x_um: 0, y_um: -1200, theta_deg: 0}
parts:
  - {name: P, shape: square, size_um: [150], pose: {x_um: 0, y_um: 0, theta_deg: 0}}
tasks:
  - {push: P, to: {x_um: 0, y_um: 500}, tolerance_um: 50}
"""


@pytest.fixture
def user_dir(tmp_path) -> Path:
    """A working folder outside the checkout, with a SOME_FOLDER in it."""
    d = tmp_path / "user"
    (d / "SOME_FOLDER").mkdir(parents=True)
    return d


@pytest.mark.parametrize("where", ["user folder", "checkout"])
def test_scenario_some_folder(user_dir, where):
    cwd = user_dir if where == "user folder" else REPO
    folder = "SOME_FOLDER" if where == "user folder" else str(user_dir / "SOME_FOLDER")
    r = cli("scenario", folder, cwd=cwd)
    assert_input_error(r, repr(folder), "is a folder", "shipped scenario")


def test_scenario_seed_minus_one(user_dir):
    r = cli("scenario", "square_assembly.yaml", "--seed", "-1", cwd=user_dir)
    assert_input_error(r, "--seed", "'-1'", "an integer >= 0")


@pytest.mark.parametrize(
    "size, shown",
    [("150", "value 150 "), ("[abc]", "value ['abc'] "), ('"150"', "value '150' ")],
)
def test_scenario_part_size_um(user_dir, size, shown):
    (user_dir / "f.yaml").write_text(MINI.replace("size_um: [150]", f"size_um: {size}"))
    r = cli("scenario", "f.yaml", cwd=user_dir)
    assert_input_error(r, "f.yaml:7: parts.0.size_um: ", shown, "expected a list of 1", "um")


def test_scenario_nan_part_pose_has_one_prefix(user_dir):
    (user_dir / "f.yaml").write_text(
        MINI.replace("pose: {x_um: 0, y_um: 0", "pose: {x_um: .nan, y_um: 0")
    )
    r = cli("scenario", "f.yaml", cwd=user_dir)
    line = assert_input_error(r, "f.yaml:7: parts.0.pose.x_um: value nan", "finite number")
    assert line.count("f.yaml") == 1 and line.count("parts.0") == 1, line


def test_bare_shipped_names_resolve_in_every_command(user_dir, monkeypatch):
    """``scenario transport`` and ``teleop --scenario square_assembly`` (with or without
    .yaml) name the shipped files; parsing alone shows it, the runs are below."""
    from ufsmm_sim.scenario_spec import shipped_scenarios

    shipped = shipped_scenarios()
    monkeypatch.chdir(user_dir)
    p = build_parser()
    for name in ("transport", "transport.yaml", "scenarios/transport.yaml"):
        assert p.parse_args(["scenario", name]).file == str(shipped["transport.yaml"])
    for name in ("square_assembly", "square_assembly.yaml"):
        got = p.parse_args(["teleop", "--scenario", name]).scenario
        assert got == str(shipped["square_assembly.yaml"])


def test_teleop_with_a_bare_scenario_name_serves_the_console(user_dir):
    proc = subprocess.Popen(
        [sys.executable, "-m", "ufsmm_sim.cli", "teleop", "--scenario", "square_assembly"]
        + ["--port", "0"],
        cwd=user_dir,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("teleop console: http://127.0.0.1:"), line + proc.stdout.read()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "Traceback" not in out, out


@pytest.mark.slow
def test_scenario_transport_by_bare_name_runs(user_dir):
    r = cli("scenario", "transport", "--quiet", "--out", "run", cwd=user_dir, timeout=900)
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr, r.stderr
    summary = json.loads((user_dir / "run" / "summary.json").read_text())
    # transport.yaml's own values: a 20 uN threshold and one part named "part"
    assert summary["threshold_uN"] == 20.0 and set(summary["placement_error_um"]) == {"part"}


# --------------------------------------------------------------------------- render, twin


def test_render_nan_deflection_is_refused_and_writes_nothing(user_dir):
    r = cli("render", "--deflection", "nan,0", "--out", "r.png", cwd=user_dir)
    assert_input_error(r, "--deflection", "DX_UM", "'nan'", "DX_UM,DY_UM (um, um)")
    assert not (user_dir / "r.png").exists() and not (user_dir / "r.json").exists()


def test_nan_pose_message_speaks_um_and_degrees(user_dir):
    r = cli("render", "--pose", "nan,0,0", "--out", "r.png", cwd=user_dir)
    line = assert_input_error(r, "--pose", "X_UM", "(um, um, degrees)")
    assert "x_m" not in line and "rad" not in line, line


def test_negative_pose_after_the_flag_renders_there(user_dir):
    """``--pose -800,0,0`` (no '='): the robot centre lands at column 639.5 - 800 / 6.17
    (the camera model: x = (c - 639.5) p), row 511.5."""
    r = cli("render", "--pose", "-800,0,0", "--out", "r.png", cwd=user_dir)
    assert r.returncode == 0, r.stderr
    truth = json.loads((user_dir / "r.json").read_text())
    col, row = truth["robot_px"]
    assert col == pytest.approx(639.5 - 800 / PIXEL_UM, abs=0.01)
    assert row == pytest.approx(511.5, abs=0.01)
    assert truth["robot_pose_m"][0] == pytest.approx(-800e-6, abs=1e-9)


@pytest.mark.parametrize("command", ["render", "twin"])
def test_help_shows_the_negative_pose_form(command):
    text = build_parser()._subparsers._group_actions[0].choices[command].format_help()
    assert "--pose X_UM,Y_UM,THETA_DEG" in text and "--pose -800,0,90" in text
    assert "negative values work after the flag" in " ".join(text.split())


def test_pose_outside_the_dish_is_refused_in_um(user_dir):
    r = cli("twin", "--pose", "-80000,0,0", "--seconds", "0.05", cwd=user_dir)
    line = assert_input_error(r, "--pose -80000,0,0", "80000 um", "17500 um")
    assert " m " not in line


# --------------------------------------------------------------------------------- track


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Nine clean twin frames of robot 2 (five baseline, then -5 um steps on y) as PNGs, and
    their truth; a copy of the folder with frame 6 overwritten by garbage."""
    from ufsmm_sim.camera import CameraEffects
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.tracking.sources import TwinSource

    root = tmp_path_factory.mktemp("frames")
    good, bad = root / "good", root / "bad"
    good.mkdir()
    sim = SimBackend(robot=2)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.2e-3, -0.1e-3, 0.5))

    def deflect(i, s):
        if i >= 5:
            s.set_deflection((0.0, -5e-6 * (i - 4)))

    truth = []
    for f in TwinSource(sim, fps=40, n=9, before_frame=deflect):
        truth.append(f.truth)
        cv2.imwrite(str(good / f"f{f.index:04d}.png"), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    sim.close()
    bad.mkdir()
    for p in sorted(good.iterdir()):
        (bad / p.name).write_bytes(p.read_bytes())
    (bad / "f0006.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)  # header, no image
    return good, bad, truth


def _rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_track_folder_with_one_corrupt_png(frames, user_dir):
    """The corrupt frame is a not-ok row with NaN force, named on stderr; the other frames
    read as in the intact folder."""
    good, bad, truth = frames
    r = cli("track", str(bad), "--robot", "2", "--out", "bad.csv", cwd=user_dir)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "frame 6" in r.stderr and "f0006.png" in r.stderr and "corrupt" in r.stderr
    assert "9 frames (1 unreadable)" in r.stdout
    rows = _rows(user_dir / "bad.csv")
    assert len(rows) == 10
    assert rows[7][:3] == ["6", str(round(6 / 40, 6)), "0"] and rows[7][3:5] == ["nan", "nan"]
    r = cli("track", str(good), "--robot", "2", "--out", "good.csv", cwd=user_dir)
    assert r.returncode == 0, r.stderr
    ref = _rows(user_dir / "good.csv")
    assert rows[:7] == ref[:7]  # before it: the same rows to the digit
    # after it: the same readings; the tracker's search window starts from the last good
    # frame instead of frame 6, which moves the sub-pixel centroids by ~1e-5 px
    assert [r[:3] for r in rows[8:]] == [r[:3] for r in ref[8:]]
    after = np.array([[float(v) for v in r[3:]] for r in rows[8:]])
    assert np.allclose(after, np.array([[float(v) for v in r[3:]] for r in ref[8:]]), atol=1e-3)
    # and those rows measure the truth: 0.3 px (p99) x Ky x 6.17 um = 0.97 uN
    fy = np.array([float(rows[i + 1][4]) for i in (5, 7, 8)])
    want = np.array([truth[i]["probe_force_N"][1] * 1e6 for i in (5, 7, 8)])
    assert np.all(want > 0) and np.allclose(fy, want, atol=0.97)


def test_image_folder_source_raises_or_marks(frames):
    from ufsmm_sim.backend import Frame
    from ufsmm_sim.tracking.sources import ImageFolderSource, UnreadableFrame

    _, bad, _ = frames
    with pytest.raises(OSError, match="f0006.png"):
        list(ImageFolderSource(bad))
    got = list(ImageFolderSource(bad, fps=20, unreadable="mark"))
    assert [type(f) for f in got] == [Frame] * 6 + [UnreadableFrame] + [Frame] * 2
    assert got[6].index == 6 and got[6].t_s == pytest.approx(6 / 20)
    assert got[7].index == 7 and got[7].t_s == pytest.approx(7 / 20)
    for fps in (0, -1, math.nan, math.inf):
        with pytest.raises(ValueError, match="fps"):
            ImageFolderSource(bad, fps=fps)


@pytest.mark.parametrize(
    "extra, wanted",
    [
        (["--fps", "0"], ["--fps", "'0'", "> 0 (frames per second)"]),
        (["--fps", "nan"], ["--fps", "'nan'", "> 0 (frames per second)"]),
        (["--threshold", "-5"], ["--threshold", "'-5'", "> 0 (uN)"]),
        (["--out", "SOME_FOLDER"], ["--out", "'SOME_FOLDER'", "is a folder", "not a folder"]),
    ],
)
def test_track_bad_options(frames, user_dir, extra, wanted):
    good, _, _ = frames
    argv = ["track", str(good), "--robot", "2", "--out", "f.csv"]
    if extra[0] == "--out":
        argv = argv[:-2]
    r = cli(*argv, *extra, cwd=user_dir)
    assert_input_error(r, *wanted)
    assert not (user_dir / "f.csv").exists()


# ---------------------------------------------------------------------------------- help


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    """Every (sub)subcommand's parser, by its words: 'track', 'rig check', ..."""
    out: dict[str, argparse.ArgumentParser] = {}

    def walk(parser, words):
        for act in parser._actions:
            if isinstance(act, argparse._SubParsersAction):
                for name, sp in act.choices.items():
                    out[" ".join([*words, name])] = sp
                    walk(sp, [*words, name])

    walk(build_parser(), [])
    return out


SUBCOMMANDS = _subcommands()


def test_every_command_is_reached():
    expected = {"scenario", "twin", "render", "track", "calibrate", "rig", "rig check"}
    expected |= {"rig emulate", "teleop", "compare", "fit"}
    assert expected <= set(SUBCOMMANDS)


@pytest.mark.parametrize("words", sorted(SUBCOMMANDS))
def test_help_is_readable(words):
    """A description (not only a usage line), no reST markup, every option explained."""
    p = SUBCOMMANDS[words]
    assert p.description and len(p.description.split()) >= 8, words
    text = p.format_help()
    for markup in ("``", ":mod:", ":func:", ":class:", ":data:"):
        assert markup not in text, (words, markup)
    for act in p._actions:
        if not isinstance(act, argparse._SubParsersAction):
            assert act.help, (words, act.dest)


def test_help_of_calibrate_and_track_as_a_user_runs_it(user_dir):
    r = cli("calibrate", "--help", cwd=user_dir)
    assert r.returncode == 0 and "``" not in r.stdout and ":mod:" not in r.stdout
    assert "Fit the spring stiffness" in r.stdout
    r = cli("track", "--help", cwd=user_dir)
    assert r.returncode == 0 and "write one CSV row per" in " ".join(r.stdout.split())


# ----------------------------------------------------------------- the sweep of all options

# options that take free text by design (a serial URL, a camera index or file, a port that
# may be a URL); anything else must take a type from ufsmm_sim/commands/args.py or choices
FREE_TEXT = {
    ("scenario", "--port"),
    ("scenario", "--camera"),
    ("teleop", "--port"),
    ("teleop", "--rig-port"),
    ("teleop", "--camera"),
    ("rig check", "--port"),
}
# the options where a negative value means something (positions, deflections, currents)
SIGNED = {
    ("twin", "--currents"),
    ("twin", "--pose"),
    ("render", "--pose"),
    ("render", "--deflection"),
}
NUMERIC = {"number", "integer", "robot", "numbers"}
PATHS = {"file", "folder", "file or folder", "output file", "output folder", "scenario"}


def _value_actions():
    for words, p in SUBCOMMANDS.items():
        for act in p._actions:
            if isinstance(act, argparse._SubParsersAction | argparse._HelpAction):
                continue
            if act.nargs == 0:  # flags
                continue
            yield words, p, act


def _name(act) -> str:
    return act.option_strings[-1] if act.option_strings else (act.metavar or act.dest)


ACTIONS = {(w, _name(a)): (p, a) for w, p, a in _value_actions()}


def test_every_option_is_typed_or_declared_free_text():
    untyped = [
        k
        for k, (_, a) in ACTIONS.items()
        if a.choices is None and getattr(a.type, "kind", None) is None and k not in FREE_TEXT
    ]
    assert not untyped, f"give these a type from ufsmm_sim/commands/args.py: {untyped}"
    assert FREE_TEXT <= set(ACTIONS) and SIGNED <= set(ACTIONS)


def _argv(words: str, act, value: str) -> list[str]:
    opt = [act.option_strings[-1]] if act.option_strings else []
    return [*words.split(), *opt, value]


def _refused(words, act, value, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(_argv(words, act, value))
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"argument {_name(act)}: " in lines[0] and repr(value) in lines[0], lines[0]
    assert f"see 'ufsmm-sim {words} --help'" in lines[0]
    return lines[0]


def _cases():
    for (words, name), (_, act) in ACTIONS.items():
        kind = getattr(act.type, "kind", None)
        if act.choices is not None:
            yield words, name, "bogus-choice"
        elif kind in NUMERIC:
            for bad in ("nan", "inf", "-inf", "-1", "", "abc", "FOLDER"):
                yield words, name, bad
        elif kind in PATHS:
            for bad in ("", "FOLDER", "FILE", "MISSING"):
                yield words, name, bad
        elif kind == "names":
            yield words, name, "bogus-name"


def _fill(act, bad: str, tmp: Path) -> str:
    """The value to type: for a list option, the bad item first and valid ones after; for a
    path, an existing folder, an existing file (with the suffix the option asks for) or a
    path under a missing folder."""
    suffix = (getattr(act.type, "suffixes", ()) or (".txt",))[0]
    if bad == "FOLDER":
        return str(tmp)
    if bad == "FILE":
        f = tmp / f"a_file{suffix}"
        f.write_text("x\n")
        return str(f)
    if bad == "MISSING":
        return str(tmp / "nope" / f"x{suffix}")
    if getattr(act.type, "kind", None) == "numbers" and bad:
        rest = act.type.example.split(",")[1:]
        return ",".join([bad, *rest])
    return bad


def _parse_alone(words: str, act, value: str):
    """Parse ``words OPTION VALUE`` with nothing else: the other required arguments are made
    optional on this fresh parser so that only this value is judged."""
    p = build_parser()
    for w in words.split():
        p = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[w]
    for a in p._actions:
        a.required = False
    return p.parse_args(_argv("", act, value))


@pytest.mark.parametrize("words, name, bad", list(_cases()))
def test_sweep_every_option(words, name, bad, tmp_path, capsys):
    _, act = ACTIONS[(words, name)]
    kind = getattr(act.type, "kind", None)
    value = _fill(act, bad, tmp_path)
    accepted = (
        (bad == "-1" and (words, name) in SIGNED)
        or (bad == "FOLDER" and kind in {"folder", "file or folder", "output folder"})
        or (bad == "FILE" and kind in {"file", "file or folder", "output file", "scenario"})
        or (bad == "MISSING" and kind in {"output file", "output folder"})
    )
    if accepted:
        want = act.type(value)  # the type takes it, and argparse hands it over as a value
        got = getattr(_parse_alone(words, act, value), act.dest)  # even when it starts with '-'
        assert (got[0] if act.nargs in ("+", "*") else got) == want
        return
    line = _refused(words, act, value, capsys)
    if act.choices is not None:
        assert "invalid choice" in line and all(str(c) in line for c in act.choices)
    else:
        assert "allowed: " in line, line
    if kind == "numbers":
        assert act.type.metavar in line  # the names with their units
    if bad in ("nan", "inf", "-inf"):
        assert "not a finite number" in line or "not an integer" in line or "robot id" in line


def test_negative_values_stay_values_only_where_they_look_like_numbers(capsys):
    p = build_parser()
    assert p.parse_args(["twin", "--pose=-800,0,0"]).pose == [-800.0, 0.0, 0.0]
    assert p.parse_args(["twin", "--pose", "-.5,-1e3,-90"]).pose == [-0.5, -1000.0, -90.0]
    assert p.parse_args(["twin", "--currents", "-1,0,0,0"]).currents == [-1.0, 0, 0, 0]
    with pytest.raises(SystemExit):
        p.parse_args(["twin", "--pose", "-x"])  # not a number: still read as an option
    assert "expected one argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        p.parse_args(["twin", "--bogus", "1"])
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_fit_parameter_names_are_the_fitters():
    from ufsmm_sim.commands.fit import PARAMS
    from ufsmm_sim.twin.fit import PARAM_GROUPS

    assert PARAMS == PARAM_GROUPS


def test_config_errors_are_one_line(tmp_path, capsys):
    """A ConfigError raised while a command runs (here a YAML syntax error in a rig file,
    whose text spans several lines) is one line on stderr, exit 2."""
    from ufsmm_sim.cli import main

    rig = tmp_path / "rig.yaml"
    rig.write_text("coils: [\n")
    assert main(["twin", "--rig", str(rig), "--seconds", "0.05"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "rig.yaml" in err and "YAML" in err


def test_argtypes_messages_are_exact():
    """The shared message shape: what was typed, what is wrong, what is allowed."""
    with pytest.raises(argparse.ArgumentTypeError) as e:
        argtypes.positive("frames per second")("0")
    assert str(e.value) == "'0' is out of range; allowed: a finite number > 0 (frames per second)"
    with pytest.raises(argparse.ArgumentTypeError) as e:
        argtypes.Reals(("X_UM", "Y_UM"), ("um", "um"), "1,2")("1")
    assert str(e.value) == (
        "'1' has 1 value(s), not 2; allowed: 2 comma-separated finite numbers X_UM,Y_UM "
        "(um, um), e.g. 1,2"
    )
    assert argtypes.Reals(("LO", "HI"), ("", ""), "1,2", increasing=True)("0.5,3") == [0.5, 3.0]
    with pytest.raises(argparse.ArgumentTypeError, match="not increasing"):
        argtypes.Reals(("LO", "HI"), ("", ""), "1,2", increasing=True)("3,3")
    assert argtypes.Int(ge=0)(" 7 ") == 7
    with pytest.raises(argparse.ArgumentTypeError, match="not an integer"):
        argtypes.Int(ge=0)("7.0")


def test_no_partial_outputs_dir_for_scenario_file_typo(user_dir):
    """A scenario that is not found stops before anything is written (no runs/ folder)."""
    r = cli("scenario", "transprot", cwd=user_dir)
    assert_input_error(r, "'transprot' not found", "transport")
    assert not (user_dir / "runs").exists()


# ------------------------------------------------------------------- rig-facing inputs


def test_a_camera_that_cannot_open_is_an_input_error(user_dir):
    for argv in (
        ["teleop", "--backend", "rig", "--rig-port", "/nonexistent", "--camera", "nope.mp4"],
        ["scenario", "transport", "--backend", "rig", "--port", "/nonexistent"]
        + ["--camera", "nope.mp4", "--quiet"],
    ):
        r = cli(*argv, cwd=user_dir)
        assert_input_error(r, "--camera 'nope.mp4'", "a video file or a folder of PNG frames")


def test_a_port_that_cannot_open_is_one_line_exit_1(frames, user_dir):
    """The coil driver's port is opened after the camera: LinkError (a SafetyError) is one
    line, exit 1 (as ``rig check`` reports it), and nothing was energised."""
    good, _, _ = frames
    r = cli(
        "teleop", "--backend", "rig", "--rig-port", "/nonexistent", "--camera", str(good),
        cwd=user_dir,
    )  # fmt: skip
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "rig stopped, coils at zero" in lines[0]
    assert "cannot open coil driver port '/nonexistent'" in lines[0]


def test_rig_emulate_link_never_replaces_a_file(user_dir):
    keep = user_dir / "precious.txt"
    keep.write_text("keep\n")
    r = cli("rig", "emulate", "--driver", "legacy", "--link", "precious.txt", cwd=user_dir)
    assert_input_error(r, "--link precious.txt: a file is there", "an existing symlink")
    assert keep.read_text() == "keep\n"
