"""Spring stiffness calibration: probe push data -> Kx, Ky, sensing range, resolution, drift.

The rig calibrates each robot by pushing its end-effector with a FemtoTools FT-S1000 force
probe on a Sutter MP-225 micromanipulator, in x and then in y, and fitting a line to force vs
deflection (Guix et al., Sec. III-A, Fig. 4c, Table I). This module does that fit, robustly.

Input format (CSV, one row per probe reading, ``#`` lines and blank lines ignored)::

    axis,displacement_um,force_uN[,time_s][,session]

``axis`` is ``x`` or ``y``; ``displacement_um`` is the micromanipulator position along that
axis; ``force_uN`` the probe reading. Rows of one (session, axis) in file order form pushes; a
new push starts where the displacement decreases (the probe was retracted and re-approached),
or where the axis or session changes. Files hold the loading stroke only: retract strokes
should be left out (each decreasing step would start a new push).

Assumptions, documented because the paper does not state them:

* The probe is rigid (FT-S1000 stiffness is thousands of N/m against the springs' 0.05-0.7
  N/m), so after contact the probe displacement *is* the spring deflection.
* A push has up to three segments: pre-contact (the probe approaches, force ~ 0), contact
  (force = K (d - d0)) and, if the push goes far enough, post-knee (the deflected spring has
  touched the silicon frame and the probe now pushes the rigid frame: the slope jumps up).

Segmentation (:func:`segment_push`): each push is split into those three segments by least
squares. Every split of the point sequence into pre | contact | post (each segment its own
straight line; pre and post may be empty, else have >= 2 points; contact >= 5 points) is
scored by its residual sum of squares, evaluated for all splits at once from prefix sums.
Physically impossible splits are rejected: the contact slope must be significantly positive
(t > ``t_min`` = 4); the pre-contact slope must be below ``pre_slope_ratio`` x the contact
slope and not significantly positive (t < 4: the approach is flat; an approach with a real
drag slope must be detrended first); the post-knee slope must exceed ``knee_slope_ratio`` x
the contact slope. Without the flatness test a contact + knee push fits as well as
"pre-contact + contact". The four structures (contact only, pre+contact, contact+post,
pre+contact+post) are compared by the Bayesian information criterion, so a segment is only
split off when it explains much more than noise. Then the boundaries are refined: every point
is relabelled by its position against the crossing of the fitted pre-contact and contact
lines (and of the contact and post-knee lines), refitting until the labels are stable, so a
boundary point is judged by lines fitted to all points rather than by its own noisy reading.
The first contact point (force within noise of zero) can still go either way: expect +/- 1
point at that boundary.

Fit (:func:`calibrate`): K is the least-squares slope through the contact points of all pushes
of an axis, with one intercept per push (each push may start from a different position) and a
common slope: the pooled within-push regression. Its 95 % interval uses the t distribution
with n - pushes - 1 degrees of freedom on the slope's standard error.

Derived figures: the sensing range is K x (knee deflection - contact deflection), averaged
over pushes that reach the hard stop (``range_source="knee"``); otherwise K x a deflection
limit from the model (``range_source="model"``, e.g. the twin's hard stop range/K of the
catalog robot); otherwise ``None`` (``"none"``). Resolution = K x pixel size (1 px tracking
accuracy, 6.17 um/px). With several sessions, K per session, their mean, sample standard
deviation (ddof = 1) and ``std(K) x pixel``: the force change per pixel the day-to-day drift
causes (the paper's "at most 0.08 uN").

SI at the public API (m, N, N/m); um and uN only in CSV columns and display keys that say so.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ufsmm_sim.errors import ConfigError

PIXEL_SIZE_M: float = 6.17e-6
"""Camera pixel size at the calibration magnification (FACTS, Sec. III-A)."""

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


# --------------------------------------------------------------------------------------------
# Data in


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


# --------------------------------------------------------------------------------------------
# Data out (the twin writes its pushes in the rig's format)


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


def push_schedule_m(stop_m: float, step_m: float, start_m: float = 0.0) -> np.ndarray:
    """Probe positions of one displacement-controlled push, start to stop inclusive (m).

    The twin's calibration run (``calibrate --twin``, wired with the SimBackend) steps a rigid
    probe through these positions along x, then along y, reads the force at the probe at each
    and writes the result with :func:`write_probe_csv`.
    """
    if step_m <= 0 or stop_m <= start_m:
        raise ValueError("need step_m > 0 and stop_m > start_m")
    n = int(math.floor((stop_m - start_m) / step_m + 1e-9)) + 1
    return start_m + step_m * np.arange(n)


@dataclass(frozen=True)
class SyntheticPush:
    """A synthetic push with its ground truth (see :func:`synthetic_push`)."""

    displacement_m: np.ndarray
    force_N: np.ndarray
    labels: np.ndarray  # PRE_CONTACT / CONTACT / POST_KNEE per point, ground truth
    contact_m: float  # displacement at first contact (d0)
    knee_m: float  # displacement where the spring meets the frame

    @property
    def counts(self) -> dict[str, int]:
        return {name: int(np.sum(self.labels == i)) for i, name in enumerate(LABEL_NAMES)}


def synthetic_push(
    k_N_per_m: float,
    range_uN: float,
    noise_uN: float,
    pre_contact_um: float,
    *,
    n_contact: int = 40,
    n_post_knee: int = 5,
    knee_slope_ratio: float = 20.0,
    start_um: float = 0.0,
    seed: int | None = None,
) -> SyntheticPush:
    """A displacement-controlled probe push with known ground truth (a test utility).

    The probe steps uniformly by ``step = (range / K) / n_contact``. Contact starts at
    ``d0 = start + pre_contact``; the spring meets the frame at ``d0 + range / K``; beyond it
    the slope is ``knee_slope_ratio x K``. Sample positions sit half a step off ``d0`` and the
    knee, so every point has an unambiguous true segment: ``round(pre_contact / step)``
    pre-contact points, ``n_contact`` contact points, ``n_post_knee`` post-knee points.
    Gaussian force noise of ``noise_uN`` (1 sigma) is added to every point.

    Returns
    -------
    SyntheticPush
        SI arrays plus the per-point true labels.
    """
    rng = np.random.default_rng(seed)
    k = float(k_N_per_m)
    travel_m = range_uN * 1e-6 / k
    step_m = travel_m / n_contact
    n_pre = int(round(pre_contact_um * 1e-6 / step_m))
    d0 = (start_um + pre_contact_um) * 1e-6
    knee = d0 + travel_m
    i = np.arange(-n_pre, n_contact + n_post_knee)
    d = d0 + (i + 0.5) * step_m
    labels = np.where(i < 0, PRE_CONTACT, np.where(i < n_contact, CONTACT, POST_KNEE))
    f = np.where(
        labels == PRE_CONTACT,
        0.0,
        np.where(
            labels == CONTACT,
            k * (d - d0),
            k * travel_m + knee_slope_ratio * k * (d - knee),
        ),
    )
    f = f + rng.normal(0.0, noise_uN * 1e-6, size=d.size)
    return SyntheticPush(d, f, labels.astype(int), d0, knee)


# --------------------------------------------------------------------------------------------
# Segmentation of one push


@dataclass(frozen=True)
class Segmentation:
    """Result of :func:`segment_push` for one push.

    Attributes
    ----------
    labels : ndarray of int, shape (n,)
        PRE_CONTACT / CONTACT / POST_KNEE per point, in the input order.
    model : str
        Chosen structure: "contact", "pre+contact", "contact+post" or "pre+contact+post".
    contact_m : float
        Displacement at contact onset: where the contact line meets the pre-contact line
        (clamped between the last pre-contact and first contact point), or its zero-force
        crossing if there is no pre-contact segment.
    knee_m : float or None
        Displacement of the hard-stop knee (contact line meets post-knee line), clamped between
        the last contact point and the first post-knee point; None without a post segment.
    slopes_N_per_m : tuple of (float or None)
        Slope of each segment (pre, contact, post) from its own line fit.
    """

    labels: np.ndarray
    model: str
    contact_m: float
    knee_m: float | None
    slopes_N_per_m: tuple[float | None, float, float | None]


def _prefix(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    z = np.zeros(1)
    return tuple(
        np.concatenate([z, np.cumsum(v)]) for v in (np.ones_like(x), x, y, x * x, y * y, x * y)
    )


def _seg(pre: tuple[np.ndarray, ...], a, b):
    """Line-fit statistics of segments [a, b) (broadcasting): sse, slope, mean x, mean y."""
    c1, cx, cy, cxx, cyy, cxy = pre
    m = c1[b] - c1[a]
    with np.errstate(divide="ignore", invalid="ignore"):
        sx, sy = cx[b] - cx[a], cy[b] - cy[a]
        sxx = cxx[b] - cxx[a] - sx * sx / m
        syy = cyy[b] - cyy[a] - sy * sy / m
        sxy = cxy[b] - cxy[a] - sx * sy / m
        slope = sxy / sxx
        sse = np.maximum(syy - sxy * slope, 0.0)
        ok = sxx > 1e-12 * (cxx[-1] + 1.0)
        sse = np.where(ok, sse, np.inf)
        slope = np.where(ok, slope, np.nan)
        return sse, slope, sx / m, sy / m


def _tstat(pre: tuple[np.ndarray, ...], a, b) -> np.ndarray:
    """t statistic (slope / its standard error) of segments [a, b); nan below 3 points."""
    c1, cx, _, cxx, _, _ = pre
    m = c1[b] - c1[a]
    sse, slope, _, _ = _seg(pre, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        sx = cx[b] - cx[a]
        sxx = cxx[b] - cxx[a] - sx * sx / m
        se = np.sqrt(sse / (m - 2) / sxx)
        t = np.where(m > 2, slope / se, np.nan)
        return np.where(np.isnan(t) & (m > 2), np.inf, t)  # exact line: infinitely sure


def _intersect(k1, x1, y1, k2, x2, y2) -> float:
    """x where lines y = y1 + k1 (x - x1) and y = y2 + k2 (x - x2) cross."""
    return float((y2 - y1 + k1 * x1 - k2 * x2) / (k1 - k2))


def segment_push(
    displacement_m: Sequence[float],
    force_N: Sequence[float],
    *,
    min_contact: int = MIN_CONTACT_POINTS,
    min_side: int = 2,
    pre_slope_ratio: float = 0.5,
    knee_slope_ratio: float = 2.0,
    t_min: float = 4.0,
) -> Segmentation:
    """Split one push into pre-contact, contact and post-knee points (module docstring).

    Parameters
    ----------
    displacement_m, force_N : array_like, shape (n,)
        One push, displacement non-decreasing (it is sorted stably if not).
    min_contact : int
        Fewest contact points.
    min_side : int
        Fewest points of a non-empty pre-contact or post-knee segment.
    pre_slope_ratio, knee_slope_ratio : float
        A pre-contact segment must be flatter than ``pre_slope_ratio`` x the contact slope, a
        post-knee segment steeper than ``knee_slope_ratio`` x the contact slope.
    t_min : float
        A contact segment's slope must exceed ``t_min`` standard errors, a pre-contact
        segment's must not: this is what tells an approach (force ~ 0) from a contact region
        and a contact region from the steeper post-knee one when only two segments are present.

    Raises
    ------
    ValueError
        Fewer than ``min_contact`` points, or no split with a positive contact slope.
    """
    d_in = np.asarray(displacement_m, dtype=float)
    f_in = np.asarray(force_N, dtype=float)
    n = d_in.size
    if n < min_contact:
        raise ValueError(f"{n} points, need at least {min_contact}")
    order = np.argsort(d_in, kind="stable")
    # Work in um / uN, centred: well-conditioned prefix sums.
    x_off, y_off = float(np.mean(d_in)), float(np.mean(f_in))
    x = (d_in[order] - x_off) * 1e6
    y = (f_in[order] - y_off) * 1e6
    pre = _prefix(x, y)

    candidates: list[tuple[float, str, int, int]] = []  # (bic, model, i, j)

    def rising(a, b, k_c):  # a contact segment rises significantly
        return (k_c > 0) & (_tstat(pre, a, b) > t_min)

    def flat(a, b, k_p, k_c):  # a pre-contact segment does not
        t = _tstat(pre, a, b)
        return (k_p < pre_slope_ratio * k_c) & ~(t >= t_min)  # nan (< 3 points) passes

    def bic(sse: np.ndarray, n_seg: int) -> np.ndarray:
        p = 3 * n_seg - 1  # slope + intercept per segment, one position per breakpoint
        floor = 1e-18 * (pre[4][-1] + 1e-30)
        return n * np.log(np.maximum(sse, floor) / n) + p * np.log(n)

    # contact only
    sse_c, k_c, _, _ = _seg(pre, 0, n)
    if k_c > 0:
        candidates.append((float(bic(sse_c, 1)), "contact", 0, n))
    # pre + contact: i = first contact index
    i = np.arange(min_side, n - min_contact + 1)
    if i.size:
        s_p, k_p, _, _ = _seg(pre, 0, i)
        s_c, k_c, _, _ = _seg(pre, i, n)
        ok = rising(i, n, k_c) & flat(0, i, k_p, k_c)
        tot = np.where(ok, s_p + s_c, np.inf)
        if np.isfinite(tot).any():
            b = int(np.argmin(tot))
            candidates.append((float(bic(tot[b], 2)), "pre+contact", int(i[b]), n))
    # contact + post: j = first post index
    j = np.arange(min_contact, n - min_side + 1)
    if j.size:
        s_c, k_c, _, _ = _seg(pre, 0, j)
        s_q, k_q, _, _ = _seg(pre, j, n)
        ok = rising(0, j, k_c) & (k_q > knee_slope_ratio * k_c)
        tot = np.where(ok, s_c + s_q, np.inf)
        if np.isfinite(tot).any():
            b = int(np.argmin(tot))
            candidates.append((float(bic(tot[b], 2)), "contact+post", 0, int(j[b])))
    # pre + contact + post: one row of j per i (O(n) memory, O(n^2) time)
    best = (np.inf, -1, -1)
    for ii in range(min_side, n - min_contact - min_side + 1):
        jj = np.arange(ii + min_contact, n - min_side + 1)
        s_p, k_p, _, _ = _seg(pre, 0, ii)
        s_c, k_c, _, _ = _seg(pre, ii, jj)
        s_q, k_q, _, _ = _seg(pre, jj, n)
        ok = rising(ii, jj, k_c) & flat(0, ii, k_p, k_c) & (k_q > knee_slope_ratio * k_c)
        tot = np.where(ok, s_p + s_c + s_q, np.inf)
        b = int(np.argmin(tot))
        if tot[b] < best[0]:
            best = (float(tot[b]), ii, int(jj[b]))
    if np.isfinite(best[0]):
        candidates.append((float(bic(np.float64(best[0]), 3)), "pre+contact+post", *best[1:]))
    if not candidates:
        raise ValueError("no segmentation with a positive contact slope")

    _, model, i0, j0 = min(candidates, key=lambda c: c[0])
    has_pre, has_post = i0 > 0, j0 < n

    def boundaries(i0: int, j0: int):
        _, kc, xc, yc = (float(v) for v in _seg(pre, i0, j0))
        k_pre = k_post = None
        if has_pre:
            _, k_pre, xp, yp = (float(v) for v in _seg(pre, 0, i0))
            if i0 < 3 or not np.isfinite(k_pre):  # too short for a slope: use its level
                k_pre, yp = 0.0, float(np.mean(y[:i0]))
            contact = _intersect(kc, xc, yc, k_pre, xp, yp)
        else:
            contact = xc - yc / kc - y_off * 1e6 / kc  # zero crossing of the absolute force
        knee = None
        if has_post:
            _, k_post, xq, yq = (float(v) for v in _seg(pre, j0, n))
            knee = _intersect(kc, xc, yc, k_post, xq, yq)
        return contact, knee, (k_pre, kc, k_post)

    # Refine: the discontinuous split may hand a boundary point whose force is within noise of
    # the other segment's line to the wrong side. Relabel by position against the crossings
    # of the fitted lines (estimated from all points of both segments) until stable.
    for _ in range(10):
        contact, knee, _slopes = boundaries(i0, j0)
        ni = int(np.searchsorted(x, contact, side="left")) if has_pre else 0
        nj = int(np.searchsorted(x, knee, side="right")) if has_post else n
        if has_pre:
            ni = max(ni, min_side)
        if has_post:
            nj = min(nj, n - min_side)
        if nj - ni < min_contact or (ni, nj) == (i0, j0):
            break
        i0, j0 = ni, nj
    contact, knee, slopes = boundaries(i0, j0)
    if has_pre:
        contact = min(max(contact, x[i0 - 1]), x[i0])
    if has_post:
        knee = min(max(knee, x[j0 - 1]), x[j0]) * 1e-6 + x_off

    labels_sorted = np.full(n, CONTACT, dtype=int)
    labels_sorted[:i0] = PRE_CONTACT
    labels_sorted[j0:] = POST_KNEE
    labels = np.empty(n, dtype=int)
    labels[order] = labels_sorted
    return Segmentation(
        labels=labels,
        model=model,
        contact_m=contact * 1e-6 + x_off,
        knee_m=knee,
        slopes_N_per_m=slopes,
    )


# --------------------------------------------------------------------------------------------
# Fit of an axis


@dataclass(frozen=True)
class PushFit:
    """One push of one axis, segmented."""

    axis: str
    session: str
    lines: np.ndarray  # file line of each point, shape (n,)
    displacement_m: np.ndarray
    force_N: np.ndarray
    segmentation: Segmentation

    @property
    def labels(self) -> np.ndarray:
        return self.segmentation.labels

    @property
    def first_line(self) -> int:
        return int(self.lines[0])


@dataclass(frozen=True)
class LineFit:
    """Pooled least-squares slope with per-push intercepts over contact points."""

    k_N_per_m: float
    se_N_per_m: float
    ci95_N_per_m: tuple[float, float]
    r2: float
    rms_N: float
    n_used: int
    dof: int
    intercepts_N: tuple[float, ...]  # per push: force = intercept + K d


def pooled_slope_fit(
    pushes: Sequence[tuple[np.ndarray, np.ndarray]],
) -> LineFit:
    """Least squares ``f = a_p + K d`` with a common K and one intercept per push.

    Parameters
    ----------
    pushes : sequence of (displacement_m, force_N) arrays
        Contact points of each push.
    """
    from scipy import stats

    dc, fc, means = [], [], []
    for d, f in pushes:
        md, mf = float(np.mean(d)), float(np.mean(f))
        dc.append(d - md)
        fc.append(f - mf)
        means.append((md, mf))
    x, y = np.concatenate(dc), np.concatenate(fc)
    n, p = x.size, len(pushes)
    sxx = float(x @ x)
    k = float(x @ y) / sxx
    resid = y - k * x
    sse = float(resid @ resid)
    syy = float(y @ y)
    dof = n - p - 1
    if dof < 1:
        raise ValueError(f"{n} contact points in {p} pushes leave no degrees of freedom")
    se = math.sqrt(sse / dof / sxx)
    half = float(stats.t.ppf(0.975, dof)) * se
    return LineFit(
        k_N_per_m=k,
        se_N_per_m=se,
        ci95_N_per_m=(k - half, k + half),
        r2=1.0 - sse / syy if syy > 0 else 1.0,
        rms_N=math.sqrt(sse / n),
        n_used=n,
        dof=dof,
        intercepts_N=tuple(mf - k * md for md, mf in means),
    )


@dataclass(frozen=True)
class SessionStats:
    """Day-to-day stiffness drift over several sessions, one axis."""

    names: tuple[str, ...]
    k_N_per_m: tuple[float, ...]
    mean_N_per_m: float
    std_N_per_m: float  # sample standard deviation (ddof = 1)
    drift_N_per_px: float  # std x pixel size: force change of a 1 px deflection


@dataclass(frozen=True)
class AxisFit:
    """Calibration of one axis."""

    axis: str
    fit: LineFit
    pushes: tuple[PushFit, ...]
    knee_forces_N: tuple[float, ...]  # per push that reached the hard stop
    range_N: float | None
    range_source: str  # "knee" | "model" | "none"
    resolution_N: float
    sessions: SessionStats | None = None

    @property
    def k_N_per_m(self) -> float:
        return self.fit.k_N_per_m

    def count(self, label: int) -> int:
        return int(sum(np.sum(p.labels == label) for p in self.pushes))


@dataclass(frozen=True)
class CalibrationResult:
    """Calibration of a probe data file: one :class:`AxisFit` per axis."""

    source: str
    pixel_m: float
    axes: dict[str, AxisFit] = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready summary (display units in key names; see the CLI's ``--json``)."""
        out: dict = {"source": self.source, "pixel_um": self.pixel_m * 1e6}
        excluded_total = 0
        excluded: dict = {}
        for a in AXES:
            fit = self.axes.get(a)
            if fit is None:
                for key in (f"k{a}_N_per_m", f"k{a}_ci95", f"range_{a}_uN", f"res_{a}_uN"):
                    out[key] = None
                continue
            n_pre, n_post = fit.count(PRE_CONTACT), fit.count(POST_KNEE)
            excluded_total += n_pre + n_post
            excluded[a] = {
                "pre_contact": n_pre,
                "post_knee": n_post,
                "pre_contact_lines": _lines(fit, PRE_CONTACT),
                "post_knee_lines": _lines(fit, POST_KNEE),
                "why": "pre_contact: before the probe touched the end-effector (force ~ 0); "
                "post_knee: after the spring met the frame (slope jumps)",
            }
            out[f"k{a}_N_per_m"] = fit.fit.k_N_per_m
            out[f"k{a}_ci95"] = list(fit.fit.ci95_N_per_m)
            out[f"k{a}_se_N_per_m"] = fit.fit.se_N_per_m
            out[f"range_{a}_uN"] = None if fit.range_N is None else fit.range_N * 1e6
            out[f"range_source_{a}"] = fit.range_source
            out[f"knee_forces_{a}_uN"] = [v * 1e6 for v in fit.knee_forces_N]
            out[f"res_{a}_uN"] = fit.resolution_N * 1e6
            out[f"r2_{a}"] = fit.fit.r2
            out[f"rms_{a}_uN"] = fit.fit.rms_N * 1e6
            out[f"n_used_{a}"] = fit.fit.n_used
            out[f"pushes_{a}"] = len(fit.pushes)
            out[f"models_{a}"] = [p.segmentation.model for p in fit.pushes]
            if fit.sessions is not None:
                s = fit.sessions
                out[f"sessions_{a}"] = {
                    "names": list(s.names),
                    "k_N_per_m": list(s.k_N_per_m),
                    "mean_N_per_m": s.mean_N_per_m,
                    "std_N_per_m": s.std_N_per_m,
                    "drift_uN_per_px": s.drift_N_per_px * 1e6,
                }
        out["excluded_points"] = excluded_total
        out["excluded"] = excluded
        return out


def _lines(fit: AxisFit, label: int) -> list[int]:
    return [int(v) for p in fit.pushes for v in p.lines[p.labels == label]]


def _split_pushes(data: ProbeData, axis: str) -> list[np.ndarray]:
    """Row indices of each push of ``axis``: file order, new push on session change or when
    the displacement decreases."""
    idx = np.flatnonzero(data.axis == axis)
    pushes: list[list[int]] = []
    for i in idx:
        if (
            pushes
            and data.session[pushes[-1][-1]] == data.session[i]
            and data.displacement_m[i] >= data.displacement_m[pushes[-1][-1]]
        ):
            pushes[-1].append(int(i))
        else:
            pushes.append([int(i)])
    return [np.array(p) for p in pushes]


def _fit_axis(
    data: ProbeData,
    axis: str,
    pixel_m: float,
    deflection_limit_m: float | None,
) -> AxisFit:
    path = data.path
    pushes: list[PushFit] = []
    for rows in _split_pushes(data, axis):
        lines = data.line[rows]
        if rows.size < MIN_CONTACT_POINTS:
            raise ConfigError(
                f"{path}:{lines[0]}: the push of axis {axis} starting here has {rows.size} "
                f"points; need at least {MIN_CONTACT_POINTS} in contact"
            )
        try:
            seg = segment_push(data.displacement_m[rows], data.force_N[rows])
        except ValueError as exc:
            raise ConfigError(
                f"{path}:{lines[0]}-{lines[-1]}: axis {axis}: cannot find a contact region "
                f"({exc}); is force rising with displacement?"
            ) from None
        pushes.append(
            PushFit(
                axis=axis,
                session=str(data.session[rows[0]]),
                lines=lines,
                displacement_m=data.displacement_m[rows],
                force_N=data.force_N[rows],
                segmentation=seg,
            )
        )
    first, last = pushes[0].lines[0], pushes[-1].lines[-1]
    n_contact = sum(int(np.sum(p.labels == CONTACT)) for p in pushes)
    if n_contact - len(pushes) - 1 < 1 or n_contact < MIN_CONTACT_POINTS:
        raise ConfigError(
            f"{path}:{first}-{last}: axis {axis} has only {n_contact} points in contact over "
            f"{len(pushes)} push(es); need at least {MIN_CONTACT_POINTS} and more than pushes + 1"
        )

    def contact_arrays(ps: Sequence[PushFit]):
        return [(p.displacement_m[p.labels == CONTACT], p.force_N[p.labels == CONTACT]) for p in ps]

    fit = pooled_slope_fit(contact_arrays(pushes))
    k = fit.k_N_per_m
    if not fit.ci95_N_per_m[0] > 0:
        lo, hi = fit.ci95_N_per_m
        raise ConfigError(
            f"{path}:{first}-{last}: axis {axis}: force vs displacement slope is not "
            f"significantly positive (95% interval {lo:.3g}..{hi:.3g} N/m); did the probe "
            "touch the end-effector?"
        )
    knees = tuple(
        k * (p.segmentation.knee_m - p.segmentation.contact_m)
        for p in pushes
        if p.segmentation.knee_m is not None
    )
    if knees:
        range_n, source = float(np.mean(knees)), "knee"
    elif deflection_limit_m is not None:
        range_n, source = k * float(deflection_limit_m), "model"
    else:
        range_n, source = None, "none"

    sessions = None
    names = tuple(dict.fromkeys(p.session for p in pushes))
    if len(names) > 1:
        ks = []
        for s in names:
            ps = [p for p in pushes if p.session == s]
            try:
                ks.append(pooled_slope_fit(contact_arrays(ps)).k_N_per_m)
            except ValueError as exc:
                raise ConfigError(
                    f"{path}:{ps[0].lines[0]}: axis {axis}, session {s!r}: {exc}"
                ) from None
        std = float(np.std(ks, ddof=1))
        sessions = SessionStats(
            names=names,
            k_N_per_m=tuple(ks),
            mean_N_per_m=float(np.mean(ks)),
            std_N_per_m=std,
            drift_N_per_px=std * pixel_m,
        )
    return AxisFit(
        axis=axis,
        fit=fit,
        pushes=tuple(pushes),
        knee_forces_N=knees,
        range_N=range_n,
        range_source=source,
        resolution_N=resolution_N(k, pixel_m),
        sessions=sessions,
    )


def resolution_N(k_N_per_m: float, pixel_m: float = PIXEL_SIZE_M, pixels: float = 1.0) -> float:
    """Force resolution (N): stiffness x tracking accuracy (``pixels`` x pixel size)."""
    return float(k_N_per_m) * float(pixel_m) * float(pixels)


def calibrate(
    data: ProbeData,
    *,
    pixel_m: float = PIXEL_SIZE_M,
    deflection_limit_m: Mapping[str, float] | None = None,
) -> CalibrationResult:
    """Calibrate every axis present in ``data`` (see the module docstring).

    Parameters
    ----------
    data : ProbeData
        From :func:`read_probe_csv` / :func:`parse_probe_csv`.
    pixel_m : float
        Camera pixel size (m); resolution is K x one pixel.
    deflection_limit_m : mapping axis -> float, optional
        Model deflection at which the spring meets the frame (m), used for the sensing range
        of an axis whose pushes never reach the hard stop.

    Raises
    ------
    ConfigError
        A push too short, no contact region, too few contact points (names file and lines).
    """
    if not (pixel_m > 0 and math.isfinite(pixel_m)):
        raise ConfigError(f"pixel size must be a positive number of metres, got {pixel_m!r}")
    limits = dict(deflection_limit_m or {})
    axes = [a for a in AXES if np.any(data.axis == a)]
    return CalibrationResult(
        source=data.path,
        pixel_m=pixel_m,
        axes={a: _fit_axis(data, a, pixel_m, limits.get(a)) for a in axes},
    )


# --------------------------------------------------------------------------------------------
# Catalog entry and plot


def catalog_entry(result: CalibrationResult, base: Mapping | None = None) -> dict:
    """A robot entry with the keys of ``models/robots.yaml`` (see :data:`CATALOG_KEYS`).

    ``spring_colour`` and ``end_effector`` come from ``base`` (the catalog entry of the robot
    that was calibrated) if given, else ``"unknown"`` / ``"t_bar"``. An axis the result lacks is
    copied from ``base``.

    Raises
    ------
    ConfigError
        An axis is missing and there is no base to copy it from, or an axis has no sensing
        range (no knee in the data and no model deflection limit).
    """
    base = dict(base or {})
    entry: dict = {
        "spring_colour": base.get("spring_colour", "unknown"),
        "end_effector": base.get("end_effector", "t_bar"),
    }
    for a in AXES:
        fit = result.axes.get(a)
        if fit is None:
            keys = (f"k{a}_N_per_m", f"range_{a}_uN", f"res_{a}_uN")
            if not all(k in base for k in keys):
                raise ConfigError(
                    f"{result.source}: no {a} data and no base robot entry to copy k{a}, "
                    f"range_{a}, res_{a} from (give --robot N)"
                )
            entry.update({k: base[k] for k in keys})
            continue
        if fit.range_N is None:
            raise ConfigError(
                f"{result.source}: axis {a}: the pushes never reach the hard stop and no model "
                f"deflection limit was given (give --robot N or --stop-{a}-um)"
            )
        entry[f"k{a}_N_per_m"] = round(fit.k_N_per_m, 5)
        entry[f"range_{a}_uN"] = round(fit.range_N * 1e6, 2)
        entry[f"res_{a}_uN"] = round(fit.resolution_N * 1e6, 3)
    return {k: entry[k] for k in CATALOG_KEYS}


def write_catalog_entry(path: str | Path, entry: Mapping, comment: str = "") -> Path:
    """Write a catalog entry as YAML (flow-free, one key per line), with a comment header."""
    import yaml

    p = Path(path)
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    p.write_text(head + yaml.safe_dump(dict(entry), sort_keys=False), encoding="utf-8")
    return p


_AXIS_COLOURS = {"x": "tab:blue", "y": "tab:orange"}


def plot_calibration(result: CalibrationResult, path: str | Path, title: str = "") -> Path:
    """Force vs deflection like Guix et al. Fig. 4c: one panel per axis.

    Deflection is measured from each push's contact point and force from the fitted contact
    line's zero (removing tare offsets), so pushes line up. Contact points are filled circles,
    pre-contact points grey open circles, post-knee points red crosses (the y scale stops at
    1.5 x the largest contact force: steeper post-knee points may run off the top); the fit
    line spans the contact region; the legend gives K with its 95 % interval.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n_ax = max(1, len(result.axes))
    fig = Figure(figsize=(5.0 * n_ax, 4.4), dpi=110)
    FigureCanvasAgg(fig)
    for col, (a, fit) in enumerate(result.axes.items()):
        ax = fig.add_subplot(1, n_ax, col + 1)
        c = _AXIS_COLOURS[a]
        k = fit.k_N_per_m
        lo, hi = fit.fit.ci95_N_per_m
        dmax = fmax = 0.0
        counts = [fit.count(PRE_CONTACT), fit.fit.n_used, fit.count(POST_KNEE)]
        for pi, p in enumerate(fit.pushes):
            d = (p.displacement_m - p.segmentation.contact_m) * 1e6
            f0 = fit.fit.intercepts_N[pi] + k * p.segmentation.contact_m
            f = (p.force_N - f0) * 1e6
            first = pi == 0
            m = p.labels == CONTACT
            ax.plot(
                d[m],
                f[m],
                "o",
                ms=3.5,
                color=c,
                alpha=0.75,
                label=f"contact ({counts[1]})" if first else None,
            )
            dmax, fmax = max(dmax, float(np.max(d[m]))), max(fmax, float(np.max(f[m])))
            m = p.labels == PRE_CONTACT
            ax.plot(
                d[m],
                f[m],
                "o",
                ms=4,
                mfc="none",
                color="0.5",
                label=f"excluded: pre-contact ({counts[0]})" if first else None,
            )
            m = p.labels == POST_KNEE
            ax.plot(
                d[m],
                f[m],
                "x",
                ms=5,
                color="tab:red",
                label=f"excluded: post-knee ({counts[2]})" if first else None,
            )
        dd = np.array([0.0, dmax])
        ax.plot(
            dd,
            k * dd,
            "-",
            color="k",
            lw=1.3,
            label=f"K{a} = {k:.4f} N/m\n95% [{lo:.4f}, {hi:.4f}], r² {fit.fit.r2:.4f}",
        )
        if fit.range_N is not None:
            ax.axhline(
                fit.range_N * 1e6,
                color=c,
                ls=":",
                lw=1.0,
                label=f"range {fit.range_N * 1e6:.1f} µN ({fit.range_source})",
            )
        ax.set_ylim(top=1.5 * max(fmax, 1e-3))
        ax.set_xlabel(f"{a} deflection from contact (µm)")
        ax.set_ylabel(f"{a} force (µN)")
        ax.set_title(f"{a} axis, {len(fit.pushes)} push(es)", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title or f"Stiffness calibration: {Path(result.source).name}", fontsize=10)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p)
    return p


# --------------------------------------------------------------------------------------------
# The same procedure run on the twin


@dataclass(frozen=True)
class TwinPushSettings:
    """Schedule of the twin's probe calibration (one push per axis, x then y).

    As on the rig, the push is displacement-controlled: the micromanipulator steps the rigid
    probe's tip position and the FT-S1000 reads the force. In the twin the probe is a force
    servo on :meth:`ufsmm_sim.sim.SimBackend.apply_probe_force` (robot held, so only the
    spring deflects): at each tip position the probe force is iterated (secant steps, each
    followed by settling of the MuJoCo spring joint) until the end-effector sits at the tip,
    and the converged force is the reading. Nothing is computed from the catalog stiffness
    (it only seeds the servo's first step): the fitted K measures the MJCF spring and the knee
    its joint limit. Past the stop the probe pushes the end-effector into the frame. The
    twin's stop is a MuJoCo soft joint limit (``solreflimit``): its force is strongly
    nonlinear over the first ~0.2 um and then ~150-700 x K, a shape no probe resolves and which
    swamps the fitter's segment tests with forces of 100 x the range. The probe file therefore
    models the frame past the stop as a linear stiffness ``frame_stiffness_ratio`` x the
    end-effector's measured stiffness at the stop (force at the last contact point / its
    deflection), from the force measured at the stop, as the synthetic pushes of the tests do:
    the knee position (hence the range) comes from the twin, the post-knee slope from this
    documented model.

    Attributes
    ----------
    gap_m : float
        Probe travel before touching the end-effector (pre-contact segment, zero force).
    n_pre, n_contact, n_post : int
        Readings along the approach, in contact (uniform to the hard stop, half a step off
        both ends) and past the stop (same step).
    frame_stiffness_ratio : float
        Frame stiffness past the stop / the spring's (the model above).
    noise_fraction : float
        Gaussian noise (1 sigma) of the force reading, as a fraction of the range (the
        probe's noise; seeded by ``seed``). Noise-free readings make the fitter's segment
        tests degenerate (zero residuals), as no real probe is.
    tol_fraction : float
        Servo tolerance on the tip position, as a fraction of the contact step.
    settle_s : float
        Simulated time the spring settles after each force change.
    """

    gap_m: float = 20e-6
    n_pre: int = 8
    n_contact: int = 30
    n_post: int = 6
    frame_stiffness_ratio: float = 20.0
    noise_fraction: float = 1e-3
    tol_fraction: float = 1e-3
    settle_s: float = 0.05
    seed: int = 0


def _servo_probe(sim, i: int, target_m: float, f0: float, k_guess: float, s, tol: float):
    """Probe force along axis ``i`` (N, magnitude) that holds the deflection at
    ``target_m``; secant iteration from ``f0`` with slope ``k_guess``."""

    def deflect(f: float) -> float:
        v = np.zeros(2)
        v[i] = -f  # towards -axis: a push on the probe front reads fy > 0 (f = -K d)
        sim.apply_probe_force(v, hold_robot=True)
        sim.step(s.settle_s)
        return -float(sim.state().deflection_m[i])

    f, d = f0, deflect(f0)
    k = k_guess
    for _ in range(30):
        if abs(d - target_m) < tol:
            break
        f_new = max(0.0, f + k * (target_m - d))
        d_new = deflect(f_new)
        if abs(d_new - d) > 1e-3 * tol:
            k = max(k_guess * 0.1, (f_new - f) / (d_new - d))
        f, d = f_new, d_new
    return f, d


def twin_probe_data(sim, settings: TwinPushSettings | None = None) -> dict[str, np.ndarray]:
    """Run the probe pushes on a :class:`~ufsmm_sim.sim.SimBackend` (robot at rest, coils
    off). Returns SI arrays ``axis`` (str), ``displacement_m`` (probe tip position),
    ``force_N`` (probe reading), ``time_s``, in push order (x, then y), ready for
    :func:`probe_csv_from_arrays`."""
    s = settings or TwinPushSettings()
    rng = np.random.default_rng(s.seed)
    lim = np.asarray(sim.robot.deflection_limit_m, dtype=float)
    axes, disp, force, times = [], [], [], []
    sim.set_currents(np.zeros(sim.n_coils))
    for i, name in enumerate(AXES):
        rng_N = float(sim.robot.range_N[i])
        noise = s.noise_fraction * rng_N
        step = lim[i] / s.n_contact
        tol = s.tol_fraction * step
        for p in np.linspace(0.0, s.gap_m, s.n_pre, endpoint=False):
            axes.append(name)
            disp.append(p)
            force.append(rng.normal(0.0, noise))  # the probe touches nothing yet
            times.append(sim.state().t_s)
        f, k = 0.0, rng_N / lim[i]  # the servo's first guess only
        target = 0.0
        for j in range(s.n_contact):
            target = (j + 0.5) * step
            f, _ = _servo_probe(sim, i, target, f, k, s, tol)
            axes.append(name)
            disp.append(s.gap_m + target)
            force.append(f + rng.normal(0.0, noise))
            times.append(sim.state().t_s)
        f_stop = f * lim[i] / target  # measured spring force at the stop
        k_frame = s.frame_stiffness_ratio * f_stop / lim[i]
        for j in range(s.n_post):
            over = (j + 0.5) * step
            axes.append(name)
            disp.append(s.gap_m + lim[i] + over)
            force.append(f_stop + k_frame * over + rng.normal(0.0, noise))
            times.append(sim.state().t_s)
        sim.apply_probe_force((0.0, 0.0), hold_robot=True)
        sim.step(0.2)
    return {
        "axis": np.array(axes),
        "displacement_m": np.array(disp),
        "force_N": np.array(force),
        "time_s": np.array(times),
    }
