"""Twin-vs-real: replay recorded sessions through the twin, compare, fit, shadow.

* :func:`load_session`, :func:`replay` (:mod:`.replay`): sessions as arrays; zero-order-hold
  replay of their coil commands from their initial state; :func:`split_segments` and
  :func:`replay_segments` for multiple shooting.
* :mod:`.params`: the fitted scales and their one mapping onto a rig file
  (:class:`TwinParams`, :func:`apply_params`, :data:`PRIOR`).
* :func:`compare_session` (:mod:`.compare`): trajectory and force metrics, report.md,
  comparison.json, PNG plots (``ufsmm-sim compare``).
* :func:`fit`, :func:`write_fitted_rig` (:mod:`.fit`): staged multiple-shooting
  identification of Ni moment, coil gains, drag, friction with bootstrap intervals and an
  identifiability report (``ufsmm-sim fit``).
* :mod:`.excite`: identification plans that run on the twin and the rig.
* :class:`Shadow` (:mod:`.shadow`): live twin beside a backend.
* :func:`record_synthetic_session` (:mod:`.synth`): "real" sessions made by the twin under
  hidden parameters (tests, demos); :mod:`.study`: one blind draw, recorded, fitted, scored.
"""

from __future__ import annotations

from ufsmm_sim.twin.compare import compare_session, default_tracker_factory
from ufsmm_sim.twin.excite import ExcitationPolicy, identification_plans, identification_scene
from ufsmm_sim.twin.fit import FitProblem, FitResult, fit, write_fitted_rig
from ufsmm_sim.twin.params import PRIOR, TwinParams, apply_params, draw_params
from ufsmm_sim.twin.replay import (
    Segment,
    SessionData,
    load_rig_dict,
    load_session,
    replay,
    replay_segments,
    split_segments,
)
from ufsmm_sim.twin.shadow import Shadow, ShadowReport
from ufsmm_sim.twin.synth import record_synthetic_session, schedule_commands

__all__ = [
    "PRIOR",
    "ExcitationPolicy",
    "FitProblem",
    "FitResult",
    "Segment",
    "SessionData",
    "Shadow",
    "ShadowReport",
    "TwinParams",
    "apply_params",
    "compare_session",
    "default_tracker_factory",
    "draw_params",
    "fit",
    "identification_plans",
    "identification_scene",
    "load_rig_dict",
    "load_session",
    "record_synthetic_session",
    "replay",
    "replay_segments",
    "schedule_commands",
    "split_segments",
    "write_fitted_rig",
]
