"""Probe push data in and out: the rig's CSV format (see :mod:`ufsmm_sim.calibration`)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ufsmm_sim.errors import ConfigError

MIN_CONTACT_POINTS: int = 5
"""Fewest points in contact an axis (and a push's contact segment) may have."""

REQUIRED_COLUMNS: tuple[str, ...] = ("axis", "displacement_um", "force_uN")
OPTIONAL_COLUMNS: tuple[str, ...] = ("time_s", "session")
AXES: tuple[str, ...] = ("x", "y")

PRE_CONTACT, CONTACT, POST_KNEE = 0, 1, 2
LABEL_NAMES: tuple[str, ...] = ("pre_contact", "contact", "post_knee")

CATALOG_KEYS: tuple[str, ...] = (
    "spring_colour",
    "kx_N_per_m",
    "ky_N_per_m",
    "range_x_uN",
    "range_y_uN",
    "res_x_uN",
    "res_y_uN",
    "end_effector",
)


@dataclass(frozen=True)
class ProbeData:
    """Probe push readings, SI.

    Attributes
    ----------
    path : str
        Source file (for error messages).
    axis, session : ndarray of str, shape (n,)
    displacement_m, force_N : ndarray, shape (n,)
    time_s : ndarray, shape (n,), or None if the file has no ``time_s`` column.
    line : ndarray of int, shape (n,)
        1-based line number of each row in the file.
    """

    path: str
    axis: np.ndarray
    displacement_m: np.ndarray
    force_N: np.ndarray
    session: np.ndarray
    line: np.ndarray
    time_s: np.ndarray | None = None

    @property
    def has_sessions(self) -> bool:
        return len(set(self.session.tolist())) > 1


def _parse_float(text: str, path: str, lineno: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{path}:{lineno}: column {column}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"{path}:{lineno}: column {column}: {text!r} is not a finite number")
    return value


def parse_probe_csv(text: str, path: str = "<string>", axes: Sequence[str] = AXES) -> ProbeData:
    """Parse probe push CSV text (see the module docstring for the format).

    Parameters
    ----------
    text : str
        File contents.
    path : str
        Name used in error messages.
    axes : sequence of {"x", "y"}
        Axes that must be present; rows of other axes are ignored. The default requires both;
        pass ``("x",)`` or ``("y",)`` to calibrate one axis.

    Raises
    ------
    ConfigError
        Naming ``path:line`` and the problem: empty file, unknown/missing/duplicate column,
        wrong field count, unknown axis, non-numeric or non-finite value, empty session,
        no data rows, a requested axis without rows.
    """
    axes = tuple(axes)
    for a in axes:
        if a not in AXES:
            raise ConfigError(f"{path}: unknown axis {a!r} requested (allowed: x, y)")
    if not axes:
        raise ConfigError(f"{path}: no axis requested")
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    for lineno, raw in enumerate(io.StringIO(text), start=1):
        stripped = raw.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in next(csv.reader([stripped]))]
        if header is None:
            header = fields
            header_line = lineno
            seen: set[str] = set()
            for name in header:
                if name in seen:
                    raise ConfigError(f"{path}:{lineno}: duplicate column {name!r}")
                seen.add(name)
                if name not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
                    allowed = ", ".join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
                    raise ConfigError(
                        f"{path}:{lineno}: unknown column {name!r} (allowed: {allowed})"
                    )
            for name in REQUIRED_COLUMNS:
                if name not in seen:
                    raise ConfigError(f"{path}:{lineno}: missing required column {name!r}")
            continue
        if len(fields) != len(header):
            raise ConfigError(
                f"{path}:{lineno}: {len(fields)} fields, the header (line {header_line}) "
                f"has {len(header)}"
            )
        rows.append((lineno, fields))
    if header is None:
        raise ConfigError(f"{path}:1: empty file (expected header {','.join(REQUIRED_COLUMNS)})")
    if not rows:
        raise ConfigError(f"{path}:{header_line}: header but no data rows")

    col = {name: i for i, name in enumerate(header)}
    ax, disp, force, sess, lines, times = [], [], [], [], [], []
    for lineno, fields in rows:
        a = fields[col["axis"]].lower()
        if a not in AXES:
            raise ConfigError(
                f"{path}:{lineno}: column axis: {fields[col['axis']]!r} is not x or y"
            )
        d = _parse_float(fields[col["displacement_um"]], path, lineno, "displacement_um")
        f = _parse_float(fields[col["force_uN"]], path, lineno, "force_uN")
        t = _parse_float(fields[col["time_s"]], path, lineno, "time_s") if "time_s" in col else 0.0
        s = fields[col["session"]] if "session" in col else ""
        if "session" in col and not s:
            raise ConfigError(f"{path}:{lineno}: column session: empty value")
        if a not in axes:
            continue
        ax.append(a)
        disp.append(d * 1e-6)
        force.append(f * 1e-6)
        sess.append(s)
        lines.append(lineno)
        times.append(t)
    present = set(ax)
    for a in axes:
        if a not in present:
            first, last = rows[0][0], rows[-1][0]
            raise ConfigError(
                f"{path}:{first}-{last}: no rows for axis {a!r} (the default needs both x and "
                "y; ask for one axis explicitly, e.g. --axes x, to calibrate only one)"
            )
    return ProbeData(
        path=path,
        axis=np.array(ax, dtype=str),
        displacement_m=np.array(disp, dtype=float),
        force_N=np.array(force, dtype=float),
        session=np.array(sess, dtype=str),
        line=np.array(lines, dtype=int),
        time_s=np.array(times, dtype=float) if "time_s" in col else None,
    )


def read_probe_csv(path: str | Path, axes: Sequence[str] = AXES) -> ProbeData:
    """Read a probe push CSV file; see :func:`parse_probe_csv`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read probe data: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a UTF-8 text file") from None
    return parse_probe_csv(text, str(p), axes)


def probe_csv_from_arrays(
    axis: Sequence[str] | str,
    displacement_m: Sequence[float],
    force_N: Sequence[float],
    time_s: Sequence[float] | None = None,
    session: Sequence[str] | str | None = None,
) -> str:
    """Format probe readings as probe push CSV text (the format :func:`parse_probe_csv` reads).

    Parameters
    ----------
    axis : str or sequence of str, shape (n,)
        ``"x"`` or ``"y"`` per row (one string applies to all rows).
    displacement_m, force_N : array_like, shape (n,)
        Probe displacement (m) and force (N), SI; written as um / uN.
    time_s : array_like, shape (n,), optional
    session : str or sequence of str, shape (n,), optional
    """
    d = np.asarray(displacement_m, dtype=float).ravel()
    f = np.asarray(force_N, dtype=float).ravel()
    n = d.size
    if f.size != n:
        raise ValueError(f"displacement_m has {n} values, force_N {f.size}")
    axes = [axis] * n if isinstance(axis, str) else list(axis)
    sessions = [session] * n if isinstance(session, str) else session
    if len(axes) != n or (sessions is not None and len(sessions) != n):
        raise ValueError("axis/session must be one string or one value per row")
    if time_s is not None and np.asarray(time_s).size != n:
        raise ValueError("time_s must have one value per row")
    header = ["axis", "displacement_um", "force_uN"]
    if time_s is not None:
        header.append("time_s")
    if sessions is not None:
        header.append("session")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    t = None if time_s is None else np.asarray(time_s, dtype=float).ravel()
    for i in range(n):
        row = [axes[i], f"{d[i] * 1e6:.6g}", f"{f[i] * 1e6:.6g}"]
        if t is not None:
            row.append(f"{t[i]:.6g}")
        if sessions is not None:
            row.append(str(sessions[i]))
        w.writerow(row)
    return buf.getvalue()


def write_probe_csv(path: str | Path, *args, **kwargs) -> Path:
    """Write :func:`probe_csv_from_arrays` output to ``path``; returns the path."""
    p = Path(path)
    p.write_text(probe_csv_from_arrays(*args, **kwargs), encoding="utf-8")
    return p
