"""Feature-based micro-force tracker: the paper's baseline (FACTS, "The trackers").

SURF is non-free, so SIFT keypoints stand in for it (PITFALLS, "OpenCV 5"). Per frame:

1. **Homography.** SIFT keypoints and descriptors in a search window (the last pose's
   template footprint grown by :data:`SEARCH_MARGIN_PX`; the whole frame at start-up and
   after a loss), matched to the start-up template's keypoints on the robot's *rigid* part
   (rear plate, Ni body, rails: :attr:`ufsmm_sim.geometry.RobotShape.rigid_region_m`; the
   spring window and the probe move and are masked out), Lowe ratio test 0.8 (against the
   nearest descriptor at another place: :func:`_distinct_ratio_matches`), then a RANSAC
   (2 px) fit of the homography restricted to a similarity (``estimateAffinePartial2D``):
   the camera is orthographic, and the full 8-parameter ``findHomography`` on the ~30-60
   corner and edge keypoints of a plain silicon frame came out 2-4 % off in scale and
   perspective, i.e. pixels of error across the robot. Fewer than :data:`MIN_INLIERS`
   inliers, or a scale off by more than :data:`SCALE_TOL`, is an honest failure. The
   accepted similarity is then taken as the rigid motion it describes (scale 1,
   :func:`_rigid_part`): its fitted scale scattered by 0.1-0.6 % from frame to frame, and
   the baseline's one draw of it shifted every later reading of that start-up by up to
   0.5 px along the body-probe axis.
   A keypoint's descriptor reaches several pixels past its place, so the keypoints on the
   rails' ends and the window's corners also saw the probe, the end effector and the
   bending spring, and lost their matches as the deflection changed them (robot 2 with the
   drawn meander: the rails' front corners inliers in 8 % of the frames, 52 % with the old
   two-beam drawing; 7 % of its noisy frames lost for too few inliers). So the template's
   descriptors and those of each frame are computed with the *moving region* (the window
   inside the rigid region's cut and the end effector's sweep in front of the rails,
   :meth:`FeatureTracker._moving_region`) painted with the backlight level, in the frame
   at the pose predicted by the last frame; without a prediction (start-up, after a loss)
   the unpainted template and frame are matched first and the fit redone painted.
2. **Rectification.** ``warpPerspective`` of the frame by the homography into the
   template's robot-aligned frame (1 px = 1 sensor px; template columns = robot +x, rows =
   robot -y, robot origin at the template centre), then a dense refinement: ECC alignment
   (``findTransformECC``, Euclidean) of the rectified rigid region to the start-up
   template, and the rectification redone. The keypoint similarity alone left up to ~7 mrad
   of rotation on some frames (1 px over the 150 px between the SSD patches), and which
   frames depended chaotically on the template's sub-pixel placement.
3. **SSD template matching** (``TM_SQDIFF``) of two grey patches cut from the first
   rectified start-up frame: the *probe* patch around the end-effector (the T-bar and the
   top of the stem, which move rigidly with the probe and lie on the bare backlight) and the
   *body* patch around the rear plate and Ni body. Each minimum is refined to sub-pixel by a
   parabola through its neighbours, per axis.
4. **Deformation.** ``u = probe - body`` in the rectified frame, rows flipped to robot +y;
   the baseline ``u0`` is the mean of the first ``n_baseline`` (undeformed) frames;
   deflection ``d = u - u0``; force ``f = -K * d * pixel_size`` per axis (the sign of
   :class:`~ufsmm_sim.tracking.color.ColorTracker` and ``State.probe_force_N``).

Start-up: the first frame's robot pose (where to cut the template) is the operator's pick in
the paper; here it is taken from the colour fiducials of that one frame
(:class:`~ufsmm_sim.tracking.color.ColorTracker`'s pose, no force), which is the only use of
colour. Afterwards the tracker uses grey levels only.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.catalog import CameraConfig, Robot, load_robot
from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.pixels import px_to_world
from ufsmm_sim.tracking.color import ColorTracker
from ufsmm_sim.tracking.reading import ForceReading, failed, measured

MIN_INLIERS = 8
"""Fewest RANSAC inliers accepted for the homography."""

SEARCH_MARGIN_PX = 60
"""Search window margin around the last template footprint, pixels."""

SCALE_TOL = 0.03
"""Allowed deviation of the homography's scale from 1 (the camera is orthographic)."""

BLUR_SIGMA_PX = 1.2
"""Pre-blur before SIFT (see :func:`_smooth`); the SSD matching uses the unblurred frame."""

RATIO = 0.8
"""Lowe ratio test threshold."""

DISTINCT_PX = 2.0
"""Frame keypoints closer than this are one place in the ratio test
(:func:`_distinct_ratio_matches`)."""


def _smooth(grey: np.ndarray) -> np.ndarray:
    """Gaussian pre-blur (sigma :data:`BLUR_SIGMA_PX`) for keypoint detection: the aliased
    staircase of a rotated straight edge otherwise gives keypoints that depend on the angle,
    so template and frame shared only 6-8 of ~60-150."""
    return cv2.GaussianBlur(grey, (0, 0), BLUR_SIGMA_PX)


def _distinct_ratio_matches(knn, kp) -> list:
    """Lowe's ratio test against the nearest descriptor at another place.

    SIFT gives a keypoint per dominant orientation, so a corner is often two or three
    keypoints at one place, and the plain test compared a match with its own twin and
    dropped it. Here the second neighbour is the nearest one more than
    :data:`DISTINCT_PX` from the best one's place (``knn``: ``knnMatch(k=4)``, ``kp``: the
    frame keypoints)."""
    good = []
    for cand in knn:
        if not cand:
            continue
        best = cand[0]
        bx, by = kp[best.trainIdx].pt
        other = None
        for m in cand[1:]:
            x, y = kp[m.trainIdx].pt
            if (x - bx) ** 2 + (y - by) ** 2 > DISTINCT_PX**2:
                other = m
                break
        if other is None or best.distance < RATIO * other.distance:
            good.append(best)
    return good


def _rigid_part(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The rigid motion (rotation + translation, scale 1) nearest the similarity ``H``
    (3, 3), template -> frame px: ``H``'s rotation, and the translation that maps the
    inliers' centroid ``src`` (n, 2) onto theirs in ``dst`` (n, 2). The template is cut
    from a frame at the camera's one magnification, so scale 1 is known; the fitted
    similarity's scale scatters by ~0.1-0.5 % between frames (a few keypoints on a plain
    frame), the Euclidean ECC refinement never corrects it, and it enters the deformation
    as that fraction of the ~100-150 px between the SSD patches (up to 0.5 px)."""
    a = H[:2, :2]
    s = math.sqrt(abs(float(np.linalg.det(a))))
    rot = a / s
    t = dst.mean(axis=0) - rot @ src.mean(axis=0)
    out = np.eye(3)
    out[:2, :2], out[:2, 2] = rot, t
    return out


class FeatureTracker:
    """SIFT + homography + SSD template matching force tracker (same output as
    :class:`~ufsmm_sim.tracking.color.ColorTracker`).

    Parameters
    ----------
    robot : int or Robot
    camera_config : CameraConfig
    n_baseline : int
        Undeformed start-up frames averaged into the reference geometry.
    """

    def __init__(
        self, robot: int | Robot, camera_config: CameraConfig, n_baseline: int = 5
    ) -> None:
        self.robot = robot if isinstance(robot, Robot) else load_robot(robot)
        self.cam = camera_config
        self.n_baseline = int(n_baseline)
        self._px = camera_config.pixel_size_m
        g = self.robot.geometry
        lim = self.robot.deflection_limit_m / self._px
        self._lim = lim
        px = self._px
        # template: robot footprint + room for the probe's deflection + 12 px of backlight
        self._tw = int(math.ceil(g.width / px + 2 * lim[0] + 24)) | 1
        self._th = int(math.ceil(g.height / px + 2 * lim[1] + 24)) | 1
        self._c = np.array([(self._tw - 1) / 2, (self._th - 1) / 2])
        eff_w = float(g.end_effectors[self.robot.end_effector]["width_um"])
        # probe patch: end-effector and stem top, robot y from the rails' end to the front
        self._probe_box = self._box(
            -eff_w / 2 - 30e-6, eff_w / 2 + 30e-6, g.rails_y[1] + 20e-6, g.probe_front_y + 30e-6
        )
        # body patch: rear plate and Ni body
        (x0, x1), (y0, _y1) = g.rear_plate_x, g.rear_plate_y
        self._body_box = self._box(x0 - 20e-6, x1 + 20e-6, y0 - 20e-6, g.rails_y[0])
        self._moving = self._moving_region(g, eff_w)
        self._sift = cv2.SIFT_create()
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.reset()

    # ---------------------------------------------------------------------------- public
    def reset(self) -> None:
        """Forget the template, baseline and track."""
        self._tpl = None  # rectified grey template (float32)
        self._tpl_mask = None  # its rigid region (uint8), for the dense refinement
        # template keypoints (N, 2) and descriptors, the moving region painted out
        # ("painted", for frames painted at a predicted pose) or not ("raw", for a search
        # without one)
        self._kp_xy = {}
        self._desc = {}
        self._patches = None
        self._base_u: list[np.ndarray] = []
        self.u0: np.ndarray | None = None
        self._H = None  # last template -> full-sensor homography
        self._seed = ColorTracker(self.robot, self.cam, n_baseline=1)

    @property
    def calibrated(self) -> bool:
        return self.u0 is not None

    def update(self, frame) -> ForceReading:
        """Measure one frame (see the module docstring); never reads ``frame.truth``."""
        idx, t = frame.index, frame.t_s
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        ox, oy = frame.origin_px
        if self._tpl is None:
            seed = self._seed.update(frame)
            if not np.isfinite(seed.theta_rad):
                self._seed.reset()
                return failed(idx, t, f"start-up: robot not found ({seed.reason})")
            self._make_template(grey, seed, (ox, oy))
        H, why = self._homography(grey, (ox, oy))
        if H is None:
            self._H = None
            return failed(idx, t, why)
        self._H = H
        # template -> frame-local, for the rectification
        shift = np.array([[1, 0, -ox], [0, 1, -oy], [0, 0, 1]], float)
        grey = grey.astype(np.float32)
        rect = self._rectify(grey, shift @ H)
        if np.any(rect < 0):
            return failed(idx, t, "robot partly outside the image", **self._pose(H))
        H, rect = self._refine(grey, shift, H, rect)
        if self._patches is None:
            self._patches = {
                "probe": self._cut(rect, self._probe_box),
                "body": self._cut(rect, self._body_box),
            }
        probe = self._match(rect, "probe", self._probe_box, self._lim + 4)
        body = self._match(rect, "body", self._body_box, np.array([4.0, 4.0]))
        pose = self._pose(H)
        if probe is None or body is None:
            return failed(idx, t, "probe or body template not matched", **pose)
        d = probe - body
        u = np.array([d[0], -d[1]])  # rectified rows run along robot -y
        if self.u0 is None:
            self._base_u.append(u)
            k = len(self._base_u)
            if k >= self.n_baseline:
                self.u0 = np.mean(self._base_u, axis=0)
            return failed(idx, t, f"baseline {k}/{self.n_baseline}", **pose)
        defl = u - self.u0
        if np.any(np.abs(defl) > self._lim + 2.0):
            return failed(idx, t, "implausible deflection (beyond the hard stop)", **pose)
        return measured(idx, t, defl, self._px, self.robot.k_N_per_m, self._quality, **pose)

    # --------------------------------------------------------------------------- internals
    def _box(self, x0, x1, y0, y1) -> tuple[int, int, int, int]:
        """Robot-frame rectangle (m) -> template pixel box (c0, r0, c1, r1)."""
        c0 = int(math.floor(self._c[0] + x0 / self._px))
        c1 = int(math.ceil(self._c[0] + x1 / self._px))
        r0 = int(math.floor(self._c[1] - y1 / self._px))
        r1 = int(math.ceil(self._c[1] - y0 / self._px))
        return max(0, c0), max(0, r0), min(self._tw, c1), min(self._th, r1)

    def _moving_region(self, g, eff_w: float) -> list[np.ndarray]:
        """Template-px polygons of where the moving parts (probe, end effector, the bending
        spring) can be at any deflection: the spring window inside the rigid region's cut,
        and the end effector's sweep in front of the rails' ends."""
        from ufsmm_sim.geometry import RIGID_CUT_AHEAD_OF_LEDGE_M, RIGID_INSET_FROM_RAILS_M

        px, lim = self._px, self._lim
        xi = g.window_half_width - RIGID_INSET_FROM_RAILS_M
        y0 = g.rear_plate_y[1] + RIGID_CUT_AHEAD_OF_LEDGE_M
        y1 = g.rails_y[1] + 2 * px
        xs = eff_w / 2 + (lim[0] + 6) * px
        top = g.probe_front_y + (lim[1] + 24) * px
        out = []
        for x0, x1, ya, yb in ((-xi, xi, y0, y1), (-xs, xs, y1, top)):
            c0, r0, c1, r1 = self._box(x0, x1, ya, yb)
            out.append(np.array([[c0, r0], [c1, r0], [c1, r1], [c0, r1]], np.float32))
        return out

    def _tpl_to_img(self, x_px: float, y_px: float, theta: float) -> np.ndarray:
        """Affine homography template -> full-sensor pixel for a robot pose (origin px)."""
        c, s = math.cos(theta), math.sin(theta)
        cx, cy = self._c
        # template column axis = robot +x = image (c, -s); row axis = robot -y = image (s, c)
        return np.array(
            [
                [c, s, x_px - c * cx - s * cy],
                [-s, c, y_px + s * cx - c * cy],
                [0.0, 0.0, 1.0],
            ]
        )

    def _make_template(self, grey, seed: ForceReading, origin) -> None:
        A = self._tpl_to_img(seed.x_px, seed.y_px, seed.theta_rad)
        shift = np.array([[1, 0, -origin[0]], [0, 1, -origin[1]], [0, 0, 1]], float)
        tpl = cv2.warpPerspective(
            grey, shift @ A, (self._tw, self._th), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        )
        mask = np.zeros(tpl.shape, np.uint8)
        rigid = robot_shape(self.robot).rigid_region_m
        poly = self._c + rigid / self._px * np.array([1.0, -1.0])
        cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 255, shift=4)
        # keep the outer edges' keypoints (their support reaches into the backlight)
        mask = cv2.dilate(mask, np.ones((9, 9), np.uint8))
        self._tpl_mask = mask
        self._describe(tpl)
        self._H = A

    def _describe(self, tpl: np.ndarray) -> None:
        """Take ``tpl`` (the rectified robot, template size, uint8) as the template: its
        keypoints and descriptors on the rigid region, with the moving region painted out
        (:meth:`_painted`) and without."""
        for key, img in (("painted", self._painted(tpl, np.eye(3))), ("raw", tpl)):
            kp, desc = self._sift.detectAndCompute(_smooth(img), self._tpl_mask)
            self._kp_xy[key] = np.array([k.pt for k in kp], np.float32).reshape(-1, 2)
            self._desc[key] = desc
        self._tpl = tpl.astype(np.float32)

    def _painted(self, img: np.ndarray, H: np.ndarray) -> np.ndarray:
        """``img`` (uint8) with the moving region (:meth:`_moving_region`, mapped by the
        template -> ``img`` homography ``H``) filled with the backlight level (the median of
        ``img``'s border), so that no keypoint descriptor depends on the deflection."""
        border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
        out = img.copy()
        polys = [cv2.perspectiveTransform(p[None], H)[0] for p in self._moving]
        cv2.fillPoly(
            out, [np.round(p * 16).astype(np.int32) for p in polys], int(np.median(border)), shift=4
        )
        return out

    def _refine(self, grey, shift, H, rect):
        """Dense refinement of the keypoint similarity: ECC alignment (Euclidean) of the
        rectified frame's rigid region to the start-up template, then the rectification
        redone. The keypoint fit leaves up to ~7 mrad of rotation (SIFT points scattered
        over a plain frame), 1 px over the 150 px between the SSD patches; the grey levels
        of the whole rigid region pin it down to a fraction of that. Keeps the keypoint
        result if ECC does not converge."""
        if self._tpl_mask is None:
            return H, rect
        warp = np.eye(2, 3, dtype=np.float32)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        try:
            _, warp = cv2.findTransformECC(
                self._tpl, rect, warp, cv2.MOTION_EUCLIDEAN, crit, self._tpl_mask, 1
            )
        except cv2.error:
            return H, rect
        H2 = H @ np.vstack([warp.astype(float), [0.0, 0.0, 1.0]])
        rect2 = self._rectify(grey, shift @ H2)
        if np.any(rect2 < 0):
            return H, rect
        return H2, rect2

    def _rectify(self, grey: np.ndarray, H: np.ndarray) -> np.ndarray:
        """The template-sized, robot-aligned view of ``grey`` (float32) through the
        template -> frame homography ``H``; -1 where it falls outside the frame."""
        return cv2.warpPerspective(
            grey,
            H,
            (self._tw, self._th),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1.0,
        )

    def _homography(self, grey, origin):
        """Template -> full-sensor homography from SIFT matches, or (None, reason).

        The frame's moving region is painted out (:meth:`_painted`) where the robot's pose
        is predicted: from the last frame's, or, after a loss, from a first fit on the
        unpainted frame (whose matches near the window are fewer), refitted painted."""
        if any(d is None or len(d) < MIN_INLIERS for d in self._desc.values()):
            return None, "too few template keypoints"
        if self._H is not None:
            H, why = self._fit(grey, origin, self._H, paint=True)
            if H is not None:
                return H, why
        H0, why0 = self._fit(grey, origin, self._H, paint=False)
        if H0 is None:
            return None, why if self._H is not None else why0
        H, _ = self._fit(grey, origin, H0, paint=True)
        return (H0 if H is None else H), ""

    def _fit(self, grey, origin, H_pred, paint: bool):
        """One keypoint fit in the search window around the pose ``H_pred`` (the whole
        frame if None), the moving region painted out at ``H_pred`` if ``paint``."""
        h, w = grey.shape
        ox, oy = origin
        c0, r0, c1, r1 = 0, 0, w, h
        if H_pred is not None:
            corners = np.array(
                [[0, 0], [self._tw, 0], [self._tw, self._th], [0, self._th]], np.float32
            )
            pts = cv2.perspectiveTransform(corners[None], H_pred)[0] - (ox, oy)
            m = SEARCH_MARGIN_PX
            c0, r0 = (int(max(0, v - m)) for v in pts.min(axis=0))
            c1, r1 = int(min(w, pts[:, 0].max() + m)), int(min(h, pts[:, 1].max() + m))
            if c1 - c0 < 32 or r1 - r0 < 32:
                c0, r0, c1, r1 = 0, 0, w, h
        win = grey[r0:r1, c0:c1]
        if paint and H_pred is not None:
            to_win = np.array([[1, 0, -(c0 + ox)], [0, 1, -(r0 + oy)], [0, 0, 1]], float)
            win = self._painted(win, to_win @ H_pred)
        kp, desc = self._sift.detectAndCompute(_smooth(win), None)
        if desc is None or len(kp) < MIN_INLIERS:
            return None, f"too few keypoints in the frame ({0 if desc is None else len(kp)})"
        key = "painted" if paint and H_pred is not None else "raw"
        good = _distinct_ratio_matches(self._matcher.knnMatch(self._desc[key], desc, k=4), kp)
        if len(good) < MIN_INLIERS:
            return None, f"too few keypoint matches ({len(good)} < {MIN_INLIERS})"
        src = self._kp_xy[key][[m.queryIdx for m in good]]
        dst = np.array([kp[m.trainIdx].pt for m in good], np.float32) + (c0 + ox, r0 + oy)
        A, inl = cv2.estimateAffinePartial2D(
            src, dst, method=cv2.RANSAC, ransacReprojThreshold=2.0, maxIters=2000
        )
        n_in = int(inl.sum()) if inl is not None else 0
        H = None if A is None else np.vstack([A, [0.0, 0.0, 1.0]])
        if H is None or n_in < MIN_INLIERS:
            return None, f"too few homography inliers ({n_in} < {MIN_INLIERS})"
        a = H[:2, :2] / H[2, 2]
        sx, sy = np.linalg.norm(a[:, 0]), np.linalg.norm(a[:, 1])
        shear = abs(float(a[:, 0] @ a[:, 1])) / (sx * sy)
        persp = np.abs(H[2, :2] / H[2, 2]).max() * max(self._tw, self._th)
        if max(abs(sx - 1), abs(sy - 1)) > SCALE_TOL or shear > SCALE_TOL or persp > SCALE_TOL:
            return None, "implausible homography (not a rigid motion)"
        self._quality = float(min(1.0, n_in / (4 * MIN_INLIERS)))
        return _rigid_part(H / H[2, 2], src[inl.ravel() > 0], dst[inl.ravel() > 0]), ""

    def _pose(self, H) -> dict:
        o = H @ np.array([self._c[0], self._c[1], 1.0])
        o = o[:2] / o[2]
        # template +x (robot x) in the image is (c, -s)
        theta = math.atan2(-H[1, 0], H[0, 0])
        x_m, y_m = px_to_world(o, self.cam)
        return {
            "x_px": float(o[0]),
            "y_px": float(o[1]),
            "x_m": float(x_m),
            "y_m": float(y_m),
            "theta_rad": float(theta),
        }

    @staticmethod
    def _cut(img, box) -> np.ndarray:
        c0, r0, c1, r1 = box
        return img[r0:r1, c0:c1].copy()

    def _match(self, rect, which, box, search) -> np.ndarray | None:
        """Sub-pixel position (col, row of the patch's top-left) of a patch within
        ``search`` px of its start-up place, or None."""
        patch = self._patches[which]
        c0, r0, c1, r1 = box
        sx, sy = (int(math.ceil(v)) for v in search)
        a0, b0 = max(0, c0 - sx), max(0, r0 - sy)
        a1, b1 = min(self._tw, c1 + sx), min(self._th, r1 + sy)
        region = rect[b0:b1, a0:a1]
        if region.shape[0] < patch.shape[0] + 2 or region.shape[1] < patch.shape[1] + 2:
            return None
        ssd = cv2.matchTemplate(region, patch, cv2.TM_SQDIFF)
        _, _, (mx, my), _ = cv2.minMaxLoc(ssd)
        if not (0 < mx < ssd.shape[1] - 1 and 0 < my < ssd.shape[0] - 1):
            return None  # at the search border: moved beyond the search range

        def vertex(a, b, c):
            den = a - 2 * b + c
            return 0.0 if den <= 0 else 0.5 * (a - c) / den

        dx = vertex(ssd[my, mx - 1], ssd[my, mx], ssd[my, mx + 1])
        dy = vertex(ssd[my - 1, mx], ssd[my, mx], ssd[my + 1, mx])
        return np.array([a0 + mx + dx, b0 + my + dy])
