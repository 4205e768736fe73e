"""The wheel must contain every subpackage and the shipped data (a fresh install runs from
it, not from this checkout)."""

from __future__ import annotations

import tomllib

from tests.conftest import REPO


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(
        tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(REPO).parts)
        for p in (REPO / "ufsmm_sim").rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert found - listed == set(), f"subpackages missing from pyproject packages: {found - listed}"
    assert {"ufsmm_sim.models", "ufsmm_sim.scenarios"} <= listed
