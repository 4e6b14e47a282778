"""Training and validation replay buffers built from demonstration stores.

The buffer's storage holds the training rows (:mod:`carbc.learning.rows`): the
demonstrations of the chosen episodes (:mod:`carbc.learning.splits`) plus their
augmented copies, no image. Each sample's observation is built when it is drawn
(:class:`~carbc.learning.observations.StackedObservation`); then the random
augmentations run. Feed-forward policies train on random rows; recurrent ones on
``[B, T]`` sequences that TorchRL's ``SliceSampler`` cuts out of single trajectories.

Building the buffer never records anything: the command obtains the stores
(:func:`carbc.demos.collection.obtain_store`, collecting if needed) and hands them to
:func:`make_training_data`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import (
    LazyTensorStorage,
    RandomSampler,
    SliceSampler,
    TensorDictReplayBuffer,
)
from torchrl.envs.transforms import Compose
from torchrl.modules import set_recurrent_mode

from carbc.demos.store import DemoStore, PixelTable, concat_episodes
from carbc.learning.augment import random_augmentations
from carbc.learning.keys import apply_keys
from carbc.learning.observations import StackedObservation
from carbc.learning.rows import build_rows, keyframe_weights, trajectories
from carbc.learning.samplers import WeightedSampler
from carbc.learning.splits import split_episodes, split_tails

__all__ = ["TrainingData", "Validation", "configured_buffer", "make_buffer", "make_training_data", "own_weights"]


def make_buffer(
    rows: TensorDict,
    pixels: PixelTable | torch.Tensor,
    env_cfg: Mapping,
    batch_size: int,
    random: Sequence[str] = (),
    random_options: Mapping | None = None,
    weights: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    sequence_length: int | None = None,
    image_cache: bool = False,
) -> TensorDictReplayBuffer:
    """A replay buffer over ``rows`` whose samples carry ``observation`` and ``sensors``.

    Args:
        rows: from :func:`build_rows` (kept in RAM: a few bytes each, no image).
        pixels: the raw frames the rows' ``source`` indexes (read at sample time).
        batch_size: default sample size (frames).
        random: sample-time augmentations (``colour``, ``shift``, ``noise``).
        weights: optional per-row sampling weights (a balanced sampler: e.g. inverse
            class frequency); ``None`` samples uniformly.
        sequence_length: sample ``batch_size / T`` slices of ``T`` consecutive steps of
            one trajectory each, back to back (for recurrent policies:
            ``sample().reshape(-1, T)`` gives ``[B, T]`` sequences); ``None``: single rows.
        image_cache: build every row's image once, in RAM (:class:`StackedObservation`).
    """
    storage = LazyTensorStorage(len(rows))
    if sequence_length is not None:
        if weights is not None:
            raise ValueError(
                "weighted sampling (data.balance=sampler) draws single rows; it cannot be combined "
                "with sequences for a recurrent network: use data.balance=class_weights or none"
            )
        if batch_size % sequence_length:
            raise ValueError(
                f"train.batch_size={batch_size} must be a multiple of train.sequence_length="
                f"{sequence_length} (a batch is whole sequences)"
            )
        # is_init marks each slice's first step: the recurrent state starts from zero there
        sampler = SliceSampler(
            slice_len=sequence_length, traj_key="trajectory", strict_length=True, cache_values=True, init_key="is_init"
        )
    else:
        sampler = RandomSampler() if weights is None else WeightedSampler(weights, generator)
    transforms = [
        StackedObservation(pixels, rows, env_cfg, cache=image_cache),
        *random_augmentations(random, random_options, generator),
    ]
    buffer = TensorDictReplayBuffer(
        storage=storage, sampler=sampler, batch_size=batch_size, transform=Compose(*transforms)
    )
    buffer.extend(rows)
    return buffer


class Validation:
    """Mean loss and metrics over held-out episodes (no augmentation).

    The validation rows' images are built once (a :class:`StackedObservation`); every
    validation reuses them. A recurrent policy runs each episode as one sequence from its first step.
    """

    def __init__(
        self,
        rows: TensorDict,
        pixels: PixelTable | torch.Tensor,
        env_cfg: Mapping,
        recurrent: bool,
        batch_size: int = 256,
    ):
        self.stack = StackedObservation(pixels, rows, env_cfg, cache=True)
        self.rows = rows
        if recurrent:
            self.chunks = trajectories(self.rows)
        else:
            self.chunks = [self.rows[start : start + batch_size] for start in range(0, len(self.rows), batch_size)]
        self.recurrent = recurrent

    @torch.no_grad()
    def __call__(self, loss, device: torch.device | str = "cpu") -> dict[str, float]:
        loss.network.eval()
        totals: dict[str, float] = {}
        with set_recurrent_mode(True):
            for chunk in self.chunks:
                batch = self.stack(chunk).unsqueeze(0) if self.recurrent else self.stack(chunk)  # one sequence [1, T]
                for key, value in loss(batch.to(device)).items():
                    totals[key] = totals.get(key, 0.0) + float(value) * len(chunk)
        loss.network.train()
        return {key: value / len(self.rows) for key, value in totals.items()}


@dataclass
class TrainingData:
    """A run's demonstrations as training needs them: the buffer, the validation set and where they came from."""

    stores: list  # the DemoStores, the main one first
    train_episodes: list[int]
    val_episodes: list[int]
    buffer: TensorDictReplayBuffer
    validation: Validation | None
    loss_weight: torch.Tensor | None  # the codec's class balance in the loss (data.balance=class_weights)
    augmented_rows: int

    def manifest(self) -> dict:
        """What ``run_info.json`` records of the data: stores, their hashes, the episode split."""
        main, *extra = self.stores
        keys = ("episodes", "frames", "content_sha256")
        return {
            "store": str(main.path),
            **{k: main.manifest[k] for k in keys if k in main.manifest},
            "extra_stores": [
                {"store": str(s.path), **{k: s.manifest[k] for k in ("source", *keys) if k in s.manifest}}
                for s in extra
            ],
            "train_episodes": self.train_episodes,
            "val_episodes": self.val_episodes,
            "augmented_rows": self.augmented_rows,
        }


def configured_buffer(
    rows: TensorDict,
    pixels: PixelTable | torch.Tensor,
    cfg,
    generator: torch.Generator,
    weights: torch.Tensor | None = None,
    recurrent: bool = False,
) -> TensorDictReplayBuffer:
    """:func:`make_buffer` as ``cfg`` sets it: env, batch size, sample-time augmentation, sequences if ``recurrent``."""
    aug = cfg.augmentation
    return make_buffer(
        rows,
        pixels,
        OmegaConf.to_container(cfg.env, resolve=True),
        int(cfg.train.batch_size),
        random=list(aug.random),
        random_options=OmegaConf.to_container(aug.options, resolve=True),
        weights=weights,
        generator=generator,
        sequence_length=int(cfg.train.sequence_length) if recurrent else None,
        image_cache=bool(cfg.data.get("image_cache", False)),
    )


def _validated_count(data_cfg, stores: Sequence[DemoStore], count: int) -> int:
    """How many leading episodes the validation split is taken from (``data.val_from``)."""
    where = data_cfg.get("val_from", "all")
    if where == "all":
        return count
    if where == "store":
        return int(stores[0].manifest["episodes"])
    raise ValueError(f"data.val_from={where!r} is not one of all (every store), store (data.store only)")


def _taught_frames(cfg, stores: Sequence[DemoStore]) -> tuple[TensorDict, list[int], list[int]]:
    """The demonstrations' frames (no images) with the labels ``data.keys`` asks for, and their split."""
    frames = concat_episodes([store.frames.exclude("pixels") for store in stores])  # small: no images
    count, val_episodes = int(frames["episode"].max()) + 1, int(cfg.data.val_episodes)
    if 0 < val_episodes >= count:
        fraction = float(cfg.data.get("val_tail", 0.1))
        frames, train_eps, val_eps = split_tails(frames, fraction)
        print(
            f"data.val_episodes={val_episodes}, but the stores hold {count} episode{'s' * (count != 1)}: "
            f"validating on the last {fraction:.0%} of each run instead (data.val_tail)"
        )
    else:
        train_eps, val_eps = split_episodes(range(_validated_count(cfg.data, stores, count)), val_episodes)
        train_eps += list(range(len(train_eps) + len(val_eps), count))  # data.val_from=store: the extra stores train
    keys = cfg.data.get("keys")
    if keys is not None:  # a person's runs: the labels its keys call for (lag, duty cycle, drift)
        keys = OmegaConf.to_container(keys, resolve=True) if not isinstance(keys, Mapping) else dict(keys)
        frames, done = apply_keys(frames, PixelTable([store.frames["pixels"] for store in stores]), keys)
        if done:
            print(f"data.keys: {', '.join(f'{k} {v}' for k, v in done.items())}")
    extra_weight = float(cfg.data.get("extra_weight", 1.0))
    if extra_weight != 1.0 and len(stores) > 1:  # the extra stores' frames, after the main store's
        weight = torch.ones(len(frames))
        weight[len(stores[0]) :] = extra_weight
        frames["sample_weight"] = weight * frames.get("sample_weight", torch.ones(len(frames)))
    return frames, train_eps, val_eps


def own_weights(data) -> list[float]:
    """Each own store's loss weight, in ``data.own_stores``' order (``data.own_weight``: one for all, or a list)."""
    weight = data.get("own_weight", 1.0)
    if isinstance(weight, Sequence):
        return [float(w) for w in weight]
    return [float(weight)] * len(data.get("own_stores") or [])


def _own_frames(stores: Sequence[DemoStore], weights: Sequence[float]) -> TensorDict:
    """The own stores' frames (no images), each store's of its weight in the loss."""
    frames = concat_episodes([store.frames.exclude("pixels") for store in stores])
    frames["sample_weight"] = torch.cat([torch.full((len(s),), w) for s, w in zip(stores, weights, strict=True)])
    return frames


def make_training_data(cfg, stores: Sequence[DemoStore], policy, generator: torch.Generator) -> TrainingData:
    """Stores -> rows -> the training buffer and the validation set (``cfg``: data, env, augmentation, train).

    ``stores``: the main store first (``data.store`` or the expert's), then ``data.extra_stores``,
    then ``data.own_stores`` (:func:`carbc.demos.collection.training_stores`).
    """
    stores = list(stores)
    own = len(cfg.data.get("own_stores") or [])
    taught = stores[: len(stores) - own]
    frames, train_eps, val_eps = _taught_frames(cfg, taught)
    if own:  # the policy's own driving: always trains, labels as driven, weighed by data.own_weight
        first = int(frames["episode"].max()) + 1
        if "sample_weight" not in frames.keys():
            frames["sample_weight"] = torch.ones(len(frames))
        frames = concat_episodes([frames, _own_frames(stores[len(taught) :], own_weights(cfg.data))])
        train_eps += list(range(first, int(frames["episode"].max()) + 1))
    pixels = PixelTable([store.frames["pixels"] for store in stores])  # stays memory-mapped
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    aug = cfg.augmentation
    rows = build_rows(frames, train_eps, list(aug.materialise), int(cfg.env.frame_stack))
    validation = (
        Validation(build_rows(frames, val_eps, [], int(cfg.env.frame_stack)), pixels, env_cfg, policy.recurrent)
        if val_eps
        else None
    )
    strength = float(cfg.train.get("keyframe_weight", 0.0))
    if strength:
        rows["sample_weight"] = keyframe_weights(rows, strength) * rows.get("sample_weight", 1.0)
    loss_weight, sample_weights = policy.codec.balance(rows["action"], cfg.data.balance)
    buffer = configured_buffer(rows, pixels, cfg, generator, sample_weights, policy.recurrent)
    return TrainingData(
        stores, train_eps, val_eps, buffer, validation, loss_weight, int((rows["augmentation"] != 0).sum())
    )
