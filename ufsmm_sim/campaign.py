"""Campaigns: many generated layouts run in parallel, scored, summarised.

``ufsmm-sim campaign --kinds row,square --seeds 0:200 --out DIR`` draws the layout of every
(kind, seed) (:func:`ufsmm_sim.layouts.draw_layout`), runs it through the ordinary scenario
runner with that seed, and writes

* ``campaign.json``: ``runs`` (one record per run, :data:`RECORD_KEYS` first) and
  ``aggregate`` (per kind and overall: success rate with a 95% Wilson score interval,
  placement error and force percentiles, failure counts);
* ``campaign.md``: the same as tables; ``campaign.png``: success by kind with its interval,
  and the placement-error histogram;
* ``runs/KIND_SEED/``: every failing run's folder, kept for replay (``scenario.yaml``,
  ``summary.json``, ``log.csv``, ``autopilot.log``, ``force.png``; replay it with
  ``ufsmm-sim scenario runs/KIND_SEED/scenario.yaml --seed SEED``); a passing run keeps only
  ``scenario.yaml`` and ``summary.json`` unless asked to keep everything.

Runs write light outputs: no lossless session and no video unless ``video=True`` (a run
folder is ~0.5 MB, not the 150-300 MB of a full session).

The runs are independent tasks of :mod:`ufsmm_sim.parallel` (a local process pool on all
cores by default, or Ray); a run is a function of (kind, seed) only, so the same pair gives
the same record on the pool, inline and on Ray (``wall_time_s`` aside).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RECORD_KEYS = (
    "kind",
    "seed",
    "success",
    "failure_reasons",
    "placement_error_um",
    "max_true_force_uN",
    "max_tracked_force_uN",
    "violations",
    "wall_time_s",
    "sim_time_s",
)
"""Keys every run record starts with (more follow: robot, threshold, parts, attempts, ...).
``placement_error_um`` is the largest over the run's pushed parts (per part in
``placement_error_by_part_um``)."""
LIGHT_KEEP = ("scenario.yaml", "summary.json")
"""What a passing run's folder keeps by default."""


@dataclass(frozen=True)
class RunItem:
    """One campaign run: a generated layout (``kind``, ``seed``), run with ``seed``."""

    kind: str
    seed: int
    out_dir: str
    campaign_dir: str
    video: bool = False
    keep_passing: bool = False


def parse_seeds(text: str) -> list[int]:
    """``"A:B"`` -> A..B-1, ``"S"`` -> [S], ``"1,5,9"`` -> those.

    Raises
    ------
    ConfigError
        Anything else, or an empty or negative range.
    """
    from ufsmm_sim.errors import ConfigError

    t = str(text).strip()
    try:
        if ":" in t:
            a, b = (int(v) for v in t.split(":"))
            seeds = list(range(a, b))
        else:
            seeds = [int(v) for v in t.split(",")]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0:
        raise ConfigError(
            f"--seeds {text!r} is not allowed; expected A:B (seeds A to B-1, 0 <= A < B), "
            "S, or a comma list of seeds >= 0"
        )
    return seeds


def parse_kinds(text: str) -> list[str]:
    """Comma list of layout kinds (``all``: every kind)."""
    from ufsmm_sim.errors import ConfigError
    from ufsmm_sim.layouts import KINDS

    kinds = list(KINDS) if text.strip() == "all" else [k.strip() for k in text.split(",")]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ConfigError(
            f"--kinds {text!r} is not allowed: {bad or 'empty'}; expected a comma list of "
            f"{list(KINDS)} or 'all'"
        )
    return kinds


def _configure_worker() -> None:
    """One thread per worker process for OpenCV (the pool already uses every core)."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover - OpenCV is a dependency; threads are a tuning
        pass


def run_one(item: RunItem) -> dict:
    """Generate, run and score one layout; returns its record (never raises: an error is a
    failed run whose reason names it; the traceback goes to ``error.txt``)."""
    from ufsmm_sim.layouts import draw_layout, to_yaml
    from ufsmm_sim.scenario import run_scenario
    from ufsmm_sim.scenario_spec import load_scenario

    _configure_worker()
    out = Path(item.out_dir)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rel = str(out.relative_to(item.campaign_dir)) if item.campaign_dir else str(out)
    rec: dict = {
        "kind": item.kind,
        "seed": item.seed,
        "success": False,
        "failure_reasons": [],
        "placement_error_um": None,
        "max_true_force_uN": None,
        "max_tracked_force_uN": None,
        "violations": None,
        "wall_time_s": None,
        "sim_time_s": None,
    }
    t0 = time.perf_counter()
    try:
        doc = draw_layout(item.kind, item.seed)
        path = out / "scenario.yaml"
        path.write_text(to_yaml(doc))
        sc = load_scenario(path)
        sc = dataclasses.replace(
            sc, outputs={**sc.outputs, "video": bool(item.video), "session": False}
        )
        s = run_scenario(sc, out, seed=item.seed).summary
        errs = s["placement_error_um"]
        rec.update(
            success=bool(s["success"]),
            failure_reasons=list(s["failure_reasons"]),
            placement_error_um=max(errs.values()) if errs else 0.0,
            max_true_force_uN=s["max_true_force_uN"],
            max_tracked_force_uN=s["max_tracked_force_uN"],
            violations=int(s["violations"]),
            wall_time_s=s["wall_time_s"],
            sim_time_s=round(float(s["sim_time_s"]), 4),
            placement_error_by_part_um=errs,
            robot=int(doc["robot"]),
            threshold_uN=float(doc["threshold_uN"]),
            threshold_axis=doc["threshold_axis"],
            n_parts=len(doc["parts"]),
            n_tasks=len(doc["tasks"]),
            attempts=s["attempts"],
            tasks_done=s["tasks_done"],
        )
    except Exception as exc:
        (out / "error.txt").write_text(traceback.format_exc())
        rec["failure_reasons"] = [f"error: {type(exc).__name__}: {exc}"]
        rec["wall_time_s"] = round(time.perf_counter() - t0, 3)
    if rec["success"] and not item.keep_passing:
        for p in out.iterdir():
            if p.name not in LIGHT_KEEP:
                if p.is_dir():
                    shutil.rmtree(p)
                else:
                    p.unlink()
    rec["run_dir"] = rel
    return rec


@dataclass(frozen=True)
class ScenarioItem:
    """A scenario file run with ``seed`` into ``out_dir`` (light outputs)."""

    path: str
    seed: int
    out_dir: str


def run_scenario_file(item: ScenarioItem) -> dict:
    """Run a scenario file with light outputs; returns its ``summary.json`` content (a task
    for :mod:`ufsmm_sim.parallel`: the shipped scenarios on many seeds)."""
    from ufsmm_sim.scenario import run_scenario
    from ufsmm_sim.scenario_spec import load_scenario

    _configure_worker()
    sc = load_scenario(item.path)
    sc = dataclasses.replace(sc, outputs={**sc.outputs, "video": False, "session": False})
    return run_scenario(sc, Path(item.out_dir), seed=item.seed).summary


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (95% for the default z).

    Chosen over the normal (Wald) interval because it stays inside [0, 1] and keeps close to
    its nominal coverage near 0% and 100%, where campaign success rates sit.
    """
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def _percentiles(values) -> dict | None:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return None
    return {
        "p50": round(float(np.percentile(v, 50)), 3),
        "p90": round(float(np.percentile(v, 90)), 3),
        "p99": round(float(np.percentile(v, 99)), 3),
        "max": round(float(v.max()), 3),
    }


def _group(runs: list[dict]) -> dict:
    n = len(runs)
    k = sum(1 for r in runs if r["success"])
    lo, hi = wilson(k, n)
    return {
        "runs": n,
        "successes": k,
        "success_rate": round(k / n, 4) if n else None,
        "ci95": [round(lo, 4), round(hi, 4)],
        "runs_with_violations": sum(1 for r in runs if (r["violations"] or 0) > 0),
        "failures_without_reason": sum(
            1 for r in runs if not r["success"] and not r["failure_reasons"]
        ),
        "placement_error_um": _percentiles(r["placement_error_um"] for r in runs),
        "max_true_force_uN": _percentiles(r["max_true_force_uN"] for r in runs),
        "max_tracked_force_uN": _percentiles(r["max_tracked_force_uN"] for r in runs),
        "force_over_threshold": _percentiles(
            (r["max_true_force_uN"] / r["threshold_uN"])
            if r.get("threshold_uN") and r["max_true_force_uN"] is not None
            else None
            for r in runs
        ),
        "sim_time_s": _percentiles(r["sim_time_s"] for r in runs),
        "wall_time_s": _percentiles(r["wall_time_s"] for r in runs),
    }


def aggregate(runs: list[dict]) -> dict:
    """Per kind and overall: success rate with its 95% Wilson interval, percentiles
    (p50/p90/p99/max) of placement error, true and tracked force, force / threshold, sim
    and wall time, and counts of runs with violations or failures without a reason."""
    kinds = sorted({r["kind"] for r in runs}, key=lambda k: [r["kind"] for r in runs].index(k))
    return {
        "interval": "Wilson score, 95%",
        "overall": _group(runs),
        "by_kind": {k: _group([r for r in runs if r["kind"] == k]) for k in kinds},
    }


def run_campaign(
    kinds: list[str],
    seeds: list[int],
    out_dir: str | Path,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    progress=None,
    video: bool = False,
    keep_passing: bool = False,
    pairs: list[tuple[str, int]] | None = None,
) -> dict:
    """Run every (kind, seed) and write the campaign's outputs (see the module docstring).

    Parameters
    ----------
    kinds, seeds : list
        Every kind with every seed (ignored when ``pairs`` is given).
    out_dir : path
    workers : int, optional
        Local processes (default: all cores; 1: inline).
    ray_address : str, optional
        Run on Ray: ``"auto"``, ``"HOST:PORT"`` or ``"local"``.
    progress : callable, optional
        ``progress(done, total)``.
    video, keep_passing : bool
        Write each run's video; keep passing runs' full folders.
    pairs : list of (kind, seed), optional
        Exactly these runs, in this order.

    Returns
    -------
    dict
        The content of ``campaign.json``.
    """
    from ufsmm_sim import __version__
    from ufsmm_sim.parallel import TaskPool

    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if pairs is None:
        pairs = [(k, int(s)) for k in kinds for s in seeds]
    items = [
        RunItem(k, int(s), str(out / "runs" / f"{k}_{s}"), str(out), video, keep_passing)
        for k, s in pairs
    ]
    t0 = time.perf_counter()
    with TaskPool(workers=workers, ray_address=ray_address) as pool:
        engine, parallel = pool.kind, pool.parallelism
        runs = pool.map(run_one, items, progress=progress)
    wall = time.perf_counter() - t0
    campaign = {
        "version": __version__,
        "kinds": list(dict.fromkeys(k for k, _ in pairs)),
        "seeds": sorted({int(s) for _, s in pairs}),
        "engine": engine,
        "parallelism": parallel,
        "wall_time_s": round(wall, 2),
        "runs_per_hour": round(len(runs) / wall * 3600, 1) if wall > 0 else None,
        "machine": machine_line(),
        "aggregate": aggregate(runs),
        "runs": runs,
    }
    (out / "campaign.json").write_text(json.dumps(campaign, indent=1))
    (out / "campaign.md").write_text(markdown(campaign))
    plot(campaign, out / "campaign.png")
    return campaign


def merge_campaigns(campaigns: list[dict]) -> dict:
    """One campaign from slices of it run separately (``campaign.json`` contents): their runs
    together, aggregated afresh; wall times and runs per hour summed over the slices'
    engines (slices run one after another on one machine).

    Raises
    ------
    ValueError
        If a (kind, seed) occurs in two slices, or the slices' package versions differ.
    """
    if not campaigns:
        raise ValueError("merge_campaigns needs at least one campaign")
    versions = {c["version"] for c in campaigns}
    if len(versions) > 1:
        raise ValueError(f"the slices come from different versions: {sorted(versions)}")
    runs, seen = [], set()
    for c in campaigns:
        for r in c["runs"]:
            key = (r["kind"], int(r["seed"]))
            if key in seen:
                raise ValueError(f"{key[0]} seed {key[1]} occurs in two slices")
            seen.add(key)
            runs.append(r)
    wall = sum(float(c["wall_time_s"]) for c in campaigns)
    return {
        "version": campaigns[0]["version"],
        "kinds": list(dict.fromkeys(k for c in campaigns for k in c["kinds"])),
        "seeds": sorted({int(r["seed"]) for r in runs}),
        "engine": "+".join(dict.fromkeys(c["engine"] for c in campaigns)),
        "parallelism": max(int(c["parallelism"]) for c in campaigns),
        "wall_time_s": round(wall, 2),
        "runs_per_hour": round(len(runs) / wall * 3600, 1) if wall > 0 else None,
        "machine": " / ".join(dict.fromkeys(c["machine"] for c in campaigns)),
        "slices": len(campaigns),
        "aggregate": aggregate(runs),
        "runs": runs,
    }


def machine_line() -> str:
    """CPU, cores and the load average when called."""
    import os
    import platform

    from ufsmm_sim.machine import cpu_name, load_average

    return (
        f"{cpu_name()}, {os.cpu_count()} cores, load average {load_average()}, "
        f"Python {platform.python_version()}"
    )


def _pct(g: dict | None, key: str) -> str:
    return "-" if not g else f"{g[key]:.1f}"


def markdown(campaign: dict) -> str:
    """``campaign.md``: per-kind table, failures with their reasons."""
    agg = campaign["aggregate"]
    lines = [
        f"# Campaign: {', '.join(campaign['kinds'])}, seeds {campaign['seeds'][0]}-"
        f"{campaign['seeds'][-1]}",
        "",
        f"ufsmm-sim {campaign['version']}; {campaign['engine']} x {campaign['parallelism']}; "
        f"{campaign['wall_time_s']:.0f} s wall, {campaign['runs_per_hour']} runs/hour; "
        f"{campaign['machine']}.",
        f"Success: every pushed part within its tolerance (twin truth), no frame above the "
        f"threshold in true force, every task verified. Interval: {agg['interval']}.",
        "",
        "| kind | runs | success | 95% interval | runs with violations | placement error p50 / p90 / max (um) | max true force p50 / max (uN) | force / threshold max | sim time p50 (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [*agg["by_kind"].items(), ("**all**", agg["overall"])]
    for k, g in rows:
        pe, f, ft = g["placement_error_um"], g["max_true_force_uN"], g["force_over_threshold"]
        ftmax = "-" if not ft else f"{ft['max']:.2f}"
        lines.append(
            f"| {k} | {g['runs']} | {g['successes']} ({100 * (g['success_rate'] or 0):.1f}%) | "
            f"{100 * g['ci95'][0]:.1f}-{100 * g['ci95'][1]:.1f}% | {g['runs_with_violations']} | "
            f"{_pct(pe, 'p50')} / {_pct(pe, 'p90')} / {_pct(pe, 'max')} | "
            f"{_pct(f, 'p50')} / {_pct(f, 'max')} | "
            f"{ftmax} | {_pct(g['sim_time_s'], 'p50')} |"
        )
    failed = [r for r in campaign["runs"] if not r["success"]]
    lines += ["", f"## Failures ({len(failed)})", ""]
    if not failed:
        lines.append("None.")
    for r in failed:
        why = "; ".join(r["failure_reasons"]) or "(no reason recorded)"
        lines.append(f"- `{r['kind']}` seed {r['seed']} ({r['run_dir']}): {why}")
    return "\n".join(lines) + "\n"


def plot(campaign: dict, path: Path) -> None:
    """``campaign.png``: success rate by kind with its 95% interval; histogram of the
    largest placement error per run with the tolerance band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agg = campaign["aggregate"]
    kinds = list(agg["by_kind"])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    rates = [100 * (agg["by_kind"][k]["success_rate"] or 0) for k in kinds]
    lo = [100 * agg["by_kind"][k]["ci95"][0] for k in kinds]
    hi = [100 * agg["by_kind"][k]["ci95"][1] for k in kinds]
    x = np.arange(len(kinds))
    a1.bar(x, rates, color="tab:green", alpha=0.8)
    a1.errorbar(
        x,
        rates,
        yerr=[np.subtract(rates, lo), np.subtract(hi, rates)],
        fmt="none",
        ecolor="k",
        capsize=4,
    )
    for xi, k in zip(x, kinds, strict=True):
        g = agg["by_kind"][k]
        a1.text(xi, 2, f"{g['successes']}/{g['runs']}", ha="center", fontsize=8, color="w")
    a1.axhline(95, color="tab:red", ls="--", lw=1, label="95%")
    a1.set_xticks(x, [k.replace("_", "\n") for k in kinds], fontsize=8)
    a1.set_ylim(0, 105)
    a1.set_ylabel("success (%), 95% Wilson interval")
    a1.set_title("success by kind")
    a1.legend(loc="lower right", fontsize=8)
    errs = [
        r["placement_error_um"] for r in campaign["runs"] if r["placement_error_um"] is not None
    ]
    if errs:
        top = max(100.0, min(max(errs), 2000.0))
        bins = np.linspace(0, top, 41)
        a2.hist(np.clip(errs, 0, top), bins=bins, color="tab:blue")
    a2.axvspan(40, 60, color="tab:red", alpha=0.15, label="tolerance 40-60 um")
    a2.set_xlabel("largest placement error per run (um, twin truth; clipped)")
    a2.set_ylabel("runs")
    a2.set_title(f"placement error ({len(errs)} runs)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
