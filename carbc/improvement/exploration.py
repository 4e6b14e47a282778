"""Exploration for self-imitation: a trained run drives with slow noise on its steering and its speed.

Reward-filtered self-imitation needs episodes that differ from the policy's own driving
in ways that can be better: :class:`ExplorationNoise` adds two correlated (AR(1)) noises
to each executed action, as DART does to the steering of a recording:

* the steering: ``steer + n_s``;
* the speed: ``gas + n_p`` and ``brake - n_p`` (one noise for both pedals: a positive
  value presses on, a negative one holds back), so the car now and then takes a stretch
  faster (or slower) than the policy would; with ``press_on`` the speed noise is ``|n_p|``:
  the car only ever presses on (a cloned policy drives at its teacher's speed, and holding
  back never beats it: measured in experiments/LOG.md).

With a ``start`` the first ``start`` actions are the policy's own, untouched: a drive that
branches off the noise-free one there (at a stall of it, :func:`~carbc.improvement.segments.stalls`).
With a ``pulse`` the noise comes in pulses: ``pause`` noise-free steps, then ``pulse`` noisy ones, again
and again (:func:`noisy_step`), so that a drive pressed on for a while shows whether the policy
itself can drive on from where the pulse left it.
Every value is clipped to the action box. The rollout stores the executed action, the
label that self-imitation trains on when the stretch it drove beat the policy's own
(:mod:`carbc.improvement.segments`). :class:`NoisyRunSpec` is that driver for the
evaluation stage's episode runner; its noise is seeded per episode, so a round's
episodes are reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from tensordict import TensorDictBase

from carbc.evaluation.episodes import DrivingParts
from carbc.learning.policy import RunSpec
from carbc.sim.actions import ACTION_HIGH, ACTION_LOW

__all__ = ["ExplorationNoise", "NoisyRunSpec", "noisy_step", "noisy_window"]


def noisy_step(noise: dict, start: int, step: int) -> bool:
    """Whether the exploring drive's action at ``step`` (from 0) carries noise (``noise``: ``improve.noise``).

    From ``start`` on; with ``noise["pulse"]``, in pulses: ``pause`` noise-free steps, then ``pulse`` noisy ones.
    """
    if step < start:
        return False
    pulse = noise.get("pulse")
    if pulse is None:
        return True
    pause = int(noise.get("pause") or 0)
    return (step - start) % (int(pulse) + pause) >= pause


def noisy_window(noise: dict, start: int, first: int, stop: int) -> bool:
    """Whether any action of steps ``first .. stop - 1`` carries noise (:func:`noisy_step`)."""
    return any(noisy_step(noise, start, step) for step in range(first, stop))


class ExplorationNoise:
    """Wrap a policy: its action plus correlated steering and speed noise (``noise``: ``improve.noise``).

    ``n_t = rho n_(t-1) + sqrt(1 - rho^2) std e_t`` for each of the two noises, drawn from a
    generator seeded by ``seed``, from step ``start`` on (the actions before it are the policy's, as
    they are); an action between two pulses (:func:`noisy_step`) is the policy's too.
    """

    def __init__(self, policy, noise: dict, seed: int, start: int = 0):
        self.policy = policy
        self.noise = dict(noise)
        self.std = np.array([float(noise["steer"]), float(noise["pedal"])])
        self.correlation = float(noise["correlation"])
        self.press_on = bool(noise.get("press_on", False))
        self.rng = np.random.default_rng(int(seed))
        self.value = np.zeros(2)
        self.start = int(start)
        self.steps = 0  # actions taken so far

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        step, self.steps = self.steps, self.steps + 1
        if step < self.start:
            return tensordict
        innovation = self.rng.normal(0.0, 1.0, 2) * self.std * math.sqrt(1.0 - self.correlation**2)
        self.value = self.correlation * self.value + innovation
        if not noisy_step(self.noise, self.start, step):
            return tensordict
        steer, pedal = (float(v) for v in self.value)
        pedal = abs(pedal) if self.press_on else pedal
        action = tensordict["action"].clone()
        action[..., 0] += steer
        action[..., 1] += pedal
        action[..., 2] -= pedal
        low, high = action.new_tensor(ACTION_LOW), action.new_tensor(ACTION_HIGH)
        tensordict.set("action", action.clamp(low, high))
        return tensordict


@dataclass(frozen=True)
class NoisyRunSpec:
    """A driver spec: a trained run with :class:`ExplorationNoise` (``noise``, its ``seed``, from step ``start``)."""

    run_dir: str
    noise: dict = field(hash=False)
    seed: int = 0
    start: int = 0
    allowed: frozenset[str] = frozenset()
    expert: ClassVar[None] = None
    kind: ClassVar[str] = "run+noise"

    def parts(self) -> DrivingParts:
        parts = RunSpec(self.run_dir, allowed=self.allowed).parts()
        return parts._replace(actor=ExplorationNoise(parts.actor, self.noise, self.seed, self.start))
