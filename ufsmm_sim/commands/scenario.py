"""``ufsmm-sim scenario``: run a manipulation scenario end to end (the main job)."""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes


def register(sub) -> None:
    p = sub.add_parser(
        "scenario",
        help="run a scenario (YAML) under the force-guided autopilot and write its outputs",
        description="Run a scenario end to end: twin (or rig) backend, camera frames, the colour "
        "tracker, and the force-guided autopilot. FILE is a scenario YAML or a shipped "
        "scenario's name (square_assembly, transport, obstacle_assembly; with or without .yaml). "
        "Exit status: 0 success, 1 task failure, 2 invalid input.",
    )
    p.add_argument(
        "file",
        nargs="?",
        metavar="FILE",
        type=argtypes.ScenarioFile(),
        help="scenario YAML (a path, or the name of a shipped scenario)",
    )
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and exit")
    p.add_argument(
        "--out",
        default=None,
        type=argtypes.OutputFolder("run outputs"),
        help="output folder (default runs/<scenario>-<timestamp>/)",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=None,
        help="override the scenario's seed (an integer >= 0)",
    )
    p.add_argument(
        "--guiding", choices=("on", "off"), default=None, help="force guiding on/off (override)"
    )
    p.add_argument(
        "--backend", choices=("sim", "rig"), default=None, help="override the scenario's backend"
    )
    p.add_argument("--port", default=None, help="rig serial URL (with --backend rig)")
    p.add_argument(
        "--camera",
        default=None,
        help="rig camera (with --backend rig): device index, video file or PNG folder to replay",
    )
    p.add_argument(
        "--shadow",
        nargs="?",
        const=True,
        default=None,
        metavar="RIG_FILE",
        type=argtypes.ExistingFile("rig YAML"),
        help="run a twin beside the backend on the same commands and report the force "
        "discrepancy (optionally with a fitted rig file)",
    )
    p.add_argument(
        "--session-frames",
        action="store_true",
        default=None,
        help="also store lossless full frames in the run's session (every 16th frame, ~2 MB "
        "each; by default the session holds every frame's data but no images)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import time
    from pathlib import Path

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.scenario_spec import load_scenario, shipped_scenarios

    if args.list:
        for name, path in shipped_scenarios().items():
            sc = load_scenario(path)
            print(
                f"{name:28s} robot {sc.robot}, threshold {sc.threshold_N * 1e6:g} uN: {sc.description}"
            )
        return 0
    if not args.file:
        raise ConfigError("give a scenario file (or --list)")
    sc = load_scenario(args.file)
    from ufsmm_sim.scenario import open_rig_camera, run_scenario

    if args.camera is not None and (args.backend or sc.backend) == "rig":
        try:  # open it once here so that a camera that is not there is an input error
            open_rig_camera(args.camera).close()
        except OSError as exc:
            raise ConfigError(
                f"--camera {args.camera!r}: {exc}; allowed: {argtypes.CAMERA_ALLOWED}"
            ) from None

    out = (
        Path(args.out) if args.out else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    guiding = None if args.guiding is None else args.guiding == "on"
    progress = None
    bar = None
    if not args.quiet:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        bar = Progress(
            TextColumn("[bold]{task.fields[name]}"),
            BarColumn(),
            TextColumn("tasks {task.completed:.0f}/{task.total:.0f}"),
            TextColumn("t={task.fields[t]:5.2f} s"),
            TextColumn("{task.fields[phase]}"),
            TextColumn("max F {task.fields[fmax]:5.2f} uN"),
            TimeElapsedColumn(),
            transient=False,
        )
        bar.start()
        task = bar.add_task(
            "run", total=max(1, len(sc.tasks)), name=sc.name, phase="", fmax=0.0, t=0.0
        )

        def progress(t, phase, fmax, done, total):
            bar.update(task, completed=done, total=total, t=t, phase=phase[:40], fmax=fmax)

    try:
        result = run_scenario(
            sc,
            out,
            seed=args.seed,
            guiding=guiding,
            backend=args.backend,
            port=args.port,
            progress=progress,
            camera=args.camera,
            shadow=args.shadow,
            session_frames=args.session_frames,
        )
    finally:
        if bar is not None:
            bar.stop()
    s = result.summary
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=f"{sc.name} ({'guiding on' if s['guiding'] else 'guiding off'}, seed {s['seed']})"
    )
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("success", "[green]yes[/green]" if s["success"] else "[red]no[/red]")
    for name, err in s["placement_error_um"].items():
        t.add_row(f"placement error {name}", f"{err:.1f} um")
    t.add_row(
        "max tracked force",
        f"{s['max_tracked_force_uN']:.2f} uN" if s["max_tracked_force_uN"] is not None else "-",
    )
    true_f = s["max_true_force_uN"]
    t.add_row("max true force", f"{true_f:.2f} uN" if true_f is not None else "- (rig: no truth)")
    t.add_row("threshold", f"{s['threshold_uN']:g} uN ({s['threshold_axis']})")
    t.add_row("frames above threshold", str(s["violations"]))
    t.add_row("tasks done", f"{s['tasks_done']}/{s['tasks_total']}")
    t.add_row("sim / wall time", f"{s['sim_time_s']:.2f} s / {s['wall_time_s']:.2f} s")
    t.add_row("outputs", str(result.out_dir))
    Console().print(t)
    return 0 if s["success"] else 1
