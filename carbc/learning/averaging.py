"""Averages of a network's weights: a moving one (``train.ema_decay``), a fine-tuning's share (``train.interpolate``).

The weights after the last gradient step are one noisy draw around where training is
heading; their running average is a smoother policy (Polyak averaging, as TD3's target
networks, DrQ and diffusion policies keep). :class:`WeightAverage` keeps the average
beside the network in PyTorch's ``torch.optim.swa_utils.AveragedModel`` (buffers
included, ``use_buffers=True``): :meth:`update` after each optimiser step, :meth:`applied`
swaps it in for a validation, :attr:`weights` is what ``checkpoint.pt`` stores, and
:meth:`state_dict` rides in ``last.pt`` so that ``resume=true`` continues it exactly.

Early on the decay is ``min(decay, (1 + n) / (10 + n))`` after ``n`` updates (TensorFlow's
``ExponentialMovingAverage(num_updates=...)``), so the random initial weights fade out
within the first few hundred steps instead of lingering: each update averages with
``get_ema_multi_avg_fn`` of that decay. Float tensors (weights, batch norm's running
statistics) are averaged; integer buffers (batch norm's step count) are copied from the
network.

:func:`interpolate` keeps a share of a fine-tuning's change: ``start + share x (end - start)``
(WiSE-FT, Wortsman et al. 2022: the weights between a model and its fine-tuned copy often
generalise better than either).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from carbc.config.schema import number

__all__ = ["WeightAverage", "check_decay", "interpolate"]


def check_decay(decay) -> float:
    """``train.ema_decay`` as a float in ``[0, 1)``; ``ValueError`` (one sentence) otherwise. 0 turns averaging off."""
    requirement = "a number in [0, 1) (e.g. 0.999; 0 turns the average off)"
    return number("train.ema_decay", decay, minimum=0.0, below=1.0, requirement=requirement)  # the schema's check


class WeightAverage:
    """The exponential moving average of ``network``'s weights and buffers, starting from its current ones."""

    def __init__(self, network: torch.nn.Module, decay: float):
        self.decay = check_decay(decay)
        self.model = AveragedModel(network, multi_avg_fn=self._average, use_buffers=True).requires_grad_(False)
        self.model.update_parameters(network)  # the first update copies: the average starts at the network

    @property
    def updates(self) -> int:
        """Updates since the start (the copy at construction is ``AveragedModel``'s first)."""
        return int(self.model.n_averaged) - 1

    @property
    def weights(self) -> dict[str, torch.Tensor]:
        """The average as the network's state dict (the tensors themselves, not copies)."""
        return self.model.module.state_dict()

    def current_decay(self) -> float:
        """The decay the next :meth:`update` uses: ``decay``, smaller over the first updates."""
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    def _average(self, averages: list[torch.Tensor], values: list[torch.Tensor], n_averaged) -> None:
        """``AveragedModel``'s ``multi_avg_fn``, for one group of tensors of a dtype and device."""
        if averages[0].is_floating_point():
            get_ema_multi_avg_fn(self.current_decay())(averages, values, n_averaged)
        else:  # integer buffers (batch norm's step count): an average of counts is no count
            for average, value in zip(averages, values, strict=True):
                average.copy_(value)

    def update(self, network: torch.nn.Module) -> None:
        """Move the average toward ``network``'s weights (call after each optimiser step)."""
        self.model.update_parameters(network)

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
        self.model.load_state_dict(
            {"n_averaged": torch.tensor(int(state["updates"]) + 1)}
            | {f"module.{key}": value for key, value in state["weights"].items()}
        )


def interpolate(start: dict, end: dict, share: float) -> dict:
    """``start + share x (end - start)`` of two state dicts of one network; integer buffers are ``end``'s."""
    if start.keys() != end.keys():
        raise ValueError("the two state dicts are not of one network (their keys differ)")
    return {k: torch.lerp(start[k].to(v.dtype), v, share) if v.is_floating_point() else v for k, v in end.items()}
