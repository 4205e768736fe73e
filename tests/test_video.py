"""The H.264 writer feeds ffmpeg from a thread (issue 18): frames still reach the file whole
and in the order written, a caller may reuse its array at once, and an encoder that dies
is reported to the caller instead of being lost in the thread."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from ufsmm_sim.video import H264Writer, ffmpeg_exe


def _decode(path, w: int, h: int) -> np.ndarray:
    raw = subprocess.run(
        [ffmpeg_exe(), "-v", "error", "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
        capture_output=True,
        check=True,
    ).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3)


def test_frames_arrive_in_order_from_a_reused_array(tmp_path):
    """Random grey levels, one per frame, written from one array overwritten after each
    call: the decoded file has every frame, each at its own level (flat frames survive
    H.264 at crf 23 to within 2 grey levels)."""
    rng = np.random.default_rng(7)
    levels = rng.permutation(np.arange(20, 240, 4))[:30]
    w, h = 96, 64
    rgb = np.zeros((h, w, 3), np.uint8)
    with H264Writer(tmp_path / "v.mp4", 40.0, (w, h)) as wr:
        for v in levels:
            rgb[:] = v
            wr.write(rgb)
        assert wr.frames == len(levels)
    got = _decode(tmp_path / "v.mp4", w, h)
    assert got.shape[0] == len(levels)
    means = got.reshape(len(levels), -1).mean(axis=1)
    np.testing.assert_allclose(means, levels, atol=2.0)


def test_a_dead_encoder_is_reported_to_the_caller(tmp_path):
    w, h = 320, 256
    wr = H264Writer(tmp_path / "v.mp4", 40.0, (w, h))
    wr._proc.kill()
    wr._proc.wait()
    frame = np.zeros((h, w, 3), np.uint8)
    with pytest.raises(OSError, match="ffmpeg"):
        # the thread meets the broken pipe on the first frame; a later write raises it
        for _ in range(200):
            wr.write(frame)
    with pytest.raises(OSError, match="ffmpeg"):
        wr.close()
    wr.close()  # a second close is quiet


def test_wrong_frame_shape_is_refused(tmp_path):
    with H264Writer(tmp_path / "v.mp4", 40.0, (64, 48)) as wr:
        with pytest.raises(ValueError, match="48 x 64 x 3"):
            wr.write(np.zeros((64, 48, 3), np.uint8))


def _sink(tmp_path, overlay):
    from types import SimpleNamespace

    from ufsmm_sim.sinks import VideoSink

    cam = SimpleNamespace(width_px=128, height_px=96, fps=40.0)
    return VideoSink(tmp_path / "v.mp4", cam, overlay, 3e-6, "magnitude", 0.5)


def _record(level: int, full: bool = True):
    from types import SimpleNamespace

    from ufsmm_sim.backend import Frame

    rgb = np.full((96, 128, 3), level, np.uint8)
    frame = Frame(rgb=rgb, t_s=0.0, index=0, origin_px=(0, 0), truth={})
    return SimpleNamespace(frame=frame, full_frame=full, reading=None, parts={})


def test_video_sink_worker_keeps_the_order(tmp_path):
    """The sink composes and encodes on its worker thread: every record reaches the file,
    in order, each drawn by the overlay (here: a white square in one corner)."""

    def overlay(img, reading, threshold_N, parts, scale=1.0, mode="magnitude"):
        img[:8, :8] = 255
        return img

    rng = np.random.default_rng(3)
    levels = rng.permutation(np.arange(30, 200, 6))[:20]
    sink = _sink(tmp_path, overlay)
    for v in levels:
        sink.write(_record(int(v)))
    sink.close()
    got = _decode(tmp_path / "v.mp4", 64, 48)
    assert got.shape[0] == len(levels)
    np.testing.assert_allclose(got[:, 24:, 24:].reshape(len(levels), -1).mean(1), levels, atol=2)
    assert np.all(got[:, 1:6, 1:6] > 240)


def test_video_sink_raises_the_workers_failure(tmp_path):
    def overlay(img, *a, **k):
        raise ZeroDivisionError("overlay failed")

    sink = _sink(tmp_path, overlay)
    sink.write(_record(100))
    with pytest.raises(ZeroDivisionError, match="overlay failed"):
        sink.close()
