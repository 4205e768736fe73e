"""``ufsmm-sim render``: one camera-twin frame of a robot at a given pose and deflection."""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes
from ufsmm_sim.commands.twin import POSE, check_pose_in_dish

DEFLECTION = argtypes.Reals(("DX_UM", "DY_UM"), ("um", "um"), "0,-20")
ROI = argtypes.Reals(
    ("COL0", "ROW0", "W", "H"), ("px",) * 4, "400,300,256,256", integer=True, ge=0, positive_from=2
)


def register(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render one camera frame of a robot at a pose and spring deflection",
        description="Render one overhead-camera frame of the twin with the robot at POSE and the "
        "spring set kinematically to DEFLECTION (no dynamics); writes OUT (PNG) and OUT with "
        ".json (the ground-truth record).",
    )
    p.add_argument(
        "--robot", default="3", type=argtypes.RobotId(), help="robot id of Table I (1-7), default 3"
    )
    p.add_argument(
        "--rig",
        default=None,
        type=argtypes.ExistingFile("rig YAML"),
        help="rig YAML file (default rig if omitted)",
    )
    p.add_argument(
        "--pose",
        default="0,0,0",
        type=POSE,
        metavar=POSE.metavar,
        help="um from the dish centre and heading in degrees, e.g. --pose -800,0,90 (negative "
        "values work after the flag)",
    )
    p.add_argument(
        "--deflection",
        default="0,0",
        type=DEFLECTION,
        metavar=DEFLECTION.metavar,
        help="spring deflection in the robot frame, um, e.g. --deflection 0,-20",
    )
    p.add_argument(
        "--noise",
        type=argtypes.non_negative("DN"),
        default=None,
        metavar="DN",
        help="read noise in DN (0 switches read and shot noise off; default: camera default)",
    )
    p.add_argument(
        "--blur",
        type=argtypes.non_negative("px"),
        default=None,
        metavar="SIGMA_PX",
        help="defocus blur sigma in px (default: camera default)",
    )
    p.add_argument(
        "--vignetting",
        type=argtypes.Real("fraction of light lost in the corners", ge=0, le=1),
        default=None,
        help="corner light loss 0-1 (default 0.12)",
    )
    p.add_argument("--bayer", action="store_true", help="add Bayer mosaic/demosaic artefacts")
    p.add_argument("--clean", action="store_true", help="no image effects at all (exact render)")
    p.add_argument(
        "--roi",
        default=None,
        type=ROI,
        metavar=ROI.metavar,
        help="render only this sensor window (px), e.g. --roi 400,300,256,256",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="noise seed (default 0)",
    )
    p.add_argument(
        "--out",
        required=True,
        type=argtypes.OutputFile("PNG image", suffixes=(".png",)),
        help="output PNG path (its .json truth is written beside it)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import math
    from pathlib import Path

    import cv2

    from ufsmm_sim.camera import CameraEffects
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.sim import SimBackend

    out = Path(args.out)
    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.geometry import check_deflection

    x, y, th = args.pose
    rig = load_rig(args.rig)
    check_pose_in_dish(args.pose, rig.dish.radius_m)
    dx, dy = args.deflection
    try:  # the hard stops, before anything is built (the same check as set_deflection)
        check_deflection(load_robot(args.robot), (dx * 1e-6, dy * 1e-6))
    except ValueError as exc:
        raise ConfigError(f"--deflection {dx:g},{dy:g}: {exc}") from exc
    sim = SimBackend(robot=args.robot, rig=rig, seed=args.seed)
    try:
        sim.reset(pose=(x * 1e-6, y * 1e-6, math.radians(th)))
        sim.set_deflection((dx * 1e-6, dy * 1e-6))
        eff = CameraEffects.clean() if args.clean else CameraEffects()
        changes = {}
        if args.noise is not None:
            changes["read_noise_dn"] = args.noise
            if args.noise == 0:
                changes["full_well_e"] = 0.0
        if args.blur is not None:
            changes["defocus_sigma_px"] = args.blur
        if args.vignetting is not None:
            changes["vignetting"] = args.vignetting
        if args.bayer:
            changes["bayer"] = True
        sim.camera.effects = eff
        sim.camera.set_effects(**changes)
        frame = sim.camera.grab(args.roi)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    truth = dict(frame.truth)
    truth["origin_px"] = list(frame.origin_px)
    truth["robot_id"] = sim.robot.robot_id
    truth["effects"] = {
        k: getattr(sim.camera.effects, k) for k in sim.camera.effects.__dataclass_fields__
    }
    out.with_suffix(".json").write_text(json.dumps(truth, indent=2, default=float))
    f = truth["probe_force_N"]
    print(
        f"wrote {out} ({frame.rgb.shape[1]}x{frame.rgb.shape[0]}) and {out.with_suffix('.json')}: "
        f"robot {sim.robot.robot_id} at {truth['robot_px'][0]:.1f},{truth['robot_px'][1]:.1f} px, "
        f"spring force {f[0] * 1e6:.2f},{f[1] * 1e6:.2f} uN"
    )
    sim.close()
    return 0
