"""``make demos`` / ``python -m carbc.collect``: build a demonstration store.

* ``source=expert`` (default): the scripted expert drives ``episodes`` episodes with
  seeds ``first_seed + i``, spread over ``workers`` processes. Each finished episode
  is saved at once beside the store (:class:`~carbc.demos.store.PartialStore`), so an
  interrupted collection (Ctrl-C, ``kill -9``, a crash) loses only the episodes in
  progress: the same command, run again, collects only the missing ones. The store
  itself is written at the end, atomically. Commands (or sweep jobs) collecting the
  same store at once take turns on its lock, ``<parent>/.<name>.lock``: one collects,
  the others wait and reuse it. An existing store recorded with the same settings is
  reused (exit 0); one recorded with other settings is refused unless ``overwrite=true``.
* ``source=folder path=<dir>``: import a course-format folder (validated file by
  file; a bad folder writes nothing), one episode per run found in it
  (:func:`~carbc.demos.course_format.run_starts`).
* ``source=minari dataset=<id>``: import a local Minari dataset of CarRacing-v3 pixel
  episodes (validated episode by episode; a bad dataset writes nothing).

``export_folder=<dir>`` also writes the result in the course format, and
``export_minari=<id>`` as a local Minari dataset (:mod:`carbc.demos.minari_format`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from carbc.config.schema import validate_command  # and with carbc.config, the configs' resolvers
from carbc.demos.collection import collect_configured
from carbc.demos.course_format import read_runs, write_folder
from carbc.demos.minari_format import export_minari, read_minari
from carbc.demos.store import DemoStore

__all__ = ["main"]


def _build(cfg: DictConfig) -> tuple[DemoStore, bool]:
    """The store, and whether this command wrote it (``False``: an identical expert store was reused)."""
    validate_command("collect", cfg)  # source, seeds, noise, ...: one sentence before anything is recorded
    store_path = Path(cfg.store)
    written = True
    if cfg.source == "expert":
        store, written = collect_configured(store_path, cfg, cfg, overwrite=bool(cfg.overwrite))
    elif cfg.source == "folder":
        info = {"source": "folder", "path": str(Path(cfg.path).resolve())}
        DemoStore.check_writable(store_path, overwrite=bool(cfg.overwrite))
        runs = read_runs(cfg.path)
        print(
            f"{cfg.path}: {len(runs)} runs of {', '.join(str(len(r)) for r in runs)} frames (a run starts where "
            f"the picture changes completely and the speed bar reads 0)"
        )
        store = DemoStore.write(store_path, runs, info=info, overwrite=bool(cfg.overwrite))
    else:  # minari
        DemoStore.check_writable(store_path, overwrite=bool(cfg.overwrite))
        episodes, info = read_minari(str(cfg.dataset))
        store = DemoStore.write(store_path, episodes, info=info, overwrite=bool(cfg.overwrite))
    if cfg.export_folder:
        write_folder(store.frames, cfg.export_folder)
    if cfg.export_minari:
        dataset = export_minari(store, str(cfg.export_minari))
        print(f"exported Minari dataset {cfg.export_minari} ({dataset.total_episodes} episodes)")
    return store, written


@hydra.main(config_path="../conf", config_name="collect", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        store, written = _build(cfg)
    except ValueError as error:  # DemoDataError, ConfigError: bad input
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        kept = "; its finished episodes are kept: run the same command again to collect only the missing ones"
        print(f"interrupted: {cfg.store} was not written{kept if cfg.source == 'expert' else ''}", file=sys.stderr)
        sys.exit(130)
    if written:  # else _build said it reused the store
        per_step = store.bytes_on_disk() / len(store)
        print(
            f"wrote {store.manifest['episodes']} episodes, {len(store)} frames to {store.path} "
            f"({per_step:,.0f} bytes/step)"
        )
    if cfg.export_folder:
        print(f"exported course-format folder {cfg.export_folder}")


if __name__ == "__main__":
    main()
