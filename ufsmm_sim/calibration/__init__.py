"""Spring stiffness calibration: probe push data -> Kx, Ky, sensing range, resolution, drift.

The rig calibrates each robot by pushing its end-effector with a FemtoTools FT-S1000 force
probe on a Sutter MP-225 micromanipulator, in x and then in y, and fitting a line to force vs
deflection (Guix et al., Sec. III-A, Fig. 4c, Table I). This module does that fit, robustly.

Input format (CSV, one row per probe reading, ``#`` lines and blank lines ignored)::

    axis,displacement_um,force_uN[,time_s][,session]

``axis`` is ``x`` or ``y``; ``displacement_um`` is the micromanipulator position along that
axis; ``force_uN`` the probe reading. Rows of one (session, axis) in file order form pushes; a
new push starts where the displacement decreases (the probe was retracted and re-approached),
or where the axis or session changes. Files hold the loading stroke only: retract strokes
should be left out (each decreasing step would start a new push).

Assumptions, documented because the paper does not state them:

* The probe is rigid (FT-S1000 stiffness is thousands of N/m against the springs' 0.05-0.7
  N/m), so after contact the probe displacement *is* the spring deflection.
* A push has up to three segments: pre-contact (the probe approaches, force ~ 0), contact
  (force = K (d - d0)) and, if the push goes far enough, post-knee (the deflected spring has
  touched the silicon frame and the probe now pushes the rigid frame: the slope jumps up).

Segmentation (:func:`segment_push`): each push is split into those three segments by least
squares. Every split of the point sequence into pre | contact | post (each segment its own
straight line; pre and post may be empty, else have >= 2 points; contact >= 5 points) is
scored by its residual sum of squares, evaluated for all splits at once from prefix sums.
Physically impossible splits are rejected: the contact slope must be significantly positive
(t > ``t_min`` = 4); the pre-contact slope must be below ``pre_slope_ratio`` x the contact
slope and not significantly positive (t < 4: the approach is flat; an approach with a real
drag slope must be detrended first); the post-knee slope must exceed ``knee_slope_ratio`` x
the contact slope. Without the flatness test a contact + knee push fits as well as
"pre-contact + contact". The four structures (contact only, pre+contact, contact+post,
pre+contact+post) are compared by the Bayesian information criterion, so a segment is only
split off when it explains much more than noise. Then the boundaries are refined: every point
is relabelled by its position against the crossing of the fitted pre-contact and contact
lines (and of the contact and post-knee lines), refitting until the labels are stable, so a
boundary point is judged by lines fitted to all points rather than by its own noisy reading.
The first contact point (force within noise of zero) can still go either way: expect +/- 1
point at that boundary.

Fit (:func:`calibrate`): K is the least-squares slope through the contact points of all pushes
of an axis, with one intercept per push (each push may start from a different position) and a
common slope: the pooled within-push regression. Its 95 % interval uses the t distribution
with n - pushes - 1 degrees of freedom on the slope's standard error.

Derived figures: the sensing range is K x (knee deflection - contact deflection), averaged
over pushes that reach the hard stop (``range_source="knee"``); otherwise K x a deflection
limit from the model (``range_source="model"``, e.g. the twin's hard stop range/K of the
catalog robot); otherwise ``None`` (``"none"``). Resolution = K x pixel size (1 px tracking
accuracy, 6.17 um/px). With several sessions, K per session, their mean, sample standard
deviation (ddof = 1) and ``std(K) x pixel``: the force change per pixel the day-to-day drift
causes (the paper's "at most 0.08 uN").

SI at the public API (m, N, N/m); um and uN only in CSV columns and display keys that say so.
"""

from __future__ import annotations

from ufsmm_sim.calibration.data import (
    AXES,
    CATALOG_KEYS,
    CONTACT,
    LABEL_NAMES,
    MIN_CONTACT_POINTS,
    OPTIONAL_COLUMNS,
    POST_KNEE,
    PRE_CONTACT,
    REQUIRED_COLUMNS,
    ProbeData,
    parse_probe_csv,
    probe_csv_from_arrays,
    read_probe_csv,
    write_probe_csv,
)
from ufsmm_sim.calibration.entry import catalog_entry, write_catalog_entry
from ufsmm_sim.calibration.fit import (
    AxisFit,
    CalibrationResult,
    LineFit,
    PushFit,
    SessionStats,
    calibrate,
    pooled_slope_fit,
    resolution_N,
)
from ufsmm_sim.calibration.plot import plot_calibration
from ufsmm_sim.calibration.segment import Segmentation, segment_push
from ufsmm_sim.calibration.synthetic import SyntheticPush, push_schedule_m, synthetic_push
from ufsmm_sim.calibration.twin import TwinPushSettings, twin_probe_data
from ufsmm_sim.catalog import PIXEL_SIZE_M

__all__ = [
    "AXES",
    "CATALOG_KEYS",
    "CONTACT",
    "LABEL_NAMES",
    "MIN_CONTACT_POINTS",
    "OPTIONAL_COLUMNS",
    "PIXEL_SIZE_M",
    "POST_KNEE",
    "PRE_CONTACT",
    "REQUIRED_COLUMNS",
    "AxisFit",
    "CalibrationResult",
    "LineFit",
    "ProbeData",
    "PushFit",
    "SessionStats",
    "Segmentation",
    "SyntheticPush",
    "TwinPushSettings",
    "calibrate",
    "catalog_entry",
    "parse_probe_csv",
    "plot_calibration",
    "pooled_slope_fit",
    "probe_csv_from_arrays",
    "push_schedule_m",
    "read_probe_csv",
    "resolution_N",
    "segment_push",
    "synthetic_push",
    "twin_probe_data",
    "write_catalog_entry",
    "write_probe_csv",
]
