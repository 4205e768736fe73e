"""``ufsmm-sim fit``: identify twin parameters from recorded sessions and write a fitted
rig file."""

from __future__ import annotations

import argparse

from ufsmm_sim.commands import args as argtypes

PARAMS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction", "stiffness")
BOUNDS = argtypes.Reals(("LO", "HI"), ("scale", "scale"), "0.2,5", gt=0, increasing=True)


class RayAddress:
    """Where Ray runs: ``auto`` (a running cluster), ``local`` (a private local instance) or
    ``HOST:PORT`` of a cluster's head."""

    kind = "ray address"

    def allowed(self) -> str:
        return "auto, local, or HOST:PORT of a Ray head node (e.g. 10.0.0.5:6379)"

    def __call__(self, text: str) -> str:
        t = text.strip()
        if t in ("auto", "local"):
            return t
        host, _, port = t.rpartition(":")
        if host and port.isdigit() and 0 < int(port) < 65536:
            return t
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Ray address; allowed: {self.allowed()}"
        )

    def __repr__(self) -> str:
        return "RayAddress()"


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
        help="observations: tracker columns (track), twin ground truth (truth, twin-made "
        "sessions only), or track when present (auto, default)",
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
        default=8,
        help="function evaluations cap of each least-squares stage (default 8)",
    )
    p.add_argument(
        "--workers",
        type=argtypes.Int("processes", ge=1),
        default=None,
        help="local processes for the replays (default: all cores; 1: none)",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        type=RayAddress(),
        help="run the replays on Ray: auto (a running cluster), HOST:PORT, or local",
    )
    p.add_argument(
        "--bootstrap",
        type=argtypes.Int("resamples", ge=100),
        default=2000,
        help="bootstrap resamples for the intervals (default 2000)",
    )
    p.add_argument(
        "--no-stages",
        action="store_true",
        help="skip the staged start (free motion, force-scale grid): joint fit from 1 only",
    )
    p.add_argument(
        "--tracker-offset-px",
        type=argtypes.non_negative("px"),
        default=None,
        help="1-sigma systematic deflection error of the tracker in contact, px (default 0.2)",
    )
    p.add_argument(
        "--stiffness-sigma",
        type=argtypes.non_negative("relative"),
        default=None,
        help="relative 1-sigma error of the spring stiffness (default: 0 for twin sessions, "
        "Table I's 8-day drift for rig sessions)",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="bootstrap seed (default 0)",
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
    import math
    from pathlib import Path

    from ufsmm_sim.twin import fit, load_rig_dict, load_session, write_fitted_rig

    lo, hi = args.bounds
    groups = args.params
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
    for f in (args.out, args.report):  # the argument types allow folders still to be made
        if f:
            Path(f).parent.mkdir(parents=True, exist_ok=True)
    for f in (args.out, args.report):  # the argument types allow folders still to be made
        if f:
            Path(f).parent.mkdir(parents=True, exist_ok=True)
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
    for d in res.identifiability.get("weak", []):
        print(f"  weakly determined (sd {100 * d['sd_log']:.0f} %): {d['combination']}")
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
