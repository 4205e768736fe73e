"""Scripted commands: replay requested forces from a file (e.g. a recorded console session)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.control.controller import ForceRequest, Observation, heading_of, wrap


@dataclass
class ScriptedCommands:
    """Replays requested forces from a ``commands.csv`` (columns ``t_s,fx_uN,fy_uN``; dish
    frame), e.g. a recorded teleop session, with zero-order hold. The heading follows the
    force, or stays put and backs up for forces more than 100 degrees behind the robot.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Non-decreasing command times, s.
    force_N : ndarray, shape (n, 2)
        Requested forces, dish frame, N.
    """

    t_s: np.ndarray
    force_N: np.ndarray
    done: bool = False
    log: list = field(default_factory=list)

    @classmethod
    def from_csv(cls, path) -> ScriptedCommands:
        import csv

        from ufsmm_sim.errors import ConfigError

        try:
            with open(path, newline="") as fh:
                rows = list(csv.DictReader(fh))
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the commands file ({exc.strerror})") from exc
        if not rows or not {"t_s", "fx_uN", "fy_uN"} <= set(rows[0]):
            raise ConfigError(f"{path}: needs columns t_s,fx_uN,fy_uN")
        try:
            t = np.array([float(r["t_s"]) for r in rows])
            f = np.array([[float(r["fx_uN"]), float(r["fy_uN"])] for r in rows]) * 1e-6
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{path}: non-numeric value ({exc})") from exc
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0) or not np.all(np.isfinite(f)):
            raise ConfigError(f"{path}: t_s must be finite and non-decreasing, forces finite")
        return cls(t, f)

    def describe(self) -> str:
        return "scripted" if not self.done else "done"

    def act(self, obs: Observation) -> ForceRequest:
        th = float(obs.robot_pose[2])
        i = int(np.searchsorted(self.t_s, obs.t_s, side="right")) - 1
        if obs.t_s > self.t_s[-1] + 0.5:
            self.done = True
        if i < 0 or self.done:
            return ForceRequest.zero(th)
        f = self.force_N[i]
        hd = heading_of(f) if np.hypot(*f) > 0 else th
        if abs(wrap(hd - th)) > math.radians(100):
            hd = wrap(hd + math.pi)
        return ForceRequest(np.array(f, dtype=float), hd)
