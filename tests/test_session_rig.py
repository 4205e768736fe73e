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
import json
import math
import shutil

import numpy as np
import pytest

from ufsmm_sim.catalog import data_path, load_robot
from ufsmm_sim.cli import main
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
pytestmark = pytest.mark.skipif(
    bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)
)
ROBOT = 6
HIDDEN = TwinParams(
    ni_moment_scale=0.8, coil_gain=(1.0, 1.0, 0.93, 1.0), drag_scale=1 / 1.3, friction_scale=1.25
)


def _record_twin(path, plan: str):
    from ufsmm_sim.twin import record_synthetic_session

    rob = load_robot(ROBOT)
    record_synthetic_session(
        path,
        ExcitationPolicy(identification_plans()[plan], contact_N=2 * float(max(rob.resolution_N))),
        robot=ROBOT,
        hidden=HIDDEN,
        scene=identification_scene(),
        pose=IDENTIFICATION_STARTS[plan],
        seed=3,
        tracker_factory=default_tracker_factory(),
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
        port, camera=ReplayCamera(frames_dir), rig=rig_file, supervisor=Supervisor(math.inf)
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
            for cmd in commands:
                frame = be.grab_frame()
                st = be.state()
                w.write(frame, st, reading=tracker.update(frame), commanded_A=cmd,
                        measured_A=st.currents_A)  # fmt: skip
                be.set_currents(cmd)
                be.step(1 / cam.fps)
    finally:
        be.close()


@pytest.fixture(scope="module")
def rig_sessions(tmp_path_factory):
    from ufsmm_sim.rig.emulator import FirmwareEmulator

    root = tmp_path_factory.mktemp("rigsess")
    emu = FirmwareEmulator()
    emu.start()
    try:
        out = {}
        for plan in ("wall", "post"):
            cmds = _record_twin(root / f"twin_{plan}", plan)
            _record_on_rig(emu.port, root / f"twin_{plan}" / "frames", cmds, root / plan)
            out[plan] = root / plan
    finally:
        emu.stop()
    out["root"] = root
    return out


def test_rig_session_is_self_describing(rig_sessions):
    meta = json.loads((rig_sessions["wall"] / "meta.json").read_text())
    assert meta["source"] == "rig"
    assert meta["robot"]["id"] == ROBOT and meta["robot"]["ky_N_per_m"] == pytest.approx(0.215)
    assert meta["camera"]["pixel_size_m"] == pytest.approx(6.17e-6)
    assert meta["rig"]["file"] == str(data_path("rig_default.yaml").resolve())
    assert len(meta["rig"]["coils"]) == 4 and "gain" not in meta["rig"]["coils"][0]
    assert meta["rig"]["config"]["name"] == "default-rig"  # the rig file's content
    assert {o["name"] for o in meta["scene"]["obstacles"]} == {"wall", "post"}
    assert meta["software"].startswith("ufsmm-sim ") and "mujoco" in meta["versions"]
    s = load_session(rig_sessions["wall"])
    assert s.source == "rig" and s.obs_source == "track" and s.truth_pose is None
    with pytest.raises(Exception, match="only twin-made sessions have ground truth"):
        load_session(rig_sessions["wall"], observe="truth")


def test_rig_session_is_compared_and_fitted_with_no_edits(rig_sessions, tmp_path):
    wall, post = str(rig_sessions["wall"]), str(rig_sessions["post"])
    assert main(["compare", wall, "--out", str(tmp_path / "c"), "--no-tracker"]) == 0
    j = json.loads((tmp_path / "c" / "comparison.json").read_text())
    assert j["rig"]["chosen_by"].startswith("shipped default")
    assert j["observations"] == "track" and j["tracker_state"] == "off"
    assert not any("not installed" in n for n in j["notes"])
    res = min(j["robot"]["resolution_uN"])
    # the default rig is not the hidden one: its forces are off by more than a resolution
    assert j["forces"]["session_vs_twin_true"]["rmse_uN"] > res
    out = tmp_path / "rig_fitted.yaml"
    rc = main(["fit", wall, post, "--out", str(out), "--report", str(tmp_path / "fit.json"),
               "--workers", "2"])  # fmt: skip
    assert rc == 0
    rep = json.loads((tmp_path / "fit.json").read_text())
    assert all(o["force"].startswith("tracked") for o in rep["observations"])
    got = {k: v["scale"] for k, v in rep["parameters"].items()}
    for name, want in (("ni_moment_scale", 0.8), ("drag_scale", 1 / 1.3), ("friction", 1.25),
                       ("coil_gain_2", 0.93), ("coil_gain_1", 1.0)):  # fmt: skip
        assert got[name] == pytest.approx(want, rel=0.05), (name, got)
    # a rig session's stiffness carries Table I's drift: it widens the force-scale intervals
    assert rep["uncertainty_budget"]["systematic_sigmas"]["stiffness"][0] > 0.05
    # the fitted rig brings the twin within the robot's resolution
    assert main(["compare", wall, "--rig", str(out), "--out", str(tmp_path / "c2"),
                 "--no-tracker"]) == 0  # fmt: skip
    j2 = json.loads((tmp_path / "c2" / "comparison.json").read_text())
    assert j2["rig"]["chosen_by"] == "--rig"
    assert j2["forces"]["session_vs_twin_true"]["rmse_uN"] < res


def test_rig_session_without_readings_is_tracked_then_fitted(rig_sessions, tmp_path):
    s = shutil.copytree(rig_sessions["wall"], tmp_path / "wall")
    from ufsmm_sim.session import SessionReader, write_session_tracks

    write_session_tracks(s, {}, "nothing")  # empty the track_* columns
    assert main(["fit", str(s), "--params", "friction", "--out", str(tmp_path / "x.yaml")]) == 2
    # compare tracks the frames itself (in memory), fit needs them written
    assert main(["compare", str(s), "--no-tracker", "--out", str(tmp_path / "c")]) == 2
    assert main(["compare", str(s), "--out", str(tmp_path / "c")]) == 0
    n = len(SessionReader(s))
    assert main(["track", str(s), "--write-session"]) == 0
    meta = json.loads((s / "meta.json").read_text())
    assert meta["tracked_by"]["tracker"].endswith("ColorTracker")
    sd = load_session(s)
    assert sd.n == n and sd.obs_source == "track" and sd.obs_ok.sum() > 0.8 * n
    rc = main(["fit", str(s), "--params", "drag_scale,friction", "--no-stages", "--max-iter",
               "3", "--bootstrap", "200", "--workers", "1", "--out", str(tmp_path / "y.yaml")])  # fmt: skip
    assert rc == 0
