"""Serial driver for the ufsmm coil-driver board (``hardware/PROTOCOL.md``).

:class:`CoilDriver` owns the port: it opens it with ``serial.serial_for_url`` (so device
paths, ``socket://``, ``spy://``, ``loop://`` all work), takes an exclusive lock where the
port supports one, waits for the board's HELLO, and runs two threads:

- a **reader** that decodes every incoming frame and hands replies to the request waiting on
  their ``seq``;
- a **heartbeat** that resends the last setpoint as SET_CURRENTS at ``heartbeat_hz``
  (default 50 Hz; the board's watchdog trips after 200 ms without one).

Every frame sent and received is logged (``logging`` at DEBUG, logger
``ufsmm_sim.rig.driver``) and, if ``csv_log`` is given, written to a CSV file.

A lost link (the port raises, or ``max_missed_acks`` heartbeats in a row go unanswered) is
followed by a close / rescan / reopen loop of ``reconnect_tries`` attempts. A link that comes
back is **not** re-armed: the board has zeroed its coils (watchdog) and the driver records a
fault, so the next command raises :class:`ufsmm_sim.errors.SafetyError` until the caller
re-arms with :meth:`CoilDriver.arm` (``RigBackend.reset``). A link that does not come back
raises :class:`LinkError` from every later call.
"""

from __future__ import annotations

import csv
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ufsmm_sim.errors import SafetyError
from ufsmm_sim.rig import protocol as p

log = logging.getLogger(__name__)


class LinkError(SafetyError):
    """The coil driver stopped answering or its port failed.

    The host could not zero the coils itself; the board's own 200 ms watchdog does.
    """


@dataclass
class _Pending:
    event: threading.Event
    reply: p.Message | None = None


class CoilDriver:
    """Talk to one ufsmm coil-driver board.

    Parameters
    ----------
    url : str
        Anything ``serial.serial_for_url`` accepts: ``/dev/ttyACM0``, ``socket://host:port``,
        ``spy:///dev/ttyACM0?file=trace.txt``, ``loop://``.
    baudrate : int
        115200 for the reference firmware.
    hello_timeout_s : float
        Total time allowed for the handshake.
    hello_grace_s : float, optional
        How long to wait for the unsolicited HELLO after opening before asking with HELLO_REQ
        (the Mega resets when its port opens and boots in about 1.5 s with a bootloader).
        Default: 0.3 s for ptys and URLs, 2 s for device paths.
    request_timeout_s, retries : float, int
        Per-try reply timeout and number of resends (same ``seq``) of a request.
    heartbeat_hz : float
        SET_CURRENTS resend rate; must be >= 50 (four per watchdog period of 200 ms).
    max_missed_acks : int
        Consecutive unanswered heartbeats that count as a lost link.
    reconnect_tries, reconnect_wait_s : int, float
        Reopen attempts after a lost link, and the pause before each.
    exclusive : bool
        Take the port's exclusive lock (POSIX advisory lock); a second open fails.
    csv_log : path, optional
        Append one row per frame: ``t_s, dir, type, seq, payload_hex, info``.
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115200,
        hello_timeout_s: float = 2.5,
        hello_grace_s: float | None = None,
        request_timeout_s: float = 0.1,
        retries: int = 3,
        heartbeat_hz: float = 50.0,
        max_missed_acks: int = 5,
        reconnect_tries: int = 3,
        reconnect_wait_s: float = 0.5,
        exclusive: bool = True,
        csv_log: str | Path | None = None,
    ) -> None:
        if heartbeat_hz < 50.0:
            raise ValueError(
                f"heartbeat_hz must be >= 50 (board watchdog 200 ms), got {heartbeat_hz}"
            )
        self.url = url
        self.baudrate = baudrate
        self.hello_timeout_s = hello_timeout_s
        self.hello_grace_s = hello_grace_s
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.max_missed_acks = max_missed_acks
        self.reconnect_tries = reconnect_tries
        self.reconnect_wait_s = reconnect_wait_s
        self.exclusive = exclusive
        self.hello: p.Hello | None = None
        self.last_status: p.Status | None = None
        self.setpoint_mA: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.heartbeats_sent = 0
        self.heartbeat_acks = 0
        self.reconnects = 0
        self._port = None
        self._usb_serial: str | None = None
        self._reader = p.FrameReader()
        self._pending: dict[int, _Pending] = {}
        self._lock = threading.RLock()  # pending table, seq, port writes
        self._seq = 0
        self._armed = False
        self._fault: str | None = None  # set by threads; raised by the next command
        self._error: LinkError | None = None  # link gone for good
        self._stop = threading.Event()
        self._reconnect_lock = threading.Lock()
        self._unsolicited_hello: p.Message | None = None
        self._hb_wake = threading.Event()
        self._rx_thread: threading.Thread | None = None
        self._hb_thread: threading.Thread | None = None
        self._t0 = time.monotonic()
        self._csv_file = None
        self._csv = None
        if csv_log is not None:
            self._csv_file = open(csv_log, "a", newline="")  # noqa: SIM115 (closed in close())
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(["t_s", "dir", "type", "seq", "payload_hex", "info"])

    # ---- lifecycle -------------------------------------------------------------------------
    def open(self) -> p.Hello:
        """Open the port, wait for HELLO, start the reader and heartbeat threads."""
        try:
            self._open_port()
            hello = self._handshake()
        except Exception:
            self._close_port()
            raise
        self._stop.clear()
        self._hb_thread = threading.Thread(
            target=self._heartbeat_loop, name="ufsmm-heartbeat", daemon=True
        )
        self._hb_thread.start()
        return hello

    def close(self) -> None:
        """Zero the coils (SET_CURRENTS 0, DISARM), stop the threads, close the port."""
        if self._port is not None and self._error is None:
            try:
                self.setpoint_mA = (0, 0, 0, 0)
                if self._armed:
                    self._request(p.SET_CURRENTS, p.pack_currents((0, 0, 0, 0)))
                self._request(p.DISARM)
            except (LinkError, OSError) as exc:
                log.warning("could not zero the coils on close (%s); board watchdog will", exc)
        self._armed = False
        self._stop.set()
        self._hb_wake.set()
        if self._hb_thread is not None and self._hb_thread is not threading.current_thread():
            self._hb_thread.join(timeout=2)
        self._hb_thread = None
        self._close_port()
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
            self._csv = None

    def __enter__(self) -> CoilDriver:
        if self._port is None:
            self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- commands -------------------------------------------------------------------------
    def get_status(self) -> p.Status:
        reply = self._request(p.GET_STATUS, expect=p.STATUS)
        st = p.Status.unpack(reply.payload)
        self.last_status = st
        return st

    def clear_fault(self) -> None:
        self._expect_ok(self._request(p.CLEAR_FAULT), "CLEAR_FAULT")
        self._fault = None

    def arm(self, clear_faults: bool = True) -> p.Status:
        """(Optionally CLEAR_FAULT, logging what it clears, then) ARM with a zero setpoint."""
        st = self.get_status()
        if clear_faults and st.faults:
            log.info("clearing board faults before arming: %s", p.fault_names(st.faults))
            self.clear_fault()
        self.setpoint_mA = (0, 0, 0, 0)
        self._expect_ok(self._request(p.ARM), "ARM")
        self._armed = True
        self._fault = None
        return self.get_status()

    def disarm(self) -> None:
        self.setpoint_mA = (0, 0, 0, 0)
        self._armed = False
        self._expect_ok(self._request(p.DISARM), "DISARM")

    def set_currents_mA(self, currents_mA) -> p.Ack:
        """Send a setpoint now (the heartbeat keeps resending it). Raises SafetyError if the
        board refuses (fault latched, not armed) or clamps it."""
        self.check()
        if not self._armed:
            raise SafetyError("coil driver is not armed (call arm() / RigBackend.reset())")
        payload = p.pack_currents(currents_mA)
        self.setpoint_mA = tuple(int(v) for v in currents_mA)
        ack = p.Ack.unpack(self._request(p.SET_CURRENTS, payload, expect=p.ACK).payload)
        if ack.code == p.ACK_CLAMPED:
            self._trip(
                f"board clamped the request {list(self.setpoint_mA)} mA (host/board limit mismatch)"
            )
        elif ack.code != p.ACK_OK:
            self._trip(f"board refused SET_CURRENTS: {ack.code_name}")
        return ack

    def check(self) -> None:
        """Raise the error or fault that the background threads recorded, if any."""
        if self._error is not None:
            raise self._error
        if self._fault is not None:
            raise SafetyError(self._fault)

    @property
    def armed(self) -> bool:
        return self._armed

    # ---- internals --------------------------------------------------------------------------
    def _trip(self, why: str) -> None:
        self.setpoint_mA = (0, 0, 0, 0)
        self._armed = False
        self._fault = f"coil driver fault: {why}; coils zeroed, re-arm to continue"
        log.error(self._fault)
        try:
            self._request(p.DISARM, retries=0)
        except (LinkError, OSError):
            pass
        raise SafetyError(self._fault)

    def _expect_ok(self, reply: p.Message, what: str) -> None:
        ack = p.Ack.unpack(reply.payload)
        if ack.code != p.ACK_OK:
            raise SafetyError(f"board refused {what}: {ack.code_name}")

    def _open_port(self) -> None:
        import serial  # heavy import kept local

        try:
            port = serial.serial_for_url(
                self._resolve_url(),
                baudrate=self.baudrate,
                timeout=0.01,
                write_timeout=0.5,
                exclusive=self.exclusive,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open coil driver port {self.url!r}: {exc}") from exc
        self._port = port
        self._remember_usb_serial()
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._reader = p.FrameReader()
        self._rx_thread = threading.Thread(
            target=self._rx_loop, args=(port,), name="ufsmm-reader", daemon=True
        )
        self._rx_thread.start()
        self._write(b"\x00")  # terminate any partial frame the board holds

    def _resolve_url(self) -> str:
        """After an unplug a USB board can come back under another name: find it again by its
        USB serial number (rescan)."""
        if self._usb_serial is None:
            return self.url
        try:
            from serial.tools import list_ports

            for info in list_ports.comports():
                if info.serial_number == self._usb_serial:
                    return info.device
        except Exception:  # noqa: BLE001 (rescan is best effort)
            pass
        return self.url

    def _remember_usb_serial(self) -> None:
        if "://" in self.url or self._usb_serial is not None:
            return
        try:
            from serial.tools import list_ports

            for info in list_ports.comports():
                if info.device == self.url and info.serial_number:
                    self._usb_serial = info.serial_number
        except Exception:  # noqa: BLE001
            pass

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001
                pass
        if self._rx_thread is not None and self._rx_thread is not threading.current_thread():
            self._rx_thread.join(timeout=2)
        self._rx_thread = None
        with self._lock:
            for pend in self._pending.values():
                pend.event.set()
            self._pending.clear()

    def _handshake(self) -> p.Hello:
        self._unsolicited_hello = None
        # The unsolicited HELLO of a board that resets on open. A real Mega boots through its
        # bootloader for ~1.5 s and bytes sent meanwhile go to the bootloader, so wait for it;
        # an emulator (pty) or a socket bridge sends none, so ask after a short grace period.
        grace = self.hello_grace_s
        if grace is None:
            grace = 0.3 if (self.url.startswith("/dev/pts/") or "://" in self.url) else 2.0
        grace_end = time.monotonic() + min(grace, self.hello_timeout_s)
        while time.monotonic() < grace_end:
            if self._unsolicited_hello is not None:
                break
            time.sleep(0.01)
        msg = self._unsolicited_hello
        if msg is None:
            msg = self._request(
                p.HELLO_REQ,
                expect=p.HELLO,
                retries=max(self.retries, int(self.hello_timeout_s / self.request_timeout_s)),
            )
        hello = p.Hello.unpack(msg.payload)
        if hello.protocol_version != p.PROTOCOL_VERSION:
            raise LinkError(
                f"board speaks protocol v{hello.protocol_version}, host v{p.PROTOCOL_VERSION}"
            )
        if hello.n_coils != 4:
            raise LinkError(f"board drives {hello.n_coils} coils, the rig has 4")
        self.hello = hello
        log.info(
            "coil driver %s: firmware %s, limits %d mA/coil, %d mA total, slew %d mA/s, "
            "watchdog %d ms",
            self.url,
            ".".join(map(str, hello.firmware_version)),
            hello.coil_limit_mA,
            hello.total_limit_mA,
            hello.slew_mA_per_s,
            hello.watchdog_ms,
        )
        return hello

    def _next_seq(self) -> int:
        # seq 0 is the board's unsolicited HELLO; requests use 1..255.
        self._seq = self._seq % 255 + 1
        return self._seq

    def _write(self, data: bytes) -> None:
        import serial

        port = self._port
        if port is None:
            raise LinkError(f"coil driver port {self.url!r} is closed")
        try:
            with self._lock:
                port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"write to coil driver {self.url!r} failed: {exc}") from exc

    def _request(
        self,
        msg_type: int,
        payload: bytes = b"",
        expect: int = p.ACK,
        retries: int | None = None,
        timeout_s: float | None = None,
    ) -> p.Message:
        retries = self.retries if retries is None else retries
        timeout_s = self.request_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            seq = self._next_seq()
            pend = _Pending(threading.Event())
            self._pending[seq] = pend
        frame = p.encode_frame(msg_type, seq, payload)
        try:
            for attempt in range(retries + 1):
                self._log("tx", msg_type, seq, payload, f"try {attempt + 1}" if attempt else "")
                self._write(frame)
                if pend.event.wait(timeout_s) and pend.reply is not None:
                    reply = pend.reply
                    if reply.type != expect:
                        raise LinkError(
                            f"{p.MSG_NAMES.get(msg_type)} seq {seq}: expected "
                            f"{p.MSG_NAMES.get(expect)}, got {reply.name}"
                        )
                    return reply
                if self._port is None:
                    break
            raise LinkError(
                f"no reply from the coil driver at {self.url!r} to "
                f"{p.MSG_NAMES.get(msg_type)} (seq {seq}) after {retries + 1} tries "
                f"of {timeout_s * 1000:.0f} ms"
            )
        finally:
            with self._lock:
                self._pending.pop(seq, None)

    def _rx_loop(self, port) -> None:
        import serial

        while True:
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if self._port is port:  # not a deliberate close
                    log.warning("coil driver %s: read failed: %s", self.url, exc)
                    self._link_lost(f"read failed: {exc}")
                return
            if self._port is not port:
                return
            if not data:
                continue
            before = self._reader.bad_frames
            for msg in self._reader.feed(data):
                self._dispatch(msg)
            if self._reader.bad_frames != before:
                log.warning(
                    "coil driver %s: bad frame from board (%s)", self.url, self._reader.last_error
                )

    def _dispatch(self, msg: p.Message) -> None:
        info = ""
        if msg.type == p.ACK:
            try:
                ack = p.Ack.unpack(msg.payload)
                acked = p.MSG_NAMES.get(ack.acked_type, ack.acked_type)
                info = f"{acked} {ack.code_name} t={ack.uptime_ms}ms"
            except p.ProtocolError as exc:
                info = str(exc)
        self._log("rx", msg.type, msg.seq, msg.payload, info)
        if msg.type == p.HELLO and msg.seq == 0:
            if self.hello is not None:
                # The board rebooted under us (brown-out, watchdog, cable): it is disarmed
                # with RESET latched; make the host notice instead of silently re-arming.
                self._armed = False
                self._fault = "coil driver board reset unexpectedly (unsolicited HELLO)"
                log.error(self._fault)
            self._unsolicited_hello = msg
            return
        with self._lock:
            pend = self._pending.get(msg.seq)
        if pend is not None and not pend.event.is_set():
            pend.reply = msg
            pend.event.set()

    def _log(self, direction: str, msg_type: int, seq: int, payload: bytes, info: str = "") -> None:
        name = p.MSG_NAMES.get(msg_type, f"0x{msg_type:02X}")
        if msg_type == p.SET_CURRENTS and len(payload) == 8:
            info = (info + " " + str(list(p.unpack_currents(payload))) + " mA").strip()
        log.debug("%s %s seq=%d %s %s", direction, name, seq, payload.hex(), info)
        if self._csv is not None:
            with self._lock:
                if self._csv is not None:
                    self._csv.writerow(
                        [
                            f"{time.monotonic() - self._t0:.6f}",
                            direction,
                            name,
                            seq,
                            payload.hex(),
                            info,
                        ]
                    )

    def _heartbeat_loop(self) -> None:
        missed = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += self.heartbeat_period_s
            delay = next_t - time.monotonic()
            if delay < -self.heartbeat_period_s:  # fell behind (GC, load): don't burst
                next_t = time.monotonic()
            elif delay > 0:
                self._hb_wake.wait(delay)
            if self._stop.is_set():
                return
            if not self._armed or self._error is not None:
                continue
            try:
                reply = self._request(
                    p.SET_CURRENTS,
                    p.pack_currents(self.setpoint_mA),
                    retries=0,
                    timeout_s=self.heartbeat_period_s * 2,
                )
                self.heartbeats_sent += 1
                missed = 0
                self.heartbeat_acks += 1
                ack = p.Ack.unpack(reply.payload)
                if ack.code not in (p.ACK_OK, p.ACK_CLAMPED) and self._armed:
                    self._armed = False
                    self.setpoint_mA = (0, 0, 0, 0)
                    self._fault = f"coil driver refused the heartbeat: {ack.code_name}"
                    log.error(self._fault)
            except LinkError as exc:
                self.heartbeats_sent += 1
                missed += 1
                if self._port is None or missed >= self.max_missed_acks:
                    self._link_lost(str(exc))
                    missed = 0

    def _link_lost(self, why: str) -> None:
        """Close, rescan, reopen. Runs on whichever thread noticed; one at a time."""
        if self._stop.is_set() or self._error is not None:
            return
        if not self._reconnect_lock.acquire(blocking=False):
            return
        try:
            was_armed = self._armed
            self._armed = False
            self.setpoint_mA = (0, 0, 0, 0)
            log.error("coil driver %s: link lost (%s); reconnecting", self.url, why)
            port = self._port
            self._port = None
            if port is not None:
                try:
                    port.close()
                except Exception:  # noqa: BLE001
                    pass
            last = why
            for attempt in range(1, self.reconnect_tries + 1):
                if self._stop.wait(self.reconnect_wait_s):
                    return
                try:
                    if (
                        self._rx_thread is not None
                        and self._rx_thread is not threading.current_thread()
                    ):
                        self._rx_thread.join(timeout=1)
                    self._open_port()
                    self._handshake()
                    self.reconnects += 1
                    self._fault = (
                        "coil driver link was lost and re-established; the board "
                        "zeroed its coils"
                        + (" while armed" if was_armed else "")
                        + "; re-arm (RigBackend.reset()) to continue"
                    )
                    log.warning("coil driver %s: reconnected (attempt %d)", self.url, attempt)
                    return
                except LinkError as exc:
                    last = str(exc)
                    log.warning(
                        "coil driver %s: reconnect %d/%d failed: %s",
                        self.url,
                        attempt,
                        self.reconnect_tries,
                        exc,
                    )
                    port, self._port = self._port, None
                    if port is not None:
                        try:
                            port.close()
                        except Exception:  # noqa: BLE001
                            pass
            self._error = LinkError(
                f"lost the coil driver at {self.url!r} ({why}) and could not reopen it after "
                f"{self.reconnect_tries} tries (last: {last}); its watchdog zeroes the coils "
                f"within 200 ms. Check the cable/power, then create a new backend."
            )
            log.error(str(self._error))
        finally:
            self._reconnect_lock.release()
