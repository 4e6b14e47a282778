"""One TorchRL loss module for every head: it asks the head's codec for the loss and the metrics.

:class:`CloningLoss` runs the policy network on a batch of demonstrations
(``observation``, optionally ``sensors``) and compares its scores with the
demonstrated ``action`` encoded by the head's codec (:mod:`carbc.learning.codecs`).
The codec owns the loss (cross-entropy, BCE, MSE, mixture NLL), its name
(``codec.loss_key``: ``loss_ce``, ``loss_bce``, ``loss_mse``, ``loss_nll``) and the
metrics (accuracies, per-dimension errors); this module owns what is common:
keys, reduction, detaching the metrics.

Class imbalance is handled by an optional loss ``weight`` (what ``codec.balance``
gives: per-class CE weights, per-label BCE positive weights), or upstream by a
balanced sampler. With weights, ``"mean"`` is the plain mean of the weighted
per-sample losses (not PyTorch's division by the summed weights), so its scale does
not depend on the batch. A batch may also carry a per-sample ``sample_weight`` (keyframe
weighting, ``train.keyframe_weight``): each sample's loss is multiplied by it. Following
TorchRL's conventions (``BCLoss``): keys are configurable through ``_AcceptedKeys`` /
:meth:`set_keys`, the reduction is ``"mean"``, ``"sum"`` or ``"none"``, and the output
is a TensorDict of the loss plus detached metrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from carbc.learning.codecs import ActionCodec

__all__ = ["CloningLoss"]


class CloningLoss(LossModule):
    """Behavioural-cloning loss: the codec's loss of the network's scores against the demonstrations.

    Args:
        network: a ``TensorDictModule`` writing raw scores at the ``scores`` key.
        codec: the head's :class:`~carbc.learning.codecs.ActionCodec`.
        weight: the codec's loss weight (``codec.balance(actions, "class_weights")[0]``), or ``None``.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per sample).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            action: the demonstrated action ``[..., 3]`` (the target). Default ``"action"``.
            scores: where the network writes its raw scores. Default ``"scores"``.
            sample_weight: optional per-sample loss weights (used where the batch has them).
                Default ``"sample_weight"``.
        """

        action: NestedKey = "action"
        scores: NestedKey = "scores"
        sample_weight: NestedKey = "sample_weight"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        network: TensorDictModule,
        codec: ActionCodec,
        *,
        weight: torch.Tensor | None = None,
        reduction: str = "mean",
    ):
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction={reduction!r} is not one of mean, sum, none")
        super().__init__()
        self.network = network  # a plain submodule: batch-norm statistics update as usual
        self.codec = codec
        self.reduction = reduction
        self.register_buffer("weight", None if weight is None else torch.as_tensor(weight).float())
        self._in_keys = None

    @property
    def loss_key(self) -> str:
        return self.codec.loss_key

    @property
    def out_keys(self) -> list[str]:
        return [self.loss_key]

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._in_keys = list(dict.fromkeys([self.tensor_keys.action, *self.network.in_keys]))
        return self._in_keys

    def set_keys(self, **kwargs) -> None:
        super().set_keys(**kwargs)
        self._in_keys = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator in behavioural cloning

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Loss and metrics for a batch of demonstrations."""
        tensordict = self.network(tensordict.copy())
        scores = tensordict.get(self.tensor_keys.scores)
        targets = self.codec.targets(tensordict.get(self.tensor_keys.action))
        loss = self.codec.loss(scores, targets, self.weight)
        sample_weight = tensordict.get(self.tensor_keys.sample_weight, None)
        if sample_weight is not None:
            loss = loss * sample_weight.to(loss.dtype).reshape(loss.shape)
        with torch.no_grad():
            metrics = self.codec.metrics(scores.detach(), targets)
        if self.reduction != "none":
            loss = loss.mean() if self.reduction == "mean" else loss.sum()
        return TensorDict({self.loss_key: loss, **metrics}, batch_size=[])
