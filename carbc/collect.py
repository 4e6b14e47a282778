"""``make demos`` / ``python -m carbc.collect``: build a demonstration store.

* ``source=expert`` (default): the scripted expert drives ``episodes`` episodes with
  seeds ``first_seed + i``, spread over ``workers`` processes.
* ``source=folder path=<dir>``: import a course-format folder (validated file by
  file; a bad folder writes nothing).

``export_folder=<dir>`` also writes the result in the course format.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from carbc.course_format import read_folder, write_folder
from carbc.data import DemoDataError, DemoStore, episode_frames
from carbc.expert import expert_rollout
from carbc.rollouts import map_episodes

__all__ = ["record_expert_episode", "collect_expert", "main"]


def record_expert_episode(job: tuple[dict, dict, int, int, int]):
    """One expert episode as store frames: ``job = (env_cfg, expert_cfg, seed, max_steps, index)``."""
    env_cfg, expert_cfg, seed, max_steps, index = job
    rollout = expert_rollout(env_cfg, expert_cfg, seed, max_steps)
    return episode_frames(rollout["pixels"], rollout["action"], rollout["next", "reward"], index)


def collect_expert(env_cfg: dict, expert_cfg: dict, seeds: list[int], max_steps: int, workers: int):
    """Record one expert episode per seed (in seed order, whatever ``workers`` is)."""
    jobs = [(env_cfg, expert_cfg, seed, max_steps, i) for i, seed in enumerate(seeds)]
    return map_episodes(record_expert_episode, jobs, workers=workers, desc="expert demos", steps_of=len)


def _build(cfg: DictConfig) -> DemoStore:
    store_path = Path(cfg.store)
    if cfg.source == "expert":
        seeds = [int(cfg.first_seed) + i for i in range(int(cfg.episodes))]
        episodes = collect_expert(
            OmegaConf.to_container(cfg.env, resolve=True),
            OmegaConf.to_container(cfg.expert, resolve=True),
            seeds,
            int(cfg.max_steps),
            int(cfg.workers),
        )
        info = {"source": "expert", "seeds": seeds, "max_steps": int(cfg.max_steps),
                "expert": OmegaConf.to_container(cfg.expert, resolve=True)}
    elif cfg.source == "folder":
        if not cfg.path:
            raise DemoDataError("source=folder needs path=<folder of observation_%05d.npy / action_%05d.npy>")
        episodes = [read_folder(cfg.path)]
        info = {"source": "folder", "path": str(Path(cfg.path).resolve())}
    else:
        raise DemoDataError(f"source={cfg.source!r} is not one of expert, folder")
    store = DemoStore.write(store_path, episodes, info=info, overwrite=bool(cfg.overwrite))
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
    per_step = store.bytes_on_disk() / len(store)
    print(f"wrote {store.manifest['episodes']} episodes, {len(store)} frames to {store.path} ({per_step:,.0f} bytes/step)")
    if cfg.export_folder:
        print(f"exported course-format folder {cfg.export_folder}")


if __name__ == "__main__":
    main()
