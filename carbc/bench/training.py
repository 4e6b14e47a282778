"""Rows ``training`` and ``image_cache``: training samples per second through the real path.

* ``training``: samples/s through carbc's training path (``build_rows`` +
  ``make_buffer`` + ``CloningLoss`` + optimiser and LR schedule, images built per
  sample) over a plain PyTorch loop with the same network and threads on
  pre-built tensors in RAM. Bound: ratio >= 0.85.
* ``image_cache``: the same real path over itself with ``data.image_cache=true``
  (every image built once in RAM). Bound: ratio >= 0.85.

Also the training loop the ``memory`` rows run (:func:`train_steps`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from carbc.bench.core import Row, Sizes, Stopwatch
from carbc.config import group_dict
from carbc.learning.buffers import configured_buffer
from carbc.learning.loss import CloningLoss
from carbc.learning.observations import StackedObservation
from carbc.learning.policy import build_policy
from carbc.learning.rows import build_rows
from carbc.learning.trainer import make_optimizer
from carbc.sim.env import torch_threads

__all__ = ["bench_training", "train_steps"]


def train_steps(loss: CloningLoss, buffer, optimizer, scheduler, batch_size: int) -> Callable[[int], int]:
    """``run_training``'s inner loop as ``steps(n) -> samples``."""

    def steps(n: int) -> int:
        for _ in range(n):
            out = loss(buffer.sample())
            optimizer.zero_grad()
            out[loss.loss_key].backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
        return n * batch_size

    return steps


def _real_training(cfg: DictConfig, frames, image_cache: bool) -> tuple[Callable[[int], int], TensorDictBase]:
    """``carbc.train.run_training``'s loop as ``steps(n) -> samples``, and the training rows it samples.

    Rows with the configured materialised augmentation and frame stack, the
    sample-time buffer transforms (images built per sample, or once with
    ``image_cache``), ``CloningLoss``, the optimiser and LR schedule.
    """
    env_cfg, aug = group_dict(cfg, "env"), cfg.augmentation
    episodes = sorted(int(e) for e in frames["episode"].unique())
    rows = build_rows(frames, episodes, list(aug.materialise), int(cfg.env.frame_stack))
    policy = build_policy(env_cfg, cfg.network, cfg.head)
    loss = CloningLoss(policy.scores_module, policy.codec)
    cfg = OmegaConf.merge(cfg, {"data": {"image_cache": image_cache}})
    buffer = configured_buffer(rows, frames["pixels"], cfg, torch.Generator().manual_seed(0))
    optimizer, scheduler = make_optimizer(cfg, policy.network)
    return train_steps(loss, buffer, optimizer, scheduler, int(cfg.train.batch_size)), rows


def _plain_training(cfg: DictConfig, rows, pixels) -> Callable[[int], int]:
    """The same network in a plain PyTorch loop over pre-built observation and target tensors in RAM."""
    env_cfg = group_dict(cfg, "env")
    observations = StackedObservation(pixels, rows, env_cfg, cache=True)(rows.clone())["observation"]
    policy = build_policy(env_cfg, cfg.network, cfg.head)
    targets = policy.codec.targets(rows["action"])
    network, batch = policy.network, int(cfg.train.batch_size)
    optimizer = torch.optim.Adam(network.parameters(), lr=float(cfg.optimizer.lr))

    def steps(n: int) -> int:
        for _ in range(n):
            index = torch.randint(len(observations), (batch,))
            loss = F.mse_loss(network(observations[index]), targets[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return n * batch

    return steps


def bench_training(cfg: DictConfig, frames, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``training``: samples/s of the real training path over a plain PyTorch loop (same network,
    threads), and ``image_cache``: the real path over itself with every image built once in RAM."""
    with torch_threads(int(cfg.train.threads)):
        torch.manual_seed(0)
        real, rows = _real_training(cfg, frames, image_cache=False)
        cached, _ = _real_training(cfg, frames, image_cache=True)
        plain = _plain_training(cfg, rows, frames["pixels"])
        contenders = {
            "real": lambda: real(sizes.train_block),
            "cached": lambda: cached(sizes.train_block),
            "plain": lambda: plain(sizes.train_block),
        }
        Stopwatch().alternate(contenders, 0)  # warm-up: first calls allocate and pick kernels
        watch = Stopwatch()
        for turn in range(sizes.rounds):
            watch.alternate(contenders, turn)
    real_path = "build_rows + make_buffer + CloningLoss + optimizer"
    return (
        Row(
            "training",
            real_path,
            watch.rate("real"),
            "plain PyTorch loop, pre-built tensors",
            watch.rate("plain"),
            "samples/s",
            0.85,
        ),
        Row(
            "image_cache",
            f"{real_path}, images built per sample",
            watch.rate("real"),
            "the same with data.image_cache=true",
            watch.rate("cached"),
            "samples/s",
            0.85,
        ),
    )
