"""``make demos`` / ``python -m carbc.collect``: build a demonstration store.

* ``source=expert`` (default): the scripted expert drives ``episodes`` episodes with
  seeds ``first_seed + i``, spread over ``workers`` processes. Each finished episode
  is saved at once beside the store (:class:`~carbc.demos.store.PartialStore`), so an
  interrupted collection (Ctrl-C, ``kill -9``, a crash) loses only the episodes in
  progress: the same command, run again, collects only the missing ones. The store
  itself is written at the end, atomically.
* ``source=folder path=<dir>``: import a course-format folder (validated file by
  file; a bad folder writes nothing).

``export_folder=<dir>`` also writes the result in the course format.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from carbc.demos.course_format import read_folder, write_folder
from carbc.demos.store import DemoDataError, DemoStore, PartialStore, episode_frames, package_versions, save_episode
from carbc.sim.expert import expert_rollout
from carbc.sim.workers import map_episodes

__all__ = ["record_expert_episode", "collect_expert", "collect_expert_store", "main"]


def record_expert_episode(job: tuple[dict, dict, int, int, int, str | None]):
    """One expert episode as store frames: ``job = (env_cfg, expert_cfg, seed, max_steps, index, save_to)``.

    With ``save_to`` (a :class:`~carbc.demos.store.PartialStore` directory) the finished
    episode is also saved there, atomically, as soon as it ends.
    """
    env_cfg, expert_cfg, seed, max_steps, index, save_to = job
    rollout = expert_rollout(env_cfg, expert_cfg, seed, max_steps)
    frames = episode_frames(rollout["pixels"], rollout["action"], rollout["next", "reward"], index)
    if save_to is not None:
        save_episode(save_to, seed, frames)
    return frames


def collect_expert(env_cfg: dict, expert_cfg: dict, seeds: list[int], max_steps: int, workers: int,
                   partial: PartialStore | None = None):
    """Record one expert episode per seed (in seed order, whatever ``workers`` is).

    With ``partial``, every episode is saved there as it finishes, and the episodes an
    earlier, interrupted call left there are reused: only the missing seeds are driven.
    """
    finished = partial.start() if partial is not None else {}
    for note in partial.discarded if partial is not None else []:
        print(note)
    missing = [(index, seed) for index, seed in enumerate(seeds) if seed not in finished]
    if len(missing) < len(seeds):
        print(f"continuing {partial.path}: {len(seeds) - len(missing)} of {len(seeds)} episodes already recorded, "
              f"collecting the {len(missing)} missing (seeds {[seed for _, seed in missing]})")
    save_to = str(partial.path) if partial is not None else None
    jobs = [(env_cfg, expert_cfg, seed, max_steps, index, save_to) for index, seed in missing]
    new = map_episodes(record_expert_episode, jobs, workers=workers, desc="expert demos", steps_of=len) if jobs else []
    recorded = finished | {seed: frames for (_, seed), frames in zip(missing, new, strict=True)}
    episodes = [recorded[seed] for seed in seeds]
    for index, frames in enumerate(episodes):  # its place in this store (a reused episode may come from another)
        frames["episode"] = torch.full_like(frames["episode"], index)
    return episodes


def collect_expert_store(path: str | Path, env_cfg: dict, expert_cfg: dict, seeds: list[int], max_steps: int,
                         workers: int, overwrite: bool = False) -> DemoStore:
    """An expert store at ``path``, collected so that an interruption loses only the episodes in progress.

    Finished episodes wait in a :class:`~carbc.demos.store.PartialStore` beside ``path``
    (kept if this call fails or is killed); the same call made again collects only
    the missing seeds, and the store it writes equals an uninterrupted one.
    """
    DemoStore.check_writable(path, overwrite)  # before any episode is driven
    job = {"env": env_cfg, "expert": expert_cfg, "max_steps": max_steps, "versions": package_versions()}
    partial = PartialStore(path, job)
    episodes = collect_expert(env_cfg, expert_cfg, seeds, max_steps, workers, partial)
    info = {"source": "expert", "seeds": seeds, "max_steps": max_steps, "expert": expert_cfg}
    store = DemoStore.write(path, episodes, info=info, overwrite=overwrite)
    partial.remove()
    return store


def _build(cfg: DictConfig) -> DemoStore:
    store_path = Path(cfg.store)
    if cfg.source == "expert":
        seeds = [int(cfg.first_seed) + i for i in range(int(cfg.episodes))]
        store = collect_expert_store(store_path, OmegaConf.to_container(cfg.env, resolve=True),
                                     OmegaConf.to_container(cfg.expert, resolve=True), seeds, int(cfg.max_steps),
                                     int(cfg.workers), overwrite=bool(cfg.overwrite))
    elif cfg.source == "folder":
        if not cfg.path:
            raise DemoDataError("source=folder needs path=<folder of observation_%05d.npy / action_%05d.npy>")
        info = {"source": "folder", "path": str(Path(cfg.path).resolve())}
        store = DemoStore.write(store_path, [read_folder(cfg.path)], info=info, overwrite=bool(cfg.overwrite))
    else:
        raise DemoDataError(f"source={cfg.source!r} is not one of expert, folder")
    if cfg.export_folder:
        write_folder(store.frames, cfg.export_folder)
    return store


@hydra.main(config_path="../conf", config_name="collect", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        store = _build(cfg)
    except DemoDataError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        kept = "; its finished episodes are kept: run the same command again to collect only the missing ones"
        print(f"interrupted: {cfg.store} was not written{kept if cfg.source == 'expert' else ''}", file=sys.stderr)
        sys.exit(130)
    per_step = store.bytes_on_disk() / len(store)
    print(f"wrote {store.manifest['episodes']} episodes, {len(store)} frames to {store.path} ({per_step:,.0f} bytes/step)")
    if cfg.export_folder:
        print(f"exported course-format folder {cfg.export_folder}")


if __name__ == "__main__":
    main()
