"""Part detector: SU-8 parts are dark silhouettes on the backlit dish (FACTS, Fig. 6).

Used by the autopilot, which must see parts the way the rig's camera does.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.geometry import robot_shape
from ufsmm_sim.pixels import px_to_world, world_to_px
from ufsmm_sim.scene import SceneSpec

DARK_FRACTION = 0.58
"""A pixel is a dark object where its grey is below this fraction of the frame's backlight
(:func:`dark_level`): the half level between the backlight and the SU-8 parts (~0.17 of it).
A symmetric blur leaves a straight edge's half level where the edge is, so the thresholded
footprint keeps the part's size and centroid under the camera's defocus. The twin's
backlight of 240 gives 139; a rig view as dim as Fig. 6a's (backlight ~160) gives 93, where
a fixed level for the twin would take its backlight for parts. The fixed 100 of before
(30 % of the way up from the parts) let the 1.2 px defocus erode footprints unevenly:
0.21-0.31 px centroid error on Fig. 6a's holed U- and L-parts (``tests/test_part_holes.py``),
0.004-0.12 px at the half level."""


def dark_level(grey: np.ndarray) -> int:
    """Grey level below which a pixel is a dark object in this frame:
    :data:`DARK_FRACTION` x the 95th percentile of its grey (backlight fills most of a
    frame or window; every 8th row and column is enough for the percentile).

    Parameters
    ----------
    grey : ndarray, shape (h, w), uint8

    Returns
    -------
    int
    """
    return int(round(DARK_FRACTION * float(np.percentile(grey[::8, ::8], 95))))


PROBE_MARGIN_PX = 0.5
"""Margin of the tight probe mask (placed at the tracked deflection), pixels. It cuts a strip
of this width plus the edge pixel off a part touching the probe, biasing its centroid away
from the probe: measured on a 150 um square, robots 2, 5, 7, tracked pose and deflection,
1.2-4.2 um at 0.5 px and 3.4-6.5 um at 1.0 px (``tests/test_tracking_parts.py``). The colour
tracker's pose and deflection are good to ~0.1 px at the probe, so 0.5 px keeps the probe's
own pixels out of the part (they would add a whole T-bar to it)."""


class PartDetector:
    """Dark blobs that are neither the robot nor a known fixed obstacle, matched to the
    scenario's named parts by nearest last position.

    The operator (and so the detector) knows where the parts start and where the fixed
    obstacles are; each frame it thresholds the backlit image, masks the tracked robot's
    footprint and the obstacles, and keeps the connected components whose area is within a
    factor of two of a part's, assigning parts to components within ``max_jump_m`` of their
    last position, nearest pair first (each component to one part). Parts not found keep
    their last pose, and so do parts whose component touches the edge of the frame or of
    its window (a cut blob's centroid is biased inwards).

    The robot mask is the rigid frame (rear plate to rails' end, full width, 20 um margin)
    plus the probe. Given the tracked ``deflection_m``, the probe mask is the probe's own
    outline (stem, end-effector and disc of :class:`ufsmm_sim.geometry.RobotShape`) moved by that
    deflection and dilated by :data:`PROBE_MARGIN_PX`, so a part touching the probe front
    while it is pushed keeps all but ~1 px of its side. Without it (deflection unknown) the
    probe is masked by a box at its undeflected place with a 20 um margin: a part touching a
    pushed probe then loses a strip of (20 um + |deflection|), so it is biased (measured
    12 um at zero deflection) or, pushed beyond ~30% of the y stop, lost below half its area.

    Parameters
    ----------
    scene : SceneSpec
        Part names, shapes and start poses; obstacle footprints.
    robot : Robot
    camera_config : CameraConfig
    """

    def __init__(self, scene: SceneSpec, robot, camera_config, max_jump_m: float = 250e-6) -> None:
        self.cam = camera_config
        self.robot = robot
        self.max_jump = max_jump_m
        self.parts = {p.name: np.array(p.pose, dtype=float) for p in scene.parts}
        p = camera_config.pixel_size_m
        self.area_px = {s.name: s.area_m2 / p**2 for s in scene.parts}
        self.obstacles = scene.obstacles
        self.seen = dict.fromkeys(self.parts, False)
        self._obst_mask = None
        self._probe_local = self._probe_outline()

    def _robot_polys(self, pose, deflection_m=None) -> list[np.ndarray]:
        """Full-sensor pixel polygons to mask: the frame box and the probe (tight outline at
        ``deflection_m`` when given, else the loose undeflected box)."""
        g = self.robot.geometry
        m = 20e-6
        half_w = g.width / 2 + m
        frame = np.array(
            [
                [-half_w, g.rear_plate_y[0] - m],
                [half_w, g.rear_plate_y[0] - m],
                [half_w, g.rails_y[1] + m],
                [-half_w, g.rails_y[1] + m],
            ]
        )
        if deflection_m is not None and np.all(np.isfinite(deflection_m)):
            probe = [q + np.asarray(deflection_m, float) for q in self._probe_local]
        else:
            eff_w = float(g.end_effectors[self.robot.end_effector]["width_um"]) / 2 + m
            probe = [
                np.array(
                    [
                        [-eff_w, g.rails_y[0]],
                        [eff_w, g.rails_y[0]],
                        [eff_w, g.probe_front_y + m],
                        [-eff_w, g.probe_front_y + m],
                    ]
                )
            ]
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        rot = np.array([[c, -s], [s, c]])
        return [world_to_px((poly @ rot.T) + [x, y], self.cam) for poly in (frame, *probe)]

    def _probe_outline(self) -> list[np.ndarray]:
        """Probe boxes and disc (robot frame, m, undeflected), each grown by the margin."""
        shape = robot_shape(self.robot)
        e = PROBE_MARGIN_PX * self.cam.pixel_size_m
        polys = [b.corners_xy(e) for b in shape.probe]
        t = np.linspace(0, 2 * math.pi, 48, endpoint=False)
        dx, dy, dr = shape.probe_disc
        r = (dr + e) / math.cos(math.pi / 48)  # polygon outside circle
        polys.append(np.array([dx, dy]) + r * np.stack([np.cos(t), np.sin(t)], 1))
        return polys

    def _obstacle_mask(self, shape) -> np.ndarray:
        import cv2

        if self._obst_mask is None or self._obst_mask.shape != shape:
            mask = np.zeros(shape, np.uint8)
            for o in self.obstacles:
                w, h = o.size_m[0] / 2 + 20e-6, o.size_m[1] / 2 + 20e-6
                x, y, th = o.pose
                c, s = math.cos(th), math.sin(th)
                pts = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) @ np.array(
                    [[c, s], [-s, c]]
                ) + [x, y]
                cv2.fillPoly(mask, [np.round(world_to_px(pts, self.cam)).astype(np.int32)], 255)
            self._obst_mask = mask
        return self._obst_mask

    def update(self, frame, robot_pose, deflection_m=None) -> dict[str, np.ndarray]:
        """Detect parts in ``frame`` (full sensor or ROI).

        Parameters
        ----------
        frame : Frame
        robot_pose : array_like, shape (3,)
            Tracked ``(x_m, y_m, theta_rad)`` (NaN: no part update is trusted).
        deflection_m : array_like, shape (2,), optional
            Tracked spring deflection (robot frame, m; ``ForceReading.dx_um, dy_um`` x 1e-6):
            places the tight probe mask. None or NaN: the loose mask.

        Returns
        -------
        dict
            name -> ``(x_m, y_m, theta_rad)`` (last known pose where not found).
        """
        import cv2

        if not np.all(np.isfinite(robot_pose)):
            return dict(self.parts)
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        # 255 where grey < the frame's dark level (one pass; the level is an integer)
        _, dark = cv2.threshold(grey, dark_level(grey) - 1, 255, cv2.THRESH_BINARY_INV)
        c0, r0 = frame.origin_px
        h, w = grey.shape
        for poly in self._robot_polys(robot_pose, deflection_m):
            # sub-pixel vertices (shift=4): integer rounding moves an edge by up to 0.5 px;
            # filled with 0 straight into the mask (the same pixels as a separate mask)
            pts = np.round((poly - [c0, r0]) * 16).astype(np.int32)
            cv2.fillPoly(dark, [pts], 0, shift=4)
        if self.obstacles:
            om = self._obstacle_mask((self.cam.height_px, self.cam.width_px))
            cv2.subtract(dark, om[r0 : r0 + h, c0 : c0 + w], dst=dark)  # both 0 / 255
        blobs = self._blobs(dark, c0, r0) if cv2.countNonZero(dark) else []
        # global greedy assignment, shortest (part, blob) distance first: a part iterated
        # first can no longer take a blob that is another part's own (nearer) continuation
        pairs = []
        for name, last in self.parts.items():
            want = self.area_px[name]
            for i, (area, centre, _ang) in enumerate(blobs):
                if not (0.5 * want <= area <= 2.0 * want):
                    continue
                d = float(np.hypot(*(px_to_world(centre, self.cam) - last[:2])))
                if d < self.max_jump:
                    pairs.append((d, name, i))
        taken, done = set(), set()
        for _d, name, i in sorted(pairs):
            if i in taken or name in done:
                continue
            taken.add(i)
            done.add(name)
            xy = px_to_world(blobs[i][1], self.cam)
            self.parts[name] = np.array([xy[0], xy[1], -blobs[i][2]])
            self.seen[name] = True
        return dict(self.parts)

    @staticmethod
    def _blobs(dark: np.ndarray, c0: int, r0: int) -> list[tuple[int, np.ndarray, float]]:
        """``(area_px, centre_px, angle_rad)`` of the part-sized dark components of ``dark``
        (window pixels, 255 = dark; window origin ``(c0, r0)`` on the sensor) that do not
        touch the window's edge; centres in full-sensor pixels.

        The components are labelled in the bounding box of the dark pixels only (the window
        is mostly backlight; labelling all of it was most of the detector's cost). The box
        starts on even rows and columns, so block-based labelling sees the same 2 x 2 blocks
        and numbers the components as it would in the whole window."""
        import cv2

        h, w = dark.shape
        bx, by, bw, bh = cv2.boundingRect(dark)
        bx, by = bx - bx % 2, by - by % 2
        box = dark[by : by + bh + 2, bx : bx + bw + 2]
        n, labels, stats, _ = cv2.connectedComponentsWithStats(box, connectivity=8)
        blobs = []
        for k in range(1, n):
            area = stats[k, cv2.CC_STAT_AREA]
            if area < 20:
                continue
            x0, y0 = stats[k, 0], stats[k, 1]
            X0, Y0 = x0 + bx, y0 + by  # window pixels
            if X0 == 0 or Y0 == 0 or X0 + stats[k, 2] == w or Y0 + stats[k, 3] == h:
                # cut by the window's (or the sensor's) edge: its centroid is pulled inwards
                # (square layout seed 600: a part halved by the window's edge was detected
                # 60 um from its goal, 15 um by the truth), so it does not update the part
                continue
            blob = (labels[y0 : y0 + stats[k, 3], x0 : x0 + stats[k, 2]] == k).astype(np.uint8)
            # the part's footprint: the component with its holes filled (SU-8 parts have
            # through-holes, Fig. 6a; PartSpec.holes_m), so that area and centroid are the
            # outline's; a component without holes is unchanged
            outer, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            filled = cv2.drawContours(np.zeros_like(blob), outer, -1, 1, thickness=-1) | blob
            ys, xs = np.nonzero(filled)
            area = len(xs)
            pts = np.stack([xs + X0, ys + Y0], 1).astype(np.float32)
            (cx, cy), _, ang = cv2.minAreaRect(pts)
            # float centroid of the filled footprint (sub-pixel); minAreaRect for orientation
            centre = np.array([xs.mean() + X0, ys.mean() + Y0]) + [c0, r0]
            blobs.append((area, centre, math.radians(ang)))
        return blobs
