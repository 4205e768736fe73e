"""The closed loop, written once: sense -> decide -> limit -> actuate -> step.

::

    Backend (twin | rig) --frame--> Perception (tracker + part detector) --Observation-->
    Controller.act(obs) -> ForceRequest --> ForceLimiter --> Actuator (one law) --currents-->
    Backend.set_currents / step            ClosedLoop.tick() -> Record -> sinks

The scenario runner, the teleoperation console and the Gymnasium envs all configure one
:class:`ClosedLoop`; none keeps its own copy of the loop. Per camera frame :meth:`ClosedLoop.tick`

1. grabs a frame (the full sensor or the window its :class:`~ufsmm_sim.control.view.View`
   chooses) and runs the perception on it: the tracked robot pose and spring force and the
   detected parts, never ground truth;
2. during the first ``baseline_frames`` (the tracker records the undeformed spring) and while
   tracking is lost, holds the coils at zero; else asks the controller for a
   :class:`~ufsmm_sim.control.controller.ForceRequest`;
3. passes the request through the limiter (force guiding, when configured) and the actuation
   law at the *tracked* pose, asks the optional ``safety`` gate (the console's watchdog) and
   commands the backend;
4. hands one :class:`Record` to every sink (log.csv, video, session, shadow twin, console
   stream, scoring) and advances the backend by one camera period, unless the controller is
   done.

Ground truth travels beside, in ``Record.state`` (the backend's :meth:`state`, which only the
twin fills): sinks that score or compare may read it; nothing in the loop's decision does.
The stages are public (:meth:`sense`, :meth:`actuate`, :meth:`advance`) so that an env can put
an agent's action between them.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ufsmm_sim.backend import Frame, State
from ufsmm_sim.control.controller import Controller, ForceRequest, Observation

BASELINE_FRAMES = 5
"""Frames of the undeformed robot at the start (the paper's ``CALIBRATIONFRAMENUM``)."""


class Sink(Protocol):
    """Consumes the loop's records (a file, a stream, a score)."""

    def write(self, record: Record) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Sensed:
    """What one frame gave: the frame (and whether it is the full sensor), the tracker's
    reading, detected parts, the controller's observation and the backend's state then."""

    frame: Frame | None
    full_frame: bool
    reading: object
    parts: dict[str, np.ndarray]
    observation: Observation
    state: State


@dataclass(frozen=True)
class Record:
    """One frame of the loop, for sinks.

    Attributes
    ----------
    index : int
        Frame number from the loop's start.
    t_s : float
        Frame time, s.
    frame : Frame or None
        The frame grabbed (None when the perception needs none).
    full_frame : bool
        Whether ``frame`` is the full sensor (else a window).
    reading : ForceReading
        The tracker's reading.
    parts : dict
        Detected part poses, name -> (x_m, y_m, theta_rad).
    phase : str
        What the loop or the controller was doing (``baseline``, ``lost``, the controller's
        :meth:`describe`, or the safety gate's reason).
    request : ForceRequest
        The controller's request (zero during baseline / lost).
    applied : ForceRequest
        The request after the limiter, and zero when the gate held the coils.
    currents_A : ndarray, shape (n_coils,)
        Currents commanded.
    held : str or None
        Why the coils were held at zero, or None.
    state : State
        The backend's state at the frame (ground truth in the twin only; see
        ``backend.has_truth``).
    done : bool
        The controller had finished after this frame (the loop did not step).
    """

    index: int
    t_s: float
    frame: Frame | None
    full_frame: bool
    reading: object
    parts: dict[str, np.ndarray]
    phase: str
    request: ForceRequest
    applied: ForceRequest
    currents_A: np.ndarray
    held: str | None
    state: State
    done: bool = False


@dataclass
class ExternalCommands:
    """A controller whose request is set from outside (a Gymnasium agent's action, a test):
    :meth:`act` returns the last :attr:`request`."""

    request: ForceRequest = field(default_factory=ForceRequest.zero)
    label: str = "external"
    done: bool = False
    log: list[str] = field(default_factory=list)

    def act(self, obs: Observation) -> ForceRequest:
        return self.request

    def describe(self) -> str:
        return self.label


def camera_period_s(rig) -> float:
    """The loop period: the camera's frame period as a whole number of physics steps."""
    ts = rig.timestep_s
    return ts * max(1, round(1.0 / rig.camera.fps / ts))


class ClosedLoop:
    """Sense -> decide -> limit -> actuate -> step, one camera frame per :meth:`tick`.

    Parameters
    ----------
    backend : Backend
        The twin or the rig.
    perception : Perception
        Frames in, ``(reading, parts)`` out (:mod:`ufsmm_sim.control.perception`).
    controller : Controller
    actuator : Actuator
        The actuation law, configured for this use.
    limiter : ForceLimiter, optional
        Force guiding on the tracked force (None: no limiting).
    period_s : float, optional
        Time advanced per tick (default: :func:`camera_period_s` of ``backend.rig``).
    baseline_frames : int
        Frames with the coils at zero at the start (tracker baseline).
    view : View, optional
        Chooses the sensor window per frame (default: full frames).
    sinks : sequence of Sink
        Receive every record, in order; closed by :meth:`close`.
    safety : callable, optional
        ``safety(obs) -> reason or None``, asked with this frame's observation just before
        the coils are commanded; a reason holds them at zero (the console's watchdog).
    lock : context manager, optional
        Held around every coil command with its safety decision (the console's watchdog
        thread zeroes the coils from another thread under the same lock, so the loop cannot
        put currents back on after a trip). Sensing and stepping do not take it: a zeroing
        from the watchdog never waits for a render or a physics step.
    on_command : callable, optional
        ``on_command(currents, held)``, called under ``lock`` right after every command.
    """

    def __init__(
        self,
        backend,
        perception,
        controller: Controller,
        actuator,
        *,
        limiter=None,
        period_s: float | None = None,
        baseline_frames: int = BASELINE_FRAMES,
        view=None,
        sinks: Sequence[Sink] = (),
        safety: Callable[[Observation], str | None] | None = None,
        lock=None,
        on_command: Callable[[np.ndarray, str | None], None] | None = None,
    ) -> None:
        self.backend = backend
        self.perception = perception
        self.controller = controller
        self.actuator = actuator
        self.limiter = limiter
        self.period_s = camera_period_s(backend.rig) if period_s is None else float(period_s)
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be finite and > 0, got {period_s!r}")
        self.baseline_frames = int(baseline_frames)
        self.view = view
        self.sinks = list(sinks)
        self.safety = safety
        self.lock = lock if lock is not None else contextlib.nullcontext()
        self.on_command = on_command
        self.index = 0
        self.last: Record | None = None
        self.perception_s = 0.0
        """Wall time spent in the perception (tracker + part detector), s."""

    # ------------------------------------------------------------------------------ stages
    def sense(self) -> Sensed:
        """Grab a frame (if the perception needs one) and perceive it."""
        frame, roi = None, None
        if getattr(self.perception, "needs_frames", True):
            roi = None if self.view is None else self.view.roi(self.index)
            frame = self.backend.grab_frame(roi)
        state = self.backend.state()
        t0 = time.perf_counter()
        reading, parts = self.perception.update(frame)
        self.perception_s += time.perf_counter() - t0
        if self.view is not None:
            self.view.update(reading)
        obs = Observation(
            t_s=float(frame.t_s if frame is not None else state.t_s),
            robot_ok=bool(reading.ok),
            robot_pose=np.array([reading.x_m, reading.y_m, reading.theta_rad]),
            force_N=np.array([reading.fx_uN, reading.fy_uN]) * 1e-6,
            parts=parts,
        )
        return Sensed(frame, frame is not None and roi is None, reading, parts, obs, state)

    def actuate(
        self, request: ForceRequest, obs: Observation
    ) -> tuple[ForceRequest, np.ndarray, str | None]:
        """Limit ``request`` on the tracked force, allocate currents at the tracked pose,
        consult the safety gate and command the backend. Returns the applied request, the
        currents and the reason the coils were held at zero (or None)."""
        applied = request
        if self.limiter is not None and not request.is_zero:
            applied = self.limiter.apply(request, float(obs.robot_pose[2]), obs.force_N)
        currents = self.actuator.currents(obs.robot_pose, applied)
        with self.lock:
            held = self.safety(obs) if self.safety is not None else None
            if held is not None:
                currents = np.zeros(self.backend.n_coils)
                applied = ForceRequest.zero(applied.heading_rad)
            self._command(currents, held)
        return applied, currents, held

    def _command(self, currents: np.ndarray, held: str | None) -> None:
        """Command the backend (caller holds the lock) and tell ``on_command``."""
        self.backend.set_currents(currents)
        if self.on_command is not None:
            self.on_command(currents, held)

    def advance(self) -> None:
        """Advance the backend by one period (physics in the twin, real time on the rig)."""
        self.backend.step(self.period_s)

    # -------------------------------------------------------------------------------- tick
    def tick(self) -> Record:
        """One frame: sense, decide, limit, actuate, record, step (unless done)."""
        s = self.sense()
        i = self.index
        zero = ForceRequest.zero()
        if i < self.baseline_frames or not s.reading.ok:
            # the tracker's first frames record the undeformed spring; without a lock the
            # robot is not pulled blind
            phase = "baseline" if i < self.baseline_frames else "lost"
            request, applied, held = zero, zero, phase
            with self.lock:
                currents = np.zeros(self.backend.n_coils)
                self._command(currents, held)
        else:
            request = self.controller.act(s.observation)
            applied, currents, held = self.actuate(request, s.observation)
            phase = held if held is not None else self.controller.describe()
        done = bool(self.controller.done) and i >= self.baseline_frames
        rec = Record(
            index=i,
            t_s=s.observation.t_s,
            frame=s.frame,
            full_frame=s.full_frame,
            reading=s.reading,
            parts=s.parts,
            phase=phase,
            request=request,
            applied=applied,
            currents_A=np.asarray(currents, dtype=float),
            held=held,
            state=s.state,
            done=done,
        )
        for sink in self.sinks:
            sink.write(rec)
        self.last = rec
        self.index += 1
        if not done:
            self.advance()
        return rec

    def run(self, max_frames: int, progress: Callable[[Record], None] | None = None) -> Record:
        """Tick until the controller is done or ``max_frames`` frames; returns the last record."""
        rec = self.last
        for _ in range(int(max_frames)):
            rec = self.tick()
            if progress is not None:
                progress(rec)
            if rec.done:
                break
        return rec

    def zero(self) -> None:
        """Command zero currents (under the lock)."""
        with self.lock:
            self.backend.set_currents(np.zeros(self.backend.n_coils))

    def close_sinks(self) -> None:
        """Close every sink (each even if another fails; the first failure is raised)."""
        errors = []
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def close(self) -> None:
        """Zero the coils and close the sinks (the sinks are closed even if zeroing fails:
        the link itself may be gone)."""
        try:
            self.zero()
        finally:
            self.close_sinks()
