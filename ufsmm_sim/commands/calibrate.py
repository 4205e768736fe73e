"""``ufsmm-sim calibrate``: probe push data -> stiffness, range, resolution, catalog entry.

Reads a probe push CSV (:mod:`ufsmm_sim.calibration`), fits Kx and Ky, prints a summary (or,
with ``--json``, exactly one JSON object) and with ``--out DIR`` writes ``catalog_entry.yaml``
(a robot entry for ``models/robots.yaml``), ``calibration.json`` and ``calibration.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ufsmm_sim.commands import args as argtypes
from ufsmm_sim.errors import ConfigError

DESCRIPTION = """\
Fit the spring stiffness Kx, Ky of a robot from probe push data: a CSV with
columns axis, displacement_um, force_uN (optional time_s, session). Points
before contact and past the hard-stop knee are left out of the fit. Prints a
summary (with --json, exactly one JSON object); with --out DIR it also writes
DIR/catalog_entry.yaml (a robot entry for models/robots.yaml),
DIR/calibration.json and DIR/calibration.png.

With --twin --robot N the probe calibration runs in the twin instead (no DATA
file) and is fitted like real data.

examples:
  ufsmm-sim calibrate probe.csv --robot 3 --out cal/
  ufsmm-sim calibrate --twin --robot 3 --json
"""


def _default_catalog() -> Path:
    # the shipped catalog, in a checkout or an installed wheel alike
    from ufsmm_sim.catalog import data_path

    return data_path("robots.yaml")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="fit spring stiffness from probe push data (or run the probe calibration in the twin)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "data",
        nargs="?",
        metavar="DATA",
        type=argtypes.ExistingFile("probe push CSV"),
        help="probe push CSV: axis,displacement_um,force_uN[,...]",
    )
    p.add_argument(
        "--pixel-um",
        type=argtypes.positive("um"),
        default=6.17,
        help="pixel size (um), default 6.17",
    )
    p.add_argument(
        "--robot",
        # an id of --catalog, which may hold robots the shipped catalog does not
        type=argtypes.Int("robot id of the catalog", ge=1),
        help="catalog robot this is: its spring_colour/end_effector are copied into the entry, "
        "its hard stop (range / K) is the model deflection limit when the data have no knee",
    )
    p.add_argument(
        "--catalog",
        type=argtypes.ExistingFile("robot catalog YAML"),
        default=None,
        help="robot catalog YAML (default: the shipped one)",
    )
    p.add_argument("--axes", choices=("xy", "x", "y"), default="xy", help="axes required")
    p.add_argument(
        "--stop-x-um", type=argtypes.positive("um"), help="model deflection limit along x (um)"
    )
    p.add_argument(
        "--stop-y-um", type=argtypes.positive("um"), help="model deflection limit along y (um)"
    )
    p.add_argument(
        "--out",
        type=argtypes.OutputFolder("calibration outputs"),
        help="write catalog_entry.yaml, calibration.json/.png into this folder",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--twin",
        action="store_true",
        help="run the probe calibration in the twin for --robot N (writes twin_probe.csv to "
        "--out, or a temporary file) and fit it like probe data",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="--twin: probe noise seed (default 0)",
    )
    p.set_defaults(func=run)


def _load_base(catalog: Path, robot: int) -> tuple[dict, float]:
    import yaml

    try:
        doc = yaml.safe_load(catalog.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{catalog}: cannot read catalog: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{catalog}: not valid YAML: {exc}") from None
    robots = (doc or {}).get("robots") or {}
    if robot not in robots:
        raise ConfigError(f"{catalog}: no robot {robot} (have {sorted(robots)})")
    return dict(robots[robot]), float(doc.get("pixel_size_um", 6.17))


def run(args) -> int:

    from ufsmm_sim import calibration as cal

    args.out = None if args.out is None else Path(args.out)
    args.catalog = None if args.catalog is None else Path(args.catalog)
    tmp = None
    if args.twin:
        if args.robot is None:
            raise ConfigError("calibrate --twin needs --robot N")
        if args.data:
            raise ConfigError("calibrate --twin makes its own probe data; give no DATA file")
        args.data = str(_twin_csv(args.robot, args.out, args.seed))
        if args.out is None:
            tmp = Path(args.data)
    try:
        return _run(args, cal)
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def _twin_csv(robot: int, out: Path | None, seed: int) -> Path:
    """Run :func:`ufsmm_sim.calibration.twin_probe_data` on a fresh twin of ``robot``."""
    import tempfile

    from ufsmm_sim import calibration as cal
    from ufsmm_sim.sim import SimBackend

    sim = SimBackend(robot=robot, seed=seed)
    try:
        sim.reset()
        d = cal.twin_probe_data(sim, cal.TwinPushSettings(seed=seed))
    finally:
        sim.close()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        path = out / "twin_probe.csv"
    else:
        fd, name = tempfile.mkstemp(prefix=f"twin_probe_r{robot}_", suffix=".csv")
        import os

        os.close(fd)
        path = Path(name)
    return cal.write_probe_csv(path, d["axis"], d["displacement_m"], d["force_N"], d["time_s"])


def _run(args, cal) -> int:
    import json

    if not args.data:
        raise ConfigError("calibrate: give a probe data CSV (or --twin --robot N)")
    if not (args.pixel_um > 0):
        raise ConfigError(f"--pixel-um must be positive, got {args.pixel_um}")
    base: dict | None = None
    limits: dict[str, float] = {}
    if args.robot is not None:
        base, _ = _load_base(args.catalog or _default_catalog(), args.robot)
        for a in cal.AXES:
            k, r = base.get(f"k{a}_N_per_m"), base.get(f"range_{a}_uN")
            if k and r is not None:
                limits[a] = float(r) * 1e-6 / float(k)  # the twin's hard stop
    for a, v in (("x", args.stop_x_um), ("y", args.stop_y_um)):
        if v is not None:
            if not (v > 0):
                raise ConfigError(f"--stop-{a}-um must be positive, got {v}")
            limits[a] = v * 1e-6

    data = cal.read_probe_csv(args.data, axes=tuple(args.axes))
    result = cal.calibrate(data, pixel_m=args.pixel_um * 1e-6, deflection_limit_m=limits)
    summary = result.summary()
    if args.robot is not None:
        summary["robot"] = args.robot

    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        entry = cal.catalog_entry(result, base)
        sources = ", ".join(f"{a}: {f.range_source}" for a, f in result.axes.items())
        cal.write_catalog_entry(
            args.out / "catalog_entry.yaml",
            entry,
            comment=(
                f"Calibrated by `ufsmm-sim calibrate` from {args.data}"
                + (f" (base robot {args.robot})" if args.robot is not None else "")
                + f"\nrange source per axis: {sources}; resolution = K x {args.pixel_um} um"
            ),
        )
        (args.out / "calibration.json").write_text(
            json.dumps(summary, indent=2) + "\n", encoding="utf-8"
        )
        cal.plot_calibration(result, args.out / "calibration.png")

    if args.json:
        print(json.dumps(summary))
    else:
        for a, f in result.axes.items():
            lo, hi = f.fit.ci95_N_per_m
            rng = "n/a" if f.range_N is None else f"{f.range_N * 1e6:.2f} uN"
            print(
                f"K{a} = {f.k_N_per_m:.4f} N/m (95% {lo:.4f}..{hi:.4f}), r2 {f.fit.r2:.4f}, "
                f"rms {f.fit.rms_N * 1e6:.3f} uN, n {f.fit.n_used}, excluded "
                f"{f.count(cal.PRE_CONTACT)} pre-contact + {f.count(cal.POST_KNEE)} post-knee; "
                f"range {rng} ({f.range_source}); res {f.resolution_N * 1e6:.3f} uN"
            )
            if f.sessions is not None:
                s = f.sessions
                print(
                    f"  {len(s.names)} sessions: mean {s.mean_N_per_m:.4f} N/m, std "
                    f"{s.std_N_per_m:.4f} N/m -> {s.drift_N_per_px * 1e6:.3f} uN per px"
                )
        if args.out is not None:
            print(f"wrote {args.out}/catalog_entry.yaml, calibration.json, calibration.png")
    return 0
