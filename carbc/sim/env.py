"""The CarRacing-v3 environment as TorchRL builds it for every part of carbc.

``make_env(cfg)`` is the one place the observation pipeline is defined:

``pixels`` uint8 [96,96,3] -> :class:`~carbc.sim.transforms.SensorStrip` -> ``sensors`` [7]
``pixels`` -> :class:`~carbc.sim.transforms.FrameImage` (``ToTensorImage``, gray, score mask)
-> (``CatFrames``) -> ``observation`` float [C*N, 96, 96].

An episode is truncated after ``max_steps`` by gymnasium's own ``TimeLimit``
(``max_episode_steps``), which every CarRacing env has anyway. The env step does
nothing else: each transform costs TorchRL's per-step machinery on top of its own
work, so the pipeline has as few as the observation needs (``make bench``, env row).

The raw ``pixels`` stay in the output so demonstrations can be stored raw and the
same pixel transforms (:func:`observation_transforms`) rebuilt at sample time.
An episode "with seed s" is ``env.reset(seed=s)`` (gymnasium's ``reset(seed=s)``).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

import torch
from tensordict import TensorDict
from torchrl.envs import CatFrames, Compose, GymEnv, Transform, TransformedEnv

from carbc.sim.transforms import FrameImage, SensorStrip

__all__ = ["make_env", "CarRacingEnv", "torch_threads", "observation_transforms", "observation_channels",
           "observe_history", "COLORS"]

COLORS = ("rgb", "gray")


def _check(cfg: Mapping) -> None:
    if cfg["color"] not in COLORS:
        raise ValueError(f"env.color={cfg['color']!r} is not one of {COLORS}; pick env.color=rgb or env.color=gray")
    if int(cfg["frame_stack"]) < 1:
        raise ValueError(f"env.frame_stack={cfg['frame_stack']} must be >= 1 (1 = no stacking)")
    if int(cfg.get("max_steps", 1)) < 1:
        raise ValueError(f"env.max_steps={cfg['max_steps']} must be >= 1 (steps before an episode is truncated)")


def observation_channels(cfg: Mapping) -> int:
    """Channels of ``observation``: 3 (rgb) or 1 (gray), times the frame stack."""
    _check(cfg)
    return (3 if cfg["color"] == "rgb" else 1) * int(cfg["frame_stack"])


def observation_transforms(cfg: Mapping, stack: bool = True) -> Compose:
    """The frame -> ``sensors`` / ``observation`` transforms, shared by env and buffer.

    Args:
        cfg: the ``env`` config group (color, mask_score, frame_stack).
        stack: include ``CatFrames`` (the env stacks online; a buffer that samples
            stacked slices builds stacks itself).
    """
    _check(cfg)
    transforms = [
        SensorStrip(in_keys=["pixels"], out_keys=["sensors"]),
        FrameImage(gray=cfg["color"] == "gray", mask_score=cfg["mask_score"], in_keys=["pixels"],
                   out_keys=["observation"]),
    ]
    if stack and int(cfg["frame_stack"]) > 1:
        transforms.append(CatFrames(N=int(cfg["frame_stack"]), dim=-3, in_keys=["observation"]))
    return Compose(*transforms)


def observe_history(observe: Compose, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(observation, sensors)`` of frame histories ``pixels`` uint8 ``[..., N, 96, 96, 3]``.

    ``observe`` is ``observation_transforms(cfg, stack=False)``. The N images are
    concatenated on the channel axis, oldest first, as ``CatFrames`` does in the env;
    the sensors are the newest frame's.
    """
    frames = observe(TensorDict(pixels=pixels, batch_size=pixels.shape[:-3]))
    return frames["observation"].flatten(-4, -3), frames["sensors"][..., -1, :]


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with ``threads`` torch intra-op threads, then restore the previous count."""
    previous = torch.get_num_threads()
    if previous == threads:
        yield
        return
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _acts_on_outputs_only(transform: Transform) -> bool:
    """Whether ``transform`` leaves a step's input alone (TorchRL's inverse pass is a no-op for it)."""
    if isinstance(transform, CatFrames):
        return not transform.as_inverse
    return not transform.in_keys_inv and type(transform)._inv_call is Transform._inv_call


class CarRacingEnv(TransformedEnv):
    """A ``TransformedEnv`` with a lean step, whose steps, resets and rollouts run on one torch thread.

    Lean step: while no transform acts on the step's input (carbc's never do), the
    step skips TorchRL's inverse pass and its second completion of the done keys;
    the result is the same to the bit (``tests/test_envs.py``). A transform with an
    inverse (e.g. an action rescaling) brings back TorchRL's full step.

    One thread: a step's tensors are one frame (a ``[4, 96, 96]`` stack is 37k
    floats): waking a second OpenMP thread for each copy costs far more than the
    copy, and on cores shared with other jobs the second thread may not even be
    scheduled. Measured on 2 busy cores: a clone of a 4-frame stack 0.9 ms on 2
    threads vs 0.025 ms on 1, ``CatFrames`` 14 ms per step vs 0.14 ms (about a
    simulator step), stacking a 50-step rollout 20 ms per step vs 0.5 ms. A rollout's policy then runs on one
    thread too, which is also the fastest for batch-1 inference. The caller's
    thread count (e.g. for training) is restored after every call.
    """

    def _step(self, tensordict):
        with torch_threads(1):
            if not all(map(_acts_on_outputs_only, self.transform)):
                return super()._step(tensordict)
            # TorchRL's step (above) first runs every transform's inverse on a shallow
            # copy of the input, and completes the base env's done keys. Here no
            # transform has an inverse, and GymEnv writes done, terminated and truncated
            # itself (the env's step completes them once more afterwards); what is left:
            next_tensordict = self.base_env._step(tensordict)
            preset = tensordict.get("next", None)  # e.g. a GRU's next hidden state
            if preset is not None:
                next_tensordict.update(preset.exclude(*next_tensordict.keys(True, True)))
            return self.transform._step(tensordict, next_tensordict)

    def _reset(self, tensordict=None, **kwargs):
        with torch_threads(1):
            return super()._reset(tensordict, **kwargs)

    def rollout(self, *args, **kwargs):
        with torch_threads(1):
            return super().rollout(*args, **kwargs)


def make_env(cfg: Mapping, extra_transforms=()) -> CarRacingEnv:
    """Build ``GymEnv(cfg.id)`` with the carbc observation pipeline.

    Args:
        cfg: the ``env`` config group (``conf/env/``).
        extra_transforms: transforms appended after the pipeline (e.g. the expert's
            :class:`~carbc.sim.expert.ExpertAction`, which labels every state).
    """
    transforms = observation_transforms(cfg)  # checks cfg first: one clear error before any env is built
    env = CarRacingEnv(GymEnv(cfg["id"], max_episode_steps=int(cfg["max_steps"])), transforms)
    for transform in extra_transforms:
        env.append_transform(transform)
    return env
