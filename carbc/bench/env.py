"""Rows ``env`` and ``gymenv``: env steps per second against plain gymnasium.

* ``env``: the :func:`carbc.sim.env.make_env` pipeline's ``env.step`` loop with a
  fixed action, steps/s, over plain ``gym.make`` CarRacing-v3 with the same
  action, seeds and steps. Bound: ratio >= 0.90.
* ``gymenv``: TorchRL's ``GymEnv`` with no transform at all, the same loop (what
  any pipeline built on it cannot beat), over the same plain gymnasium. Reported
  only.

Also the plain side the ``inference`` and ``scaling`` rows drive
(:class:`RawCarRacing`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import GymEnv

from carbc.bench.core import BENCH_SEEDS_START, FIXED_ACTION, Row, Sizes, Stopwatch
from carbc.sim.env import make_env

__all__ = ["PipelineCarRacing", "RawCarRacing", "bench_env"]


class RawCarRacing:
    """Plain gymnasium ``CarRacing-v3`` (no TorchRL) driven by a fixed action; re-seeded at an episode's end."""

    def __init__(self, env_id: str):
        self.env = gym.make(env_id)
        self.action = np.array(FIXED_ACTION, dtype=np.float32)
        self.seed = None
        self.frames: list[np.ndarray] = []  # the last block's frames

    def reset(self, seed: int) -> None:
        self.seed = seed
        self.env.reset(seed=seed)

    def steps(self, n: int) -> int:
        self.frames = []
        for _ in range(n):
            frame, _, terminated, truncated, _ = self.env.step(self.action)
            self.frames.append(frame)
            if terminated or truncated:
                self.env.reset(seed=self.seed)
        return n


class _FixedAction(TensorDictModuleBase):
    """A TorchRL policy writing the same ``action`` at every step."""

    def __init__(self, action):
        super().__init__()
        self.in_keys, self.out_keys = [], ["action"]
        self.action = torch.tensor(action)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("action", self.action.clone())


class PipelineCarRacing:
    """carbc's env (:func:`carbc.sim.env.make_env`) driven by a fixed action, one ``env.step`` at a time.

    The step loop (``step_and_maybe_reset``) measures the pipeline itself; a
    rollout's trajectory assembly (stacking every step's tensors) is part of the
    ``collect`` row instead.
    """

    def __init__(self, env_cfg: dict, env=None):
        self.env = make_env(env_cfg) if env is None else env
        self.policy = _FixedAction(FIXED_ACTION)
        self.state = None

    def reset(self, seed: int) -> None:
        self.state = self.env.reset(seed=seed)

    def steps(self, n: int) -> int:
        for _ in range(n):  # an episode's end resets (unseeded): the raw side re-seeds, same cost
            _, self.state = self.env.step_and_maybe_reset(self.policy(self.state))
        return n


def bench_env(env_cfg: dict, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``env``: the TorchRL pipeline's steps/s over plain gymnasium's, same action, seeds and steps;
    and ``gymenv``: TorchRL's ``GymEnv`` with no transform at all, the same loop (what any pipeline
    built on it cannot beat), measured in the same alternation.
    """
    raw, pipeline = RawCarRacing(env_cfg["id"]), PipelineCarRacing(env_cfg)
    bare = PipelineCarRacing(env_cfg, env=GymEnv(env_cfg["id"], max_episode_steps=int(env_cfg["max_steps"])))
    watch, turn = Stopwatch(), 0
    for i in range(sizes.rounds):
        for side in (raw, pipeline, bare):
            side.reset(BENCH_SEEDS_START + i)
        for _ in range(max(1, sizes.env_steps // sizes.block)):
            watch.alternate(
                {
                    "raw": lambda: raw.steps(sizes.block),
                    "pipeline": lambda: pipeline.steps(sizes.block),
                    "bare": lambda: bare.steps(sizes.block),
                },
                turn,
            )
            turn += 1
    return (
        Row(
            "env",
            f"make_env pipeline ({env_cfg['color']}, {env_cfg['frame_stack']}-frame stack, sensors), env.step loop",
            watch.rate("pipeline"),
            "plain gymnasium CarRacing-v3",
            watch.rate("raw"),
            "steps/s",
            0.90,
        ),
        Row(
            "gymenv",
            "TorchRL GymEnv, no transform, same loop",
            watch.rate("bare"),
            "plain gymnasium CarRacing-v3",
            watch.rate("raw"),
            "steps/s",
            None,
        ),
    )
