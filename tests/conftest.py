"""Shared fixtures. Rendering tests need EGL; the package sets MUJOCO_GL=egl on import."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The steering repo's shared/ folder beside the checkout (reference frames, paper)."""
    if not SHARED.exists():
        pytest.skip(f"needs the shared/ folder beside the checkout ({SHARED} is missing)")
    return SHARED
