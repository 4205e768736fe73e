"""The identifiable twin parameters and their one mapping onto a rig file.

Every fitted quantity is a multiplicative scale on a base rig mapping (1 = unchanged), so a
fitted rig file keeps the base file's schema and a fit can start from any rig. This module
is the only place that knows how a scale enters the rig mapping (:func:`apply_params`); the
coil model, the Ni body and the film drag may change underneath as long as these keys keep
their meaning:

===================  =====================================  ==================================
parameter name       rig mapping key it scales              physical meaning
===================  =====================================  ==================================
``ni_moment_scale``  ``fitted.ni_moment_scale``             magnetic volume of the Ni body
``coil_gain_k``      ``coils[k].gain`` (k = 0..3)           strength of coil k (+x, -x, +y, -y)
``drag_scale``       ``substrate.film_gap_m`` (divided)     film drag mu A / h (h = gap)
``friction``         ``substrate.friction``                 Coulomb friction with the floor
``stiffness``        the robot's Kx, Ky (session robot)     spring stiffness (normally
                                                            calibrated, not fitted)
===================  =====================================  ==================================

:data:`PRIOR` is the documented range of plausible values relative to the shipped default
rig (what the random-draw tests sample, and what ``fit`` reports a result against); it is
not a constraint of the fit, whose bounds are wider.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ufsmm_sim.errors import ConfigError

PARAM_GROUPS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction", "stiffness")
"""Groups a fit may name; ``coil_gain`` expands to one parameter per identifiable coil."""

DEFAULT_PARAMS = ("ni_moment_scale", "coil_gain", "drag_scale", "friction")

PRIOR: dict[str, tuple[float, float]] = {
    "ni_moment_scale": (0.6, 1.5),
    "coil_gain": (0.85, 1.15),
    "drag_scale": (0.5, 2.0),
    "friction": (0.5, 1.5),
    "stiffness": (0.9, 1.1),
}
"""Documented prior ranges of each scale against the shipped default rig: the Ni body's
effective moment (its thickness, purity and glue line are unknown: x0.6-1.5), the film gap
(x0.5-2, so drag x0.5-2), friction (x0.5-1.5 around 0.4, the 0.3-0.55 of the literature and
a margin) and each coil's strength relative to the reference coil (winding and core
tolerances: x0.85-1.15). Stiffness is calibrated (Table I, 8-day drift well under 10 %)."""


@dataclass(frozen=True)
class TwinParams:
    """Identifiable twin parameters as scales on a base rig (1 = unchanged).

    Attributes
    ----------
    ni_moment_scale : float
        Multiplies the base rig's ``fitted.ni_moment_scale`` (the Ni body's volume).
    coil_gain : tuple of 4 float
        Multiply each coil's ``gain`` (order +x, -x, +y, -y).
    drag_scale : float
        Film drag scale; the base ``substrate.film_gap_m`` is divided by it (drag = mu A / h).
    friction_scale : float
        Multiplies ``substrate.friction``.
    stiffness_scale : float
        Multiplies both spring stiffnesses of the robot (optional; normally calibrated).
    """

    ni_moment_scale: float = 1.0
    coil_gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    drag_scale: float = 1.0
    friction_scale: float = 1.0
    stiffness_scale: float = 1.0

    def as_dict(self) -> dict:
        return {
            "ni_moment_scale": self.ni_moment_scale,
            "coil_gain": list(self.coil_gain),
            "drag_scale": self.drag_scale,
            "friction_scale": self.friction_scale,
            "stiffness_scale": self.stiffness_scale,
        }

    def scale_of(self, name: str) -> float:
        """The scale of one parameter name (``coil_gain_k``, ``friction``, ...)."""
        if name.startswith("coil_gain_"):
            return float(self.coil_gain[int(name[-1])])
        return float(
            {
                "ni_moment_scale": self.ni_moment_scale,
                "drag_scale": self.drag_scale,
                "friction": self.friction_scale,
                "stiffness": self.stiffness_scale,
            }[name]
        )


def apply_params(rig_dict: dict, params: TwinParams) -> dict:
    """A deep copy of a rig mapping with ``params`` applied (schema unchanged).

    The stiffness scale is not a rig key: it acts on the session's robot
    (:func:`scaled_robot`).
    """
    d = json.loads(json.dumps(rig_dict))  # deep copy of plain YAML data
    for c, g in zip(d["coils"], params.coil_gain, strict=True):
        c["gain"] = float(c.get("gain", 1.0)) * float(g)
    d["substrate"]["film_gap_m"] = float(d["substrate"]["film_gap_m"]) / params.drag_scale
    d["substrate"]["friction"] = float(d["substrate"]["friction"]) * params.friction_scale
    fitted = dict(d.get("fitted") or {})
    fitted["ni_moment_scale"] = float(fitted.get("ni_moment_scale", 1.0)) * params.ni_moment_scale
    d["fitted"] = fitted
    return d


def scaled_robot(robot, params: TwinParams):
    """The session's robot with the stiffness scale applied (the same object if 1)."""
    if params.stiffness_scale == 1.0:
        return robot
    k = robot.k_N_per_m * params.stiffness_scale
    return robot.with_stiffness(float(k[0]), float(k[1]))


def params_from_vector(names: list[str], scales) -> TwinParams:
    """TwinParams with the named scales set (others 1)."""
    kw: dict = {}
    gains = [1.0, 1.0, 1.0, 1.0]
    for n, v in zip(names, scales, strict=True):
        v = float(v)
        if n.startswith("coil_gain_"):
            gains[int(n[-1])] = v
        elif n == "friction":
            kw["friction_scale"] = v
        elif n == "stiffness":
            kw["stiffness_scale"] = v
        elif n in ("ni_moment_scale", "drag_scale"):
            kw[n] = v
        else:
            raise ConfigError(f"unknown fit parameter {n!r}")
    return TwinParams(coil_gain=tuple(gains), **kw)


def prior_range(name: str) -> tuple[float, float]:
    """:data:`PRIOR` range of one parameter name."""
    return PRIOR["coil_gain" if name.startswith("coil_gain_") else name]


def draw_params(rng: np.random.Generator, ref_coil: int | None = 0) -> TwinParams:
    """Hidden parameters drawn uniformly in log space from :data:`PRIOR` (every coil gain
    but ``ref_coil`` drawn; the reference coil stays 1; stiffness stays calibrated)."""

    def u(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    gains = tuple(1.0 if k == ref_coil else u(*PRIOR["coil_gain"]) for k in range(4))
    return TwinParams(
        ni_moment_scale=u(*PRIOR["ni_moment_scale"]),
        coil_gain=gains,
        drag_scale=u(*PRIOR["drag_scale"]),
        friction_scale=u(*PRIOR["friction"]),
    )
