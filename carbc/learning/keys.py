"""Labels from a person's keyboard runs: the reaction lag, the keys' duty cycle, the lapses.

A person's run is not an expert's: the keys come some steps after the scene that called
for them, a steering between the keys is played by tapping them on and off, and now and
then the person looks away and the car drifts off the road before the recovery. Copying
each frame's keys copies all three. These functions turn a run's keys into the labels a
frame should be trained on (``data.keys``, applied by :func:`carbc.learning.buffers.make_training_data`):

* :func:`estimate_lag` -- the lag, from the runs alone: the shift at which the steering
  keys best follow where the road goes in the frames (:func:`road_direction`);
* :func:`shift_labels` -- frame ``t`` trained on the keys of ``t + lag`` (within its episode);
* :func:`smooth_labels` -- the mean of the keys over a short window: the duty cycle that the
  tapping encodes, a continuous steering;
* :func:`off_road` and :func:`drift_weights` -- the frames where the car is off the road
  (grass around the car in the frame), and a zero weight for the steps that led there
  (the drift) while the recovery from it keeps its weight.

Each works per episode (``frames["episode"]``, ``frames["step"]``), never across two runs.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict

from carbc.demos.store import PixelTable

__all__ = [
    "ZOOM_STEPS",
    "apply_keys",
    "drift_weights",
    "estimate_lag",
    "off_road",
    "road_direction",
    "shift_labels",
    "smooth_labels",
]

ZOOM_STEPS = 50  # CarRacing's camera zooms in over an episode's first steps: the frame's scale settles after these
_CAR_ROWS, _CAR_COLS = slice(64, 78), slice(43, 53)  # the frame's patch around the car (it sits still in the frame)
_AHEAD_ROWS = slice(30, 50)  # the road ahead of the car, where a driver looks (delays 0, 4, 8 estimated as 0, 3, 9)
_CAR_COLUMN = 47.5  # the car's centre column
_CHUNK = 2048  # frames read at a time


def _grass(pixels: torch.Tensor) -> torch.Tensor:
    """Where a ``[..., 3]`` uint8 patch shows grass: green well above red (the road is grey, the car red)."""
    pixels = pixels.to(torch.int16)
    return (pixels[..., 1] - pixels[..., 0]) > 30


def _by_chunks(pixels: PixelTable | torch.Tensor, read) -> torch.Tensor:
    """``read(frames)`` over the whole table, a chunk of frames at a time (memory-mapped stores stay on disk)."""
    rows = torch.arange(len(pixels))
    return torch.cat([read(pixels[rows[start : start + _CHUNK]]) for start in range(0, len(rows), _CHUNK)])


def off_road(pixels: PixelTable | torch.Tensor) -> torch.Tensor:
    """``bool [T]``: the car is off the road (over half the patch around it is grass)."""
    return _by_chunks(pixels, lambda frames: _grass(frames[:, _CAR_ROWS, _CAR_COLS]).float().mean((1, 2)) > 0.5)


def road_direction(pixels: PixelTable | torch.Tensor) -> torch.Tensor:
    """``float [T]``: how far right of the car the road ahead lies (the road pixels' mean column, in pixels).

    A bend to the right moves the road ahead to the right of the car: the steering a driver
    gives follows it (and, by steering, brings it back to the centre).
    """

    def read(frames: torch.Tensor) -> torch.Tensor:
        road = (~_grass(frames[:, _AHEAD_ROWS])).float()
        columns = torch.arange(frames.shape[2], dtype=torch.float32)
        return (road * columns).sum((1, 2)) / road.sum((1, 2)).clamp_min(1.0) - _CAR_COLUMN

    return _by_chunks(pixels, read)


def _episode_index(frames: TensorDict, shift: int) -> torch.Tensor:
    """Each row's partner ``shift`` steps later in its own episode (clamped to the episode's last row)."""
    episode = frames["episode"]
    n = len(episode)
    last = torch.empty(n, dtype=torch.long)
    ends = torch.nonzero(torch.diff(episode, append=episode[-1:] + 1)).squeeze(-1)  # each episode's last row
    starts = torch.cat([torch.zeros(1, dtype=torch.long), ends[:-1] + 1])
    for start, end in zip(starts.tolist(), ends.tolist(), strict=True):
        last[start : end + 1] = end
    return torch.minimum(torch.arange(n) + shift, last)


def estimate_lag(
    frames: TensorDict, pixels: PixelTable | torch.Tensor, max_lag: int = 15, road: torch.Tensor | None = None
) -> int:
    """The reaction lag of the runs in ``frames``: the shift at which the steering best follows the road.

    For each shift ``k`` in ``0..max_lag``: the correlation between the road's direction in
    frame ``t`` (:func:`road_direction`) and the steering of ``t + k``, over every frame on the
    road past the camera's zoom whose partner lies in the same episode. It measures the keys'
    whole lag: the reaction delay and what holding keys adds (simulated persons holding keys
    2 steps: delays 0, 4 and 8 read 0, 3 and 9; a delay of 6 with 4-step holds reads 10).
    ``road``: :func:`off_road`'s, when the caller has it already.
    """
    direction = road_direction(pixels)
    steer = frames["action"][:, 0].float()
    road = off_road(pixels) if road is None else road  # off the road, the road's direction says little
    settled = (frames["step"] >= ZOOM_STEPS) & ~road
    best, best_corr = 0, -2.0
    for k in range(max_lag + 1):
        partner = _episode_index(frames, k)
        valid = settled & (partner == torch.arange(len(partner)) + k)
        x, y = direction[valid], steer[partner[valid]]
        if len(x) < 10:
            continue
        corr = float(torch.corrcoef(torch.stack([x, y]))[0, 1])
        if corr > best_corr:
            best, best_corr = k, corr
    return best


def shift_labels(frames: TensorDict, lag: int) -> torch.Tensor:
    """The actions with frame ``t`` labelled by the keys of ``t + lag`` (an episode's last frames: its last keys)."""
    return frames["action"][_episode_index(frames, int(lag))]


def smooth_labels(frames: TensorDict, actions: torch.Tensor, window: int) -> torch.Tensor:
    """The mean of ``actions`` over ``window`` steps centred on each frame, within its episode (1: unchanged)."""
    if window <= 1:
        return actions
    half = window // 2
    total = torch.zeros_like(actions, dtype=torch.float64)
    count = torch.zeros(len(actions), 1, dtype=torch.float64)
    for shift in range(-half, window - half):
        partner = _episode_index(frames, shift) if shift >= 0 else _earlier_index(frames, -shift)
        exact = (partner == torch.arange(len(partner)) + shift)[:, None]  # a partner outside the episode is skipped
        total += actions[partner].double() * exact
        count += exact
    return (total / count).to(actions.dtype)


def _earlier_index(frames: TensorDict, shift: int) -> torch.Tensor:
    """Each row's partner ``shift`` steps earlier in its own episode (clamped to the episode's first row)."""
    step = frames["step"]
    return torch.arange(len(step)) - torch.minimum(step, torch.tensor(shift))


def drift_weights(frames: TensorDict, road: torch.Tensor, before: int) -> torch.Tensor:
    """``float [T]``: 0 for the ``before`` steps that led the car off the road, 1 elsewhere.

    ``road`` is :func:`off_road`'s. An excursion starts where the car is off the road and
    was on it the step before (past the camera's zoom); the steps before it, in the same
    episode, are the drift: the keys that let it happen. The excursion itself, the way
    back, keeps its weight.
    """
    weights = torch.ones(len(road))
    if before <= 0:
        return weights
    step = frames["step"]
    onset = road & torch.cat([torch.tensor([False]), ~road[:-1]]) & (step >= ZOOM_STEPS)
    for t in onset.nonzero().squeeze(-1).tolist():
        first = t - min(before, int(step[t]))
        weights[first:t] = 0.0
    return weights


def apply_keys(frames: TensorDict, pixels: PixelTable | torch.Tensor, keys: Mapping | None) -> tuple[TensorDict, dict]:
    """``frames`` with the labels ``data.keys`` asks for, and what was done (for the run's log and summary).

    ``keys``: ``lag`` (an int, or ``auto``: :func:`estimate_lag`), ``smooth`` (a window),
    ``drift`` (steps before each excursion off the road given zero weight, as ``sample_weight``).
    """
    keys = dict(keys or {})
    lag, smooth, drift = keys.get("lag", 0), int(keys.get("smooth", 1)), int(keys.get("drift", 0))
    report = {}
    road = off_road(pixels) if lag == "auto" or drift else None  # read once: every frame's pixels
    if lag == "auto":
        lag = estimate_lag(frames, pixels, road=road)
        report["estimated_lag"] = lag
    frames = frames.clone()
    actions = shift_labels(frames, int(lag)) if lag else frames["action"]
    frames["action"] = smooth_labels(frames, actions, smooth)
    if drift:
        frames["sample_weight"] = drift_weights(frames, road, drift)
        report["drift_frames"] = int((frames["sample_weight"] == 0).sum())
        report["off_road_frames"] = int(road.sum())
    return frames, report
