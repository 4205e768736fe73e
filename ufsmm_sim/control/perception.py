"""What the controller sees: the force tracker plus a part detector, from frames only.

:class:`Perception` is what runs on the rig and in the twin alike: frames in, a
:class:`~ufsmm_sim.tracking.reading.ForceReading` and detected part poses out. It never
reads ``frame.truth``.
"""

from __future__ import annotations

import numpy as np

from ufsmm_sim.camera import world_to_px
from ufsmm_sim.scene import SceneSpec
from ufsmm_sim.tracking.parts import PartDetector


class Perception:
    """Force tracker + part detector behind one call.

    Parameters
    ----------
    robot : Robot
    camera_config : CameraConfig
    scene : SceneSpec
    tracker : str
        ``"color"`` (the product) or ``"feature"`` (the paper's baseline).
    """

    def __init__(self, robot, camera_config, scene: SceneSpec, tracker: str = "color") -> None:
        if tracker == "feature":
            from ufsmm_sim.tracking.feature import FeatureTracker

            self.tracker = FeatureTracker(robot, camera_config)
        else:
            from ufsmm_sim.tracking.color import ColorTracker

            self.tracker = ColorTracker(robot, camera_config)
        self.parts = PartDetector(scene, robot, camera_config)
        self.robot = robot
        self.cam = camera_config

    def update(self, frame):
        reading = self.tracker.update(frame)
        pose = np.array([reading.x_m, reading.y_m, reading.theta_rad])
        defl = np.array([reading.dx_um, reading.dy_um]) * 1e-6
        return reading, self.parts.update(frame, pose, deflection_m=defl if reading.ok else None)

    def overlay(
        self,
        frame,
        reading,
        threshold_N: float,
        parts: dict,
        scale: float = 1.0,
        mode: str = "magnitude",
    ) -> np.ndarray:
        """The live overlay (tracker's pose, fiducials, force readout green/red)."""
        import cv2

        from ufsmm_sim.tracking.overlay import draw_overlay

        img = draw_overlay(
            frame.rgb, reading, threshold_N * 1e6, mode=mode, origin_px=frame.origin_px
        )
        if scale != 1.0:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        for name, pose in parts.items():
            c = world_to_px(pose[:2], self.cam) - frame.origin_px
            cv2.putText(
                img,
                name,
                (int(c[0] * scale) + 8, int(c[1] * scale) - 8),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (30, 30, 200),
                1,
                cv2.LINE_AA,
            )
        return img
