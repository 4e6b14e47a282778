"""``make teach`` / ``python -m carbc.teach``: record a human's driving into a store.

CarRacing-v3 opens in gymnasium's own pygame window (``render_mode="human"``) and
the course's keys drive it:

========  =====================================================
LEFT      steer -1 (held; LEFT + RIGHT together cancel to 0)
RIGHT     steer +1 (held)
UP        gas 0.5 (held)
DOWN      brake 0.8 (held)
TAB       save the current run as one more episode, then start a new track
SPACE     new track; the current (unsaved) run is discarded
ESC       quit; an unsaved run is discarded
========  =====================================================

Every frame recorded is the one shown *before* the step, with the action taken in
it and the reward received for it (the store's convention, :mod:`carbc.demos.store`). A run
starts at ``env.reset(seed=s)``, so each saved episode is reproducible from its seed
and its actions. A run that ends by itself (lap finished, car off the playfield,
gymnasium's time limit or ``max_steps``) is not saved on its own: it stays pending,
the car frozen, until TAB keeps it or SPACE throws it away -- the human decides what
counts as a demonstration.

Each save rewrites the whole store atomically (:meth:`DemoStore.write` with
``overwrite=True``) with every saved episode, so a crash loses at most the unsaved run.
If the store already exists, its episodes are kept and new runs appended (a human adds
runs over several sessions); only a store this module made (``source: human``) is
appended to. ``export_folder`` is rewritten atomically after each save, in the course
format, with all the store's frames.

Track seeds: ``seed`` first, then ``seed + 1``, ... per new track; ``seed: null`` draws
a random first seed in ``[10**9, 2**31)``, disjoint from every seed list carbc uses
and from the course leaderboard's seeds, which are never driven.

Keys are read from ``pygame.event.get()`` (KEYDOWN / KEYUP), not from
``pygame.key.get_pressed()``, so :class:`Teacher` runs headless with
``SDL_VIDEODRIVER=dummy`` and events injected with ``pygame.event.post``.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import hydra
import numpy as np
import pygame
from omegaconf import DictConfig, OmegaConf

from carbc.config import CONF_DIR
from carbc.demos.course_format import write_folder
from carbc.demos.store import MANIFEST, DemoDataError, DemoStore, episode_frames
from carbc.files import atomic_directory, write_json

__all__ = ["BRAKE", "CONTROLS", "GAS", "STEER", "Teacher", "course_seeds", "main", "make_teach_env"]

STEER, GAS, BRAKE = 1.0, 0.5, 0.8
CONTROLS = {
    "LEFT": f"steer -{STEER} (held)",
    "RIGHT": f"steer +{STEER} (held)",
    "UP": f"gas {GAS} (held)",
    "DOWN": f"brake {BRAKE} (held)",
    "TAB": "save the run, new track",
    "SPACE": "new track, discard the run",
    "ESC": "quit (discards an unsaved run)",
}
RANDOM_SEEDS = (10**9, 2**31 - 1)  # seed: null draws the first seed here
EXPORT_MARKER = ".carbc-teach.json"  # marks a folder teach exported (and may rewrite)
_DRIVE_KEYS = (pygame.K_LEFT, pygame.K_RIGHT, pygame.K_UP, pygame.K_DOWN)


def course_seeds() -> set[int]:
    """The course leaderboard's seeds (``conf/protocol/leaderboard.yaml``): never driven here."""
    return {int(s) for s in OmegaConf.load(CONF_DIR / "protocol" / "leaderboard.yaml").seeds}


def make_teach_env(env_id: str = "CarRacing-v3", render_mode: str = "human", fps: int = 50, max_steps: int = 1000):
    """The gymnasium env a human drives: its window refreshes (and its step waits) at ``fps``."""
    import gymnasium as gym

    env = gym.make(env_id, render_mode=render_mode, max_episode_steps=max_steps)
    sim = env.unwrapped
    sim.metadata = {**sim.metadata, "render_fps": int(fps)}  # CarRacing's human render ticks at this rate
    return env


def _load_human_store(path: Path) -> DemoStore | None:
    """The existing human store at ``path``, or None if there is none yet."""
    if not path.exists():
        return None
    if not (path / MANIFEST).is_file():
        kind = "a file" if path.is_file() else "a folder without manifest.json"
        raise DemoDataError(
            f"{path} exists but is not a demonstration store ({kind}); choose another name= or move it away"
        )
    store = DemoStore.load(path)
    source = store.manifest.get("source")
    if source != "human":
        raise DemoDataError(
            f"{path} is a {source!r} store, not a human one; teach only appends to stores it made, choose another name="
        )
    lengths = store.manifest.get("episode_lengths", [])
    seeds = store.manifest.get("seeds", [])
    if sum(lengths) != len(store) or len(seeds) != len(lengths):
        raise DemoDataError(f"{path / MANIFEST}: episode_lengths / seeds do not match its frames; re-create the store")
    return store


def _check_export_folder(folder: Path) -> None:
    if folder.is_file():
        raise DemoDataError(f"export_folder={folder} is a file; give a new folder")
    if folder.is_dir() and any(folder.iterdir()) and not (folder / EXPORT_MARKER).is_file():
        raise DemoDataError(f"export_folder={folder} is not empty and was not written by teach; give a new folder")


class Teacher:
    """Records a human driving ``env`` (a gymnasium CarRacing env) into the store at ``store_path``.

    The store is checked (and its episodes loaded, to append to) before the env is
    reset, so a bad path raises :class:`DemoDataError` before any window opens.

    Args:
        env: a gymnasium env, normally ``render_mode="human"`` (:func:`make_teach_env`).
        store_path: the store directory; a human store there is appended to.
        export_folder: also rewrite the course folder format here after each save.
        max_steps: a run ends (and waits for TAB / SPACE) after this many steps.
        seed: the first track's seed; None draws a random one in ``RANDOM_SEEDS``.
    """

    def __init__(self, env, store_path, export_folder=None, max_steps: int = 1000, seed: int | None = None):
        self.env = env
        self.store_path = Path(store_path)
        self.export_folder = Path(export_folder) if export_folder else None
        self.max_steps = int(max_steps)
        self._course = course_seeds()
        if seed is not None and int(seed) in self._course:
            raise DemoDataError(f"seed={seed} is a course leaderboard seed; those are only for scoring, choose another")
        self.store = _load_human_store(self.store_path)
        if self.export_folder is not None:
            _check_export_folder(self.export_folder)
        manifest = self.store.manifest if self.store is not None else {}
        self.seeds: list[int] = [int(s) for s in manifest.get("seeds", [])]
        self.ends: list[str] = list(manifest.get("ends", ["unknown"] * len(self.seeds)))
        self._next_seed = int(seed) if seed is not None else random.SystemRandom().randrange(*RANDOM_SEEDS)
        self.held: set[int] = set()
        self.quit = False
        self.seed: int | None = None  # the current track's seed
        self.ended: str | None = None  # why the pending run ended by itself, if it did
        self._frames: list[np.ndarray] = []
        self._actions: list[np.ndarray] = []
        self._rewards: list[float] = []
        if not pygame.display.get_init():  # the event queue needs the video subsystem
            pygame.display.init()
        self.restart()

    # ------------------------------------------------------------------ input
    def handle(self, event) -> None:
        """Apply one pygame event: held drive keys, TAB / SPACE / ESC, window close."""
        if event.type == pygame.KEYDOWN:
            if event.key in _DRIVE_KEYS:
                self.held.add(event.key)
            elif event.key == pygame.K_ESCAPE:
                self.quit = True
            elif event.key == pygame.K_SPACE:
                self.restart()
            elif event.key == pygame.K_TAB:
                self.save_run()
        elif event.type == pygame.KEYUP:
            self.held.discard(event.key)
        elif event.type == pygame.QUIT:
            self.quit = True
        elif event.type == pygame.WINDOWFOCUSLOST:  # key releases would be lost: nothing stays held
            self.held.clear()

    def poll(self) -> None:
        """Handle every pending pygame event."""
        for event in pygame.event.get():
            self.handle(event)

    def action(self) -> np.ndarray:
        """``[steer, gas, brake]`` from the held keys."""
        steer = STEER * ((pygame.K_RIGHT in self.held) - (pygame.K_LEFT in self.held))
        gas = GAS if pygame.K_UP in self.held else 0.0
        brake = BRAKE if pygame.K_DOWN in self.held else 0.0
        return np.array([steer, gas, brake], dtype=np.float32)

    # ------------------------------------------------------------------ driving
    @property
    def steps(self) -> int:
        """Steps in the current (unsaved) run."""
        return len(self._actions)

    @property
    def episodes(self) -> int:
        """Episodes saved in the store."""
        return len(self.seeds)

    def step(self) -> bool:
        """Handle pending events, then one env step with the current action (unless the run ended).

        Returns False once the human asked to quit (ESC or closing the window).
        """
        self.poll()
        if self.quit:
            return False
        if self.ended is not None:
            return True
        action = self.action()
        frame = self._observation
        self._observation, reward, terminated, truncated, info = self.env.step(action)
        self._frames.append(np.asarray(frame, dtype=np.uint8))
        self._actions.append(action)
        self._rewards.append(float(reward))
        if terminated:
            self.ended = "lap_finished" if info.get("lap_finished") else "off_playfield"
        elif truncated:
            self.ended = "time_limit"
        elif self.steps >= self.max_steps:
            self.ended = "max_steps"
        if self.ended is not None:
            print(
                f"run ended ({self.ended}, {self.steps} steps, reward {sum(self._rewards):.1f}): "
                "TAB saves it, SPACE discards it",
                flush=True,
            )
        return True

    def restart(self) -> None:
        """A new track (the next seed); the current run, if unsaved, is discarded."""
        while self._next_seed in self._course:
            self._next_seed += 1
        self.seed = self._next_seed
        self._next_seed += 1
        self._observation, _ = self.env.reset(seed=self.seed)
        self._frames, self._actions, self._rewards = [], [], []
        self.ended = None

    def save_run(self) -> DemoStore | None:
        """Append the current run to the store as one episode (rewriting it atomically), then restart.

        Returns the written store, or None if the run has no steps yet.
        """
        if not self._actions:
            print("nothing to save yet: drive first", flush=True)
            return None
        index = self.episodes
        episode = episode_frames(np.stack(self._frames), np.stack(self._actions), np.asarray(self._rewards), index)
        old = []
        if self.store is not None:
            old = list(self.store.frames.split(self.store.manifest["episode_lengths"], 0))
        seeds, ends = [*self.seeds, int(self.seed)], [*self.ends, self.ended or "saved"]
        info = {"source": "human", "seeds": seeds, "ends": ends, "max_steps": self.max_steps, "controls": CONTROLS}
        store = DemoStore.write(self.store_path, [*old, episode], info=info, overwrite=True)
        self.store, self.seeds, self.ends = store, seeds, ends
        if self.export_folder is not None:
            self._export()
        print(
            f"saved episode {index} (seed {self.seed}, {len(episode)} steps, reward {sum(self._rewards):.1f}): "
            f"{store.path} holds {store.manifest['episodes']} episodes, {len(store)} frames",
            flush=True,
        )
        self.restart()
        return store

    def _export(self) -> None:
        """Rewrite ``export_folder`` with all the store's frames (staged, then swapped in)."""
        with atomic_directory(self.export_folder) as staging:
            write_folder(self.store.frames, staging)
            write_json(staging / EXPORT_MARKER, {"store": str(self.store_path.resolve())})

    def run(self, fps: int = 50) -> int:
        """Drive until ESC at ``fps`` steps per second; returns the number of episodes saved this session."""
        print("teach: " + ", ".join(f"{key} {what}" for key, what in CONTROLS.items()), flush=True)
        print(f"store {self.store_path} ({self.episodes} episodes so far); track seed {self.seed}", flush=True)
        start = self.episodes
        clock = pygame.time.Clock()
        while self.step():
            clock.tick(fps)
        if self._actions:
            print(f"quit: the unsaved run ({self.steps} steps) was discarded", flush=True)
        return self.episodes - start


@hydra.main(config_path="../conf", config_name="teach", version_base="1.3")
def main(cfg: DictConfig) -> None:
    env = make_teach_env(cfg.env.id, "human", fps=int(cfg.fps), max_steps=int(cfg.max_steps))
    try:
        teacher = Teacher(env, cfg.store, export_folder=cfg.export_folder, max_steps=int(cfg.max_steps), seed=cfg.seed)
        saved = teacher.run(fps=int(cfg.fps))
    except DemoDataError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except pygame.error as error:
        print(
            f"error: cannot open the driving window ({error}); run teach on a machine with a display", file=sys.stderr
        )
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted: the unsaved run was discarded", file=sys.stderr)
        sys.exit(130)
    finally:
        env.close()
    print(f"saved {saved} episodes this session; {teacher.store_path} holds {teacher.episodes}")


if __name__ == "__main__":
    main()
