"""Serial driver for the ufsmm coil-driver board (``hardware/PROTOCOL.md``).

:class:`CoilDriver` owns the port: it opens it with ``serial.serial_for_url`` (so device
paths, ``socket://``, ``spy://``, ``loop://`` all work), takes an exclusive lock where the
port supports one, waits for the board's HELLO, and runs two threads:

- a **reader** that decodes every incoming frame and hands replies to the request waiting on
  their ``seq``;
- a **heartbeat** that resends the last setpoint as SET_CURRENTS at ``heartbeat_hz``
  (default 50 Hz; the board's watchdog trips after 200 ms without one). Heartbeats are
  pipelined: the next one goes out on time whether or not the last ACK is back, and a late
  ACK still counts as a sign of life.

Timing (PROTOCOL.md, "Host timing"): a request waits ``request_timeout_s`` (0.25 s) for its
reply before it is resent with the same ``seq``, ``retries`` (3) times; the link counts as
lost only when nothing at all has come back for ``link_timeout_s`` (1 s) while heartbeats
were outstanding. These are set for a real USB-serial link (a few ms on the wire, up to
~16-32 ms of USB-serial adapter latency) on a loaded host (tens of ms of scheduling delay),
not for an idle machine: a false "link lost" aborts an experiment, while coil safety does
not depend on the host noticing quickly (the board's own 200 ms watchdog zeroes the coils).

Ordering guarantee: nothing is written after DISARM until the next ARM. The heartbeat checks
the armed flag and writes its frame under one lock (``_cmd_lock``), and ``disarm()``,
``close()`` and every trip clear the flag under the same lock before DISARM goes out.

Every frame sent and received is logged (``logging`` at DEBUG, logger
``ufsmm_sim.rig.driver``) and, if ``csv_log`` is given, written to a CSV file.

A lost link (the port raises, or ``link_timeout_s`` of silence) is followed by a close /
rescan / reopen loop of ``reconnect_tries`` attempts. A link that comes back is **not**
re-armed: the board has zeroed its coils (watchdog) and the driver records a fault, so the
next command raises :class:`ufsmm_sim.errors.SafetyError` until the caller re-arms with
:meth:`CoilDriver.arm` (``RigBackend.reset``). A link that does not come back raises
:class:`LinkError` from every later call.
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


def _close_serial(port) -> None:
    """Close a pyserial port and what pyserial 3.5 forgets to close: the socket of a
    ``socket://`` port whose peer already hung up (its close() skips ``socket.close()`` when
    ``shutdown()`` fails) and the trace file of a ``spy://`` port (never closed)."""
    sock = getattr(port, "_socket", None)
    trace = getattr(getattr(port, "formatter", None), "output", None)
    try:
        port.close()
    except Exception:  # noqa: BLE001 (closing a failed port: nothing more to do)
        pass
    if sock is not None:
        sock.close()
    if trace is not None and getattr(trace, "name", "<stderr>") != "<stderr>":
        trace.close()


@dataclass
class _Pending:
    """A request waiting for its reply (matched by ``seq``)."""

    event: threading.Event
    frame: bytes
    msg_type: int
    t_sent: float
    epoch: int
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
        Per-try reply timeout, s, and number of resends (same ``seq``) of a request: a
        request fails after ``(retries + 1) * request_timeout_s`` without a reply.
    heartbeat_hz : float
        SET_CURRENTS resend rate; must be >= 50 (ten per watchdog period of 200 ms, so a
        stall of up to ~180 ms is survived).
    link_timeout_s : float
        Silence from the board, s, while heartbeats are outstanding, that counts as a lost
        link. At least 2 heartbeat periods; at least the board's watchdog period is sensible.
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
        request_timeout_s: float = 0.25,
        retries: int = 3,
        heartbeat_hz: float = 50.0,
        link_timeout_s: float = 1.0,
        reconnect_tries: int = 3,
        reconnect_wait_s: float = 0.5,
        exclusive: bool = True,
        csv_log: str | Path | None = None,
    ) -> None:
        if not heartbeat_hz >= 50.0:
            raise ValueError(
                f"heartbeat_hz must be >= 50 (board watchdog 200 ms), got {heartbeat_hz}"
            )
        if not request_timeout_s > 0 or retries < 0:
            raise ValueError(
                f"request_timeout_s must be > 0 and retries >= 0, got {request_timeout_s}, "
                f"{retries}"
            )
        if not link_timeout_s >= 2.0 / heartbeat_hz:
            raise ValueError(
                f"link_timeout_s must be at least two heartbeat periods "
                f"({2.0 / heartbeat_hz:.3f} s), got {link_timeout_s}"
            )
        self.url = url
        self.baudrate = baudrate
        self.hello_timeout_s = hello_timeout_s
        self.hello_grace_s = hello_grace_s
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.link_timeout_s = link_timeout_s
        self.reconnect_tries = reconnect_tries
        self.reconnect_wait_s = reconnect_wait_s
        self.exclusive = exclusive
        self.hello: p.Hello | None = None
        self.last_status: p.Status | None = None
        self.setpoint_mA: tuple[int, int, int, int] = (0, 0, 0, 0)
        # statistics (read by tests and `rig check`)
        self.heartbeats_sent = 0
        self.heartbeat_acks = 0
        self.heartbeats_unanswered = 0
        self.max_heartbeat_gap_s = 0.0
        self.reconnects = 0
        self._port = None
        self._usb_serial: str | None = None
        self._reader = p.FrameReader()
        self._pending: dict[int, _Pending] = {}
        self._lock = threading.RLock()  # pending table, seq, port writes, CSV
        # armed flag + setpoint + "may a SET_CURRENTS be written now": see the module doc
        self._cmd_lock = threading.Lock()
        self._epoch = 0  # +1 on every arm/disarm: replies to older heartbeats are stale
        self._seq = 0
        self._armed = False
        self._fault: str | None = None  # set by threads; raised by the next command
        self._error: LinkError | None = None  # link gone for good
        self._stop = threading.Event()
        self._reconnect_lock = threading.Lock()
        self._unsolicited_hello: p.Message | None = None
        self._last_rx_t = 0.0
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
        """Stop the heartbeat, zero the coils (SET_CURRENTS 0, DISARM), close the port.

        The heartbeat is stopped first, so DISARM is the last frame this driver writes.
        """
        with self._cmd_lock:
            was_armed = self._armed
            self._disarm_locked()
        self._stop.set()
        self._hb_wake.set()
        if self._hb_thread is not None and self._hb_thread is not threading.current_thread():
            self._hb_thread.join(timeout=2)
        self._hb_thread = None
        if self._port is not None and self._error is None:
            try:
                if was_armed:
                    self._request(p.SET_CURRENTS, p.pack_currents((0, 0, 0, 0)))
                self._request(p.DISARM)
            except (LinkError, OSError) as exc:
                log.warning("could not zero the coils on close (%s); board watchdog will", exc)
        self._close_port()
        if self._csv_file is not None:
            with self._lock:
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
        self.check_link()
        st = self.get_status()
        if clear_faults and st.faults:
            log.info("clearing board faults before arming: %s", p.fault_names(st.faults))
            self.clear_fault()
        with self._cmd_lock:
            self.setpoint_mA = (0, 0, 0, 0)
        self._expect_ok(self._request(p.ARM), "ARM")
        with self._cmd_lock:
            self._armed = True
            self._epoch += 1
            self._fault = None
            self.max_heartbeat_gap_s = 0.0  # per arming: what a watchdog trip message reports
        return self.get_status()

    def disarm(self) -> None:
        """Zero the setpoint and DISARM; no heartbeat follows the DISARM."""
        with self._cmd_lock:
            self._disarm_locked()
        self._expect_ok(self._request(p.DISARM), "DISARM")

    def set_currents_mA(self, currents_mA) -> p.Ack:
        """Send a setpoint now (the heartbeat keeps resending it). Raises SafetyError if the
        board refuses (fault latched, not armed) or clamps it."""
        self.check()
        payload = p.pack_currents(currents_mA)
        with self._cmd_lock:
            if not self._armed:
                raise SafetyError("coil driver is not armed (call arm() / RigBackend.reset())")
            self.setpoint_mA = tuple(int(v) for v in currents_mA)
            seq, pend = self._send_new(p.SET_CURRENTS, payload)
        reply = self._await(seq, pend, p.ACK, self.retries, self.request_timeout_s)
        ack = p.Ack.unpack(reply.payload)
        if ack.code == p.ACK_CLAMPED:
            self._trip(
                f"board clamped the request {list(self.setpoint_mA)} mA (host/board limit mismatch)"
            )
        elif ack.code != p.ACK_OK:
            self._trip(f"board refused SET_CURRENTS: {ack.code_name}{self._board_faults()}")
        return ack

    def check(self) -> None:
        """Raise the error or fault that the background threads recorded, if any."""
        self.check_link()
        if self._fault is not None:
            raise SafetyError(self._fault)

    def check_link(self) -> None:
        """Raise the LinkError of a link that is gone for good, if any."""
        if self._error is not None:
            raise self._error

    @property
    def armed(self) -> bool:
        return self._armed

    # ---- internals --------------------------------------------------------------------------
    def _disarm_locked(self) -> None:
        """Clear the armed flag (caller holds ``_cmd_lock``): no SET_CURRENTS follows."""
        self._armed = False
        self._epoch += 1
        self.setpoint_mA = (0, 0, 0, 0)

    def _trip(self, why: str) -> None:
        with self._cmd_lock:
            self._disarm_locked()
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
            _close_serial(port)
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
        """Next free sequence number (caller holds ``_lock``). Requests use 1..255: seq 0 is
        reserved for the board's boot HELLO (PROTOCOL.md), and a seq still waiting for its
        reply is skipped so that a late reply can never be matched to a newer request."""
        for _ in range(255):
            self._seq = self._seq % 255 + 1
            if self._seq not in self._pending:
                return self._seq
        raise LinkError(f"coil driver {self.url!r}: 255 requests are waiting for replies")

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

    def _send_new(self, msg_type: int, payload: bytes = b"") -> tuple[int, _Pending]:
        """Register a request under a fresh ``seq`` and write its frame once."""
        with self._lock:
            seq = self._next_seq()
            frame = p.encode_frame(msg_type, seq, payload)
            pend = _Pending(threading.Event(), frame, msg_type, time.monotonic(), self._epoch)
            self._pending[seq] = pend
        try:
            self._log("tx", msg_type, seq, payload)
            self._write(frame)
        except BaseException:
            self._forget(seq)
            raise
        return seq, pend

    def _forget(self, seq: int) -> None:
        with self._lock:
            self._pending.pop(seq, None)

    def _await(
        self, seq: int, pend: _Pending, expect: int, retries: int, timeout_s: float
    ) -> p.Message:
        """Wait for the reply to ``seq``, resending the same frame ``retries`` times."""
        try:
            for attempt in range(retries + 1):
                if attempt:
                    self._log("tx", pend.msg_type, seq, b"", f"try {attempt + 1}")
                    self._write(pend.frame)
                if pend.event.wait(timeout_s) and pend.reply is not None:
                    reply = pend.reply
                    if reply.type != expect:
                        raise LinkError(
                            f"{p.MSG_NAMES.get(pend.msg_type)} seq {seq}: expected "
                            f"{p.MSG_NAMES.get(expect)}, got {reply.name}"
                        )
                    return reply
                if self._port is None:
                    break
            raise LinkError(
                f"no reply from the coil driver at {self.url!r} to "
                f"{p.MSG_NAMES.get(pend.msg_type)} (seq {seq}) after {retries + 1} tries "
                f"of {timeout_s * 1000:.0f} ms"
            )
        finally:
            self._forget(seq)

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
        seq, pend = self._send_new(msg_type, payload)
        return self._await(seq, pend, expect, retries, timeout_s)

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
        self._last_rx_t = time.monotonic()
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
        outstanding: dict[int, _Pending] = {}
        last_sent: float | None = None
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                next_t += self.heartbeat_period_s
                delay = next_t - time.monotonic()
                if delay < -self.heartbeat_period_s:  # fell behind (GC, load): don't burst
                    next_t = time.monotonic()
                elif delay > 0:
                    self._hb_wake.wait(delay)
                if self._stop.is_set():
                    return
                lost = self._collect_heartbeats(outstanding)
                if lost is not None:
                    self._drop(outstanding)
                    self._link_lost(lost)
                    last_sent = None
                    continue
                with self._cmd_lock:
                    if not self._armed or self._error is not None or self._stop.is_set():
                        last_sent = None
                        continue
                    try:
                        seq, pend = self._send_new(
                            p.SET_CURRENTS, p.pack_currents(self.setpoint_mA)
                        )
                    except LinkError as exc:
                        lost = str(exc)
                    else:
                        outstanding[seq] = pend
                        now = pend.t_sent
                        self.heartbeats_sent += 1
                        if last_sent is not None:
                            self.max_heartbeat_gap_s = max(
                                self.max_heartbeat_gap_s, now - last_sent
                            )
                        last_sent = now
                if lost is not None:
                    self._drop(outstanding)
                    self._link_lost(lost)
                    last_sent = None
        finally:
            self._drop(outstanding)

    def _collect_heartbeats(self, outstanding: dict[int, _Pending]) -> str | None:
        """Take the answered heartbeats out of ``outstanding``; act on refusals. Returns why
        the link counts as lost, or None."""
        now = time.monotonic()
        for seq, pend in list(outstanding.items()):
            if pend.reply is not None:
                del outstanding[seq]
                self._forget(seq)
                self.heartbeat_acks += 1
                self._heartbeat_reply(pend)
            elif self._port is None:  # closed or reconnecting: these will never be answered
                del outstanding[seq]
                self._forget(seq)
            elif now - pend.t_sent > self.link_timeout_s:
                if self._last_rx_t < pend.t_sent:
                    return (
                        f"no reply from the coil driver at {self.url!r} for "
                        f"{now - pend.t_sent:.2f} s (link timeout {self.link_timeout_s:.2f} s) "
                        f"while {len(outstanding)} heartbeats were outstanding"
                    )
                # the board answered later frames: this one was lost on the way, not the link
                del outstanding[seq]
                self._forget(seq)
                self.heartbeats_unanswered += 1
        return None

    def _heartbeat_reply(self, pend: _Pending) -> None:
        try:
            ack = p.Ack.unpack(pend.reply.payload)
        except p.ProtocolError as exc:
            log.warning("coil driver %s: bad heartbeat reply: %s", self.url, exc)
            return
        if ack.code in (p.ACK_OK, p.ACK_CLAMPED):
            return
        with self._cmd_lock:
            if pend.epoch != self._epoch or not self._armed:
                return  # a heartbeat of an earlier arming: its refusal says nothing now
            self._disarm_locked()
        self._fault = f"coil driver refused the heartbeat: {ack.code_name}{self._board_faults()}"
        log.error(self._fault)

    def _board_faults(self) -> str:
        """`` (board faults [...]...)`` for an error message: what the board latched and, for
        its watchdog, how long this host's heartbeat went silent."""
        try:
            st = self.get_status()
        except (LinkError, p.ProtocolError) as exc:
            return f" (status unavailable: {exc})"
        why = f" (board faults {p.fault_names(st.faults)}"
        if st.faults & p.FAULT_WATCHDOG:
            why += (
                f": no SET_CURRENTS reached it for more than {self.hello.watchdog_ms} ms; the "
                f"largest gap between heartbeats this host sent was "
                f"{self.max_heartbeat_gap_s * 1000:.0f} ms"
            )
        return why + ")"

    def _drop(self, outstanding: dict[int, _Pending]) -> None:
        for seq in list(outstanding):
            self._forget(seq)
        outstanding.clear()

    def _link_lost(self, why: str) -> None:
        """Close, rescan, reopen. Runs on whichever thread noticed; one at a time."""
        if self._stop.is_set() or self._error is not None:
            return
        if not self._reconnect_lock.acquire(blocking=False):
            return
        try:
            with self._cmd_lock:
                was_armed = self._armed
                self._disarm_locked()
            log.error("coil driver %s: link lost (%s); reconnecting", self.url, why)
            port = self._port
            self._port = None
            if port is not None:
                _close_serial(port)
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
                        f"coil driver link was lost ({why}) and re-established; the board "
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
                        _close_serial(port)
            self._error = LinkError(
                f"lost the coil driver at {self.url!r} ({why}) and could not reopen it after "
                f"{self.reconnect_tries} tries (last: {last}); its watchdog zeroes the coils "
                f"within 200 ms. Check the cable/power, then create a new backend."
            )
            log.error(str(self._error))
        finally:
            self._reconnect_lock.release()
