"""H.264 video files that browsers play: RGB frames piped into ffmpeg's libx264.

OpenCV's wheel writes ``mp4v`` (MPEG-4 Part 2) only, which browsers do not play; videos here
are H.264 in an MP4 container with ``yuv420p`` chroma (what every browser decodes) and the
index at the front (``+faststart``, so a page can play it while loading).

The encoder is the system ``ffmpeg`` when it has libx264 (Debian's has), else the one the
``imageio-ffmpeg`` dependency ships (a static build with libx264). Nothing is downloaded.

Speed (issue 18): a frame is handed to a writer thread and the caller goes on; the thread
feeds the pipe (the GIL is released while it blocks on ffmpeg). Written in the caller's
thread, a 640 x 512 frame (983 kB through the 64 kB default pipe) blocked the scenario loop
~1.5 ms a frame while ffmpeg read it in chunks; the pipe is also widened to one frame where
the system allows it. Frames reach the file in the order written.
"""

from __future__ import annotations

import functools
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from ufsmm_sim.queue_worker import QueueWorker


@functools.cache
def ffmpeg_exe() -> str:
    """Path of an ffmpeg with libx264.

    Raises
    ------
    RuntimeError
        Neither the system ffmpeg nor imageio-ffmpeg's has libx264.
    """
    candidates = []
    system = shutil.which("ffmpeg")
    if system:
        candidates.append(system)
    try:
        import imageio_ffmpeg

        candidates.append(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):
        pass
    for exe in candidates:
        try:
            out = subprocess.run(
                [exe, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=20
            ).stdout
        except (OSError, subprocess.SubprocessError):
            continue
        if "libx264" in out:
            return exe
    raise RuntimeError(
        "no ffmpeg with libx264 found (tried: "
        + (", ".join(candidates) or "none")
        + "); install Debian's ffmpeg or the Python package imageio-ffmpeg"
    )


class H264Writer:
    """Write RGB frames of one size to an H.264 MP4 file.

    Parameters
    ----------
    path : str or Path
        Output file (``.mp4``); its folder must exist.
    fps : float
        Frame rate of the file.
    size : (width, height)
        Frame size in pixels; odd sizes are padded by one pixel (yuv420p needs even ones).
    crf : int
        libx264 quality (lower is better; 23 is its default).

    Raises
    ------
    OSError
        The encoder could not be started or the file not written (on :meth:`close`); an
        encoder that stopped while frames were queued is reported by the next
        :meth:`write` or by :meth:`close`.
    """

    QUEUE_FRAMES = 8
    """Frames queued for the writer thread at most (then :meth:`write` waits for it)."""

    def __init__(self, path, fps: float, size: tuple[int, int], crf: int = 23) -> None:
        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        if self.size[0] < 2 or self.size[1] < 2:
            raise ValueError(f"video size must be at least 2 x 2 px, got {self.size}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        w, h = self.size
        cmd = [
            ffmpeg_exe(),
            "-hide_banner",
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{w}x{h}",
            "-r",
            f"{float(fps):g}",
            "-i",
            "-",
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-c:v",
            "libx264",
            "-preset",
            "veryfast",
            "-crf",
            str(int(crf)),
            "-pix_fmt",
            "yuv420p",
            "-movflags",
            "+faststart",
            str(self.path),
        ]
        try:
            self._proc = subprocess.Popen(
                cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            )
        except OSError as exc:
            raise OSError(f"cannot start ffmpeg for {self.path}: {exc}") from exc
        _widen_pipe(self._proc.stdin, 3 * w * h)
        self.frames = 0
        # frames into ffmpeg's stdin on a worker thread; after a failure it keeps draining
        # (write never blocks on a dead encoder) and leaves the error for the caller
        self._worker = QueueWorker(
            self._proc.stdin.write,
            name=f"h264-writer {self.path.name}",
            maxsize=self.QUEUE_FRAMES,
            catch=(BrokenPipeError, OSError, ValueError),
        )

    def write(self, rgb: np.ndarray) -> None:
        """Append one frame, uint8 (height, width, 3) RGB of the writer's size."""
        a = np.ascontiguousarray(rgb, dtype=np.uint8)
        if a.shape != (self.size[1], self.size[0], 3):
            raise ValueError(
                f"frame shape {a.shape} does not match the video's {self.size[1]} x "
                f"{self.size[0]} x 3"
            )
        self._raise_if_failed()
        if not self._worker.alive:
            raise OSError(f"{self.path} is closed")
        self._worker.put(a.tobytes())  # a copy: the caller may reuse its array
        self.frames += 1

    def _raise_if_failed(self) -> None:
        if self._worker.error is not None:
            raise OSError(
                f"ffmpeg stopped while writing {self.path}: {self._stderr()}"
            ) from self._worker.error

    def close(self) -> None:
        """Finish the file. Safe to call twice."""
        if self._proc.stdin is None or self._proc.stdin.closed:
            return
        self._worker.close()
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        rc = self._proc.wait()
        err = self._stderr() if rc != 0 or self._worker.error is not None else ""
        self._proc.stderr.close()
        if rc != 0:
            raise OSError(f"ffmpeg failed writing {self.path} (exit {rc}): {err}")
        if self._worker.error is not None:
            raise OSError(
                f"ffmpeg stopped while writing {self.path}: {err}"
            ) from self._worker.error

    def _stderr(self) -> str:
        try:
            return self._proc.stderr.read().decode(errors="replace").strip()[-500:]
        except (OSError, ValueError):
            return ""

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _widen_pipe(pipe, nbytes: int) -> None:
    """Grow ``pipe``'s kernel buffer towards ``nbytes`` (Linux ``F_SETPIPE_SZ``, capped at
    ``/proc/sys/fs/pipe-max-size``); elsewhere, or where refused, the default stays (only
    slower)."""
    if not sys.platform.startswith("linux"):
        return
    import fcntl

    setsz = getattr(fcntl, "F_SETPIPE_SZ", 1031)
    try:
        cap = int(Path("/proc/sys/fs/pipe-max-size").read_text())
    except (OSError, ValueError):
        cap = 1 << 20
    try:
        fcntl.fcntl(pipe.fileno(), setsz, max(65536, min(int(nbytes), cap)))
    except OSError:
        pass
