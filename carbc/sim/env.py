"""The CarRacing-v3 environment as TorchRL builds it for every part of carbc.

``make_env(cfg)`` is the one place the observation pipeline is defined:

``pixels`` uint8 [96,96,3] -> :class:`~carbc.sim.transforms.SensorStrip` -> ``sensors`` [7]
``pixels`` -> :class:`~carbc.sim.transforms.FrameImage` (``ToTensorImage``, gray, score mask)
-> (``CatFrames``, older frames' dashboards hidden?) -> ``observation`` float [C*N, 96, 96].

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

import gymnasium as gym
import torch
from torchrl.envs import CatFrames, Compose, GymEnv, GymWrapper, TransformedEnv

from carbc.config.schema import COLORS, validate_group
from carbc.sim.history import OlderDashboardMask, masks_older_dashboards
from carbc.sim.transforms import FrameImage, SensorStrip

__all__ = [
    "COLORS",
    "CarRacingEnv",
    "make_env",
    "make_vector_env",
    "observation_channels",
    "observation_transforms",
    "torch_threads",
]


def observation_channels(cfg: Mapping) -> int:
    """Channels of ``observation``: 3 (rgb) or 1 (gray), times the frame stack (``cfg`` checked by the schema)."""
    validate_group("env", cfg)
    return (3 if cfg["color"] == "rgb" else 1) * int(cfg["frame_stack"])


def observation_transforms(cfg: Mapping, stack: bool = True) -> Compose:
    """The frame -> ``sensors`` / ``observation`` transforms, shared by env and buffer.

    Args:
        cfg: the ``env`` config group (color, mask_score, frame_stack, mask_older_dashboards).
        stack: include ``CatFrames`` (the env stacks online; a buffer that samples
            stacked slices builds stacks itself).
    """
    validate_group("env", cfg)  # carbc.config.schema.EnvConfig: one clear error before anything is built
    transforms = [
        SensorStrip(in_keys=["pixels"], out_keys=["sensors"]),
        FrameImage(
            gray=cfg["color"] == "gray", mask_score=cfg["mask_score"], in_keys=["pixels"], out_keys=["observation"]
        ),
    ]
    if stack and int(cfg["frame_stack"]) > 1:
        transforms.append(CatFrames(N=int(cfg["frame_stack"]), dim=-3, in_keys=["observation"]))
        if masks_older_dashboards(cfg):
            transforms.append(OlderDashboardMask(int(cfg["frame_stack"])))
    return Compose(*transforms)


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


class CarRacingEnv(TransformedEnv):
    """TorchRL's ``TransformedEnv`` whose steps, resets and rollouts run on one torch thread.

    A step's tensors are one frame (a ``[4, 96, 96]`` stack is 37k floats): waking a
    second OpenMP thread for each small copy costs far more than the copy, and on cores
    shared with other jobs the second thread may not even be scheduled
    (``experiments/LOG.md`` has the measurements). A rollout's policy then runs on
    one thread too, which is also the fastest for batch-1 inference. The caller's
    thread count (e.g. for training) is restored after every call.
    """

    # _step/_reset: the hooks TorchRL's EnvBase docs tell subclasses to override (not step/reset). With
    # rollout alone on one thread, a step_and_maybe_reset loop on 2 threads ran a 4-frame stack at 9.8 and
    # 15.1 steps/s against 20.1 and 37.4 with these (medians of 3 x 500 steps, interleaved, on 2 busy cores)
    def _step(self, tensordict):
        with torch_threads(1):
            return super()._step(tensordict)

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
            :class:`~carbc.sim.teacher.ExpertAction`, which labels every state).
    """
    transforms = observation_transforms(cfg)  # checks cfg first: one clear error before any env is built
    return _with_pipeline(GymEnv(cfg["id"], max_episode_steps=int(cfg["max_steps"])), transforms, extra_transforms)


def _with_pipeline(base_env, transforms: Compose, extra_transforms) -> CarRacingEnv:
    """``base_env`` (TorchRL's, one env or a vector of them) under the pipeline, then ``extra_transforms``."""
    env = CarRacingEnv(base_env, transforms)
    for transform in extra_transforms:
        env.append_transform(transform)
    return env


def _frame_as_pixels(env: gym.Env) -> gym.Env:
    """A CarRacing env whose observation is ``{"pixels": frame}``: TorchRL names a vector env's frame ``pixels`` so."""
    return gym.wrappers.TransformObservation(env, _pixels, gym.spaces.Dict({"pixels": env.observation_space}))


def _pixels(frame):
    """The frame under its TorchRL name."""
    return {"pixels": frame}


def make_vector_env(cfg: Mapping, num_envs: int, extra_transforms=()) -> CarRacingEnv:
    """``num_envs`` CarRacing envs stepped together in this process, as one TorchRL env of batch ``[num_envs]``.

    Gymnasium's ``SyncVectorEnv`` steps the envs one after the other; TorchRL's
    ``GymWrapper`` and the pipeline's transforms (:func:`observation_transforms`, then
    ``extra_transforms``) run once per step of all of them, over the batch, and so does
    the policy: their per-step cost is shared by ``num_envs`` env steps (``make bench``,
    collector row). Gymnasium's auto-reset is off (``AutoresetMode.DISABLED``, the mode
    TorchRL prefers): TorchRL resets each finished env itself, with a reset mask, so
    every sub-env's episodes, frames and returns are those of a :func:`make_env` env.
    Seeds: ``env.reset(seed=s)`` starts the sub-envs on the episodes of seeds ``s, s + 1, ...``
    (gymnasium's rule; a collector's ``set_seed`` seeds them the same way).
    """
    transforms = observation_transforms(cfg)  # checks cfg first: one clear error before any env is built
    if int(num_envs) < 1:
        raise ValueError(f"a vector env needs num_envs >= 1, got {num_envs}")
    vector = gym.make_vec(
        cfg["id"],
        num_envs=int(num_envs),
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.DISABLED},
        wrappers=[_frame_as_pixels],
        max_episode_steps=int(cfg["max_steps"]),
    )
    return _with_pipeline(GymWrapper(vector), transforms, extra_transforms)
