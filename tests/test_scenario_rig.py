"""The scenario runner on the rig backend: the real firmware in simavr behind a pty, and a
file-replay camera (frames recorded in the twin). The same autopilot, tracker and outputs
run unchanged; the coils end at zero."""

from __future__ import annotations

import json

import pytest

from tests.conftest import REPO
from ufsmm_sim.errors import SafetyError
from ufsmm_sim.rig.driver import LinkError
from ufsmm_sim.rig.emulator import FirmwareEmulator, missing_tools
from ufsmm_sim.scenario import run_scenario
from ufsmm_sim.scenario_spec import load_scenario

MISSING = missing_tools()
needs_emulator = pytest.mark.skipif(
    bool(MISSING), reason="firmware emulator needs: " + ", ".join(MISSING)
)


@pytest.mark.slow
@needs_emulator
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


class _LinkDiesMidRun:
    """A rig backend (the twin's frames and state behind it) whose link dies at frame
    ``fail_at``: ``step`` raises LinkError, after which the "board" refuses every command with
    a SafetyError, the clean-up's too. The first runner raised that clean-up SafetyError and
    the LinkError, the cause, was only its context; it also left log.csv open."""

    n_coils = 4
    has_truth = False

    def __init__(self, sim, fail_at: int) -> None:
        self.sim, self.fail_at = sim, fail_at
        self.rig = sim.rig
        self.frames = 0
        self.dead = False
        self.closed = False

    def grab_frame(self, roi=None):
        self.frames += 1
        return self.sim.grab_frame(roi)

    def state(self):
        return self.sim.state()

    def set_currents(self, currents_A) -> None:
        if self.dead:
            raise SafetyError("coil driver fault: board refused SET_CURRENTS: FAULT_LATCHED")
        self.sim.set_currents(currents_A)

    def step(self, dt_s: float) -> None:
        if self.frames >= self.fail_at:
            self.dead = True
            raise LinkError("no reply from the coil driver at 'fake' (test: link cut)")
        self.sim.step(dt_s)

    def close(self) -> None:
        self.closed = True
        self.sim.close()


def test_a_clean_up_error_rides_on_the_error_that_stopped_the_run(tmp_path, monkeypatch):
    import ufsmm_sim.scenario as runner
    from ufsmm_sim.sim import SimBackend

    sc = load_scenario(REPO / "scenarios" / "square_assembly.yaml")
    sim = SimBackend(robot=sc.robot, scene=sc.scene, seed=1)
    sim.reset(pose=sc.start_pose)
    fake = _LinkDiesMidRun(sim, fail_at=8)
    monkeypatch.setattr(runner, "build_backend", lambda *a, **k: fake)
    with pytest.raises(LinkError, match="link cut") as info:
        run_scenario(sc, tmp_path / "out", backend="rig", port="fake", camera="fake")
    notes = getattr(info.value, "__notes__", [])
    assert any("zeroing the coils: SafetyError: coil driver fault" in n for n in notes), notes
    assert fake.closed  # the runner closed the backend it made
    rows = (tmp_path / "out" / "log.csv").read_text().splitlines()
    assert len(rows) == 1 + 8  # header + every frame before the failure, flushed and closed
