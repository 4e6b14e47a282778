"""Minari datasets in and out: a store travels as a local Minari dataset (Farama's offline format).

:func:`export_minari` writes a store into Minari's own dataset root
(``MINARI_DATASETS_PATH``, by default ``~/.minari/datasets``) and :func:`read_minari`
reads a local dataset of ``CarRacing-v3`` pixel episodes back as store episodes. Only
the local root is used: nothing is downloaded.

The mapping, per episode of ``T`` stored frames:

* ``observations``: the ``T`` raw frames (uint8 96x96x3, stored losslessly: no JPEG) and,
  as Minari's final observation after the last action, the last frame again (a store
  does not keep the frame after its last action; an import drops it);
* ``actions``, ``rewards``: the stored ones (a course folder's unknown rewards are NaN);
* ``terminations`` / ``truncations``: a store keeps only where an episode ends, so an
  episode whose last reward is CarRacing's -100 for leaving the playfield ends
  terminated, any other one truncated;
* episode metadata: ``seed`` (when the store knows it) and ``source`` (``expert``,
  ``human``, ``folder``, ``minari``, ...), with ``expert`` (the expert config, JSON) for
  expert episodes; the dataset's metadata keeps the whole store manifest
  (``carbc_manifest``, JSON).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from carbc.demos.course_format import OBSERVATION_SHAPE, check_actions, check_observations
from carbc.demos.store import DemoDataError, DemoStore, episode_frames
from carbc.sim.actions import ACTION_HIGH, ACTION_LOW

__all__ = ["ENV_ID", "LEFT_PLAYFIELD_REWARD", "export_minari", "read_minari"]

ENV_ID = "CarRacing-v3"
LEFT_PLAYFIELD_REWARD = -100.0  # CarRacing's last reward when the car leaves the playfield (terminated)


def _minari():
    try:
        import minari
    except ImportError:
        raise DemoDataError(
            "Minari datasets need the minari package; run `make install` (or pip install minari)"
        ) from None
    return minari


def _local_path(dataset_id: str) -> Path:
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(get_dataset_path(dataset_id))


def export_minari(store: DemoStore, dataset_id: str):
    """Write ``store`` as the local Minari dataset ``dataset_id``; returns the ``MinariDataset``.

    Refuses (:class:`DemoDataError`) an id that is malformed or already taken; a failure
    part way removes what it wrote.
    """
    minari = _minari()
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except ValueError:
        raise DemoDataError(
            f"export_minari={dataset_id}: a Minari dataset id is (namespace/)name-v<version>, e.g. carbc/expert-v0"
        ) from None
    path = _local_path(dataset_id)
    if path.exists():
        raise DemoDataError(f"export_minari={dataset_id}: {path} already exists; choose another id or version")
    manifest = store.manifest
    seeds = manifest.get("seeds") or [None] * int(manifest["episodes"])
    source = str(manifest.get("source", "unknown"))
    buffers, metadata = [], []
    for k in range(int(manifest["episodes"])):
        frames = store.episode(k)
        pixels = frames["pixels"].numpy()
        rewards = frames["reward"][:, 0].numpy().astype(np.float64)
        terminated = bool(rewards[-1] == LEFT_PLAYFIELD_REWARD)
        ends = np.zeros(len(frames), dtype=bool)
        buffers.append(
            EpisodeBuffer(
                id=k,
                seed=None if seeds[k] is None else int(seeds[k]),
                observations=np.concatenate([pixels, pixels[-1:]]),
                actions=frames["action"].numpy().astype(np.float32),
                rewards=rewards,
                terminations=np.where(np.arange(len(frames)) == len(frames) - 1, terminated, ends),
                truncations=np.where(np.arange(len(frames)) == len(frames) - 1, not terminated, ends),
            )
        )
        metadata.append(
            {"source": source, **({"expert": json.dumps(manifest["expert"])} if "expert" in manifest else {})}
        )
    try:
        dataset = minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            observation_space=gym.spaces.Box(0, 255, OBSERVATION_SHAPE, np.uint8),
            action_space=gym.spaces.Box(np.array(ACTION_LOW, np.float32), np.array(ACTION_HIGH, np.float32)),
            env=gym.spec(ENV_ID),
            algorithm_name=f"carbc {source}",
            description=f"carbc demonstration store {store.path.name} ({source}), exported by python -m carbc.collect",
            data_format="hdf5",
            jpeg_encoding=False,
        )
        dataset.storage.update_episode_metadata(metadata)
        dataset.storage.update_metadata({"carbc_manifest": json.dumps(manifest)})
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(path)
        raise
    return dataset


def read_minari(dataset_id: str) -> tuple[list[TensorDict], dict]:
    """The episodes of the local Minari dataset ``dataset_id`` as store frames, and manifest fields
    (``source: minari``, ``dataset``, ``seeds`` where every episode has one, and the carbc store's
    own manifest when the dataset came from :func:`export_minari`).

    Raises:
        DemoDataError: naming the dataset and what is wrong (missing, another env or other
            spaces, observations or actions of other shapes or types, NaN or out-of-range
            actions, episodes whose lengths disagree).
    """
    minari = _minari()
    name = f"Minari dataset {dataset_id}"
    if not (_local_path(dataset_id) / "data").is_dir():
        raise DemoDataError(
            f"{name} is not in the local root {_local_path('')} (MINARI_DATASETS_PATH); `minari list local` lists them"
        )
    try:
        dataset = minari.load_dataset(dataset_id)
    except Exception as error:  # unreadable metadata or data
        raise DemoDataError(f"{name} cannot be read ({type(error).__name__}: {error})") from None
    env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    if env_id not in (None, ENV_ID):
        raise DemoDataError(f"{name} was recorded in {env_id}, not {ENV_ID}")
    obs_space, act_space = dataset.observation_space, dataset.action_space
    if not (
        isinstance(obs_space, gym.spaces.Box) and obs_space.shape == OBSERVATION_SHAPE and obs_space.dtype == np.uint8
    ):
        raise DemoDataError(f"{name}: its observation space is {obs_space}, expected uint8 pixels {OBSERVATION_SHAPE}")
    if not (isinstance(act_space, gym.spaces.Box) and act_space.shape == (3,)):
        raise DemoDataError(
            f"{name}: its action space is {act_space}, expected a 3-dimensional Box [steer, gas, brake]"
        )
    episodes = []
    seeds = [m.get("seed") for m in dataset.storage.get_episode_metadata(dataset.episode_indices)]
    for k, episode in enumerate(dataset.iterate_episodes()):
        label = f"{name}, episode {k}"
        observations, actions = np.asarray(episode.observations), np.asarray(episode.actions)
        check_observations(label, observations, batch=True)
        check_actions(label, actions, batch=True)
        rewards = np.asarray(episode.rewards, dtype=np.float32)
        if not (len(observations) == len(actions) + 1 == len(rewards) + 1) or len(actions) == 0:
            raise DemoDataError(
                f"{label}: {len(observations)} observations, {len(actions)} actions and {len(rewards)} rewards; "
                f"expected T + 1, T and T with T >= 1"
            )
        episodes.append(episode_frames(torch.from_numpy(observations[:-1].copy()), actions, rewards, k))
    if not episodes:
        raise DemoDataError(f"{name} holds no episodes")
    info = {"source": "minari", "dataset": dataset_id}
    if all(seed is not None for seed in seeds):
        info["seeds"] = [int(seed) for seed in seeds]
    carbc = dataset.storage.metadata.get("carbc_manifest")
    if carbc:
        info["exported_from"] = json.loads(carbc)
    return episodes, info
