"""``ufsmm-sim fit``: identify twin parameters from recorded sessions and write a fitted
rig file."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="identify Ni moment, coil gains, drag and friction from sessions",
        description="Fit the twin's unknown parameters (scales on the base rig) to one or "
        "more sessions: multiple-shooting replays of the sessions' segments, staged (free "
        "motion, then the force scale from pushes on a grid, then a joint least-squares "
        "polish). Reports values with 95 %% intervals (segment bootstrap + systematic tracker "
        "error + objective roughness), which combinations the sessions leave undetermined and "
        "what would separate them, errors before/after, held-out sessions; writes the fitted "
        "rig YAML.",
    )
    p.add_argument("sessions", nargs="+", metavar="SESSION_DIR")
    p.add_argument(
        "--params",
        default="ni_moment_scale,coil_gain,drag_scale,friction",
        help="comma-separated: ni_moment_scale, coil_gain, drag_scale, friction, stiffness",
    )
    p.add_argument("--out", required=True, help="fitted rig YAML to write")
    p.add_argument("--rig", default=None, help="base rig YAML (default: the shipped default)")
    p.add_argument("--validate", nargs="+", default=[], metavar="SESSION_DIR")
    p.add_argument(
        "--ref-coil",
        type=int,
        default=0,
        help="coil (0-3) whose gain is held when the Ni moment is fitted too (default 0)",
    )
    p.add_argument(
        "--observe",
        choices=("auto", "track", "truth"),
        default="auto",
        help="observations: tracker columns (track), twin ground truth (truth, twin-made "
        "sessions only), or track when present (auto, default)",
    )
    p.add_argument("--bounds", default="0.2,5", help="LO,HI bounds on every scale")
    p.add_argument(
        "--max-iter", type=int, default=8, help="evaluations cap of each least-squares stage"
    )
    p.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the replays on Ray: 'auto' (a running cluster), HOST:PORT, or 'local'",
    )
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples")
    p.add_argument(
        "--no-stages",
        action="store_true",
        help="skip the staged start (free motion, force-scale grid): joint fit from 1 only",
    )
    p.add_argument(
        "--tracker-offset-px",
        type=float,
        default=None,
        help="1-sigma systematic deflection error of the tracker in contact (default 0.2)",
    )
    p.add_argument(
        "--stiffness-sigma",
        type=float,
        default=None,
        help="relative 1-sigma error of the spring stiffness (default: 0 for twin sessions, "
        "Table I's 8-day drift for rig sessions)",
    )
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--report", default=None, help="also write the fit report as JSON here")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import math
    from pathlib import Path

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.twin import fit, load_rig_dict, load_session, write_fitted_rig

    try:
        lo, hi = (float(v) for v in args.bounds.split(","))
    except ValueError:
        raise ConfigError(f"--bounds {args.bounds!r}: expected LO,HI") from None
    if args.max_iter < 1:
        raise ConfigError(f"--max-iter must be >= 1, got {args.max_iter}")
    if args.bootstrap < 100:
        raise ConfigError(f"--bootstrap must be >= 100 resamples, got {args.bootstrap}")
    groups = [g.strip() for g in args.params.split(",") if g.strip()]
    base, src = load_rig_dict(args.rig)
    train = [load_session(s, observe=args.observe) for s in args.sessions]
    val = [load_session(s, observe=args.observe) for s in args.validate]

    def progress(stage, evaluations, cost):
        print(f"  {stage:<22} {evaluations:4d} evaluations, cost {cost:.2f}", flush=True)

    res = fit(
        train,
        base,
        groups,
        validate=val,
        bounds=(lo, hi),
        max_nfev=args.max_iter,
        workers=args.workers,
        ray_address=args.ray,
        ref_coil=args.ref_coil,
        n_boot=args.bootstrap,
        seed=args.seed,
        staged=not args.no_stages,
        tracker_offset_sigma_px=args.tracker_offset_px,
        stiffness_sigma=args.stiffness_sigma,
        progress=progress,
    )
    write_fitted_rig(Path(args.out), base, res, base_source=src)
    print(
        f"fit of {len(train)} session(s) in {res.seconds:.1f} s: {res.evaluations} "
        f"evaluations, {res.simulated_s:.0f} s of physics replayed on {res.parallel}"
    )
    for o in res.observations:
        print(f"observations {o['session']} ({o['source']}): {o['force']}")
    print(f"base rig: {src}; cost {res.cost_before:.1f} -> {res.cost_after:.2f}")
    print(f"{'parameter':<16} {'scale':>8} {'95 % interval':>20} {'sigma (iid GN)':>15}")
    for n, v, c, si in zip(res.names, res.scales, res.ci95, res.sigma_iid, strict=True):
        iv = "not identifiable" if not all(map(math.isfinite, c)) else f"[{c[0]:.4f}, {c[1]:.4f}]"
        print(f"{n:<16} {v:8.4f} {iv:>20} {si:15.5f}")
    deg = res.identifiability.get("degenerate", [])
    print(
        f"identifiability: {res.identifiability.get('rank')} of "
        f"{len(res.identifiability.get('names', []))} directions determined "
        f"(parameters {', '.join(res.identifiability.get('names', []))})"
    )
    for d in deg:
        print(f"  undetermined: {d['combination']} ({d.get('known_as') or 'unknown'})")
        print(f"    separate by: {d['separate_by']}")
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
        Path(args.report).write_text(json.dumps(_finite(res.to_dict()), indent=1))
    print(f"fitted rig: {args.out}")
    return 0


def _finite(v):
    from ufsmm_sim.twin.compare import _finite as f

    return f(v)
