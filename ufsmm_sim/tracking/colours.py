"""HSV colour classes the colour tracker segments, and their default ranges.

OpenCV HSV convention: H in 0-179 (degrees / 2), S and V in 0-255. A class is a list of
``(lo, hi)`` boxes (hue wraps at 180, so red needs two). The defaults bracket the twin's
rendered colours (:mod:`ufsmm_sim.model`, HSV in its comments) with room for vignetting
(V down to ~0.85x at the corners), sensor noise, defocus and motion blur; the real rig's
thresholds are tuned at start-up (:func:`ufsmm_sim.tracking.color.autotune`) or loaded per
robot/rig. ``tests/test_camera.py`` checks that every Table I robot's rendered spring and
fiducials fall inside these ranges and the background outside all of them.
"""

from __future__ import annotations

HSVBox = tuple[tuple[int, int, int], tuple[int, int, int]]

SPRING_HSV: dict[str, list[HSVBox]] = {
    # pink (light red) and dark red springs: hue 174-176, wraps past 179
    "light_red": [((163, 80, 110), (179, 200, 255)), ((0, 80, 110), (2, 200, 255))],
    "dark_red": [((163, 160, 60), (179, 255, 185)), ((0, 160, 60), (2, 255, 185))],
    "light_blue": [((97, 75, 120), (122, 185, 255))],
    "dark_blue": [((102, 150, 70), (126, 255, 200))],
}

FIDUCIAL_HSV: dict[str, list[HSVBox]] = {
    "red": [((4, 170, 70), (16, 255, 255))],  # orange-red, clear of the red springs' hues
    "green": [((52, 120, 60), (84, 255, 230))],
}

RIG_SAVED_SPRING_HSV: list[HSVBox] = [((96, 59, 56), (179, 122, 182))]
"""The original rig's saved spring thresholds (FACTS). On the paper's Fig. 6c frame they
break the pink spring into pieces (hue down to 96 also takes in the blue-black edges of the
dark body, saturation from 59 drops the palest pink): kept for reference only."""

RIG_FIG6_HSV: dict[str, list[HSVBox]] = {
    # "rig pink spring": the pink-red PDMS meander of the real robot, H 150-175, S 55-125,
    # V 100-190 on Fig. 6c; V <= 200 keeps out the figure's magenta annotation rings
    # (V 200-245), S >= 45 the grey-white backlight (S < 30)
    "spring": [((140, 45, 80), (179, 130, 200))],
    # probe fiducial (2): pale blue-cyan, H 95-104, S 55-110, V 180-215
    "probe": [((90, 40, 150), (108, 125, 255))],
    # body fiducial (3): green, H 74-82, S 110-150, V 120-165
    "body": [((68, 90, 100), (90, 180, 200))],
}
"""Classes for the real rig's frames as printed in the paper (Fig. 6c: JPEG, downscaled,
one spring meander ~5 px wide), tuned on that figure's raw panel by reading the HSV of each
region; ``tests/test_tracking_rig_frame.py`` checks they find the paper's three masks."""

PROBE_FIDUCIAL_COLOUR = "red"
"""Colour class of the probe fiducial (the twin's choice, :data:`ufsmm_sim.model.PROBE_FIDUCIAL`)."""
BODY_FIDUCIAL_COLOUR = "green"
"""Colour class of the body fiducial (:data:`ufsmm_sim.model.BODY_FIDUCIAL`)."""


def tracker_classes(spring_colour: str) -> dict[str, list[HSVBox]]:
    """The colour tracker's default classes ``{"spring", "probe", "body"}`` for a robot whose
    spring has ``spring_colour`` (one of :data:`SPRING_HSV`'s keys)."""
    if spring_colour not in SPRING_HSV:
        raise ValueError(f"spring colour {spring_colour!r} is not one of {sorted(SPRING_HSV)}")
    return {
        "spring": SPRING_HSV[spring_colour],
        "probe": FIDUCIAL_HSV[PROBE_FIDUCIAL_COLOUR],
        "body": FIDUCIAL_HSV[BODY_FIDUCIAL_COLOUR],
    }
