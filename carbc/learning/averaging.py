"""An exponential moving average of a network's weights (``train.ema_decay``), for validation and driving.

The weights after the last gradient step are one noisy draw around where training is
heading; their running average is a smoother policy (Polyak averaging, as TD3's target
networks, DrQ and diffusion policies keep). :class:`WeightAverage` keeps the average
beside the network: :meth:`update` after each optimiser step, :meth:`applied` swaps it in
for a validation, :attr:`weights` is what ``checkpoint.pt`` stores, and :meth:`state_dict`
rides in ``last.pt`` so that ``resume=true`` continues it exactly.

Early on the decay is ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates (TensorFlow's
``ExponentialMovingAverage(num_updates=...)``), so the random initial weights fade out
within the first few hundred steps instead of lingering. Float tensors (weights, batch
norm's running statistics) are averaged; integer buffers (batch norm's step count) are
copied from the network.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["WeightAverage", "check_decay"]


def check_decay(decay) -> float:
    """``train.ema_decay`` as a float in ``[0, 1)``; ``ValueError`` (one sentence) otherwise. 0 turns averaging off."""
    if not (isinstance(decay, int | float) and not isinstance(decay, bool) and 0.0 <= decay < 1.0):
        raise ValueError(f"train.ema_decay={decay} must be a number in [0, 1) (e.g. 0.999; 0 turns the average off)")
    return float(decay)


class WeightAverage:
    """The exponential moving average of ``network``'s state dict, starting from its current weights."""

    def __init__(self, network: torch.nn.Module, decay: float):
        self.decay = check_decay(decay)
        self.updates = 0
        self.weights = {key: value.detach().clone() for key, value in network.state_dict().items()}

    def current_decay(self) -> float:
        """The decay the next :meth:`update` uses: ``decay``, smaller over the first updates."""
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, network: torch.nn.Module) -> None:
        """Move the average toward ``network``'s weights (call after each optimiser step)."""
        keep = self.current_decay()
        for key, value in network.state_dict().items():
            average = self.weights[key]
            if average.is_floating_point():
                average.lerp_(value, 1.0 - keep)
            else:
                average.copy_(value)
        self.updates += 1

    @contextmanager
    def applied(self, network: torch.nn.Module) -> Iterator[None]:
        """``network`` holds the average inside the block, its own weights again after it."""
        own = {key: value.detach().clone() for key, value in network.state_dict().items()}
        network.load_state_dict(self.weights)
        try:
            yield
        finally:
            network.load_state_dict(own)

    def state_dict(self) -> dict:
        """What ``last.pt`` keeps of the average."""
        return {"decay": self.decay, "updates": self.updates, "weights": self.weights}

    def load_state_dict(self, state: dict) -> None:
        """Continue the average saved by :meth:`state_dict` (``resume=true``)."""
        missing = set(self.weights) ^ set(state["weights"])
        if missing:
            raise KeyError(f"the saved average's weights differ from the network's: {', '.join(sorted(missing))}")
        self.updates = int(state["updates"])
        for key, value in state["weights"].items():
            self.weights[key].copy_(value)
