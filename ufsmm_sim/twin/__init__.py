"""Twin-vs-real: replay recorded sessions through the twin, compare, fit, shadow.

* :func:`load_session`, :func:`replay` (:mod:`.replay`): sessions as arrays; zero-order-hold
  replay of their coil commands from their initial state.
* :func:`compare_session` (:mod:`.compare`): trajectory and force metrics, report.md,
  comparison.json, PNG plots (``ufsmm-sim compare``).
* :func:`fit`, :func:`write_fitted_rig` (:mod:`.fit`): least-squares identification of Ni
  moment, coil gains, drag, friction (``ufsmm-sim fit``).
* :class:`Shadow` (:mod:`.shadow`): live twin beside a backend.
* :func:`record_synthetic_session` (:mod:`.synth`): "real" sessions made by the twin under
  hidden parameters (tests, demos).
"""

from __future__ import annotations

from ufsmm_sim.twin.compare import compare_session, default_tracker_factory
from ufsmm_sim.twin.fit import FitResult, fit, write_fitted_rig
from ufsmm_sim.twin.replay import (
    SessionData,
    TwinParams,
    apply_params,
    load_rig_dict,
    load_session,
    replay,
)
from ufsmm_sim.twin.shadow import Shadow, ShadowReport
from ufsmm_sim.twin.synth import record_synthetic_session, schedule_commands

__all__ = [
    "FitResult",
    "SessionData",
    "Shadow",
    "ShadowReport",
    "TwinParams",
    "apply_params",
    "compare_session",
    "default_tracker_factory",
    "fit",
    "load_rig_dict",
    "load_session",
    "record_synthetic_session",
    "replay",
    "schedule_commands",
    "write_fitted_rig",
]
