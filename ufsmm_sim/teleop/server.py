"""The teleoperation server: real-time loop, safety watchdog, HTTP + WebSocket on 127.0.0.1.

Threads
-------
loop       owns the backend (MuJoCo's GL context is bound to the thread that made it): per
           camera period it allocates currents for the operator's request at the tracked pose,
           steps the backend by one period, grabs a frame, runs the force source, streams the
           frame with its telemetry and records. Deadline-scheduled at the camera rate.
watchdog   every ``poll_s`` evaluates :func:`~ufsmm_sim.teleop.control.watchdog_reason`
           (client gone, heartbeat lost, stale video on the server or the page, tracking lost,
           stop) and zeroes the coils itself, under the backend lock, without waiting for the
           loop; the loop re-checks the same condition under that lock before every command, so
           it cannot put currents back on after a trip.
server     ``websockets``' sync server: one thread per connection plus one sender thread per
           client that always sends the newest frame (a slow page drops frames instead of
           delaying the loop).

Overlay
-------
The tracker overlay is drawn by the page on its canvas from each frame's telemetry (tracked
pose, heading, force vector, green/red by the threshold), not burnt into the JPEG with
:func:`ufsmm_sim.tracking.overlay.draw_overlay`: the stream stays the raw camera image, the
page already holds every number, and the loop saves the ~1-2 ms of drawing per frame.

Wire protocol
-------------
Every HTTP request and the socket need ``?token=...`` (401 without, 403 wrong). Server ->
page: one text ``{"type": "hello", ...}`` on connect, then per frame one binary message
``uint32 big-endian n | n bytes telemetry JSON | JPEG``. Page -> server: JSON text
``{"type": "hb", "fx": uN, "fy": uN, "video_age_ms": ms, "client_ms": Date.now()}`` every
40 ms and on every input change (the heartbeat *is* the command), ``{"type": "stop"}``,
``{"type": "resume"}``, ``{"type": "threshold", "uN": x}``, ``{"type": "assist", "on": b}``,
``{"type": "robot", "id": n}``, ``{"type": "reset"}`` (twin). Only the oldest connected page
drives; others watch.
"""

from __future__ import annotations

import csv
import hmac
import json
import logging
import math
import secrets
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np

from ufsmm_sim.teleop.control import (
    ZERO,
    Allocator,
    Assist,
    Request,
    WatchdogConfig,
    watchdog_reason,
)
from ufsmm_sim.teleop.force import LOST, ForceSource, Reading

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent / "static"


@dataclass
class Session:
    """What one robot choice runs: a backend, its force source and its allocator."""

    backend: object
    source: ForceSource
    allocator: Allocator
    robot_id: int
    kind: str = "twin"  # "twin" or "rig"
    reset_pose: tuple[float, float, float] | None = None
    meta: dict = field(default_factory=dict)


SessionFactory = Callable[[int], Session]


@dataclass
class _Client:
    conn: object
    since: float
    cond: threading.Condition = field(default_factory=threading.Condition)
    payload: bytes | None = None
    closed: bool = False
    video_age_s: float | None = None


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
    max_request_uN : float
        Largest force request the page may make (its magnitude slider's end).
    port : int
        TCP port on ``host`` (0 = any free port).
    record : path, optional
        Session folder to record to (``frames/``, ``frames.csv``, ``meta.json`` and
        ``commands.csv`` with ``t_s,fx_uN,fy_uN``, the applied dish-frame force request).
    view_px : int
        Side of the square sensor window streamed from the twin (rendered as an ROI that follows
        the robot: ~5-8 ms instead of ~35 ms for the full 1280 x 1024 frame). Rig frames are
        streamed whole, downscaled by ``rig_stream_scale``.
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
        rig_stream_scale: float = 0.5,
        watchdog: WatchdogConfig | None = None,
        fps: float | None = None,
        token: str | None = None,
        jpeg_quality: int = 80,
    ) -> None:
        self.factory = factory
        self.robots = [int(r) for r in robots]
        self.threshold_uN = float(threshold_uN)
        self.max_request_uN = float(max_request_uN)
        self.host, self.port = host, int(port)
        self.record_dir = Path(record) if record else None
        self.view_px = int(view_px)
        self.rig_stream_scale = float(rig_stream_scale)
        self.cfg = watchdog or WatchdogConfig()
        self.token = token or secrets.token_urlsafe(18)
        self.jpeg_quality = int(jpeg_quality)
        self._fps = fps
        self.assist = Assist()
        self.assist_on = False

        self._lock = threading.Lock()  # operator state and clients
        self._blk = threading.Lock()  # every backend call
        self._stop_evt = threading.Event()
        self._clients: list[_Client] = []
        self._request = ZERO
        self._last_hb: float | None = None
        self._last_hb_seen: float | None = None  # kept when the page goes (for zero_events)
        self._last_client_ms: float | None = None
        self._cmd_latency_ms = math.nan
        self._stopped = False
        self._pending_robot: int | None = None
        self._last_frame_wall: float | None = None
        self._reading: Reading = LOST
        self._currents_on = False
        # each trip: (monotonic s, reason, monotonic s of the last heartbeat before it or None)
        self.zero_events: list[tuple[float, str, float | None]] = []
        self._reason: str | None = "no client"
        self._status = "starting"
        self._n_sessions = 0
        self.generation = 0  # sessions opened so far (tests wait on it after restart())
        self._recorder = None
        self._commands = None
        self._session: Session | None = None
        self._robot = int(robot)
        self._threads: list[threading.Thread] = []
        self._server = None
        self.error: BaseException | None = None
        self.stats = {"fps": math.nan, "loop_ms": math.nan, "frames": 0}

    # ------------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/?token={self.token}"

    def start(self, ready_timeout_s: float = 30.0) -> str:
        """Build the first session, start the threads; return the URL (with the token)."""
        from websockets.sync.server import serve

        self._open_session(self._robot)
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
        self._ready = threading.Event()
        for name, target in (
            ("teleop-loop", self._loop),
            ("teleop-watchdog", self._watchdog),
            ("teleop-http", self._server.serve_forever),
        ):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        if not self._ready.wait(ready_timeout_s):
            raise RuntimeError("teleop loop produced no frame in time")
        if self.error is not None:
            raise RuntimeError(f"teleop loop failed: {self.error!r}") from self.error
        return self.url

    def stop(self) -> None:
        """Zero the coils, stop the threads, close the recorder and the backend."""
        self._stop_evt.set()
        if self._server is not None:
            self._server.shutdown()
        for c in list(self._clients):
            with c.cond:
                c.closed = True
                c.cond.notify_all()
        for t in self._threads:
            t.join(timeout=5)
        self._close_session()  # no-op when the loop closed it

    def __enter__(self) -> TeleopServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------- queries (tests)
    def backend_currents(self) -> np.ndarray:
        """Coil currents in effect now, A (read under the backend lock)."""
        with self._blk:
            return np.asarray(self._session.backend.state().currents_A, dtype=float).copy()

    def backend_state(self):
        with self._blk:
            return self._session.backend.state()

    @property
    def reading(self) -> Reading:
        return self._reading

    @property
    def last_heartbeat(self) -> float | None:
        return self._last_hb

    # -------------------------------------------------------------------------- sessions
    def _open_session(self, robot_id: int) -> None:
        s = self.factory(int(robot_id))
        s.backend.reset(s.reset_pose) if s.kind == "twin" else s.backend.reset()
        self._session, self._robot = s, int(robot_id)
        self._view_c = None
        self._status = "twin" if s.kind == "twin" else "rig connected"
        if self.record_dir is not None:
            from ufsmm_sim.session import SessionWriter

            k = self._n_sessions
            path = self.record_dir if k == 0 else Path(f"{self.record_dir}-{k}")
            meta = {
                "teleop": {
                    "force_source": s.source.label,
                    "threshold_uN": self.threshold_uN,
                    "commands_csv": "commands.csv: t_s, applied dish-frame force request (uN)",
                },
                **s.meta,
            }
            sim = s.backend if s.kind == "twin" else None
            self._recorder = SessionWriter(
                path, sim=sim, meta=meta, source=s.kind, command="ufsmm-sim teleop"
            )
            # line-buffered: the commands survive a crash of the console
            self._commands = open(path / "commands.csv", "w", newline="", buffering=1)  # noqa: SIM115
            self._cmd_w = csv.writer(self._commands)
            self._cmd_w.writerow(["t_s", "fx_uN", "fy_uN"])
        self._n_sessions += 1
        self.generation += 1

    def _close_session(self) -> None:
        s, self._session_closed = self._session, True
        if s is None or getattr(s, "_closed", False):
            return
        s._closed = True
        with self._blk:
            try:
                s.backend.set_currents(np.zeros(s.backend.n_coils))
            finally:
                s.backend.close()
        if self._recorder is not None:
            self._recorder.close()
            self._commands.close()
            self._recorder = self._commands = None

    # ------------------------------------------------------------------------ safety
    def _zero_reason(self, now: float) -> str | None:
        with self._lock:
            ctrl = self._controller()
            return watchdog_reason(
                now,
                connected=ctrl is not None,
                last_heartbeat_s=self._last_hb,
                last_frame_s=self._last_frame_wall,
                client_video_age_s=None if ctrl is None else ctrl.video_age_s,
                tracking_ok=self._reading.ok,
                stopped=self._stopped,
                cfg=self.cfg,
            )

    def _zero_now(self, reason: str) -> None:
        """Zero the coils (caller holds ``_blk``)."""
        b = self._session.backend
        b.set_currents(np.zeros(b.n_coils))
        if self._currents_on:
            self.zero_events.append((time.monotonic(), reason, self._last_hb_seen))
        self._currents_on = False

    def _watchdog(self) -> None:
        while not self._stop_evt.is_set():
            reason = self._zero_reason(time.monotonic())
            self._reason = reason
            if reason is not None and self._currents_on:
                with self._blk:
                    if self._currents_on:
                        try:
                            self._zero_now(reason)
                        except Exception as exc:  # the rig link itself failed
                            self._status = f"rig fault: {exc}"
            time.sleep(self.cfg.poll_s)

    # --------------------------------------------------------------------------- loop
    def _loop(self) -> None:
        try:
            self._run_loop()
            self._close_session()  # here: the renderer's GL context belongs to this thread
        except BaseException as exc:  # surfaced by start() / the page status
            self.error = exc
            self._status = f"stopped: {exc}"
            log.exception("teleop loop failed")
            try:
                with self._blk:
                    self._zero_now("loop error")
            except Exception:
                pass
            self._ready.set()

    def _run_loop(self) -> None:
        fps = self._fps or self._camera_fps()
        ts = self._timestep()
        period = ts * max(1, round(1.0 / fps / ts)) if ts else 1.0 / fps
        t_next = time.monotonic()
        t_prev = None
        frame = self._grab()
        self._publish(frame, ZERO, time.monotonic())
        while not self._stop_evt.is_set():
            t_iter = time.monotonic()
            if self._pending_robot is not None:
                self._switch_robot()
                t_next = time.monotonic()
            s = self._session
            with self._lock:
                req = self._request
            rd = self._reading
            if self.assist_on and rd.ok and not req.is_zero:
                req = self.assist.apply(req, rd.pose_m[2], rd.fy_uN, self.threshold_uN)
            currents = s.allocator.currents(req, rd.pose_m) if not req.is_zero else None
            with self._blk:
                reason = self._zero_reason(time.monotonic())
                if reason is not None or currents is None:
                    self._zero_now(reason or "zero request")
                    applied = ZERO
                else:
                    s.backend.set_currents(currents)
                    self._currents_on = bool(np.any(currents != 0))
                    applied = req
                t_cmd = s.backend.state().t_s
                s.backend.step(period)
            if self._commands is not None:
                self._cmd_w.writerow([repr(t_cmd), repr(applied.fx_uN), repr(applied.fy_uN)])
            frame = self._grab()
            self._publish(frame, applied, t_iter)
            now = time.monotonic()
            if t_prev is not None:
                rate = 1.0 / max(now - t_prev, 1e-6)
                f = self.stats["fps"]
                self.stats["fps"] = rate if not math.isfinite(f) else 0.9 * f + 0.1 * rate
            t_prev = now
            self.stats["loop_ms"] = (now - t_iter) * 1e3
            t_next += period
            if t_next < now - period:  # fell behind (slow machine): do not burst to catch up
                t_next = now
            self._stop_evt.wait(max(0.0, t_next - now))

    def _switch_robot(self) -> None:
        rid = self._pending_robot
        self._pending_robot = None
        with self._lock:
            self._request = ZERO
        self._close_session()
        self._reading = LOST
        self._open_session(rid)

    def _camera_fps(self) -> float:
        b = self._session.backend
        rig = getattr(b, "rig", None)
        return float(rig.camera.fps) if rig is not None else 40.0

    def _timestep(self) -> float | None:
        return getattr(self._session.backend, "timestep_s", None)

    def _grab(self):
        s = self._session
        b = s.backend
        cam = getattr(b, "camera", None)
        with self._blk:
            if s.kind == "twin" and callable(getattr(cam, "grab", None)):
                frame = cam.grab(roi=self._view_roi(b))
            else:
                frame = b.grab_frame()
            state = b.state()
        self._last_frame_wall = time.monotonic()
        reading = s.source.update(frame)
        self._reading = reading
        if self._recorder is not None:
            self._recorder.write(frame, state=state, reading=reading)
        self._frame_state = state
        return frame

    def _view_roi(self, sim) -> tuple[int, int, int, int]:
        """Sensor window of the stream: follows the robot with a dead zone (at most a quarter
        of the window, less where the robot's footprint would reach the window's edge), so
        the background stays still while the robot moves inside it."""
        cam = sim.rig.camera
        rd = self._reading
        if rd.ok and math.isfinite(rd.x_px):
            col, row = rd.x_px, rd.y_px
        else:  # no tracked position yet: the twin's viewport may follow the truth
            x, y, _ = sim.robot_pose()
            col = (cam.width_px - 1) / 2 + x / cam.pixel_size_m
            row = (cam.height_px - 1) / 2 - y / cam.pixel_size_m
        h = self.view_px / 2
        if self._view_c is None:
            self._view_c = [col, row]
        # The tracker fails honestly on a robot touching the frame border, so the dead zone
        # keeps the whole rotated footprint (its half diagonal) inside the window with room
        # for one frame of motion (~15 px at 0.6 mm/s... 3 mm/s) and the tracker's margin.
        g = sim.robot.geometry
        radius_px = math.hypot(g.width, g.height) / 2 / cam.pixel_size_m
        dead = max(0.0, min(self.view_px / 4, h - radius_px - 24.0))
        for i, v in enumerate((col, row)):
            d = v - self._view_c[i]
            if abs(d) > dead:
                self._view_c[i] += d - math.copysign(dead, d)
        c0 = int(round(min(max(self._view_c[0] - h, 0), cam.width_px - self.view_px)))
        r0 = int(round(min(max(self._view_c[1] - h, 0), cam.height_px - self.view_px)))
        return (c0, r0, self.view_px, self.view_px)

    def _publish(self, frame, applied: Request, t_iter: float) -> None:
        import cv2

        rgb = frame.rgb
        scale = 1.0
        if self._session.kind != "twin" and self.rig_stream_scale != 1.0:
            scale = self.rig_stream_scale
            rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        ok, jpg = cv2.imencode(
            ".jpg",
            cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality],
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        rd = self._reading
        st = self._frame_state
        self.stats["frames"] += 1

        def num(v, nd=3):
            v = float(v)
            return round(v, nd) if math.isfinite(v) else None

        tel = {
            "t_s": num(frame.t_s, 4),
            "index": frame.index,
            "wall_ms": time.time() * 1e3,
            "origin_px": list(frame.origin_px),
            "scale": scale,
            "size": [int(rgb.shape[1]), int(rgb.shape[0])],
            "ok": rd.ok,
            "source": rd.source,
            "fx": num(rd.fx_uN),
            "fy": num(rd.fy_uN),
            "x_px": num(rd.x_px, 1),
            "y_px": num(rd.y_px, 1),
            "theta": num(rd.theta_rad, 4),
            "pose_um": [num(rd.pose_m[0] * 1e6, 1), num(rd.pose_m[1] * 1e6, 1)],
            "threshold": self.threshold_uN,
            "applied": [num(applied.fx_uN), num(applied.fy_uN)],
            "currents": [num(v, 4) for v in st.currents_A],
            "reason": self._reason,
            "stopped": self._stopped,
            "assist": self.assist_on,
            "status": self._status,
            "robot": self._robot,
            "recording": self._recorder is not None,
            "fps": num(self.stats["fps"], 1),
            "loop_ms": num(self.stats["loop_ms"], 1),
            "cmd_latency_ms": num(self._cmd_latency_ms, 1),
        }
        with self._lock:
            clients = list(self._clients)
            ctrl = self._controller()
        for c in clients:
            tel["control"] = c is ctrl
            head = json.dumps(tel).encode()
            payload = struct.pack(">I", len(head)) + head + jpg.tobytes()
            with c.cond:
                c.payload = payload
                c.cond.notify_all()
        if not self._ready.is_set():
            self._ready.set()

    # ---------------------------------------------------------------------- HTTP / socket
    def _token_ok(self, path: str) -> int | None:
        """None if the request carries the token, else the HTTP status to refuse with."""
        q = parse_qs(urlsplit(path).query)
        got = q.get("token", [None])[0]
        if not got:
            return 401
        return None if hmac.compare_digest(got.encode(), self.token.encode()) else 403

    def _process_request(self, conn, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        refused = self._token_ok(request.path)
        if refused is not None:
            return conn.respond(
                HTTPStatus(refused), "missing access token\n" if refused == 401 else "bad token\n"
            )
        route = urlsplit(request.path).path
        if route == "/ws":
            origin = request.headers.get("Origin")
            if origin is not None and urlsplit(origin).hostname not in ("127.0.0.1", "localhost"):
                return conn.respond(HTTPStatus.FORBIDDEN, "cross-origin socket refused\n")
            return None  # go on with the WebSocket handshake
        if route in ("/", "/index.html"):
            body = (STATIC / "index.html").read_bytes()
            headers = Headers(
                [
                    ("Content-Type", "text/html; charset=utf-8"),
                    ("Content-Length", str(len(body))),
                    ("Cache-Control", "no-store"),
                    ("Referrer-Policy", "no-referrer"),
                    ("Connection", "close"),
                ]
            )
            return Response(200, "OK", headers, body)
        return conn.respond(HTTPStatus.NOT_FOUND, "not found\n")

    def _controller(self) -> _Client | None:
        """The driving page: the oldest connected one (caller holds ``_lock``)."""
        live = [c for c in self._clients if not c.closed]
        return min(live, key=lambda c: c.since) if live else None

    def _handle(self, conn) -> None:
        client = _Client(conn=conn, since=time.monotonic())
        with self._lock:
            self._clients.append(client)
        sender = threading.Thread(target=self._sender, args=(client,), daemon=True)
        sender.start()
        try:
            conn.send(
                json.dumps(
                    {
                        "type": "hello",
                        "robots": self.robots,
                        "robot": self._robot,
                        "threshold": self.threshold_uN,
                        "max_uN": self.max_request_uN,
                        "source": self._session.source.label,
                        "kind": self._session.kind,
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
                was_ctrl = client is self._controller()
                client.closed = True
                self._clients.remove(client)
                if was_ctrl:  # the next page must send its own heartbeat before it drives
                    self._request = ZERO
                    self._last_hb = None
            with client.cond:
                client.cond.notify_all()
            # do not wait for the watchdog's poll: a closed page zeroes at once
            if self._zero_reason(time.monotonic()) is not None and self._currents_on:
                with self._blk:
                    self._zero_now("page closed")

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
        with self._lock:
            is_ctrl = client is self._controller()
        if not is_ctrl:
            return  # watchers cannot drive
        now = time.monotonic()
        if kind == "hb":
            try:
                req = Request.parse(msg.get("fx", 0), msg.get("fy", 0), self.max_request_uN)
                age = msg.get("video_age_ms")
                age_s = float(age) / 1e3 if age is not None else None
            except (TypeError, ValueError):
                req, age_s = ZERO, None
            cms = msg.get("client_ms")
            with self._lock:
                self._request = req
                self._last_hb = self._last_hb_seen = now
                client.video_age_s = age_s
                if isinstance(cms, int | float):
                    self._cmd_latency_ms = time.time() * 1e3 - float(cms)
        elif kind == "stop":
            with self._lock:
                self._stopped = True
                self._request = ZERO
            with self._blk:
                self._zero_now("stop")
        elif kind == "resume":
            with self._lock:
                self._stopped = False
        elif kind == "threshold":
            try:
                v = float(msg.get("uN"))
            except (TypeError, ValueError):
                return
            if math.isfinite(v) and v > 0:
                self.threshold_uN = v
        elif kind == "assist":
            self.assist_on = bool(msg.get("on"))
        elif kind == "robot":
            try:
                rid = int(msg.get("id"))
            except (TypeError, ValueError):
                return
            if rid in self.robots and rid != self._robot and self._pending_robot is None:
                self._pending_robot = rid
        elif kind == "reset" and self._session.kind == "twin":
            self.restart()

    def restart(self) -> None:
        """Rebuild the current robot's session (twin: robot back at its start pose, fresh
        tracker; recording goes on in a new session folder). Done by the loop thread."""
        with self._lock:
            self._request = ZERO
        self._pending_robot = self._robot
