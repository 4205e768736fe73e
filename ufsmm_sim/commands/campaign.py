"""``ufsmm-sim campaign``: generated layouts run in parallel (process pool or Ray), scored."""

from __future__ import annotations

import argparse
import re

from ufsmm_sim.commands.args import Int, Names, OutputFolder
from ufsmm_sim.layouts import KINDS


class SeedRange:
    """``A:B`` (seeds A to B-1), ``S`` or ``S1,S2,...``, seeds >= 0; returns the list."""

    kind = "seed range"

    def allowed(self) -> str:
        return "A:B for seeds A to B-1 (0 <= A < B), a seed, or a comma list of seeds >= 0"

    def __call__(self, text: str) -> list[int]:
        from ufsmm_sim.campaign import parse_seeds
        from ufsmm_sim.errors import ConfigError

        try:
            return parse_seeds(text)
        except ConfigError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a seed range; allowed: {self.allowed()}"
            ) from None


class RayAddress:
    """Where Ray runs: ``auto`` (a running cluster), ``local`` or ``HOST:PORT``."""

    kind = "ray address"

    def allowed(self) -> str:
        return "auto (a running cluster: ray start --head), local, or HOST:PORT"

    def __call__(self, text: str) -> str:
        t = text.strip()
        if t in ("auto", "local") or re.fullmatch(r"[A-Za-z0-9_.\-]+:\d{1,5}", t):
            return t
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Ray address; allowed: {self.allowed()}"
        )


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="run many generated layouts in parallel and report success rates",
        description="For every kind and seed, draw the layout (as `ufsmm-sim generate`), run "
        "it with that seed and score it; write campaign.json (runs, aggregate with 95%% Wilson "
        "intervals), campaign.md and campaign.png to --out, and keep failing runs' folders "
        "under --out/runs/ for replay. Runs use every local core by default, or a Ray "
        "cluster with --ray (start one with `ray start --head`, then --ray auto). Exit "
        "status: 0 every run succeeded, 1 some failed, 2 invalid input.",
    )
    p.add_argument(
        "--kinds",
        type=Names((*KINDS, "all")),
        default=["all"],
        help="comma list of layout kinds, or all (default): " + ", ".join(KINDS),
    )
    p.add_argument(
        "--seeds",
        type=SeedRange(),
        default=list(range(20)),
        help="A:B: seeds A to B-1 (default 0:20)",
    )
    p.add_argument(
        "--workers",
        type=Int("local processes", ge=1),
        default=None,
        help="local processes (default: all cores)",
    )
    p.add_argument(
        "--ray",
        type=RayAddress(),
        default=None,
        metavar="ADDRESS",
        help="run on Ray: auto (a running cluster), HOST:PORT, or local (a private local instance)",
    )
    p.add_argument(
        "--out", type=OutputFolder("campaign outputs"), required=True, help="output folder"
    )
    p.add_argument("--video", action="store_true", help="write each run's overlay video")
    p.add_argument(
        "--keep-passing", action="store_true", help="keep passing runs' full folders too"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ufsmm_sim.campaign import run_campaign

    kinds = list(KINDS) if "all" in args.kinds else list(args.kinds)
    seeds = args.seeds
    total = len(kinds) * len(seeds)
    bar = None
    progress = None
    if not args.quiet:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(
            TextColumn("[bold]campaign"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        bar.start()
        task = bar.add_task("runs", total=total)

        def progress(done, n):
            bar.update(task, completed=done)

    try:
        c = run_campaign(
            kinds,
            seeds,
            args.out,
            workers=args.workers,
            ray_address=args.ray,
            progress=progress,
            video=args.video,
            keep_passing=args.keep_passing,
        )
    finally:
        if bar is not None:
            bar.stop()
    from rich.console import Console
    from rich.table import Table

    agg = c["aggregate"]
    t = Table(
        title=f"campaign: {total} runs, {c['engine']} x {c['parallelism']}, {c['wall_time_s']:.0f} s"
    )
    for col in ("kind", "success", "95% interval", "with violations", "error p90 (um)"):
        t.add_column(col)
    for k, g in [*agg["by_kind"].items(), ("all", agg["overall"])]:
        pe = g["placement_error_um"]
        t.add_row(
            k,
            f"{g['successes']}/{g['runs']}",
            f"{100 * g['ci95'][0]:.1f}-{100 * g['ci95'][1]:.1f}%",
            str(g["runs_with_violations"]),
            "-" if not pe else f"{pe['p90']:.1f}",
        )
    Console().print(t)
    print(f"wrote {args.out}/campaign.json, campaign.md, campaign.png")
    return 0 if agg["overall"]["successes"] == total else 1
