"""Run the real coil-driver firmware in simavr, its UART on a pty that pyserial can open.

:class:`FirmwareEmulator` builds the firmware ELF and the harness ``ufsmm_emu`` if needed,
starts the harness as a subprocess, reads the pty path it prints and stops it on
:meth:`~FirmwareEmulator.stop` (or ``with``). The harness also exits by itself when its
parent process dies, so a killed host never leaves a simavr process behind.

Where it builds (:func:`build`):

- in a source checkout (``hardware/`` beside ``ufsmm_sim/``), in place with ``make``
  (``hardware/firmware/build``, ``hardware/emulator/build``), as ``make -C hardware/firmware``
  would;
- from an installed package, whose sources ship as package data ``ufsmm_sim/hardware``,
  once into a user cache, ``$UFSMM_SIM_CACHE`` or ``$XDG_CACHE_HOME/ufsmm-sim`` or
  ``~/.cache/ufsmm-sim``, in a folder named by a hash of the sources and of the simavr
  library's name, so an upgrade builds anew and later runs reuse the build (and no longer
  need the compilers).

Tools needed to build: ``avr-gcc`` + ``avr-libc`` (firmware), ``gcc`` + ``make`` +
``libsimavr-dev`` (harness); :func:`missing_tools` names what is absent (with the Debian
packages), so tests can skip and ``rig emulate`` can say what to install.
"""

from __future__ import annotations

import contextlib
import ctypes.util
import fcntl
import hashlib
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

# what a build needs from the hardware/ folder (shipped as package data, see pyproject)
BUILD_FILES = ("firmware/Makefile", "firmware/src/*.c", "firmware/src/*.h")
BUILD_FILES += ("emulator/Makefile", "emulator/*.c")
APT_PACKAGES = "gcc-avr avr-libc gcc make libsimavr-dev"


class EmulatorError(RuntimeError):
    """The emulator could not be built or started."""


def hardware_dir() -> Path:
    """The firmware and emulator sources: ``hardware/`` of a checkout, or the installed
    package data ``ufsmm_sim/hardware``."""
    from ufsmm_sim.catalog import shipped_dir

    return shipped_dir("hardware")


def is_checkout(src: Path) -> bool:
    """A source checkout builds in place; an installed copy is never written to."""
    return (src / ".shipped").exists()


def cache_dir() -> Path:
    """The user cache the installed package builds into."""
    if os.environ.get("UFSMM_SIM_CACHE"):
        return Path(os.environ["UFSMM_SIM_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ufsmm-sim"


def missing_tools() -> list[str]:
    """Names (with their Debian packages) of the tools the firmware emulator needs to build
    and lacks."""
    missing = []
    for exe, pkg in (("avr-gcc", "gcc-avr"), ("gcc", "gcc"), ("make", "make")):
        if shutil.which(exe) is None:
            missing.append(f"{exe} (apt: {pkg})")
    include = [Path("/usr/lib/avr/include"), Path("/usr/avr/include"), Path("/usr/include")]
    if not any((d / "avr" / "io.h").exists() for d in include):
        missing.append("avr-libc headers (apt: avr-libc)")
    include = [Path("/usr/include"), Path("/usr/local/include")]
    if not any((d / "simavr" / "sim_avr.h").exists() for d in include):
        missing.append("simavr headers and library (apt: libsimavr-dev)")
    return missing


def _missing_message(missing: list[str]) -> str:
    return (
        "cannot build the firmware emulator; missing: "
        + ", ".join(missing)
        + f". On Debian/Ubuntu: sudo apt-get install {APT_PACKAGES}"
    )


def _make(directory: Path) -> None:
    out = subprocess.run(
        ["make", "-s", "-C", str(directory)], capture_output=True, text=True, timeout=300
    )
    if out.returncode != 0:
        raise EmulatorError(f"make -C {directory} failed:\n{out.stdout}{out.stderr}")


def _sources(src: Path) -> list[Path]:
    files = sorted({f for pattern in BUILD_FILES for f in src.glob(pattern)})
    if not (src / "firmware" / "Makefile").exists() or not (src / "emulator" / "Makefile").exists():
        raise EmulatorError(
            f"the firmware and emulator sources are missing from {src} (expected "
            "firmware/Makefile, firmware/src/*.c, emulator/ufsmm_emu.c): reinstall ufsmm-sim "
            "from a wheel or checkout that ships them"
        )
    return files


def build_key(src: Path) -> str:
    """Hash of what a build depends on: the source files and the simavr library's soname
    (a new libsimavr ABI needs a new harness)."""
    h = hashlib.sha256()
    for f in _sources(src):
        h.update(f.relative_to(src).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(str(ctypes.util.find_library("simavr")).encode())
    return h.hexdigest()[:16]


def build(src: Path | None = None, cache: Path | None = None) -> tuple[Path, Path]:
    """Build (if needed) the firmware ELF and the harness; return their paths.

    Parameters
    ----------
    src : Path, optional
        The hardware sources (default :func:`hardware_dir`).
    cache : Path, optional
        Cache root for builds of installed sources (default :func:`cache_dir`).
    """
    src = hardware_dir() if src is None else Path(src)
    files = _sources(src)
    if is_checkout(src):
        missing = missing_tools()
        if missing:
            raise EmulatorError(_missing_message(missing))
        _make(src / "firmware")
        _make(src / "emulator")
        return src / "firmware/build/ufsmm_coil.elf", src / "emulator/build/ufsmm_emu"
    root = cache_dir() if cache is None else Path(cache)
    dest = root / f"emulator-{build_key(src)}"
    elf, harness = dest / "firmware/build/ufsmm_coil.elf", dest / "emulator/build/ufsmm_emu"
    if (dest / "complete").exists():
        return elf, harness
    missing = missing_tools()
    if missing:
        raise EmulatorError(_missing_message(missing))
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "build.lock", "w") as lock:  # one build at a time per cache
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (dest / "complete").exists():  # another process built it meanwhile
            return elf, harness
        tmp = Path(tempfile.mkdtemp(prefix="build-", dir=root))
        try:
            for f in files:
                target = tmp / f.relative_to(src)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, target)
            _make(tmp / "firmware")
            _make(tmp / "emulator")
            (tmp / "complete").write_text(f"built from {src}\n")
            if dest.exists():  # an interrupted earlier build
                shutil.rmtree(dest)
            tmp.rename(dest)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return elf, harness


class FirmwareEmulator:
    """The firmware ELF running in simavr behind a pty.

    Parameters
    ----------
    elf, harness : Path, optional
        Default: :func:`build` them.
    link : str, optional
        Also create this symlink to the pty (a stable name, e.g. ``/tmp/ufsmm-coil``).
    realtime : bool
        Pace simulated time to wall-clock time (default; needed for a real-time host).

    Attributes
    ----------
    port : str
        The pty path (``/dev/pts/N``) once started.
    """

    def __init__(
        self,
        elf: Path | None = None,
        harness: Path | None = None,
        link: str | None = None,
        realtime: bool = True,
    ) -> None:
        self.elf = elf
        self.harness = harness
        self.link = link
        self.realtime = realtime
        self.port: str | None = None
        self.proc: subprocess.Popen | None = None
        self.exit_message = ""

    def start(self, timeout_s: float = 10.0) -> str:
        if self.elf is None or self.harness is None:
            elf, harness = build()
            self.elf = self.elf or elf
            self.harness = self.harness or harness
        cmd = [str(self.harness)]
        if self.link:
            cmd += ["-l", self.link]
        if not self.realtime:
            cmd.append("-x")
        cmd.append(str(self.elf))
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL
        )
        deadline = time.monotonic() + timeout_s
        buf = b""
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                buf += chunk
                for line in buf.decode(errors="replace").splitlines():
                    if line.startswith("PTY "):
                        self.port = line.split(None, 1)[1].strip()
                        return self.port
        self.stop()
        raise EmulatorError(f"emulator did not report its pty: {buf!r} {self.exit_message}")

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def kill(self) -> None:
        """SIGKILL the emulator (simulates an unplugged board); resources are freed by stop()."""
        if self.running:
            assert self.proc is not None
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=5)

    def stop(self) -> None:
        """Terminate the emulator (SIGTERM, then SIGKILL after 5 s), reap it and close its
        pipes. Safe to call twice."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        if self.proc.stderr is not None:
            with contextlib.suppress(OSError, ValueError):
                self.exit_message = self.proc.stderr.read().decode(errors="replace").strip()
            self.proc.stderr.close()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self.proc = None

    def __enter__(self) -> FirmwareEmulator:
        if self.proc is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
