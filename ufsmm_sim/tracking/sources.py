"""Frame sources behind one iterable interface yielding :class:`~ufsmm_sim.backend.Frame`."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2

from ufsmm_sim.backend import Frame

IMAGE_EXT = (".png", ".tif", ".tiff")


@dataclass(frozen=True)
class UnreadableFrame:
    """An image file of a folder that could not be decoded (yielded in its frame's place by
    ``ImageFolderSource(..., unreadable="mark")``).

    Attributes
    ----------
    index : int
        Frame counter from the source's start (the file's place in the sorted folder).
    t_s : float
        The frame's timestamp, s (as a readable frame there would have had).
    path : Path
        The file.
    reason : str
        Why it could not be read, naming the file.
    """

    index: int
    t_s: float
    path: Path
    reason: str


def _check_fps(fps: float) -> float:
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    return fps


class ImageFolderSource:
    """PNG/TIFF files sorted by name; ``t_s`` from ``frames.csv`` beside them (columns
    ``file,t_s`` or ``frame,t_s``), or from a session's ``frames.csv`` one folder up, if
    present, else ``index / fps``.

    A file that cannot be decoded (corrupt, truncated, not an image) raises OSError when
    iterated, or with ``unreadable="mark"`` is yielded as an :class:`UnreadableFrame` and the
    iteration goes on (``ufsmm-sim track`` writes it as a not-ok row).

    Raises
    ------
    FileNotFoundError
        The folder holds no PNG/TIFF file.
    ValueError
        ``fps`` is not finite and > 0, or ``frames.csv`` has a row without a numeric ``t_s``.
    """

    def __init__(
        self, path, fps: float = 40.0, unreadable: Literal["raise", "mark"] = "raise"
    ) -> None:
        self.path = Path(path)
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_EXT)
        if not self.files:
            raise FileNotFoundError(f"no PNG/TIFF images in {self.path}")
        if unreadable not in ("raise", "mark"):
            raise ValueError(f"unreadable must be 'raise' or 'mark', got {unreadable!r}")
        self.unreadable = unreadable
        self.fps = _check_fps(fps)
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
                    try:
                        self.times[key] = float(row["t_s"])
                    except (KeyError, TypeError, ValueError):
                        raise ValueError(
                            f"{csv_path}:{i + 2}: t_s {row.get('t_s')!r} is not a number "
                            "(expected columns file,t_s or frame,t_s)"
                        ) from None

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[Frame]:
        for i, p in enumerate(self.files):
            t = self.times.get(p.name, self.times.get(str(i), i / self.fps))
            try:
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            except cv2.error:  # some decoders raise instead of returning None
                img = None
            if img is None:
                reason = f"cannot read image {p} (corrupt, truncated or not a PNG/TIFF image)"
                if self.unreadable == "raise":
                    raise OSError(reason)
                yield UnreadableFrame(index=i, t_s=t, path=p, reason=reason)
                continue
            yield Frame(rgb=cv2.cvtColor(img, cv2.COLOR_BGR2RGB), t_s=t, index=i)


class VideoSource:
    """A video file read with ``cv2.VideoCapture``; ``t_s = index / fps`` (file fps unless
    given)."""

    def __init__(self, path, fps: float | None = None) -> None:
        self.path = str(path)
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise OSError(f"cannot open video {self.path} (not a video file OpenCV can read)")
        file_fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = _check_fps(
            fps or (file_fps if math.isfinite(file_fps) and file_fps > 0 else 40.0)
        )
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


def open_source(path, fps: float = 40.0, unreadable: Literal["raise", "mark"] = "raise"):
    """An image folder (``unreadable``: see :class:`ImageFolderSource`) or a video file."""
    p = Path(path)
    if p.is_dir():
        return ImageFolderSource(p, fps=fps, unreadable=unreadable)
    if not p.exists():
        raise FileNotFoundError(f"no such video file or image folder: {p}")
    return VideoSource(p)
