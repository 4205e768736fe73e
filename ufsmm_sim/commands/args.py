"""Argument value types shared by every ``ufsmm-sim`` subcommand, and the parser class.

Every numeric or path option of the command line takes its ``type=`` from here, so the same
mistake gets the same message in every command. A type is called by argparse with the text
the user typed and either returns the value or raises :class:`argparse.ArgumentTypeError`;
argparse prefixes the message with ``argument --NAME:`` and :class:`ArgumentParser` prints it
as one line and exits with status 2. Every message has the same shape::

    ufsmm-sim track: error: argument --fps: '0' is out of range; allowed: a finite number
    > 0 (frames per second) (see 'ufsmm-sim track --help')

that is: what was typed, what is wrong with it, ``allowed:`` and what would be accepted, in
the units the option's name and help use (um, degrees, uN, s; never the SI values the
command converts them to).

Each type has a ``kind`` (``"number"``, ``"numbers"``, ``"integer"``, ``"robot"``,
``"names"``, ``"file"``, ``"folder"``, ``"file or folder"``, ``"output file"``,
``"output folder"``, ``"scenario"``) so that tests can sweep every option by what it takes.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

# argparse reads a value that starts with '-' as an option unless it looks like a negative
# number, and its own test (^-\d+$|^-\d*\.\d+$) misses "-800,0,0" and "-inf": those failed
# with "expected one argument". No option of this CLI looks like a number, so anything
# starting with -DIGIT, -.DIGIT, -inf or -nan is a value here.
CAMERA_ALLOWED = "a camera device index (0, 1, ...), a video file or a folder of PNG frames"
"""What ``--camera`` of ``scenario`` and ``teleop`` takes (checked when the camera opens)."""

NEGATIVE_VALUE = re.compile(r"^-\.?\d|^-(inf|nan)", re.IGNORECASE)


class ArgumentParser(argparse.ArgumentParser):
    """The CLI's parser: negative values after a flag (``--pose -800,0,0``) are values, and an
    error is one line on stderr (``PROG: error: MESSAGE (see 'PROG --help')``), exit 2.

    Subparsers made by :meth:`add_subparsers` are of this class too.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # the attribute argparse consults in _parse_optional (CPython 3.11-3.13); tested in
        # tests/test_cli.py, so a Python that renames it fails a test instead of the user
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message: str):
        one_line = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {one_line} (see '{self.prog} --help')\n")


def _fail(text: str, problem: str, allowed: str):
    raise argparse.ArgumentTypeError(f"{text!r} {problem}; allowed: {allowed}")


def _bounds(gt=None, ge=None, lt=None, le=None) -> str:
    parts = []
    if gt is not None:
        parts.append(f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if lt is not None:
        parts.append(f"< {lt:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    return " and ".join(parts)


def _in_bounds(v: float, gt=None, ge=None, lt=None, le=None) -> bool:
    return (
        (gt is None or v > gt)
        and (ge is None or v >= ge)
        and (lt is None or v < lt)
        and (le is None or v <= le)
    )


class Real:
    """A finite number, optionally bounded; ``unit`` is shown in messages (``"uN"``).

    NaN and inf are always rejected: no option of this CLI means anything by them.
    """

    kind = "number"

    def __init__(self, unit: str = "", *, gt=None, ge=None, lt=None, le=None) -> None:
        self.unit, self.gt, self.ge, self.lt, self.le = unit, gt, ge, lt, le

    def allowed(self) -> str:
        b = _bounds(self.gt, self.ge, self.lt, self.le)
        return f"a finite number{' ' + b if b else ''}{f' ({self.unit})' if self.unit else ''}"

    def __call__(self, text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            _fail(text, "is not a number", self.allowed())
        if not math.isfinite(v):
            _fail(text, "is not a finite number", self.allowed())
        if not _in_bounds(v, self.gt, self.ge, self.lt, self.le):
            _fail(text, "is out of range", self.allowed())
        return v

    def __repr__(self) -> str:  # argparse names the type in some messages
        return f"Real({self.allowed()!r})"


def positive(unit: str = "") -> Real:
    """A finite number > 0 (a rate, a duration, a threshold)."""
    return Real(unit, gt=0)


def non_negative(unit: str = "") -> Real:
    """A finite number >= 0 (a noise level, a blur)."""
    return Real(unit, ge=0)


class Int:
    """An integer (written without a decimal point), optionally bounded."""

    kind = "integer"

    def __init__(self, what: str = "", *, ge=None, le=None) -> None:
        self.what, self.ge, self.le = what, ge, le

    def allowed(self) -> str:
        b = _bounds(ge=self.ge, le=self.le)
        return f"an integer{' ' + b if b else ''}{f' ({self.what})' if self.what else ''}"

    def __call__(self, text: str) -> int:
        try:
            v = int(text.strip())
        except ValueError:
            _fail(text, "is not an integer", self.allowed())
        if not _in_bounds(v, ge=self.ge, le=self.le):
            _fail(text, "is out of range", self.allowed())
        return v

    def __repr__(self) -> str:
        return f"Int({self.allowed()!r})"


def non_negative_int(what: str = "") -> Int:
    """An integer >= 0 (a seed)."""
    return Int(what, ge=0)


class RobotId:
    """A robot id of the catalog (Table I); the catalog is read when the option is given."""

    kind = "robot"

    def allowed(self) -> str:
        from ufsmm_sim.catalog import robot_ids

        return f"a robot id of the catalog, one of {robot_ids()}"

    def __call__(self, text: str) -> int:
        from ufsmm_sim.catalog import robot_ids

        try:
            v = int(text.strip())
        except ValueError:
            _fail(text, "is not a robot id", self.allowed())
        if v not in robot_ids():
            _fail(text, "is not in the catalog", self.allowed())
        return v

    def __repr__(self) -> str:
        return "RobotId()"


class Reals:
    """Comma-separated numbers, one per name in ``names`` (the metavar, e.g. ``X_UM,Y_UM``).

    Parameters
    ----------
    names : sequence of str
        One name per value, with its unit in the name (``X_UM``, ``THETA_DEG``).
    units : sequence of str
        The unit of each value, for messages (``"um"``, ``"degrees"``).
    example : str
        A valid value shown in messages and help (``"-800,0,90"``).
    integer : bool
        Values must be integers (returned as int).
    gt, ge : float, optional
        Lower bound on every value (None: any sign).
    positive_from : int, optional
        Values from this index on must be > 0 (``--roi``'s width and height).
    increasing : bool
        Values must increase strictly (``--bounds LO,HI``).
    """

    kind = "numbers"

    def __init__(
        self,
        names: Sequence[str],
        units: Sequence[str],
        example: str,
        *,
        integer: bool = False,
        gt=None,
        ge=None,
        positive_from: int | None = None,
        increasing: bool = False,
    ) -> None:
        self.names, self.units, self.example = tuple(names), tuple(units), example
        self.integer, self.gt, self.ge = integer, gt, ge
        self.positive_from, self.increasing = positive_from, increasing
        self.metavar = ",".join(self.names)

    def allowed(self) -> str:
        n = len(self.names)
        what = "integers" if self.integer else "finite numbers"
        b = _bounds(self.gt, self.ge)
        extra = [f"each {b}"] if b else []
        if self.positive_from is not None:
            extra.append(f"{','.join(self.names[self.positive_from :])} > 0")
        if self.increasing:
            extra.append(" < ".join(self.names))
        units = ", ".join(self.units)
        return (
            f"{n} comma-separated {what} {self.metavar} ({units})"
            + (f", {', '.join(extra)}" if extra else "")
            + f", e.g. {self.example}"
        )

    def __call__(self, text: str) -> list:
        items = text.split(",")
        if len(items) != len(self.names):
            _fail(text, f"has {len(items)} value(s), not {len(self.names)}", self.allowed())
        vals: list = []
        for name, item in zip(self.names, items, strict=True):
            try:
                v = int(item.strip()) if self.integer else float(item)
            except ValueError:
                _fail(
                    text,
                    f"has {name} = {item!r}, not {'an integer' if self.integer else 'a number'}",
                    self.allowed(),
                )
            if not math.isfinite(v):
                _fail(text, f"has {name} = {item!r}, not a finite number", self.allowed())
            if not _in_bounds(v, self.gt, self.ge):
                _fail(text, f"has {name} = {item!r}, out of range", self.allowed())
            vals.append(v)
        if self.positive_from is not None and not all(v > 0 for v in vals[self.positive_from :]):
            _fail(text, "is out of range", self.allowed())
        if self.increasing and not all(a < b for a, b in zip(vals, vals[1:], strict=False)):
            _fail(text, "is not increasing", self.allowed())
        return vals

    def __repr__(self) -> str:
        return f"Reals({self.metavar!r})"


class Names:
    """Comma-separated names, each one of ``choices`` (``--params a,b``); returns a list."""

    kind = "names"

    def __init__(self, choices: Sequence[str]) -> None:
        self.choices = tuple(choices)

    def allowed(self) -> str:
        return f"comma-separated names from {', '.join(self.choices)}"

    def __call__(self, text: str) -> list[str]:
        names = [n.strip() for n in text.split(",") if n.strip()]
        if not names:
            _fail(text, "names nothing", self.allowed())
        bad = [n for n in names if n not in self.choices]
        if bad:
            _fail(text, f"has unknown name(s) {', '.join(bad)}", self.allowed())
        if len(set(names)) != len(names):
            _fail(text, "names one twice", self.allowed())
        return names

    def __repr__(self) -> str:
        return f"Names({self.choices!r})"


# ---------------------------------------------------------------------------------- paths


def _nonempty(text: str, allowed: str) -> Path:
    if not text.strip():
        _fail(text, "is an empty path", allowed)
    return Path(text)


class ExistingFile:
    """The path of an existing file (``what`` names it: ``"rig YAML"``); returns the text."""

    kind = "file"

    def __init__(self, what: str = "file") -> None:
        self.what = what

    def allowed(self) -> str:
        return f"an existing file ({self.what})"

    def __call__(self, text: str) -> str:
        p = _nonempty(text, self.allowed())
        if p.is_dir():
            _fail(text, "is a folder", self.allowed())
        if not p.is_file():
            _fail(text, "does not exist" if not p.exists() else "is not a file", self.allowed())
        if not os.access(p, os.R_OK):
            _fail(text, "cannot be read (permission)", self.allowed())
        return text

    def __repr__(self) -> str:
        return f"ExistingFile({self.what!r})"


class ExistingFolder:
    """The path of an existing folder (``what``: ``"session folder"``); returns the text."""

    kind = "folder"

    def __init__(self, what: str = "folder") -> None:
        self.what = what

    def allowed(self) -> str:
        return f"an existing folder ({self.what})"

    def __call__(self, text: str) -> str:
        p = _nonempty(text, self.allowed())
        if not p.is_dir():
            _fail(text, "is a file" if p.exists() else "does not exist", self.allowed())
        return text

    def __repr__(self) -> str:
        return f"ExistingFolder({self.what!r})"


class ExistingPath:
    """An existing file or folder (``track``'s video file or image folder)."""

    kind = "file or folder"

    def __init__(self, what: str) -> None:
        self.what = what

    def allowed(self) -> str:
        return f"an existing {self.what}"

    def __call__(self, text: str) -> str:
        p = _nonempty(text, self.allowed())
        if not p.exists():
            _fail(text, "does not exist", self.allowed())
        return text

    def __repr__(self) -> str:
        return f"ExistingPath({self.what!r})"


def _creatable(text: str, p: Path, allowed: str) -> None:
    """The nearest existing ancestor of ``p`` must be a writable folder (the command makes
    the missing folders in between)."""
    a = p.parent
    while not a.exists() and a != a.parent:
        a = a.parent
    a = a if str(a) else Path(".")
    if not a.is_dir():
        _fail(text, f"is inside {str(a)!r}, which is a file", allowed)
    if not os.access(a, os.W_OK):
        _fail(text, f"cannot be written ({str(a)!r} is not writable)", allowed)


class OutputFile:
    """A file to write: not an existing folder, in a folder that exists or can be made;
    ``suffixes`` (e.g. ``(".png",)``) restricts the extension. Returns the text."""

    kind = "output file"

    def __init__(self, what: str = "file", suffixes: Sequence[str] = ()) -> None:
        self.what, self.suffixes = what, tuple(suffixes)

    def allowed(self) -> str:
        ext = f" ending in {' or '.join(self.suffixes)}" if self.suffixes else ""
        return f"a file path{ext} to write ({self.what}), not a folder"

    def __call__(self, text: str) -> str:
        p = _nonempty(text, self.allowed())
        if p.is_dir() or text.endswith(("/", os.sep)):
            _fail(text, "is a folder", self.allowed())
        if self.suffixes and p.suffix.lower() not in self.suffixes:
            _fail(text, f"does not end in {' or '.join(self.suffixes)}", self.allowed())
        _creatable(text, p, self.allowed())
        return text

    def __repr__(self) -> str:
        return f"OutputFile({self.what!r})"


class OutputFolder:
    """A folder to write into: an existing folder or one that can be made, not a file."""

    kind = "output folder"

    def __init__(self, what: str = "output folder") -> None:
        self.what = what

    def allowed(self) -> str:
        return f"a folder to write into ({self.what}), existing or new, not a file"

    def __call__(self, text: str) -> str:
        p = _nonempty(text, self.allowed())
        if p.exists() and not p.is_dir():
            _fail(text, "is a file", self.allowed())
        if p.is_dir():
            if not os.access(p, os.W_OK):
                _fail(text, "cannot be written (permission)", self.allowed())
        else:
            _creatable(text, p, self.allowed())
        return text

    def __repr__(self) -> str:
        return f"OutputFolder({self.what!r})"


class ScenarioFile:
    """A scenario YAML path, or a shipped scenario's bare name (``transport``, with or without
    ``.yaml``); returns the resolved path as text. The file's contents are checked when the
    command loads it (:func:`ufsmm_sim.scenario_spec.load_scenario`)."""

    kind = "scenario"

    def allowed(self) -> str:
        from ufsmm_sim.scenario_spec import shipped_scenarios

        names = ", ".join(n.removesuffix(".yaml") for n in shipped_scenarios())
        return f"a scenario YAML file, or a shipped scenario's name ({names})"

    def __call__(self, text: str) -> str:
        from ufsmm_sim.errors import ConfigError
        from ufsmm_sim.scenario_spec import resolve_scenario_path

        _nonempty(text, self.allowed())
        try:
            return str(resolve_scenario_path(text))
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    def __repr__(self) -> str:
        return "ScenarioFile()"
