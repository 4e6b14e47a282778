"""``make teach`` / ``make correct`` (``python -m carbc.teach``): a person at the wheel.

Two modes, one session loop (:class:`~carbc.demos.keyboard.Teacher`):

* ``mode=record`` (``make teach``): the human drives every step and every step is
  recorded, into a ``source: human`` store;
* ``mode=correct`` (``make correct RUN=<run dir>``, human-gated DAgger, Kelly et al.
  2019): the run's policy drives; while any arrow key is held the human drives, and
  only those takeover steps are recorded, labelled with the human's action, into a
  ``source: correction`` store. The policy's own steps are not stored: their labels
  would be the policy's own actions, which HG-DAgger never trains on, and the frames
  alone cost 27 KB a step. Each takeover is stored as one episode, tagged in the
  manifest with its seed, start, run and teacher (:mod:`carbc.demos.session`). ``teacher=expert`` lets the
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

The session (recording, takeovers, the store, track seeds) is
:class:`carbc.demos.session.DrivingSession`, headless; the keyboard and the window's label
are :class:`carbc.demos.keyboard.Teacher`'s. A run that ends by itself stays pending, the
car frozen, until TAB keeps it or SPACE throws it away -- the human decides what counts.
With ``runs=N`` (scripted takeovers) every run saves itself when it ends and the session
stops after N.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import pygame
from omegaconf import DictConfig, OmegaConf

from carbc.config import user_errors
from carbc.config.schema import validate_command
from carbc.demos.keyboard import Teacher
from carbc.demos.session import DrivingSession, make_teach_env
from carbc.demos.store import DemoDataError
from carbc.learning.checkpoints import CheckpointError
from carbc.learning.policy import load_driver
from carbc.sim.person import SimulatedPerson
from carbc.sim.takeover import ExpertTakeover

__all__ = ["main", "session"]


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
    validate_command("teach", cfg)  # mode, teacher, window, seed, ...: one sentence before any window opens
    driver = takeover = person = None
    if cfg.teacher == "person":  # a simulated person drives every step (mode=record)
        person = SimulatedPerson(OmegaConf.to_container(cfg.expert, resolve=True))
    if cfg.mode == "correct":
        driver = load_driver(cfg.run_dir)
        if cfg.teacher == "expert":
            takeover = ExpertTakeover(OmegaConf.to_container(cfg.expert), OmegaConf.to_container(cfg.gate))
    default_name = "corrections" if cfg.mode == "correct" else "person" if cfg.teacher == "person" else "human"
    name = cfg.name or default_name
    store = cfg.store or Path(cfg.paths.demos_dir) / name
    try:
        env = make_teach_env(
            cfg.env.id, "human" if cfg.window else None, fps=int(cfg.fps), max_steps=int(cfg.max_steps)
        )
    except pygame.error as error:
        raise ValueError(f"cannot open the driving window ({error}); run teach on a machine with a display") from None
    session_class = DrivingSession if person is not None else Teacher  # no keyboard for a simulated person
    try:
        return session_class(
            env,
            store,
            export_folder=cfg.export_folder,
            max_steps=int(cfg.max_steps),
            seed=cfg.seed,
            driver=driver,
            takeover=takeover,
            corrected_run=str(Path(cfg.run_dir).resolve()) if cfg.run_dir else None,
            runs=cfg.runs,
            **({"person": person} if person is not None else {}),
        )
    except BaseException:
        env.close()
        raise


if __name__ == "__main__":
    main()
