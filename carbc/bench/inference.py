"""Rows ``inference`` and ``network``: a policy's time per step against a plain env step (costs).

* ``inference``: ``Driver.act`` time per step (batch 1, one thread, as in
  evaluation workers) over one plain gymnasium step's time. Bound: ratio <= 0.10.
* ``network``: the network's forward alone on the same observations, the same
  conditions (what ``act`` cannot go below). Reported only.

The policy is untrained (:func:`untrained_run`): its speed does not depend on its weights.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from carbc.bench.core import BENCH_SEEDS_START, Row, Sizes, Stopwatch
from carbc.bench.env import RawCarRacing
from carbc.config import group_dict
from carbc.learning.checkpoints import CHECKPOINT, save_checkpoint
from carbc.learning.policy import build_policy, load_driver
from carbc.sim.env import observation_channels, torch_threads
from carbc.sim.transforms import SENSOR_NAMES

__all__ = ["bench_inference", "untrained_run"]


def untrained_run(run_dir: Path, cfg: DictConfig) -> Path:
    """A run directory holding an untrained policy of ``cfg`` (its speed does not depend on its weights)."""
    policy = build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)
    save_checkpoint(
        run_dir / CHECKPOINT,
        {"network": policy.network.state_dict(), "config": OmegaConf.to_container(cfg, resolve=True)},
    )
    return run_dir


def bench_inference(run_dir: Path, env_cfg: dict, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``inference``: ``Driver.act`` (batch 1, one thread, as in evaluation workers) per plain env step,
    and ``network``: the network's forward alone on the same observations (what ``act`` cannot go below).

    Blocks of plain gymnasium steps alternate with the driver acting on the frames
    the last block produced (an episode's frames, in order), then with the network
    run on one stacked observation per frame.
    """
    raw, driver = RawCarRacing(env_cfg["id"]), load_driver(run_dir)
    step = TensorDict(
        observation=torch.zeros(1, observation_channels(env_cfg), 96, 96),
        sensors=torch.zeros(1, len(SENSOR_NAMES)),
        batch_size=[1],
    )
    if driver.policy.recurrent:
        step["is_init"] = torch.ones(1, 1, dtype=torch.bool)
    watch = Stopwatch()

    def act() -> int:
        for frame in raw.frames:
            driver.act(frame)
        return len(raw.frames)

    @torch.no_grad()
    def forward() -> int:
        for _ in raw.frames:
            driver.policy.scores_module(step.copy())
        return len(raw.frames)

    with torch_threads(1):
        for i in range(sizes.rounds):
            raw.reset(BENCH_SEEDS_START + i)
            driver.reset()
            for turn in range(max(1, sizes.env_steps // sizes.block)):
                watch.run("env", lambda: raw.steps(sizes.block))
                watch.alternate({"act": act, "forward": forward}, turn)
    env_step = 1 / watch.rate("env")
    return (
        Row(
            "inference",
            "Driver.act time per step (batch 1, 1 thread)",
            1 / watch.rate("act"),
            "plain gymnasium step time",
            env_step,
            "s/step",
            0.10,
            better="lower",
        ),
        Row(
            "network",
            "network forward alone (batch 1, 1 thread)",
            1 / watch.rate("forward"),
            "plain gymnasium step time",
            env_step,
            "s/step",
            None,
            better="lower",
        ),
    )
