"""One TorchRL loss module for the four heads: cross-entropy, BCE, MSE and mixture NLL.

:class:`CloningLoss` runs the policy network on a batch of demonstrations
(``observation``, optionally ``sensors``) and compares its scores with the
demonstrated ``action`` encoded by the head's codec (:mod:`carbc.learning.codecs`):

========================  ===============  =======================================
head (codec ``kind``)     loss key         metrics
========================  ===============  =======================================
``classification``        ``loss_ce``      ``accuracy``
``multilabel``            ``loss_bce``     ``accuracy_<label>`` per label, ``accuracy``
``regression``            ``loss_mse``     ``error_<dim>`` (mean absolute) per dimension
``mixture``               ``loss_nll``     ``error_<dim>`` of the decoded action per dimension
========================  ===============  =======================================

Class imbalance is handled here by optional ``class_weights`` (CE) or
``pos_weight`` (BCE), or upstream by a balanced sampler (:mod:`carbc.train`).
With weights, ``"mean"`` is the plain mean of the weighted per-sample losses (not
PyTorch's division by the summed weights), so its scale does not depend on the batch.
Following TorchRL's conventions (``BCLoss``): keys are configurable through
``_AcceptedKeys`` / :meth:`set_keys`, the reduction is ``"mean"``, ``"sum"`` or
``"none"``, and the output is a TensorDict of ``loss_*`` entries plus detached
metrics.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import _reduce

from carbc.learning.codecs import squash

__all__ = ["CloningLoss"]

LOSS_NAMES = {"classification": "loss_ce", "multilabel": "loss_bce", "regression": "loss_mse", "mixture": "loss_nll"}


class CloningLoss(LossModule):
    """Behavioural-cloning loss switched by the head's codec.

    Args:
        network: a ``TensorDictModule`` writing raw scores at the ``scores`` key.
        codec: a codec of :mod:`carbc.learning.codecs` (its ``kind`` picks the loss).
        class_weights: per-class CE weights (``classification``), e.g. inverse frequency.
        pos_weight: per-label positive weights (``multilabel``).
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per sample).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            action: the demonstrated action ``[..., 3]`` (the target). Default ``"action"``.
            scores: where the network writes its raw scores. Default ``"scores"``.
        """

        action: NestedKey = "action"
        scores: NestedKey = "scores"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, network: TensorDictModule, codec, *, class_weights: torch.Tensor | None = None,
                 pos_weight: torch.Tensor | None = None, reduction: str = "mean"):
        if codec.kind not in LOSS_NAMES:
            raise ValueError(f"unknown head kind {codec.kind!r}; expected one of {sorted(LOSS_NAMES)}")
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction={reduction!r} is not one of mean, sum, none")
        super().__init__()
        self.network = network  # a plain submodule: batch-norm statistics update as usual
        self.codec = codec
        self.reduction = reduction
        self.register_buffer("class_weights", None if class_weights is None else torch.as_tensor(class_weights).float())
        self.register_buffer("pos_weight", None if pos_weight is None else torch.as_tensor(pos_weight).float())
        self._in_keys = None

    @property
    def loss_key(self) -> str:
        return LOSS_NAMES[self.codec.kind]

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
        actions = tensordict.get(self.tensor_keys.action)
        targets = self.codec.targets(actions)
        metrics: dict[str, torch.Tensor] = {}
        if self.codec.kind == "classification":
            loss = F.cross_entropy(scores.flatten(0, -2), targets.flatten(), weight=self.class_weights,
                                   reduction="none").reshape(targets.shape)
            metrics["accuracy"] = (scores.argmax(-1) == targets).float().mean()
        elif self.codec.kind == "multilabel":
            loss = F.binary_cross_entropy_with_logits(scores, targets, pos_weight=self.pos_weight,
                                                      reduction="none").mean(-1)
            correct = ((scores > 0) == (targets > 0.5)).float()
            for i, name in enumerate(self.codec.names):
                metrics[f"accuracy_{name}"] = correct[..., i].mean()
            metrics["accuracy"] = correct.all(-1).float().mean()
        else:
            if self.codec.kind == "mixture":  # negative log-likelihood under the predicted mixture
                loss = -self.codec.distribution(scores).log_prob(targets)
                predicted = self.codec.scores_to_action(scores.detach())
            else:
                predicted = squash(scores)
                loss = F.mse_loss(predicted, targets, reduction="none").mean(-1)
            for i, name in enumerate(self.codec.names):
                metrics[f"error_{name}"] = (predicted[..., i] - targets[..., i]).abs().mean()
        out = {self.loss_key: _reduce(loss, self.reduction)}
        out.update({k: v.detach() for k, v in metrics.items()})
        return TensorDict(out, batch_size=[])
