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
