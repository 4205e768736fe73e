"""ufsmm-sim: physics simulator and digital twin of a force-sensing magnetic microrobot rig.

Importing the package sets ``MUJOCO_GL=egl`` unless already set: the twin renders offscreen
(headless machines have no display for GLFW; OSMesa is often absent), and MuJoCo reads the
variable once, when it is first imported.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

# Gymnasium ids ``ufsmm_sim/...``: entry-point strings, so this imports neither mujoco nor the
# env modules (gymnasium itself is a required dependency).
from ufsmm_sim.envs import register_envs as _register_envs  # noqa: E402

_register_envs()
