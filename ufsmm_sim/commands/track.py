"""``ufsmm-sim track SOURCE --robot N``: frames (video or image folder) -> forces CSV."""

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
        "are named on stderr. Exit status: 0 when frames were read, 1 when none, 2 invalid input.",
    )
    p.add_argument(
        "source",
        metavar="SOURCE",
        type=argtypes.ExistingPath("video file or folder of PNG/TIFF frames"),
        help="video file or folder of PNG/TIFF frames (sorted by name)",
    )
    p.add_argument("--robot", type=argtypes.RobotId(), required=True, help="catalog robot 1-7")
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
        "--out", required=True, type=argtypes.OutputFile("forces CSV"), help="forces CSV"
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

    try:
        src = open_source(args.source, fps=args.fps, unreadable="mark")
    except (OSError, ValueError) as exc:  # no images, not a video, a bad frames.csv
        raise ConfigError(str(exc)) from exc
    if args.tracker == "feature":
        from ufsmm_sim.tracking.feature import FeatureTracker

        tracker = FeatureTracker(args.robot, load_rig().camera)
    else:
        tracker = ColorTracker(args.robot, load_rig().camera)
    writer = None
    n_ok = n = n_bad = 0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for frame in src:
            if isinstance(frame, UnreadableFrame):  # a not-ok row; the run goes on
                print(f"track: frame {frame.index}: {frame.reason}", file=sys.stderr)
                w.writerow(failed(frame.index, frame.t_s, frame.reason).to_row())
                n += 1
                n_bad += 1
                continue
            r = tracker.update(frame)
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
    if writer is not None:
        writer.release()
    bad = f" ({n_bad} unreadable)" if n_bad else ""
    print(f"{n} frames{bad}, {n_ok} with a force -> {args.out}")
    return 0 if n > n_bad else 1
