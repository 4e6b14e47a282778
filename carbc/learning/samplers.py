"""Samplers for the training buffer beyond TorchRL's own: rows drawn with fixed weights (``data.balance=sampler``)."""

from __future__ import annotations

import torch
from torchrl.data.replay_buffers.samplers import Sampler

__all__ = ["WeightedSampler"]


# Not TorchRL's PrioritizedSampler: its sum trees live in TorchRL's C++ extension, which does not load
# against the torch installed here (the sampler raises on construction); and even where it loads it
# draws otherwise (a float32 sum tree of (w + eps) ** alpha, every row at the max priority until
# update_priority, importance weights to switch off with beta=0), so every data.balance=sampler run
# would change. Fixed class weights need no priority updates: torch.multinomial on the run's generator.
class WeightedSampler(Sampler):
    """Draw rows with replacement, with probability proportional to fixed ``weights``.

    A balanced sampler: give each row the inverse frequency of its class.
    """

    def __init__(self, weights: torch.Tensor, generator: torch.Generator | None = None):
        super().__init__()
        if weights.ndim != 1 or not torch.isfinite(weights).all() or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError("sampling weights must be a 1-D tensor of finite non-negative numbers, not all 0")
        self.weights = weights.double()
        self.generator = generator

    def sample(self, storage, batch_size: int):
        weights = self.weights[: len(storage)]
        return torch.multinomial(weights, batch_size, replacement=True, generator=self.generator), {}

    def _empty(self) -> None:
        pass

    def state_dict(self) -> dict:
        return {"weights": self.weights}

    def load_state_dict(self, state_dict: dict) -> None:
        self.weights = state_dict["weights"]

    def dumps(self, path) -> None:
        torch.save(self.state_dict(), f"{path}.pt")

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(f"{path}.pt", weights_only=True))
