"""The console's real-time side: one closed loop per robot session, its pacing, the safety
watchdog and the recording. No HTTP here (:mod:`ufsmm_sim.teleop.server` is the web side).

Threads
-------
loop       owns the backend (MuJoCo's GL context is bound to the thread that made it): one
           :meth:`~ufsmm_sim.control.loop.ClosedLoop.tick` per camera period (grab, track,
           the operator's request through the shared limiter and actuation law, command,
           record, step), then hands the record to the publisher. Deadline-scheduled at the
           camera rate; the twin is paced to wall time (see :class:`Console`).
watchdog   every ``poll_s`` evaluates :func:`~ufsmm_sim.teleop.control.watchdog_reason`
           (client gone, heartbeat lost, stale video on the server or the page, tracking lost,
           stop) and zeroes the coils itself, under the backend lock, without waiting for the
           loop; the loop asks the same question under that lock before every command (its
           ``safety`` gate), so it cannot put currents back on after a trip.
"""

from __future__ import annotations

import csv
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ufsmm_sim.errors import SafetyError
from ufsmm_sim.teleop.control import Request, WatchdogConfig, watchdog_reason
from ufsmm_sim.teleop.operator import ConsoleOperator

log = logging.getLogger(__name__)

MAX_CATCHUP_PERIODS = 3
"""Extra camera periods of physics one tick may run to catch up with wall time."""
MAX_LAG_S = 0.25
"""Simulated time further behind wall time than this is given up (the twin ran slower than
real time: shown on the page) instead of being caught up later in a burst of fast motion."""
EDGE_MARGIN_M = 0.1e-3
"""The edge guard acts this far inside the view less the robot's half diagonal."""


def _pull_bounds(robot, cam):
    """Where the console lets the tracked robot origin be pulled: the camera view less the
    robot's half diagonal and :data:`EDGE_MARGIN_M` (so its whole footprint stays in view)."""
    from ufsmm_sim.pixels import view_half_extent_m

    g = robot.geometry
    m = math.hypot(g.width, g.height) / 2 + EDGE_MARGIN_M
    hx, hy = view_half_extent_m(cam)
    return ((-(hx - m), hx - m), (-(hy - m), hy - m))


@dataclass
class Session:
    """What one robot choice runs: a backend and what the controller knows about it.

    Attributes
    ----------
    backend : Backend
        The twin or the rig.
    robot : Robot
        Catalog entry (spring, geometry): the tracker's and the actuation's robot.
    rig : Rig
        Rig configuration (coils, camera, fitted values).
    scene : SceneSpec
        Parts and obstacles (the part detector's and the recording's scene).
    kind : {"twin", "rig"}
    reset_pose : (x_m, y_m, theta_rad) or None
        Twin: where a reset puts the robot.
    close_backend : bool
        Whether ending the session closes the backend (False when several sessions share one
        rig link).
    meta : dict
        Extra recording metadata.
    """

    backend: object
    robot: object
    rig: object
    scene: object
    kind: str = "twin"
    reset_pose: tuple[float, float, float] | None = None
    close_backend: bool = True
    meta: dict = field(default_factory=dict)

    @property
    def robot_id(self) -> int:
        return int(self.robot.robot_id)


SessionFactory = Callable[[int], Session]


class CommandsSink:
    """``commands.csv``: per frame the applied dish-frame request (``t_s,fx_uN,fy_uN``), the
    scenario runner's scripted-command input. Line-buffered: it survives a crash."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "w", newline="", buffering=1)  # noqa: SIM115 - closed in close()
        self._w = csv.writer(self._fh)
        self._w.writerow(["t_s", "fx_uN", "fy_uN"])

    def write(self, rec) -> None:
        f = rec.applied.force_N * 1e6
        self._w.writerow([repr(float(rec.state.t_s)), repr(float(f[0])), repr(float(f[1]))])

    def close(self) -> None:
        self._fh.close()


class ConsoleLoop:
    """One session's closed loop: the colour tracker and part detector, the operator as
    controller, the console's actuation preset, the switchable assistance limiter, a view that
    follows the robot, and the recording sinks.

    Parameters
    ----------
    session : Session
    operator : ConsoleOperator
    safety : callable
        The watchdog's question (``(observation) -> reason or None``), asked under ``lock``.
    on_command : callable
        ``on_command(currents, held)``, called under ``lock`` after every command.
    lock : threading.Lock
        Held around every backend call.
    view_px : int
        Side of the streamed window, px.
    record : Path, optional
        Session folder to record into (frames.csv, meta.json, commands.csv and every frame
        grabbed: the streamed window).
    """

    def __init__(
        self,
        session: Session,
        operator: ConsoleOperator,
        safety,
        on_command,
        lock,
        view_px: int = 384,
        record: Path | None = None,
        meta: dict | None = None,
    ) -> None:
        from ufsmm_sim.control.actuation import ActuationConfig, Actuator
        from ufsmm_sim.control.loop import ClosedLoop
        from ufsmm_sim.control.perception import Perception
        from ufsmm_sim.control.view import FollowView
        from ufsmm_sim.geometry import robot_shape

        self.session = session
        robot, rig = session.robot, session.rig
        g = robot.geometry
        self.perception = Perception(robot, rig.camera, session.scene)
        self.view = FollowView(rig.camera, view_px, math.hypot(g.width, g.height) / 2)
        self.shape = robot_shape(robot)
        sinks = []
        if record is not None:
            from ufsmm_sim.session import SessionWriter
            from ufsmm_sim.sinks import SessionSink

            writer = SessionWriter(
                record,
                sim=session.backend if session.kind == "twin" else None,
                meta={**(meta or {}), **session.meta},
                source=session.kind,
                command="ufsmm-sim teleop",
            )
            sinks = [SessionSink(writer, full_only=False), CommandsSink(record / "commands.csv")]
        self.loop = ClosedLoop(
            session.backend,
            self.perception,
            operator,
            Actuator.for_robot(robot, rig, ActuationConfig.console()),
            view=self.view,
            sinks=sinks,
            safety=safety,
            lock=lock,
        )
        self.loop.on_command = on_command
        self.recording = record is not None

    def set_limiter(self, limiter) -> None:
        self.loop.limiter = limiter

    def close(self) -> None:
        """Zero the coils, close the recording and (if it owns it) the backend."""
        try:
            self.loop.close()
        finally:
            if self.session.close_backend:
                self.session.backend.close()


@dataclass
class ConsoleState:
    """Operator-facing state shared by the web side and the loop (guarded by ``lock``)."""

    threshold_uN: float
    threshold_axis: str = "magnitude"
    stopped: bool = False
    assist_on: bool = False
    connected: bool = False
    last_heartbeat_s: float | None = None
    client_video_age_s: float | None = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)


class Console:
    """The console without its web side: sessions, loop thread, watchdog thread.

    Pacing: the twin's simulated time follows wall time. Each tick steps the physics by one
    camera period plus the lag of simulated behind wall time (rounded to physics steps, at
    most :data:`MAX_CATCHUP_PERIODS` extra periods per tick), so a slow frame (a full-frame
    search, a loaded machine) does not slow the robot down: the same key hold moves it the
    same distance. A lag beyond :data:`MAX_LAG_S` is given up rather than caught up later in
    a burst; then, and whenever frames take longer than four periods, the simulated time runs
    slower than wall time and ``stats["realtime"]`` (simulated / wall seconds over the last
    second) says by how much; the page shows it. The rig is real time by nature (its
    ``step`` waits).

    Watchdog budget (the coils must be zero within 200 ms of the operator going away): a trip
    lands at most ``heartbeat_timeout_s + poll_s`` after the last heartbeat plus one coil
    command (the backend lock is held only around commands, never around a render or a
    physics step): 120 + 10 ms + ~1 ms in the twin, a serial round trip (~5-20 ms) on the
    rig: >= 50 ms of margin (tested).

    Parameters
    ----------
    factory : callable
        ``factory(robot_id) -> Session``; called at start and when a robot is selected.
    robot : int
        Robot to start with.
    state : ConsoleState
    publish : callable
        ``publish(record)`` once per loop period (the web side streams it).
    record : path, optional
        Session folder to record to (a new ``DIR-k`` per later session).
    view_px : int
    watchdog : WatchdogConfig, optional
    fps : float, optional
        Loop rate (default: the camera's).
    """

    def __init__(
        self,
        factory: SessionFactory,
        robot: int,
        state: ConsoleState,
        publish,
        record: str | Path | None = None,
        view_px: int = 384,
        watchdog: WatchdogConfig | None = None,
        fps: float | None = None,
    ) -> None:
        self.factory = factory
        self.state = state
        self.publish = publish
        self.record_dir = Path(record) if record else None
        self.view_px = int(view_px)
        self.cfg = watchdog or WatchdogConfig()
        self._fps = fps
        self.operator = ConsoleOperator()
        self._blk = threading.Lock()  # every backend call
        self._stop_evt = threading.Event()
        self._threads: list[threading.Thread] = []
        self._robot = int(robot)
        self._pending_robot: int | None = None
        self._n_sessions = 0
        self.generation = 0  # sessions opened so far (tests wait on it after restart())
        self.current: ConsoleLoop | None = None
        self._tracking_ok = False
        self._last_frame_wall: float | None = None
        self._currents_on = False
        self.reason: str | None = "no client"
        self.hint = ""
        self.status = "starting"
        self._recentre = False
        self._rearm = False
        self._tripped: str | None = None
        # each trip: (monotonic s, reason, monotonic s of the last heartbeat before it or None)
        self.zero_events: list[tuple[float, str, float | None]] = []
        self._last_hb_seen: float | None = None
        self.error: BaseException | None = None
        self.stats = {"fps": math.nan, "loop_ms": math.nan, "frames": 0, "realtime": math.nan}
        self.ready = threading.Event()

    # ---------------------------------------------------------------------- lifecycle
    @property
    def robot(self) -> int:
        return self._robot

    def start(self) -> None:
        """Open the first session and start the loop and watchdog threads."""
        self._open(self._robot)
        for name, target in (("teleop-loop", self._loop), ("teleop-watchdog", self._watchdog)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop_evt.set()
        for t in self._threads:
            t.join(timeout=5)
        if any(t.is_alive() for t in self._threads if t.name == "teleop-loop"):
            # the loop thread owns the renderer's GL context: it closes the session when it
            # ends; closing it from here would fail (EGL_BAD_ACCESS)
            log.warning("teleop loop still running 5 s after stop; it closes its session")
            return
        self._close()  # no-op when the loop thread closed it

    def select_robot(self, robot_id: int) -> None:
        """Switch to another robot (done by the loop thread)."""
        if robot_id != self._robot and self._pending_robot is None:
            self._pending_robot = int(robot_id)

    def recentre(self) -> None:
        """Twin: put the robot back at the view centre, parts where they are (the way back
        from a robot driven out of view). Done by the loop thread."""
        self._recentre = True

    def restart(self) -> None:
        """Rebuild the current robot's session (twin: robot back at its start pose, fresh
        tracker; recording goes on in a new session folder). Done by the loop thread."""
        self.operator.set_request(Request())
        self._pending_robot = self._robot

    # --------------------------------------------------------------------- queries
    def backend_currents(self) -> np.ndarray:
        """Coil currents in effect now, A (read under the backend lock)."""
        with self._blk:
            return np.asarray(self.current.session.backend.state().currents_A, dtype=float).copy()

    def backend_state(self):
        with self._blk:
            return self.current.session.backend.state()

    @property
    def recording(self) -> bool:
        return self.current is not None and self.current.recording

    # ---------------------------------------------------------------------- safety
    def zero_reason(self, now: float | None = None) -> str | None:
        """Why the coils must be zero now (the watchdog's question), or None."""
        s = self.state
        now = time.monotonic() if now is None else now
        with s.lock:
            return watchdog_reason(
                now,
                connected=s.connected,
                last_heartbeat_s=s.last_heartbeat_s,
                last_frame_s=self._last_frame_wall,
                client_video_age_s=s.client_video_age_s,
                tracking_ok=self._tracking_ok,
                stopped=s.stopped,
                cfg=self.cfg,
            )

    def heartbeat_seen(self, t: float) -> None:
        self._last_hb_seen = t

    def zero_now(self, reason: str) -> None:
        """Zero the coils at once, from any thread."""
        with self._blk:
            self._zero_locked(reason)

    def _zero_locked(self, reason: str) -> None:
        b = self.current.session.backend
        b.set_currents(np.zeros(b.n_coils))
        self._on_command(None, reason)

    def _on_command(self, currents, held: str | None) -> None:
        """Called under the backend lock after every command: keeps the trip log."""
        on = currents is not None and held is None and bool(np.any(np.asarray(currents) != 0))
        if not on and self._currents_on:
            self.zero_events.append((time.monotonic(), held or "zero request", self._last_hb_seen))
        self._currents_on = on

    def _watchdog(self) -> None:
        while not self._stop_evt.is_set():
            reason = self.zero_reason()
            self.reason = reason
            if reason is not None and self._currents_on:
                with self._blk:
                    if self._currents_on:
                        try:
                            self._zero_locked(reason)
                        except Exception as exc:  # the rig link itself failed
                            self.status = f"rig fault: {exc}"
            time.sleep(self.cfg.poll_s)

    # ------------------------------------------------------------------------ sessions
    def _open(self, robot_id: int) -> None:
        s = self.factory(int(robot_id))
        s.backend.reset(s.reset_pose) if s.kind == "twin" else s.backend.reset()
        self._robot = int(robot_id)
        self.status = "twin" if s.kind == "twin" else "rig connected"
        record = None
        if self.record_dir is not None:
            k = self._n_sessions
            record = self.record_dir if k == 0 else Path(f"{self.record_dir}-{k}")
        meta = {
            "teleop": {
                "force_source": "colour tracker",
                "threshold_uN": self.state.threshold_uN,
                "commands_csv": "commands.csv: t_s, applied dish-frame force request (uN)",
            }
        }
        self.current = ConsoleLoop(
            s,
            self.operator,
            self._safety,
            self._on_command,
            self._blk,
            self.view_px,
            record,
            meta,
        )
        self._apply_limiter()
        self.operator.bounds_m = _pull_bounds(s.robot, s.rig.camera)
        self._tracking_ok = False
        self._n_sessions += 1
        self.generation += 1
        self._t_open = time.monotonic()
        self._sim_elapsed = 0.0

    def _close(self) -> None:
        cur, self.current = self.current, None
        if cur is not None:
            cur.close()

    def _safety(self, obs) -> str | None:
        """The loop's gate: the watchdog's question with this frame's tracking state."""
        self._tracking_ok = bool(obs.robot_ok)
        if self._tripped is not None:
            return "rig safety trip"
        return self.zero_reason()

    def rearm(self) -> None:
        """Rig: clear a safety trip and re-arm the board (the driver's 'reset'). Done by the
        loop thread."""
        self._rearm = True

    def _apply_limiter(self) -> None:
        from ufsmm_sim.control.limiter import ForceLimiter

        s = self.state
        lim = ForceLimiter.assist(s.threshold_uN * 1e-6, s.threshold_axis) if s.assist_on else None
        if self.current is not None:
            self.current.set_limiter(lim)

    def settings_changed(self) -> None:
        """The threshold, its axis or the assistance switch changed (any thread)."""
        self._settings_dirty = True

    # ---------------------------------------------------------------------------- loop
    def _loop(self) -> None:
        try:
            self._run_loop()
        except BaseException as exc:  # surfaced by start() / the page status
            self.error = exc
            self.status = f"stopped: {exc}"
            log.exception("teleop loop failed")
            try:
                self.zero_now("loop error")
            except Exception:
                pass
            self.ready.set()
        finally:
            # here, also after an error: the renderer's GL context is current in this thread,
            # and EGL refuses to make it current in another (EGL_BAD_ACCESS on close)
            self._close()

    def _period(self) -> float:
        from ufsmm_sim.control.loop import camera_period_s

        rig = self.current.session.rig
        if self._fps is None:
            return camera_period_s(rig)
        ts = rig.timestep_s
        return ts * max(1, round(1.0 / self._fps / ts))

    _settings_dirty = False

    def _run_loop(self) -> None:
        period = self._period()
        t_next = time.monotonic()
        t_prev = None
        rate_win: list[tuple[float, float]] = []  # (wall, simulated elapsed) over ~1 s
        while not self._stop_evt.is_set():
            t_iter = time.monotonic()
            if self._pending_robot is not None:
                rid, self._pending_robot = self._pending_robot, None
                self.operator.set_request(Request())
                self._close()
                self._open(rid)
                period = self._period()
                t_next = time.monotonic()
                rate_win.clear()
            cur = self.current
            if self._recentre:
                self._recentre = False
                self._do_recentre(cur)
            if self._rearm:
                self._rearm = False
                with self._blk:
                    cur.session.backend.reset()
                self._tripped = None
                self.status = "rig connected"
            if self._settings_dirty:
                self._settings_dirty = False
                self._apply_limiter()
            dt = self._step_for(period, t_iter) if cur.session.kind == "twin" else period
            cur.loop.period_s = dt
            try:
                rec = cur.loop.tick()
            except SafetyError as exc:  # the rig's own safety tripped: coils are zero
                self._tripped = str(exc)
                self.status = f"rig safety trip: {exc}"
                self._stop_evt.wait(period)
                continue
            self._sim_elapsed += dt
            self._last_frame_wall = time.monotonic()
            self._tracking_ok = bool(rec.reading.ok)
            self.hint = self._hint(rec)
            self.publish(rec)
            now = time.monotonic()
            rate_win.append((now - self._t_open, self._sim_elapsed))
            while len(rate_win) > 2 and rate_win[-1][0] - rate_win[0][0] > 1.0:
                rate_win.pop(0)
            if len(rate_win) > 1 and rate_win[-1][0] > rate_win[0][0]:
                (w0, s0), (w1, s1) = rate_win[0], rate_win[-1]
                self.stats["realtime"] = (s1 - s0) / (w1 - w0)
            if t_prev is not None:
                rate = 1.0 / max(now - t_prev, 1e-6)
                f = self.stats["fps"]
                self.stats["fps"] = rate if not math.isfinite(f) else 0.9 * f + 0.1 * rate
            t_prev = now
            self.stats["loop_ms"] = (now - t_iter) * 1e3
            self.stats["frames"] += 1
            t_next += period
            if t_next < now - period:  # fell behind (slow machine): do not burst to catch up
                t_next = now
            self._stop_evt.wait(max(0.0, t_next - now))

    def _step_for(self, period: float, now: float) -> float:
        """Physics time to advance this tick: one period plus the simulated time's lag behind
        wall time (at most :data:`MAX_CATCHUP_PERIODS` periods), in whole physics steps; a
        lag beyond :data:`MAX_LAG_S` is given up."""
        ts = self.current.session.rig.timestep_s
        lag = (now - self._t_open) - self._sim_elapsed
        if lag > MAX_LAG_S:  # behind for good (startup, a stall): forgive the excess
            self._t_open += lag - MAX_LAG_S
            lag = MAX_LAG_S
        extra = min(max(lag, 0.0), MAX_CATCHUP_PERIODS * period)
        return ts * max(1, round((period + extra) / ts))

    def _do_recentre(self, cur: ConsoleLoop) -> None:
        b = cur.session.backend
        with self._blk:
            st = b.state()
            th = float(st.robot_pose[2]) if math.isfinite(st.robot_pose[2]) else 0.0
            b.reset(pose=(0.0, 0.0, th), parts={p.name: tuple(p.pose) for p in st.parts})
            self._on_command(np.zeros(b.n_coils), "recentre")
        cur.view.recentre()
        # simulated time restarts at zero on reset: keep the pacing's reference with it
        self._t_open, self._sim_elapsed = time.monotonic(), 0.0

    def _hint(self, rec) -> str:
        """What the operator can do about the state the page shows."""
        if self._tripped is not None:
            return "the rig's safety tripped (coils off): check the robot, then press 'reset'"
        if rec.phase == "lost":
            twin = self.current.session.kind == "twin"
            return "tracking lost: the robot may have left the camera view or be covered; " + (
                "press 'recentre' to bring the twin back" if twin else "bring it back into view"
            )
        return self.operator.note
