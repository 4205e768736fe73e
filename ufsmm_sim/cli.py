"""``ufsmm-sim`` command line: a thin dispatcher.

Each subcommand lives in :mod:`ufsmm_sim.commands` as a module with
``register(subparsers) -> None`` that adds its parser and sets ``func`` (called with the parsed
namespace, returning the exit status). Heavy imports stay inside those functions so that
``ufsmm-sim --help`` is fast.

Exit status: 0 success, 1 task failure, 2 invalid input (bad file, bad argument).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ufsmm_sim import __version__
from ufsmm_sim.errors import ConfigError

# one module per line: parallel work adds lines without touching its neighbours
COMMAND_MODULES: tuple[str, ...] = (
    "scenario",
    "twin",
    "render",
    "track",
    "calibrate",
    "rig",
    "teleop",
    "compare",
    "fit",
    "generate",
    "campaign",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ufsmm-sim",
        description="Digital twin of the uFSMM force-sensing magnetic microrobot rig.",
    )
    parser.add_argument("--version", action="version", version=f"ufsmm-sim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"ufsmm_sim.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"ufsmm-sim {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
