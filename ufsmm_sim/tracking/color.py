"""Colour-fiducial micro-force tracker (the paper's colour tracker, made sub-pixel and honest).

Per frame (one RGB -> HSV conversion, on the search window only):

1. **Search window.** The first ``n_baseline`` frames, and every frame after a loss, search
   the whole image; while tracking, an axis-aligned window of ``roi_scale`` x the robot's
   rotated footprint around the constant-velocity prediction of its pose.
2. **Fiducials.** ``inRange`` per colour class (probe and body fiducial), morphological
   opening (erode + dilate, 3 x 3), connected components; the body fiducial is the largest
   component of plausible area, the probe fiducial the largest one at a plausible distance
   from it. Each centroid is then refined to sub-pixel by a background-corrected colour
   weighting of its largest component (dilated by 2 px): every pixel's RGB is projected on
   the axis from the surrounding colour (ring around the blob) to the blob's mean colour,
   clipped to [0, 1] (so a pixel half-covered by the fiducial weighs 0.5), and the centroid is
   the weighted mean.
3. **Heading**, from evidence that contact cannot corrupt: the robot's three long straight
   outer edges (both sides of the rear plate + rails, 930 um, and the rear, 730 um), which
   nothing the probe presses or a part lying against the frame reaches into. Coarse: the
   direction of the body -> probe fiducial vector, corrected by the last deflection; then a
   search over the headings a deflection within the hard stops allows (first +/- 0.06 rad
   while tracking) for the one whose predicted outer edges, the robot pinned at the body
   fiducial, show the most dark-inside contrast (points where something touches add none at
   any heading); then a robust sub-pixel line fit on each edge whose slope is the heading
   error (:meth:`ColorTracker._edge_heading`: only profiles that start on clean background
   and cross once into the dark count, so a touching part or obstacle removes profiles
   instead of bending the line; two edges with half their profiles are needed). ~0.3 mrad; a
   constant bias cancels anyway because the undeformed geometry is recorded in this same
   frame. Quality falls with the share of profiles lost to contact.
4. **Deformation.** ``u = R(theta)^T (probe - body)`` in the robot frame (pixels, image rows
   flipped to the dish's +y); the baseline ``u0`` is the mean over the first ``n_baseline``
   frames; deflection ``d = u - u0``; force ``f = -K * d * pixel_size`` per axis (sign of
   ``State.probe_force_N``).
5. **Honest failure** (``ok=False``, NaN force, next frame searches the full image): a
   fiducial missing, much smaller (occluded) or larger (merged) than at baseline, touching
   the window or image border; the robot's outer edges not found (two of three hidden), the
   robot partly outside the image, or its rigid footprint lighter than at baseline by more
   than :data:`RIGID_MASS_TOL` (something lies on it; only the footprint's own pixels count,
   so something dark touching it from outside does not); a deflection beyond the hard stop
   plus :data:`DEFLECTION_MARGIN_PX`.

HSV ranges come from :mod:`ufsmm_sim.tracking.colours` unless given; :func:`autotune`
derives them from a start-up frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ufsmm_sim.catalog import CameraConfig, Robot, load_robot
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.pixels import px_to_world
from ufsmm_sim.tracking.colours import FIDUCIAL_HSV, SPRING_HSV, HSVBox
from ufsmm_sim.tracking.reading import ForceReading, failed, measured

PROBE_FIDUCIAL_COLOUR = "red"  # the twin's choice (ufsmm_sim.model.PROBE_FIDUCIAL)
BODY_FIDUCIAL_COLOUR = "green"

DEFLECTION_MARGIN_PX = 2.0
"""A deflection beyond the hard stop by more than this is reported as implausible."""

FIDUCIAL_MASS_RANGE = (0.8, 1.25)
"""Allowed ratio of a fiducial's weighted area to its baseline value (occlusion / merge)."""

RIGID_MASS_TOL = 0.08
"""Allowed relative drop of the rigid footprint's mean darkness from the baseline (occlusion:
a part lying on the frame); a rise is not checked (a footprint cannot get darker than
silicon, and something touching from outside is not in it)."""


def _in_boxes(hsv: np.ndarray, boxes: list[HSVBox]) -> np.ndarray:
    mask = None
    for lo, hi in boxes:
        m = cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
        mask = m if mask is None else cv2.bitwise_or(mask, m)
    return mask


def segment(rgb: np.ndarray, boxes: list[HSVBox], morph: str = "close") -> np.ndarray:
    """Binary (0/255) mask of one HSV class on an RGB image, cleaned by a 3 x 3 morphology:
    ``"close"`` (dilate then erode, the paper's order: joins a thin spring broken by noise),
    ``"open"`` (erode then dilate: drops specks) or ``"none"``."""
    mask = _in_boxes(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), boxes)
    op = {"close": cv2.MORPH_CLOSE, "open": cv2.MORPH_OPEN}.get(morph)
    if op is not None:
        mask = cv2.morphologyEx(mask, op, np.ones((3, 3), np.uint8))
    return mask


@dataclass
class _Blob:
    c: float  # column, window coordinates
    r: float
    mass: float  # weighted area, px
    at_border: bool


class ColorTracker:
    """Colour-fiducial force tracker.

    Parameters
    ----------
    robot : int or Robot
        Catalog id or robot (stiffness, geometry, spring colour).
    camera_config : CameraConfig
        Sensor size and pixel size at the sample.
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
        self.hsv = {
            "spring": SPRING_HSV[self.robot.spring_colour],
            "probe": FIDUCIAL_HSV[PROBE_FIDUCIAL_COLOUR],
            "body": FIDUCIAL_HSV[BODY_FIDUCIAL_COLOUR],
        }
        if hsv:
            self.hsv.update(hsv)
        self.n_baseline = int(n_baseline)
        self.roi_scale = float(roi_scale)
        g = self.robot.geometry
        p_um = self.cam.pixel_size_m * 1e6
        self._px = self.cam.pixel_size_m
        self._body_local = np.array(g.body_fiducial) / self._px  # robot frame, px
        self._u_nominal = (np.array(g.probe_fiducial) - np.array(g.body_fiducial)) / self._px
        self._fid_area = math.pi * (g.fiducial_diameter / 2 / self._px) ** 2
        self._fid_r = g.fiducial_diameter / 2 / self._px
        # the rigid region (frame, Ni body, rails; spring window cut out) for the border test
        self._rigid_poly = robot_shape(self.robot).rigid_region_m * 1e6 / p_um
        e = 1.5  # px of dilation
        px = self._px

        def rect(x0, x1, y0, y1):
            return np.array(
                [
                    (x0 / px - e, y0 / px - e),
                    (x1 / px + e, y0 / px - e),
                    (x1 / px + e, y1 / px + e),
                    (x0 / px - e, y1 / px + e),
                ]
            )

        (px0, px1), (py0, py1) = g.rear_plate_x, g.rear_plate_y
        ry0, ry1 = g.rails_y
        rw = g.rail_width
        ni_c = g.ni_centre
        self._rigid_rects = [
            rect(px0, px1, py0, py1),
            rect(px0, px0 + rw, ry0, ry1),
            rect(px1 - rw, px1, ry0, ry1),
            rect(
                -g.ni_width / 2,
                g.ni_width / 2,
                ni_c[1] - g.ni_height / 2,
                ni_c[1] + g.ni_height / 2,
            ),
        ]
        self._disc_r = g.probe_disc_diameter / 2 / px + 2.0
        sw = g.probe_stem_width / 2 / px + 2.0
        self._stem_poly = np.array([(-sw, 0.0), (sw, 0.0), (sw, 600e-6 / px), (-sw, 600e-6 / px)])
        self._half_extent = np.array([g.width, g.height]) / 2 / self._px
        self._core_rects = [r + np.sign(r - r.mean(axis=0)) * -2 * e for r in self._rigid_rects]
        # outer-edge samples for the heading search (robot frame, px): both sides and the
        # rear, 2 px apart, 2.5 px outside / inside the edge
        hx = g.width / 2 / px
        ey0, ey1 = g.rear_plate_y[0] / px, g.rails_y[1] / px
        ys_ = np.arange(ey0 + 4.0, ey1 - 4.0, 2.0)
        xs_ = np.arange(-hx + 4.0, hx - 4.0, 2.0)
        q = np.r_[
            np.c_[np.full_like(ys_, -hx), ys_],
            np.c_[np.full_like(ys_, hx), ys_],
            np.c_[xs_, np.full_like(xs_, ey0)],
        ]
        nrm = np.r_[
            np.tile((-1.0, 0.0), (ys_.size, 1)),
            np.tile((1.0, 0.0), (ys_.size, 1)),
            np.tile((0.0, -1.0), (xs_.size, 1)),
        ]
        self._edge_out = q + 2.5 * nrm
        self._edge_in = q - 2.5 * nrm
        self._grid_key = None
        self._grid = np.zeros(0)
        self._lim_px = self.robot.deflection_limit_m / self._px + DEFLECTION_MARGIN_PX
        self._kernel = np.ones((3, 3), np.uint8)
        self.reset()

    # ---------------------------------------------------------------------------- public
    def reset(self) -> None:
        """Forget the baseline and the track; the next frames re-record the baseline."""
        self._base_u: list[np.ndarray] = []
        self._base_mass: list[tuple[float, float, float]] = []
        self.u0: np.ndarray | None = None
        self.mass0: tuple[float, float, float] | None = None
        self._track: list[tuple[float, np.ndarray, float]] = []  # (t, origin px, theta)
        self._last_defl = np.zeros(2)
        self.last_window: tuple[int, int, int, int] | None = None

    @property
    def calibrated(self) -> bool:
        return self.u0 is not None

    def update(self, frame) -> ForceReading:
        """Measure one frame (see the module docstring); never reads ``frame.truth``."""
        rgb = frame.rgb
        h_img, w_img = rgb.shape[:2]
        ox, oy = frame.origin_px
        win = self._window(frame.t_s, ox, oy, w_img, h_img)
        c0, r0, c1, r1 = win
        self.last_window = (c0 + ox, r0 + oy, c1 - c0, r1 - r0)
        sub = rgb[r0:r1, c0:c1]
        reading = self._measure(frame, sub, c0, r0, (w_img, h_img))
        if not reading.ok and not reading.reason.startswith("baseline"):
            self._track.clear()
        return reading

    # --------------------------------------------------------------------------- internals
    def _window(self, t: float, ox: int, oy: int, w: int, h: int) -> tuple[int, int, int, int]:
        """Search window in frame-local pixels (c0, r0, c1, r1)."""
        if not self.calibrated or not self._track:
            return (0, 0, w, h)
        t1, o1, th1 = self._track[-1]
        o, th = o1, th1
        if len(self._track) >= 2:
            t0, o0, th0 = self._track[-2]
            if t1 > t0:
                k = (t - t1) / (t1 - t0)
                o = o1 + k * (o1 - o0)
                th = th1 + k * (th1 - th0)
        c, s = abs(math.cos(th)), abs(math.sin(th))
        hx, hy = self._half_extent
        bw = (hx * c + hy * s) * self.roi_scale
        bh = (hx * s + hy * c) * self.roi_scale
        cx, cy = o[0] - ox, o[1] - oy
        c0, r0 = int(max(0, cx - bw)), int(max(0, cy - bh))
        c1, r1 = int(min(w, cx + bw + 1)), int(min(h, cy + bh + 1))
        if c1 - c0 < 16 or r1 - r0 < 16:
            return (0, 0, w, h)
        return (c0, r0, c1, r1)

    def _measure(self, frame, sub, c0, r0, img_wh) -> ForceReading:
        idx, t = frame.index, frame.t_s
        ox, oy = frame.origin_px
        hsv = cv2.cvtColor(sub, cv2.COLOR_RGB2HSV)
        pred = self._predicted_fiducials(t, c0 + ox, r0 + oy)
        body = probe = None
        if pred is not None:  # tracking: look near the predicted fiducials first
            body = self._find_blob(sub, hsv, "body", None, near=pred[0])
            if body is not None:
                probe = self._find_blob(sub, hsv, "probe", body, near=pred[1])
        tracking = probe is not None
        if body is None:
            body = self._find_blob(sub, hsv, "body", None)
        if body is None:
            return failed(idx, t, "body fiducial not found")
        if probe is None:
            probe = self._find_blob(sub, hsv, "probe", body)
        if probe is None:
            return failed(idx, t, "probe fiducial not found (lost or occluded)")
        b = np.array([body.c, body.r])
        p = np.array([probe.c, probe.r])
        full = np.array([c0 + ox, r0 + oy], dtype=float)
        pose_fields = {"probe_px": tuple(p + full), "body_px": tuple(b + full)}
        if body.at_border or probe.at_border:
            return failed(idx, t, "fiducial at the search window / image border", **pose_fields)

        # heading: coarse from the fiducials (through the last deflection), then a search and
        # a robust fit on the robot's long outer edges, which nothing the probe touches reaches
        d = p - b
        phi = math.atan2(-d[1], d[0])  # dish-frame angle (rows point to -y)
        u_ref = (self.u0 if self.u0 is not None else self._u_nominal) + self._last_defl
        theta = phi - math.atan2(u_ref[1], u_ref[0])
        theta_e, edge_q = self._heading(hsv, b, phi, theta, tracking and self.u0 is not None)
        if theta_e is not None:
            theta = theta_e
        inside = self._inside(b, theta, c0, r0, img_wh)
        if theta_e is None and inside:
            return failed(idx, t, "robot outline not found (occluded or in contact)", **pose_fields)
        ct, st = math.cos(theta), math.sin(theta)
        # robot-frame vector (px) from the image vector: dish = (dc, -dr)
        u = np.array([d[0] * ct - d[1] * st, -d[0] * st - d[1] * ct])
        origin = b - self._rot_img(self._body_local, ct, st)
        origin_full = origin + full
        xy_m = self._to_world(origin_full)
        pose_fields.update(
            x_px=float(origin_full[0]),
            y_px=float(origin_full[1]),
            x_m=float(xy_m[0]),
            y_m=float(xy_m[1]),
            theta_rad=float(math.remainder(theta, 2 * math.pi)),
        )
        if not inside:
            return failed(idx, t, "robot partly outside the image", **pose_fields)

        rigid_mass = self._rigid_fill(hsv, origin, ct, st, b, p)
        masses = (body.mass, probe.mass, rigid_mass)
        if self.u0 is None:
            self._base_u.append(u)
            self._base_mass.append(masses)
            self._push_track(t, origin_full, theta)
            k = len(self._base_u)
            if k >= self.n_baseline:
                self.u0 = np.mean(self._base_u, axis=0)
                self.mass0 = tuple(np.mean(self._base_mass, axis=0))
            return failed(idx, t, f"baseline {k}/{self.n_baseline}", **pose_fields)

        q_terms = []
        lo, hi = FIDUCIAL_MASS_RANGE
        for name, m, m0 in (
            ("body", masses[0], self.mass0[0]),
            ("probe", masses[1], self.mass0[1]),
        ):
            ratio = m / m0
            if ratio < lo:
                return failed(
                    idx, t, f"{name} fiducial occluded (area x{ratio:.2f})", **pose_fields
                )
            if ratio > hi:
                return failed(idx, t, f"{name} fiducial merged (area x{ratio:.2f})", **pose_fields)
            q_terms.append(1 - abs(math.log(ratio)) / math.log(hi))
        # only the robot's own footprint counts: something dark touching it from outside
        # cannot change this; something lying on it (lighter than the silicon) lowers it
        rel = rigid_mass / self.mass0[2] - 1 if self.mass0[2] > 0 else -1.0
        if rel < -RIGID_MASS_TOL:
            return failed(
                idx,
                t,
                f"robot silhouette occluded ({rel:+.1%} of its dark area)",
                **pose_fields,
            )
        q_terms.append(1 - min(abs(rel), RIGID_MASS_TOL) / RIGID_MASS_TOL)
        q_terms.append(edge_q)
        defl = u - self.u0
        if abs(defl[0]) > self._lim_px[0] or abs(defl[1]) > self._lim_px[1]:
            return failed(
                idx,
                t,
                f"implausible deflection ({defl[0]:.1f}, {defl[1]:.1f}) px beyond the hard stop",
                **pose_fields,
            )
        self._last_defl = defl
        self._push_track(t, origin_full, theta)
        quality = max(0.0, min(q_terms))
        return measured(idx, t, defl, self._px, self.robot.k_N_per_m, quality, **pose_fields)

    def _predicted_fiducials(self, t, wc, wr):
        """Predicted (body, probe) centroids in window coordinates, or None."""
        if self.u0 is None or not self._track:
            return None
        t1, o, th = self._track[-1]
        if len(self._track) >= 2:
            t0, o0, th0 = self._track[-2]
            if t1 > t0:
                k = (t - t1) / (t1 - t0)
                o, th = o + k * (o - o0), th + k * (th - th0)
        ct, st = math.cos(th), math.sin(th)
        b = o + self._rot_img(self._body_local, ct, st) - (wc, wr)
        p = b + self._rot_img(self.u0 + self._last_defl, ct, st)
        return b, p

    def _inside(self, b, theta, c0, r0, img_wh) -> bool:
        ct, st = math.cos(theta), math.sin(theta)
        origin = b - self._rot_img(self._body_local, ct, st)
        full = np.array([origin + self._rot_img(q, ct, st) for q in self._rigid_poly]) + (c0, r0)
        return bool(
            np.all(full >= 0)
            and np.all(full[:, 0] <= img_wh[0] - 1)
            and np.all(full[:, 1] <= img_wh[1] - 1)
        )

    def _push_track(self, t, origin, theta) -> None:
        if self._track:
            theta = self._track[-1][2] + math.remainder(theta - self._track[-1][2], 2 * math.pi)
        self._track.append((t, origin, theta))
        del self._track[:-2]

    @staticmethod
    def _rot_img(v: np.ndarray, ct: float, st: float) -> np.ndarray:
        """Robot-frame vector (px) -> image vector (col, row)."""
        return np.array([v[0] * ct - v[1] * st, -(v[0] * st + v[1] * ct)])

    def _to_world(self, px: np.ndarray) -> np.ndarray:
        return px_to_world(px, self.cam)

    def _find_blob(
        self, rgb, hsv, which: str, body: _Blob | None, near=None, gate: float = 14.0
    ) -> _Blob | None:
        """Largest plausible component of class ``which`` (anywhere in the window, or within
        ``gate`` px of ``near``), refined to a weighted sub-pixel centroid."""
        if near is not None:
            H0, W0 = hsv.shape[:2]
            xa = int(max(0, near[0] - gate - self._fid_r))
            ya = int(max(0, near[1] - gate - self._fid_r))
            xb = int(min(W0, near[0] + gate + self._fid_r + 1))
            yb = int(min(H0, near[1] + gate + self._fid_r + 1))
            if xb - xa < 8 or yb - ya < 8:
                return None
            sub_body = None
            if body is not None:
                sub_body = _Blob(body.c - xa, body.r - ya, body.mass, body.at_border)
            blob = self._find_blob(rgb[ya:yb, xa:xb], hsv[ya:yb, xa:xb], which, sub_body)
            if blob is None or blob.at_border:
                return None
            return _Blob(blob.c + xa, blob.r + ya, blob.mass, False)
        mask = _in_boxes(hsv, self.hsv[which])
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return None
        areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
        ok = (areas > 0.25 * self._fid_area) & (areas < 6.0 * self._fid_area)
        if body is not None:
            dist = np.hypot(cents[1:, 0] - body.c, cents[1:, 1] - body.r)
            nominal = np.hypot(*self._u_nominal)
            ok &= np.abs(dist - nominal) < np.hypot(*self._lim_px) + 0.3 * nominal
        if not np.any(ok):
            return None
        k = int(np.argmax(np.where(ok, areas, -1))) + 1
        x, y, w, h = stats[k, :4]
        pad = 4
        H, W = mask.shape
        xa, ya = max(0, x - pad), max(0, y - pad)
        xb, yb = min(W, x + w + pad), min(H, y + h + pad)
        at_border = xa == 0 or ya == 0 or xb == W or yb == H
        lab = (labels[ya:yb, xa:xb] == k).astype(np.uint8)
        near = cv2.dilate(lab, self._kernel, iterations=2).astype(bool)
        ring = cv2.dilate(lab, self._kernel, iterations=4).astype(bool) & ~near
        patch = rgb[ya:yb, xa:xb].astype(np.float32)
        core = lab.astype(bool)
        fid_col = patch[core].mean(axis=0)
        sur_col = patch[ring].mean(axis=0) if np.any(ring) else np.zeros(3, np.float32)
        axis = fid_col - sur_col
        nrm = float(axis @ axis)
        if nrm < 100.0:
            return None
        w8 = np.clip(((patch - sur_col) @ axis) / nrm, 0.0, 1.0) * near
        mass = float(w8.sum())
        if mass <= 0:
            return None
        yy, xx = np.mgrid[ya:yb, xa:xb]
        return _Blob(
            c=float((w8 * xx).sum() / mass),
            r=float((w8 * yy).sum() / mass),
            mass=mass,
            at_border=bool(at_border),
        )

    # ------------------------------------------------------------------------ heading
    def _heading(self, hsv, b, phi, theta_c, tracking: bool):
        """Heading from the robot's outer edges: a coarse search of the headings the fiducial
        pair allows, then the robust edge fit. ``phi`` is the image angle of the body ->
        probe vector, ``theta_c`` the heading it gives with the last deflection.

        While tracking, the search first covers +/- 0.06 rad about ``theta_c`` (the
        deflection changes little between frames); otherwise, or if that fails, every
        heading that a deflection within the hard stops allows. Returns ``(theta, quality)``
        or ``(None, 0)``."""
        v = hsv[..., 2].astype(np.float32)
        grids = []
        if tracking:
            grids.append(theta_c + np.arange(-0.06, 0.0601, 0.01))
        grids.append(phi - self._angle_grid())
        for grid in grids:
            th0 = self._search_heading(v, b, grid)
            if th0 is None:
                continue
            th, q = self._edge_heading(v, b, th0)
            if th is not None:
                return th, q
        return None, 0.0

    def _angle_grid(self) -> np.ndarray:
        """Robot-frame angles (rad) of the body -> probe vector over deflections within the
        hard stops (+ margin), on a 0.01 rad grid."""
        u0 = self.u0 if self.u0 is not None else self._u_nominal
        key = (float(u0[0]), float(u0[1]))
        if self._grid_key != key:
            lx, ly = self._lim_px
            corners = np.array([(sx * lx, sy * ly) for sx in (-1, 1) for sy in (-1, 1)]) + u0
            if np.all(np.abs(u0) <= (lx, ly)):  # the box holds the origin: any angle
                lo, hi = -math.pi, math.pi
            else:
                a0 = math.atan2(u0[1], u0[0])
                rel = [math.remainder(math.atan2(c[1], c[0]) - a0, 2 * math.pi) for c in corners]
                lo, hi = a0 + min(rel) - 0.03, a0 + max(rel) + 0.03
            self._grid = np.arange(lo, hi + 1e-9, 0.01)
            self._grid_key = key
        return self._grid

    def _search_heading(self, v, b, grid) -> float | None:
        """The heading in ``grid`` whose predicted outer edges (both sides and the rear, the
        robot pinned at the body fiducial ``b``) show the most dark-inside contrast. Points
        where something dark touches the edge add no contrast at any heading, so they do not
        bias the choice."""
        ct, st = np.cos(grid)[:, None], np.sin(grid)[:, None]
        res = []
        for q in (self._edge_out, self._edge_in):
            rx, ry = q[:, 0] - self._body_local[0], q[:, 1] - self._body_local[1]
            mx = (b[0] + rx * ct - ry * st).astype(np.float32)
            my = (b[1] - (rx * st + ry * ct)).astype(np.float32)
            res.append(
                cv2.remap(
                    v, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0
                )
            )
        vo, vi = res
        valid = (vo >= 0) & (vi >= 0)
        c = np.where(valid, np.clip(vo - vi, 0.0, None), 0.0)
        score = c.mean(axis=1)
        k = int(np.argmax(score))
        # at least 40 % of the outline must show a clear edge at the best heading
        if np.mean(c[k] > 40.0) < 0.4:
            return None
        return float(grid[k])

    def _edge_heading(self, v, b, theta, passes: int = 3):
        """Refine the heading on the robot's three long straight outer edges (both sides, 930
        um, and the rear, 730 um): sub-pixel crossings of the mid level on profiles across
        each edge every pixel, then a robust line fit whose slope is the heading error.

        Contact-proof: a profile counts only if it starts on clean background (its outer 2
        px well above the mid level), crosses once into the dark and stays dark, so a part
        or an obstacle lying against an edge removes its profiles instead of bending the
        line; the line is started at the median offset, and points more than 0.75 px off are
        dropped. An edge needs half its profiles, and two edges are needed. Returns
        ``(theta, quality)`` (quality: the fraction of profiles kept) or ``(None, 0)``."""
        H, W = v.shape
        g = self.robot.geometry
        px = self._px
        hx = g.width / 2 / px
        y0, y1 = g.rear_plate_y[0] / px, g.rails_y[1] / px
        m = 3.0  # px kept clear of the corners
        ys = np.arange(y0 + m, y1 - m, 1.0)
        xs = np.arange(-hx + m, hx - m, 1.0)
        ss = np.arange(-6.0, 6.01, 0.5)
        n_out = 4  # outer samples (2 px) that must be background
        frac = 0.0
        for _ in range(passes):
            ct, st = math.cos(theta), math.sin(theta)
            ex = np.array([ct, -st])
            ey = np.array([-st, -ct])
            o = b - self._rot_img(self._body_local, ct, st)
            # (points along the edge, profile direction, sign so that s > 0 is inside)
            edges = (
                (o[None] - hx * ex + ys[:, None] * ey, ex, 1.0, ys),
                (o[None] + hx * ex + ys[:, None] * ey, ex, -1.0, ys),
                (o[None] + y0 * ey + xs[:, None] * ex, ey, 1.0, xs),
            )
            slopes, wts = [], []
            n_all = n_kept = 0
            for base, dirn, sgn, along in edges:
                n_all += along.size
                pts = base[:, None, :] + sgn * ss[None, :, None] * dirn[None, None, :]
                mx = pts[..., 0].astype(np.float32)
                my = pts[..., 1].astype(np.float32)
                inb = (
                    (mx.min(axis=1) >= 0)
                    & (my.min(axis=1) >= 0)
                    & (mx.max(axis=1) <= W - 1)
                    & (my.max(axis=1) <= H - 1)
                )
                if inb.sum() < 0.5 * along.size:
                    continue
                prof = cv2.remap(v, mx, my, cv2.INTER_LINEAR)  # (n, len(ss)), dark inside
                bg = float(np.percentile(prof[inb, :n_out], 75))
                dark = float(np.median(prof[inb, -3:]))
                if bg - dark < 40:
                    continue
                lev = (bg + dark) / 2
                below = prof < lev
                k = np.argmax(below, axis=1)  # first sample inside going inward
                after = np.arange(len(ss))[None, :] >= k[:, None]
                good = (
                    inb
                    & below.any(axis=1)
                    & (k >= n_out)
                    & np.all(prof[:, :n_out] > lev + 0.25 * (bg - dark), axis=1)
                    & np.all(below | ~after, axis=1)  # stays dark once inside
                )
                k = np.clip(k, 1, len(ss) - 1)
                r = np.arange(len(k))
                a, c = prof[r, k - 1], prof[r, k]
                fr = np.where(a != c, (a - lev) / np.where(a != c, a - c, 1), 0.5)
                sc = ss[k - 1] + fr * (ss[1] - ss[0])
                x_, y_ = along[good], sgn * sc[good]  # offset along the profile direction
                if x_.size < 0.5 * along.size:
                    continue
                keep = np.abs(y_ - np.median(y_)) < 2.0
                x_, y_ = x_[keep], y_[keep]
                coef = np.zeros(2)
                for _it in range(4):  # robust line fit: drop points > 0.75 px off
                    if x_.size < 0.5 * along.size:
                        break
                    A = np.c_[x_, np.ones_like(x_)]
                    coef, *_ = np.linalg.lstsq(A, y_, rcond=None)
                    res = y_ - A @ coef
                    keep = np.abs(res) < 0.75
                    if keep.all():
                        break
                    x_, y_ = x_[keep], y_[keep]
                if x_.size < 0.5 * along.size:
                    continue
                n_kept += x_.size
                slopes.append(coef[0] * (1.0 if dirn is ey else -1.0))
                wts.append(float(((x_ - x_.mean()) ** 2).sum()))
            if len(slopes) < 2:
                return None, 0.0
            delta = float(np.average(slopes, weights=wts))
            theta += delta
            frac = n_kept / n_all
            if abs(delta) < 1e-5:
                break
        return theta, frac

    def _rigid_fill(self, hsv, origin, ct, st, b, p) -> float:
        """Mean darkness (0 background .. 1 silicon) over the robot's rigid footprint (rear
        plate, rails, Ni body, shrunk 1.5 px so that edge aliasing does not count) at the
        measured pose, the fiducials and the probe (which a -y deflection brings over the Ni
        body) left out. Only the robot's own pixels count: something touching it from outside
        cannot change this, something lying on it lowers it."""
        H, W = hsv.shape[:2]
        sc = 16
        polys = [
            np.round((origin + np.array([self._rot_img(q, ct, st) for q in r])) * sc).astype(
                np.int32
            )
            for r in self._core_rects
        ]
        allp = np.concatenate(polys) / sc
        xa, ya = np.maximum(np.floor(allp.min(axis=0)).astype(int), 0)
        xb, yb = np.minimum(np.ceil(allp.max(axis=0)).astype(int) + 1, (W, H))
        if xb - xa < 8 or yb - ya < 8:
            return 0.0
        off = np.array([xa, ya]) * sc
        pm = np.zeros((yb - ya, xb - xa), np.uint8)
        cv2.fillPoly(pm, [q - off for q in polys], 1, shift=4)
        for c_, rad in ((b, self._fid_r + 2.0), (p, self._disc_r + 2.0)):
            cc = tuple(int(round(x)) for x in (np.asarray(c_) * sc - off))
            cv2.circle(pm, cc, int(round(rad * sc)), 0, -1, shift=4)
        stem = np.round((p + np.array([self._rot_img(q, ct, st) for q in self._stem_poly])) * sc)
        cv2.fillPoly(pm, [stem.astype(np.int32) - off], 0, shift=4)
        sel = pm.astype(bool)
        if sel.sum() < 50:
            return 0.0
        vv = hsv[ya:yb, xa:xb, 2][sel].astype(np.float32)
        ring = hsv[ya:yb, xa:xb, 2][~sel]
        bg = float(np.percentile(ring, 90)) if ring.size else 255.0
        dark = float(np.percentile(vv, 30))
        if bg - dark < 40:
            return 0.0
        return float(np.clip((bg - vv) / (bg - dark), 0.0, 1.0).mean())


def autotune(frame, robot: int | Robot, margin: tuple[int, int, int] = (6, 40, 40)) -> dict:
    """HSV ranges tuned on a start-up frame of the undeformed robot.

    Method: segment each class with the wide default ranges, keep its largest component
    (eroded by one pixel so edge pixels blended with the surroundings do not widen the
    range), and set the range to the 1st-99th percentiles of its H, S and V widened by
    ``margin`` (hue wraps: red classes are tuned on hue shifted by 90). Returns a dict for
    ``ColorTracker(hsv=...)``.
    """
    robot = robot if isinstance(robot, Robot) else load_robot(robot)
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    defaults = {
        "spring": SPRING_HSV[robot.spring_colour],
        "probe": FIDUCIAL_HSV[PROBE_FIDUCIAL_COLOUR],
        "body": FIDUCIAL_HSV[BODY_FIDUCIAL_COLOUR],
    }
    out = {}
    for name, boxes in defaults.items():
        mask = _in_boxes(hsv, boxes)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
        if n <= 1:
            out[name] = boxes
            continue
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        core = cv2.erode((labels == k).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        if core.sum() < 5:
            out[name] = boxes
            continue
        px = hsv[core].astype(int)
        hue = px[:, 0]
        wraps = np.any(hue < 20) and np.any(hue > 160)
        if wraps:
            hue = (hue + 90) % 180
        lo = np.percentile(np.c_[hue, px[:, 1:]], 1, axis=0) - margin
        hi = np.percentile(np.c_[hue, px[:, 1:]], 99, axis=0) + margin
        slo, vlo = (int(max(0, x)) for x in lo[1:])
        shi, vhi = (int(min(255, x)) for x in hi[1:])
        hlo, hhi = int(lo[0]), int(hi[0])
        if wraps:
            hlo, hhi = hlo - 90, hhi - 90
        if hlo < 0:
            out[name] = [((180 + hlo, slo, vlo), (179, shi, vhi)), ((0, slo, vlo), (hhi, shi, vhi))]
        elif hhi > 179:
            out[name] = [((hlo, slo, vlo), (179, shi, vhi)), ((0, slo, vlo), (hhi - 180, shi, vhi))]
        else:
            out[name] = [((hlo, slo, vlo), (hhi, shi, vhi))]
    return out
