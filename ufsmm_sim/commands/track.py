"""``ufsmm-sim track SOURCE --robot N``: frames (video or image folder) -> forces CSV."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("track", help="measure forces from a video or an image folder")
    p.add_argument("source", help="video file or folder of PNG/TIFF frames (sorted by name)")
    p.add_argument("--robot", type=int, required=True, help="catalog robot 1-7")
    p.add_argument(
        "--tracker",
        choices=["color", "feature"],
        default="color",
        help="colour fiducials (the product) or SIFT + SSD templates (the paper's baseline)",
    )
    p.add_argument("--threshold", type=float, default=20.0, help="force-guiding threshold, uN")
    p.add_argument("--fps", type=float, default=40.0, help="frame rate if the source has none")
    p.add_argument("--out", required=True, help="forces CSV")
    p.add_argument("--overlay", help="overlay video (mp4)")
    p.set_defaults(func=run)


def run(args) -> int:
    import csv

    import cv2

    from ufsmm_sim.catalog import load_rig
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.tracking.color import ColorTracker
    from ufsmm_sim.tracking.overlay import draw_overlay
    from ufsmm_sim.tracking.reading import CSV_COLUMNS
    from ufsmm_sim.tracking.sources import open_source

    try:
        src = open_source(args.source, fps=args.fps)
    except (FileNotFoundError, OSError) as exc:
        raise ConfigError(str(exc)) from exc
    if args.tracker == "feature":
        from ufsmm_sim.tracking.feature import FeatureTracker

        tracker = FeatureTracker(args.robot, load_rig().camera)
    else:
        tracker = ColorTracker(args.robot, load_rig().camera)
    writer = None
    n_ok = n = 0
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for frame in src:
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
    print(f"{n} frames, {n_ok} with a force -> {args.out}")
    return 0 if n else 1
