"""A calibration as a robot catalog entry (the format of ``models/robots.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from ufsmm_sim.calibration.data import AXES, CATALOG_KEYS
from ufsmm_sim.calibration.fit import CalibrationResult
from ufsmm_sim.errors import ConfigError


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
