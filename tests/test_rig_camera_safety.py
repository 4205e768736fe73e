"""Rig cameras (replay, OpenCV VideoCapture, optional harvesters) and the host safety
supervisor."""

from __future__ import annotations

import numpy as np
import pytest

from ufsmm_sim.errors import SafetyError
from ufsmm_sim.rig.safety import Supervisor

cv2 = pytest.importorskip("cv2")


def _frames(n: int) -> list[np.ndarray]:
    return [np.full((24, 32, 3), (10 * i, 100, 200), np.uint8) for i in range(n)]


def test_replay_camera_png_folder(tmp_path):
    from ufsmm_sim.rig.camera import ReplayCamera

    for i, rgb in enumerate(_frames(3)):
        cv2.imwrite(str(tmp_path / f"frame_{i:05d}.png"), rgb[:, :, ::-1])
    (tmp_path / "timestamps.csv").write_text("index,t_s\n0,1.0\n1,1.025\n2,1.05\n")
    cam = ReplayCamera(tmp_path)
    frames = [cam.read() for _ in range(3)]
    assert [f.t_s for f in frames] == [1.0, 1.025, 1.05]
    np.testing.assert_array_equal(frames[2].rgb, _frames(3)[2])  # RGB order preserved
    with pytest.raises(EOFError):
        cam.read()


def test_videocapture_camera_file_timestamps(tmp_path):
    from ufsmm_sim.rig.camera import VideoCaptureCamera

    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 40.0, (32, 24))
    if not w.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG AVI")
    for rgb in _frames(4):
        w.write(rgb[:, :, ::-1])
    w.release()
    cam = VideoCaptureCamera(str(path))
    try:
        ts = [cam.read().t_s for _ in range(4)]
    finally:
        cam.close()
    assert np.all(np.diff(ts) > 0)  # per-frame media time, monotonic
    np.testing.assert_allclose(np.diff(ts), 1 / 40.0, atol=1e-3)


def test_harvesters_camera_optional():
    pytest.importorskip("harvesters", reason="optional GenICam support (pip install harvesters)")


def test_supervisor_trips_and_latches():
    zeroed = []
    sup = Supervisor(
        max_lost_frames=2, max_frame_age_s=0.1, workspace_radius_m=0.01, clock=lambda: 10.0
    )
    sup.on_trip = zeroed.append
    sup.report_tracking(False)
    sup.report_tracking(False)
    with pytest.raises(SafetyError, match="tracking lost for 3 frames"):
        sup.report_tracking(False)
    assert len(zeroed) == 1
    with pytest.raises(SafetyError):
        sup.check()  # latched
    sup.reset()
    sup.report_frame(9.95)
    with pytest.raises(SafetyError, match="stale frame"):
        sup.report_frame(9.5)
    sup.reset()
    sup.report_pose(0.005, 0.005)
    with pytest.raises(SafetyError, match="workspace"):
        sup.report_pose(0.009, 0.009)
    assert len(zeroed) == 3
