"""``ufsmm-sim twin``: run the twin under constant coil currents and print the motion."""

from __future__ import annotations

import argparse


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what}: {text!r} is not {n} comma-separated numbers"
        ) from None
    if len(vals) != n:
        raise argparse.ArgumentTypeError(
            f"{what}: expected {n} comma-separated numbers, got {len(vals)}"
        )
    return vals


def register(sub) -> None:
    p = sub.add_parser(
        "twin",
        help="run the twin with constant coil currents, print pose and spring force",
        description="Run the MuJoCo twin under constant coil currents (A, order +x,-x,+y,-y) and "
        "print a table of robot pose, speed, spring deflection and spring force over time.",
    )
    p.add_argument("--robot", default="3", help="robot id of Table I (1-7), default 3")
    p.add_argument("--rig", default=None, help="rig YAML file (default: the shipped default rig)")
    p.add_argument(
        "--currents",
        default="0,0,0,0",
        type=lambda s: _floats(s, 4, "--currents"),
        help="coil currents I+x,I-x,I+y,I-y in A, e.g. 0,0,1.5,0",
    )
    p.add_argument("--seconds", type=float, default=2.0, help="simulated duration, s (default 2)")
    p.add_argument(
        "--pose",
        default="0,0,0",
        type=lambda s: _floats(s, 3, "--pose"),
        help="start pose X_UM,Y_UM,THETA_DEG (um from the dish centre, degrees)",
    )
    p.add_argument("--every", type=float, default=0.1, help="print interval, s (default 0.1)")
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        help="record a session (frames + CSV + meta) to DIR",
    )
    p.add_argument(
        "--fps", type=float, default=None, help="camera rate for --record (default: rig camera fps)"
    )
    p.add_argument(
        "--scene",
        default=None,
        metavar="SCENARIO",
        help="put the parts and obstacles of a scenario (a shipped name or a YAML file) in "
        "the dish; they are recorded in the session's meta.json",
    )
    p.add_argument(
        "--no-track",
        action="store_true",
        help="with --record: do not run the colour tracker on the frames (no track_* columns)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args) -> int:
    import math

    import numpy as np

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.sim import SimBackend

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ConfigError(f"--seconds must be > 0, got {args.seconds}")
    scene = None
    if args.scene is not None:
        from pathlib import Path

        from ufsmm_sim.scenario_spec import load_scenario, resolve_scenario_path

        name = args.scene
        if not Path(name).exists() and not name.endswith((".yaml", ".yml")):
            name += ".yaml"  # a shipped scenario by its bare name
        scene = load_scenario(resolve_scenario_path(name)).scene
    sim = SimBackend(robot=args.robot, rig=args.rig, seed=args.seed, scene=scene)
    x, y, th = args.pose
    try:
        sim.reset(pose=(x * 1e-6, y * 1e-6, math.radians(th)))
        sim.set_currents(args.currents)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    fps = args.fps or sim.rig.camera.fps
    period = sim.timestep_s * max(1, round(1 / fps / sim.timestep_s))
    recorder = None
    tracker = None
    if args.record:
        from ufsmm_sim.session import SessionWriter

        recorder = SessionWriter(
            args.record,
            sim=sim,
            source="twin",
            command="ufsmm-sim twin",
            meta={"scene_from": args.scene, "currents_A": list(args.currents)},
        )
        if not args.no_track:
            from ufsmm_sim.tracking.color import ColorTracker

            tracker = ColorTracker(sim.robot, sim.rig.camera)
    k = sim.robot.k_N_per_m
    print(
        f"robot {sim.robot.robot_id} ({sim.robot.spring_colour}, Kx={k[0]:.3f} Ky={k[1]:.3f} N/m), "
        f"currents {args.currents} A, rig {sim.rig.name}"
    )
    header = (
        f"{'t_s':>6} {'x_um':>9} {'y_um':>9} {'theta_deg':>9} {'speed_mm_s':>10} "
        f"{'dx_um':>7} {'dy_um':>7} {'Fx_uN':>7} {'Fy_uN':>7} {'Fmag_uN':>8}"
    )
    print(header)
    next_print = 0.0
    n_frames = int(round(args.seconds / period))
    try:
        for i in range(n_frames + 1):
            st = sim.state()
            if recorder is not None:
                frame = sim.grab_frame()
                reading = tracker.update(frame) if tracker is not None else None
                recorder.write(frame, st, reading=reading)
            if st.t_s >= next_print - 1e-9:
                px, py, pth = st.robot_pose
                speed = float(np.hypot(*st.robot_vel[:2])) * 1e3
                fmag = float(np.hypot(*st.magnetic_force_N[:2])) * 1e6
                print(
                    f"{st.t_s:6.3f} {px * 1e6:9.1f} {py * 1e6:9.1f} {math.degrees(pth):9.2f} {speed:10.3f} "
                    f"{st.deflection_m[0] * 1e6:7.2f} {st.deflection_m[1] * 1e6:7.2f} "
                    f"{st.probe_force_N[0] * 1e6:7.3f} {st.probe_force_N[1] * 1e6:7.3f} {fmag:8.2f}"
                )
                next_print += args.every
            if i < n_frames:
                sim.step(period)
    finally:
        if recorder is not None:
            recorder.close()
            print(f"session recorded in {recorder.path}")
        sim.close()
    return 0
