"""Force-guided teleoperation console (issue 10): a local web server that runs the twin or the
rig in real time at the camera rate and a browser page that drives it.

Modules
-------
control   pure logic: the operator's request, the force-limit assistance, force -> currents,
          the safety watchdog's decision (no threads, no I/O; unit-tested directly)
force     where the force readout comes from: the colour tracker (adapter) or, labelled as
          such, the twin's ground-truth spring force when no tracker is available
server    :class:`TeleopServer`: the real-time loop thread, the watchdog thread and the
          HTTP + WebSocket server (``websockets`` sync API) with the access token
static/   the page (one HTML file, no external resources: the machine is offline)
"""

from ufsmm_sim.teleop.control import Allocator, Assist, Request, WatchdogConfig, watchdog_reason
from ufsmm_sim.teleop.force import ForceSource, Reading, TrackerForce, TruthForce

__all__ = [
    "Allocator",
    "Assist",
    "ForceSource",
    "Reading",
    "Request",
    "TrackerForce",
    "TruthForce",
    "WatchdogConfig",
    "watchdog_reason",
]
