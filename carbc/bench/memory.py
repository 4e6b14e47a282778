"""Rows ``memory`` and ``memory_cache``: training's peak-memory growth per demonstration frame (costs).

Each of two stores (``Sizes.memory_frames`` frames, the collected episodes
repeated) is trained on in a fresh process; the growth is the difference of the
peak resident memories over the difference of the frames, over one raw RGB frame
(96x96x3, 27,648 B).

* ``memory``: the default data path. Bound: ratio <= 1.2.
* ``memory_cache``: the same with ``data.image_cache=true``. Reported only.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import resource
from pathlib import Path

import torch

from carbc.bench.core import RGB_FRAME_BYTES, Row, Sizes
from carbc.bench.training import train_steps
from carbc.config import compose_config
from carbc.demos.collection import training_stores
from carbc.demos.store import DemoStore
from carbc.learning.buffers import make_training_data
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import make_policy
from carbc.learning.trainer import make_optimizer

__all__ = ["bench_memory", "repeated_store"]


def _peak_resident_bytes() -> int:
    """This process's peak resident memory (``VmHWM``) since the last :func:`_reset_peak`."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # not Linux: the peak since start (KiB)


def _reset_peak() -> None:
    """Start the peak-memory count afresh from here (Linux: ``/proc/self/clear_refs``; elsewhere a no-op)."""
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def _training_peak_bytes(store: str, overrides: list[str], steps: int) -> int:
    """Peak resident memory of a fresh process while it builds a run's training data from ``store`` and trains.

    The count starts after the imports and the config. Before training it reads every
    stored frame once, as a long run does, so the peak includes the page cache of the
    whole memory-mapped store.
    """
    torch.set_num_threads(1)
    cfg = compose_config("train", [*overrides, f"data.store={store}"])
    _reset_peak()
    policy = make_policy(cfg)
    stores = training_stores(cfg)
    data = make_training_data(cfg, stores, policy, torch.Generator().manual_seed(0))
    for stored in data.stores:
        pixels = stored.frames["pixels"]
        for start in range(0, len(pixels), 1024):
            pixels[start : start + 1024].sum()
    loss = CloningLoss(policy.scores_module, policy.codec)
    optimizer, scheduler = make_optimizer(cfg, policy.network)
    train_steps(loss, data.buffer, optimizer, scheduler, int(cfg.train.batch_size))(steps)
    return _peak_resident_bytes()


def _peak_in_fresh_process(store: Path, overrides: list[str], steps: int) -> int:
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_training_peak_bytes, (str(store), overrides, steps))


def repeated_store(path: Path, episodes: list, frames: int) -> DemoStore:
    """A store of about ``frames`` frames: the given episodes repeated (memory depends on counts, not content)."""
    copies, total = [], 0
    while total < frames:
        episode = episodes[len(copies) % len(episodes)].clone()
        episode["episode"] = torch.full_like(episode["episode"], len(copies))
        copies.append(episode)
        total += len(episode)
    return DemoStore.write(path, copies, info={"source": "bench"})


def bench_memory(tmp: Path, episodes: list, overrides: list[str], sizes: Sizes) -> tuple[Row, Row, dict]:
    """Rows ``memory`` and ``memory_cache``: how much training's peak memory grows per demonstration frame.

    Each of two stores (``sizes.memory_frames``) is trained on in a fresh process
    (:func:`_training_peak_bytes`); the growth is the difference of the peaks over
    the difference of the frames, over one raw RGB frame. Also returns the peaks.
    """
    small, large = (repeated_store(tmp / f"memory-{n}", episodes, n) for n in sizes.memory_frames)
    peaks, rows = {}, []
    for name, cache in (("memory", False), ("memory_cache", True)):
        args = [*overrides, f"data.image_cache={cache}"]
        low, high = (_peak_in_fresh_process(store.path, args, sizes.memory_steps) for store in (small, large))
        peaks[name] = {"frames": [len(small), len(large)], "peak_bytes": [low, high]}
        rows.append(
            Row(
                name,
                f"peak memory growth per frame{' (data.image_cache=true)' if cache else ''}",
                (high - low) / (len(large) - len(small)),
                "one RGB frame 96x96x3",
                RGB_FRAME_BYTES,
                "B/frame",
                1.2 if not cache else None,
                better="lower",
            )
        )
    return rows[0], rows[1], peaks
