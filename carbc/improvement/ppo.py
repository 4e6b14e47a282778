"""Online fine-tuning of a cloned policy with PPO, TorchRL's own parts, and a cloning term (``improve=ppo``).

* **actor**: the run's own network and codec. The regression head's scores are the
  mean of a Gaussian (``IndependentNormal``) over the unsquashed action, with a learned
  standard deviation (``improve.init_std`` to start); a sample is squashed into the
  action box by the codec, as the cloned policy's scores are, so the deterministic
  policy (the mean) is exactly what the run directory drives. The ratio of two
  policies' densities is taken on the unsquashed sample, where the squashing's
  Jacobian cancels.
* **critic**: a network of the run's own kind with one output and no batch norm
  (``ValueOperator``), trained from scratch; for ``improve.critic_warmup`` batches it learns alone, so
  the first policy updates do not follow a random critic's advantages.
* **loss**: ``ClipPPOLoss`` on ``GAE`` advantages, plus ``improve.bc_coeff x
  bc_decay^k`` (batch k) times the cloning loss on a batch of the run's own
  demonstrations (:class:`~carbc.learning.loss.CloningLoss`), which keeps the policy
  near its teacher early on, as DAPG does.
* **collection**: TorchRL's ``MultiSyncCollector`` over ``workers`` processes (or its
  ``RayCollector`` with ``improve.collector=ray``), each stepping ``improve.envs_per_worker``
  envs of the run's own pipeline together (one policy call for all of them); the batch
  norm statistics stay frozen (eval mode), so collection and update see the same function.

Each round of ``improve.frames_per_round`` env steps ends in a checkpoint that any
carbc command drives (:func:`carbc.learning.checkpoints.save_checkpoint`, the
parent's config), which the command scores on its protocol.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.collectors import MultiSyncCollector
from torchrl.envs.transforms import RewardSum
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from carbc.learning import registry
from carbc.learning.codecs import RegressionCodec
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import Policy
from carbc.sim.env import make_vector_env, observation_channels

__all__ = [
    "GaussianSampler",
    "GaussianScores",
    "PPOParts",
    "collector_seed",
    "make_collector",
    "make_ppo",
    "ppo_batches",
]

SAMPLE = "raw_action"  # the unsquashed Gaussian sample; the env's "action" is its squashed value
LOG_PROB = "raw_action_log_prob"


class GaussianScores(nn.Module):
    """Scores -> ``(loc, scale)``: the scores are the mean, ``exp(log_std)`` a learned standard deviation."""

    def __init__(self, dims: int, init_std: float):
        super().__init__()
        self.log_std = nn.Parameter(torch.full((dims,), math.log(init_std)))

    def forward(self, scores: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return scores, self.log_std.exp().expand_as(scores)


class GaussianSampler(TensorDictModuleBase):
    """The collectors' policy: the actor's sample, its log-probability and its squashed action, in one call.

    The same network and standard deviation as the actor, the same density
    (``IndependentNormal``'s: a normal per action, their log-densities summed) and the codec's
    squashing, computed directly at every env step. The actor's own chain of tensordict modules
    and distribution objects costs more than the network at a batch of one (TensorDict 0.14's
    ``TensorDictModule`` looks for pandas on every tensor it writes), so the collectors drive this.
    """

    def __init__(self, scores: TensorDictModule, gaussian: GaussianScores, squash: Callable):
        super().__init__()
        self.network, self.gaussian, self.squash = scores.module, gaussian, squash
        self.in_keys, self.out_keys = list(scores.in_keys), [SAMPLE, LOG_PROB, "action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self.gaussian(self.network(*(tensordict.get(key) for key in self.in_keys)))
        noise = torch.randn_like(loc)
        sample = loc + scale * noise
        log_prob = (-0.5 * noise.square() - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        for key, value in zip(self.out_keys, (sample, log_prob, self.squash(sample)), strict=True):
            tensordict.set(key, value)
        return tensordict


@dataclass
class PPOParts:
    """What a PPO fine-tuning holds: the actor (probabilistic, and as the collectors drive it), critic, losses."""

    actor: ProbabilisticActor  # observation -> scores -> loc, scale -> raw_action (+ its log-probability)
    collect_policy: GaussianSampler  # the actor's sampling and the codec's squashing, for the collectors
    gaussian: GaussianScores
    critic: ValueOperator
    loss: ClipPPOLoss
    advantage: GAE
    cloning: CloningLoss

    def parameters(self) -> Iterator[nn.Parameter]:
        """Every trained parameter, once: the policy's network, the standard deviation, the critic."""
        return iter({id(p): p for p in [*self.actor.parameters(), *self.critic.parameters()]}.values())


def make_ppo(policy: Policy, base: dict, improve) -> PPOParts:
    """The PPO parts around a run's ``policy`` (``base``: its training config; ``improve``: :class:`PPOConfig`).

    Raises ``ValueError`` for a head without a Gaussian reading here (only ``head=regression``).
    """
    if not isinstance(policy.codec, RegressionCodec):
        raise ValueError(
            f"improve=ppo fine-tunes a regression head's policy (a Gaussian around its action); this run's head is "
            f"{policy.codec.kind}: use improve=self_imitation, which improves any head"
        )
    if policy.recurrent:
        raise ValueError(
            "improve=ppo fine-tunes a feed-forward network; this run's is recurrent: use improve=self_imitation"
        )
    in_keys = list(policy.scores_module.in_keys)
    gaussian = GaussianScores(policy.codec.num_outputs, improve.init_std)
    actor = ProbabilisticActor(
        TensorDictSequential(
            policy.scores_module, TensorDictModule(gaussian, in_keys=["scores"], out_keys=["loc", "scale"])
        ),
        in_keys=["loc", "scale"],
        out_keys=[SAMPLE],
        distribution_class=IndependentNormal,
        return_log_prob=True,
        log_prob_key=LOG_PROB,
    )
    collect_policy = GaussianSampler(policy.scores_module, gaussian, policy.codec.scores_to_action)
    critic_cfg = {**base["network"], **({"batch_norm": False} if "batch_norm" in base["network"] else {})}
    value = registry.build("network", critic_cfg, in_channels=observation_channels(base["env"]), num_outputs=1)
    critic = ValueOperator(value, in_keys=in_keys)
    loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=improve.clip_epsilon,
        entropy_bonus=improve.entropy_coeff > 0,
        entropy_coeff=improve.entropy_coeff or None,
        critic_coeff=improve.critic_coeff,
        normalize_advantage=True,
        loss_critic_type="smooth_l1",
    )
    loss.set_keys(action=SAMPLE, sample_log_prob=LOG_PROB)
    advantage = GAE(
        gamma=improve.gamma, lmbda=improve.lmbda, value_network=critic, average_gae=False, deactivate_vmap=True
    )
    cloning = CloningLoss(policy.scores_module, policy.codec)
    return PPOParts(actor, collect_policy, gaussian, critic, loss, advantage, cloning)


def _collect_env(env_cfg: dict, num_envs: int):
    """A collector worker's env: ``num_envs`` envs of the run's own pipeline, and each episode's return."""
    return make_vector_env(env_cfg, num_envs, extra_transforms=[RewardSum()])  # RewardSum: ``episode_reward``


def collector_seed(improve, batches: int) -> int:
    """The seed of a collector that starts after ``batches`` trained batches (a resumed run: not 0).

    ``improve.first_seed`` for a new run; a resumed run's collectors start fresh episode streams
    past it, so its rounds never replay the first collector's training tracks (its first
    process's envs start from ``seed + k``, its others from seeds TorchRL derives from it).
    """
    return int(improve.first_seed) + batches * int(improve.envs_per_worker)


def make_collector(parts: PPOParts, env_cfg: dict, improve, workers: int, total_frames: int, seed: int | None = None):
    """TorchRL's collector over ``workers`` env processes: ``MultiSyncCollector``, or ``RayCollector`` (a cluster).

    Each process steps ``improve.envs_per_worker`` envs together (:func:`~carbc.sim.env.make_vector_env`),
    so a batch is ``[workers, envs_per_worker, T]``; TorchRL rounds ``frames_per_batch`` up to a
    multiple of ``workers x envs_per_worker``.
    With ``improve.collector=ray`` the collector connects to the Ray cluster ``ray.init``
    finds (``RAY_ADDRESS``; a local one when there is none), the way TorchRL's docs start it.
    ``seed``: the collector's ``set_seed`` (default ``improve.first_seed``; see :func:`collector_seed`).
    """
    create = [functools.partial(_collect_env, env_cfg, improve.envs_per_worker)] * workers
    common = {"frames_per_batch": improve.frames_per_batch, "total_frames": total_frames}
    if improve.collector == "ray":
        from torchrl.collectors.distributed import RayCollector

        # sync: every collector's batch of one policy version (on-policy), concatenated in collector order
        collector = RayCollector(create, parts.collect_policy, num_collectors=workers, sync=True, **common)
    else:
        collector = MultiSyncCollector(create, parts.collect_policy, cat_results="stack", **common)
    collector.set_seed(improve.first_seed if seed is None else seed)
    return collector


def ppo_batches(
    parts: PPOParts,
    collector,
    improve,
    optimizer: torch.optim.Optimizer,
    demonstrations: Callable[[], object],
    first_batch: int,
    generator: torch.Generator,
) -> Iterator[dict]:
    """Train on each collected batch; yields, per batch, its frames, finished episodes' returns and losses.

    ``demonstrations()`` samples a batch of the run's own training rows for the cloning term;
    ``first_batch`` counts batches already trained (a resumed run), for the warm-up and the decay.
    """
    index = first_batch
    for batch in collector:
        batch = batch.exclude("pixels", ("next", "pixels"))
        done = batch["next", "done"].squeeze(-1)
        returns = batch["next", "episode_reward"].squeeze(-1)[done].tolist()  # RewardSum's: the env's own rewards
        batch["next", "reward"] = batch["next", "reward"] * improve.reward_scale
        with torch.no_grad():
            parts.advantage(batch)
        flat = batch.reshape(-1)
        bc_weight = improve.bc_coeff * improve.bc_decay**index
        warming = index < improve.critic_warmup
        sums: dict[str, float] = {}
        for _ in range(improve.epochs):
            order = torch.randperm(len(flat), generator=generator)
            for start in range(0, len(flat) - improve.minibatch + 1, improve.minibatch):
                out = parts.loss(flat[order[start : start + improve.minibatch]])
                total = out["loss_critic"]
                if not warming:
                    total = total + out["loss_objective"] + out.get("loss_entropy", torch.zeros(()))
                    if bc_weight > 0:
                        cloned = parts.cloning(demonstrations())[parts.cloning.loss_key]
                        total = total + bc_weight * cloned
                        sums["loss_cloning"] = sums.get("loss_cloning", 0.0) + float(cloned.detach())
                optimizer.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(list(parts.parameters()), improve.max_grad_norm)
                optimizer.step()
                for key in ("loss_objective", "loss_critic"):
                    sums[key] = sums.get(key, 0.0) + float(out[key].detach())
        collector.update_policy_weights_()
        steps = improve.epochs * (len(flat) // improve.minibatch)
        index += 1
        yield {
            "frames": batch.numel(),
            "reward_per_step": float(batch["next", "reward"].mean()) / improve.reward_scale,
            "returns": returns,
            "std": parts.gaussian.log_std.exp().tolist(),
            "warming": warming,
            **{key: value / steps for key, value in sums.items()},
        }
