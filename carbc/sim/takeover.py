"""Scripted takeovers (HG-DAgger's stand-in for a person): the expert takes the wheel outside a corridor.

In human-gated DAgger (Kelly et al., 2019) the learner drives and a supervisor takes
over only when it judges the car in trouble; only those takeover steps are labelled.
:class:`ExpertTakeover` plays the supervisor with the scripted expert and a gate:

* it takes over when the car leaves a corridor around the expert's racing line: the
  rear axle more than ``enter`` metres from the line, or the car's heading more than
  ``heading`` radians off the line's direction;
* it hands back once it has driven at least ``min_steps`` steps and the car is within
  ``leave`` metres of the line and within half the heading limit (hysteresis, so the
  wheel does not change hands every step at the corridor's edge).

The expert acts at every step, also while the learner drives, so its tracking of the
track and its rate-limited steering follow the episode as they would if it drove.
:class:`carbc.demos.session.DrivingSession` calls it once per step exactly where it reads the held
arrow keys in ``make correct``: a scripted takeover and a human one take the same path.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from carbc.config.schema import GateConfig as Gate  # the corridor (conf/gate/): its fields and checks
from carbc.sim.expert import ExpertConfig, ScriptedExpert

__all__ = ["ExpertTakeover", "Gate"]


class ExpertTakeover:
    """``takeover(simulator) -> action or None``: the expert's action while it has the wheel.

    Call :meth:`reset` at every episode start. ``steps`` counts the steps it drove and
    ``takeovers`` how many times it took the wheel, since the last reset.
    """

    who = "expert"

    def __init__(self, expert: ExpertConfig | Mapping | None = None, gate: Gate | Mapping | None = None):
        self.expert = ScriptedExpert(expert)
        self.gate = gate if isinstance(gate, Gate) else Gate.from_mapping(gate)
        self.reset()

    def reset(self) -> None:
        self.expert.reset()
        self.active = False
        self.held = 0  # steps of the current takeover
        self.steps = 0
        self.takeovers = 0

    def outside(self) -> bool:
        """Whether the car is outside the corridor (after the expert's last act)."""
        return abs(self.expert.offset) > self.gate.enter or self.expert.heading_error > self.gate.heading

    def back_inside(self) -> bool:
        """Whether the car is well inside the corridor again: the learner may take the wheel back."""
        return abs(self.expert.offset) < self.gate.leave and self.expert.heading_error < self.gate.heading / 2

    def __call__(self, simulator) -> np.ndarray | None:
        """The expert's action for ``simulator`` (``env.unwrapped``) if it drives this step, else None."""
        action = self.expert.act(simulator)
        if not self.active and self.outside():
            self.active, self.held = True, 0
            self.takeovers += 1
        elif self.active and self.held >= self.gate.min_steps and self.back_inside():
            self.active = False
        if not self.active:
            return None
        self.held += 1
        self.steps += 1
        return action
