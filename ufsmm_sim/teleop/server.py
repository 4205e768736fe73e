"""The teleoperation console's web side: HTTP + WebSocket on 127.0.0.1, clients, telemetry.

The real-time side (one closed loop per robot session, pacing, watchdog, recording) is
:class:`~ufsmm_sim.teleop.console.Console`; this module serves the page, keeps the clients,
turns the page's messages into console state and streams each loop record.

Threads
-------
server     ``websockets``' sync server: one thread per connection plus one sender thread per
           client that always sends the newest frame (a slow page drops frames instead of
           delaying the loop).

Overlay
-------
The tracker overlay is drawn by the page on its canvas from each frame's telemetry (tracked
pose, heading, force vector, green/red by the threshold on its axis), not burnt into the JPEG
with :func:`ufsmm_sim.tracking.overlay.draw_overlay`: the stream stays the raw camera image,
the page already holds every number, and the loop saves the ~1-2 ms of drawing per frame.

Access and safety
-----------------
The server listens on 127.0.0.1 only. Every HTTP request and the socket need the access token:
``?token=...`` once (401 without, 403 wrong); the page's answer sets it as an ``HttpOnly``,
``SameSite=Strict`` cookie and the page removes it from the address bar and history. The
``Host`` header must name this server (127.0.0.1 or localhost with its port: a DNS-rebinding
page cannot reach it), a socket's ``Origin`` too; the page is served to ``GET`` only (405
otherwise) with a content security policy (its own inline script and style by hash, nothing
external, ``frame-ancestors 'none'``). At most :data:`MAX_CLIENTS` pages connect (503 beyond).

Control
-------
One page drives at a time, after an explicit "take control" (``{"type": "take"}``): it takes
over from the page that drove, whose request is dropped; when the driver closes, nobody drives
until a page takes control (a viewer's held key never takes over). STOP, the threshold and the
assistance switch act from every page at once and are shown on all; resume, robot choice,
reset and recentre are the driver's.

Wire protocol
-------------
Server -> page: one text ``{"type": "hello", ...}`` on connect (``{"type": "refused"}`` when
full), then per frame one binary message ``uint32 big-endian n | n bytes telemetry JSON |
JPEG``. Page -> server: JSON text ``{"type": "hb", "fx": uN, "fy": uN, "video_age_ms": ms,
"client_ms": Date.now()}`` every 40 ms and on every input change (the driver's heartbeat *is*
the command), ``{"type": "take"}``, ``{"type": "stop"}``, ``{"type": "resume"}``,
``{"type": "threshold", "uN": x}``, ``{"type": "assist", "on": b}``, ``{"type": "robot",
"id": n}``, ``{"type": "reset"}`` and ``{"type": "recentre"}`` (twin).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import logging
import math
import re
import secrets
import struct
import threading
import time
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np

from ufsmm_sim.forces import over_threshold
from ufsmm_sim.teleop.console import Console, ConsoleState, Session, SessionFactory
from ufsmm_sim.teleop.control import Request, WatchdogConfig

__all__ = ["Session", "SessionFactory", "TeleopServer"]

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent / "static"
FULL_FRAME_STREAM_SCALE = 0.5
"""A full sensor frame (while the tracker acquires) is streamed at this scale."""
MAX_CLIENTS = 4
"""Pages connected at once (a fifth is refused with 503): every page costs a JPEG send per
frame, and the console is one operator's tool."""
COOKIE = "ufsmm_token"


def _csp(html: str) -> str:
    """Content security policy for the page: its inline script and style by SHA-256, the
    socket to this server, nothing else, and no framing."""

    def hashes(tag: str) -> str:
        blocks = re.findall(rf"<{tag}>(.*?)</{tag}>", html, flags=re.S)
        return " ".join(
            "'sha256-" + base64.b64encode(hashlib.sha256(b.encode()).digest()).decode() + "'"
            for b in blocks
        )

    return (
        f"default-src 'none'; script-src {hashes('script')}; style-src {hashes('style')}; "
        "img-src data: blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; "
        "frame-ancestors 'none'"
    )


@dataclass
class _Client:
    conn: object
    since: float
    id: int
    cond: threading.Condition = field(default_factory=threading.Condition)
    payload: bytes | None = None
    closed: bool = False
    video_age_s: float | None = None


def _num(v, nd: int = 3):
    v = float(v)
    return round(v, nd) if math.isfinite(v) else None


class TeleopServer:
    """Run the console.

    Parameters
    ----------
    factory : callable
        ``factory(robot_id) -> Session``; called at start and when the page selects a robot.
    robot : int
        Robot to start with.
    robots : sequence of int
        Choices offered on the page.
    threshold_uN : float
        Initial force threshold (the readout turns red above it).
    threshold_axis : {"magnitude", "y"}
        What the threshold is compared with (readout colour and assistance).
    max_request_uN : float
        Largest force request the page may make (its magnitude slider's end).
    port : int
        TCP port on ``host`` (0 = any free port).
    record : path, optional
        Session folder to record to (``frames/``, ``frames.csv``, ``meta.json`` and
        ``commands.csv`` with ``t_s,fx_uN,fy_uN``, the applied dish-frame force request).
    view_px : int
        Side of the square sensor window streamed (a window that follows the robot: ~5-8 ms
        to render in the twin instead of ~35 ms for the full 1280 x 1024 frame).
    """

    def __init__(
        self,
        factory: SessionFactory,
        robot: int = 3,
        robots=(1, 2, 3, 4, 5, 6, 7),
        threshold_uN: float = 5.0,
        max_request_uN: float = 60.0,
        host: str = "127.0.0.1",
        port: int = 8765,
        record: str | Path | None = None,
        view_px: int = 384,
        watchdog: WatchdogConfig | None = None,
        fps: float | None = None,
        token: str | None = None,
        jpeg_quality: int = 80,
        threshold_axis: str = "magnitude",
    ) -> None:
        self.robots = [int(r) for r in robots]
        self.max_request_uN = float(max_request_uN)
        self.host, self.port = host, int(port)
        self.token = token or secrets.token_urlsafe(18)
        self.jpeg_quality = int(jpeg_quality)
        self.state = ConsoleState(threshold_uN=float(threshold_uN), threshold_axis=threshold_axis)
        self.console = Console(
            factory, robot, self.state, self._publish, record, view_px, watchdog, fps
        )
        self._lock = threading.Lock()  # clients and the driver
        self._clients: list[_Client] = []
        self._driver: _Client | None = None
        self._next_id = 1
        self._stopped_by: str | None = None
        self._page = (STATIC / "index.html").read_text()
        self._csp = _csp(self._page)
        self._last_client_ms: float | None = None
        self._cmd_latency_ms = math.nan
        self._reading = None
        self._threads: list[threading.Thread] = []
        self._server = None

    # ------------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/?token={self.token}"

    def start(self, ready_timeout_s: float = 30.0) -> str:
        """Build the first session, start the threads; return the URL (with the token)."""
        from websockets.sync.server import serve

        logging.getLogger("websockets").setLevel(logging.CRITICAL)
        self._server = serve(
            self._handle,
            self.host,
            self.port,
            process_request=self._process_request,
            compression=None,
            max_size=65536,
            ping_interval=None,
        )
        self.port = self._server.socket.getsockname()[1]
        self.console.start()
        t = threading.Thread(target=self._server.serve_forever, name="teleop-http", daemon=True)
        t.start()
        self._threads.append(t)
        if not self.console.ready.wait(ready_timeout_s):
            raise RuntimeError("teleop loop produced no frame in time")
        if self.console.error is not None:
            raise RuntimeError(
                f"teleop loop failed: {self.console.error!r}"
            ) from self.console.error
        return self.url

    def stop(self) -> None:
        """Zero the coils, stop the threads, close the recorder and the backend."""
        if self._server is not None:
            self._server.shutdown()
        for c in list(self._clients):
            with c.cond:
                c.closed = True
                c.cond.notify_all()
        self.console.stop()
        for t in self._threads:
            t.join(timeout=5)

    def __enter__(self) -> TeleopServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------- queries (tests)
    def backend_currents(self) -> np.ndarray:
        return self.console.backend_currents()

    def backend_state(self):
        return self.console.backend_state()

    def restart(self) -> None:
        self.console.restart()

    @property
    def reading(self):
        return self._reading

    @property
    def last_heartbeat(self) -> float | None:
        return self.state.last_heartbeat_s

    @property
    def zero_events(self):
        return self.console.zero_events

    @property
    def record_dir(self):
        return self.console.record_dir

    @property
    def generation(self) -> int:
        return self.console.generation

    @property
    def error(self):
        return self.console.error

    @property
    def threshold_uN(self) -> float:
        return self.state.threshold_uN

    # ------------------------------------------------------------------------ publishing
    def _stream_frame(self, rec):
        """The frame to stream: the follow window as grabbed, or a full frame (while the
        tracker acquires) downscaled."""
        import cv2

        frame = rec.frame
        if rec.full_frame:
            s = FULL_FRAME_STREAM_SCALE
            rgb = cv2.resize(frame.rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            return type(frame)(rgb, frame.t_s, frame.index, frame.origin_px), s
        return frame, 1.0

    def _publish(self, rec) -> None:
        import cv2

        self._reading = rd = rec.reading
        frame, scale = self._stream_frame(rec)
        ok, jpg = cv2.imencode(
            ".jpg",
            cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality],
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        st, con = self.state, self.console
        thr = st.threshold_uN
        over = bool(rd.ok) and over_threshold((rd.fx_uN, rd.fy_uN), thr, st.threshold_axis)
        applied = rec.applied.force_N * 1e6
        tel = {
            "t_s": _num(rec.t_s, 4),
            "index": frame.index,
            "wall_ms": time.time() * 1e3,
            "origin_px": list(frame.origin_px),
            "scale": scale,
            "size": [int(frame.rgb.shape[1]), int(frame.rgb.shape[0])],
            "ok": bool(rd.ok),
            "source": "colour tracker",
            "fx": _num(rd.fx_uN),
            "fy": _num(rd.fy_uN),
            "over": over,
            "x_px": _num(rd.x_px, 1),
            "y_px": _num(rd.y_px, 1),
            "theta": _num(rd.theta_rad, 4),
            "pose_um": [_num(rd.x_m * 1e6, 1), _num(rd.y_m * 1e6, 1)],
            "threshold": thr,
            "threshold_axis": st.threshold_axis,
            "applied": [_num(applied[0]), _num(applied[1])],
            "currents": [_num(v, 4) for v in rec.currents_A],
            "reason": con.reason,
            "hint": con.hint,
            "stopped": st.stopped,
            "stopped_by": self._stopped_by,
            "realtime": _num(con.stats["realtime"], 2),
            "assist": st.assist_on,
            "status": con.status,
            "robot": con.robot,
            "recording": con.recording,
            "fps": _num(con.stats["fps"], 1),
            "loop_ms": _num(con.stats["loop_ms"], 1),
            "cmd_latency_ms": _num(self._cmd_latency_ms, 1),
        }
        with self._lock:
            clients = list(self._clients)
            ctrl = self._driver
        tel["driver"] = None if ctrl is None else ctrl.id
        tel["clients"] = len(clients)
        for c in clients:
            tel["control"] = c is ctrl
            tel["you"] = c.id
            head = json.dumps(tel).encode()
            payload = struct.pack(">I", len(head)) + head + jpg.tobytes()
            with c.cond:
                c.payload = payload
                c.cond.notify_all()
        if not con.ready.is_set():
            con.ready.set()

    # ---------------------------------------------------------------------- HTTP / socket
    def _token_ok(self, request) -> int | None:
        """None if the request carries the token (query or cookie), else the HTTP status to
        refuse with."""
        q = parse_qs(urlsplit(request.path).query)
        got = q.get("token", [None])[0]
        if not got:
            for part in request.headers.get("Cookie", "").split(";"):
                k, _, v = part.strip().partition("=")
                if k == COOKIE:
                    got = v
        if not got:
            return 401
        return None if hmac.compare_digest(got.encode(), self.token.encode()) else 403

    def _allowed_hosts(self) -> set[str]:
        return {f"{h}:{self.port}" for h in ("127.0.0.1", "localhost", self.host)}

    def _process_request(self, conn, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        if request.headers.get("Host", "") not in self._allowed_hosts():
            return conn.respond(HTTPStatus.FORBIDDEN, "unknown Host\n")
        refused = self._token_ok(request)
        if refused is not None:
            return conn.respond(
                HTTPStatus(refused), "missing access token\n" if refused == 401 else "bad token\n"
            )
        if getattr(request, "method", "GET") != "GET":
            resp = conn.respond(HTTPStatus.METHOD_NOT_ALLOWED, "only GET\n")
            resp.headers["Allow"] = "GET"
            return resp
        route = urlsplit(request.path).path
        if route == "/ws":
            origin = request.headers.get("Origin")
            if origin is not None and urlsplit(origin).netloc not in self._allowed_hosts():
                return conn.respond(HTTPStatus.FORBIDDEN, "cross-origin socket refused\n")
            with self._lock:
                full = len(self._clients) >= MAX_CLIENTS
            if full:
                return conn.respond(
                    HTTPStatus.SERVICE_UNAVAILABLE, f"at most {MAX_CLIENTS} pages at once\n"
                )
            return None  # go on with the WebSocket handshake
        if route in ("/", "/index.html"):
            body = self._page.encode()
            headers = Headers(
                [
                    ("Content-Type", "text/html; charset=utf-8"),
                    ("Content-Length", str(len(body))),
                    ("Cache-Control", "no-store"),
                    ("Referrer-Policy", "no-referrer"),
                    ("Content-Security-Policy", self._csp),
                    ("X-Frame-Options", "DENY"),
                    ("X-Content-Type-Options", "nosniff"),
                    (
                        "Set-Cookie",
                        f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/",
                    ),
                    ("Connection", "close"),
                ]
            )
            return Response(200, "OK", headers, body)
        return conn.respond(HTTPStatus.NOT_FOUND, "not found\n")

    def _set_connected(self) -> None:
        """The console's safety state follows the driving page (caller holds ``_lock``)."""
        d = self._driver
        with self.state.lock:
            self.state.connected = d is not None
            self.state.client_video_age_s = None if d is None else d.video_age_s

    def _drop_request(self) -> None:
        """A new driver (or none) starts from zero: its own heartbeat must come first."""
        self.console.operator.set_request(Request())
        with self.state.lock:
            self.state.last_heartbeat_s = None

    def _handle(self, conn) -> None:
        with self._lock:
            client = _Client(conn=conn, since=time.monotonic(), id=self._next_id)
            self._next_id += 1
            self._clients.append(client)
        sender = threading.Thread(target=self._sender, args=(client,), daemon=True)
        sender.start()
        try:
            conn.send(
                json.dumps(
                    {
                        "type": "hello",
                        "you": client.id,
                        "robots": self.robots,
                        "robot": self.console.robot,
                        "threshold": self.state.threshold_uN,
                        "threshold_axis": self.state.threshold_axis,
                        "max_uN": self.max_request_uN,
                        "source": "colour tracker",
                        "kind": self.console.current.session.kind,
                        "heartbeat_ms": 40,
                    }
                )
            )
            for msg in conn:
                if isinstance(msg, str):
                    self._on_message(client, msg)
        except Exception:  # connection reset: same as a close
            pass
        finally:
            with self._lock:
                client.closed = True
                self._clients.remove(client)
                if client is self._driver:  # nobody drives until a page takes control
                    self._driver = None
                    self._drop_request()
                self._set_connected()
            with client.cond:
                client.cond.notify_all()
            # do not wait for the watchdog's poll: a closed driver zeroes at once
            if self.console.zero_reason() is not None:
                self.console.zero_now("page closed")

    def _sender(self, client: _Client) -> None:
        while True:
            with client.cond:
                while client.payload is None and not client.closed:
                    client.cond.wait(0.5)
                if client.closed:
                    return
                payload, client.payload = client.payload, None
            try:
                client.conn.send(payload)
            except Exception:
                return

    def _on_message(self, client: _Client, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg.get("type")
        except (ValueError, AttributeError):
            return
        now = time.monotonic()
        st, con = self.state, self.console
        with self._lock:
            if kind == "take" and client is not self._driver:
                self._driver = client
                self._drop_request()
                client.video_age_s = None
                self._set_connected()
            is_driver = client is self._driver
        # ---- from every page, at once, shown to all
        if kind == "stop":
            with st.lock:
                st.stopped = True
            self._stopped_by = f"page {client.id}"
            con.operator.set_request(Request())
            con.zero_now("stop")
            return
        if kind == "threshold":
            try:
                v = float(msg.get("uN"))
            except (TypeError, ValueError):
                return
            if math.isfinite(v) and v > 0:
                with st.lock:
                    st.threshold_uN = v
                con.settings_changed()
            return
        if kind == "assist":
            with st.lock:
                st.assist_on = bool(msg.get("on"))
            con.settings_changed()
            return
        if kind == "hb":
            try:
                age = msg.get("video_age_ms")
                age_s = float(age) / 1e3 if age is not None else None
            except (TypeError, ValueError):
                age_s = None
            client.video_age_s = age_s
        if not is_driver:
            return  # viewers watch: their keys and heartbeats never drive
        # ---- the driver's
        if kind == "hb":
            try:
                req = Request.parse(msg.get("fx", 0), msg.get("fy", 0), self.max_request_uN)
            except (TypeError, ValueError):
                req = Request()
            cms = msg.get("client_ms")
            with st.lock:
                if not st.stopped:
                    con.operator.set_request(req)
                st.last_heartbeat_s = now
                st.client_video_age_s = client.video_age_s
            con.heartbeat_seen(now)
            if isinstance(cms, int | float):
                self._cmd_latency_ms = time.time() * 1e3 - float(cms)
        elif kind == "resume":
            with st.lock:
                st.stopped = False
            self._stopped_by = None
        elif kind == "robot":
            try:
                rid = int(msg.get("id"))
            except (TypeError, ValueError):
                return
            if rid in self.robots:
                con.select_robot(rid)
        elif kind == "reset":
            con.restart() if con.current.session.kind == "twin" else con.rearm()
        elif kind == "recentre" and con.current.session.kind == "twin":
            con.recentre()
