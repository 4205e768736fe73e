"""RigBackend: the :class:`ufsmm_sim.backend.Backend` interface on the real rig.

Same calls as SimBackend. Differences, by necessity:

- ``reset(pose)`` zeroes the coils, clears board faults (logged) and re-arms; ``pose`` is
  ignored (nobody can teleport the real robot).
- ``step(dt_s)`` waits ``dt_s`` of real time (deadline-based, so a loop does not drift)
  while the driver's heartbeat thread keeps the board's watchdog fed.
- ``state()`` fills ``t_s`` (host monotonic seconds since the last reset) and
  ``currents_A`` (from the board's STATUS; the legacy board: the last command) and NaN
  everywhere else.
- ``grab_frame(roi)`` reads the camera given at construction (and crops it to ``roi``).
- ``has_truth`` is False: nothing downstream may expect ground truth.

Host safety: the coils are zeroed by ``close()``, at interpreter exit (atexit), when a
command raises, on SIGINT/SIGTERM inside ``with backend.signals_zero_coils():``, and when the
:class:`~ufsmm_sim.rig.safety.Supervisor` trips (lost tracking, stale frames, workspace).
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import signal
import threading
import time
import weakref
from pathlib import Path

import numpy as np

from ufsmm_sim.backend import N_COILS, Frame, State, validate_currents
from ufsmm_sim.catalog import Rig
from ufsmm_sim.errors import ConfigError, SafetyError
from ufsmm_sim.rig.protocol import amps_to_mA
from ufsmm_sim.rig.safety import Supervisor

log = logging.getLogger(__name__)


def _load(rig) -> Rig:
    """The rig configuration (limits, camera, coils for the controller): a Rig, a rig file
    path, a mapping, or None for the default rig."""
    from ufsmm_sim.catalog import load_rig, rig_from_dict

    if isinstance(rig, Rig):
        return rig
    if isinstance(rig, dict):
        return rig_from_dict(rig, "<rig mapping>")
    return load_rig(rig)


def _nan(*shape: int) -> np.ndarray:
    return np.full(shape, np.nan)


class RigBackend:
    """The real rig behind the Backend interface.

    Parameters
    ----------
    port : str
        ``serial_for_url`` URL of the coil driver (``/dev/ttyACM0``, ``socket://...``, a pty).
    driver : {"ufsmm", "legacy"}
        ``"ufsmm"``: this project's firmware (hardware/PROTOCOL.md). ``"legacy"``: the
        original Arduino Due board (see :mod:`ufsmm_sim.rig.legacy` for its limits).
    camera : object, optional
        Anything with ``read() -> Frame`` and ``close()`` (:mod:`ufsmm_sim.rig.camera`).
    rig : Rig, path or dict, optional
        The rig configuration (default ``models/rig_default.yaml``): its coil limits (the
        limits enforced are the smaller of the rig file's and the board's HELLO), camera and
        coils (what the controller allocates with), as :attr:`rig`.
    supervisor : Supervisor, optional
        Host-side safety checks (default: a Supervisor with its default limits).
    **driver_kwargs
        Passed to :class:`~ufsmm_sim.rig.driver.CoilDriver` or
        :class:`~ufsmm_sim.rig.legacy.LegacyDriver`.
    """

    n_coils = N_COILS
    has_truth = False

    def __init__(
        self,
        port: str,
        *,
        driver: str = "ufsmm",
        camera=None,
        rig: Rig | str | Path | dict | None = None,
        supervisor: Supervisor | None = None,
        **driver_kwargs,
    ) -> None:
        self.rig: Rig = _load(rig)
        self.max_A = np.asarray(self.rig.coils.max_current_A, dtype=float).copy()
        self.total_max_A = self.rig.coils.total_max_current_A
        self.camera = camera
        self.supervisor = supervisor if supervisor is not None else Supervisor()
        self.supervisor.on_trip = self._on_trip
        self.driver_name = driver
        if driver == "ufsmm":
            from ufsmm_sim.rig.driver import CoilDriver

            self.driver = CoilDriver(port, **driver_kwargs)
        elif driver == "legacy":
            from ufsmm_sim.rig.legacy import LegacyDriver

            driver_kwargs.setdefault("fullscale_A", float(self.max_A.max()))
            self.driver = LegacyDriver(port, **driver_kwargs)
        else:
            raise ConfigError(f"unknown rig driver {driver!r}; choose 'ufsmm' or 'legacy'")
        self._closed = False
        self._t0 = time.monotonic()
        self._t_next = self._t0
        self.driver.open()
        hello = self.driver.hello
        if hello is not None:
            self.max_A = np.minimum(self.max_A, hello.coil_limit_mA / 1000.0)
            board_total = hello.total_limit_mA / 1000.0
            self.total_max_A = (
                board_total if self.total_max_A is None else min(self.total_max_A, board_total)
            )
        ref = weakref.ref(self)
        self._atexit = lambda: (b := ref()) is not None and b.close()
        atexit.register(self._atexit)
        try:
            self.reset()
        except BaseException:
            self.close()
            raise

    # ---- Backend interface ---------------------------------------------------------------
    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Zero the coils, clear board faults (logged) and arm. ``pose`` is ignored on the rig."""
        if pose is not None:
            log.debug("RigBackend.reset: pose %s ignored (cannot place the real robot)", pose)
        self._check_open()
        self.driver.arm(clear_faults=True)
        self.supervisor.reset()
        self._t0 = time.monotonic()
        self._t_next = self._t0

    def set_currents(self, currents_A) -> None:
        """Command coil currents (4,), A. ValueError if out of limits (never clamps).

        Currents go to the board as integer mA, nearest with halves away from zero
        (PROTOCOL.md, "Host-side rounding"). All-zero currents are always accepted while
        the driver is disarmed (after a trip, a board fault, a reconnect): the board is then
        at zero already, or gets there within its watchdog period, so zeroing a tripped rig
        is not an error; on a link that is gone for good it raises the LinkError.
        """
        self._check_open()
        arr = validate_currents(currents_A, self.max_A, self.total_max_A)
        if not np.any(arr) and not self.driver.armed:
            self.driver.check_link()
            return
        self.supervisor.check()
        try:
            if self.driver_name == "legacy":
                self.driver.set_currents_A(arr)
            else:
                self.driver.set_currents_mA(amps_to_mA(arr))
        except SafetyError:
            self._zero_quietly()
            raise

    def step(self, dt_s: float) -> None:
        """Wait until ``dt_s`` after the previous step's deadline (real time)."""
        self._check_open()
        if not (dt_s >= 0):
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        now = time.monotonic()
        self._t_next = max(self._t_next + dt_s, now - 0.5)  # no catch-up bursts after stalls
        while True:
            self.driver.check()
            remaining = self._t_next - time.monotonic()
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.01))

    def state(self) -> State:
        self._check_open()
        if self.driver_name == "legacy":
            currents = self.driver.commanded_A()
        else:
            st = self.driver.get_status()
            currents = np.array(st.measured_mA, dtype=float) / 1000.0
        return State(
            t_s=time.monotonic() - self._t0,
            robot_pose=_nan(3),
            robot_vel=_nan(3),
            deflection_m=_nan(2),
            probe_force_N=_nan(2),
            contact_force_N=_nan(2),
            magnetic_force_N=_nan(3),
            magnetic_torque_Nm=_nan(3),
            field_T=_nan(3),
            currents_A=currents,
        )

    def grab_frame(self, roi=None) -> Frame:
        """The camera's next frame, cropped to ``roi`` = ``(col0, row0, w, h)`` if given."""
        self._check_open()
        if self.camera is None:
            raise ConfigError("RigBackend has no camera; pass camera=... (ufsmm_sim.rig.camera)")
        frame = self.camera.read()
        self.supervisor.report_frame(frame.t_s)
        return frame if roi is None else frame.crop(roi)

    def close(self) -> None:
        """Zero the coils, disarm, release the port and camera. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self._atexit)
        try:
            self.driver.close()
        finally:
            if self.camera is not None:
                self.camera.close()

    # ---- extras ----------------------------------------------------------------------------
    def __enter__(self) -> RigBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @contextlib.contextmanager
    def signals_zero_coils(self):
        """Within this block SIGINT and SIGTERM zero the coils, close the backend and then
        raise KeyboardInterrupt / SystemExit(128 + signum). Main thread only."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("signal handlers can only be installed from the main thread")

        def handler(signum, frame):
            del frame
            log.error("signal %d: zeroing coils", signum)
            self.close()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("RigBackend is closed")

    def _zero_quietly(self) -> None:
        try:
            if self.driver_name == "legacy":
                self.driver.set_currents_A(np.zeros(4))
            elif self.driver.armed:
                self.driver.set_currents_mA((0, 0, 0, 0))
        except Exception as exc:  # noqa: BLE001 (already failing: keep the first error)
            log.warning("could not zero coils: %s", exc)

    def _on_trip(self, why: str) -> None:
        log.error("RigBackend: %s", why)
        self._zero_quietly()
        try:
            self.driver.disarm()
        except Exception as exc:  # noqa: BLE001
            log.warning("could not disarm after a safety trip: %s", exc)
