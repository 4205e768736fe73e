"""Live shadow mode: a twin runs beside a backend (normally the rig) on the same commands
and reports the force discrepancy as the session goes.

Protocol (what a scenario runner with ``--shadow`` calls)::

    shadow = Shadow(robot, rig="rig_fitted.yaml", scene=scene, pose=initial_pose)
    shadow.start(t_s=t0)                      # optional; else the first update starts it
    for each camera frame:
        report = shadow.update(commanded_A, reading, t_s)
        # report.discrepancy_uN, report.twin_force_uN, report.alarm ...
    summary = shadow.summary()                # running RMSE, peak, alarm count
    shadow.close()

``update`` advances the twin from the previous ``t_s`` to this one under the *previous*
command (zero-order hold, as in :func:`ufsmm_sim.twin.replay.replay`), then latches
``commanded_A`` for the next interval, and compares the backend's tracked ``reading``
(``ok, fx_uN, fy_uN``; ignored when not ``ok``) with the twin's true spring force. It costs
about 3 ms of CPU per 25 ms frame (physics only, no rendering), so it keeps up in real time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.backend import validate_currents
from ufsmm_sim.errors import ConfigError


@dataclass(frozen=True)
class ShadowReport:
    """One shadow step. Forces in the robot frame, uN; ``discrepancy`` = reading - twin."""

    t_s: float
    twin_force_uN: tuple[float, float]
    reading_force_uN: tuple[float, float] | None
    discrepancy_uN: float | None
    rmse_uN: float
    alarm: bool
    twin_pose: tuple[float, float, float]


class Shadow:
    """Twin running on the commands a real backend receives.

    Parameters
    ----------
    robot : int or Robot
    rig : Rig, str, Path or None
        Twin rig (e.g. a fitted rig file).
    scene : SceneSpec, optional
    pose : (x_m, y_m, theta_rad)
        Start pose (e.g. the tracker's pose after its calibration frames).
    alarm_uN : float, optional
        Discrepancy that raises ``alarm`` (default: 3 x the robot's larger resolution).
    """

    def __init__(self, robot=3, rig=None, scene=None, pose=(0.0, 0.0, 0.0), alarm_uN=None):
        from ufsmm_sim.sim import SimBackend

        self.sim = SimBackend(robot=robot, rig=rig, scene=scene)
        self.sim.reset(pose=pose)
        self.alarm_uN = (
            float(alarm_uN)
            if alarm_uN is not None
            else 3e6 * float(max(self.sim.robot.resolution_N))
        )
        self._t: float | None = None
        self._cmd = np.zeros(4)
        self._sq = 0.0
        self._n = 0
        self._peak = 0.0
        self._alarms = 0

    def start(self, t_s: float) -> None:
        self._t = float(t_s)

    def update(self, commanded_A, reading, t_s: float) -> ShadowReport:
        """Advance to ``t_s``, compare with ``reading``, latch ``commanded_A``."""
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ConfigError(f"shadow: t_s must be finite, got {t_s}")
        sim = self.sim
        if self._t is None:
            self._t = t_s
        if t_s < self._t:
            raise ConfigError(f"shadow: time went backwards ({t_s} < {self._t})")
        dt = sim.timestep_s
        n = round((t_s - self._t) / dt)
        if n > 0:
            sim.set_currents(self._cmd)
            sim.step(n * dt)
        self._t = t_s
        st = sim.state()
        tf = st.probe_force_N * 1e6
        rf, disc = None, None
        if reading is not None and getattr(reading, "ok", False):
            rf = (float(reading.fx_uN), float(reading.fy_uN))
            disc = float(math.hypot(rf[0] - tf[0], rf[1] - tf[1]))
            self._sq += disc**2
            self._n += 1
            self._peak = max(self._peak, disc)
        alarm = disc is not None and disc > self.alarm_uN
        self._alarms += int(alarm)
        coils = sim.rig.coils
        try:
            self._cmd = validate_currents(
                commanded_A, coils.max_current_A, coils.total_max_current_A
            )
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"shadow: bad command {commanded_A!r} ({exc})") from exc
        return ShadowReport(
            t_s=t_s,
            twin_force_uN=(float(tf[0]), float(tf[1])),
            reading_force_uN=rf,
            discrepancy_uN=disc,
            rmse_uN=self.rmse_uN,
            alarm=alarm,
            twin_pose=tuple(float(v) for v in st.robot_pose),
        )

    @property
    def rmse_uN(self) -> float:
        return math.sqrt(self._sq / self._n) if self._n else math.nan

    def summary(self) -> dict:
        return {
            "frames_compared": self._n,
            "rmse_uN": self.rmse_uN,
            "peak_discrepancy_uN": self._peak,
            "alarms": self._alarms,
            "alarm_uN": self.alarm_uN,
        }

    def close(self) -> None:
        self.sim.close()
