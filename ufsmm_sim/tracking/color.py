"""Colour-fiducial micro-force tracker (the paper's colour tracker, made sub-pixel and honest).

Per frame, composing the modules of this package:

1. **Search window** (:mod:`~ufsmm_sim.tracking.track`). While tracking, an axis-aligned
   window of ``roi_scale`` x the robot's rotated footprint around both the last pose and
   its constant-velocity prediction (so it holds the robot whether it went on, stopped or
   reversed). Otherwise (the first ``n_baseline`` frames, and every frame after
   a loss) both fiducial classes are searched on every 4th pixel of the frame
   (:func:`~ufsmm_sim.tracking.blobs.coarse_pairs`), each (body, probe) pair at a plausible
   distance gets a window that holds the robot at any heading, and the fiducials are looked
   for near the candidates; if that finds nothing, the whole frame is searched at full
   resolution. While tracking, a fiducial not found in the window (the robot reversed or
   jumped) sends the same frame to this search.
2. **Fiducials** (:mod:`~ufsmm_sim.tracking.blobs`). HSV class components (near the
   predicted fiducials while tracking or the coarse candidates after a search, else
   anywhere in the window): the body fiducial is
   the largest component of plausible area, the probe fiducial the largest one at a
   plausible distance from it. Each is measured by linear colour unmixing against the
   colours found around it at baseline, which gives a blur-invariant mass (visible area) and
   the mid-exposure centroid, on a support widened along the motion blur expected from the
   tracked motion (camera ``exposure_s`` x image velocity).
3. **Heading** (:mod:`~ufsmm_sim.tracking.heading`), from the robot's long outer edges, which
   nothing the probe touches reaches: while tracking, a robust sub-pixel line fit per edge
   started from the predicted heading; otherwise (or if that fails) a search over headings
   around the one the fiducial vector gives with the last deflection, then the fit.
4. **Deformation.** ``u = R(theta)^T (probe - body)`` in the robot frame (pixels, image rows
   flipped to the dish's +y); the baseline ``u0`` is the mean over the first ``n_baseline``
   frames; deflection ``d = u - u0``; force ``f = -K * d * pixel_size`` per axis (sign of
   ``State.probe_force_N``).
5. **Honest failure** (:mod:`~ufsmm_sim.tracking.gates`; ``ok=False``, NaN force, the next
   frame searches the whole image): a fiducial missing, at the window or image border, or
   with a mass outside :data:`FIDUCIAL_MASS_RANGE` of its baseline (occluded or merged);
   the robot's outer edges not found, the robot partly outside the image, its rigid
   footprint (eroded by the expected blur) lighter than at baseline by more than
   :data:`RIGID_MASS_TOL` (something lies on it); a deflection beyond the hard stop plus
   :data:`DEFLECTION_MARGIN_PX`.

The robot's shapes come from :mod:`ufsmm_sim.geometry` (through
:mod:`~ufsmm_sim.tracking.layout`), the pixel <-> dish mapping from :mod:`ufsmm_sim.pixels`,
the HSV classes from :mod:`ufsmm_sim.tracking.colours` unless given; :func:`autotune` derives
them from a start-up frame. The baseline frames must show the robot at rest, undeformed and
touching nothing (as in the paper).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.catalog import CameraConfig, Robot, load_robot
from ufsmm_sim.pixels import px_to_world, px_vec_to_robot, robot_vec_to_px
from ufsmm_sim.tracking.blobs import Blob, coarse_pairs, find_fiducial
from ufsmm_sim.tracking.colours import (
    BODY_FIDUCIAL_COLOUR,
    PROBE_FIDUCIAL_COLOUR,
    tracker_classes,
)
from ufsmm_sim.tracking.gates import (
    DEFLECTION_MARGIN_PX,
    FIDUCIAL_MASS_RANGE,
    RIGID_MASS_TOL,
    deflection_gate,
    fiducial_gate,
    inside_image,
    rigid_darkness,
    rigid_gate,
)
from ufsmm_sim.tracking.heading import EdgeHeading
from ufsmm_sim.tracking.imageops import quantile
from ufsmm_sim.tracking.layout import robot_layout
from ufsmm_sim.tracking.reading import ForceReading, failed, measured
from ufsmm_sim.tracking.segment import autotune, segment
from ufsmm_sim.tracking.track import Motion, Pose, PoseTrack, clipped_window, footprint_window
from ufsmm_sim.tracking.unmix import FiducialColours, learn_fiducial_colours

__all__ = [
    "BODY_FIDUCIAL_COLOUR",
    "DEFLECTION_MARGIN_PX",
    "FIDUCIAL_MASS_RANGE",
    "PROBE_FIDUCIAL_COLOUR",
    "RIGID_MASS_TOL",
    "ColorTracker",
    "autotune",
    "segment",
]

NEAR_GATE_PX = 14.0
"""While tracking, a fiducial is looked for within this distance of its predicted place."""
COARSE_FACTOR = 4
"""Scale-down factor of the coarse whole-frame search."""
NEIGHBOURHOOD_PX = 12.0
"""Colours found this far beyond a fiducial's edge at rest are taken into its mixture: the
reach of the blur at top speed (12 mm/s x 4 ms ~ 8 px) plus defocus and margin."""
AT_BORDER = "fiducial at the search window / image border"
NOT_FOUND = ("body fiducial not found", "probe fiducial not found (lost or occluded)")


class ColorTracker:
    """Colour-fiducial force tracker (see the module docstring).

    Parameters
    ----------
    robot : int or Robot
        Catalog id or robot (stiffness, geometry, spring colour).
    camera_config : CameraConfig
        Sensor size, pixel size at the sample and exposure time (for the expected blur).
    hsv : dict, optional
        ``{"spring": [...], "probe": [...], "body": [...]}`` lists of ``(lo, hi)`` HSV boxes
        (OpenCV ranges); defaults from :mod:`ufsmm_sim.tracking.colours`.
    n_baseline : int
        Undeformed start-up frames averaged into the reference geometry.
    roi_scale : float
        Tracking window size relative to the robot's rotated footprint.
    """

    def __init__(
        self,
        robot: int | Robot,
        camera_config: CameraConfig,
        hsv: dict | None = None,
        n_baseline: int = 5,
        roi_scale: float = 2.0,
    ) -> None:
        self.robot = robot if isinstance(robot, Robot) else load_robot(robot)
        self.cam = camera_config
        self.hsv = tracker_classes(self.robot.spring_colour)
        if hsv:
            unknown = set(hsv) - set(self.hsv)
            if unknown:
                raise ValueError(f"unknown HSV classes {sorted(unknown)}; use {sorted(self.hsv)}")
            self.hsv.update(hsv)
        if int(n_baseline) < 1:
            raise ValueError(f"n_baseline must be >= 1, got {n_baseline!r}")
        if not roi_scale >= 1.0:
            raise ValueError(
                f"roi_scale must be >= 1 (the window holds the robot), got {roi_scale!r}"
            )
        self.n_baseline = int(n_baseline)
        self.roi_scale = float(roi_scale)
        self.layout = robot_layout(self.robot, self.cam)
        self._edges = EdgeHeading(self.layout)
        self._px = self.cam.pixel_size_m
        self.reset()

    # ---------------------------------------------------------------------------- public
    def reset(self) -> None:
        """Forget the baseline, the learnt colours and the track; the next frames re-record
        the baseline."""
        self._base_u: list[np.ndarray] = []
        self._base_mass: list[tuple[float, float, float]] = []
        self.u0: np.ndarray | None = None
        self.mass0: tuple[float, float, float] | None = None
        self._base_spread: list[tuple[float, float]] = []
        self._spread0: dict[str, float] | None = None  # the fiducials' spread at rest, px^2
        self._colours: dict[str, FiducialColours] | None = None
        self._bg0: float | None = None
        self._track = PoseTrack()
        self._last_defl = np.zeros(2)
        self.last_window: tuple[int, int, int, int] | None = None

    def lose_track(self) -> None:
        """Forget the track but keep the baseline: the next frame searches the whole image."""
        self._track.clear()

    @property
    def calibrated(self) -> bool:
        return self.u0 is not None

    def update(self, frame) -> ForceReading:
        """Measure one frame (see the module docstring); never reads ``frame.truth``."""
        h, w = frame.rgb.shape[:2]
        pred = self._track.predict(frame.t_s) if self.calibrated else None
        win = None
        if pred is not None:
            poses = [self._track.last, pred]
            win = footprint_window(
                poses, self.layout.half_extent, self.roi_scale, frame.origin_px, (w, h)
            )
        reading = None
        if win is not None:
            reading = self._measure(frame, win, pred)
            if reading.reason in (*NOT_FOUND, AT_BORDER):
                reading = None  # not (wholly) in the window: search this same frame
        if reading is None:
            reading = self._search(frame)
        if not reading.ok and not reading.reason.startswith("baseline"):
            self._track.clear()
        return reading

    # --------------------------------------------------------------------------- internals
    def _search(self, frame) -> ForceReading:
        """Measure without a predicted pose: a window around each coarse (body, probe)
        candidate pair (:func:`~ufsmm_sim.tracking.blobs.coarse_pairs`), the fiducials
        looked for near the candidates first; the whole frame at full resolution if no pair
        is found, or none leads to the fiducials."""
        h, w = frame.rgb.shape[:2]
        half = self.layout.reach_from_body + 2 * NEAR_GATE_PX
        for b, p in coarse_pairs(
            frame.rgb, self.hsv["body"], self.hsv["probe"], self._probe_distance(), COARSE_FACTOR
        ):
            win = clipped_window(b[0], b[1], half, half, (w, h))
            if win is None:
                continue
            at = np.array(win[:2], dtype=float)
            reading = self._measure(frame, win, None, seeds=(b - at, p - at))
            if reading.reason not in NOT_FOUND:
                return reading
        return self._measure(frame, (0, 0, w, h), None)

    def _probe_distance(self) -> tuple[float, float]:
        """Plausible distances (px) of the probe fiducial from the body fiducial."""
        lay = self.layout
        nominal = float(np.hypot(*lay.u_nominal))
        tol = float(np.hypot(*(lay.deflection_limit + DEFLECTION_MARGIN_PX))) + 0.3 * nominal
        return (nominal - tol, nominal + tol)

    def _measure(self, frame, win, pred: Pose | None, seeds=None) -> ForceReading:
        """Measure one frame in window ``win`` (frame pixels ``(c0, r0, c1, r1)``), with
        the predicted pose while tracking, or with coarse fiducial ``seeds`` (window px)."""
        idx, t = frame.index, frame.t_s
        ox, oy = frame.origin_px
        c0, r0, c1, r1 = win
        self.last_window = (c0 + ox, r0 + oy, c1 - c0, r1 - r0)
        sub = frame.rgb[r0:r1, c0:c1]
        full = np.array([c0 + ox, r0 + oy], dtype=float)
        lay = self.layout
        # grey levels of the robot's neighbourhood while tracking, else of the window; the
        # backlight fills most of either, so its level is their 75th percentile
        ctx = _Window(sub)
        box = self._robot_box(pred, full, sub.shape) if pred is not None else None
        grey, off = ctx.grey(box)
        level = quantile(grey[::2, ::2], 0.75)
        gain = level / self._bg0 if self._bg0 else 1.0
        ctx.level, ctx.gain = level, gain
        if self._colours is None:
            self._learn_colours(ctx)
            self._bg0 = level
        motion = self._track.motion() if pred is not None else None

        # fiducials: near their predicted places while tracking, else anywhere in the window
        body = probe = None
        blur_b = blur_p = None
        if pred is not None:
            b_pred = pred.to_image(lay.body_fiducial) - full
            p_pred = b_pred + robot_vec_to_px(self.u0 + self._last_defl, pred.theta)
            if motion is not None:
                exp = self.cam.exposure_s
                blur_b = motion.at(pred.origin, b_pred + full) * exp
                blur_p = motion.at(pred.origin, p_pred + full) * exp
            body = self._find(ctx, "body", near=b_pred, blur=blur_b)
            if body is not None:
                probe = self._find(ctx, "probe", near=p_pred, anchor=body, blur=blur_p)
        elif seeds is not None:
            body = self._find(ctx, "body", near=seeds[0])
            if body is not None:
                probe = self._find(ctx, "probe", near=seeds[1], anchor=body)
        tracking = pred is not None and probe is not None
        if body is None:
            body = self._find(ctx, "body", blur=blur_b)
        if body is None:
            return failed(idx, t, NOT_FOUND[0])
        if probe is None:
            probe = self._find(ctx, "probe", anchor=body, blur=blur_p)
        if probe is None:
            return failed(idx, t, NOT_FOUND[1])
        b, p = body.xy, probe.xy
        pose_fields = {"probe_px": tuple(p + full), "body_px": tuple(b + full)}
        if body.at_border or probe.at_border:
            return failed(idx, t, AT_BORDER, **pose_fields)

        # heading from the outer edges, started from the fiducials and the last deflection
        d = p - b
        phi = math.atan2(-d[1], d[0])  # dish-frame angle (rows point to -y)
        u_ref = (self.u0 if self.u0 is not None else lay.u_nominal) + self._last_defl
        theta_c = phi - math.atan2(u_ref[1], u_ref[0])
        u_grid = self.u0 if self.u0 is not None else lay.u_nominal
        theta_p = pred.theta if (pred is not None and tracking) else None
        theta_e, edge_q = self._edges.estimate(grey, b - off, phi, theta_c, u_grid, theta_p)
        if theta_e is None and box is not None:
            # the whole window (a search over every heading reaches beyond the box)
            grey, off = ctx.grey(None)
            theta_e, edge_q = self._edges.estimate(grey, b, phi, theta_c, u_grid, theta_p)
        theta = theta_c if theta_e is None else theta_e
        origin = b - robot_vec_to_px(lay.body_fiducial, theta)
        inside = inside_image(lay, origin + full - (ox, oy), theta, frame.rgb.shape[1::-1])
        if theta_e is None and inside:
            return failed(idx, t, "robot outline not found (occluded or in contact)", **pose_fields)
        u = px_vec_to_robot(d, theta)
        origin_full = origin + full
        xy_m = px_to_world(origin_full, self.cam)
        pose_fields.update(
            x_px=float(origin_full[0]),
            y_px=float(origin_full[1]),
            x_m=float(xy_m[0]),
            y_m=float(xy_m[1]),
            theta_rad=float(math.remainder(theta, 2 * math.pi)),
        )
        if not inside:
            return failed(idx, t, "robot partly outside the image", **pose_fields)

        if box is not None and not inside_image(lay, origin - off, theta, grey.shape[1::-1]):
            grey, off = ctx.grey(None)  # the footprint reaches beyond the box
        blur, turn = self._footprint_blur(motion, body, probe)
        darkness = rigid_darkness(
            grey, lay, origin - off, theta, b - off, p - off, ctx.level, blur, turn
        )
        masses = (body.mass, probe.mass, darkness)
        if self.u0 is None:
            self._base_u.append(u)
            self._base_mass.append(masses)
            self._base_spread.append((body.spread, probe.spread))
            self._track.push(t, origin_full, theta)
            k = len(self._base_u)
            if k >= self.n_baseline:
                self.u0 = np.mean(self._base_u, axis=0)
                self.mass0 = tuple(float(m) for m in np.mean(self._base_mass, axis=0))
                sp = np.mean(self._base_spread, axis=0)
                self._spread0 = {"body": float(sp[0]), "probe": float(sp[1])}
            return failed(idx, t, f"baseline {k}/{self.n_baseline}", **pose_fields)

        q_terms = [edge_q]
        for name, m, m0 in (
            ("body", masses[0], self.mass0[0]),
            ("probe", masses[1], self.mass0[1]),
        ):
            why, q = fiducial_gate(name, m, m0)
            if why:
                return failed(idx, t, why, **pose_fields)
            q_terms.append(q)
        why, q = rigid_gate(darkness, self.mass0[2])
        if why:
            return failed(idx, t, why, **pose_fields)
        q_terms.append(q)
        defl = u - self.u0
        why = deflection_gate(defl, lay.deflection_limit)
        if why:
            return failed(idx, t, why, **pose_fields)
        self._last_defl = defl
        self._track.push(t, origin_full, theta)
        quality = max(0.0, min(q_terms))
        return measured(idx, t, defl, self._px, self.robot.k_N_per_m, quality, **pose_fields)

    def _robot_box(self, pred: Pose, full: np.ndarray, shape) -> tuple[int, int, int, int]:
        """Window-pixel box ``(c0, r0, c1, r1)`` holding the robot's footprint at the
        predicted pose, widened by what the heading search and fit sample around it (a
        +/- 0.06 rad turn about the body fiducial, 6 px profiles) and the prediction gate."""
        hx, hy = self.layout.half_extent
        corners = np.array([(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)])
        pts = pred.to_image(corners) - full
        margin = NEAR_GATE_PX + 0.06 * self.layout.reach_from_body + 8.0
        lo = np.floor(pts.min(axis=0) - margin).astype(int)
        hi = np.ceil(pts.max(axis=0) + margin).astype(int) + 1
        h, w = shape[:2]
        return (max(0, lo[0]), max(0, lo[1]), min(w, hi[0]), min(h, hi[1]))

    def _footprint_blur(self, motion: Motion | None, body: Blob, probe: Blob):
        """Expected blur over the rigid footprint: ``(translation vector px, turn px)``.

        From the tracked motion (exposure x origin velocity; the turn as |omega| x the
        footprint's reach), or, where a fiducial shows more, from its moments beyond its
        moments at rest (the longer of the two fiducials'); without a track, from the
        fiducials' moments alone; during the baseline none (the robot is at rest)."""
        if self._spread0 is None:
            return None, 0.0
        seen = max(
            (body.blur(self._spread0["body"]), probe.blur(self._spread0["probe"])),
            key=lambda v: float(np.hypot(*v)),
        )
        if motion is None:
            return seen, 0.0
        exp = self.cam.exposure_s
        blur = motion.velocity * exp
        turn = abs(motion.omega) * float(np.hypot(*self.layout.half_extent)) * exp
        if np.hypot(*seen) > np.hypot(*blur) + 1.0:
            blur = seen
        return blur, turn

    def _find(
        self,
        ctx: _Window,
        which: str,
        near: np.ndarray | None = None,
        anchor: Blob | None = None,
        blur: np.ndarray | None = None,
    ) -> Blob | None:
        """Fiducial ``which`` in the window (:func:`~ufsmm_sim.tracking.blobs.find_fiducial`):
        within :data:`NEAR_GATE_PX` of ``near``, or anywhere; the probe at a plausible
        distance from the body blob ``anchor``."""
        if self._colours is None:
            return None
        area = self.layout.fiducial_area
        return find_fiducial(
            ctx.rgb,
            self.hsv[which],
            self._colours[which],
            (0.25 * area, 6.0 * area),
            hsv=ctx.hsv if near is None else None,
            near=near,
            gate=NEAR_GATE_PX + self.layout.fiducial_radius,
            anchor=None if anchor is None else anchor.xy,
            dist_range=self._probe_distance() if anchor is not None else None,
            gain=ctx.gain,
            blur=blur,
            still_spread=None if self._spread0 is None else self._spread0[which],
        )

    def _learn_colours(self, ctx: _Window) -> None:
        """Learn the fiducials' colour mixtures on the first baseline frame (at rest)."""
        area = self.layout.fiducial_area
        self._colours = learn_fiducial_colours(
            ctx.rgb,
            ctx.grey()[0],
            ctx.hsv,
            self.hsv,
            (0.25 * area, 6.0 * area),
            NEIGHBOURHOOD_PX,
            self.layout.fiducial_rims,
        )


class _Window:
    """One frame's search window: its RGB, background level and illumination gain (set by
    the tracker), and its grey levels and HSV, computed on first use."""

    def __init__(self, rgb: np.ndarray) -> None:
        self.rgb = rgb
        self.level = 255.0  # background grey level
        self.gain = 1.0  # illumination relative to the baseline
        self._hsv: np.ndarray | None = None
        self._grey: np.ndarray | None = None

    @property
    def hsv(self) -> np.ndarray:
        if self._hsv is None:
            self._hsv = cv2.cvtColor(self.rgb, cv2.COLOR_RGB2HSV)
        return self._hsv

    def grey(self, box=None) -> tuple[np.ndarray, np.ndarray]:
        """Grey levels (uint8) of ``box = (c0, r0, c1, r1)`` (None: the whole window) and
        the box's offset (2,) in the window."""
        if box is None or self._grey is not None:
            if self._grey is None:
                self._grey = cv2.cvtColor(self.rgb, cv2.COLOR_RGB2GRAY)
            if box is None:
                return self._grey, np.zeros(2)
            c0, r0, c1, r1 = box
            return self._grey[r0:r1, c0:c1], np.array([c0, r0], dtype=float)
        c0, r0, c1, r1 = box
        return cv2.cvtColor(self.rgb[r0:r1, c0:c1], cv2.COLOR_RGB2GRAY), np.array(
            [c0, r0], dtype=float
        )
