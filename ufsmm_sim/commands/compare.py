"""``ufsmm-sim compare``: replay a recorded session through the twin and report how far
the twin is from it (trajectory, forces; report.md + comparison.json + PNG plots)."""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes


def register(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="replay a session's coil commands in the twin and compare trajectory and forces",
        description="Replay SESSION_DIR's recorded coil commands (zero-order hold between "
        "frames) through the twin from the session's initial state, run the same tracker on "
        "the twin's frames when one is installed, and write report.md, comparison.json and "
        "PNG plots (trajectories, force traces, error histograms).",
    )
    p.add_argument(
        "session",
        metavar="SESSION_DIR",
        type=argtypes.ExistingFolder("session folder"),
        help="a recorded session (ufsmm-sim twin --record, teleop --record, a rig run)",
    )
    p.add_argument(
        "--out",
        default=None,
        type=argtypes.OutputFolder("comparison report"),
        help="output folder (default SESSION_DIR/compare)",
    )
    p.add_argument(
        "--rig",
        default=None,
        type=argtypes.ExistingFile("rig YAML"),
        help="rig YAML for the twin, e.g. a fitted rig (default: the session's rig file "
        "when readable, else the shipped default rig)",
    )
    p.add_argument(
        "--no-tracker",
        action="store_true",
        help="physics only: no rendering or tracking of the twin's frames (fast)",
    )
    p.add_argument(
        "--contact-threshold-uN",
        type=argtypes.positive("uN"),
        default=None,
        help="|F| above which a frame counts as in contact (default 2 x robot resolution)",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="camera-noise seed of the twin",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from ufsmm_sim.twin import compare_session

    thr = args.contact_threshold_uN
    out = Path(args.out) if args.out else Path(args.session) / "compare"
    r = compare_session(
        args.session,
        out,
        rig=args.rig,
        tracker_factory=None if args.no_tracker else "default",
        contact_threshold_N=None if thr is None else thr * 1e-6,
        seed=args.seed,
    )
    tm, fm = r["trajectory"], r["forces"]["session_vs_twin_true"]
    print(f"session {r['session']}: {r['frames']} frames, twin rig {r['rig']['file']}")
    print(
        f"trajectory error RMS {tm['position_rms_um']:.1f} um (max {tm['position_max_um']:.1f}), "
        f"heading RMS {tm['heading_rms_deg']:.2f} deg"
    )
    for name, m in r["forces"].items():
        if m.get("frames"):
            print(
                f"{name}: force RMSE {m['rmse_uN']:.3f} uN, peak error {m['peak_error_uN']:+.2f} "
                f"uN, lag {m['lag_s']:+.3f} s"
            )
    print(
        f"resolution {min(r['robot']['resolution_uN']):.2f} uN; session vs twin RMSE "
        f"{fm.get('rmse_uN', float('nan')):.3f} uN"
    )
    for n in r["notes"]:
        print(f"note: {n}")
    print(f"report: {out / 'report.md'}")
    return 0
