"""Part detector: SU-8 parts are dark silhouettes on the backlit dish (FACTS, Fig. 6).

Used by the autopilot, which must see parts the way the rig's camera does.
"""

from __future__ import annotations

import math

import numpy as np

from ufsmm_sim.camera import px_to_world, world_to_px
from ufsmm_sim.scene import SceneSpec

DARK_LEVEL = 100
"""Grey level below which a pixel is an opaque object (backlight ~170-200, parts ~40)."""


class PartDetector:
    """Dark blobs that are neither the robot nor a known fixed obstacle, matched to the
    scenario's named parts by nearest last position.

    The operator (and so the detector) knows where the parts start and where the fixed
    obstacles are; each frame it thresholds the backlit image, masks the tracked robot's
    footprint and the obstacles, and keeps the connected components whose area is within a
    factor of two of a part's, assigning each part the nearest component within
    ``max_jump_m`` of its last position. Parts not found keep their last pose.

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

    def _robot_polys(self, pose) -> list[np.ndarray]:
        g = self.robot.geometry
        m = 20e-6
        half_w = g.width / 2 + m
        eff_w = float(g.end_effectors[self.robot.end_effector]["width_um"]) / 2 + m
        frame = np.array(
            [
                [-half_w, g.rear_plate_y[0] - m],
                [half_w, g.rear_plate_y[0] - m],
                [half_w, g.rails_y[1] + m],
                [-half_w, g.rails_y[1] + m],
            ]
        )
        probe = np.array(
            [
                [-eff_w, g.rails_y[0]],
                [eff_w, g.rails_y[0]],
                [eff_w, g.probe_front_y + m],
                [-eff_w, g.probe_front_y + m],
            ]
        )
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        rot = np.array([[c, -s], [s, c]])
        return [world_to_px((poly @ rot.T) + [x, y], self.cam) for poly in (frame, probe)]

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

    def update(self, frame, robot_pose) -> dict[str, np.ndarray]:
        """Detect parts in ``frame`` (full sensor or ROI); ``robot_pose`` is the tracked
        pose (NaN: the robot is not masked and no part update is trusted)."""
        import cv2

        if not np.all(np.isfinite(robot_pose)):
            return dict(self.parts)
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        dark = (grey < DARK_LEVEL).astype(np.uint8) * 255
        c0, r0 = frame.origin_px
        h, w = grey.shape
        mask = np.zeros_like(dark)
        for poly in self._robot_polys(robot_pose):
            cv2.fillPoly(mask, [np.round(poly - [c0, r0]).astype(np.int32)], 255)
        om = self._obstacle_mask((self.cam.height_px, self.cam.width_px))[r0 : r0 + h, c0 : c0 + w]
        dark[(mask > 0) | (om > 0)] = 0
        n, labels, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
        blobs = []
        for k in range(1, n):
            area = stats[k, cv2.CC_STAT_AREA]
            if area < 20:
                continue
            ys, xs = np.nonzero(
                labels[
                    stats[k, 1] : stats[k, 1] + stats[k, 3], stats[k, 0] : stats[k, 0] + stats[k, 2]
                ]
                == k
            )
            pts = np.stack([xs + stats[k, 0], ys + stats[k, 1]], 1).astype(np.float32)
            (cx, cy), _, ang = cv2.minAreaRect(pts)
            # float centroid of the component (sub-pixel); minAreaRect only for orientation
            centre = cents[k] + [c0, r0]
            blobs.append((area, centre, math.radians(ang)))
        taken = set()
        for name, last in self.parts.items():
            best, best_d = None, self.max_jump
            want = self.area_px[name]
            for i, (area, centre, ang) in enumerate(blobs):
                if i in taken or not (0.5 * want <= area <= 2.0 * want):
                    continue
                xy = px_to_world(centre, self.cam)
                d = float(np.hypot(*(xy - last[:2])))
                if d < best_d:
                    best, best_d = i, d
            if best is not None:
                taken.add(best)
                xy = px_to_world(blobs[best][1], self.cam)
                self.parts[name] = np.array([xy[0], xy[1], -blobs[best][2]])
                self.seen[name] = True
        return dict(self.parts)
