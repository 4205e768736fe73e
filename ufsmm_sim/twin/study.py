"""Identification study: hidden parameters drawn from the prior, sessions recorded in the
twin under them, ``fit`` run blind, and the result scored against the hidden truth.

One draw (:func:`identification_draw`) is a pure function of its seed and settings and
returns a plain record, so draws run in parallel (:func:`ufsmm_sim.parallel.map_tasks`) for
tests and benchmarks alike.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class DrawConfig:
    """Settings of one identification draw.

    Attributes
    ----------
    seed : int
        Seeds the hidden draw (:func:`~ufsmm_sim.twin.params.draw_params`) and the camera
        noise of the recorded sessions.
    robot : int
        Catalog robot.
    workers : int
        Processes for this draw's fit (1: inline, when draws themselves run in parallel).
    roi_px : int
        Render window around the tracked robot (full frames for the tracker's calibration).
    n_boot : int
        Bootstrap resamples.
    hidden : dict, optional
        Fixed hidden scales instead of a draw (``TwinParams`` fields).
    staged, max_nfev :
        Passed to :func:`~ufsmm_sim.twin.fit.fit` (``staged=False``: the joint fit alone).
    observe : str
        ``"auto"``: the tracked readings (the point); ``"truth"``: the twin's ground truth
        (to separate the tracker's share of the error from the fit's).
    """

    seed: int
    robot: int = 6
    workers: int = 1
    roi_px: int = 384
    n_boot: int = 2000
    hidden: dict | None = None
    staged: bool = True
    max_nfev: int = 8
    observe: str = "auto"


def record_identification_sessions(root, hidden, *, robot: int = 6, seed: int = 0, roi_px=384):
    """Record the ``wall``, ``post`` and ``check`` sessions of
    :func:`~ufsmm_sim.twin.excite.identification_plans` under ``hidden`` (noisy frames, the
    colour tracker's readings; frames not stored). Returns their folders by name."""
    from ufsmm_sim.catalog import load_robot
    from ufsmm_sim.twin.compare import default_tracker_factory
    from ufsmm_sim.twin.excite import (
        IDENTIFICATION_STARTS,
        ExcitationPolicy,
        identification_plans,
        identification_scene,
    )
    from ufsmm_sim.twin.synth import record_synthetic_session

    factory = default_tracker_factory()
    if factory is None:
        raise RuntimeError("the identification sessions need the colour tracker")
    rob = load_robot(robot)
    # contact: a tracked force above the tracker's noise in motion (0.6 resolution)
    contact = 0.75 * float(np.min(rob.resolution_N))
    # the first push level at 30 % of the push axis' range: the strongest later push
    # ((1.1 / 0.8)^2 = 1.9 x) stays under ~60 % of it
    target = 0.30 * float(rob.range_N[1])
    out = {}
    for k, (name, plan) in enumerate(identification_plans().items()):
        path = Path(root) / name
        record_synthetic_session(
            path,
            ExcitationPolicy(plan, contact_N=contact, target_N=target),
            robot=robot,
            hidden=hidden,
            scene=identification_scene(),
            pose=IDENTIFICATION_STARTS[name],
            seed=seed * 10 + k,
            tracker_factory=factory,
            store_frames=False,
            roi_px=roi_px,
        )
        out[name] = path
    return out


def identification_draw(cfg: DrawConfig) -> dict:
    """Draw hidden parameters, record, fit blind, score. Returns a plain record:

    ``hidden``, ``fitted``, ``ci95``, ``rel_error`` (fitted / hidden - 1), ``covered``
    (hidden inside the 95 % interval), ``identifiable``, ``cost_fit``, ``cost_truth``,
    ``cost_truth_jitter`` (spread of the cost at the truth under 0.3 % perturbations: the
    twin's own roughness), ``heldout_rmse_uN`` (free-running replay of the held-out session,
    tracked force vs the fitted twin's force; default rig for comparison),
    ``resolution_uN``, ``fit_seconds``, ``record_seconds``, ``evaluations``.
    """
    from ufsmm_sim.twin.fit import FitProblem, fit, session_errors
    from ufsmm_sim.twin.params import TwinParams, draw_params
    from ufsmm_sim.twin.replay import load_rig_dict, load_session

    rng = np.random.default_rng(cfg.seed)
    hidden = TwinParams(**cfg.hidden) if cfg.hidden else draw_params(rng, ref_coil=0)
    base, _ = load_rig_dict(None)
    with tempfile.TemporaryDirectory(prefix="ufsmm-draw-") as tmp:
        t0 = time.perf_counter()
        paths = record_identification_sessions(
            tmp, hidden, robot=cfg.robot, seed=cfg.seed, roi_px=cfg.roi_px
        )
        t_rec = time.perf_counter() - t0
        train = [load_session(paths[k], observe=cfg.observe) for k in ("wall", "post")]
        held = load_session(paths["check"], observe=cfg.observe)
    res = fit(
        train,
        base,
        workers=cfg.workers,
        n_boot=cfg.n_boot,
        seed=cfg.seed,
        errors=False,
        staged=cfg.staged,
        max_nfev=cfg.max_nfev,
    )
    prob = FitProblem(train, base, res.names)
    cost_truth = prob.cost(hidden)
    jit = np.random.default_rng(cfg.seed + 1).normal(0, 0.003, (3, len(res.names)))
    costs = [0.5 * float(r @ r) for r in prob.residuals([prob.x_of(hidden) + j for j in jit])]
    truth = np.array([hidden.scale_of(n) for n in res.names])
    after = session_errors(held, base, res.params)
    before = session_errors(held, base, TwinParams())
    return {
        "seed": cfg.seed,
        "names": res.names,
        "hidden": truth.tolist(),
        "fitted": res.scales.tolist(),
        "ci95": res.ci95.tolist(),
        "sigma_iid": res.sigma_iid.tolist(),
        "rel_error": (res.scales / truth - 1).tolist(),
        "covered": [bool(lo <= t <= hi) for t, (lo, hi) in zip(truth, res.ci95, strict=True)],
        "identifiable": [res.identifiable(n) for n in res.names],
        "cost_fit": res.cost_after,
        "cost_truth": cost_truth,
        "cost_truth_jitter": float(np.std(costs + [cost_truth], ddof=1)),
        "cost_fit_jitter": res.cost_jitter,
        "heldout_rmse_uN": after["force_rmse_uN"],
        "heldout_rmse_default_uN": before["force_rmse_uN"],
        "heldout_frames": after["frames"],
        "resolution_uN": float(np.min(train[0].robot.resolution_N) * 1e6),
        "fit_seconds": res.seconds,
        "record_seconds": t_rec,
        "evaluations": res.evaluations,
        "stages": [
            {
                k: v
                for k, v in st.items()
                if k in ("stage", "seconds", "evaluations", "cost", "nfev", "njev", "message")
            }
            for st in res.stages
        ],
        "notes": res.notes,
        "nan": [not math.isfinite(v) for v in res.scales],
    }
