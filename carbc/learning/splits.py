"""Which demonstration episodes train and which validate: validation is split by episode, never by frame.

:func:`split_episodes` holds out whole episodes (the last ones); :func:`split_tails`, for
stores with too few episodes, holds out the tail of each run as an episode of its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict

__all__ = ["split_episodes", "split_tails"]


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
