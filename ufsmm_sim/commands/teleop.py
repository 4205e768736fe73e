"""``ufsmm-sim teleop``: the force-guided teleoperation console in the browser (issue 10)."""

from __future__ import annotations

import math

from ufsmm_sim.commands import args as argtypes

DEFAULT_SCENE_NOTE = (
    "default scene: a 150 um SU-8 square 1 mm ahead of the robot and a fixed wall 2.2 mm ahead"
)


def register(sub) -> None:
    p = sub.add_parser(
        "teleop",
        help="drive the twin or the rig from a browser with live video and force readout",
        description="Start a local web console (127.0.0.1 only, access token in the printed "
        "URL) that runs the twin or the rig in real time at the camera rate: live video with "
        "the tracked pose, force readout green below / red above the threshold, force plot, "
        "keyboard (arrows/WASD) and gamepad driving, STOP, optional force-limit assistance and "
        "session recording. The coils are zeroed within 200 ms when the page closes, its "
        "heartbeat stops, the video goes stale or tracking is lost. " + DEFAULT_SCENE_NOTE + ".",
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="FILE",
        type=argtypes.ScenarioFile(),
        help="scenario YAML (the scenario runner's format, or a shipped scenario's name): "
        "robot, start pose, threshold, parts and obstacles; its tasks are ignored",
    )
    p.add_argument(
        "--robot", type=argtypes.RobotId(), default=None, help="robot id 1-7 (default 3)"
    )
    p.add_argument(
        "--backend",
        choices=["sim", "rig"],
        default="sim",
        help="drive the twin (sim, default) or the real rig",
    )
    p.add_argument(
        "--port",
        default="8765",
        help="HTTP port of the console (default 8765; 0 = any free port). With --backend rig "
        "a serial URL here is taken as --rig-port",
    )
    p.add_argument(
        "--rig-port",
        default=None,
        help="rig: serial URL of the coil driver (/dev/ttyACM0, socket://h:p)",
    )
    p.add_argument(
        "--driver",
        choices=["ufsmm", "legacy"],
        default="ufsmm",
        help="rig: coil-driver protocol (default ufsmm)",
    )
    p.add_argument(
        "--camera", default="0", help="rig: camera (UVC index, video file or PNG folder)"
    )
    p.add_argument(
        "--rig",
        default=None,
        type=argtypes.ExistingFile("rig YAML"),
        help="rig YAML file (default: the shipped rig)",
    )
    p.add_argument(
        "--threshold",
        type=argtypes.positive("uN"),
        default=None,
        help="force threshold, uN (default: the scenario's, else 5)",
    )
    p.add_argument(
        "--max-request",
        type=argtypes.positive("uN"),
        default=60.0,
        help="largest force request, uN (default 60)",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        type=argtypes.OutputFolder("session recording"),
        help="record a session to DIR",
    )
    p.add_argument(
        "--seed",
        type=argtypes.non_negative_int("random seed"),
        default=0,
        help="camera-noise seed of the twin (default 0)",
    )
    p.set_defaults(func=run)


def load_scene_file(path):
    """Read a scenario file with the project's loader
    (:func:`ufsmm_sim.scenario_spec.load_scenario`; a shipped scenario's bare name works too)
    and return ``(SceneSpec, extra)`` where ``extra`` holds what the console takes from it:
    ``robot``, ``start_pose`` (SI, ``(x_m, y_m, theta_rad)``), ``threshold_uN`` and ``rig``
    (a rig file path or None). The console ignores the scenario's tasks and controller: the
    operator is the controller. (The console's earlier private SI scene format is gone.)"""
    from ufsmm_sim.scenario_spec import load_scenario

    sc = load_scenario(path)
    extra = {
        "robot": sc.robot,
        "start_pose": tuple(sc.start_pose),
        "threshold_uN": sc.threshold_N * 1e6,
        "rig": sc.rig,
    }
    return sc.scene, extra


def default_scene():
    from ufsmm_sim.scene import ObstacleSpec, PartSpec, SceneSpec

    return SceneSpec(
        parts=(PartSpec("square", "square", (150e-6,), (0.0, 1.0e-3, 0.0)),),
        obstacles=(ObstacleSpec("wall", (1.5e-3, 0.2e-3), (0.0, 2.2e-3, 0.0)),),
    )


def sim_factory(scene, rig=None, seed: int = 0, start_pose=None):
    """``factory(robot_id) -> Session`` for the twin (used by the CLI and the tests)."""
    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.sim import SimBackend
    from ufsmm_sim.teleop.console import Session

    rig_cfg = load_rig(rig) if not hasattr(rig, "coils") else rig

    def make(robot_id: int) -> Session:
        robot = load_robot(robot_id)
        sim = SimBackend(robot=robot, rig=rig_cfg, seed=seed, scene=scene)
        return Session(
            backend=sim,
            robot=robot,
            rig=rig_cfg,
            scene=scene,
            kind="twin",
            reset_pose=tuple(start_pose) if start_pose is not None else None,
        )

    return make


def rig_factory(port: str, driver: str, camera: str, rig=None, scene=None):
    """``(factory(robot_id) -> Session, backend)`` for the real rig: one RigBackend (one
    serial link) serves every robot choice; the command closes it at exit."""
    from pathlib import Path

    from ufsmm_sim.catalog import load_rig, load_robot
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.rig import camera as rigcam
    from ufsmm_sim.rig.backend import RigBackend
    from ufsmm_sim.scene import SceneSpec
    from ufsmm_sim.teleop.console import Session

    rig_cfg = load_rig(rig)
    try:
        cam = (
            rigcam.ReplayCamera(camera, fps=rig_cfg.camera.fps, loop=True, live_clock=True)
            if Path(camera).is_dir()
            else rigcam.VideoCaptureCamera(
                int(camera) if camera.isdigit() else camera, exposure_s=rig_cfg.camera.exposure_s
            )
        )
    except OSError as exc:  # the camera the user named cannot be opened
        raise ConfigError(
            f"--camera {camera!r}: {exc}; allowed: {argtypes.CAMERA_ALLOWED}"
        ) from None
    backend = RigBackend(port, driver=driver, camera=cam, rig=rig_cfg)

    def make(robot_id: int) -> Session:
        return Session(
            backend=backend,
            robot=load_robot(robot_id),
            rig=rig_cfg,
            scene=scene if scene is not None else SceneSpec(),
            kind="rig",
            close_backend=False,
        )

    return make, backend


def run(args) -> int:
    import time

    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.teleop.server import TeleopServer

    extra = {}
    if args.scenario:
        scene, extra = load_scene_file(args.scenario)
    else:
        scene = default_scene()
    robot = args.robot or int(extra.get("robot", 3))
    threshold = args.threshold or float(extra.get("threshold_uN", 5.0))
    if not (math.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"--threshold must be > 0 uN, got {threshold}")
    http_port, rig_port = 8765, args.rig_port
    if args.port.isdigit():
        http_port = int(args.port)
        if http_port > 65535:
            raise ConfigError(
                f"--port {args.port}: allowed: a TCP port 0-65535 (0 = any free port)"
            )
    elif args.backend == "rig" and rig_port is None:
        rig_port = args.port
    else:
        raise ConfigError(
            f"--port {args.port!r} is not a port number; allowed: a TCP port 0-65535 (a serial "
            "URL only with --backend rig)"
        )
    backend = None
    if args.backend == "rig":
        if not rig_port:
            raise ConfigError("--backend rig needs --rig-port URL (the coil driver's serial port)")
        factory, backend = rig_factory(
            rig_port, args.driver, args.camera, args.rig or extra.get("rig"), scene
        )
    else:
        factory = sim_factory(
            scene, args.rig or extra.get("rig"), args.seed, extra.get("start_pose")
        )
    server = TeleopServer(
        factory,
        robot=robot,
        threshold_uN=threshold,
        max_request_uN=args.max_request,
        port=http_port,
        record=args.record,
    )
    try:
        url = server.start()
        print(f"teleop console: {url}", flush=True)
        print("open it in a browser on this machine; Ctrl-C to quit", flush=True)
        while server.error is None:
            time.sleep(0.5)
        print(f"teleop: loop stopped: {server.error!r}")
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        server.stop()
        if backend is not None:
            backend.close()
        if args.record:
            print(f"session recorded in {args.record} (commands in {args.record}/commands.csv)")
