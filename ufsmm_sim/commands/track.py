"""``ufsmm-sim track SOURCE``: frames (video, image folder or a recorded session) -> forces.

With a session folder as SOURCE the robot and camera come from its ``meta.json``, and
``--write-session`` puts the readings into the session's ``track_*`` columns, which
``compare`` and ``fit`` then use (a rig session is never fitted against anything else).
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "track",
        help="measure forces from a video, an image folder or a session",
        description="Run a tracker over frames and write the forces as CSV; with a session "
        "folder as SOURCE, --write-session fills the session's track_* columns instead (or "
        "as well).",
    )
    p.add_argument(
        "source", help="video file, folder of PNG/TIFF frames (sorted by name), or a session"
    )
    p.add_argument(
        "--robot", type=int, default=None, help="catalog robot 1-7 (default: the session's)"
    )
    p.add_argument(
        "--tracker",
        choices=["color", "feature"],
        default="color",
        help="colour fiducials (the product) or SIFT + SSD templates (the paper's baseline)",
    )
    p.add_argument("--threshold", type=float, default=20.0, help="force-guiding threshold, uN")
    p.add_argument("--fps", type=float, default=40.0, help="frame rate if the source has none")
    p.add_argument("--out", default=None, help="forces CSV")
    p.add_argument(
        "--write-session",
        action="store_true",
        help="SOURCE is a session: write the readings into its frames.csv track_* columns",
    )
    p.add_argument("--overlay", help="overlay video (mp4)")
    p.set_defaults(func=run)


def _make_tracker(kind: str, robot, camera):
    if kind == "feature":
        from ufsmm_sim.tracking.feature import FeatureTracker

        return FeatureTracker(robot, camera)
    from ufsmm_sim.tracking.color import ColorTracker

    return ColorTracker(robot, camera)


def run(args) -> int:
    import csv
    from pathlib import Path

    import cv2

    from ufsmm_sim.catalog import load_rig
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.tracking.overlay import draw_overlay
    from ufsmm_sim.tracking.reading import CSV_COLUMNS
    from ufsmm_sim.tracking.sources import open_source

    is_session = (Path(args.source) / "meta.json").is_file()
    if args.write_session and not is_session:
        raise ConfigError(f"--write-session: {args.source} is not a session folder (no meta.json)")
    if not args.out and not args.write_session:
        raise ConfigError("give --out FORCES.csv, or --write-session for a session folder")
    if is_session:
        from ufsmm_sim.session import SessionReader
        from ufsmm_sim.twin.replay import _camera_from_meta, _robot_from_meta

        rd = SessionReader(args.source)
        robot = _robot_from_meta(rd.meta, str(rd.path))
        if args.robot is not None and args.robot != robot.robot_id:
            raise ConfigError(
                f"--robot {args.robot} but the session {args.source} was recorded with robot "
                f"{robot.robot_id}"
            )
        camera = _camera_from_meta(rd.meta)
        frames = rd.frames()
    else:
        if args.robot is None:
            raise ConfigError("--robot N is required unless SOURCE is a session folder")
        robot, camera = args.robot, load_rig().camera
        try:
            frames = open_source(args.source, fps=args.fps)
        except (FileNotFoundError, OSError) as exc:
            raise ConfigError(str(exc)) from exc
    tracker = _make_tracker(args.tracker, robot, camera)
    writer = None
    readings = []
    n_ok = n = 0
    for frame in frames:
        r = tracker.update(frame)
        readings.append((frame, r))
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
    if writer is not None:
        writer.release()
    if args.out:
        with open(args.out, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for _f, r in readings:
                w.writerow(r.to_row())
        print(f"{n} frames, {n_ok} with a force -> {args.out}")
    if args.write_session:
        from ufsmm_sim.session import write_session_tracks

        row_of = {int(r["frame"]): i for i, r in enumerate(rd.rows)}
        by_row = {row_of[f.index]: r for f, r in readings}
        name = type(tracker).__module__ + "." + type(tracker).__name__
        write_session_tracks(args.source, by_row, name)
        print(f"{n} frames, {n_ok} with a force -> {Path(args.source) / 'frames.csv'}")
    return 0 if n else 1
