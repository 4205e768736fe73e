"""``ufsmm-sim track SOURCE``: frames (video, image folder or a recorded session) -> forces.

With a session folder as SOURCE the robot and camera come from its ``meta.json``, and
``--write-session`` puts the readings into the session's ``track_*`` columns, which
``compare`` and ``fit`` then use (a rig session is never fitted against anything else).
"""

from __future__ import annotations

from ufsmm_sim.commands import args as argtypes


def register(sub) -> None:
    p = sub.add_parser(
        "track",
        help="measure forces from a video or an image folder",
        description="Track robot N's colour fiducials (or SIFT features) in every frame of a "
        "video file or a folder of PNG/TIFF frames (sorted by name) and write one CSV row per "
        "frame: frame, t_s, ok, fx_uN, fy_uN, dx_um, dy_um, x_px, y_px, theta_deg, quality. "
        "The first frames record the undeflected baseline. A frame without a force (baseline, "
        "fiducials not found, an unreadable image file) is a row with ok = 0; unreadable files "
        "are named on stderr. With a recorded session as SOURCE, robot and camera come from "
        "its meta.json and --write-session fills its track_* columns (what compare and fit "
        "read). Exit status: 0 when frames were read, 1 when none, 2 invalid input.",
    )
    p.add_argument(
        "source",
        metavar="SOURCE",
        type=argtypes.ExistingPath("video file, folder of PNG/TIFF frames or session folder"),
        help="video file, folder of PNG/TIFF frames (sorted by name), or a session folder",
    )
    p.add_argument(
        "--robot",
        type=argtypes.RobotId(),
        default=None,
        help="catalog robot 1-7 (required unless SOURCE is a session: then its robot)",
    )
    p.add_argument(
        "--tracker",
        choices=["color", "feature"],
        default="color",
        help="colour fiducials (the product) or SIFT + SSD templates (the paper's baseline)",
    )
    p.add_argument(
        "--threshold",
        type=argtypes.positive("uN"),
        default=20.0,
        help="force threshold of the overlay's green/red readout, uN (default 20)",
    )
    p.add_argument(
        "--fps",
        type=argtypes.positive("frames per second"),
        default=40.0,
        help="frame rate if the source has none (default 40)",
    )
    p.add_argument(
        "--out",
        default=None,
        type=argtypes.OutputFile("forces CSV"),
        help="forces CSV (required unless --write-session)",
    )
    p.add_argument(
        "--write-session",
        action="store_true",
        help="SOURCE is a session: write the readings into its frames.csv track_* columns",
    )
    p.add_argument(
        "--overlay",
        type=argtypes.OutputFile("overlay video", suffixes=(".mp4",)),
        help="overlay video (mp4)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import csv
    import sys
    from pathlib import Path

    import cv2

    from ufsmm_sim.catalog import load_rig
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.tracking.color import ColorTracker
    from ufsmm_sim.tracking.overlay import draw_overlay
    from ufsmm_sim.tracking.reading import CSV_COLUMNS, failed
    from ufsmm_sim.tracking.sources import UnreadableFrame, open_source

    is_session = (Path(args.source) / "meta.json").is_file()
    if args.write_session and not is_session:
        raise ConfigError(
            f"--write-session: {args.source} is not a session folder (it has no meta.json)"
        )
    if not args.out and not args.write_session:
        raise ConfigError("give --out FORCES.csv, or --write-session with a session folder")
    rd = None
    if is_session:
        from ufsmm_sim.session import SessionReader
        from ufsmm_sim.twin.replay import _camera_from_meta, _robot_from_meta

        rd = SessionReader(args.source)
        robot = _robot_from_meta(rd.meta, str(rd.path))
        if args.robot is not None and args.robot != robot.robot_id:
            raise ConfigError(
                f"--robot {args.robot}: the session {args.source} was recorded with robot "
                f"{robot.robot_id}"
            )
        camera = _camera_from_meta(rd.meta)
        src = rd.frames()
    else:
        if args.robot is None:
            raise ConfigError("--robot N is required unless SOURCE is a session folder")
        robot, camera = args.robot, load_rig().camera
        try:
            src = open_source(args.source, fps=args.fps, unreadable="mark")
        except (OSError, ValueError) as exc:  # no images, not a video, a bad frames.csv
            raise ConfigError(str(exc)) from exc
    if args.tracker == "feature":
        from ufsmm_sim.tracking.feature import FeatureTracker

        tracker = FeatureTracker(robot, camera)
    else:
        tracker = ColorTracker(robot, camera)
    writer = None
    readings = {}
    n_ok = n = n_bad = 0
    fh = None
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        fh = open(args.out, "w", newline="")  # noqa: SIM115 - closed below
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
    try:
        for frame in src:
            if isinstance(frame, UnreadableFrame):  # a not-ok row; the run goes on
                print(f"track: frame {frame.index}: {frame.reason}", file=sys.stderr)
                if fh is not None:
                    w.writerow(failed(frame.index, frame.t_s, frame.reason).to_row())
                n += 1
                n_bad += 1
                continue
            r = tracker.update(frame)
            readings[frame.index] = r
            if fh is not None:
                w.writerow(r.to_row())
            n += 1
            n_ok += r.ok
            if args.overlay:
                img = draw_overlay(frame.rgb, r, args.threshold, origin_px=frame.origin_px)
                if writer is None:
                    h, wd = img.shape[:2]
                    fourcc = cv2.VideoWriter_fourcc(*"mp4v")
                    writer = cv2.VideoWriter(args.overlay, fourcc, args.fps, (wd, h))
                    if not writer.isOpened():
                        raise ConfigError(f"cannot open overlay video {args.overlay} (mp4v)")
                writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    finally:
        if fh is not None:
            fh.close()
        if writer is not None:
            writer.release()
    bad = f" ({n_bad} unreadable)" if n_bad else ""
    if args.out:
        print(f"{n} frames{bad}, {n_ok} with a force -> {args.out}")
    if args.write_session:
        from ufsmm_sim.session import write_session_tracks

        row_of = {int(r["frame"]): i for i, r in enumerate(rd.rows)}
        name = type(tracker).__module__ + "." + type(tracker).__name__
        write_session_tracks(args.source, {row_of[k]: r for k, r in readings.items()}, name)
        print(f"{n} frames, {n_ok} with a force -> {Path(args.source) / 'frames.csv'} (track_*)")
    return 0 if n > n_bad else 1
