"""ufsmm-sim: physics simulator and digital twin of a force-sensing magnetic microrobot rig.

The public API lives here and is imported lazily (``import ufsmm_sim`` loads neither MuJoCo
nor OpenCV; the first use of a name imports its module)::

    import ufsmm_sim as us

    robot, rig = us.load_robot(3), us.load_rig()        # Table I robot, default rig (SI)
    sim = us.SimBackend(robot=robot, rig=rig)            # the twin behind the Backend interface
    sim.reset(pose=(0.0, 0.0, 0.0))
    tracker = us.ColorTracker(robot, rig.camera)         # frames in, ForceReading out
    for _ in range(6):
        reading = tracker.update(sim.grab_frame())       # the first 5 record the baseline
        sim.step(0.025)
    print(reading.ok, reading.fy_uN)                     # True, ~0 uN
    result = us.run_scenario(us.load_scenario("square_assembly.yaml"), "runs/sq", max_frames=80)
    print(result.summary["placement_error_um"])

Importing the package sets ``MUJOCO_GL=egl`` unless already set: the twin renders offscreen
(headless machines have no display for GLFW; OSMesa is often absent), and MuJoCo reads the
variable once, when it is first imported. It also registers the Gymnasium ids
``ufsmm_sim/...`` (entry-point strings: no env module is imported until ``gymnasium.make``).
"""

from __future__ import annotations

import importlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

_API: dict[str, str] = {
    # configuration
    "load_robot": "ufsmm_sim.catalog",
    "load_rig": "ufsmm_sim.catalog",
    "Robot": "ufsmm_sim.catalog",
    "Rig": "ufsmm_sim.catalog",
    "load_scenario": "ufsmm_sim.scenario_spec",
    "Scenario": "ufsmm_sim.scenario_spec",
    "SceneSpec": "ufsmm_sim.scene",
    "PartSpec": "ufsmm_sim.scene",
    "ObstacleSpec": "ufsmm_sim.scene",
    # backends and their value types
    "Backend": "ufsmm_sim.backend",
    "State": "ufsmm_sim.backend",
    "PartState": "ufsmm_sim.backend",
    "Frame": "ufsmm_sim.backend",
    "SimBackend": "ufsmm_sim.sim",
    "RigBackend": "ufsmm_sim.rig.backend",
    # sensing
    "ColorTracker": "ufsmm_sim.tracking.color",
    "ForceReading": "ufsmm_sim.tracking.reading",
    "Perception": "ufsmm_sim.control.perception",
    # the closed loop
    "Observation": "ufsmm_sim.control.controller",
    "ForceRequest": "ufsmm_sim.control.controller",
    "Controller": "ufsmm_sim.control.controller",
    "Actuator": "ufsmm_sim.control.actuation",
    "ActuationConfig": "ufsmm_sim.control.actuation",
    "ForceLimiter": "ufsmm_sim.control.limiter",
    "ClosedLoop": "ufsmm_sim.control.loop",
    "Record": "ufsmm_sim.control.loop",
    "Autopilot": "ufsmm_sim.control.autopilot",
    # users of the loop
    "run_scenario": "ufsmm_sim.scenario",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'ufsmm_sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


# Gymnasium ids ``ufsmm_sim/...``: entry-point strings, so this imports neither mujoco nor the
# env modules (gymnasium itself is a required dependency).
from ufsmm_sim.envs import register_envs as _register_envs  # noqa: E402

_register_envs()
