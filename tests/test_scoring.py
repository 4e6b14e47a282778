"""Scoring episodes: leaderboard sums, worker determinism, grass, summaries, NaN policies."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from carbc.evaluation.episodes import (
    EpisodeScore,
    EvaluationError,
    ExpertSpec,
    WheelsOnGrass,
    print_scores,
    run_episode,
    run_episodes,
    summarise,
)
from carbc.learning.policy import RunSpec
from carbc.sim.env import make_env
from carbc.sim.workers import available_cores, worker_count
from tests.tiny import assert_ships_what_evaluation_scored, train_tiny

SEEDS = [1000, 1001]  # validation seeds; tests never use the course seeds


@pytest.fixture(scope="module")
def run(store_path, tmp_path_factory) -> Path:
    """A real tiny trained run (regression head)."""
    root = tmp_path_factory.mktemp("scoring")
    train_tiny(store_path, root / "run")
    return root / "run"


def _replay(seed: int, actions: np.ndarray) -> tuple[float, int, bool]:
    """Sum of rewards of ``actions`` on plain gymnasium from ``reset(seed=seed)``."""
    env = gym.make("CarRacing-v3")
    try:
        env.reset(seed=seed)
        total, steps, terminated = 0.0, 0, False
        for action in actions:
            _, reward, terminated, truncated, _ = env.step(np.asarray(action))
            total += float(reward)
            steps += 1
            if terminated or truncated:
                break
        return total, steps, bool(terminated)
    finally:
        env.close()


@pytest.mark.parametrize("kind", ["expert", "run"])
def test_score_is_the_sum_of_the_rewards_gymnasium_gives(kind, run, env_cfg, expert_cfg):
    driver = ExpertSpec(env_cfg, expert_cfg) if kind == "expert" else RunSpec(str(run))
    episodes = run_episodes(driver, SEEDS, 20, workers=1, keep=("action",))
    assert [e.score.seed for e in episodes] == SEEDS
    for episode in episodes:
        actions = episode.trace["action"]
        assert actions.shape == (episode.score.steps, 3)
        assert set(episode.trace) == {"action"}
        reward, steps, terminated = _replay(episode.score.seed, actions)
        assert episode.score.steps == steps == 20
        assert episode.score.terminated == terminated
        assert episode.score.reward == pytest.approx(reward, abs=1e-3)


def test_what_a_user_ships_drives_what_evaluation_scored(run):
    """A regression head on one frame, barely trained: its actions are continuous, so any rounding would show."""
    assert_ships_what_evaluation_scored(run, seed=1002, steps=150)


def test_scores_do_not_depend_on_the_number_of_workers(run):
    driver = RunSpec(str(run))
    seeds = [1002, 1000, 1001]  # not sorted: results follow the order given
    one = run_episodes(driver, seeds, 25, workers=1)
    two = run_episodes(driver, seeds, 25, workers=2)
    assert [e.score.seed for e in one] == [e.score.seed for e in two] == seeds
    assert [e.score for e in one] == [e.score for e in two]  # every field, exactly
    assert all(e.trace is None for e in one + two)  # nothing kept unless asked


def test_wheels_on_grass_reads_the_simulator(env_cfg):
    action = torch.tensor([1.0, 0.6, 0.0])  # full steer, some gas: a circle that leaves the road
    steps = 120

    def constant(td):
        return td.set("action", action.clone())

    env = make_env(env_cfg, extra_transforms=[WheelsOnGrass()])
    try:
        rollout = env.rollout(
            steps, constant, auto_reset=False, tensordict=env.reset(seed=1000), break_when_any_done=True
        )
    finally:
        env.close()
    measured = rollout["next", "on_grass"].reshape(-1).tolist()
    assert not bool(rollout["on_grass"][0])  # the car starts on the road

    plain = gym.make("CarRacing-v3")
    try:
        plain.reset(seed=1000)
        truth = []
        for _ in range(len(measured)):
            plain.step(action.numpy())
            truth.append(all(len(w.tiles) == 0 for w in plain.unwrapped.car.wheels))
    finally:
        plain.close()
    assert len(measured) == steps
    assert measured == truth
    assert any(truth) and not all(truth)


def _score(seed, reward, steps=100, lap=False, grass=0):
    return EpisodeScore(seed=seed, reward=reward, steps=steps, terminated=lap, lap_finished=lap, grass_steps=grass)


def test_summarise_hand_made_scores():
    rewards = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]  # mean 5, population std 2, median 4.5
    scores = [_score(1000 + i, r, steps=100 + 10 * i, lap=i in (3, 6), grass=i) for i, r in enumerate(rewards)]
    summary = summarise(scores)
    assert summary == {
        "mean": 5.0,
        "std": 2.0,
        "min": 2.0,
        "median": 4.5,
        "max": 9.0,
        "lap_share": 0.25,
        "grass_share": 28 / 1080,
        "episodes": 8,
        "steps": 1080,
    }
    one = summarise([_score(1000, -3.5, steps=7, grass=7)])
    assert one == {
        "mean": -3.5,
        "std": 0.0,
        "min": -3.5,
        "median": -3.5,
        "max": -3.5,
        "lap_share": 0.0,
        "grass_share": 1.0,
        "episodes": 1,
        "steps": 7,
    }


def test_print_scores_course_form(capsys):
    mean = print_scores([_score(1000, 1.5), _score(1001, 2.0)], "val, 2 seeds, 20 steps")
    assert mean == 1.75
    assert capsys.readouterr().out == (
        "episode 0  reward 1.50\nepisode 1  reward 2.00\ntotal score (val, 2 seeds, 20 steps): 1.75\n"
    )


@pytest.fixture(scope="module")
def nan_run(run, tmp_path_factory) -> Path:
    """A copy of the tiny run whose weights are all NaN."""
    copy = tmp_path_factory.mktemp("nan") / "run"
    shutil.copytree(run, copy)
    checkpoint = torch.load(copy / "checkpoint.pt", weights_only=True)
    for value in checkpoint["network"].values():
        if value.is_floating_point():
            value.fill_(math.nan)
    torch.save(checkpoint, copy / "checkpoint.pt")
    return copy


def test_a_nan_policy_names_seed_and_step(nan_run):
    with pytest.raises(EvaluationError, match=r"seed 1001, step 0\b"):
        run_episode((RunSpec(str(nan_run)), 1001, 5, ()))


def test_nan_scores_fail_even_when_the_decoded_action_is_finite(nan_run, tmp_path):
    """argmax over NaN class scores still picks a class: the scores themselves are checked."""
    copy = Path(shutil.copytree(nan_run, tmp_path / "run"))
    checkpoint = torch.load(copy / "checkpoint.pt", weights_only=True)
    checkpoint["config"]["head"] = {"_target_": "carbc.learning.codecs.ClassCodec"}
    head_width = len(checkpoint["network"][next(reversed(checkpoint["network"]))])
    checkpoint["config"]["head"]["classes"] = {f"c{i}": [0.0, 0.5, 0.0] for i in range(head_width)}
    torch.save(checkpoint, copy / "checkpoint.pt")
    with pytest.raises(EvaluationError, match=r"non-finite scores at seed 1000, step 0\b"):
        run_episode((RunSpec(str(copy)), 1000, 5, ()))


@pytest.mark.slow
def test_a_nan_policy_on_the_command_line_is_one_sentence(nan_run):
    before = sorted(p.name for p in (nan_run / "eval").iterdir())
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "carbc.evaluate",
            "policy=run",
            f"run_dir='{nan_run}'",
            "protocol.seeds=[1000]",
            "protocol.max_steps=5",
            "benchmark=null",
            "compare_expert=false",
            "plots=false",
            "video.episodes=[]",
            "workers=1",
            f"paths.root_dir='{nan_run.parent}'",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=nan_run.parent,
    )
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "seed 1000" in errors[0] and "step 0" in errors[0], done.stderr[-3000:]
    assert done.stderr.strip().splitlines()[-1].startswith("error:")
    assert sorted(p.name for p in (nan_run / "eval").iterdir()) == before


@pytest.mark.slow
def test_lap_finished(env_cfg, expert_cfg):
    driver = ExpertSpec(env_cfg, expert_cfg)
    full = run_episode((driver, 1000, 1000, ("action",)))
    assert full.score.lap_finished and full.score.terminated
    assert full.score.steps < 1000
    # plain gymnasium agrees: the same actions end the episode with the lap done, not off the playfield
    env = gym.make("CarRacing-v3")
    try:
        env.reset(seed=1000)
        total = 0.0
        for t, action in enumerate(full.trace["action"]):
            _, reward, terminated, _, _ = env.step(action)
            total += float(reward)
            assert terminated == (t == full.score.steps - 1)
        sim = env.unwrapped
        assert sim.new_lap or sim.tile_visited_count == len(sim.track)
        assert reward != -100
    finally:
        env.close()
    assert full.score.reward == pytest.approx(total, abs=1e-2)
    short = run_episode((driver, 1000, 50, ()))
    assert not short.score.lap_finished and not short.score.terminated and short.score.steps == 50


def test_a_protocol_runs_its_own_step_count_whatever_the_run_was_trained_with(tmp_path, store_path):
    """A run trained with ``env.max_steps=5`` is still scored over the protocol's steps (not cut by its TimeLimit)."""
    short = tmp_path / "short"
    train_tiny(store_path, short, "env.max_steps=5")
    episode = run_episode((RunSpec(str(short)), SEEDS[0], 12, ("action",)))
    assert episode.score.steps == 12 and not episode.score.terminated
    assert episode.trace["action"].shape == (12, 3)


def test_a_run_retrained_in_place_is_not_scored_with_its_old_weights(tmp_path, store_path):
    """The evaluation workers cache policies by run directory; a new checkpoint there is loaded again."""
    from carbc.learning.checkpoints import CHECKPOINT

    run_dir = tmp_path / "run"
    train_tiny(store_path, run_dir)
    first = run_episode((RunSpec(str(run_dir)), SEEDS[0], 8, ("action",)))
    old = RunSpec(str(run_dir)).parts().actor
    train_tiny(store_path, run_dir, "seed=1")  # the same directory, other weights
    new = RunSpec(str(run_dir)).parts().actor
    saved = torch.load(run_dir / CHECKPOINT, weights_only=True)["network"]
    assert new is not old
    assert all(torch.equal(new[0].module.state_dict()[k], saved[k]) for k in saved)
    second = run_episode((RunSpec(str(run_dir)), SEEDS[0], 8, ("action",)))
    assert not np.array_equal(first.trace["action"], second.trace["action"])


def test_workers_auto_is_the_cores_this_process_may_use(monkeypatch):
    """``workers=auto``: the CPU affinity (capped by a cgroup quota); numbers pass through; the rest is refused."""
    assert worker_count("auto") == available_cores() >= 1
    assert available_cores() <= len(os.sched_getaffinity(0))
    assert worker_count(3) == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert worker_count("auto") == 1
    for bad in (0, -2, 1.5, True, "four"):
        with pytest.raises(ValueError, match=f"^workers={bad} must be auto"):
            worker_count(bad)
