"""The fit of an axis: pooled within-push slope, range, resolution, drift."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ufsmm_sim.calibration.data import (
    AXES,
    CONTACT,
    MIN_CONTACT_POINTS,
    POST_KNEE,
    PRE_CONTACT,
    ProbeData,
)
from ufsmm_sim.calibration.segment import Segmentation, segment_push
from ufsmm_sim.catalog import PIXEL_SIZE_M
from ufsmm_sim.errors import ConfigError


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
