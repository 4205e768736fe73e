"""Cameras for the rig: each has ``read() -> Frame`` and ``close()``.

- :class:`VideoCaptureCamera`: OpenCV ``VideoCapture`` (a video file, or a UVC device index).
- :class:`ReplayCamera`: a folder of PNG frames from a recorded session (sorted by name);
  timestamps from ``timestamps.csv`` (``index,t_s``) in the folder if present, else
  ``index / fps``.
- :class:`HarvestersCamera`: a GenICam camera through the optional ``harvesters`` package.

Timestamps (``Frame.t_s``) are seconds on ``time.monotonic``'s clock for live cameras, so the
safety supervisor can compare them with "now"; for files they are the file's own media time
(replay is not live; construct the backend's Supervisor with a large ``max_frame_age_s`` or
``ReplayCamera(live_clock=True)`` to restamp frames as they are read).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from ufsmm_sim.backend import Frame


class VideoCaptureCamera:
    """OpenCV camera. ``source``: a path (video file) or an int (UVC device index).

    Live sources are stamped with ``time.monotonic()`` at the middle of the exposure
    (grab time minus half of ``exposure_s``); files with their ``CAP_PROP_POS_MSEC``.
    """

    def __init__(self, source: str | int, *, exposure_s: float = 0.0) -> None:
        import cv2

        self._cv2 = cv2
        self.live = isinstance(source, int)
        self.cap = cv2.VideoCapture(source if self.live else str(source))
        if not self.cap.isOpened():
            raise OSError(f"cannot open camera/video {source!r}")
        self.exposure_s = exposure_s
        self.index = 0

    def read(self) -> Frame:
        ok, bgr = self.cap.read()
        t = time.monotonic() - self.exposure_s / 2
        if not ok:
            raise EOFError("camera returned no frame (end of file or device lost)")
        if not self.live:
            t = self.cap.get(self._cv2.CAP_PROP_POS_MSEC) / 1000.0
        frame = Frame(rgb=bgr[:, :, ::-1].copy(), t_s=t, index=self.index)
        self.index += 1
        return frame

    def close(self) -> None:
        self.cap.release()


class ReplayCamera:
    """Replays PNG frames from ``folder`` (sorted by file name)."""

    def __init__(
        self, folder: str | Path, *, fps: float = 40.0, loop: bool = False, live_clock: bool = False
    ) -> None:
        self.folder = Path(folder)
        self.paths = sorted(self.folder.glob("*.png"))
        if not self.paths:
            raise OSError(f"no PNG frames in {self.folder}")
        self.fps = fps
        self.loop = loop
        self.live_clock = live_clock
        self.index = 0
        self.times: dict[int, float] = {}
        ts = self.folder / "timestamps.csv"
        if ts.exists():
            with ts.open() as f:
                for row in csv.DictReader(f):
                    self.times[int(row["index"])] = float(row["t_s"])

    def read(self) -> Frame:
        import cv2

        i = self.index
        if i >= len(self.paths):
            if not self.loop:
                raise EOFError(f"replay of {self.folder} ended after {len(self.paths)} frames")
            i %= len(self.paths)
        bgr = cv2.imread(str(self.paths[i]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise OSError(f"cannot read {self.paths[i]}")
        if self.live_clock:
            t = time.monotonic()
        else:
            t = self.times.get(i, i / self.fps)
        frame = Frame(rgb=np.ascontiguousarray(bgr[:, :, ::-1]), t_s=t, index=self.index)
        self.index += 1
        return frame

    def close(self) -> None:
        pass


class HarvestersCamera:
    """GenICam camera (e.g. the rig's e2v-sensor industrial camera) via ``harvesters``.

    Parameters
    ----------
    cti : path
        The camera vendor's GenTL producer (``.cti``).
    serial_number : str, optional
        Which camera; the first one found if omitted.
    """

    def __init__(self, cti: str | Path, serial_number: str | None = None) -> None:
        try:
            from harvesters.core import Harvester
        except ImportError as exc:
            raise ImportError(
                "HarvestersCamera needs the optional package 'harvesters' (pip install harvesters)"
            ) from exc
        self.h = Harvester()
        self.h.add_file(str(cti))
        self.h.update()
        query = {"serial_number": serial_number} if serial_number else 0
        self.ia = self.h.create(query)
        self.ia.start()
        self.index = 0

    def read(self) -> Frame:
        with self.ia.fetch() as buf:
            comp = buf.payload.components[0]
            img = comp.data.reshape(comp.height, comp.width, -1).copy()
            # Host-side timestamp: device timestamps are on the camera's clock.
            t = time.monotonic()
        rgb = np.repeat(img[:, :, :1], 3, axis=2) if img.shape[2] == 1 else img[:, :, :3]
        frame = Frame(rgb=rgb.astype(np.uint8), t_s=t, index=self.index)
        self.index += 1
        return frame

    def close(self) -> None:
        self.ia.stop()
        self.ia.destroy()
        self.h.reset()
