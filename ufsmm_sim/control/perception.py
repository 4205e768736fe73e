"""What the controller sees: the force tracker plus a part detector, from frames only.

:class:`Perception` is what runs on the rig and in the twin alike: frames in, a
:class:`~ufsmm_sim.tracking.reading.ForceReading` and detected part poses out. It never
reads ``frame.truth``.
"""

from __future__ import annotations

import numpy as np

from ufsmm_sim.pixels import world_to_px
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
        image: np.ndarray,
        reading,
        threshold_N: float,
        parts: dict,
        scale: float = 1.0,
        mode: str = "magnitude",
    ) -> np.ndarray:
        """The live overlay (tracker's pose, fiducials, force readout green/red, part names)
        on a full-sensor ``image`` downscaled by ``scale``."""
        import dataclasses

        import cv2

        from ufsmm_sim.tracking.overlay import draw_overlay

        def sc(pt):
            return (pt[0] * scale, pt[1] * scale)

        shown = dataclasses.replace(
            reading,
            x_px=reading.x_px * scale,
            y_px=reading.y_px * scale,
            probe_px=sc(reading.probe_px),
            body_px=sc(reading.body_px),
        )
        img = draw_overlay(image, shown, threshold_N * 1e6, mode=mode, axis_len_px=80 * scale)
        for name, pose in parts.items():
            c = world_to_px(pose[:2], self.cam) * scale
            cv2.putText(
                img,
                name,
                (int(c[0]) + 8, int(c[1]) - 8),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (30, 30, 200),
                1,
                cv2.LINE_AA,
            )
        return img
