"""The wheel must contain every subpackage and the shipped data (a fresh install runs from
it, not from this checkout)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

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


def test_the_firmware_sources_ship_as_package_data():
    """Everything the emulator build needs (ufsmm_sim.rig.emulator.BUILD_FILES) is matched by
    the package-data patterns of ufsmm_sim.hardware, and the checkout marker is not."""
    from ufsmm_sim.rig.emulator import BUILD_FILES

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"]["ufsmm_sim.hardware"] == "hardware"
    hw = REPO / "hardware"
    shipped = {f for pattern in cfg["package-data"]["ufsmm_sim.hardware"] for f in hw.glob(pattern)}
    needed = {f for pattern in BUILD_FILES for f in hw.glob(pattern)}
    assert len(needed) >= 6  # 2 Makefiles, main.c, protocol.c, protocol.h, config.h, ufsmm_emu.c
    assert needed <= shipped, needed - shipped
    assert hw / ".shipped" not in shipped and (hw / ".shipped").exists()
    assert not any("build" in f.relative_to(hw).parts for f in shipped)  # no build outputs


@pytest.mark.slow
def test_installed_package_runs_rig_emulate_from_another_folder(tmp_path):
    """As a user would: install the package (pip, from a copy of the tracked files) into a
    fresh venv that sees the system's site-packages for the heavy dependencies, then run
    `ufsmm-sim rig emulate` from an unrelated folder. The firmware is built on first use
    into the user cache and reused the second time; with the compilers missing from PATH
    and an empty cache the command exits 2 naming the packages to install."""
    from tests.rig.rawlink import RawLink
    from ufsmm_sim.rig import protocol as p
    from ufsmm_sim.rig.emulator import missing_tools

    if missing_tools():
        pytest.skip("needs the firmware toolchain: " + ", ".join(missing_tools()))
    if shutil.which("git") is None:
        pytest.skip("needs git (to copy the tracked files)")
    src = tmp_path / "src"
    files = subprocess.run(
        ["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, files):
        rel = name.decode()
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    pip = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", str(src)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if pip.returncode != 0 and "Could not find a version that satisfies" in pip.stderr:
        pytest.skip("pip could not fetch the build backend (setuptools) from a package index")
    assert pip.returncode == 0, pip.stderr
    exe = venv / "bin" / "ufsmm-sim"
    cache = tmp_path / "cache"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "UFSMM_SIM_CACHE")}
    env["XDG_CACHE_HOME"] = str(cache)

    def emulate_once() -> str:
        proc = subprocess.Popen(
            [str(exe), "rig", "emulate"],
            cwd=elsewhere,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            line = proc.stdout.readline()
            assert line.startswith("PORT /dev/pts/"), line + proc.stderr.read()
            link = RawLink(line.split()[1])
            try:
                hello = link.request(p.HELLO_REQ)
                assert hello is not None and p.Hello.unpack(hello.payload).n_coils == 4
            finally:
                link.close()
        finally:
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        return line

    emulate_once()
    builds = sorted((cache / "ufsmm-sim").glob("emulator-*"))
    assert len(builds) == 1 and (builds[0] / "complete").exists()
    elf = builds[0] / "firmware" / "build" / "ufsmm_coil.elf"
    mtime = elf.stat().st_mtime_ns
    emulate_once()  # reuses the cached build
    assert elf.stat().st_mtime_ns == mtime
    assert sorted((cache / "ufsmm-sim").glob("emulator-*")) == builds
    # the installed sources were never written to (nothing built inside site-packages)
    site = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            "import ufsmm_sim, os; print(os.path.dirname(ufsmm_sim.__file__))",
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=elsewhere,
        env=env,
    ).stdout.strip()
    assert site.startswith(str(venv)), site
    assert not list(Path(site, "hardware").rglob("build"))
    # no toolchain on PATH and an empty cache: a one-line reason and what to install
    env_bare = dict(env, PATH=str(venv / "bin"), XDG_CACHE_HOME=str(tmp_path / "empty"))
    out = subprocess.run(
        [str(exe), "rig", "emulate"], cwd=elsewhere, env=env_bare, capture_output=True, text=True
    )
    assert out.returncode == 2, out.stdout + out.stderr
    msg = out.stdout + out.stderr
    assert "avr-gcc (apt: gcc-avr)" in msg and "apt-get install gcc-avr avr-libc" in msg
    assert "Traceback" not in msg
