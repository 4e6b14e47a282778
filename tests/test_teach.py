"""Human teaching, headless: real CarRacing-v3 in render_mode="human" under SDL's dummy
video driver, real pygame key events posted to the queue, and the store checked
against a plain gymnasium replay of the same seeds and actions."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pygame
import pytest
import torch

from carbc.config.seeds import course_seeds
from carbc.demos.course_format import read_folder
from carbc.demos.keyboard import Teacher
from carbc.demos.session import EXPORT_MARKER, make_teach_env
from carbc.demos.store import DemoDataError, DemoStore, episode_frames

SEED = 700000  # test seeds are 700000+, disjoint from the course and every carbc seed list
UP, DOWN, LEFT, RIGHT = pygame.K_UP, pygame.K_DOWN, pygame.K_LEFT, pygame.K_RIGHT


HEADLESS = {"SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}


@pytest.fixture
def env(monkeypatch):
    # SDL reads these when pygame initialises its display (at the env's first reset), not at
    # import: no window appears, and the event queue works as it does with a real one.
    for name, value in HEADLESS.items():
        monkeypatch.setenv(name, value)
    env = make_teach_env(render_mode="human", fps=1000)  # the human window, drawn by SDL's dummy driver
    yield env
    env.close()


def post(kind, *keys):
    for key in keys:
        pygame.event.post(pygame.event.Event(kind, key=key))


def press(*keys):
    post(pygame.KEYDOWN, *keys)


def release(*keys):
    post(pygame.KEYUP, *keys)


def drive(teacher: Teacher, steps: int) -> None:
    for _ in range(steps):
        assert teacher.step()


def replay(seed: int, actions) -> tuple[np.ndarray, np.ndarray]:
    """Frames shown before each action, and rewards, from plain gymnasium."""
    env = gym.make("CarRacing-v3")
    observation, _ = env.reset(seed=seed)
    frames, rewards = [], []
    for action in np.asarray(actions):
        frames.append(observation)
        observation, reward, *_ = env.step(action)
        rewards.append(reward)
    env.close()
    return np.stack(frames), np.asarray(rewards, dtype=np.float32)


def assert_replays(episode, seed: int) -> None:
    frames, rewards = replay(seed, episode["action"].numpy())
    assert np.array_equal(episode["pixels"].numpy(), frames)
    assert np.allclose(episode["reward"].numpy()[:, 0], rewards)


def test_held_keys_make_the_recorded_actions_and_tab_saves_the_replayable_run(env, tmp_path):
    teacher = Teacher(env, tmp_path / "human", seed=SEED)
    assert teacher.seed == SEED and teacher.episodes == 0 and not (tmp_path / "human").exists()
    script = [  # (events before the step, the action expected in it)
        ([(pygame.KEYDOWN, UP)], [0, 0.5, 0]),
        ([], [0, 0.5, 0]),
        ([(pygame.KEYDOWN, LEFT)], [-1, 0.5, 0]),
        ([(pygame.KEYUP, UP)], [-1, 0, 0]),
        ([(pygame.KEYUP, LEFT), (pygame.KEYDOWN, DOWN)], [0, 0, 0.8]),
        ([(pygame.KEYUP, DOWN), (pygame.KEYDOWN, LEFT), (pygame.KEYDOWN, RIGHT)], [0, 0, 0]),
        ([(pygame.KEYDOWN, UP)], [0, 0.5, 0]),
        ([(pygame.KEYUP, LEFT)], [1, 0.5, 0]),
        ([(pygame.KEYDOWN, DOWN)], [1, 0.5, 0.8]),
        ([(pygame.KEYUP, RIGHT), (pygame.KEYUP, DOWN), (pygame.KEYUP, UP)], [0, 0, 0]),
    ]
    for events, expected in script:
        for kind, key in events:
            post(kind, key)
        assert teacher.step()
        assert teacher.action().tolist() == pytest.approx(expected)
    assert teacher.steps == len(script)

    press(pygame.K_TAB)
    teacher.poll()
    store = DemoStore.load(tmp_path / "human", verify=True)
    assert teacher.episodes == 1 and teacher.steps == 0 and teacher.seed == SEED + 1  # saved, new track
    assert store.manifest["source"] == "human" and store.manifest["seeds"] == [SEED]
    assert store.manifest["ends"] == ["saved"] and store.manifest["controls"]["UP"].startswith("gas 0.5")
    episode = store.episode(0)
    assert np.allclose(episode["action"].numpy(), [a for _, a in script])  # step by step
    assert episode["step"].tolist() == list(range(len(script))) and episode["done"][:, 0].tolist() == [False] * 9 + [
        True
    ]
    assert_replays(episode, SEED)

    # a second TAB after more driving adds a second episode; the first is unchanged
    first = episode.clone()
    press(UP)
    drive(teacher, 6)
    press(pygame.K_TAB)
    teacher.poll()
    store = DemoStore.load(tmp_path / "human", verify=True)
    assert store.manifest["episodes"] == 2 and store.manifest["episode_lengths"] == [10, 6]
    assert store.manifest["seeds"] == [SEED, SEED + 1]
    assert (store.episode(0) == first).all()
    assert store.episode(1)["episode"].tolist() == [1] * 6
    assert store.episode(1)["action"].tolist() == [[0, 0.5, 0]] * 6
    assert_replays(store.episode(1), SEED + 1)


def test_space_discards_and_escape_quits(env, tmp_path):
    teacher = Teacher(env, tmp_path / "human", seed=SEED + 10)
    press(UP)
    drive(teacher, 4)
    press(pygame.K_SPACE)
    teacher.poll()
    assert teacher.steps == 0 and teacher.seed == SEED + 11 and pygame.K_UP in teacher.held  # keys stay held
    press(pygame.K_TAB)  # nothing driven yet on this track: nothing saved
    teacher.poll()
    assert not (tmp_path / "human").exists()
    drive(teacher, 2)
    press(pygame.K_ESCAPE)
    assert teacher.step() is False
    assert teacher.steps == 2 and not (tmp_path / "human").exists()


def test_a_run_that_ends_waits_for_tab(env, tmp_path):
    teacher = Teacher(env, tmp_path / "human", max_steps=5, seed=SEED + 20)
    press(UP)
    drive(teacher, 8)  # steps 6..8 do nothing: the run ended at 5 and waits
    assert teacher.steps == 5 and teacher.ended == "max_steps"
    press(pygame.K_TAB)
    teacher.poll()
    store = DemoStore.load(tmp_path / "human")
    assert len(store) == 5 and store.manifest["ends"] == ["max_steps"] and teacher.ended is None
    assert_replays(store.episode(0), SEED + 20)


def test_a_later_session_appends_and_exports_the_course_format(env, tmp_path):
    path, course = tmp_path / "human", tmp_path / "course"
    teacher = Teacher(env, path, export_folder=course, seed=SEED + 30)
    for steps in (3, 4):
        press(UP)
        drive(teacher, steps)
        press(pygame.K_TAB)
        teacher.poll()
    before = DemoStore.load(path).frames.clone()
    assert len(list(course.glob("observation_*.npy"))) == 7 and (course / EXPORT_MARKER).is_file()

    again = Teacher(env, path, export_folder=course, seed=SEED + 40)  # a new session on the same store
    assert again.episodes == 2
    press(LEFT)
    drive(again, 5)
    press(pygame.K_TAB)
    again.poll()
    store = DemoStore.load(path, verify=True)
    assert store.manifest["episodes"] == 3 and store.manifest["seeds"] == [SEED + 30, SEED + 31, SEED + 40]
    assert (store.frames[:7] == before).all()
    assert store.episode(2)["action"].tolist() == [[-1, 0, 0]] * 5  # a new session holds no keys
    exported = read_folder(course)
    assert len(exported) == 12 and len(list(course.glob("action_*.npy"))) == 12
    assert torch.equal(exported["pixels"], store.frames["pixels"])
    assert torch.equal(exported["action"], store.frames["action"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left behind


def test_run_loop_saves_on_tab_and_stops_when_the_window_closes(env, tmp_path):
    teacher = Teacher(env, tmp_path / "human", seed=SEED + 50)
    press(UP)
    pygame.time.set_timer(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_TAB), 300, loops=1)
    pygame.time.set_timer(pygame.QUIT, 500, loops=1)
    assert teacher.run(fps=50) == 1
    store = DemoStore.load(tmp_path / "human")
    assert store.manifest["episodes"] == 1 and len(store) > 0
    assert torch.all(store.frames["action"][:, 1] == 0.5)
    assert_replays(store.episode(0), SEED + 50)


def test_refuses_what_it_must_not_overwrite(env, tmp_path):
    expert = tmp_path / "expert"
    pixels = np.zeros((2, 96, 96, 3), dtype=np.uint8)
    DemoStore.write(expert, [episode_frames(pixels, np.zeros((2, 3)), np.zeros(2), 0)], info={"source": "expert"})
    with pytest.raises(DemoDataError, match="not a 'human' one"):
        Teacher(env, expert)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DemoDataError, match="not written by teach"):
        Teacher(env, tmp_path / "human", export_folder=foreign)
    with pytest.raises(DemoDataError, match="course leaderboard seed"):
        Teacher(env, tmp_path / "human", seed=min(course_seeds()))
    assert not (tmp_path / "human").exists()


def test_command_refuses_a_folder_that_is_not_a_store(tmp_path):
    demos = tmp_path / "experiments" / "demos"
    (demos / "mine").mkdir(parents=True)
    (demos / "mine" / "data.txt").write_text("not a store")
    run = subprocess.run(
        [sys.executable, "-m", "carbc.teach", "name=mine", f"paths.root_dir={tmp_path}", "seed=700060"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **HEADLESS},
    )
    assert run.returncode == 2
    errors = [line for line in run.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "is not a demonstration store" in errors[0] and "Traceback" not in run.stderr
    assert sorted(p.name for p in demos.iterdir()) == ["mine"]
    assert [p.name for p in (demos / "mine").iterdir()] == ["data.txt"]
