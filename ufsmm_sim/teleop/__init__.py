"""Force-guided teleoperation console: a local web server that runs the twin or the rig in
real time at the camera rate, and a browser page that drives it. The operator is a controller
of the shared closed loop (:mod:`ufsmm_sim.control.loop`): the same tracker, limiter and
actuation law as the scenario runner.

Modules
-------
control   pure logic: the operator's request and the safety watchdog's decision (no threads,
          no I/O; unit-tested directly)
operator  :class:`ConsoleOperator`: the page's request as a controller of the loop
console   :class:`Console`: one closed loop per robot session, the loop and watchdog
          threads, pacing, recording
server    :class:`TeleopServer`: the HTTP + WebSocket side (``websockets`` sync API) with the
          access token, clients and telemetry
static/   the page (one HTML file, no external resources: the machine is offline)
"""

from ufsmm_sim.teleop.control import Request, WatchdogConfig, watchdog_reason
from ufsmm_sim.teleop.operator import ConsoleOperator

__all__ = ["ConsoleOperator", "Request", "WatchdogConfig", "watchdog_reason"]
