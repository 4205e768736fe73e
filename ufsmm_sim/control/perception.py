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
    """Force tracker + part detector behind one call (frames only, never truth).

    Parameters
    ----------
    robot : Robot
    camera_config : CameraConfig
    scene : SceneSpec
    tracker : str
        ``"color"`` (the product) or ``"feature"`` (the paper's baseline).
    detect_parts : bool
        Run the part detector (an env that observes parts from the state does not).
    """

    def __init__(
        self,
        robot,
        camera_config,
        scene: SceneSpec,
        tracker: str = "color",
        detect_parts: bool = True,
    ) -> None:
        if tracker == "feature":
            from ufsmm_sim.tracking.feature import FeatureTracker

            self.tracker = FeatureTracker(robot, camera_config)
        else:
            from ufsmm_sim.tracking.color import ColorTracker

            self.tracker = ColorTracker(robot, camera_config)
        self.detect_parts = bool(detect_parts)
        self.parts = PartDetector(scene, robot, camera_config)
        self.scene = scene
        self.robot = robot
        self.cam = camera_config

    needs_frames = True

    def reset(self) -> None:
        """Forget the tracker's baseline and the parts' last poses (a new run)."""
        self.tracker.reset()
        self.parts = PartDetector(self.scene, self.robot, self.cam)

    def update(self, frame):
        """``(ForceReading, {part: (x_m, y_m, theta_rad)})`` for one frame."""
        reading = self.tracker.update(frame)
        if not self.detect_parts:
            return reading, {}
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


class StatePerception:
    """The twin's ground truth dressed as a perfect tracker: the Gymnasium envs' *state
    observations* (a learning setting, documented on the env cards). It needs no frames and
    refuses a backend without truth; the scenario runner and the console never use it.
    """

    needs_frames = False

    def __init__(self, backend) -> None:
        if not getattr(backend, "has_truth", False):
            raise ValueError("StatePerception needs a backend with ground truth (the twin)")
        self.backend = backend

    def reset(self) -> None:
        pass

    def update(self, frame=None):
        from ufsmm_sim.tracking.reading import ForceReading

        st = self.backend.state()
        x, y, th = (float(v) for v in st.robot_pose)
        f = st.probe_force_N * 1e6
        d = st.deflection_m * 1e6
        reading = ForceReading(
            frame_index=-1,
            t_s=float(st.t_s),
            ok=True,
            reason="truth",
            fx_uN=float(f[0]),
            fy_uN=float(f[1]),
            dx_um=float(d[0]),
            dy_um=float(d[1]),
            x_m=x,
            y_m=y,
            theta_rad=th,
            quality=1.0,
        )
        return reading, {ps.name: np.array(ps.pose, dtype=float) for ps in st.parts}
