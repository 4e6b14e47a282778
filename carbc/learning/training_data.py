"""Training and validation replay buffers built from a demonstration store.

The buffer's storage holds one small row per training sample (``action`` +
bookkeeping, no image): the demonstrations of the chosen episodes plus their
augmented copies, each row tagged with ``augmentation``
(:data:`carbc.learning.augment.AUGMENTATIONS`) and ``source`` (its frame in the
demonstration stores, a :class:`~carbc.demos.store.PixelTable`), ``history``: the
rows of its frame stack (oldest first, the episode's first frame repeated at its
start, as ``CatFrames`` does in the env), ``trajectory`` (which episode copy it
belongs to) and ``is_init`` (the episode's first step, as the env's ``InitTracker``
marks it).

Feed-forward policies train on random rows; recurrent ones on ``[B, T]`` sequences
that TorchRL's ``SliceSampler`` cuts out of single trajectories (never across an
episode boundary).

:class:`StackedObservation` builds each sample's observation when it is drawn: it
reads the raw frames of the sample's history from the stores (memory-mapped),
mirrors those of a mirrored copy, and runs the env's own observation transforms
(:func:`carbc.sim.env.observation_transforms`) on them, so training sees exactly what
the driving policy will see; then the random augmentations run. Nothing per frame
is kept in RAM but the row, so the data a run can use is bounded by the disk, not
the memory (``make bench``, memory row). Validation is split by episode, never by frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    LazyTensorStorage,
    RandomSampler,
    SliceSampler,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.envs.transforms import Compose, Transform
from torchrl.modules import set_recurrent_mode

from carbc.demos.collection import obtain_store
from carbc.demos.store import DemoStore, PixelTable, concat_episodes
from carbc.learning.augment import AUGMENTATIONS, mirror_actions, mirror_dashboards_, random_augmentations
from carbc.sim.env import observation_transforms
from carbc.sim.history import hide_older_dashboards, history_rows, masks_older_dashboards, observe_history, stack_images
from carbc.sim.transforms import STRIP_TOP

__all__ = [
    "StackedObservation",
    "TrainingData",
    "Validation",
    "WeightedSampler",
    "build_rows",
    "configured_buffer",
    "drop_history",
    "keyframe_weights",
    "make_buffer",
    "make_training_data",
    "split_episodes",
    "split_tails",
    "trajectories",
]


def split_episodes(episodes: Sequence[int], val_episodes: int) -> tuple[list[int], list[int]]:
    """(train, validation) episode ids: the last ``val_episodes`` episodes validate."""
    episodes = sorted(int(e) for e in episodes)
    if not 0 <= val_episodes < len(episodes):
        raise ValueError(
            f"data.val_episodes={val_episodes} must be from 0 to {len(episodes) - 1}, leaving at least "
            f"one of the {len(episodes)} episodes for training"
        )
    cut = len(episodes) - val_episodes
    return episodes[:cut], episodes[cut:]


def split_tails(frames: TensorDict, fraction: float) -> tuple[TensorDict, list[int], list[int]]:
    """Validation from within the runs: each episode's last ``fraction`` of frames becomes one of its own.

    For stores with too few episodes to validate on whole ones (a course folder of one
    run). Returns ``(frames, train episodes, validation episodes)``: the same frames in
    the same order (so rows still point at the same pixels), episode ``e``'s tail renumbered
    ``E + e`` with its steps from 0 (its frame stacks start afresh there). An episode too
    short to split (one frame) only trains.
    """
    if not 0 < fraction < 1:
        raise ValueError(f"data.val_tail={fraction} must be between 0 and 1 (a fraction of each run)")
    frames = frames.clone()
    episode, step = frames["episode"], frames["step"]
    count = int(episode.max()) + 1
    lengths = torch.bincount(episode.long(), minlength=count)
    cut = (lengths - torch.ceil(lengths * fraction).long()).clamp_min(1)  # frames each episode keeps for training
    tail = step.long() >= cut[episode.long()]
    frames["step"] = torch.where(tail, step - cut[episode.long()].to(step.dtype), step)
    frames["episode"] = torch.where(tail, episode + count, episode)
    frames["done"] = frames["done"] | (step.long() == cut[episode.long()] - 1)[:, None]
    validated = sorted(set((episode[tail] + count).tolist()))
    return frames, list(range(count)), validated


def build_rows(frames: TensorDict, episodes: Sequence[int], materialise: Sequence[str], frame_stack: int) -> TensorDict:
    """Rows for a training buffer: the given episodes' frames plus augmented copies (no images).

    Args:
        frames: the stores' frames (``DemoStore.frames`` or :func:`concat_episodes`), in
            episode order; ``pixels`` may be absent (rows only point at frames, ``source``).
        episodes: which episodes to take.
        materialise: augmentation kinds to add as tagged copies of every row (``"mirror"``:
            the action is mirrored here, the image when the row is sampled).
        frame_stack: N of the frame stack (1 = single frames).
    """
    unknown = sorted(set(materialise) - (set(AUGMENTATIONS) - {"none"}))
    if unknown:
        raise ValueError(
            f"cannot materialise augmentation(s) {unknown}; known: {sorted(set(AUGMENTATIONS) - {'none'})}"
        )
    mask = torch.isin(frames["episode"], torch.as_tensor(list(episodes), dtype=frames["episode"].dtype))
    source = mask.nonzero().squeeze(-1)
    base = TensorDict(
        {
            "action": frames["action"][source],
            "episode": frames["episode"][source],
            "step": frames["step"][source],
            "source": source,
        },
        batch_size=[len(source)],
    )
    blocks = [base.set("augmentation", torch.full((len(source),), AUGMENTATIONS["none"]))]
    for kind in materialise:
        copy = base.clone()
        copy["action"] = mirror_actions(base["action"])
        copy["augmentation"] = torch.full((len(source),), AUGMENTATIONS[kind])
        blocks.append(copy)
    offset = 0
    for block in blocks:  # each block is whole episodes in order: histories stay inside it
        block["history"] = history_rows(torch.arange(len(block)) + offset, block["step"], frame_stack)
        offset += len(block)
    rows = torch.cat(blocks, 0)
    rows["is_init"] = (rows["step"] == 0)[:, None]
    rows["trajectory"] = rows["is_init"][:, 0].long().cumsum(0) - 1  # whole episodes: each starts at step 0
    return rows


def keyframe_weights(rows: TensorDictBase, strength: float) -> torch.Tensor:
    """Per-row loss weights that stress the frames where the expert's action changes (keyframes).

    Against copycat policies (Wen et al. 2021, keyframe-focused imitation): most labels
    equal the previous step's, so a policy that repeats its last action, readable from the
    dashboard or from memory, already fits them; the frames where the expert starts or stops
    braking, or lifts off the gas, are the ones copying gets wrong. Each row's weight is
    ``1 + strength * change / mean change``, ``change`` being the L1 distance between its
    label and the previous step's (0 at an episode's first step), scaled to a mean of 1 so
    the loss keeps its size. ``strength`` 0 gives every row 1.
    """
    if not strength >= 0:
        raise ValueError(f"train.keyframe_weight={strength} must be >= 0 (0: every frame weighs the same)")
    action = rows["action"]
    change = torch.zeros(len(rows), dtype=action.dtype)
    change[1:] = (action[1:] - action[:-1]).abs().sum(-1)
    change[rows["is_init"][:, 0]] = 0.0  # no previous step in this trajectory
    weights = 1.0 + strength * change / change.mean().clamp_min(1e-12)
    return weights / weights.mean()


def trajectories(rows: TensorDictBase) -> list[TensorDictBase]:
    """The rows of each trajectory (episode copy), in order."""
    counts = torch.unique_consecutive(rows["trajectory"], return_counts=True)[1]
    return list(rows.split(counts.tolist(), 0))


def drop_history(batch: TensorDictBase, probability: float, generator: torch.Generator) -> TensorDictBase:
    """History dropout (``train.history_dropout``): cut ``[B, T]`` training sequences at random steps.

    Each step is also marked ``is_init`` with ``probability``, so the recurrent state
    starts from zero there and that step sees only its own frame and the ones after the
    cut. The net must then drive from short histories as well, and cannot lean on a
    memory of the dashboard's past actions to copy them (copycat, de Haan et al. 2019;
    Wen et al. 2020). Draws from ``generator`` (saved with the run, so a resumed run
    draws the same cuts); ``batch`` is changed in place and returned.
    """
    init = batch["is_init"]
    cut = torch.rand(init.shape, generator=generator) < probability
    batch.set("is_init", init | cut.to(init.device))
    return batch


class StackedObservation(Transform):
    """Build ``observation`` and ``sensors`` of sampled rows from the raw frames of their history.

    For a batch of rows it gathers the raw frames of every row's ``history`` from
    ``pixels`` (the rows' ``source`` frames), mirrors those of mirrored copies
    (:func:`~carbc.learning.augment.mirror_frames`'s result), runs the env's observation
    transforms on them and concatenates each stack on the channel axis (oldest
    first): what ``CatFrames`` gives in the env; ``sensors`` are the newest frame's.
    The values are the env's, bit for bit.

    ``cache=True`` instead builds every row's image once (4 bytes per value: 4/3 of
    the raw frame per row in gray, 4 times in rgb, a mirrored row as much again) and
    only gathers at sample time: faster, at a memory cost that grows with the data
    (``make bench``, image_cache and memory rows). Validation sets, a fixed few
    episodes, use it.
    """

    CHUNK = 1024  # rows per transform call while building the cache

    def __init__(self, pixels: PixelTable | torch.Tensor, rows: TensorDictBase, env_cfg: Mapping, cache: bool = False):
        super().__init__(in_keys=["history"], out_keys=["observation", "sensors"])
        self.observe = observation_transforms(env_cfg, stack=False)
        if isinstance(pixels, torch.Tensor) and len(pixels):
            pixels = PixelTable([pixels])  # its gather: about 15 times a memory-mapped tensor's own indexing
        self.pixels, self.source, self.kind = pixels, rows["source"].long(), rows["augmentation"]
        self.mask_older_dashboards = masks_older_dashboards(env_cfg)
        self.images = self.sensors = None
        if cache and len(rows):
            self.images, self.sensors = self._observe_rows(torch.arange(len(rows)))
            self.pixels = None

    def _observe_rows(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every row's own image ``[R, C, 96, 96]`` and sensors ``[R, 7]``, chunk by chunk."""
        images = sensors = None
        for start in range(0, len(rows), self.CHUNK):
            chunk = rows[start : start + self.CHUNK]
            observation, sensor = self._observe_stacks(chunk[:, None])
            if images is None:
                images = torch.empty((len(rows), *observation.shape[1:]))
                sensors = torch.empty((len(rows), *sensor.shape[1:]))
            images[start : start + len(chunk)], sensors[start : start + len(chunk)] = observation, sensor
        return images, sensors

    def _observe_stacks(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(observation, sensors)`` of the stacks of rows ``history`` ``[..., N]``, from the raw frames.

        A mirrored frame's dashboard is redrawn on its raw pixels (:func:`mirror_dashboards_`),
        but its road is flipped on its image: the image is made pixel by pixel, so flipping
        it equals imaging the flipped road, to the bit (tested), and costs one strided copy
        instead of a gather of the whole RGB frame and a copy back."""
        pixels = self.pixels[self.source[history]]
        mirrored = (self.kind[history] == AUGMENTATIONS["mirror"]).flatten().nonzero().squeeze(-1)
        if len(mirrored):
            mirror_dashboards_(pixels.view(-1, *pixels.shape[-3:]), mirrored)
        observation, sensors = observe_history(self.observe, pixels)
        if len(mirrored):
            # per frame [frames, C, 96, 96]: a view (observe_history's stacks are contiguous), written in place
            roads = observation.view(-1, observation.shape[-3] // history.shape[-1], *observation.shape[-2:])
            roads = roads[..., :STRIP_TOP, :]
            roads.index_copy_(0, mirrored, roads.index_select(0, mirrored).flip(-1))
        return observation, sensors

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        history = tensordict["history"]
        if self.images is None:
            observation, sensors = self._observe_stacks(history)
        else:
            observation, sensors = stack_images(self.images, history), self.sensors[history[..., -1]]
        if self.mask_older_dashboards:  # the stacks are new tensors either way
            hide_older_dashboards(observation, history.shape[-1])
        tensordict["observation"], tensordict["sensors"] = observation, sensors
        return tensordict

    _call = forward

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


class WeightedSampler(Sampler):
    """Draw rows with replacement, with probability proportional to fixed ``weights``.

    A balanced sampler: give each row the inverse frequency of its class. (TorchRL's
    ``PrioritizedSampler`` would do, but needs its C++ extension, absent from the
    CPU wheels used here.)
    """

    def __init__(self, weights: torch.Tensor, generator: torch.Generator | None = None):
        super().__init__()
        if weights.ndim != 1 or not torch.isfinite(weights).all() or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError("sampling weights must be a 1-D tensor of finite non-negative numbers, not all 0")
        self.weights = weights.double()
        self.generator = generator

    def sample(self, storage, batch_size: int):
        weights = self.weights[: len(storage)]
        return torch.multinomial(weights, batch_size, replacement=True, generator=self.generator), {}

    def _empty(self) -> None:
        pass

    def state_dict(self) -> dict:
        return {"weights": self.weights}

    def load_state_dict(self, state_dict: dict) -> None:
        self.weights = state_dict["weights"]

    def dumps(self, path) -> None:
        torch.save(self.state_dict(), f"{path}.pt")

    def loads(self, path) -> None:
        self.load_state_dict(torch.load(f"{path}.pt", weights_only=True))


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


def make_training_data(cfg, policy, generator: torch.Generator) -> TrainingData:
    """Stores -> rows -> the training buffer and the validation set (``cfg``: data, env, augmentation, train)."""
    stores = [obtain_store(cfg), *(DemoStore.load(path) for path in cfg.data.get("extra_stores") or [])]
    frames = concat_episodes([store.frames.exclude("pixels") for store in stores])  # small: no images
    pixels = PixelTable([store.frames["pixels"] for store in stores])  # stays memory-mapped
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
        rows["sample_weight"] = keyframe_weights(rows, strength)
    loss_weight, sample_weights = policy.codec.balance(rows["action"], cfg.data.balance)
    buffer = configured_buffer(rows, pixels, cfg, generator, sample_weights, policy.recurrent)
    return TrainingData(
        stores, train_eps, val_eps, buffer, validation, loss_weight, int((rows["augmentation"] != 0).sum())
    )
