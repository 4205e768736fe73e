"""Sinks of the closed loop: each consumes :class:`~ufsmm_sim.control.loop.Record` s.

* :class:`ForceStats`    forces, violations and tracking losses for the run's summary
* :class:`LogSink`       ``log.csv`` (per frame: phase, commands, tracked and true pose/force)
* :class:`VideoSink`     the overlay video (force readout green below the threshold, red above)
* :class:`SessionSink`   a session recording (:mod:`ufsmm_sim.session`)
* :class:`ShadowSink`    a twin beside the backend on the same commands (``shadow.csv``)

Truth (``record.state``) is read only where the backend has it (``has_truth``) and only for
scoring and logging, never fed back.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ufsmm_sim.forces import force_metric

LOG_COLUMNS = (
    "frame",
    "t_s",
    "phase",
    "cmd_A_0",
    "cmd_A_1",
    "cmd_A_2",
    "cmd_A_3",
    "req_fx_uN",
    "req_fy_uN",
    "track_ok",
    "track_x_um",
    "track_y_um",
    "track_theta_deg",
    "track_fx_uN",
    "track_fy_uN",
    "true_x_um",
    "true_y_um",
    "true_theta_deg",
    "true_fx_uN",
    "true_fy_uN",
)
"""Columns of ``log.csv`` (``req_*`` is the request after the limiter: what was actuated)."""


class ForceStats:
    """Per-frame force metrics on the threshold's axis and the run's counts.

    Parameters
    ----------
    threshold_N : float
    axis : {"magnitude", "y"}
    has_truth : bool
        Count violations on the true force (twin) or, without truth (rig), on the tracked one.
    """

    def __init__(self, threshold_N: float, axis: str, has_truth: bool) -> None:
        self.threshold_N = float(threshold_N)
        self.axis = axis
        self.has_truth = bool(has_truth)
        self.t_s: list[float] = []
        self.tracked_N: list[float] = []
        self.true_N: list[float] = []
        self.ok: list[bool] = []
        self.phases: list[str] = []
        self._max_tracked = math.nan

    def write(self, rec) -> None:
        r = rec.reading
        self.t_s.append(rec.t_s)
        f_est = (r.fx_uN * 1e-6, r.fy_uN * 1e-6)
        tracked = force_metric(f_est, self.axis) if r.ok else math.nan
        self.tracked_N.append(tracked)
        if tracked > self._max_tracked or not math.isfinite(self._max_tracked):
            self._max_tracked = tracked
        true = force_metric(rec.state.probe_force_N, self.axis) if self.has_truth else math.nan
        self.true_N.append(true)
        self.ok.append(bool(r.ok))
        self.phases.append(rec.phase)

    def close(self) -> None:
        pass

    @property
    def violations(self) -> int:
        """Frames above the threshold: true force in the twin, tracked force on the rig."""
        f = np.array(self.true_N if self.has_truth else self.tracked_N, dtype=float)
        return int(np.sum(np.nan_to_num(f) > self.threshold_N))

    def max_tracked_uN(self) -> float | None:
        """Largest tracked force so far, uN (None before the first ok reading)."""
        m = self._max_tracked
        return m * 1e6 if math.isfinite(m) else None

    def max_true_uN(self) -> float | None:
        return float(np.max(self.true_N) * 1e6) if self.has_truth and self.true_N else None

    @property
    def lost_frames(self) -> int:
        return len(self.ok) - sum(self.ok)


def _f(v: float, nd: int) -> str:
    return f"{v:.{nd}f}"


class LogSink:
    """``log.csv`` with :data:`LOG_COLUMNS`, one row per frame (true columns NaN on the rig)."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._w = csv.writer(self._fh)
        self._w.writerow(LOG_COLUMNS)

    def write(self, rec) -> None:
        r, st = rec.reading, rec.state
        req = rec.applied.force_N
        self._w.writerow(
            [
                rec.index,
                _f(rec.t_s, 4),
                rec.phase,
                *(f"{c:.5f}" for c in rec.currents_A),
                _f(req[0] * 1e6, 4),
                _f(req[1] * 1e6, 4),
                int(r.ok),
                _f(r.x_m * 1e6, 2),
                _f(r.y_m * 1e6, 2),
                _f(math.degrees(r.theta_rad), 3),
                _f(r.fx_uN, 4),
                _f(r.fy_uN, 4),
                _f(st.robot_pose[0] * 1e6, 2),
                _f(st.robot_pose[1] * 1e6, 2),
                _f(math.degrees(st.robot_pose[2]), 3),
                _f(st.probe_force_N[0] * 1e6, 4),
                _f(st.probe_force_N[1] * 1e6, 4),
            ]
        )

    def close(self) -> None:
        self._fh.close()


class VideoComposer:
    """The overlay video at ``scale``: the last full frame, downscaled once, with each ROI
    frame pasted in (parts outside the ROI are not moving), and the tracker overlay drawn at
    the video's own resolution so its text stays legible."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.canvas = None

    def compose(self, frame, full: bool) -> np.ndarray:
        import cv2

        s = self.scale
        small = cv2.resize(frame.rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        if full or self.canvas is None:
            self.canvas = small
            return small.copy()
        img = self.canvas.copy()
        c0, r0 = round(frame.origin_px[0] * s), round(frame.origin_px[1] * s)
        h, w = min(small.shape[0], img.shape[0] - r0), min(small.shape[1], img.shape[1] - c0)
        img[r0 : r0 + h, c0 : c0 + w] = small[:h, :w]
        return img


class VideoSink:
    """The live overlay as ``video.mp4`` (H.264, :mod:`ufsmm_sim.video`), ``scale`` x the
    sensor size.

    The composing, the overlay and the encoding run on a worker thread (issue 18): the
    loop hands over each record and goes on (OpenCV's resize and drawing and the pipe to
    ffmpeg release the GIL, so they overlap the loop's next frame). Records are frozen and
    frames are not written to after the grab, so the worker reads them safely; the video
    is the same frame for frame. A failure in the worker is raised by the next
    :meth:`write` or by :meth:`close`.

    Parameters
    ----------
    path : Path
    cam : CameraConfig
    overlay : callable
        ``overlay(image, reading, threshold_N, parts, scale=..., mode=...)`` (the
        perception's :meth:`~ufsmm_sim.control.perception.Perception.overlay`); called on
        the worker thread.
    threshold_N : float
    axis : str
    scale : float
    """

    QUEUE_RECORDS = 4
    """Records waiting for the worker at most (then :meth:`write` waits)."""

    def __init__(self, path: Path, cam, overlay, threshold_N: float, axis: str, scale: float):
        from ufsmm_sim.queue_worker import QueueWorker
        from ufsmm_sim.video import H264Writer

        self.composer = VideoComposer(scale)
        self.overlay = overlay
        self.threshold_N, self.axis, self.scale = threshold_N, axis, scale
        vw, vh = round(cam.width_px * scale), round(cam.height_px * scale)
        self._w = H264Writer(path, cam.fps, (vw, vh))
        self._reported = False
        self._worker = QueueWorker(self._encode, name="video-sink", maxsize=self.QUEUE_RECORDS)

    def write(self, rec) -> None:
        if rec.frame is None:
            return
        self._raise_if_failed()
        if not self._worker.alive:
            raise RuntimeError("VideoSink.write after close")
        if self._worker.error is None:
            self._worker.put(rec)

    def _encode(self, rec) -> None:
        """On the worker thread: compose, overlay and encode one record."""
        view = self.composer.compose(rec.frame, rec.full_frame)
        img = self.overlay(
            view, rec.reading, self.threshold_N, rec.parts, scale=self.scale, mode=self.axis
        )
        self._w.write(img)

    def _raise_if_failed(self) -> None:
        """Raise the worker's failure in this thread, once."""
        if self._worker.error is not None and not self._reported:
            self._reported = True
            raise self._worker.error

    def close(self) -> None:
        self._worker.close()
        try:
            self._w.close()
        finally:
            self._raise_if_failed()  # the worker's failure is the cause of any other


class SessionSink:
    """Every frame's commands, reading and state into a session and, when ``store``, the frame
    itself on the ``stride`` (lossless PNG of a noisy full frame costs ~80 ms and ~2 MB):
    only full frames when ``full_only``, else whatever the loop grabbed (the console's
    window)."""

    def __init__(self, writer, stride: int = 1, full_only: bool = True, store: bool = True):
        self.writer = writer
        self.stride = max(1, int(stride))
        self.full_only = bool(full_only)
        self.store = bool(store)

    def write(self, rec) -> None:
        on_stride = self.store and rec.index % self.stride == 0 and rec.frame is not None
        stored = rec.frame if on_stride and (rec.full_frame or not self.full_only) else None
        self.writer.write(
            stored, state=rec.state, reading=rec.reading, commanded_A=rec.currents_A, t_s=rec.t_s
        )

    def close(self) -> None:
        self.writer.close()


class ShadowSink:
    """A twin beside the backend on the same commands (:class:`ufsmm_sim.twin.shadow.Shadow`);
    per frame its force and the discrepancy go to ``shadow.csv``."""

    COLUMNS = ("t_s", "twin_fx_uN", "twin_fy_uN", "discrepancy_uN", "rmse_uN", "alarm")

    def __init__(self, shadow, path: Path) -> None:
        self.shadow = shadow
        self._fh = open(path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._w = csv.writer(self._fh)
        self._w.writerow(self.COLUMNS)

    def write(self, rec) -> None:
        rep = self.shadow.update(rec.currents_A, rec.reading, rec.t_s)
        self._w.writerow(
            [
                f"{rep.t_s:.4f}",
                f"{rep.twin_force_uN[0]:.4f}",
                f"{rep.twin_force_uN[1]:.4f}",
                "" if rep.discrepancy_uN is None else f"{rep.discrepancy_uN:.4f}",
                f"{rep.rmse_uN:.4f}",
                int(rep.alarm),
            ]
        )

    def summary(self) -> dict:
        return self.shadow.summary()

    def close(self) -> None:
        self._fh.close()
        self.shadow.close()
