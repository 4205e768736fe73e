"""The real rig: coil-driver protocol and serial drivers, RigBackend, cameras, safety.

Heavy imports (pyserial, OpenCV) are deferred to the modules that need them, so importing
this package is cheap. See ``hardware/PROTOCOL.md`` and ``hardware/WIRING.md``.
"""

from __future__ import annotations

__all__ = ["RigBackend"]


def __getattr__(name: str):
    if name == "RigBackend":
        from ufsmm_sim.rig.backend import RigBackend

        return RigBackend
    raise AttributeError(name)
