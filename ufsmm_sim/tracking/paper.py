"""The paper's colour tracker, as the paper describes it: a reference for speed and accuracy.

FACTS ("The trackers"): HSV thresholds for the spring and the two fiducials; per frame,
dilation and erosion, RGB to HSV, thresholding; PCA on the segmented spring gives centroid
and orientation, hence the robot pose; deformation is the change of the vector between the
fiducials' centroids, projected on the robot's axes; force = stiffness x deformation per
axis; the first frames (robot undeformed) record the undeformed vector. The paper then
searched a window twice the robot size; this reference always works on the whole frame
(the paper's start-up path, and the cost that :class:`~ufsmm_sim.tracking.color.ColorTracker`
is compared with in ``benchmarks/bench_tracker.py``).

Choices the paper leaves open: a 3 x 3 dilation then erosion of the RGB frame (the paper's
order, before the conversion), float centroids of the whole class mask (no components),
the spring's major axis taken as the robot's x axis (the meander spans the spring window
across the robot), its sign and the heading's from the body -> probe vector. Not part of
the product: no gates, no sub-pixel weighting, no contact-proof heading.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ufsmm_sim.catalog import CameraConfig, Robot, load_robot
from ufsmm_sim.pixels import px_to_world, px_vec_to_robot
from ufsmm_sim.tracking.colours import tracker_classes
from ufsmm_sim.tracking.imageops import KERNEL_3
from ufsmm_sim.tracking.reading import ForceReading, failed, measured
from ufsmm_sim.tracking.segment import in_boxes


def _centroid(mask: np.ndarray) -> np.ndarray | None:
    m = cv2.moments(mask, binaryImage=True)
    if m["m00"] < 1:
        return None
    return np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])


class PaperColorTracker:
    """The paper's colour pipeline on whole frames (see the module docstring).

    Parameters
    ----------
    robot : int or Robot
    camera_config : CameraConfig
    n_baseline : int
        Undeformed start-up frames averaged into the reference vector.
    """

    def __init__(self, robot: int | Robot, camera_config: CameraConfig, n_baseline: int = 5):
        self.robot = robot if isinstance(robot, Robot) else load_robot(robot)
        self.cam = camera_config
        self.hsv = tracker_classes(self.robot.spring_colour)
        self.n_baseline = int(n_baseline)
        self._base: list[np.ndarray] = []
        self.u0: np.ndarray | None = None

    def update(self, frame) -> ForceReading:
        """Measure one frame; never reads ``frame.truth``."""
        idx, t = frame.index, frame.t_s
        rgb = cv2.erode(cv2.dilate(frame.rgb, KERNEL_3), KERNEL_3)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        body = _centroid(in_boxes(hsv, self.hsv["body"]))
        probe = _centroid(in_boxes(hsv, self.hsv["probe"]))
        spring = in_boxes(hsv, self.hsv["spring"])
        m = cv2.moments(spring, binaryImage=True)
        if body is None or probe is None or m["m00"] < 10:
            return failed(idx, t, "a colour class is missing")
        # PCA of the spring mask: its major axis is the robot's x axis (image vector)
        a, b, c = m["mu20"], m["mu11"], m["mu02"]
        ang = 0.5 * math.atan2(2 * b, a - c)
        ex = np.array([math.cos(ang), math.sin(ang)])
        d = probe - body
        # robot +y (from body to probe) is +90 deg from +x in the dish, i.e. (ex_r, -ex_c)
        # rotated in the image; choose the sign of x that makes the probe lie ahead
        ey_img = np.array([ex[1], -ex[0]])
        if d @ ey_img < 0:
            ex = -ex
        theta = math.atan2(-ex[1], ex[0])  # image rows run along dish -y
        u = px_vec_to_robot(d, theta)
        origin = (
            np.asarray(frame.origin_px, dtype=float) + np.array([m["m10"], m["m01"]]) / m["m00"]
        )
        xy = px_to_world(origin, self.cam)
        pose = {
            "x_px": float(origin[0]),
            "y_px": float(origin[1]),
            "x_m": float(xy[0]),
            "y_m": float(xy[1]),
            "theta_rad": theta,
            "probe_px": tuple(probe + frame.origin_px),
            "body_px": tuple(body + frame.origin_px),
        }
        if self.u0 is None:
            self._base.append(u)
            if len(self._base) >= self.n_baseline:
                self.u0 = np.mean(self._base, axis=0)
            return failed(idx, t, f"baseline {len(self._base)}/{self.n_baseline}", **pose)
        return measured(
            idx, t, u - self.u0, self.cam.pixel_size_m, self.robot.k_N_per_m, 1.0, **pose
        )
