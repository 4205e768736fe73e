"""The public API at the package top: every name imports from ``ufsmm_sim``, lazily (the
package import stays light), and the README's example runs as written."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from tests.conftest import REPO


def test_import_is_light_and_names_resolve():
    code = (
        "import sys, ufsmm_sim\n"
        "heavy = [m for m in ('mujoco', 'cv2', 'scipy', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "for n in ufsmm_sim.__all__: getattr(ufsmm_sim, n)\n"
        "print(len(ufsmm_sim.__all__))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True
    )
    assert int(out.stdout) >= 20
    import ufsmm_sim

    for name in ("load_robot", "load_rig", "SimBackend", "RigBackend", "ColorTracker",
                 "run_scenario", "State", "Frame", "ForceReading", "Observation"):  # fmt: skip
        assert name in ufsmm_sim.__all__
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = ufsmm_sim.nope


def _example(doc: str) -> str:
    """The indented literal block after the docstring's first ``::``."""
    lines = []
    for line in doc.split("::", 1)[1].splitlines()[1:]:
        if line.strip() and not line.startswith("    "):
            break
        lines.append(line[4:])
    return "\n".join(lines).strip()


def test_readme_example_runs(tmp_path):
    """The package docstring's example (also in the README) runs and prints what it says."""
    import ufsmm_sim

    code = _example(ufsmm_sim.__doc__)
    readme = (REPO / "README.md").read_text()
    assert code.strip() in readme, "the README's API example differs from the package's"
    code = code.replace('"runs/sq"', repr(str(tmp_path / "sq")))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=600
    )
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert re.match(r"True -?\d+\.\d+", first), first
    assert abs(float(first.split()[1])) < 0.5  # an undeflected spring reads ~0 uN
