"""``ufsmm-sim twin``: run the twin under constant coil currents and print the motion."""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes

POSE = argtypes.Reals(("X_UM", "Y_UM", "THETA_DEG"), ("um", "um", "degrees"), "-800,0,90")
"""``--pose`` of ``twin`` and ``render``: um from the dish centre and a heading in degrees."""


def register(sub) -> None:
    p = sub.add_parser(
        "twin",
        help="run the twin with constant coil currents, print pose and spring force",
        description="Run the MuJoCo twin under constant coil currents (A, order +x,-x,+y,-y) and "
        "print a table of robot pose, speed, spring deflection and spring force over time.",
    )
    p.add_argument(
        "--robot", default="3", type=argtypes.RobotId(), help="robot id of Table I (1-7), default 3"
    )
    p.add_argument(
        "--rig",
        default=None,
        type=argtypes.ExistingFile("rig YAML"),
        help="rig YAML file (default: the shipped default rig)",
    )
    currents = argtypes.Reals(("I_PX_A", "I_MX_A", "I_PY_A", "I_MY_A"), ("A",) * 4, "0,0,1.5,0")
    p.add_argument(
        "--currents",
        default="0,0,0,0",
        type=currents,
        metavar=currents.metavar,
        help="coil currents +x,-x,+y,-y in A, e.g. 0,0,1.5,0 or -1,0,0,0 (negative values "
        "work after the flag)",
    )
    p.add_argument(
        "--seconds",
        type=argtypes.positive("s"),
        default=2.0,
        help="simulated duration, s (default 2)",
    )
    p.add_argument(
        "--pose",
        default="0,0,0",
        type=POSE,
        metavar=POSE.metavar,
        help="start pose: um from the dish centre and heading in degrees, e.g. --pose -800,0,90 "
        "(negative values work after the flag)",
    )
    p.add_argument(
        "--every", type=argtypes.positive("s"), default=0.1, help="print interval, s (default 0.1)"
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        type=argtypes.OutputFolder("session recording"),
        help="record a session (frames + CSV + meta) to DIR",
    )
    p.add_argument(
        "--fps",
        type=argtypes.positive("frames per second"),
        default=None,
        help="camera rate for --record (default: rig camera fps)",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="noise seed (default 0)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import math

    import numpy as np

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.sim import SimBackend

    sim = SimBackend(robot=args.robot, rig=args.rig, seed=args.seed)
    x, y, th = args.pose
    check_pose_in_dish(args.pose, sim.rig.dish.radius_m)
    try:
        sim.reset(pose=(x * 1e-6, y * 1e-6, math.radians(th)))
        sim.set_currents(args.currents)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    fps = args.fps or sim.rig.camera.fps
    period = sim.timestep_s * max(1, round(1 / fps / sim.timestep_s))
    recorder = None
    if args.record:
        from ufsmm_sim.session import SessionWriter

        recorder = SessionWriter(
            args.record, sim=sim, source="twin", command=" ".join(["ufsmm-sim twin"])
        )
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
                recorder.write(sim.grab_frame(), st)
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


def check_pose_in_dish(pose_um_deg, radius_m: float) -> None:
    """Refuse a ``--pose`` (um, degrees) outside the dish, in the units the user typed."""
    import math

    from ufsmm_sim.errors import ConfigError

    x, y, th = pose_um_deg
    r_um, lim_um = math.hypot(x, y), radius_m * 1e6
    if r_um > lim_um:
        raise ConfigError(
            f"--pose {x:g},{y:g},{th:g}: {r_um:.0f} um from the dish centre lies outside the "
            f"dish; allowed: a position within {lim_um:.0f} um of the centre"
        )
