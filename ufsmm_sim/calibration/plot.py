"""The calibration figure (force vs deflection per push with the fit, like Fig. 4c)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ufsmm_sim.calibration.data import CONTACT, POST_KNEE, PRE_CONTACT
from ufsmm_sim.calibration.fit import CalibrationResult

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
