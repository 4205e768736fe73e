"""The scenario runner on the rig backend: the real firmware in simavr behind a pty, and a
file-replay camera (frames recorded in the twin). The same autopilot, tracker and outputs
run unchanged; the coils end at zero."""

from __future__ import annotations

import json

import pytest

from tests.conftest import REPO
from ufsmm_sim.rig.emulator import FirmwareEmulator, missing_tools
from ufsmm_sim.scenario import run_scenario
from ufsmm_sim.scenario_spec import load_scenario

MISSING = missing_tools()
pytestmark = pytest.mark.skipif(
    bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)
)


def test_square_assembly_runs_on_the_emulated_board_with_replayed_frames(tmp_path):
    from ufsmm_sim.rig.driver import CoilDriver
    from ufsmm_sim.session import SessionWriter
    from ufsmm_sim.sim import SimBackend

    sc = load_scenario(REPO / "scenarios" / "square_assembly.yaml")
    # a "rig camera" recording: the twin's view of the scenario's start, 60 frames
    sim = SimBackend(robot=sc.robot, scene=sc.scene, seed=1)
    sim.reset(pose=sc.start_pose)
    with SessionWriter(tmp_path / "rec", sim=sim) as w:
        for _ in range(60):
            w.write(sim.grab_frame(), state=sim.state())
            sim.step(0.025)
    emu = FirmwareEmulator()
    emu.start()
    try:
        res = run_scenario(
            sc,
            tmp_path / "out",
            backend="rig",
            port=emu.port,
            camera=tmp_path / "rec" / "frames",
            max_frames=40,
        )
        s = res.summary
        assert s["backend"] == "rig" and s["frames"] == 40
        assert s["max_true_force_uN"] is None  # the rig has no truth
        assert s["tracking_lost_frames"] <= 6  # the 5 baseline frames, then tracked
        meta = json.loads((tmp_path / "out" / "session" / "meta.json").read_text())
        assert meta["source"] == "rig" and meta["n_frames"] == 40
        # after the run the board's outputs are at zero
        drv = CoilDriver(emu.port)
        drv.open()
        try:
            st = drv.get_status()
            assert list(st.measured_mA) == [0, 0, 0, 0]
        finally:
            drv.close()
    finally:
        emu.stop()
