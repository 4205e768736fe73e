"""Driver and emulator for the original rig's coil board (``driver="legacy"``).

The board (FACTS, "The original rig software"): an Arduino Due with a PCA9685 12-bit PWM
driver. Host -> board at 115200 baud: raw 4-byte frames, two little-endian int16 ``x, y``,
no header, checksum or acknowledgement. ``x > 0`` drives the "right" coil with PWM ``x``,
``x < 0`` the "left" coil with ``-x``; ``y > 0`` the "down" coil, ``y < 0`` the "up" coil
(image directions); counts 0-4095; at most one coil per axis; 200 ms without a frame ->
standby (all coils off).

Mapping to the Backend's coils (order +x, -x, +y, -y, dish frame). The camera looks down on
the dish with image columns along dish +x and image rows along dish -y, so:

=========  ==============  ===========================
coil       legacy command  count
=========  ==============  ===========================
+x (0)     ``x > 0``       ``x = round(4095 * I0 / I_fs)``  ("right")
-x (1)     ``x < 0``       ``x = -round(4095 * I1 / I_fs)`` ("left")
-y (3)     ``y > 0``       ``y = round(4095 * I3 / I_fs)``  ("down" in the image)
+y (2)     ``y < 0``       ``y = -round(4095 * I2 / I_fs)`` ("up" in the image)
=========  ==============  ===========================

``round`` is to the nearest count with halves away from zero (``protocol.round_half_away``:
a count of exactly 0.5 is 1, not 0 as Python's banker's ``round`` would give; PROTOCOL.md,
"Legacy board"). ``I_fs`` (``fullscale_A``) is the coil current at PWM 4095, by default the rig file's
per-coil limit. Limits of this board, said plainly: it can drive **only one coil per axis**
(a command with both coils of an axis nonzero is a ValueError), **only one polarity** (a
negative current is a ValueError: the frame has no sign per coil), it reports nothing back
(``state().currents_A`` is the last *commanded* value, not a measurement), and it has no
fault latch (its standby releases as soon as frames resume).

Desynchronisation: with no framing, one lost or extra byte shifts every later frame. The
driver writes each frame with a single ``write`` so the OS never splits it, streams from its
own thread at 50 Hz (the board's watchdog needs >= 5 Hz; 20 Hz is the minimum we allow), and
re-synchronises by re-opening the port, which resets the Due (its programming port resets on
open) and so realigns the stream: on every ``reset()`` of the backend (``arm()``; the one
exception is the first arm right after ``open()``, whose open has just realigned it), after
any write error, and every ``resync_every_s`` seconds if set. While the board boots the driver
sends nothing. All-zero frames are safe under any misalignment, so zeros are sent first after
each open.
"""

from __future__ import annotations

import logging
import os
import select
import struct
import threading
import time
import tty

import numpy as np

from ufsmm_sim.rig.driver import LinkError
from ufsmm_sim.rig.protocol import round_half_away

log = logging.getLogger(__name__)

PWM_MAX = 4095
FRAME = struct.Struct("<hh")


def currents_to_xy(currents_A, fullscale_A: float) -> tuple[int, int]:
    """Backend coil currents (4,), A -> the legacy frame's ``(x, y)`` PWM counts.

    Raises
    ------
    ValueError
        Both coils of one axis nonzero, a negative current, or a count above 4095.
    """
    c = np.asarray(currents_A, dtype=float)
    if c.shape != (4,) or not np.all(np.isfinite(c)):
        raise ValueError(f"currents must be 4 finite values, got {c!r}")
    if np.any(c < 0):
        raise ValueError(
            f"the legacy board cannot reverse a coil's polarity; currents {c.tolist()} A must "
            "be >= 0 (driver='legacy')"
        )
    counts = [round_half_away(PWM_MAX * v / fullscale_A) for v in c]
    if max(counts) > PWM_MAX:
        raise ValueError(f"current {c.max():.4g} A exceeds the legacy full scale {fullscale_A} A")
    for a, b, axis in ((0, 1, "x (+x/-x)"), (3, 2, "y (-y 'down' / +y 'up')")):
        if counts[a] and counts[b]:
            raise ValueError(
                f"the legacy board drives at most one coil per axis; both {axis} coils are "
                f"nonzero in {c.tolist()} A (driver='legacy')"
            )
    x = counts[0] - counts[1]
    y = counts[3] - counts[2]
    return x, y


def xy_to_currents(x: int, y: int, fullscale_A: float) -> np.ndarray:
    """Inverse of :func:`currents_to_xy`, A (4,)."""
    s = fullscale_A / PWM_MAX
    return np.array([max(x, 0) * s, max(-x, 0) * s, max(-y, 0) * s, max(y, 0) * s])


class LegacyDriver:
    """Stream ``x, y`` frames to the original board.

    Parameters
    ----------
    url : str
        ``serial_for_url`` URL of the Due's programming port.
    fullscale_A : float
        Coil current at PWM 4095.
    stream_hz : float
        Frame rate; >= 20 Hz (the board's standby is 200 ms).
    boot_wait_s : float, optional
        Silence after opening while the Due boots (default 0.2 s for ptys/URLs, 1.5 s else).
    resync_every_s : float, optional
        Re-open the port this often to realign the stream (off by default).
    """

    def __init__(
        self,
        url: str,
        *,
        fullscale_A: float = 3.0,
        stream_hz: float = 50.0,
        boot_wait_s: float | None = None,
        resync_every_s: float | None = None,
        reconnect_tries: int = 3,
        reconnect_wait_s: float = 0.5,
        exclusive: bool = True,
        baudrate: int = 115200,
    ) -> None:
        if stream_hz < 20.0:
            raise ValueError(f"stream_hz must be >= 20 (legacy standby 200 ms), got {stream_hz}")
        self.url = url
        self.fullscale_A = fullscale_A
        self.period_s = 1.0 / stream_hz
        if boot_wait_s is None:
            boot_wait_s = 0.2 if (url.startswith("/dev/pts/") or "://" in url) else 1.5
        self.boot_wait_s = boot_wait_s
        self.resync_every_s = resync_every_s
        self.reconnect_tries = reconnect_tries
        self.reconnect_wait_s = reconnect_wait_s
        self.exclusive = exclusive
        self.baudrate = baudrate
        self.hello = None  # the legacy board identifies nothing
        self.frame_xy = (0, 0)
        self.frames_sent = 0
        self.resyncs = 0
        self._armed = False
        self._port = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: LinkError | None = None
        self._opened_at = 0.0
        # True from an open until the next command or arm: only then is the stream known
        # to be aligned without re-opening
        self._fresh_open = False

    @property
    def armed(self) -> bool:
        return self._armed

    def open(self) -> None:
        self._open_port()
        self._stop.clear()
        self._thread = threading.Thread(target=self._stream, name="ufsmm-legacy", daemon=True)
        self._thread.start()

    def _open_port(self) -> None:
        import serial

        try:
            self._port = serial.serial_for_url(
                self.url,
                baudrate=self.baudrate,
                timeout=0,
                write_timeout=0.5,
                exclusive=self.exclusive,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open legacy coil board port {self.url!r}: {exc}") from exc
        self._opened_at = time.monotonic()
        time.sleep(self.boot_wait_s)
        self._write_frame(0, 0)
        self._fresh_open = True

    RESYNC_HOLD_S = 0.1
    """Time the port stays closed in :meth:`resync`: the USB bridge must see the close (DTR
    low) before the next open raises DTR and resets the Due."""

    def resync(self) -> None:
        """Re-open the port: resets the Due and realigns the 4-byte stream."""
        with self._lock:
            self.frame_xy = (0, 0)
            port, self._port = self._port, None
            if port is not None:
                port.close()
                time.sleep(self.RESYNC_HOLD_S)
            self._open_port()
            self.resyncs += 1
        log.info("legacy board %s: re-opened to resynchronise", self.url)

    def arm(self, clear_faults: bool = True) -> None:
        """Re-open the port (resets the Due, realigns the stream), then stream the commands.

        ``RigBackend.reset()`` calls this. A lost or extra byte shifts every later frame and
        nothing on this board can tell; re-opening is the only resynchronisation it has.
        """
        del clear_faults
        self.check()
        self._armed = False
        self.frame_xy = (0, 0)
        if not self._fresh_open:
            self.resync()
        self._fresh_open = False
        self._armed = True

    def disarm(self) -> None:
        self.frame_xy = (0, 0)
        self._armed = False

    def set_currents_A(self, currents_A) -> tuple[int, int]:
        self.check()
        x, y = currents_to_xy(currents_A, self.fullscale_A)
        self._fresh_open = False
        self.frame_xy = (x, y) if self._armed else (0, 0)
        self._write_frame(*self.frame_xy)
        return self.frame_xy

    def commanded_A(self) -> np.ndarray:
        return xy_to_currents(*self.frame_xy, self.fullscale_A)

    def check(self) -> None:
        if self._error is not None:
            raise self._error

    check_link = check  # the legacy board has no faults of its own, only the link

    def close(self) -> None:
        self.frame_xy = (0, 0)
        self._armed = False
        if self._port is not None and self._error is None:
            try:
                self._write_frame(0, 0)
            except LinkError as exc:
                log.warning("legacy board: could not send the zero frame on close: %s", exc)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
            self._thread = None
        with self._lock:
            if self._port is not None:
                try:
                    self._port.flush()
                except Exception:  # noqa: BLE001
                    pass
                self._port.close()
                self._port = None

    def _write_frame(self, x: int, y: int) -> None:
        import serial

        data = FRAME.pack(x, y)
        with self._lock:
            if self._port is None:
                raise LinkError(f"legacy coil board port {self.url!r} is closed")
            try:
                self._port.write(data)  # one write: the OS never splits a 4-byte frame
            except (serial.SerialException, OSError) as exc:
                raise LinkError(f"write to legacy coil board {self.url!r} failed: {exc}") from exc
            self.frames_sent += 1
        log.debug("tx legacy x=%d y=%d %s", x, y, data.hex())

    def _stream(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < -self.period_s:
                next_t = time.monotonic()
            elif self._stop.wait(max(delay, 0)):
                return
            try:
                if self.resync_every_s and time.monotonic() - self._opened_at > self.resync_every_s:
                    xy = self.frame_xy
                    self.resync()
                    self.frame_xy = xy
                self._write_frame(*self.frame_xy)
            except (LinkError, OSError) as exc:
                self._reconnect(str(exc))

    def _reconnect(self, why: str) -> None:
        self._armed = False
        self.frame_xy = (0, 0)
        for attempt in range(1, self.reconnect_tries + 1):
            if self._stop.wait(self.reconnect_wait_s):
                return
            try:
                self.resync()
                log.warning(
                    "legacy board %s: reopened after %s (attempt %d); disarmed",
                    self.url,
                    why,
                    attempt,
                )
                self._error = LinkError(
                    f"legacy board link was lost ({why}) and reopened; coils "
                    "are off; create a new backend or reset() to continue"
                )
                return
            except (LinkError, OSError) as exc:
                why = str(exc)
        self._error = LinkError(
            f"lost the legacy coil board at {self.url!r} and could not reopen "
            f"it after {self.reconnect_tries} tries ({why}); its 200 ms "
            "standby switches the coils off"
        )
        self._stop.set()


class LegacyBoardEmulator:
    """The original board's serial behaviour, on a pty (for tests and ``rig emulate``).

    Like the Due, the board restarts whenever the host opens the port (its programming
    port's DTR line resets it): the partial frame it held is dropped, the coils are off
    (standby) and ``boots`` goes up. The emulator sees the open because it does not keep the
    pty's slave side open itself (the master then reports a hang-up while nobody has it).

    Attributes (read under ``lock``): ``pwm`` dict of right/left/down/up counts, ``standby``,
    ``boots`` (resets by an open), ``frames`` (every 4-byte frame received, bytes), ``rx``
    (all bytes received).
    """

    STANDBY_S = 0.2

    def __init__(self) -> None:
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        os.close(slave)
        self.lock = threading.Lock()
        self.pwm = {"right": 0, "left": 0, "down": 0, "up": 0}
        self.standby = True
        self.standby_events = 0
        self.boots = 0
        self.frames: list[bytes] = []
        self.rx = bytearray()
        self.last_frame_t = 0.0
        self._host_open = False
        self._buf = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="legacy-emulator", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        poller = select.poll()
        poller.register(self._master, select.POLLIN | select.POLLHUP)
        while not self._stop.is_set():
            events = dict(poller.poll(5))
            now = time.monotonic()
            ev = events.get(self._master, 0)
            data = b""
            if ev & select.POLLIN:
                try:
                    data = os.read(self._master, 4096)
                except OSError:  # EIO: the host closed the port and everything was read
                    data = b""
            hung_up = bool(ev & select.POLLHUP) and not data
            with self.lock:
                if not self._host_open and not hung_up:
                    self._boot()  # the host opened the port: the Due resets
                self._host_open = not hung_up
                self.rx += data
                self._buf += data
                while len(self._buf) >= 4:
                    frame = bytes(self._buf[:4])
                    del self._buf[:4]
                    self.frames.append(frame)
                    self._apply(*FRAME.unpack(frame))
                    self.last_frame_t = now
                    self.standby = False
                if not self.standby and now - self.last_frame_t > self.STANDBY_S:
                    self.standby = True
                    self.standby_events += 1
                    self.pwm = dict.fromkeys(self.pwm, 0)
            if hung_up:
                time.sleep(0.005)  # poll() returns at once while nobody has the port open

    def _boot(self) -> None:
        self.boots += 1
        self._buf.clear()
        self.standby = True
        self.pwm = dict.fromkeys(self.pwm, 0)

    def _apply(self, x: int, y: int) -> None:
        clip = lambda v: min(max(v, 0), PWM_MAX)  # noqa: E731 (the board's PCA9685 range)
        self.pwm = {"right": clip(x), "left": clip(-x), "down": clip(y), "up": clip(-y)}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self._master)

    def __enter__(self) -> LegacyBoardEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
