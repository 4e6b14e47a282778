"""A driving session that records runs into a store, headless: no keyboard, no window, no pygame.

:class:`DrivingSession` drives a gymnasium CarRacing env run after run. Without a
driver a person drives every step (the keyboard: :class:`carbc.demos.keyboard.Teacher`)
and every step is recorded, into a ``source: human`` store; with a driver (a policy) the
policy drives, and only the takeover steps are recorded, labelled with the taker's
action, into a ``source: correction`` store (human-gated DAgger, Kelly et al. 2019). A
scripted takeover (:class:`carbc.sim.takeover.ExpertTakeover`) needs no person: HG-DAgger's
rollouts (:mod:`carbc.dagger`) run this class alone, in worker processes. Each takeover is
stored as one episode (steps from 0, so a frame stack starts afresh there), tagged in the
manifest with its track seed (``seeds``), the run step where it began (``starts``), the
run it corrected (``corrected_runs``) and who took over (``teachers``); ``runs`` lists
every saved run (seed, steps, takeover steps, reward, how it ended).

Every frame recorded is the one shown *before* the step, with the action taken in
it and the reward received for it (the store's convention, :mod:`carbc.demos.store`). A run
starts at ``env.reset(seed=s)``, so each saved episode is reproducible from its seed
and the run's actions. A run that ends by itself (lap finished, car off the playfield,
gymnasium's time limit or ``max_steps``) stays pending, the car frozen, until it is kept
or thrown away; with ``runs=N`` every run saves itself when it ends and the session stops after N.

Each save rewrites the whole store atomically (:func:`carbc.demos.store.append_episodes`),
so a crash loses at most the unsaved run. An existing store of the mode's source is
appended to, over as many sessions as you like; any other store there is an error.
``export_folder`` is rewritten atomically after each save, in the course format, with
all the store's frames.

Track seeds: ``seed`` first, then ``seed + 1``, ... per new track; ``seed: null`` draws
a random first seed in ``[10**9, 2**31)``, disjoint from every seed list carbc uses
and from the course leaderboard's seeds, which are never driven.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path

import numpy as np

from carbc.config.seeds import course_seeds, seed_range
from carbc.demos.course_format import write_folder
from carbc.demos.store import DemoDataError, DemoStore, append_episodes, episode_frames, load_own_store
from carbc.files import atomic_directory, write_json

__all__ = [
    "EXPORT_MARKER",
    "RANDOM_SEEDS",
    "DrivingSession",
    "make_teach_env",
    "takeover_spans",
]

RANDOM_SEEDS = (seed_range("teach").first, seed_range("teach").stop)  # seed: null draws the first seed here
EXPORT_MARKER = ".carbc-teach.json"  # marks a folder teach exported (and may rewrite)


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


class DrivingSession:
    """A driving session on ``env`` (a gymnasium CarRacing env) that saves runs into ``store_path``.

    Without ``driver`` (``mode=record``) a person drives and every step is recorded.
    With ``driver`` (``mode=correct``) the policy drives and a takeover is recorded:
    whenever ``takeover`` (e.g. :class:`~carbc.sim.takeover.ExpertTakeover`) returns an
    action, or, at the keyboard, while any arrow key is held.

    This class reads no input and draws nothing: no one holds a key (:meth:`takeover_keys`
    is None) and record mode has no driver; :class:`carbc.demos.keyboard.Teacher` adds the
    keyboard and the window's label.

    The store is checked (and its episodes loaded, to append to) before the env is
    reset, so a bad path raises :class:`DemoDataError` before any window opens.

    Args:
        env: a gymnasium env (:func:`make_teach_env`).
        store_path: the store directory, appended to; None keeps saved runs in ``saved`` only.
        export_folder: also rewrite the course folder format here after each save.
        max_steps: a run ends (and waits to be saved or discarded) after this many steps.
        seed: the first track's seed; None draws a random one in ``RANDOM_SEEDS``.
        driver: the policy that drives in correct mode (:func:`carbc.learning.policy.load_driver`).
        takeover: ``takeover(env.unwrapped) -> action or None``, instead of the keyboard.
        corrected_run: the run directory ``driver`` came from (the store's tag).
        runs: each run saves itself when it ends, and the session stops after this many.
        person: a scripted driver for record mode, ``person.act(env.unwrapped) -> action`` (e.g.
            :class:`~carbc.sim.person.SimulatedPerson`), instead of the keyboard.
    """

    keyboard = False  # whether each step first handles a person's input (poll)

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
        person=None,
    ):
        self.env = env
        self.person = person
        self.store_path = Path(store_path) if store_path is not None else None
        self.export_folder = Path(export_folder) if export_folder else None
        self.max_steps = int(max_steps)
        self.driver, self.takeover, self.corrected_run = driver, takeover, corrected_run
        self.runs = int(runs) if runs is not None else None
        self.source = "human" if driver is None else "correction"
        self.teacher = getattr(takeover, "who", "human")
        self._course = set(course_seeds())  # the course leaderboard's seeds: never driven here
        if seed is not None and int(seed) in self._course:
            raise DemoDataError(f"seed={seed} is a course leaderboard seed; those are only for scoring, choose another")
        self.store = load_own_store(self.store_path, self.source) if self.store_path is not None else None
        if self.export_folder is not None:
            _check_export_folder(self.export_folder)
        self._next_seed = int(seed) if seed is not None else random.SystemRandom().randrange(*RANDOM_SEEDS)
        self.quit = False
        self.saved: list[dict] = []  # this session's saved runs: their manifest lists (and episodes, without a store)
        self.seed: int | None = None  # the current track's seed
        self.ended: str | None = None  # why the pending run ended by itself, if it did
        self.driving = "you" if driver is None else "policy"  # who drove the last step
        self._open_input()
        self.restart()

    # ------------------------------------------------------------------ input (none here)
    def _open_input(self) -> None:
        """Get ready to read a person's input, before the first track (nothing to do without a keyboard)."""

    def poll(self) -> None:
        """Handle a person's pending input (none without a keyboard)."""

    def action(self) -> np.ndarray:
        """A person's ``[steer, gas, brake]``: the scripted ``person``'s, or the keyboard's
        (:class:`~carbc.demos.keyboard.Teacher`)."""
        if self.person is None:
            raise NotImplementedError(
                "a person drives in record mode: give person=, or use carbc.demos.keyboard.Teacher"
            )
        return self.person.act(self.env.unwrapped)

    def takeover_keys(self) -> np.ndarray | None:
        """A person's takeover action, or None: without a keyboard no one takes over."""
        return None

    def _show(self) -> None:
        """Tell the person who drove the step just shown (no one to tell without a window)."""

    def _pace(self, fps: int) -> Callable[[], object]:
        """What runs after each step to keep ``fps`` steps per second: nothing without a window."""
        return lambda: None

    def _store_info(self) -> dict:
        """What a save writes into the store's manifest besides its lists."""
        return {"max_steps": self.max_steps}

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
        """Handle pending input, then one env step (unless the run ended and waits).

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
        if self.person is not None:
            self.person.reset()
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
            store = append_episodes(self.store_path, self.source, episodes, lists, self._store_info())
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
        if self.store_path is not None:
            print(f"store {self.store_path} ({self.episodes} episodes so far); track seed {self.seed}", flush=True)
        pace = self._pace(fps)
        while self.step():
            pace()
        if self.executed:
            print(f"quit: the unsaved run ({self.steps} steps) was discarded", flush=True)
        return len(self.saved)
