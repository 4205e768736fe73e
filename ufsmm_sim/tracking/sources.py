"""Frame sources behind one iterable interface yielding :class:`~ufsmm_sim.backend.Frame`."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import cv2

from ufsmm_sim.backend import Frame

IMAGE_EXT = (".png", ".tif", ".tiff")


class ImageFolderSource:
    """PNG/TIFF files sorted by name; ``t_s`` from ``frames.csv`` beside them (columns
    ``file,t_s`` or ``frame,t_s``), or from a session's ``frames.csv`` one folder up, if
    present, else ``index / fps``."""

    def __init__(self, path, fps: float = 40.0) -> None:
        self.path = Path(path)
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_EXT)
        if not self.files:
            raise FileNotFoundError(f"no PNG/TIFF images in {self.path}")
        self.fps = float(fps)
        self.times: dict[str, float] = {}
        csv_path = self.path / "frames.csv"
        if not csv_path.exists() and (self.path.parent / "frames.csv").exists():
            # a session folder (ufsmm_sim.session): frames.csv beside frames/, with a
            # "frames/NNNNNN.png" file column (empty on rows of a strided recording)
            csv_path = self.path.parent / "frames.csv"
        if csv_path.exists():
            with open(csv_path, newline="") as fh:
                for i, row in enumerate(csv.DictReader(fh)):
                    key = Path(row["file"]).name if row.get("file") else str(row.get("frame", i))
                    self.times[key] = float(row["t_s"])

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[Frame]:
        for i, p in enumerate(self.files):
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise OSError(f"cannot read image {p}")
            t = self.times.get(p.name, self.times.get(str(i), i / self.fps))
            yield Frame(rgb=cv2.cvtColor(img, cv2.COLOR_BGR2RGB), t_s=t, index=i)


class VideoSource:
    """A video file read with ``cv2.VideoCapture``; ``t_s = index / fps`` (file fps unless
    given)."""

    def __init__(self, path, fps: float | None = None) -> None:
        self.path = str(path)
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise OSError(f"cannot open video {self.path}")
        self.fps = float(fps or cap.get(cv2.CAP_PROP_FPS) or 40.0)
        cap.release()

    def __iter__(self) -> Iterator[Frame]:
        cap = cv2.VideoCapture(self.path)
        i = 0
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                yield Frame(rgb=cv2.cvtColor(img, cv2.COLOR_BGR2RGB), t_s=i / self.fps, index=i)
                i += 1
        finally:
            cap.release()


class TwinSource:
    """Frames of a :class:`~ufsmm_sim.sim.SimBackend`, stepping ``1 / fps`` between them;
    ``n`` frames (None: forever). ``before_frame(i, sim)`` may change the scene."""

    def __init__(self, sim, fps: float = 40.0, n: int | None = None, before_frame=None):
        self.sim, self.fps, self.n, self.before_frame = sim, float(fps), n, before_frame

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        dt = round(1 / self.fps / self.sim.timestep_s) * self.sim.timestep_s
        while self.n is None or i < self.n:
            if self.before_frame:
                self.before_frame(i, self.sim)
            yield self.sim.grab_frame()
            self.sim.step(dt)
            i += 1


def open_source(path, fps: float = 40.0):
    """An image folder or a video file."""
    p = Path(path)
    if p.is_dir():
        return ImageFolderSource(p, fps=fps)
    if not p.exists():
        raise FileNotFoundError(f"no such video file or image folder: {p}")
    return VideoSource(p)
