"""``make teach`` / ``make correct`` (``python -m carbc.teach``): a person at the wheel.

Two modes, one session loop (:class:`Teacher`):

* ``mode=record`` (``make teach``): the human drives every step and every step is
  recorded, into a ``source: human`` store;
* ``mode=correct`` (``make correct RUN=<run dir>``, human-gated DAgger, Kelly et al.
  2019): the run's policy drives; while any arrow key is held the human drives, and
  only those takeover steps are recorded, labelled with the human's action, into a
  ``source: correction`` store. The policy's own steps are not stored: their labels
  would be the policy's own actions, which HG-DAgger never trains on, and the frames
  alone cost 27 KB a step. Each takeover is stored as one episode (steps from 0, so
  a frame stack starts afresh there), tagged in the manifest with its track seed
  (``seeds``), the run step where it began (``starts``), the run it corrected
  (``corrected_runs``) and who took over (``teachers``); ``runs`` lists every saved run
  (seed, steps, takeover steps, reward, how it ended). ``teacher=expert`` lets the
  scripted expert take over instead, outside the corridor of ``conf/gate/``
  (:class:`carbc.sim.takeover.ExpertTakeover`), at the very place the held keys are read.

CarRacing-v3 opens in gymnasium's own pygame window (``render_mode="human"``); in
``correct`` mode the window's title and its top-left corner say who is driving. Keys:

========  =====================================================
LEFT      steer -1 (held; LEFT + RIGHT together cancel to 0)
RIGHT     steer +1 (held)
UP        gas 0.5 (held)
DOWN      brake 0.8 (held)
TAB       save the current run, then start a new track
SPACE     new track; the current (unsaved) run is discarded
ESC       quit; an unsaved run is discarded
========  =====================================================

Every frame recorded is the one shown *before* the step, with the action taken in
it and the reward received for it (the store's convention, :mod:`carbc.demos.store`). A run
starts at ``env.reset(seed=s)``, so each saved episode is reproducible from its seed
and the run's actions. A run that ends by itself (lap finished, car off the playfield,
gymnasium's time limit or ``max_steps``) stays pending, the car frozen, until TAB
keeps it or SPACE throws it away -- the human decides what counts. With ``runs=N``
(scripted takeovers) every run saves itself when it ends and the session stops after N.

Each save rewrites the whole store atomically (:func:`carbc.demos.store.append_episodes`),
so a crash loses at most the unsaved run. An existing store of the mode's source is
appended to, over as many sessions as you like; any other store there is an error.
``export_folder`` is rewritten atomically after each save, in the course format, with
all the store's frames.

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

from carbc.config import CONF_DIR, user_errors
from carbc.demos.course_format import write_folder
from carbc.demos.store import DemoDataError, DemoStore, append_episodes, episode_frames, load_own_store
from carbc.files import atomic_directory, write_json
from carbc.learning.checkpoints import CheckpointError
from carbc.learning.policy import load_driver
from carbc.sim.takeover import ExpertTakeover

__all__ = [
    "BRAKE",
    "CONTROLS",
    "GAS",
    "STEER",
    "Teacher",
    "course_seeds",
    "main",
    "make_teach_env",
    "session",
    "takeover_spans",
]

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


def _check_export_folder(folder: Path) -> None:
    if folder.is_file():
        raise DemoDataError(f"export_folder={folder} is a file; give a new folder")
    if folder.is_dir() and any(folder.iterdir()) and not (folder / EXPORT_MARKER).is_file():
        raise DemoDataError(f"export_folder={folder} is not empty and was not written by teach; give a new folder")


def takeover_spans(steps: list[int]) -> list[tuple[int, int]]:
    """``(first, end)`` index ranges of the consecutive runs in ``steps`` (the recorded step numbers)."""
    spans, first = [], 0
    for i in range(1, len(steps) + 1):
        if i == len(steps) or steps[i] != steps[i - 1] + 1:
            spans.append((first, i))
            first = i
    return spans


class Teacher:
    """A driving session on ``env`` (a gymnasium CarRacing env) that saves runs into ``store_path``.

    Without ``driver`` (``mode=record``) the human drives and every step is recorded.
    With ``driver`` (``mode=correct``) the policy drives and a takeover is recorded:
    while any arrow key is held, or, with ``takeover`` (e.g.
    :class:`~carbc.sim.takeover.ExpertTakeover`), whenever it returns an action.

    The store is checked (and its episodes loaded, to append to) before the env is
    reset, so a bad path raises :class:`DemoDataError` before any window opens.

    Args:
        env: a gymnasium env, normally ``render_mode="human"`` (:func:`make_teach_env`).
        store_path: the store directory, appended to; None keeps saved runs in ``saved`` only.
        export_folder: also rewrite the course folder format here after each save.
        max_steps: a run ends (and waits for TAB / SPACE) after this many steps.
        seed: the first track's seed; None draws a random one in ``RANDOM_SEEDS``.
        driver: the policy that drives in correct mode (:func:`carbc.learning.policy.load_driver`).
        takeover: ``takeover(env.unwrapped) -> action or None``, instead of the keyboard.
        corrected_run: the run directory ``driver`` came from (the store's tag).
        runs: each run saves itself when it ends, and the session stops after this many.
    """

    def __init__(
        self,
        env,
        store_path,
        export_folder=None,
        max_steps: int = 1000,
        seed: int | None = None,
        driver=None,
        takeover=None,
        corrected_run: str | None = None,
        runs: int | None = None,
    ):
        self.env = env
        self.store_path = Path(store_path) if store_path is not None else None
        self.export_folder = Path(export_folder) if export_folder else None
        self.max_steps = int(max_steps)
        self.driver, self.takeover, self.corrected_run = driver, takeover, corrected_run
        self.runs = int(runs) if runs is not None else None
        self.source = "human" if driver is None else "correction"
        self.teacher = getattr(takeover, "who", "human")
        self._course = course_seeds()
        if seed is not None and int(seed) in self._course:
            raise DemoDataError(f"seed={seed} is a course leaderboard seed; those are only for scoring, choose another")
        self.store = load_own_store(self.store_path, self.source) if self.store_path is not None else None
        if self.export_folder is not None:
            _check_export_folder(self.export_folder)
        self._next_seed = int(seed) if seed is not None else random.SystemRandom().randrange(*RANDOM_SEEDS)
        self.held: set[int] = set()
        self.quit = False
        self.saved: list[dict] = []  # this session's saved runs: their manifest lists (and episodes, without a store)
        self.seed: int | None = None  # the current track's seed
        self.ended: str | None = None  # why the pending run ended by itself, if it did
        self.driving = "you" if driver is None else "policy"  # who drove the last step
        self._font = None  # the window label's font, made on first use
        # The keyboard is read whenever a person may press keys: a window, or a human teacher.
        self.keyboard = takeover is None or getattr(env, "render_mode", None) == "human"
        if self.keyboard and not pygame.display.get_init():  # the event queue needs the video subsystem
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

    def takeover_keys(self) -> np.ndarray | None:
        """The held keys' action while any arrow key is held (a person has the wheel), else None."""
        return self.action() if self.held else None

    # ------------------------------------------------------------------ driving
    @property
    def steps(self) -> int:
        """Steps driven in the current (unsaved) run."""
        return len(self.executed)

    @property
    def recorded(self) -> int:
        """Steps recorded in the current run (all of them in record mode, the takeovers in correct mode)."""
        return len(self._actions)

    @property
    def episodes(self) -> int:
        """Episodes saved in the store (correct mode: takeovers)."""
        return int(self.store.manifest["episodes"]) if self.store is not None else 0

    def decide(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``(executed action, label to record or None)`` for the frame about to be acted on."""
        if self.driver is None:
            action = self.action()
            return action, action
        proposed = self.driver.act(frame)  # every step: a frame stack or memory follows the episode
        # The keyboard: any held arrow key takes over; a scripted takeover decides for itself.
        label = self.takeover(self.env.unwrapped) if self.takeover is not None else self.takeover_keys()
        self.driving = "policy" if label is None else self.teacher if self.takeover is not None else "you"
        return (proposed if label is None else label), label

    def step(self) -> bool:
        """Handle pending events, then one env step (unless the run ended and waits).

        Returns False once the session is over: ESC, the window closed, or ``runs`` saved.
        """
        if self.keyboard:
            self.poll()
        if self.quit:
            return False
        if self.ended is not None:
            if self.runs is not None:  # scripted: the run saves itself
                self.save_run()
            return not self.quit
        frame = self._observation
        action, label = self.decide(frame)
        self._observation, reward, terminated, truncated, info = self.env.step(action)
        if label is not None:
            self._frames.append(np.asarray(frame, dtype=np.uint8))
            self._actions.append(np.asarray(label, dtype=np.float32))
            self._rewards.append(float(reward))
            self._recorded_steps.append(self.steps)
        self.executed.append(np.asarray(action, dtype=np.float32))
        self.reward += float(reward)
        if self.driver is not None:
            self._show()
        if terminated:
            self.ended = "lap_finished" if info.get("lap_finished") else "off_playfield"
        elif truncated:
            self.ended = "time_limit"
        elif self.steps >= self.max_steps:
            self.ended = "max_steps"
        if self.ended is not None and self.runs is None:
            print(
                f"run ended ({self.ended}, {self.steps} steps, reward {self.reward:.1f}): "
                "TAB saves it, SPACE discards it",
                flush=True,
            )
        return True

    def _show(self) -> None:
        """Tell the person who drove the step just shown: the window's title, and a label in its corner."""
        surface = pygame.display.get_surface() if pygame.display.get_init() else None
        if surface is None:
            return
        title = f"carbc correct: {self.driving} driving"
        if pygame.display.get_caption()[:1] != (title,):
            pygame.display.set_caption(title)
        if not pygame.font.get_init():
            return
        if self._font is None:
            self._font = pygame.font.Font(None, 28)
        colour = (255, 255, 255) if self.driving == "policy" else (255, 200, 0)
        label = self._font.render(f"{self.driving} driving", True, colour, (0, 0, 0))
        surface.blit(label, (8, 8))
        pygame.display.update(label.get_rect(topleft=(8, 8)))

    def restart(self) -> None:
        """A new track (the next seed); the current run, if unsaved, is discarded."""
        while self._next_seed in self._course:
            self._next_seed += 1
        self.seed = self._next_seed
        self._next_seed += 1
        self._observation, _ = self.env.reset(seed=self.seed)
        if self.driver is not None:
            self.driver.reset()
        if self.takeover is not None:
            self.takeover.reset()
        self._clear_run()

    def _clear_run(self) -> None:
        self._frames, self._actions, self._rewards, self._recorded_steps = [], [], [], []
        self.executed: list[np.ndarray] = []  # every action the car was given this run
        self.reward = 0.0
        self.ended = None

    # ------------------------------------------------------------------ saving
    def _run_episodes(self) -> tuple[list, dict[str, list]]:
        """The current run as store episodes, with their manifest lists."""
        end = self.ended or "saved"
        if self.driver is None:
            episode = episode_frames(np.stack(self._frames), np.stack(self._actions), np.asarray(self._rewards), 0)
            return [episode], {"seeds": [int(self.seed)], "ends": [end]}
        spans = takeover_spans(self._recorded_steps)
        episodes = [
            episode_frames(np.stack(self._frames[a:b]), np.stack(self._actions[a:b]), np.asarray(self._rewards[a:b]), 0)
            for a, b in spans
        ]
        run = {
            "seed": int(self.seed),
            "steps": self.steps,
            "takeover_steps": self.recorded,
            "takeovers": len(spans),
            "reward": self.reward,
            "ended": end,
            "teacher": self.teacher,
            "corrected_run": self.corrected_run,
        }
        lists = {
            "seeds": [int(self.seed)] * len(spans),
            "starts": [self._recorded_steps[a] for a, _ in spans],  # the run step of each takeover's first frame
            "teachers": [self.teacher] * len(spans),
            "corrected_runs": [self.corrected_run] * len(spans),
            "runs": [run],
        }
        return episodes, lists

    def save_run(self) -> DemoStore | None:
        """Append the current run to the store (rewriting it atomically), then restart.

        Returns the written store, or None if there was nothing to write.
        """
        if not self.executed:
            print("nothing to save yet: drive first", flush=True)
            return None
        episodes, lists = self._run_episodes()
        # Without a store the caller takes the episodes from ``saved``; with one, only their tags stay in RAM.
        self.saved.append({"episodes": episodes if self.store_path is None else [], "lists": lists})
        store = None
        if self.store_path is not None and (episodes or self.store is not None):
            info = {"max_steps": self.max_steps, "controls": CONTROLS}
            store = append_episodes(self.store_path, self.source, episodes, lists, info)
            self.store = store
            if self.export_folder is not None:
                self._export()
        frames = sum(len(e) for e in episodes)
        where = f": {store.path} holds {store.manifest['episodes']} episodes, {len(store)} frames" if store else ""
        what = f"{len(episodes)} takeovers, {frames} steps" if self.driver is not None else f"{frames} steps"
        print(
            f"saved the run on seed {self.seed} ({what}, reward {self.reward:.1f}){where}",
            flush=True,
        )
        if self.runs is not None and len(self.saved) >= self.runs:
            self.quit = True
            self._clear_run()
        else:
            self.restart()
        return store

    def _export(self) -> None:
        """Rewrite ``export_folder`` with all the store's frames (staged, then swapped in)."""
        with atomic_directory(self.export_folder) as staging:
            write_folder(self.store.frames, staging)
            write_json(staging / EXPORT_MARKER, {"store": str(self.store_path.resolve())})

    def run(self, fps: int = 50) -> int:
        """Drive until the session ends (at ``fps`` steps per second in a window); returns the runs saved."""
        if self.keyboard:
            print("teach: " + ", ".join(f"{key} {what}" for key, what in CONTROLS.items()), flush=True)
        if self.store_path is not None:
            print(f"store {self.store_path} ({self.episodes} episodes so far); track seed {self.seed}", flush=True)
        clock = pygame.time.Clock()
        window = getattr(self.env, "render_mode", None) == "human"
        while self.step():
            if window:
                clock.tick(fps)
        if self.executed:
            print(f"quit: the unsaved run ({self.steps} steps) was discarded", flush=True)
        return len(self.saved)


@hydra.main(config_path="../conf", config_name="teach", version_base="1.3")
def main(cfg: DictConfig) -> None:
    with user_errors(DemoDataError, CheckpointError, ValueError):
        teacher = session(cfg)
    try:
        saved = teacher.run(fps=int(cfg.fps))
    except DemoDataError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("interrupted: the unsaved run was discarded", file=sys.stderr)
        sys.exit(130)
    finally:
        teacher.env.close()
    print(f"saved {saved} runs this session; {teacher.store_path} holds {teacher.episodes} episodes")


def session(cfg: DictConfig) -> Teacher:
    """The :class:`Teacher` a teach config describes (its window opened, its store checked)."""
    if cfg.mode not in ("record", "correct"):
        raise ValueError(
            f"mode={cfg.mode!r} is not one of record (you drive), correct (a policy drives, you take over)"
        )
    if cfg.mode == "record" and (cfg.run_dir or cfg.teacher != "human"):
        raise ValueError("run_dir= and teacher= are for mode=correct (a policy drives); add mode=correct")
    driver = takeover = None
    if cfg.mode == "correct":
        if not cfg.run_dir:
            raise ValueError("mode=correct needs run_dir=<a training run directory> (make correct RUN=...)")
        driver = load_driver(cfg.run_dir)
        if cfg.teacher == "expert":
            takeover = ExpertTakeover(OmegaConf.to_container(cfg.expert), OmegaConf.to_container(cfg.gate))
        elif cfg.teacher != "human":
            raise ValueError(f"teacher={cfg.teacher!r} is not one of human (the arrow keys), expert (scripted)")
    if not cfg.window and takeover is None:
        raise ValueError("window=false needs teacher=expert (mode=correct): a person drives in the window")
    name = cfg.name or ("human" if cfg.mode == "record" else "corrections")
    store = cfg.store or Path(cfg.paths.demos_dir) / name
    try:
        env = make_teach_env(
            cfg.env.id, "human" if cfg.window else None, fps=int(cfg.fps), max_steps=int(cfg.max_steps)
        )
    except pygame.error as error:
        raise ValueError(f"cannot open the driving window ({error}); run teach on a machine with a display") from None
    try:
        return Teacher(
            env,
            store,
            export_folder=cfg.export_folder,
            max_steps=int(cfg.max_steps),
            seed=cfg.seed,
            driver=driver,
            takeover=takeover,
            corrected_run=str(Path(cfg.run_dir).resolve()) if cfg.run_dir else None,
            runs=cfg.runs,
        )
    except BaseException:
        env.close()
        raise


if __name__ == "__main__":
    main()
