"""Sessions recorded through RigBackend (the real firmware in simavr behind a pty, frames
from a replay camera) are self-describing, and ``compare`` and ``fit`` take them with no
edits. Skipped, naming what is missing, without avr-gcc/simavr.

The harness: the twin records a "real" session under hidden parameters (its frames, with
their timestamps, become the replay camera's folder), then the rig recorder drives the
emulated board with the same coil commands frame by frame, runs the colour tracker on the
replayed frames and writes a session with ``source="rig"`` through
``SessionWriter(path, robot=, rig=, scene=, ...)``, as the closed loop does on the rig.
"""

from __future__ import annotations

import csv
import gc
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from ufsmm_sim.catalog import data_path, load_robot
from ufsmm_sim.cli import main
from ufsmm_sim.errors import ConfigError
from ufsmm_sim.rig.emulator import missing_tools
from ufsmm_sim.twin import default_tracker_factory, load_session
from ufsmm_sim.twin.excite import (
    IDENTIFICATION_STARTS,
    ExcitationPolicy,
    identification_plans,
    identification_scene,
)
from ufsmm_sim.twin.params import TwinParams

MISSING = missing_tools()
pytestmark = [
    # an emulated board session (~20 s) feeds every test here
    pytest.mark.slow,
    pytest.mark.skipif(bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)),
]
ROBOT = 6
HIDDEN = TwinParams(
    ni_moment_scale=0.8, coil_gain=(1.0, 1.0, 0.93, 1.0), drag_scale=1 / 1.3, friction_scale=1.25
)


def _record_twin(path, plan: str, max_frames: int = 4000):
    from ufsmm_sim.twin import record_synthetic_session

    rob = load_robot(ROBOT)
    contact = 2 * float(max(rob.resolution_N))
    record_synthetic_session(
        path,
        ExcitationPolicy(
            identification_plans()[plan], contact_N=contact, target_N=0.35 * rob.range_N[1]
        ),
        robot=ROBOT,
        hidden=HIDDEN,
        scene=identification_scene(),
        pose=IDENTIFICATION_STARTS[plan],
        seed=3,
        tracker_factory=default_tracker_factory(),
        max_frames=max_frames,
    )
    with open(path / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(path / "frames" / "timestamps.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "t_s"])
        for r in rows:
            w.writerow([r["frame"], r["t_s"]])
    return np.array([[float(r[f"cmd_A_{k}"]) for k in range(4)] for r in rows])


def _record_on_rig(port, frames_dir, commands, out):
    """The rig recorder: board + replay camera + tracker + SessionWriter(robot, rig, scene)."""
    from ufsmm_sim.rig.backend import RigBackend
    from ufsmm_sim.rig.camera import ReplayCamera
    from ufsmm_sim.rig.safety import Supervisor
    from ufsmm_sim.session import SessionWriter
    from ufsmm_sim.tracking.color import ColorTracker

    rig_file = data_path("rig_default.yaml")
    robot = load_robot(ROBOT)
    from ufsmm_sim.catalog import load_rig

    cam = load_rig(rig_file).camera
    tracker = ColorTracker(robot, cam)
    # frames carry their media time (replay is not live): no frame-age check
    be = RigBackend(
        port,
        camera=ReplayCamera(frames_dir),
        rig=rig_file,
        supervisor=Supervisor(max_frame_age_s=math.inf),
    )
    try:
        with SessionWriter(
            out,
            robot=robot,
            rig=rig_file,
            scene=identification_scene(),
            source="rig",
            command="tests/test_session_rig.py rig recorder",
            meta={"camera_source": str(frames_dir)},
        ) as w:
            for i, cmd in enumerate(commands):
                frame = be.grab_frame()
                # the board's measured currents every 10th frame (a STATUS round trip; the
                # emulated board is slow on a loaded machine), the command otherwise
                meas = be.state().currents_A if i % 10 == 0 else cmd
                w.write(frame, reading=tracker.update(frame), commanded_A=cmd, measured_A=meas)
                be.set_currents(cmd)
                be.step(1 / cam.fps)
    finally:
        be.close()


def _rig_sessions(root, plans, max_frames=4000):
    """Twin sessions replayed through the emulated board. The host's heartbeat thread must
    reach the board every 200 ms (its watchdog): late in the whole suite the process's heap
    is large, and a full garbage collection holds the GIL for longer than that (the
    heartbeat's largest gap was 273 ms in two CI runs, where the file alone passes; full
    collections of 50-105 ms measured after only three test files, 260,000 objects). The
    collector is paused while the board runs (the recording allocates little; a rig host in
    its own process starts with a small heap)."""
    from ufsmm_sim.rig.emulator import FirmwareEmulator

    emu = FirmwareEmulator()
    emu.start()
    try:
        out = {}
        for plan in plans:
            cmds = _record_twin(root / f"twin_{plan}", plan, max_frames)
            gc.collect()
            gc.disable()
            try:
                _record_on_rig(emu.port, root / f"twin_{plan}" / "frames", cmds, root / plan)
            finally:
                gc.enable()
            out[plan] = root / plan
    finally:
        emu.stop()
    return out


@pytest.fixture(scope="module")
def short_rig_session(tmp_path_factory):
    """70 frames of the wall plan (rest, approach, the first push) through the rig."""
    return _rig_sessions(tmp_path_factory.mktemp("rigshort"), ["wall"], max_frames=70)["wall"]


def test_rig_session_is_self_describing(short_rig_session, tmp_path):
    meta = json.loads((short_rig_session / "meta.json").read_text())
    assert meta["source"] == "rig" and meta["n_frames"] == 70
    assert meta["robot"]["id"] == ROBOT and meta["robot"]["ky_N_per_m"] == pytest.approx(0.215)
    assert meta["camera"]["pixel_size_m"] == pytest.approx(6.17e-6)
    assert meta["rig"]["file"] == str(data_path("rig_default.yaml").resolve())
    assert len(meta["rig"]["coils"]) == 4 and "gain" not in meta["rig"]["coils"][0]
    assert meta["rig"]["config"]["name"] == "default-rig"  # the rig file's content
    assert {o["name"] for o in meta["scene"]["obstacles"]} == {"wall", "post"}
    assert meta["software"].startswith("ufsmm-sim ") and "mujoco" in meta["versions"]
    assert Path(meta["camera_source"]).is_absolute()
    s = load_session(short_rig_session)
    assert s.source == "rig" and s.obs_source == "track" and s.truth_pose is None
    with pytest.raises(ConfigError, match="only twin-made sessions have ground truth"):
        load_session(short_rig_session, observe="truth")
    out = str(tmp_path / "x.yaml")
    assert main(["fit", str(short_rig_session), "--observe", "truth", "--out", out]) == 2


def test_short_rig_session_is_compared_and_fitted_with_no_edits(short_rig_session, tmp_path):
    s = str(short_rig_session)
    assert main(["compare", s, "--out", str(tmp_path / "c"), "--no-tracker"]) == 0
    j = json.loads((tmp_path / "c" / "comparison.json").read_text())
    assert j["rig"]["chosen_by"].startswith("shipped default")
    assert j["observations"] == "track" and j["tracker_state"] == "off"
    assert not any("not installed" in n for n in j["notes"])
    rep = tmp_path / "fit.json"
    rc = main(["fit", s, "--params", "drag_scale,friction", "--no-stages", "--max-iter", "3",
               "--bootstrap", "200", "--workers", "1", "--out", str(tmp_path / "r.yaml"),
               "--report", str(rep)])  # fmt: skip
    assert rc == 0
    r = json.loads(rep.read_text())
    assert r["observations"][0]["force"].startswith("tracked")
    assert r["observations"][0]["source"] == "rig"
    # a rig session's stiffness carries Table I's drift (0.08 uN / 1.01 uN per pixel)
    assert r["uncertainty_budget"]["systematic_sigmas"]["stiffness"][0] == pytest.approx(
        0.08 / 1.0147, rel=0.01
    )


def test_rig_session_without_readings_is_tracked_then_fitted(short_rig_session, tmp_path):
    from ufsmm_sim.session import SessionReader, write_session_tracks

    s = shutil.copytree(short_rig_session, tmp_path / "wall")
    write_session_tracks(s, {}, "nothing")  # empty the track_* columns
    out = str(tmp_path / "x.yaml")
    assert main(["fit", str(s), "--params", "friction", "--out", out]) == 2
    # compare tracks the frames itself (in memory); with --no-tracker it cannot
    assert main(["compare", str(s), "--no-tracker", "--out", str(tmp_path / "c")]) == 2
    assert main(["compare", str(s), "--out", str(tmp_path / "c")]) == 0
    j = json.loads((tmp_path / "c" / "comparison.json").read_text())
    assert any("tracker ran on its 70 stored frames" in n for n in j["notes"])
    rd = SessionReader(s)  # compare wrote nothing back into the session
    assert len(rd) == 70 and all(r["track_ok"] == "" for r in rd.rows)
    assert main(["track", str(s), "--write-session"]) == 0
    meta = json.loads((s / "meta.json").read_text())
    assert meta["tracked_by"]["tracker"].endswith("ColorTracker")
    sd = load_session(s)
    ref = load_session(short_rig_session)
    assert sd.obs_source == "track"
    # the same tracker on the same frames: the same readings as the rig recorder took
    assert np.array_equal(sd.obs_ok, ref.obs_ok)
    assert np.allclose(sd.obs_force_N[sd.obs_ok], ref.obs_force_N[ref.obs_ok], atol=1e-12)
    rc = main(["fit", str(s), "--params", "drag_scale,friction", "--no-stages", "--max-iter",
               "3", "--bootstrap", "200", "--workers", "1", "--out", out])  # fmt: skip
    assert rc == 0


def test_rig_sessions_are_fitted_to_the_hidden_values(tmp_path_factory, tmp_path):
    """The wall and post identification sessions through the rig: ``fit`` recovers issue
    15's hidden values within 5 % (friction: or flagged by the fit as not determined to 5 %),
    every 95 % interval covers its hidden value, and the fitted rig brings ``compare`` under
    the robot's resolution."""
    ses = _rig_sessions(tmp_path_factory.mktemp("rigfull"), ["wall", "post"])
    wall, post = str(ses["wall"]), str(ses["post"])
    out, rep = tmp_path / "rig_fitted.yaml", tmp_path / "fit.json"
    rc = main(["fit", wall, post, "--out", str(out), "--report", str(rep), "--workers", "2"])
    assert rc == 0
    r = json.loads(rep.read_text())
    assert all(o["force"].startswith("tracked") for o in r["observations"])
    got = {k: v["scale"] for k, v in r["parameters"].items()}
    for name, want in (("ni_moment_scale", 0.8), ("drag_scale", 1 / 1.3), ("friction", 1.25),
                       ("coil_gain_2", 0.93), ("coil_gain_1", 1.0), ("coil_gain_3", 1.0)):  # fmt: skip
        lo, hi = r["parameters"][name]["ci95"]
        assert lo <= want <= hi, (name, lo, hi)
        # Friction is held to 5 % unless the fit itself reports that these sessions do not
        # determine it to 5 % (its 95 % interval wider than x0.95-1.05 and the note), the rule
        # of tests/test_fit_draws.py: free motion on the 60 nm film sees friction only through
        # the speed offset mu W' / c. Measured here: 1.300 (interval 1.18-1.44) before issue
        # 15's re-fitted profile, 1.318 (1.18-1.47, flagged) with it; the others within 4 %.
        f = got[name]
        flagged = (
            name == "friction"
            and max(f / lo, hi / f) > 1.05
            and any(n.startswith("friction: 95 % interval") for n in r["notes"])
        )
        assert flagged or got[name] == pytest.approx(want, rel=0.05), (name, got)
    for name in (wall, post):
        assert main(["compare", name, "--rig", str(out), "--out", str(tmp_path / "c"),
                     "--no-tracker"]) == 0  # fmt: skip
        j = json.loads((tmp_path / "c" / "comparison.json").read_text())
        assert j["rig"]["chosen_by"] == "--rig"
        assert j["forces"]["session_vs_twin_true"]["rmse_uN"] < min(j["robot"]["resolution_uN"])
