"""``ufsmm-sim generate KIND --seed S --out FILE.yaml``: a random feasible assembly layout."""

from __future__ import annotations

from ufsmm_sim.commands.args import OutputFile, non_negative_int
from ufsmm_sim.layouts import KINDS


def register(sub) -> None:
    p = sub.add_parser(
        "generate",
        help="write a random feasible assembly layout (an ordinary scenario file)",
        description="Draw a layout of KIND for SEED (the same pair always gives the same "
        "file), keep it only if it passes the scenario geometry checks and the planner finds "
        "every push and route, and write it as a scenario file that `ufsmm-sim scenario` "
        "runs. Ranges: see the README (Generated layouts). Exit status: 0 written, 1 no "
        "feasible draw, 2 invalid input.",
    )
    p.add_argument("kind", choices=KINDS, help="layout kind")
    p.add_argument(
        "--seed", type=non_negative_int("layout and run seed"), default=0, help="seed, >= 0"
    )
    p.add_argument(
        "--out",
        type=OutputFile("scenario file", suffixes=(".yaml", ".yml")),
        required=True,
        help="scenario file to write (.yaml)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import sys
    from pathlib import Path

    from ufsmm_sim.layouts import LayoutError, draw_layout, to_yaml

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        doc = draw_layout(args.kind, args.seed)
    except LayoutError as exc:
        print(f"ufsmm-sim generate: {exc}", file=sys.stderr)
        return 1
    out.write_text(to_yaml(doc))
    print(
        f"{out}: {doc['description']}; robot {doc['robot']}, threshold {doc['threshold_uN']:g} uN "
        f"({doc['threshold_axis']}); run it with: ufsmm-sim scenario {out}"
    )
    return 0
