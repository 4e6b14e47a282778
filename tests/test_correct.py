"""Human corrections (HG-DAgger), headless: a tiny trained policy drives the real CarRacing-v3,
held arrow keys (real pygame events) or the scripted expert's corridor take over, and the
correction store is checked against a plain gymnasium replay of the whole run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pygame
import pytest
import torch

from carbc.config import compose_config
from carbc.dagger import run_dagger
from carbc.demos.keyboard import Teacher
from carbc.demos.session import make_teach_env, takeover_spans
from carbc.demos.store import DemoDataError, DemoStore, episode_frames
from carbc.learning.checkpoints import CHECKPOINT, CheckpointError
from carbc.learning.policy import load_driver
from carbc.sim.expert import REAR_AXLE, ScriptedExpert
from carbc.sim.takeover import ExpertTakeover, Gate
from carbc.teach import session
from tests.conftest import VALIDATION_SEED
from tests.test_teach import HEADLESS, press, release, replay
from tests.tiny import TINY, train_tiny

SEED = 700400  # test seeds: 700000+, disjoint from the course and every carbc seed list
UP, DOWN, LEFT = pygame.K_UP, pygame.K_DOWN, pygame.K_LEFT
NARROW = {"enter": 0.3, "leave": 0.2, "heading": 0.6, "min_steps": 3}  # a corridor a tiny policy leaves at once


@pytest.fixture(scope="module")
def learner_run(store_path, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("learner")
    train_tiny(store_path, run)
    return run


@pytest.fixture
def window(monkeypatch):
    for name, value in HEADLESS.items():
        monkeypatch.setenv(name, value)
    env = make_teach_env(render_mode="human", fps=1000)
    yield env
    env.close()


def test_takeover_spans_split_the_recorded_steps_where_they_jump():
    assert takeover_spans([]) == []
    assert takeover_spans([4]) == [(0, 1)]
    assert takeover_spans([5, 6, 7, 15, 16, 30]) == [(0, 3), (3, 5), (5, 6)]


def test_held_keys_take_over_released_keys_hand_back_and_the_store_replays(window, learner_run, tmp_path):
    store_path = tmp_path / "corrections"
    teacher = Teacher(
        window, store_path, seed=SEED, driver=load_driver(learner_run), corrected_run=str(learner_run), max_steps=100
    )
    assert teacher.source == "correction" and not store_path.exists()
    # (events before the step, who drives it, the human's label or None)
    script = (
        [([], "policy", None)] * 5
        + [([(pygame.KEYDOWN, LEFT), (pygame.KEYDOWN, UP)], "you", [-1, 0.5, 0])]
        + [([], "you", [-1, 0.5, 0])] * 4
        + [([(pygame.KEYUP, LEFT), (pygame.KEYUP, UP)], "policy", None)] * 1
        + [([], "policy", None)] * 4
        + [([(pygame.KEYDOWN, DOWN)], "you", [0, 0, 0.8])]
        + [([], "you", [0, 0, 0.8])] * 2
        + [([(pygame.KEYUP, DOWN)], "policy", None)]
        + [([], "policy", None)]
    )
    for events, who, label in script:
        for kind, key in events:
            pygame.event.post(pygame.event.Event(kind, key=key))
        assert teacher.step()
        assert teacher.driving == who
        assert pygame.display.get_caption()[0] == f"carbc correct: {who} driving"
        if label is not None:
            assert teacher.executed[-1].tolist() == pytest.approx(label)
    executed = np.stack(teacher.executed)
    assert teacher.steps == len(script) and teacher.recorded == 8

    press(pygame.K_TAB)
    teacher.poll()
    store = DemoStore.load(store_path, verify=True)
    manifest = store.manifest
    assert manifest["source"] == "correction" and manifest["episode_lengths"] == [5, 3]
    assert manifest["starts"] == [5, 15] and manifest["seeds"] == [SEED, SEED]
    assert manifest["teachers"] == ["human", "human"] and manifest["corrected_runs"] == [str(learner_run)] * 2
    assert manifest["runs"][0] | {"reward": 0} == {
        "seed": SEED,
        "steps": len(script),
        "takeover_steps": 8,
        "takeovers": 2,
        "reward": 0,
        "ended": "saved",
        "teacher": "human",
        "corrected_run": str(learner_run),
    }
    assert np.allclose(store.episode(0)["action"].numpy(), [[-1, 0.5, 0]] * 5)  # the held keys, step by step
    assert np.allclose(store.episode(1)["action"].numpy(), [[0, 0, 0.8]] * 3)
    assert store.episode(1)["step"].tolist() == [0, 1, 2] and store.episode(1)["done"][:, 0].tolist() == [0, 0, 1]

    # The policy's steps are the driver's own actions, and the saved frames are the run's.
    frames, rewards = replay(SEED, executed)
    driver = load_driver(learner_run)
    policy_steps = [t for t, (_, who, _) in enumerate(script) if who == "policy"]
    proposed = np.stack([driver.act(frame) for frame in frames])
    assert np.allclose(executed[policy_steps], proposed[policy_steps], atol=1e-6)
    for episode, start in zip((store.episode(0), store.episode(1)), manifest["starts"], strict=True):
        span = slice(start, start + len(episode))
        assert np.array_equal(episode["pixels"].numpy(), frames[span])
        assert np.allclose(episode["reward"].numpy()[:, 0], rewards[span])
    assert teacher.steps == 0 and teacher.seed == SEED + 1  # saved: a new track
    assert teacher.saved[0]["episodes"] == [] and teacher.saved[0]["lists"]["starts"] == [5, 15]  # frames: on disk only


def test_a_run_without_takeovers_writes_nothing_and_space_discards(window, learner_run, tmp_path):
    teacher = Teacher(window, tmp_path / "corrections", seed=SEED + 10, driver=load_driver(learner_run))
    for _ in range(3):
        assert teacher.step()
    press(pygame.K_TAB)  # nothing taken over: no store yet
    teacher.poll()
    assert not (tmp_path / "corrections").exists() and teacher.seed == SEED + 11
    press(UP)
    for _ in range(2):
        assert teacher.step()
    release(UP)
    press(pygame.K_SPACE)
    teacher.poll()
    assert teacher.steps == 0 and not (tmp_path / "corrections").exists()


@pytest.mark.slow
def test_the_gate_measures_the_distance_to_the_line_and_takes_over_outside_the_corridor(expert_cfg):
    env = gym.make("CarRacing-v3")
    env.reset(seed=VALIDATION_SEED)
    expert = ScriptedExpert(expert_cfg)
    for _ in range(300):  # the offset is the rear axle's distance to the line's polyline, found by brute force here
        action = expert.act(env.unwrapped)
        hull = env.unwrapped.car.hull
        forward = np.array([-np.sin(hull.angle), np.cos(hull.angle)])
        axle = np.array(hull.position) - REAR_AXLE * forward
        start, end = expert._points, np.roll(expert._points, -1, axis=0)
        along = np.clip(np.einsum("ij,ij->i", axle - start, end - start) / ((end - start) ** 2).sum(1), 0, 1)
        nearest = np.linalg.norm(axle - (start + along[:, None] * (end - start)), axis=1).min()
        assert abs(expert.offset) == pytest.approx(nearest, abs=1e-6)
        assert 0 <= expert.heading_error < 0.8
        env.step(action)

    pull = np.array([-0.6, 0.3, 0.0], dtype=np.float32)  # the learner: a hard left pull, into the grass
    alone = reward_alone = 0
    env.reset(seed=VALIDATION_SEED)
    for _ in range(600):
        _, reward, *_ = env.step(pull)
        reward_alone += reward
        alone += all(len(w.tiles) == 0 for w in env.unwrapped.car.wheels)

    env.reset(seed=VALIDATION_SEED)
    gate = Gate(enter=1.5, leave=0.75, heading=0.6, min_steps=10)
    takeover = ExpertTakeover(expert_cfg, gate)
    spans, active_since, grass, reward_helped = [], None, 0, 0
    for t in range(600):
        label = takeover(env.unwrapped)
        if label is not None and active_since is None:  # it took the wheel: the car was outside
            active_since = t
            assert abs(takeover.expert.offset) > gate.enter or takeover.expert.heading_error > gate.heading
        if label is None and active_since is not None:  # it handed back: inside again, after min_steps
            spans.append(t - active_since)
            active_since = None
            assert abs(takeover.expert.offset) < gate.leave
        _, reward, terminated, _, _ = env.step(label if label is not None else pull)
        reward_helped += reward
        grass += all(len(w.tiles) == 0 for w in env.unwrapped.car.wheels)
        assert not terminated
    env.close()
    assert len(spans) >= 3 and min(spans) >= gate.min_steps
    assert takeover.takeovers >= len(spans) and takeover.steps >= sum(spans)
    assert grass < 0.75 * alone and reward_helped > reward_alone + 200  # the takeovers bring the car back
    with pytest.raises(ValueError, match="gate\\.leave"):
        Gate.from_mapping({"enter": 1.0, "leave": 2.0})
    with pytest.raises(ValueError, match="unknown gate option"):
        Gate.from_mapping({"width": 2.0})


def _correct(learner_run: Path, root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "carbc.teach",
            "mode=correct",
            f"run_dir={learner_run}",
            f"paths.root_dir={root}",
            *args,
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **HEADLESS},
    )


def test_scripted_takeovers_from_the_command_append_to_one_store(learner_run, tmp_path):
    gate = [f"gate.{k}={v}" for k, v in NARROW.items()]
    first = _correct(
        learner_run, tmp_path, "teacher=expert", "window=false", "runs=1", "max_steps=60", "seed=700500", *gate
    )
    assert first.returncode == 0, first.stderr
    path = tmp_path / "experiments" / "demos" / "corrections"
    store = DemoStore.load(path, verify=True)
    before = store.frames.clone()
    runs = store.manifest["runs"]
    assert len(runs) == 1 and runs[0]["seed"] == 700500 and runs[0]["teacher"] == "expert"
    assert runs[0]["takeover_steps"] == len(store) > 0 and set(store.manifest["teachers"]) == {"expert"}

    second = _correct(
        learner_run, tmp_path, "teacher=expert", "window=false", "runs=1", "max_steps=60", "seed=700501", *gate
    )
    assert second.returncode == 0, second.stderr
    store = DemoStore.load(path, verify=True)
    assert [r["seed"] for r in store.manifest["runs"]] == [700500, 700501]
    assert store.manifest["episodes"] == len(store.manifest["starts"]) == len(store.manifest["seeds"])
    assert (store.frames[: len(before)] == before).all()  # the first session's takeovers are kept as they were
    assert len(store) == sum(r["takeover_steps"] for r in store.manifest["runs"])


def test_the_command_refuses_bad_input_with_one_line(learner_run, tmp_path):
    """The command line's one ``error:`` line and exit 2 (the other bad inputs: the next test, in-process)."""
    run = _correct(learner_run, tmp_path, "seed=700600", "teacher=robot")
    errors = [line for line in run.stderr.splitlines() if line.startswith("error:")]
    assert run.returncode == 2 and len(errors) == 1 and "teacher='robot'" in errors[0], run.stderr[-2000:]
    assert "Traceback" not in run.stderr
    human = tmp_path / "experiments" / "demos" / "mine"
    pixels = np.zeros((2, 96, 96, 3), dtype=np.uint8)
    DemoStore.write(human, [episode_frames(pixels, np.zeros((2, 3)), np.zeros(2), 0)], info={"source": "human"})
    run = _correct(learner_run, tmp_path, "name=mine", "teacher=expert", "window=false", "runs=1", "seed=700601")
    assert run.returncode == 2 and "not a 'correction' one" in run.stderr
    assert DemoStore.load(human).manifest["source"] == "human"  # untouched
    with pytest.raises(DemoDataError, match="not a 'correction' one"):
        Teacher(gym.make("CarRacing-v3"), human, driver=load_driver(learner_run), takeover=ExpertTakeover())


@pytest.mark.parametrize(
    "args, message",
    [
        (("run_dir=null",), "needs run_dir"),
        (("run_dir={root}/nowhere",), "nowhere"),
        (("window=false",), "window=false needs a scripted teacher"),
        (("teacher=expert", "gate.leave=9"), "gate.leave"),
        (("mode=record",), "add mode=correct"),
    ],
)
def test_bad_input_is_one_sentence_before_any_window_opens(learner_run, tmp_path, args, message):
    overrides = ["mode=correct", f"run_dir={learner_run}", f"paths.root_dir={tmp_path}", "seed=700600"]
    cfg = compose_config("teach", [*overrides, *(a.format(root=tmp_path) for a in args)])
    with pytest.raises((ValueError, CheckpointError)) as caught:
        session(cfg)
    assert message in str(caught.value) and "\n" not in str(caught.value)
    assert not (tmp_path / "experiments").exists()  # nothing written


@pytest.mark.slow
def test_hg_dagger_rounds_label_only_takeovers_and_fine_tune_on_them(store_path, learner_run, tmp_path):
    overrides = [
        *TINY,
        f"data.store={store_path}",
        f"paths.root_dir='{tmp_path}'",
        "dagger.labels=takeover",
        "dagger.rounds=1",
        "dagger.episodes=2",
        "dagger.max_steps=40",
        "dagger.steps_per_round=4",
        "dagger.final=best",
        *(f"gate.{k}={v}" for k, v in NARROW.items()),
    ]
    done = subprocess.run(
        [sys.executable, "-m", "carbc.dagger", *overrides], check=False, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    (run_dir,) = (tmp_path / "experiments" / "dagger").iterdir()
    record = json.loads((run_dir / "dagger.json").read_text())
    assert f"round 1  labelled {record['rounds'][1]['labelled_frames']}  " in done.stdout
    assert record["labels"] == "takeover" and record["betas"] is None
    best = max(record["rounds"], key=lambda r: r["score"])["round"]  # dagger.final=best: the run keeps that round
    assert record["final_round"] == best
    kept = torch.load(run_dir / CHECKPOINT, weights_only=True)["network"]
    chosen = torch.load(run_dir / f"round_{best}" / CHECKPOINT, weights_only=True)["network"]
    assert all(torch.equal(kept[k], chosen[k]) for k in chosen)
    corrections = DemoStore.load(run_dir / "data" / "corrections", verify=True)
    assert corrections.manifest["source"] == "correction" and corrections.manifest["gate"] == NARROW
    round_1 = record["rounds"][1]
    assert round_1["beta"] is None and round_1["new_frames"] == round_1["labelled_frames"] == len(corrections) > 0
    assert round_1["takeovers"] == corrections.manifest["episodes"]
    assert round_1["total_frames"] == len(DemoStore.load(store_path)) + len(corrections)
    assert set(corrections.manifest["rounds"]) == {1}
    assert [r["seed"] for r in corrections.manifest["runs"]] == [600000, 600001]
    data = json.loads((run_dir / "round_1" / "run_info.json").read_text())["data"]  # trained on both stores...
    assert Path(data["store"]).name == store_path.name
    assert [(Path(s["store"]).name, s["source"]) for s in data["extra_stores"]] == [("corrections", "correction")]
    demo_episodes = DemoStore.load(store_path).manifest["episodes"]
    assert data["val_episodes"] == [demo_episodes - 1]  # ...validated on the demonstrations alone
    assert data["train_episodes"] == [
        e for e in range(demo_episodes + corrections.manifest["episodes"]) if e != demo_episodes - 1
    ]

    # dagger.start_from: an existing run as round 0, refused when scored on another protocol
    again = compose_config("dagger", [*overrides, f"dagger.start_from={run_dir / 'round_0'}", "dagger.rounds=0"])
    assert run_dagger(again, tmp_path / "again")["rounds"][0]["score"] == record["rounds"][0]["score"]
    other = compose_config("dagger", [*overrides, f"dagger.start_from={run_dir / 'round_0'}", "protocol.name=other"])
    with pytest.raises(ValueError, match="scored on 'tiny'"):
        run_dagger(other, tmp_path / "other")
