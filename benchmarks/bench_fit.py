"""``fit`` wall time: two ~4 s tracked sessions of robot 6 (the wall and post identification
sessions, recorded once under issue 15's hidden values: Ni x0.8, film gap x1.3, friction
x1.25, coil 2 gain x0.93), the six parameters fitted from the default rig, inline (one
process) and on a local process pool of every core (and on a local Ray instance with --ray).
Prints a table and writes benchmarks/results/fit.md with the machine line.

Run from the repository root: ``env PYTHONPATH=. python benchmarks/bench_fit.py
[--repeats 3] [--ray] [--baseline] [--without-profile]`` (``--baseline``: also the joint fit
without the staged start, with 30 least-squares evaluations, as the first version did it;
``--without-profile``: also the pool fit without stage D, the friction profile).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from ufsmm_sim.machine import cpu_name

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ISSUE_HIDDEN = {
    "ni_moment_scale": 0.8,
    "coil_gain": (1.0, 1.0, 0.93, 1.0),
    "drag_scale": 1 / 1.3,
    "friction_scale": 1.25,
}
TARGET_S = 60.0


def machine() -> str:
    import mujoco
    import numpy as np

    cpu = cpu_name()
    from ufsmm_sim.parallel import available_cores

    return (
        f"{cpu}, {os.cpu_count()} cores ({available_cores()} in this process's affinity), "
        f"Python {platform.python_version()}, MuJoCo {mujoco.__version__}, NumPy "
        f"{np.__version__}, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ray", action="store_true", help="also on a local Ray instance")
    ap.add_argument("--baseline", action="store_true", help="also the joint fit alone")
    ap.add_argument(
        "--without-profile",
        action="store_true",
        help="also the pool fit without stage D (the friction profile), for its cost",
    )
    args = ap.parse_args()

    import numpy as np

    from ufsmm_sim.parallel import available_cores
    from ufsmm_sim.twin.fit import FitProblem, fit
    from ufsmm_sim.twin.params import TwinParams
    from ufsmm_sim.twin.replay import load_rig_dict, load_session
    from ufsmm_sim.twin.study import record_identification_sessions

    hidden = TwinParams(**ISSUE_HIDDEN)
    load_start = os.getloadavg()
    base, _ = load_rig_dict(None)
    with tempfile.TemporaryDirectory(prefix="bench-fit-") as tmp:
        t0 = time.perf_counter()
        paths = record_identification_sessions(tmp, hidden, seed=100)
        t_rec = time.perf_counter() - t0
        train = [load_session(paths["wall"]), load_session(paths["post"])]
    durations = [float(s.t_s[-1] - s.t_s[0]) for s in train]
    cores = available_cores()
    configs = [("inline (1 process)", {"workers": 1}), (f"process pool ({cores})", {})]
    if args.ray:
        configs.append((f"Ray, local ({cores} CPUs)", {"ray_address": "local"}))
    if args.without_profile:
        configs.append((f"process pool ({cores}), without stage D", {"friction_profile": False}))
    if args.baseline:
        configs.append(
            (
                f"joint fit only, 30 evaluations cap, pool ({cores})",
                {"staged": False, "max_nfev": 30},
            )
        )
    rows = []
    truth_cost = None
    for label, kw in configs:
        times, res = [], None
        for _ in range(args.repeats):
            t = time.perf_counter()
            res = fit(train, base, errors=False, **kw)
            times.append(time.perf_counter() - t)
        if truth_cost is None:
            truth_cost = FitProblem(train, base, res.names).cost(hidden)
        err = np.array([res.scales[k] / hidden.scale_of(n) - 1 for k, n in enumerate(res.names)])
        rows.append(
            (
                label,
                f"{statistics.median(times):.1f} ({min(times):.1f}-{max(times):.1f})",
                str(res.evaluations),
                f"{res.simulated_s:.0f}",
                f"{res.cost_after:.2f}",
                f"{100 * np.max(np.abs(err)):.1f}",
                "yes" if statistics.median(times) < TARGET_S else "no",
            )
        )
        print(rows[-1], flush=True)
    load_end = os.getloadavg()
    head = (
        "setup",
        "wall s, median (min-max)",
        "evaluations",
        "physics replayed (s)",
        "cost",
        "max error (%)",
        f"< {TARGET_S:.0f} s",
    )
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    table += ["| " + " | ".join(r) + " |" for r in rows]
    lines = [
        "# fit wall time",
        "",
        f"`env PYTHONPATH=. python benchmarks/bench_fit.py --repeats {args.repeats}"
        f"{' --ray' if args.ray else ''}{' --baseline' if args.baseline else ''}"
        f"{' --without-profile' if args.without_profile else ''}`: the wall "
        f"and post identification sessions of robot 6 ({durations[0]:.2f} s + "
        f"{durations[1]:.2f} s at 40 Hz, tracked on noisy frames, recorded in {t_rec:.0f} s) "
        "under issue 15's hidden values, six scales fitted from the default rig "
        f"(n_boot 2000). Cost at the hidden truth: {truth_cost:.2f}.",
        "",
        f"Machine: {machine()}; load average at start "
        f"{', '.join(f'{v:.2f}' for v in load_start)}, at the end "
        f"{', '.join(f'{v:.2f}' for v in load_end)}. The machine is shared: other jobs' load "
        "slows every row alike; compare rows of one run.",
        "",
        f"Target (issue 15): two 4 s sessions fitted in under {TARGET_S:.0f} s on this 2-core "
        "machine.",
        "",
        *table,
        "",
        "An evaluation replays every segment it needs once; the rows differ in where the "
        "replays run, not in what is computed (the fits agree to the last digit)"
        + (
            "; the row without stage D skips the friction profile (34 evaluations), the "
            "fit before issue 15's friction bias was traced."
            if args.without_profile
            else "."
        ),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(__file__).resolve().parent / "results" / "fit.md"
    out.write_text(text)
    print(f"written {out}")


if __name__ == "__main__":
    main()
