"""Training rows: one small row per sample (action + bookkeeping, no image), and what is computed on them.

A row holds the demonstration's ``action`` and is tagged with ``augmentation``
(:data:`carbc.learning.augment.AUGMENTATIONS`) and ``source`` (its frame in the
demonstration stores, a :class:`~carbc.demos.store.PixelTable`), ``history``: the
rows of its frame stack (oldest first, the episode's first frame repeated at its
start, as ``CatFrames`` does in the env), ``trajectory`` (which episode copy it
belongs to) and ``is_init`` (the episode's first step, as the env's ``InitTracker``
marks it). Feed-forward policies train on random rows; recurrent ones on ``[B, T]``
sequences cut out of single trajectories (never across an episode boundary).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from carbc.learning.augment import AUGMENTATIONS, mirror_actions
from carbc.sim.history import history_rows

__all__ = ["build_rows", "drop_history", "keyframe_weights", "trajectories"]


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
    if "sample_weight" in frames.keys():  # a label's weight (data.keys.drift), on its mirrored copy too
        base["sample_weight"] = frames["sample_weight"][source]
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
