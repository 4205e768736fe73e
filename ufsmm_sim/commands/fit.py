"""``ufsmm-sim fit``: identify twin parameters from recorded sessions and write a fitted
rig file."""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes

PARAMS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction", "stiffness")
BOUNDS = argtypes.Reals(("LO", "HI"), ("scale", "scale"), "0.2,5", gt=0, increasing=True)


def register(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="identify Ni moment, coil gains, drag and friction from sessions",
        description="Fit the twin's unknown parameters (scales on the base rig) to one or "
        "more sessions by least squares on trajectory and force discrepancy (physics-only "
        "replays), report values, 1-sigma uncertainty and errors before/after, score held-out "
        "sessions, and write the fitted rig YAML.",
    )
    session = argtypes.ExistingFolder("session folder")
    p.add_argument(
        "sessions", nargs="+", metavar="SESSION_DIR", type=session, help="sessions to fit"
    )
    p.add_argument(
        "--params",
        default="ni_moment_scale,coil_gain,drag_scale,friction",
        type=argtypes.Names(PARAMS),
        help="comma-separated: ni_moment_scale, coil_gain, drag_scale, friction, stiffness",
    )
    p.add_argument(
        "--out",
        required=True,
        type=argtypes.OutputFile("fitted rig YAML"),
        help="fitted rig YAML to write",
    )
    p.add_argument(
        "--rig",
        default=None,
        type=argtypes.ExistingFile("rig YAML"),
        help="base rig YAML (default: the shipped default)",
    )
    p.add_argument(
        "--validate",
        nargs="+",
        default=[],
        metavar="SESSION_DIR",
        type=session,
        help="held-out sessions scored before and after the fit",
    )
    p.add_argument(
        "--ref-coil",
        type=argtypes.Int("coil index", ge=0, le=3),
        default=0,
        help="coil (0-3) whose gain is held when the Ni moment is fitted too (default 0)",
    )
    p.add_argument(
        "--observe",
        choices=("auto", "track", "truth"),
        default="auto",
        help="observations: tracker columns (track), twin ground truth (truth), or track when "
        "present (auto, default)",
    )
    p.add_argument(
        "--bounds",
        default="0.2,5",
        type=BOUNDS,
        metavar=BOUNDS.metavar,
        help="bounds on every scale, 0 < LO < HI (default 0.2,5)",
    )
    p.add_argument(
        "--max-iter",
        type=argtypes.Int("evaluations", ge=1),
        default=40,
        help="least-squares evaluations cap (default 40)",
    )
    p.add_argument(
        "--workers",
        type=argtypes.Int("processes", ge=1),
        default=None,
        help="processes (default: CPUs)",
    )
    p.add_argument(
        "--report",
        default=None,
        type=argtypes.OutputFile("fit report JSON"),
        help="also write the fit report as JSON here",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from ufsmm_sim.twin import fit, load_rig_dict, load_session, write_fitted_rig

    lo, hi = args.bounds
    groups = args.params
    base, src = load_rig_dict(args.rig)
    train = [load_session(s, observe=args.observe) for s in args.sessions]
    val = [load_session(s, observe=args.observe) for s in args.validate]
    res = fit(
        train,
        base,
        groups,
        validate=val,
        bounds=(lo, hi),
        max_nfev=args.max_iter,
        workers=args.workers,
        ref_coil=args.ref_coil,
    )
    for f in (args.out, args.report):  # the argument types allow folders still to be made
        if f:
            Path(f).parent.mkdir(parents=True, exist_ok=True)
    write_fitted_rig(Path(args.out), base, res, base_source=src)
    print(
        f"fit of {len(train)} session(s) in {res.seconds:.1f} s, {res.nfev} replays: {res.message}"
    )
    print(f"{'parameter':<16} {'scale':>8} {'sigma':>8}")
    for n, v, s in zip(res.names, res.scales, res.sigma, strict=True):
        print(f"{n:<16} {v:8.4f} {s:8.4f}")
    for tag, b, a in (
        ("train", res.before, res.after),
        ("validate", res.validation_before, res.validation_after),
    ):
        for eb, ea in zip(b, a, strict=True):
            print(
                f"{tag} {eb['session']}: position RMS {eb['position_rms_um']:.1f} -> "
                f"{ea['position_rms_um']:.1f} um, force RMSE {eb['force_rmse_uN']:.3f} -> "
                f"{ea['force_rmse_uN']:.3f} uN"
            )
    for n in res.notes:
        print(f"note: {n}")
    if args.report:
        Path(args.report).write_text(json.dumps(res.to_dict(), indent=1))
    print(f"fitted rig: {args.out}")
    return 0
