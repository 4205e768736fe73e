"""Where the console's force readout comes from.

A force source turns each camera frame into a :class:`Reading` (force in the robot frame, µN,
and the robot pose the command allocation uses). Two sources:

- :class:`TrackerForce` wraps the colour tracker (:class:`ufsmm_sim.tracking.color.ColorTracker`):
  frames in, force out, never ground truth. This is what the console shows on the twin and the
  rig.
- :class:`TruthForce` reads the twin's ground-truth spring force travelling beside the frame.
  It exists for when no tracker is available and is always labelled "truth (no tracker)" on the
  page: it is not a measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

NAN = math.nan


@dataclass(frozen=True)
class Reading:
    """One force readout (fields named as :class:`ufsmm_sim.session.SessionWriter` reads them).

    Attributes
    ----------
    ok : bool
        The source has a valid reading (tracking ok).
    fx_uN, fy_uN : float
        Force in the robot frame, µN; ``fy > 0`` when the probe front pushes something.
    dx_um, dy_um : float
        Spring deflection, robot frame, µm (NaN if unknown).
    x_px, y_px : float
        Robot position in full-sensor pixels (col, row).
    theta_rad : float
        Robot heading (see :class:`ufsmm_sim.backend.State`).
    pose_m : (float, float, float)
        ``(x_m, y_m, theta_rad)`` in the dish frame, the pose the current allocation uses.
    source : str
        Label shown on the page.
    """

    ok: bool
    fx_uN: float = NAN
    fy_uN: float = NAN
    dx_um: float = NAN
    dy_um: float = NAN
    x_px: float = NAN
    y_px: float = NAN
    theta_rad: float = NAN
    pose_m: tuple[float, float, float] = (NAN, NAN, NAN)
    source: str = ""


LOST = Reading(ok=False, source="none")


class ForceSource(Protocol):
    label: str

    def update(self, frame) -> Reading:
        """Reading for one frame."""


class TruthForce:
    """The twin's ground-truth spring force (no tracker), labelled as such."""

    label = "truth (no tracker)"

    def __init__(self, camera_config) -> None:
        self.cam = camera_config

    def update(self, frame) -> Reading:
        t = frame.truth
        if t is None:
            return Reading(ok=False, source=self.label)
        fx, fy = (v * 1e6 for v in t["probe_force_N"])
        dx, dy = (v * 1e6 for v in t["deflection_m"])
        col, row = t["robot_px"]
        x, y, th = t["robot_pose_m"]
        return Reading(
            ok=True,
            fx_uN=fx,
            fy_uN=fy,
            dx_um=dx,
            dy_um=dy,
            x_px=col,
            y_px=row,
            theta_rad=th,
            pose_m=(x, y, th),
            source=self.label,
        )


class TrackerForce:
    """Adapter around a tracker with ``update(frame) -> reading`` (``ok, fx_uN, fy_uN, x_px,
    y_px, theta_rad``; optional ``dx_um, dy_um``). Pixel positions are full-sensor pixels, so
    ROI frames (``frame.origin_px``) map to the dish frame with
    :func:`ufsmm_sim.camera.px_to_world`."""

    label = "colour tracker"

    def __init__(self, tracker, camera_config) -> None:
        self.tracker = tracker
        self.cam = camera_config

    @classmethod
    def colour(cls, robot, camera_config) -> TrackerForce:
        """The colour tracker for ``robot``; ImportError if it is not installed."""
        from ufsmm_sim.tracking.color import ColorTracker

        return cls(ColorTracker(robot, camera_config), camera_config)

    def update(self, frame) -> Reading:
        from ufsmm_sim.camera import px_to_world

        r = self.tracker.update(frame)
        ok = bool(getattr(r, "ok", False))
        vals = {k: float(getattr(r, k, NAN)) for k in ("fx_uN", "fy_uN", "x_px", "y_px")}
        th = float(getattr(r, "theta_rad", NAN))
        ok = ok and all(math.isfinite(v) for v in (*vals.values(), th))
        pose = (NAN, NAN, NAN)
        if ok:
            x, y = px_to_world(np.array([vals["x_px"], vals["y_px"]]), self.cam)
            pose = (float(x), float(y), th)
        return Reading(
            ok=ok,
            dx_um=float(getattr(r, "dx_um", NAN)),
            dy_um=float(getattr(r, "dy_um", NAN)),
            theta_rad=th,
            pose_m=pose,
            source=self.label,
            **vals,
        )


def default_source(robot, camera_config, prefer: str = "tracker") -> ForceSource:
    """The colour tracker when importable (``prefer="tracker"``), else the labelled truth."""
    if prefer == "tracker":
        try:
            return TrackerForce.colour(robot, camera_config)
        except ImportError:
            pass
    return TruthForce(camera_config)
