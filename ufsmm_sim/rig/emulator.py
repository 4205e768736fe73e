"""Run the real coil-driver firmware in simavr, its UART on a pty that pyserial can open.

:class:`FirmwareEmulator` builds (``make``) the firmware ELF and the harness
``hardware/emulator/ufsmm_emu`` if needed, starts the harness as a subprocess, reads the pty
path it prints and stops it on :meth:`~FirmwareEmulator.stop` (or ``with``). Tools needed:
``avr-gcc`` + ``avr-libc`` (firmware), ``gcc`` + ``make`` + ``libsimavr-dev`` (harness);
:func:`missing_tools` names what is absent so tests can skip with a clear message.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = ROOT / "hardware" / "firmware"
HARNESS_DIR = ROOT / "hardware" / "emulator"
FIRMWARE_ELF = FIRMWARE_DIR / "build" / "ufsmm_coil.elf"
HARNESS_BIN = HARNESS_DIR / "build" / "ufsmm_emu"


class EmulatorError(RuntimeError):
    """The emulator could not be built or started."""


def missing_tools() -> list[str]:
    """Names (with their Debian packages) of the tools the firmware emulator needs and lacks."""
    missing = []
    for exe, pkg in (("avr-gcc", "gcc-avr"), ("gcc", "gcc"), ("make", "make")):
        if shutil.which(exe) is None:
            missing.append(f"{exe} (apt: {pkg})")
    if not (
        Path("/usr/lib/avr/include/avr/io.h").exists() or Path("/usr/include/avr/io.h").exists()
    ):
        missing.append("avr-libc headers (apt: avr-libc)")
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("simavr headers and library (apt: libsimavr-dev)")
    return missing


def _make(directory: Path) -> None:
    out = subprocess.run(
        ["make", "-s", "-C", str(directory)], capture_output=True, text=True, timeout=300
    )
    if out.returncode != 0:
        raise EmulatorError(f"make -C {directory} failed:\n{out.stdout}{out.stderr}")


def build() -> tuple[Path, Path]:
    """Build (incrementally) the firmware ELF and the harness; return their paths."""
    missing = missing_tools()
    if missing:
        raise EmulatorError("cannot build the firmware emulator; missing: " + ", ".join(missing))
    if not (FIRMWARE_DIR / "Makefile").exists():
        # the firmware sources are not part of the wheel
        raise EmulatorError(
            f"the firmware sources are not at {FIRMWARE_DIR}: run the emulator from a source "
            "checkout of ufsmm-sim (hardware/ is not installed with the package)"
        )
    _make(FIRMWARE_DIR)
    _make(HARNESS_DIR)
    return FIRMWARE_ELF, HARNESS_BIN


class FirmwareEmulator:
    """The firmware ELF running in simavr behind a pty.

    Parameters
    ----------
    elf, harness : Path, optional
        Default: build ``hardware/firmware`` and ``hardware/emulator`` with make.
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

    def kill(self) -> None:
        """SIGKILL the emulator (simulates an unplugged board); resources are freed by stop()."""
        if self.running:
            assert self.proc is not None
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=5)

    def stop(self) -> None:
        """Terminate the emulator and close its pipes. Safe to call twice."""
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
