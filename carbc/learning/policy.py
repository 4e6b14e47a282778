"""The driving policy: built from configs, saved in a run directory, loaded back alone.

A run directory's ``checkpoint.pt`` holds everything needed to rebuild the policy
without the training script: the network's state dict, the resolved config (env,
network, head), package versions and the demonstration manifest. It is read with
``torch.load(..., weights_only=True)``.

* :func:`build_policy` — codec + network + TorchRL actor from configs.
* :func:`load_policy` — the actor of a run directory (for ``env.rollout``).
* :func:`load_driver` — a plain-numpy driver (``driver(frame) -> action``) for scripts
  outside TorchRL; it keeps its own frame history (and a recurrent policy's hidden
  state) and resets them per episode.
"""

from __future__ import annotations

import collections
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs.transforms import Transform

from carbc.sim.env import observation_channels, observation_transforms
from carbc.learning.networks import RECURRENT_STATE

__all__ = ["Policy", "build_policy", "save_checkpoint", "load_policy", "load_driver", "CheckpointError",
           "CHECKPOINT", "read_checkpoint", "build_codec"]

CHECKPOINT = "checkpoint.pt"


class CheckpointError(RuntimeError):
    """A run directory or checkpoint is missing or unusable; the message says which."""


@dataclass
class Policy:
    """A policy's parts: the codec, the raw network, its TensorDict module and the actor."""

    codec: object
    network: nn.Module
    scores_module: TensorDictModule  # observation (+ sensors) -> scores
    actor: TensorDictSequential  # ... -> scores -> action

    @property
    def recurrent(self) -> bool:
        """Whether the network carries a hidden state across steps (it then defines ``env_transforms``)."""
        return hasattr(self.network, "env_transforms")

    def env_transforms(self) -> list[Transform]:
        """Fresh transforms an env driven by this policy needs (a recurrent state's tracker and primer)."""
        return self.network.env_transforms() if self.recurrent else []


def build_codec(head_cfg):
    """The action codec of a ``head`` config; a bad head config raises the codec's own one-sentence ValueError."""
    try:
        return instantiate(head_cfg, _convert_="all")
    except InstantiationException as error:  # Hydra wraps it in a multi-line message
        if isinstance(error.__cause__, ValueError):
            raise error.__cause__ from None
        raise


def build_policy(env_cfg, network_cfg, head_cfg) -> Policy:
    """Instantiate codec and network; input channels follow the env config."""
    codec = build_codec(head_cfg)
    network = instantiate(network_cfg, in_channels=observation_channels(env_cfg), num_outputs=codec.num_outputs,
                          _convert_="all")
    in_keys = ["observation", "sensors"] if getattr(network, "use_sensors", False) else ["observation"]
    if hasattr(network, "tensordict_module"):  # networks with more keys than observation -> scores (recurrent)
        scores_module = network.tensordict_module(in_keys)
    else:
        scores_module = TensorDictModule(network, in_keys=in_keys, out_keys=["scores"])
    decode = TensorDictModule(codec.scores_to_action, in_keys=["scores"], out_keys=["action"])
    return Policy(codec, network, scores_module, TensorDictSequential(scores_module, decode))


def save_checkpoint(path: Path, state: dict) -> None:
    """Write a checkpoint atomically (temporary file, then rename).

    ``state`` holds at least ``network`` (state dict) and ``config`` (resolved); training
    adds the optimiser and scheduler states, versions, git state and data manifest. A
    crash (even ``kill -9``) mid-write leaves the previous file intact and at most a
    stale ``<name>.tmp`` beside it, which the next save replaces.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(state, tmp)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _load_failure(file: Path, error: Exception) -> str:
    """Why ``torch.load(file, weights_only=True)`` failed, in one line."""
    text = str(error)
    if "Weights only load failed" in text:  # torch's several-paragraph refusal: keep its one telling clause
        found = re.search(r"WeightsUnpickler error: ([^\n]*?)(?: was not an allowed global|\.\s|$)", text)
        reason = found.group(1) if found else "objects other than tensors and plain data"
        return f"it holds pickled code ({reason}), which torch.load(weights_only=True) refuses to run"
    size = file.stat().st_size
    first = " ".join(text.split()).split(". ")[0]
    return f"it is truncated or damaged ({size} bytes; {type(error).__name__}{': ' + first if first else ''})"


def read_checkpoint(run_dir, key: str = "run_dir", advice: str = "re-train or pick another run") -> dict:
    """The checkpoint of a run directory (or a checkpoint file), checked; :class:`CheckpointError` if unusable.

    ``key`` is the setting that named ``run_dir``, for the error message; ``advice``
    what the user should do with an unreadable file. Only tensors and plain data are
    ever unpickled (``weights_only=True``): a file holding code is refused, never run.
    """
    run_dir = Path(run_dir)
    file = run_dir / CHECKPOINT if run_dir.is_dir() else run_dir
    if not file.is_file():
        raise CheckpointError(f"{file} does not exist; give {key}=<a training run directory with {CHECKPOINT}>")
    try:
        checkpoint = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - torch raises many kinds (OSError, RuntimeError, EOFError, ...)
        raise CheckpointError(f"{file} is not a readable carbc checkpoint: {_load_failure(file, error)}; "
                              f"{advice}") from None
    if not (isinstance(checkpoint, dict) and "network" in checkpoint  # the parts every load needs
            and isinstance(checkpoint.get("config"), dict) and "env" in checkpoint["config"]):
        raise CheckpointError(f"{file} is not a readable carbc checkpoint: it lacks the network weights or the "
                              f"resolved config; {advice}")
    return checkpoint


def load_policy(run_dir) -> tuple[Policy, dict]:
    """The policy of a run directory (eval mode) and its resolved config."""
    checkpoint = read_checkpoint(run_dir)
    cfg = checkpoint["config"]
    policy = build_policy(cfg["env"], cfg["network"], cfg["head"])
    try:
        policy.network.load_state_dict(checkpoint["network"])
    except RuntimeError as error:
        raise CheckpointError(f"{run_dir}: the weights do not fit the saved network config ({error})") from None
    policy.network.eval()
    return policy, cfg


class Driver:
    """Drive from raw frames: ``driver.act(frame uint8 [96,96,3]) -> np.ndarray([steer, gas, brake])``.

    Call :meth:`reset` at every episode start; the frame stack is then filled with
    the first frame, as the env's ``CatFrames`` does, and a recurrent policy's hidden
    state starts from zero, as the env's ``InitTracker`` makes it.
    """

    def __init__(self, policy: Policy, env_cfg: dict):
        self.policy = policy
        self.frame_stack = int(env_cfg["frame_stack"])
        self.observe = observation_transforms(env_cfg, stack=False)
        # The last frame_stack frames' images: each frame goes through the transforms once.
        self.history: collections.deque = collections.deque(maxlen=self.frame_stack)
        self.state: torch.Tensor | None = None  # a recurrent policy's hidden state

    def reset(self) -> None:
        self.history.clear()
        self.state = None

    @torch.no_grad()
    def act(self, frame: np.ndarray) -> np.ndarray:
        """The action for one raw gymnasium frame (uint8 96x96x3)."""
        pixels = torch.as_tensor(np.asarray(frame, dtype=np.uint8))[None]
        observed = self.observe(TensorDict(pixels=pixels, batch_size=[1]))
        first = not self.history
        self.history.extend([observed["observation"]] * (self.frame_stack if first else 1))
        observation = self.history[0] if self.frame_stack == 1 else torch.cat(list(self.history), dim=-3)
        step = TensorDict(observation=observation, sensors=observed["sensors"], batch_size=[1])
        if self.policy.recurrent:
            step["is_init"] = torch.tensor([[first]])
            if self.state is not None:
                step[RECURRENT_STATE] = self.state
        step = self.policy.scores_module(step)
        if self.policy.recurrent:
            self.state = step["next", RECURRENT_STATE]
        return self.policy.codec.scores_to_action(step["scores"])[0].numpy().astype(np.float32)

    __call__ = act


def load_driver(run_dir) -> Driver:
    """A plain-numpy driver rebuilt from the run directory alone."""
    policy, cfg = load_policy(run_dir)
    return Driver(policy, cfg["env"])
