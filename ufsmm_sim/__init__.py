"""ufsmm-sim: physics simulator and digital twin of a force-sensing magnetic microrobot rig."""

from __future__ import annotations

__version__ = "0.1.0"
