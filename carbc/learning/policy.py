"""The driving policy: built from configs, rebuilt from a run directory alone.

A run directory's ``checkpoint.pt`` (:mod:`carbc.learning.checkpoints`) holds the
network's state dict and the resolved config (env, network, head), so the policy is
rebuilt without the training script.

* :func:`build_policy` — codec + network + TorchRL actor from configs (through the
  registry of carbc's own classes, :mod:`carbc.learning.registry`).
* :func:`load_policy` — the actor of a run directory (for ``env.rollout``).
* :class:`RunSpec` — a run as the evaluation stage's driver (:mod:`carbc.evaluation.episodes`):
  each worker process loads it once per checkpoint version.
* :func:`load_driver` — a plain-numpy driver (``driver(frame) -> action``) for scripts
  outside TorchRL; it keeps its own frame history (and a recurrent policy's hidden
  state) and resets them per episode, and drives the same TorchRL actor as evaluation,
  so what a user ships scores what ``make evaluate`` printed.

A saved network config is checked against its saved weights on PyTorch's ``meta``
device (shapes only, no memory) before the network is built for real, so a crafted
layer size cannot make a reader allocate gigabytes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs.transforms import Transform

from carbc.config.schema import register_group
from carbc.evaluation.episodes import DrivingParts
from carbc.learning import registry
from carbc.learning.checkpoints import CHECKPOINT, CheckpointError, read_checkpoint
from carbc.sim.env import observation_channels, observation_transforms, torch_threads
from carbc.sim.history import FrameHistory, masks_older_dashboards
from carbc.sim.transforms import FrameImage, read_sensors

__all__ = [
    "Driver",
    "Policy",
    "RunSpec",
    "build_codec",
    "build_policy",
    "load_driver",
    "load_policy",
    "make_policy",
]


@dataclass
class Policy:
    """A policy's parts: the codec, the raw network, its TensorDict module and the actor."""

    codec: object
    network: nn.Module
    scores_module: TensorDictModule  # observation (+ sensors) -> scores
    actor: TensorDictSequential  # ... -> scores -> action

    @property
    def recurrent(self) -> bool:
        """Whether the network carries a hidden state across steps."""
        return self.network.recurrent

    def env_transforms(self) -> list[Transform]:
        """Fresh transforms an env driven by this policy needs (a recurrent state's tracker and primer)."""
        return self.network.env_transforms()


def build_codec(head_cfg):
    """The action codec of a ``head`` config; a bad one raises the codec's own one-sentence ValueError."""
    return registry.build("head", head_cfg)


# the schema's checks of these two groups: the registered classes' own
register_group("head", build_codec)
register_group("network", functools.partial(registry.check, "network"))


def build_policy(env_cfg, network_cfg, head_cfg) -> Policy:
    """Codec and network from their configs; input channels follow the env config."""
    codec = build_codec(head_cfg)
    pedals = {"pedal_outputs": codec.pedal_outputs} if network_cfg.get("pedals_from_frame") else {}
    network = registry.build(
        "network", network_cfg, in_channels=observation_channels(env_cfg), num_outputs=codec.num_outputs, **pedals
    )
    scores_module = network.tensordict_module(["observation", "sensors"] if network.use_sensors else ["observation"])
    decode = TensorDictModule(codec.scores_to_action, in_keys=["scores"], out_keys=["action"])
    return Policy(codec, network, scores_module, TensorDictSequential(scores_module, decode))


def make_policy(cfg) -> Policy:
    """The policy a training config describes; with ``train.init_from``, starting from that run's weights.

    A network on a trained single frame (``ResidualMemoryNet``) takes that frame's weights
    from ``train.frame_from``'s run.
    """
    init = read_checkpoint(cfg.train.init_from, key="train.init_from") if cfg.train.get("init_from") else None
    policy = build_policy(OmegaConf.to_container(cfg.env, resolve=True), cfg.network, cfg.head)
    _load_frame(policy, cfg)
    if init is not None:  # fine-tuning
        try:
            policy.network.load_state_dict(init["network"])
        except RuntimeError as error:
            raise CheckpointError(
                f"train.init_from={cfg.train.init_from}: its weights do not fit this network "
                f"config ({' '.join(str(error).split())}); give a run of the same network"
            ) from None
    return policy


def _load_frame(policy: Policy, cfg) -> None:
    """Load ``train.frame_from``'s single-frame weights into a network built on one (its ``frame``).

    The run must have the same head and the network options of this network's frame; a
    network on a frozen frame without a run to take it from (nor ``train.init_from``, whose
    weights hold a frame) is refused: it would train on a random one.
    """
    source = cfg.train.get("frame_from")
    frame = getattr(policy.network, "frame", None)
    if source is None:
        if frame is not None and policy.network.frozen_frame and not cfg.train.get("init_from"):
            raise CheckpointError(
                "this network adds memory to a trained single-frame policy: give train.frame_from=<run "
                "directory or checkpoint.pt of a single-frame run> (e.g. of experiment=bend_stops)"
            )
        return
    if frame is None:
        raise CheckpointError(
            f"train.frame_from={source}: this network has no single frame to load; use network=gru_residual "
            "or leave train.frame_from=null"
        )
    checkpoint = read_checkpoint(source, key="train.frame_from")
    head = OmegaConf.to_container(cfg.head, resolve=True)
    if checkpoint["config"].get("head") != head:
        raise CheckpointError(
            f"train.frame_from={source}: its head {checkpoint['config'].get('head')} is not this run's {head}; "
            "give a run trained with the same head"
        )
    try:
        frame.load_state_dict(checkpoint["network"])
    except RuntimeError as error:
        raise CheckpointError(
            f"train.frame_from={source}: its weights do not fit this network's single frame "
            f"({' '.join(str(error).split())}); give a single-frame run of the same conv network"
        ) from None


def _check_shapes(source, cfg: dict, weights: dict) -> None:
    """Refuse weights whose names or shapes differ from what the saved network config builds.

    The network is built on the ``meta`` device (shapes without storage), so a crafted
    config (a layer of 10^12 units) costs nothing before it is refused.
    """
    with torch.device("meta"):
        expected = build_policy(cfg["env"], cfg["network"], cfg["head"]).network.state_dict()
    saved = {name: tuple(value.shape) for name, value in weights.items() if isinstance(value, torch.Tensor)}
    for name, value in expected.items():
        if saved.get(name) != tuple(value.shape):
            found = "missing" if name not in saved else f"of shape {list(saved[name])}"
            raise CheckpointError(
                f"{source}: its network config does not fit its weights ({name} should be of shape "
                f"{list(value.shape)}, is {found}); re-train or pick another run"
            )
    unexpected = sorted(set(weights) - set(expected))
    if unexpected:
        raise CheckpointError(
            f"{source}: its weights hold {unexpected[0]}, which its network config does not build; "
            "re-train or pick another run"
        )


def load_policy(run_dir, allowed: frozenset[str] = frozenset()) -> tuple[Policy, dict]:
    """The policy of a run directory (eval mode) and its resolved config.

    ``allowed``: more ``_target_`` names its saved config may hold (:func:`read_checkpoint`).
    """
    checkpoint = read_checkpoint(run_dir, allowed=allowed)
    cfg = checkpoint["config"]
    _check_shapes(run_dir, cfg, checkpoint["network"])
    policy = build_policy(cfg["env"], cfg["network"], cfg["head"])
    try:
        policy.network.load_state_dict(checkpoint["network"])
    except RuntimeError as error:
        raise CheckpointError(f"{run_dir}: the weights do not fit the saved network config ({error})") from None
    policy.network.eval()
    return policy, cfg


@functools.lru_cache(maxsize=4)
def _cached_policy(run_dir: str, version: tuple | None, allowed: frozenset[str]) -> tuple[Policy, dict]:
    """A run's policy and env config, loaded once per worker process and checkpoint ``version``."""
    policy, cfg = load_policy(run_dir, allowed)
    return policy, cfg["env"]


@dataclass(frozen=True)
class RunSpec:
    """A trained run drives (an evaluation driver): ``run_dir`` a run directory or a checkpoint file.

    ``expert`` is the expert config that labels the visited states, where a caller keeps
    ``expert_action`` (plots, videos). The checkpoint is loaded once per worker process,
    and again when the file changes (a run re-trained in place).
    """

    run_dir: str
    expert: dict | None = field(default=None, hash=False)
    allowed: frozenset[str] = frozenset()  # more targets its saved config may name: the calling command's own
    kind: ClassVar[str] = "run"

    @property
    def checkpoint_file(self) -> Path:
        """The checkpoint this driver loads: ``run_dir`` itself when it is a file, else its ``checkpoint.pt``."""
        return Path(self.run_dir) if Path(self.run_dir).is_file() else Path(self.run_dir) / CHECKPOINT

    def parts(self) -> DrivingParts:
        file = self.checkpoint_file
        stat = file.stat() if file.is_file() else None
        version = (stat.st_ino, stat.st_mtime_ns, stat.st_size) if stat else None
        policy, env_cfg = _cached_policy(str(self.run_dir), version, self.allowed)
        return DrivingParts(policy.actor, env_cfg, policy.env_transforms(), learned=True)


class Driver:
    """Drive from raw frames: ``driver.act(frame uint8 [96,96,3]) -> np.ndarray([steer, gas, brake])``.

    Call :meth:`reset` at every episode start; the frame stack then starts from the
    first frame, as the env's ``CatFrames`` does (:class:`~carbc.sim.history.FrameHistory`),
    and a recurrent policy's hidden state from zero, as the env's ``InitTracker`` makes it.

    One inference path with evaluation: each step gives the actor's own modules (the
    network in eval mode, then the codec's decoding) the tensors an evaluation rollout
    gives them (the env's transforms' functions, unbatched), on one torch thread as the
    rollout runs: the actions are bit-identical to the ones ``make evaluate`` scored
    (``tests/test_scoring.py``). A feed-forward network is called without the TensorDict
    round trip, which would cost more than the network itself (``make bench``, inference row).
    """

    def __init__(self, policy: Policy, env_cfg: dict):
        self.policy = policy
        self.observe = observation_transforms(env_cfg, stack=False)  # each frame is transformed once
        self.image = next(t for t in self.observe if isinstance(t, FrameImage))
        self.history = FrameHistory(int(env_cfg["frame_stack"]), masks_older_dashboards(env_cfg))
        self.state: torch.Tensor | None = None  # a recurrent policy's state (its network's state_key)

    def reset(self) -> None:
        self.history.reset()
        self.state = None

    @torch.inference_mode()
    def act(self, frame: np.ndarray) -> np.ndarray:
        """The action for one raw gymnasium frame (uint8 96x96x3)."""
        pixels = torch.from_numpy(np.ascontiguousarray(frame, dtype=np.uint8))
        with torch_threads(1):  # as the env's rollout runs its policy
            if self.policy.recurrent:
                action = self._recurrent_action(pixels)
            else:
                network = self.policy.network
                observation = self.history.push(self.image.convert(pixels))
                scores = network(observation, read_sensors(pixels)) if network.use_sensors else network(observation)
                action = self.policy.codec.scores_to_action(scores)
        return action.numpy().astype(np.float32)

    def _recurrent_action(self, pixels: torch.Tensor) -> torch.Tensor:
        """The actor on the step's tensordict, with the state carried (or rebuilt, a window) from step to step."""
        first = self.history.step == 0
        observed = self.observe(TensorDict(pixels=pixels))
        step = TensorDict(observation=self.history.push(observed["observation"]), sensors=observed["sensors"])
        step["is_init"] = torch.tensor([first])
        if self.state is not None:
            step[self.policy.network.state_key] = self.state
        step = self.policy.actor(step)
        self.state = step["next", self.policy.network.state_key]
        return step["action"]

    __call__ = act


def load_driver(run_dir) -> Driver:
    """A plain-numpy driver rebuilt from the run directory alone."""
    policy, cfg = load_policy(run_dir)
    return Driver(policy, cfg["env"])
