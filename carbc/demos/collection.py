"""Expert demonstrations recorded into a named store, safely under interruption and concurrency.

The scripted expert drives one episode per seed, spread over worker processes. Each
finished episode is saved at once beside the store (:class:`~carbc.demos.store.PartialStore`),
so an interrupted collection (Ctrl-C, ``kill -9``, a crash) loses only the episodes in
progress: the same call, made again, collects only the missing ones. The store itself is
written at the end, atomically.

Processes that ask for the same store at once (the jobs of a sweep, two ``carbc.collect``
commands) take turns on its lock file, ``<parent>/.<name>.lock``: one collects, the
others wait and reuse what it wrote.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from filelock import FileLock, Timeout
from omegaconf import DictConfig, OmegaConf

from carbc.config.schema import NoiseConfig
from carbc.demos.store import (
    DemoDataError,
    DemoStore,
    PartialStore,
    episode_frames,
    package_versions,
    save_episode,
)
from carbc.sim.teacher import expert_rollout
from carbc.sim.workers import map_episodes, worker_count

__all__ = [
    "FRAME_ENV_KEYS",
    "StoreMismatch",
    "collect_configured",
    "collect_expert",
    "collect_expert_store",
    "collection_lock",
    "lock_path",
    "obtain_store",
    "record_expert_episode",
    "recording_noise",
    "training_stores",
]


def record_expert_episode(job: tuple[dict, dict, int, int, int, str | None, dict | None]):
    """One expert episode as store frames: ``job = (env_cfg, expert_cfg, seed, max_steps, index, save_to, noise)``.

    Each frame's action is the expert's clean label for it; with ``noise`` the executed
    action carries DART's steering noise and forced stops (:func:`~carbc.sim.expert.recording_drive`). With
    ``save_to`` (a :class:`~carbc.demos.store.PartialStore` directory) the finished
    episode is also saved there, atomically, as soon as it ends.
    """
    env_cfg, expert_cfg, seed, max_steps, index, save_to, noise = job
    rollout = expert_rollout(env_cfg, expert_cfg, seed, max_steps, noise)
    frames = episode_frames(rollout["pixels"], rollout["expert_action"], rollout["next", "reward"], index)
    if save_to is not None:
        save_episode(save_to, seed, frames)
    return frames


def collect_expert(
    env_cfg: dict,
    expert_cfg: dict,
    seeds: list[int],
    max_steps: int,
    workers: int,
    partial: PartialStore | None = None,
    noise: dict | None = None,
):
    """Record one expert episode per seed (in seed order, whatever ``workers`` is).

    With ``partial``, every episode is saved there as it finishes, and the episodes an
    earlier, interrupted call left there are reused: only the missing seeds are driven.
    ``noise``: the recording noise on the executed action (:func:`recording_noise`).
    """
    finished = partial.start() if partial is not None else {}
    for note in partial.discarded if partial is not None else []:
        print(note)
    missing = [(index, seed) for index, seed in enumerate(seeds) if seed not in finished]
    if len(missing) < len(seeds):
        print(
            f"continuing {partial.path}: {len(seeds) - len(missing)} of {len(seeds)} episodes already recorded, "
            f"collecting the {len(missing)} missing (seeds {[seed for _, seed in missing]})"
        )
    save_to = str(partial.path) if partial is not None else None
    jobs = [(env_cfg, expert_cfg, seed, max_steps, index, save_to, noise) for index, seed in missing]
    new = map_episodes(record_expert_episode, jobs, workers=workers, desc="expert demos", steps_of=len) if jobs else []
    recorded = finished | {seed: frames for (_, seed), frames in zip(missing, new, strict=True)}
    episodes = [recorded[seed] for seed in seeds]
    for index, frames in enumerate(episodes):  # its place in this store (a reused episode may come from another)
        frames["episode"] = torch.full_like(frames["episode"], index)
    return episodes


FRAME_ENV_KEYS = ("id", "max_steps")
"""The ``env`` settings the recorded frames depend on: the game, and where it truncates an episode.

The store holds raw frames, so the observation settings (colour, score mask, frame
stack) do not change it: a sweep over ``env.frame_stack`` shares one store.
"""

_SETTINGS = {
    "source": "source",
    "expert": "expert config",
    "seeds": "seeds",
    "max_steps": "step limit",
    "env": "env config",
    "noise": "recording noise",
}


class StoreMismatch(DemoDataError):
    """A store already exists at the path, recorded with other settings (:attr:`differences`, in words)."""

    def __init__(self, path: Path, differences: list[str]):
        self.path, self.differences = Path(path), differences
        super().__init__(
            f"{path} already exists, recorded with another {' and '.join(differences)}; "
            f"pass overwrite=true to replace it, or choose another name"
        )


def lock_path(path: str | Path) -> Path:
    """The lock file of the store at ``path``: ``<parent>/.<name>.lock`` (left in place after use)."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextmanager
def collection_lock(path: str | Path) -> Iterator[None]:
    """Hold the lock of the store at ``path`` for the block; wait (saying so, once) while another process holds it.

    A ``filelock.FileLock`` (``flock``), released by the system if its holder dies, even by ``kill -9``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(lock_path(path))
    try:
        lock.acquire(blocking=False)
    except Timeout:
        print(f"waiting for another process collecting {path}", flush=True)
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def recording_noise(noise) -> dict | None:
    """The recording noise of a ``noise`` config node, or ``None`` for none: DART's steering noise
    (``steer``, ``correlation``), delayed pedals (``pedal_delay``) and forced stops (``stop_every``,
    ``stop_steps``, ``stop_min_steer``); all but the first are recorded only when set, so older
    stores keep their manifests. The node is checked by the schema
    (:class:`~carbc.config.schema.NoiseConfig`: a bad value is a ``ConfigError`` naming its key)."""
    noise = OmegaConf.to_container(noise, resolve=True) if isinstance(noise, DictConfig) else dict(noise or {})
    checked = NoiseConfig.from_mapping({key: value for key, value in noise.items() if value is not None})
    if not checked.steer and not checked.stop_every and not checked.pedal_delay:
        return None
    recorded = {"steer": checked.steer, "correlation": checked.correlation}
    if checked.pedal_delay:
        recorded["pedal_delay"] = checked.pedal_delay
    if checked.stop_every:
        recorded |= {"stop_every": float(checked.stop_every), "stop_steps": checked.stop_steps}
        if checked.stop_min_steer:
            recorded["stop_min_steer"] = float(checked.stop_min_steer)
    return recorded


def _recorded_settings(env_cfg: dict, expert_cfg: dict, seeds: list[int], max_steps: int, noise: dict | None) -> dict:
    """What an expert store's manifest records of the job that made it (as it reads back from JSON).

    ``noise`` is recorded only when there is some, so stores without it keep their manifest.
    """
    env = {key: env_cfg.get(key) for key in FRAME_ENV_KEYS}
    settings = {"source": "expert", "seeds": list(seeds), "max_steps": max_steps, "expert": expert_cfg, "env": env}
    return json.loads(json.dumps({**settings, **({"noise": noise} if noise else {})}))


def _reuse(path: Path, settings: dict) -> DemoStore:
    """The store at ``path`` if it was recorded with ``settings``, else :class:`StoreMismatch`."""
    store = DemoStore.load(path)
    recorded = {key: store.manifest.get(key) for key in (*settings, "noise")}
    if "env" not in store.manifest:  # a store from before the env settings were recorded
        recorded["env"] = settings["env"]
    wanted = {**settings, "noise": settings.get("noise")}
    differences = [_SETTINGS[key] for key, value in wanted.items() if recorded[key] != value]
    if differences:
        raise StoreMismatch(path, differences)
    print(f"reusing demonstrations {path} ({len(store)} frames, recorded with the same settings)", flush=True)
    return store


def collect_expert_store(
    path: str | Path,
    env_cfg: dict,
    expert_cfg: dict,
    seeds: list[int],
    max_steps: int,
    workers: int,
    overwrite: bool = False,
    noise: dict | None = None,
) -> tuple[DemoStore, bool]:
    """An expert store at ``path``, collected once however many processes ask for it, and safely under interruption.

    Returns the store and whether this call collected it (``False``: it reused an existing one).

    * Concurrency: collection holds the store's lock (:func:`collection_lock`, the file
      ``<parent>/.<name>.lock``). A process that finds it held waits, saying so, and
      then reuses the store the other one wrote.
    * An existing store recorded with the same settings (expert config, seeds, step
      limit, the env settings of :data:`FRAME_ENV_KEYS`) is reused; one recorded with
      other settings is refused (:class:`StoreMismatch`) unless ``overwrite``.
    * Interruption: finished episodes wait in a :class:`~carbc.demos.store.PartialStore`
      beside ``path`` (kept if this call fails or is killed); the same call made again
      collects only the missing seeds, and the store it writes equals an uninterrupted one.
    * ``noise``: DART's noise on the executed steering, and forced stops
      (:func:`recording_noise`); the stored labels are the expert's clean actions.
    """
    path = Path(path)
    noise = recording_noise(noise)
    settings = _recorded_settings(env_cfg, expert_cfg, seeds, max_steps, noise)
    if path.exists() and not overwrite:  # no lock needed to read it: a store is written atomically, so it is whole
        return _reuse(path, settings), False
    with collection_lock(path):
        if path.exists() and not overwrite:  # another process wrote it while this one waited
            return _reuse(path, settings), False
        job = {"env": settings["env"], "expert": expert_cfg, "max_steps": max_steps, "versions": package_versions()}
        partial = PartialStore(path, {**job, **({"noise": noise} if noise else {})})
        episodes = collect_expert(env_cfg, expert_cfg, seeds, max_steps, workers, partial, noise)
        store = DemoStore.write(path, episodes, info=settings, overwrite=overwrite)
        partial.remove()
    return store, True


def collect_configured(path: str | Path, cfg: DictConfig, episodes: DictConfig, overwrite: bool = False):
    """:func:`collect_expert_store` with ``cfg``'s env, expert and workers, and the seeds, step limit and recording
    noise of ``episodes`` (``first_seed``, ``episodes``, ``max_steps``, ``noise``: the ``data`` group, collect.yaml)."""
    seeds = [int(episodes.first_seed) + i for i in range(int(episodes.episodes))]
    return collect_expert_store(
        path,
        OmegaConf.to_container(cfg.env, resolve=True),
        OmegaConf.to_container(cfg.expert, resolve=True),
        seeds,
        int(episodes.max_steps),
        worker_count(cfg.workers),
        overwrite=overwrite,
        noise=episodes.get("noise"),
    )


def obtain_store(cfg: DictConfig) -> DemoStore:
    """The store to train on: ``data.store``, or the expert store named by ``data`` (collected if missing).

    Collected once however many jobs of a sweep ask for it at the same time (:func:`collect_expert_store`).
    """
    if cfg.data.store:
        return DemoStore.load(cfg.data.store)
    path = Path(cfg.paths.demos_dir) / cfg.data.name
    try:  # finished episodes survive a kill; the same command then collects only the missing ones
        return collect_configured(path, cfg, cfg.data)[0]
    except StoreMismatch as error:
        raise DemoDataError(
            f"{path} was recorded with another {' and '.join(error.differences)}; delete it, or set "
            f"data.store={path} to train on it anyway"
        ) from None


def training_stores(cfg: DictConfig) -> list[DemoStore]:
    """The stores a config trains on: :func:`obtain_store` (may collect), data.extra_stores, data.own_stores."""
    paths = [*(cfg.data.get("extra_stores") or []), *(cfg.data.get("own_stores") or [])]
    return [obtain_store(cfg), *(DemoStore.load(path) for path in paths)]
