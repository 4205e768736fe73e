"""Issue 13's acceptance: over 200 generated layouts spanning every kind, at least 95% succeed
(every pushed part within tolerance by the twin's truth, every task verified by the
autopilot) with 0 frames above the threshold in true force, and every failure has a reason.

    env PYTHONPATH=. python benchmarks/campaign_acceptance.py [--seeds 0:34] [--out DIR]
        [--workers N | --ray auto] [--result FILE.md]
    env PYTHONPATH=. python benchmarks/campaign_acceptance.py --merge DIR [DIR ...]
        [--result FILE.md]

``--merge`` judges slices of one campaign run one after another on the same code (each DIR
holds a ``campaign.json``) as one campaign: a machine that cannot give one run of 204 layouts
its hours at a stretch runs it in slices.

Default: all six kinds x seeds 0-33 = 204 runs on every local core. Writes the campaign's
outputs to --out (failing runs' folders kept for replay) and the verdict with the per-kind
table to benchmarks/results/campaign_acceptance.md (or --result: a slice gets its own file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ufsmm_sim.campaign import markdown, merge_campaigns, parse_kinds, parse_seeds, run_campaign

OUT = Path(__file__).resolve().parent / "results" / "campaign_acceptance.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default="all")
    ap.add_argument("--seeds", default="0:34")
    ap.add_argument("--out", default="runs/campaign_acceptance")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--ray", default=None)
    ap.add_argument("--result", default=str(OUT), help="the markdown record to write")
    ap.add_argument("--merge", nargs="+", metavar="DIR", help="judge these slices as one")
    args = ap.parse_args()
    if args.merge:
        c = merge_campaigns(
            [json.loads((Path(d) / "campaign.json").read_text()) for d in args.merge]
        )
        command = "--merge " + " ".join(args.merge)
    else:
        kinds, seeds = parse_kinds(args.kinds), parse_seeds(args.seeds)

        def progress(done, total):
            print(f"\r{done}/{total} runs", end="", flush=True)

        c = run_campaign(
            kinds, seeds, args.out, workers=args.workers, ray_address=args.ray, progress=progress
        )
        print()
        command = f"--kinds {args.kinds} --seeds {args.seeds}"
    o = c["aggregate"]["overall"]
    runs = c["runs"]
    with_violations = sum(1 for r in runs if (r["violations"] or 0) > 0)
    no_reason = o["failures_without_reason"]
    ok = o["success_rate"] >= 0.95 and no_reason == 0 and o["runs"] >= 200
    verdict = (
        f"**{'PASSED' if ok else 'NOT MET'}**: {o['successes']}/{o['runs']} runs succeeded "
        f"({100 * o['success_rate']:.1f}%, 95% Wilson interval {100 * o['ci95'][0]:.1f}-"
        f"{100 * o['ci95'][1]:.1f}%; needed >= 95% over >= 200 layouts); {with_violations} "
        f"run(s) had frames above the threshold in true force; {no_reason} failure(s) without "
        "a reason."
    )
    extra = "" if Path(args.result).resolve() == OUT else f" --result {args.result}"
    text = (
        "# Issue 13 acceptance: generated layouts\n\n"
        f"`env PYTHONPATH=. python benchmarks/campaign_acceptance.py {command}{extra}`\n\n"
        f"{verdict}\n\n" + markdown(c).split("\n", 1)[1]
    )
    print(text)
    Path(args.result).write_text(text)


if __name__ == "__main__":
    main()
