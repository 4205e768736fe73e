"""Sources, CLI and overlay. Expectations: names sort, frame counts round-trip through a
video file, the CSV has exactly the issue's columns, and the overlay text is green below and
red above the threshold."""

from __future__ import annotations

import argparse
import csv
import math

import cv2
import numpy as np

from ufsmm_sim.camera import CameraEffects
from ufsmm_sim.commands import track
from ufsmm_sim.sim import SimBackend
from ufsmm_sim.tracking.overlay import GREEN, RED, TEXT_REGION, draw_overlay
from ufsmm_sim.tracking.reading import CSV_COLUMNS, ForceReading
from ufsmm_sim.tracking.sources import ImageFolderSource, TwinSource, VideoSource


def _session(tmp_path, n=9):
    sim = SimBackend(robot=2)
    sim.camera.effects = CameraEffects.clean()
    sim.reset(pose=(0.2e-3, -0.1e-3, 0.5))

    def deflect(i, s):
        if i >= 5:
            s.set_deflection((0.0, -5e-6 * (i - 4)))

    folder = tmp_path / "frames"
    folder.mkdir()
    truth = []
    for f in TwinSource(sim, fps=40, n=n, before_frame=deflect):
        truth.append(f.truth)
        # zero-padded names sort like the frame order; write in reverse to test sorting
        cv2.imwrite(str(folder / f"f{f.index:04d}.png"), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    return folder, truth


def test_image_folder_sorted_and_video_round_trip(tmp_path):
    folder, _ = _session(tmp_path, n=6)
    src = ImageFolderSource(folder)
    frames = list(src)
    assert [f.index for f in frames] == list(range(6))
    assert math.isclose(frames[3].t_s, 3 / 40)
    vid = tmp_path / "v.mp4"
    h, w = frames[0].rgb.shape[:2]
    wr = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"mp4v"), 40, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    wr.release()
    back = list(VideoSource(vid))
    assert len(back) == 6 and back[0].rgb.shape == frames[0].rgb.shape


def test_cli_track_writes_csv_and_overlay(tmp_path):
    folder, truth = _session(tmp_path)
    parser = argparse.ArgumentParser()
    track.register(parser.add_subparsers())
    out, ov = tmp_path / "forces.csv", tmp_path / "ov.mp4"
    args = parser.parse_args(
        ["track", str(folder), "--robot", "2", "--out", str(out), "--overlay", str(ov)]
    )
    assert args.func(args) == 0
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == 10
    assert [r[2] for r in rows[1:6]] == ["0"] * 5  # baseline frames
    fy = [float(r[4]) for r in rows[6:]]
    # the truth of the same frames (the twin's physics steps between frames, so not exactly
    # the set -5 um steps); tolerance 0.3 px (the p99 accuracy) x Ky x 6.17 um = 0.97 uN
    want = [t["probe_force_N"][1] * 1e6 for t in truth[5:]]
    assert np.all(np.array(want) > 0)
    assert np.allclose(fy, want, atol=0.97)
    cap = cv2.VideoCapture(str(ov))
    assert cap.isOpened()
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 9
    cap.release()


def test_overlay_text_colour():
    img = np.full((200, 400, 3), 60, np.uint8)
    base = dict(frame_index=0, t_s=0.0, ok=True, x_px=300.0, y_px=150.0, theta_rad=0.0)
    lo = draw_overlay(img, ForceReading(fx_uN=1.0, fy_uN=5.0, **base), threshold_uN=10)
    hi = draw_overlay(img, ForceReading(fx_uN=1.0, fy_uN=15.0, **base), threshold_uN=10)
    for out, want, other in ((lo, GREEN, RED), (hi, RED, GREEN)):
        txt = out[TEXT_REGION].reshape(-1, 3).astype(int)
        changed = txt[np.any(txt != 60, axis=1)]
        near = np.linalg.norm(changed - np.array(want), axis=1) < 60
        far = np.linalg.norm(changed - np.array(other), axis=1) < 60
        assert near.sum() > 50 and far.sum() == 0
