"""The exercise's folder format: ``observation_%05d.npy`` + ``action_%05d.npy`` pairs.

Each pair is one frame of a recorded run: a uint8 96x96x3 observation and the float
action ``[steer, gas, brake]`` taken in it (steer in [-1, 1], gas and brake in
[0, 1]). Frames are numbered consecutively from 00000; a folder may hold several runs
back to back, and the format does not mark where one ends.

:func:`read_folder` validates every file before anything is returned, so a bad
folder never yields a partial store. :func:`read_runs` splits it into one episode per
run (:func:`run_starts`).
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from carbc.demos.store import DemoDataError, episode_frames
from carbc.sim.actions import ACTION_HIGH, ACTION_LOW
from carbc.sim.transforms import read_sensors

__all__ = [
    "RUN_START_CHANGE",
    "check_actions",
    "check_observations",
    "read_folder",
    "read_runs",
    "run_starts",
    "write_folder",
]

_NAME = re.compile(r"^(observation|action)_(\d{5})\.npy$")
OBSERVATION_SHAPE = (96, 96, 3)
# Mean absolute pixel change (0-255) from the previous frame above which a frame may start
# a new run. Measured on plain gymnasium runs: at most 27 within a run (the camera's zoom
# over the first frames; a few units once it settles), about 78 onto a new track.
RUN_START_CHANGE = 45.0


def _load(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except Exception as error:  # truncated, not .npy, pickled object, unreadable
        raise DemoDataError(f"{path}: cannot be read as a .npy array ({type(error).__name__}: {error})") from None


def check_observations(name, array: np.ndarray, batch: bool = False) -> None:
    """Refuse (:class:`DemoDataError` naming ``name``) a frame that is not uint8 ``[96, 96, 3]``
    (``batch``: ``[T, 96, 96, 3]``)."""
    if array.dtype != np.uint8:
        raise DemoDataError(f"{name}: observation dtype is {array.dtype}, expected uint8")
    if array.shape[batch:] != OBSERVATION_SHAPE or array.ndim != 3 + batch:
        expected = ("T", *OBSERVATION_SHAPE) if batch else OBSERVATION_SHAPE
        raise DemoDataError(f"{name}: observation shape is {array.shape}, expected {expected}")


def check_actions(name, array: np.ndarray, batch: bool = False) -> None:
    """Refuse (:class:`DemoDataError` naming ``name``) an action that is not finite, in-range float ``[3]``
    (``batch``: ``[T, 3]``)."""
    if not np.issubdtype(array.dtype, np.floating):
        raise DemoDataError(f"{name}: action dtype is {array.dtype}, expected a float type")
    if array.shape[batch:] != (3,) or array.ndim != 1 + batch:
        expected = "(T, 3)" if batch else "(3,)"
        raise DemoDataError(f"{name}: action shape is {array.shape}, expected {expected} = [steer, gas, brake]")
    rows = array.reshape(-1, 3)
    bad = ~np.isfinite(rows).all(-1)
    if bad.any():
        raise DemoDataError(f"{name}: action {rows[bad.argmax()].tolist()} contains NaN or inf")
    bad = ((rows < np.array(ACTION_LOW)) | (rows > np.array(ACTION_HIGH))).any(-1)
    if bad.any():
        raise DemoDataError(
            f"{name}: action {rows[bad.argmax()].tolist()} is out of range (steer in [-1, 1], gas and brake in [0, 1])"
        )


def read_folder(folder: str | Path, episode: int = 0) -> TensorDict:
    """Read and validate a course-format folder as one episode of store frames.

    Raises:
        DemoDataError: naming the file and the problem (missing partner, gap in the
            numbering, wrong shape or dtype, NaN/inf or out-of-range action,
            unreadable file, empty folder).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DemoDataError(f"{folder} is not a folder; give path=<folder with observation_00000.npy, ...>")
    found: dict[str, dict[int, Path]] = {"observation": {}, "action": {}}
    for entry in folder.iterdir():
        match = _NAME.match(entry.name)
        if match:
            found[match.group(1)][int(match.group(2))] = entry
    if not found["observation"] and not found["action"]:
        raise DemoDataError(f"{folder} holds no observation_%05d.npy / action_%05d.npy files")
    for kind, partner in (("observation", "action"), ("action", "observation")):
        orphans = sorted(set(found[kind]) - set(found[partner]))
        if orphans:
            raise DemoDataError(f"{found[kind][orphans[0]]}: its partner {partner}_{orphans[0]:05d}.npy is missing")
    indices = sorted(found["observation"])
    for position, index in enumerate(indices):
        if index != position:
            raise DemoDataError(f"{folder}: frame {position:05d} is missing (numbering jumps to {index:05d})")

    observations = np.empty((len(indices), *OBSERVATION_SHAPE), dtype=np.uint8)
    actions = np.empty((len(indices), 3), dtype=np.float32)
    for index in indices:
        observation = _load(found["observation"][index])
        check_observations(found["observation"][index], observation)
        action = _load(found["action"][index])
        check_actions(found["action"][index], action)
        observations[index], actions[index] = observation, action
    rewards = torch.full((len(indices),), float("nan"))  # the format records no rewards
    return episode_frames(observations, actions, rewards, episode)


def run_starts(observations: torch.Tensor) -> list[int]:
    """The first frame of each run in frames ``[T, 96, 96, 3]`` recorded back to back (always 0 first).

    A frame starts a run when both signals of a reset show: the picture changes
    completely (mean absolute pixel change from the previous frame above
    :data:`RUN_START_CHANGE`: a new track, seen zoomed out) and the dashboard's speed
    bar reads exactly zero (the car stands). Within a run the change stays far lower,
    and a fast spin, the largest change while driving, happens at speed. It fails, and
    joins two runs, when a new run begins on a frame that looks like the last one (the
    same track restarted from a car standing at its start line, zoomed out), or when a
    recording drops the first frames of a run.
    """
    frames = torch.as_tensor(observations)
    if len(frames) < 2:
        return [0]
    change = torch.empty(len(frames) - 1)
    for start in range(0, len(frames) - 1, 256):  # int16 differences, a chunk at a time
        chunk = frames[start : start + 257].to(torch.int16)
        change[start : start + len(chunk) - 1] = (chunk[1:] - chunk[:-1]).abs().float().mean((1, 2, 3))
    standing = read_sensors(frames[1:])[:, 0] == 0
    return [0, *((change > RUN_START_CHANGE) & standing).nonzero().squeeze(-1).add(1).tolist()]


def read_runs(folder: str | Path, first_episode: int = 0) -> list[TensorDict]:
    """:func:`read_folder`, split into one episode per run (:func:`run_starts`), numbered from ``first_episode``."""
    frames = read_folder(folder)
    bounds = [*run_starts(frames["pixels"]), len(frames)]
    return [
        episode_frames(frames["pixels"][a:b], frames["action"][a:b], frames["reward"][a:b], first_episode + k)
        for k, (a, b) in enumerate(itertools.pairwise(bounds))
    ]


def write_folder(frames: TensorDict, folder: str | Path) -> Path:
    """Write frames (store layout, in order) as a course-format folder; returns it.

    The folder must be empty or new, so an export never mixes with older files.
    """
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise DemoDataError(f"{folder} is not empty; export into a new folder")
    folder.mkdir(parents=True, exist_ok=True)
    pixels = frames["pixels"].numpy()
    actions = frames["action"].numpy().astype(np.float32)
    for index in range(len(frames)):
        np.save(folder / f"observation_{index:05d}.npy", pixels[index])
        np.save(folder / f"action_{index:05d}.npy", actions[index])
    return folder
