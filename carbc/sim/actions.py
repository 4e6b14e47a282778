"""CarRacing's action, defined once: ``[steer, gas, brake]``.

Steering is in [-1, 1] (negative: left), gas and brake in [0, 1]. Codecs, the course
folder importer, plots and videos all take the names and bounds from here.
"""

from __future__ import annotations

__all__ = ["ACTION_HIGH", "ACTION_LOW", "ACTION_NAMES"]

ACTION_NAMES = ("steer", "gas", "brake")
ACTION_LOW = (-1.0, 0.0, 0.0)
ACTION_HIGH = (1.0, 1.0, 1.0)
