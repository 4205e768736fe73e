"""``ufsmm-sim`` command line: a thin dispatcher.

Each subcommand lives in :mod:`ufsmm_sim.commands` as a module with
``register(subparsers) -> None`` that adds its parser and sets ``func`` (called with the parsed
namespace, returning the exit status). Heavy imports stay inside those functions so that
``ufsmm-sim --help`` is fast.

Exit status: 0 success, 1 task failure, 2 invalid input (bad file, bad argument).

Invalid input never ends in a traceback: argument values are checked by the shared types of
:mod:`ufsmm_sim.commands.args` (argparse exits 2 with one line), and a
:class:`~ufsmm_sim.errors.ConfigError` raised while a command runs (a bad file, a value out of
range for this robot or rig) is printed as one line, exit 2. A
:class:`~ufsmm_sim.errors.SafetyError` (the rig's port cannot be opened, the link or the board
failed; the coils were zeroed before it was raised) is one line too, exit 1, like ``rig check``.
Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ufsmm_sim import __version__
from ufsmm_sim.commands.args import ArgumentParser
from ufsmm_sim.errors import ConfigError, SafetyError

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
    parser = ArgumentParser(
        prog="ufsmm-sim",
        description="Digital twin of the uFSMM force-sensing magnetic microrobot rig.",
    )
    parser.add_argument("--version", action="version", version=f"ufsmm-sim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"ufsmm_sim.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # OpenCV's WARN lines ("can't open camera by index") would bury the one-line error; its
    # errors still print, and OPENCV_LOG_LEVEL set by the user wins
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"ufsmm-sim {_words(args)}: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except SafetyError as exc:  # the rig (or its port) failed; the coils were zeroed first
        print(
            f"ufsmm-sim {_words(args)}: rig stopped, coils at zero: {one_line(str(exc))}",
            file=sys.stderr,
        )
        return 1


def _words(args) -> str:
    return " ".join(w for w in (args.command, getattr(args, "rig_command", None)) if w)


def one_line(message: str) -> str:
    """``message`` on one line (a YAML or OS message may span several)."""
    return "; ".join(part.strip() for part in message.splitlines() if part.strip())


if __name__ == "__main__":
    sys.exit(main())
