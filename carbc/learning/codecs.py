"""Action codecs: each head's targets, loss, metrics, class balance and decoding.

A codec owns everything that depends on what the network's scores mean, so
:class:`~carbc.learning.loss.CloningLoss` and training just ask it
(:class:`ActionCodec` lists the questions). One codec per head (``conf/head/``):

* :class:`ClassCodec` (``classification``): a set of action classes, each a fixed
  ``[steer, gas, brake]``; the default is the keyboard set of the course.
* :class:`MultiLabelCodec` (``multilabel``): four independent binary labels
  left / right / gas / brake.
* :class:`RegressionCodec` (``regression``): the action itself; network outputs are
  squashed into the action bounds (steer ``tanh``, gas and brake ``sigmoid``).
* :class:`MixtureCodec` (``mixture``): a Gaussian mixture over the steering (or the
  whole action; ``torch.distributions.MixtureSameFamily``), trained by negative
  log-likelihood: unlike MSE it can keep several modes apart.

Continuous actions (the expert's) become discrete targets by one documented rule,
:func:`action_flags`: steer ``<= -steer_threshold`` is *left*, ``>= steer_threshold``
is *right*; gas ``> gas_threshold`` is *gas*; brake ``> brake_threshold`` is *brake*.
A class target is then the class whose own flags match; when the class set has no
such class, the one with the fewest differing flags (ties: the earlier class).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal

from carbc.config.schema import BALANCE_MODES, choice  # data.balance's choices, and its check
from carbc.learning import registry
from carbc.sim.actions import ACTION_HIGH, ACTION_LOW, ACTION_NAMES

__all__ = [
    "BALANCE_MODES",
    "FLAG_NAMES",
    "KEYBOARD_CLASSES",
    "ActionCodec",
    "ClassCodec",
    "MixtureCodec",
    "MultiLabelCodec",
    "RegressionCodec",
    "action_flags",
]

FLAG_NAMES = ("left", "right", "gas", "brake")  # the binary flags of an action (action_flags)

# The course's keyboard: LEFT/RIGHT steer -1/+1, UP gas 0.5, DOWN brake 0.8.
KEYBOARD_CLASSES = {
    "left": [-1.0, 0.0, 0.0],
    "left_gas": [-1.0, 0.5, 0.0],
    "right": [1.0, 0.0, 0.0],
    "right_gas": [1.0, 0.5, 0.0],
    "left_brake": [-1.0, 0.0, 0.8],
    "right_brake": [1.0, 0.0, 0.8],
    "gas": [0.0, 0.5, 0.0],
    "brake": [0.0, 0.0, 0.8],
    "none": [0.0, 0.0, 0.0],
}


def action_flags(
    actions: torch.Tensor, steer_threshold: float, gas_threshold: float, brake_threshold: float
) -> torch.Tensor:
    """Binary flags ``[left, right, gas, brake]`` (float) of actions ``[..., 3]``."""
    steer, gas, brake = actions.unbind(-1)
    return torch.stack(
        [steer <= -steer_threshold, steer >= steer_threshold, gas > gas_threshold, brake > brake_threshold], dim=-1
    ).float()


class ActionCodec:
    """What a head's codec answers; a new head is one subclass (registered) plus one ``conf/head/`` file.

    Subclasses set ``kind`` (a label for reports), ``loss_key`` (the loss's name in
    metrics, e.g. ``loss_ce``) and ``num_outputs``, and define :meth:`targets`,
    :meth:`scores_to_action`, :meth:`loss` and :meth:`metrics`; heads with classes
    also :meth:`balance`. A head whose gas and brake are decoded from scores of their own
    names them in ``pedal_outputs`` (score indices), so a network can compute them apart.
    """

    kind: str
    loss_key: str
    num_outputs: int
    pedal_outputs: tuple[int, ...] | None = None  # None: the pedals share their scores with the steering

    def targets(self, actions: torch.Tensor) -> torch.Tensor:
        """Training targets of demonstrated actions ``[..., 3]``."""
        raise NotImplementedError

    def scores_to_action(self, scores: torch.Tensor) -> torch.Tensor:
        """Network scores ``[..., num_outputs]`` -> actions ``[..., 3]``."""
        raise NotImplementedError

    def loss(self, scores: torch.Tensor, targets: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Per-sample loss ``[...]``; ``weight`` is what :meth:`balance` gave for the loss, if anything."""
        raise NotImplementedError

    def metrics(self, scores: torch.Tensor, targets: torch.Tensor) -> dict[str, torch.Tensor]:
        """Scalar metrics of a batch (computed without gradients by the caller's choice)."""
        raise NotImplementedError

    def check_trainable(self) -> None:
        """Refuse (ValueError, one sentence) options that load and drive but could not be trained well."""

    def balance(self, actions: torch.Tensor, mode: str) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``(loss weight, per-row sampling weights)`` against class imbalance (``data.balance``).

        ``class_weights``: inverse-frequency weights in the loss; ``sampler``: rows drawn
        with probability inverse to their class frequency; ``none``: neither. A head
        without classes (this default) has nothing to balance.
        """
        _balance_mode(mode)
        return None, None


def _balance_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`BALANCE_MODES`, else one sentence (ValueError)."""
    return choice("data.balance", mode, BALANCE_MODES)


def _errors(predicted: torch.Tensor, targets: torch.Tensor) -> dict[str, torch.Tensor]:
    """Mean absolute error of each action dimension: ``error_steer``, ``error_gas``, ``error_brake``."""
    return {f"error_{name}": (predicted[..., i] - targets[..., i]).abs().mean() for i, name in enumerate(ACTION_NAMES)}


def _class_action(name: str, action) -> list[float]:
    """``head.classes.<name>`` as 3 floats, or one sentence saying what is wrong with it."""
    try:
        values = [float(v) for v in action]
    except (TypeError, ValueError):
        values = []
    if len(values) != 3:
        raise ValueError(f"head.classes.{name}={action!r} must be 3 numbers [steer, gas, brake]")
    return values


def _grid_classes(grid) -> dict[str, list[float]]:
    """``head.grid`` -> ``{"<pedal><angle>": [steer, gas, brake]}`` (ClassCodec's ``grid``)."""
    try:
        angles = [float(a) for a in grid["steer"]]
        pedals = {str(name): [float(v) for v in values] for name, values in grid["pedals"].items()}
    except (KeyError, TypeError, ValueError, AttributeError):
        angles, pedals = [], {}
    if not angles or not pedals or any(len(v) != 2 for v in pedals.values()):
        raise ValueError(
            f"head.grid={grid!r} must be {{steer: [angles], pedals: {{name: [gas, brake]}}}}, each list non-empty"
        )
    return {f"{name}{angle:+.2f}": [angle, *values] for name, values in pedals.items() for angle in angles}


@registry.register("head")
class ClassCodec(ActionCodec):
    """Cross-entropy targets over a set of action classes.

    Args:
        classes: ``{name: [steer, gas, brake]}`` (ordered); default the keyboard set.
        steer_threshold, gas_threshold, brake_threshold: the flag rule (module doc).
        decode: ``argmax`` (the most likely class's action) or ``expectation``
            (the probability-weighted mean of the class actions: smoother steering).
        assign: how a demonstrated action picks its class: ``flags`` (the module doc's
            rule: left / right / gas / brake, as a keyboard sees it) or ``nearest`` (the
            class action nearest to it, Euclidean: classes finer than the flags, such as
            several steering angles).
        grid: instead of ``classes``, ``{steer: [angles], pedals: {name: [gas, brake]}}``:
            one class per pedal and angle, named ``<pedal><angle>`` (``gas-0.12``).
    """

    kind = "classification"
    loss_key = "loss_ce"
    ASSIGNMENTS = ("flags", "nearest")

    def __init__(
        self,
        classes: dict[str, Sequence[float]] | None = None,
        steer_threshold: float = 0.1,
        gas_threshold: float = 0.05,
        brake_threshold: float = 0.05,
        decode: str = "argmax",
        assign: str = "flags",
        grid: dict | None = None,
    ):
        if grid is not None:
            if classes:
                raise ValueError("head.classes and head.grid are both set; give one of them (head.classes=null)")
            classes = _grid_classes(grid)
        classes = dict(classes or KEYBOARD_CLASSES)
        if len(classes) < 2:
            raise ValueError(
                f"head.classes has {list(classes)}, but a classification head needs at least 2 classes; "
                f"add classes or pick another head"
            )
        if decode not in ("argmax", "expectation"):
            raise ValueError(f"head.decode={decode!r} is not one of argmax, expectation")
        if assign not in self.ASSIGNMENTS:
            raise ValueError(f"head.assign={assign!r} is not one of {', '.join(self.ASSIGNMENTS)}")
        self.names = list(classes)
        self.class_actions = torch.tensor([_class_action(n, a) for n, a in classes.items()], dtype=torch.float32)
        self.thresholds = (steer_threshold, gas_threshold, brake_threshold)
        self.class_flags = action_flags(self.class_actions, *self.thresholds)
        self.decode, self.assign = decode, assign

    @property
    def num_outputs(self) -> int:
        return len(self.names)

    def shadowed(self) -> dict[str, str]:
        """``{class: earlier class it can never win against}``: classes no action can ever be the target of.

        Under ``flags``, a class with an earlier class's flags; under ``nearest``, one with an
        earlier class's very action.
        """
        keys = self.class_flags if self.assign == "flags" else self.class_actions
        first: dict[tuple, str] = {}
        shadowed = {}
        for name, key in zip(self.names, map(tuple, keys.tolist()), strict=True):
            if key in first:
                shadowed[name] = first[key]
            else:
                first[key] = name
        return shadowed

    def check_trainable(self) -> None:
        """Refuse (ValueError) a class set where some class could never be a target (it still loads and drives)."""
        shadowed = self.shadowed()
        if shadowed:
            name, earlier = next(iter(shadowed.items()))
            k = self.names.index(name)
            if self.assign == "nearest":
                same = f"the same action as head.classes.{earlier}"
            else:
                flags = "+".join(f for f, on in zip(FLAG_NAMES, self.class_flags[k].tolist(), strict=True) if on)
                same = f"the same flags ({flags or 'none set'}) as head.classes.{earlier} under the head's thresholds"
            raise ValueError(
                f"head.classes.{name}={self.class_actions[k].tolist()} has {same}, "
                f"so no demonstration could ever be its target; give it another action or remove it"
            )

    def targets(self, actions: torch.Tensor) -> torch.Tensor:
        """Class index (int64 ``[...]``) of each action ``[..., 3]`` (by ``assign``)."""
        if self.assign == "nearest":
            distances = (actions.float().unsqueeze(-2) - self.class_actions.to(actions.device)).square().sum(-1)
            return distances.argmin(-1)  # ties: the earlier class
        flags = action_flags(actions, *self.thresholds)
        mismatches = (flags.unsqueeze(-2) != self.class_flags.to(flags.device)).sum(-1)  # [..., classes]
        return mismatches.argmin(-1)  # argmin takes the first of equal minima

    actions_to_classes = targets

    def scores_to_action(self, scores: torch.Tensor) -> torch.Tensor:
        """Logits ``[..., classes]`` -> actions ``[..., 3]``."""
        table = self.class_actions.to(scores.device)
        if self.decode == "expectation":
            return scores.softmax(-1) @ table
        return table[scores.argmax(-1)]

    def loss(self, scores, targets, weight=None):
        """Cross-entropy per sample (``weight``: per-class weights)."""
        return F.cross_entropy(scores.flatten(0, -2), targets.flatten(), weight=weight, reduction="none").reshape(
            targets.shape
        )

    def metrics(self, scores, targets):
        return {"accuracy": (scores.argmax(-1) == targets).float().mean()}

    def balance(self, actions, mode):
        """Per-class inverse frequencies: CE weights, or each row's sampling weight."""
        if _balance_mode(mode) == "none":
            return None, None
        targets = self.targets(actions)
        counts = torch.bincount(targets, minlength=self.num_outputs).float()
        inverse = counts.sum() / counts.clamp_min(1) / self.num_outputs
        return (inverse, None) if mode == "class_weights" else (None, inverse[targets])


@registry.register("head")
class MultiLabelCodec(ActionCodec):
    """Four binary labels left / right / gas / brake, each with its own sigmoid.

    Args:
        steer_threshold, gas_threshold, brake_threshold: the flag rule (module doc).
        thresholds: decision thresholds on the four probabilities when decoding.
        steer, gas, brake: the action values a set label stands for.
        decode: ``threshold`` (each label on or off), ``expectation`` (each value
            scaled by its probability: ``steer * (p_right - p_left)``, ``gas * p_gas``,
            ``brake * p_brake``) or ``expectation_threshold_brake`` (steer and gas by
            expectation, brake on or off).
        targets: ``hard`` (the binary flags of the module doc's rule) or ``soft``
            (how much of each label's action value the demonstration used:
            ``clamp(-steer_demo / steer, 0, 1)`` for left, ``clamp(gas_demo / gas, 0, 1)``
            for gas, ...; BCE takes such probabilities as targets, and
            ``decode=expectation`` turns them back into the demonstrated action).
    """

    kind = "multilabel"
    loss_key = "loss_bce"
    names = FLAG_NAMES
    DECODINGS = ("threshold", "expectation", "expectation_threshold_brake")
    pedal_outputs = (2, 3)

    def __init__(
        self,
        steer_threshold: float = 0.1,
        gas_threshold: float = 0.05,
        brake_threshold: float = 0.05,
        thresholds: Sequence[float] = (0.5, 0.5, 0.5, 0.5),
        steer: float = 1.0,
        gas: float = 0.5,
        brake: float = 0.8,
        decode: str = "threshold",
        targets: str = "hard",
    ):
        if decode not in self.DECODINGS:
            raise ValueError(f"head.decode={decode!r} is not one of {', '.join(self.DECODINGS)}")
        if targets not in ("hard", "soft"):
            raise ValueError(f"head.targets={targets!r} is not one of hard, soft")
        if min(steer, gas, brake) <= 0:
            raise ValueError(f"head.steer, head.gas and head.brake must be > 0, got {steer}, {gas}, {brake}")
        self.decode = decode
        self.target_kind = targets
        if len(thresholds) != 4:
            raise ValueError(f"head.thresholds must be 4 numbers (left, right, gas, brake), got {list(thresholds)}")
        self.flag_thresholds = (steer_threshold, gas_threshold, brake_threshold)
        self.thresholds = torch.tensor(list(map(float, thresholds)))
        self.values = (float(steer), float(gas), float(brake))

    num_outputs = 4

    def targets(self, actions: torch.Tensor) -> torch.Tensor:
        """Float labels ``[..., 4]`` of actions ``[..., 3]`` (in [0, 1]; exactly 0 or 1 if hard)."""
        if self.target_kind == "hard":
            return action_flags(actions, *self.flag_thresholds)
        steer, gas, brake = actions.float().unbind(-1)
        steer_value, gas_value, brake_value = self.values
        return torch.stack(
            [-steer / steer_value, steer / steer_value, gas / gas_value, brake / brake_value], dim=-1
        ).clamp(0.0, 1.0)

    def scores_to_action(self, scores: torch.Tensor) -> torch.Tensor:
        """Logits ``[..., 4]`` -> actions ``[..., 3]`` (left and right together cancel)."""
        probabilities = scores.sigmoid()
        on = (probabilities > self.thresholds.to(scores.device)).float()
        if self.decode == "expectation":
            on = probabilities
        elif self.decode == "expectation_threshold_brake":
            on = torch.cat([probabilities[..., :3], on[..., 3:]], dim=-1)
        steer_value, gas_value, brake_value = self.values
        left, right, gas, brake = on.unbind(-1)
        return torch.stack([steer_value * (right - left), gas_value * gas, brake_value * brake], dim=-1)

    def loss(self, scores, targets, weight=None):
        """Binary cross-entropy per sample, averaged over the labels (``weight``: per-label positive weights)."""
        return F.binary_cross_entropy_with_logits(scores, targets, pos_weight=weight, reduction="none").mean(-1)

    def metrics(self, scores, targets):
        correct = ((scores > 0) == (targets > 0.5)).float()
        metrics = {f"accuracy_{name}": correct[..., i].mean() for i, name in enumerate(self.names)}
        metrics["accuracy"] = correct.all(-1).float().mean()
        return metrics

    def balance(self, actions, mode):
        """Per-label positive weights (negatives / positives), or rows with rare labels drawn more."""
        if _balance_mode(mode) == "none":
            return None, None
        targets = self.targets(actions)
        positives = targets.sum(0)
        pos_weight = (len(targets) - positives) / positives.clamp_min(1)
        if mode == "class_weights":
            return pos_weight, None
        return None, (targets * pos_weight).sum(-1) + 1.0


@registry.register("head")
class RegressionCodec(ActionCodec):
    """The action itself as the target, by MSE; outputs squashed into the action bounds."""

    kind = "regression"
    loss_key = "loss_mse"
    names = ACTION_NAMES
    num_outputs = 3
    pedal_outputs = (1, 2)

    def targets(self, actions: torch.Tensor) -> torch.Tensor:
        return actions.float()

    def scores_to_action(self, scores: torch.Tensor) -> torch.Tensor:
        """Raw outputs ``[..., 3]`` -> ``[tanh(steer), sigmoid(gas), sigmoid(brake)]``."""
        return squash(scores)

    def loss(self, scores, targets, weight=None):
        return F.mse_loss(squash(scores), targets, reduction="none").mean(-1)

    def metrics(self, scores, targets):
        return _errors(squash(scores), targets)


def squash(scores: torch.Tensor) -> torch.Tensor:
    """Map unbounded outputs into the action box: steer in (-1, 1), gas and brake in (0, 1)."""
    return torch.cat([scores[..., :1].tanh(), scores[..., 1:].sigmoid()], dim=-1)


def _weighted(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """``values [..., K, D]`` averaged over the K components by the mixing weights ``softmax(logits [..., K])``."""
    return (logits.softmax(-1)[..., None] * values).sum(-2)


@registry.register("head")
class MixtureCodec(ActionCodec):
    """A mixture of ``components`` Gaussians over the steering, or over the whole action.

    ``over="steer"`` (what ``conf/head/mixture.yaml`` gives: ``over`` has no default in code): a 1-D mixture over the
    steering, which is where demonstrations disagree (inside or outside line), while gas
    and brake are one sigmoid each, decoded as its value and trained on the demonstrated
    value by ``pedals``: ``mse`` (as the regression head) or ``bce`` (binary cross-entropy:
    a Bernoulli likelihood). The expert's gas is binary and its brake is 0 or 0.8; a
    mixture over them splits its components by gas (coast / full gas / brake), and
    decoding one component then never brakes before a bend. Scores: ``3 K + 2`` (per
    component a mixing logit, a steering mean and a standard deviation; then gas and
    brake).

    ``over="action"``: diagonal Gaussians over ``[steer, gas, brake]`` (``7 K`` scores;
    the head of the first mixture runs, whose configs give ``over`` no value: give them
    ``head.over=action`` to build them).

    A mean is squashed into the action box like the regression head's; a standard
    deviation is ``min_std + softplus(raw)``. Two measures keep the components apart
    (without them one component, the first to fit tightly, takes all the weight before
    the others reach their modes): component k's steering mean is offset before
    squashing, spreading the K means from left to right at initialisation, and the
    mixing logits are the raw scores times ``logit_scale``, so the weights learn slower
    than the components they weigh.

    Args:
        components: K.
        min_std: the smallest standard deviation (keeps the likelihood of the
            expert's deterministic actions finite).
        decode: ``mode`` (of the components' means, the one where the mixture's density
            is highest: one of the demonstrated behaviours), ``sample`` (draw from the
            mixture, clipped to the action box) or ``mean`` (the mixture's mean: what MSE
            regression would give). With ``over="steer"`` it decodes the steering; gas
            and brake are always their sigmoids.
        logit_scale: mixing logit per unit of raw score (see above).
        over: ``steer`` or ``action`` (above).
        pedals: ``mse`` or ``bce``, the gas and brake loss with ``over="steer"`` (above).
        pedal_weight: the gas and brake loss's weight against the steering's negative
            log-likelihood (``over="steer"``). The likelihood's gradient grows as 1 / σ²,
            so at weight 1 the steering takes the shared layers almost alone: on a trained
            default mixture the pedals' gradient on the layers below the output was 0.028 ×
            the steering's, where MSE regression gives them 16.7 × (experiments/LOG.md).
        beta: β of β-NLL (Seitzer et al. 2022): each sample's negative log-likelihood is
            weighted by the mixture's variance to the power β (a constant in the gradient).
            Plain NLL (β = 0) weights a sample by 1 / σ², so the net learns the easy,
            confident frames and neglects the bends where it is unsure: a mixture trained
            so collapsed to one component and drove worse than MSE regression
            (experiments/LOG.md). β = 1 gives each component's mean MSE's gradient.
        mean_weight: > 0 adds this × the squared error of the mixture's mean (the weighted
            mean of its components' means, what ``decode="mean"`` drives) to the loss. The
            mean of the true conditional mixture is the conditional mean, which is what MSE
            estimates, so the term keeps the fit consistent; it trains the decoded mean
            directly, where the likelihood alone lets the weights shift the mean from frame
            to frame (jerkier steering than regression's, experiments/LOG.md).
    """

    kind = "mixture"
    loss_key = "loss_nll"
    names = ACTION_NAMES
    DECODINGS = ("mode", "sample", "mean")
    OVER = ("steer", "action")
    PEDAL_LOSSES = ("mse", "bce")

    def __init__(
        self,
        components: int = 5,
        min_std: float = 0.02,
        decode: str = "mode",
        logit_scale: float = 0.1,
        *,
        over: str,
        pedals: str = "mse",
        beta: float = 0.0,
        pedal_weight: float = 500.0,
        mean_weight: float = 0.0,
    ):
        if not (isinstance(components, int) and components >= 1):
            raise ValueError(f"head.components={components!r} must be a whole number >= 1")
        if not min_std > 0:
            raise ValueError(f"head.min_std={min_std} must be > 0")
        if decode not in self.DECODINGS:
            raise ValueError(f"head.decode={decode!r} is not one of {', '.join(self.DECODINGS)}")
        if not logit_scale > 0:
            raise ValueError(f"head.logit_scale={logit_scale} must be > 0")
        if over not in self.OVER:
            raise ValueError(f"head.over={over!r} is not one of {', '.join(self.OVER)}")
        if pedals not in self.PEDAL_LOSSES:
            raise ValueError(f"head.pedals={pedals!r} is not one of {', '.join(self.PEDAL_LOSSES)}")
        if not 0 <= beta <= 1:
            raise ValueError(f"head.beta={beta} must be from 0 (plain NLL) to 1")
        if not pedal_weight > 0:
            raise ValueError(f"head.pedal_weight={pedal_weight} must be > 0")
        if not mean_weight >= 0:
            raise ValueError(f"head.mean_weight={mean_weight} must be >= 0 (0: the likelihood alone)")
        self.pedals, self.beta, self.pedal_weight = pedals, float(beta), float(pedal_weight)
        self.mean_weight = float(mean_weight)
        self.components, self.min_std, self.decode = components, float(min_std), decode
        self.logit_scale, self.over = float(logit_scale), over
        self.dims = 1 if over == "steer" else 3  # the mixture's event size
        self._spread = torch.zeros(components, self.dims)
        self._spread[:, 0] = torch.linspace(-1.5, 1.5, components) if components > 1 else 0.0  # pre-tanh steer

    @property
    def num_outputs(self) -> int:
        return (1 + 2 * self.dims) * self.components + 3 - self.dims

    @property
    def pedal_outputs(self) -> tuple[int, ...] | None:
        """The last two scores (gas, brake) over the steering alone; none over the whole action."""
        return (self.num_outputs - 2, self.num_outputs - 1) if self.over == "steer" else None

    def parameters(self, scores: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(logits [..., K], means [..., K, D], stds [..., K, D])`` of the mixture's raw scores (D = 1 or 3)."""
        k, d = self.components, self.dims
        logits, means, stds = scores[..., : (1 + 2 * d) * k].split([k, d * k, d * k], dim=-1)
        means = means.unflatten(-1, (k, d)) + self._spread.to(scores)
        means = squash(means) if d == 3 else means.tanh()
        stds = self.min_std + torch.nn.functional.softplus(stds.unflatten(-1, (k, d)))
        return logits * self.logit_scale, means, stds

    def distribution(self, scores: torch.Tensor) -> MixtureSameFamily:
        """The mixture the scores describe (batch shape ``scores.shape[:-1]``, event ``[D]``)."""
        logits, means, stds = self.parameters(scores)
        return MixtureSameFamily(Categorical(logits=logits), Independent(Normal(means, stds), 1))

    def variance(self, scores: torch.Tensor) -> torch.Tensor:
        """The mixture's variance in each of its dimensions ``[..., D]``."""
        logits, means, stds = self.parameters(scores)
        return _weighted(logits, stds.square() + means.square()) - _weighted(logits, means).square()

    def mean(self, scores: torch.Tensor) -> torch.Tensor:
        """The mixture's mean ``[..., D]``: its components' means weighted by their mixing weights."""
        logits, means, _ = self.parameters(scores)
        return _weighted(logits, means)

    def targets(self, actions: torch.Tensor) -> torch.Tensor:
        return actions.float()

    def _decode_mixture(self, scores: torch.Tensor) -> torch.Tensor:
        """The mixture's part of the action ``[..., D]``, by ``decode``."""
        logits, means, _ = self.parameters(scores)
        if self.decode == "mode":
            # Of the K means, the one where the mixture's density is highest. Not the heaviest
            # component's mean: a component wide in steering but tight on gas and brake can
            # take the most weight, and its mean (full lock) drives off the road at once.
            density = self.distribution(scores).log_prob(means.movedim(-2, 0)).movedim(0, -1)  # [..., K]
            best = density.argmax(-1, keepdim=True)[..., None].expand(*logits.shape[:-1], 1, self.dims)
            return means.gather(-2, best).squeeze(-2)
        if self.decode == "mean":
            return self.mean(scores)
        sample = self.distribution(scores).sample()
        low, high = torch.tensor(ACTION_LOW[: self.dims]), torch.tensor(ACTION_HIGH[: self.dims])
        return torch.maximum(torch.minimum(sample, high.to(sample)), low.to(sample))

    def scores_to_action(self, scores: torch.Tensor) -> torch.Tensor:
        """Raw scores -> actions ``[..., 3]`` by ``decode``."""
        mixture = self._decode_mixture(scores)
        if self.dims == 3:
            return mixture
        return torch.cat([mixture, scores[..., -2:].sigmoid()], dim=-1)

    def loss(self, scores, targets, weight=None):
        """The demonstrated action's NLL (+ ``mean_weight`` × the mean's squared error; ``over="steer"``:
        + ``pedal_weight`` × the pedals' loss)."""
        nll = -self.distribution(scores).log_prob(targets[..., : self.dims])
        if self.beta:
            nll = nll * self.variance(scores).log().mean(-1).mul(self.beta).exp().detach()
        if self.mean_weight:
            nll = nll + self.mean_weight * (self.mean(scores) - targets[..., : self.dims]).square().mean(-1)
        if self.dims == 3:
            return nll
        if self.pedals == "bce":
            pedals = F.binary_cross_entropy_with_logits(scores[..., -2:], targets[..., 1:], reduction="none")
        else:
            pedals = F.mse_loss(scores[..., -2:].sigmoid(), targets[..., 1:], reduction="none")
        return nll + self.pedal_weight * pedals.sum(-1)

    def metrics(self, scores, targets):
        return _errors(self.scores_to_action(scores.detach()), targets)
