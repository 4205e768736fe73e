"""Why a scenario run failed, in words (``summary.json``'s ``failure_reasons``).

The controller says why the tasks it gave up on failed (``ctrl.failure_reasons``); the run
adds what only the scoring knows: frames above the threshold, the time limit, and parts the
twin's truth (or, on the rig, the detector) finds off their goals although the controller
had placed them. A run with an empty list succeeded; every failed run gets at least one line.
"""

from __future__ import annotations


def run_failure_reasons(
    ctrl,
    placement_um: dict[str, float],
    tolerance_um: dict[str, float],
    violations: int,
    threshold_uN: float,
    axis: str,
    max_force_uN: float | None,
    sim_time_s: float,
    scored_on: str,
    phases: list[str] | None = None,
    times_s: list[float] | None = None,
) -> list[str]:
    """The reasons a run failed (empty: it succeeded).

    Parameters
    ----------
    ctrl : Controller
        Its ``failure_reasons`` (if any), ``done`` and ``describe()`` are read.
    placement_um, tolerance_um : dict
        Part -> final distance from its goal, and its tolerance, um.
    violations : int
        Frames above the threshold.
    threshold_uN : float
    axis : str
        The threshold's axis (``magnitude`` or ``y``).
    max_force_uN : float or None
        The largest force on that axis (true in the twin, tracked on the rig).
    sim_time_s : float
        When the run ended.
    scored_on : str
        What placement was scored on (for the message).
    phases, times_s : list, optional
        The loop's phase and time per frame: a run that ends with the tracker lost says
        since when.
    """
    reasons = list(getattr(ctrl, "failure_reasons", []) or [])
    if not ctrl.done:
        lost = ""
        if phases and phases[-1] == "lost" and times_s:
            k = len(phases) - 1
            while k > 0 and phases[k - 1] == "lost":
                k -= 1
            lost = f"; the tracker lost the robot at {times_s[k]:.1f} s and did not regain it"
        reasons.append(f"time limit reached at {sim_time_s:.1f} s during {ctrl.describe()}{lost}")
    if violations:
        f = "" if max_force_uN is None else f", max {max_force_uN:.2f} uN"
        what = "|F_y|" if axis == "y" else "|F|"
        reasons.append(
            f"{violations} frame(s) with {what} above the {threshold_uN:g} uN threshold{f}"
        )
    failed_parts = " ".join(reasons)
    verified = set(getattr(ctrl, "verified", ()) or ())
    for name, err in placement_um.items():
        tol = tolerance_um[name]
        if err > tol and f"push {name} " not in failed_parts:
            how = (
                "although the autopilot had verified it"
                if name in verified
                else "its task was not finished"
            )
            reasons.append(
                f"part {name} ended {err:.0f} um from its goal (tolerance {tol:g} um, "
                f"scored on {scored_on}); {how}"
            )
    return reasons
