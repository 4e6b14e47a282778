"""DAgger: the β schedule, the mixture policy, expert labels on visited states, whole tiny runs."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from carbc.config import compose_config
from carbc.dagger import MixturePolicy, beta_schedule, dagger_episode, run_dagger
from carbc.demos.store import FRAME_KEYS, DemoStore
from carbc.evaluation.protocols import final_round, protocol_seeds
from carbc.learning.checkpoints import CHECKPOINT
from carbc.learning.policy import load_driver
from carbc.sim.expert import ScriptedExpert
from tests.tiny import TINY, train_tiny

COURSE_SEEDS = {22597174, 68545857, 75568192, 91140053, 86018367, 49636746, 66759182, 91294619, 84274995, 31531469}
EXPERT = torch.tensor([0.25, 1.0, 0.0])
LEARNER = torch.tensor([-0.5, 0.0, 0.75])


@pytest.fixture(scope="module")
def learner_run(store_path, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("learner")
    train_tiny(store_path, run)
    return run


def _tiny_dagger(store: Path, root: Path) -> list[str]:
    return [
        *TINY,
        f"data.store={store}",
        f"paths.root_dir='{root}'",
        "dagger.rounds=2",
        "dagger.episodes=2",
        "dagger.max_steps=30",
        "dagger.steps_per_round=4",
    ]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "carbc.dagger", *args], check=False, capture_output=True, text=True, timeout=600, cwd=cwd
    )


# ---------------------------------------------------------------------------------------------- final round
def test_final_round_keeps_the_last_or_the_best_scored_round():
    record = {"rounds": [{"round": 0, "score": 500.0}, {"round": 1, "score": 780.0}, {"round": 2, "score": 700.0}]}
    assert final_round(record, "last") == 2 and final_round(record, "best") == 1
    record["rounds"].append({"round": 3, "score": 780.0})
    assert final_round(record, "best") == 1  # a tie keeps the earlier round (fewer labels)
    with pytest.raises(ValueError, match="is not one of best"):
        final_round(record, "first")


# ---------------------------------------------------------------------------------------------- beta schedule
def test_beta_schedule_values():
    assert beta_schedule({"kind": "constant", "start": 0.3}, 3) == [0.3, 0.3, 0.3]
    assert beta_schedule({"kind": "linear", "start": 1.0, "end": 0.0}, 5) == pytest.approx([1, 0.75, 0.5, 0.25, 0])
    assert beta_schedule({"kind": "linear", "start": 1.0, "end": 0.0}, 1) == [1.0]
    assert beta_schedule({"kind": "exponential", "start": 0.5, "decay": 0.5}, 3) == pytest.approx([0.5, 0.25, 0.125])
    assert beta_schedule({"kind": "exponential", "start": 0.5, "decay": 0.5}, 0) == []
    # the shipped config composes into a valid schedule (rounds 1..R)
    d = compose_config("dagger").dagger
    assert beta_schedule(d.beta, int(d.rounds)) == pytest.approx([0.5 * 0.5**i for i in range(int(d.rounds))])


@pytest.mark.parametrize(
    "schedule",
    [
        {"kind": "cosine", "start": 0.5},
        {"kind": "constant", "start": 1.5},
        {"kind": "linear", "start": 1.0, "end": -0.5},
        {"kind": "exponential", "start": 0.5, "decay": 3.0},
    ],
)
def test_beta_schedule_rejects_bad_kinds_and_betas(schedule):
    with pytest.raises(ValueError, match=r"dagger\.beta"):
        beta_schedule(schedule, 3)


# ---------------------------------------------------------------------------------------------- mixture policy
def _state() -> TensorDict:
    return TensorDict(expert_action=EXPERT.clone(), observation=torch.zeros(1, 4, 4), batch_size=[])


class _CountingLearner:
    """A learner that counts the states it saw (a recurrent learner must see them all)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, tensordict):
        self.calls += 1
        return tensordict.set("action", LEARNER.clone())


def _learner(tensordict):
    return tensordict.set("action", LEARNER.clone())


def _choices(beta: float, seed: int, calls: int) -> tuple[list[bool], int]:
    policy = MixturePolicy(_learner, beta, seed)
    out = []
    for _ in range(calls):
        action = policy(_state())["action"]
        assert torch.equal(action, EXPERT) or torch.equal(action, LEARNER)
        out.append(torch.equal(action, EXPERT))
    return out, policy.expert_steps


def test_mixture_policy_beta_one_always_the_expert():
    learner = _CountingLearner()
    policy = MixturePolicy(learner, 1.0, seed=3)
    for _ in range(200):
        state = _state()
        assert torch.equal(policy(state)["action"], EXPERT)
    assert policy.expert_steps == 200
    assert learner.calls == 200  # the learner still saw every state (its memory follows the episode)
    state["action"].zero_()  # the label is copied, not aliased
    assert torch.equal(state["expert_action"], EXPERT)


def test_mixture_policy_beta_zero_always_the_learner():
    choices, expert_steps = _choices(0.0, seed=3, calls=200)
    assert not any(choices) and expert_steps == 0


def test_mixture_policy_half_share_and_seeded_coin():
    choices, expert_steps = _choices(0.5, seed=11, calls=2000)
    assert expert_steps == sum(choices)
    assert 0.45 < expert_steps / 2000 < 0.55
    assert _choices(0.5, seed=11, calls=2000)[0] == choices  # same seed, same flips
    assert _choices(0.5, seed=12, calls=2000)[0] != choices


# ---------------------------------------------------------------------------------------------- one episode
def test_dagger_episode_labels_every_visited_state_with_the_expert(env_cfg, expert_cfg, learner_run):
    frames, executed, expert_steps = dagger_episode((env_cfg, expert_cfg, str(learner_run), 0.5, 1000, 40, 7))
    n = len(frames)
    assert n == 40 and executed.shape == (n, 3)
    assert set(FRAME_KEYS) <= set(frames.keys())
    assert torch.equal(frames["episode"], torch.full((n,), 7, dtype=torch.int32))
    assert torch.equal(frames["step"], torch.arange(n, dtype=torch.int32))
    assert frames["done"][-1] and not frames["done"][:-1].any()
    labels, executed = frames["action"].numpy(), executed.numpy()

    # replay the executed actions in plain gymnasium; a fresh expert sees every state in order
    env = gym.make("CarRacing-v3")
    obs, _ = env.reset(seed=1000)
    expert = ScriptedExpert(expert_cfg)
    expert.reset()  # what ExpertAction does at every reset
    driver = load_driver(learner_run)
    driver.reset()
    learner_steps = 0
    try:
        for t in range(n):
            assert np.array_equal(frames["pixels"][t].numpy(), obs), f"frame {t} is not the state before step {t}"
            label = expert.act(env.unwrapped)
            np.testing.assert_allclose(labels[t], label, atol=1e-5, err_msg=f"label of step {t}")
            # whoever drove: the expert (its label) or the learner (its action for this frame)
            learner = driver(obs)
            by_expert = np.allclose(executed[t], label, atol=1e-6)
            assert by_expert or np.allclose(executed[t], learner, atol=1e-5), f"step {t}: executed by nobody"
            learner_steps += not by_expert
            obs, reward, terminated, truncated, _ = env.step(executed[t])
            assert frames["reward"][t].item() == pytest.approx(reward, abs=1e-4)
            if terminated or truncated:
                break
    finally:
        env.close()
    matches = int(np.all(np.isclose(executed, labels, atol=1e-6), axis=1).sum())
    assert matches >= expert_steps  # a learner step can match the label only by chance
    assert 0 < expert_steps < n and learner_steps > 0  # both drove at β = 0.5


# ---------------------------------------------------------------------------------------------- whole runs
@pytest.fixture(scope="module")
def dagger_run(store_path, tmp_path_factory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("dagger")
    run_dir = tmp / "run"
    run_dir.mkdir()
    record = run_dagger(compose_config("dagger", _tiny_dagger(store_path, tmp)), run_dir)
    return run_dir, record


def test_run_dagger_record_counts_frames(dagger_run, store_path):
    run_dir, record = dagger_run
    assert json.loads((run_dir / "dagger.json").read_text()) == record
    rounds = record["rounds"]
    assert [r["round"] for r in rounds] == [0, 1, 2]
    assert [r["beta"] for r in rounds] == pytest.approx([1.0, 0.5, 0.25])
    demos = len(DemoStore.load(store_path))
    assert rounds[0]["total_frames"] == rounds[0]["new_frames"] == demos and rounds[0]["labelled_frames"] == 0
    labelled = 0
    for before, r in itertools.pairwise(rounds):
        assert 0 < r["new_frames"] <= 2 * 30
        assert r["total_frames"] == before["total_frames"] + r["new_frames"]
        labelled += r["new_frames"]
        assert r["labelled_frames"] == labelled
        assert 0 <= r["expert_steps"] <= r["new_frames"]
        assert isinstance(r["score"], float)
        assert r["gain"]["mean"] == pytest.approx(r["score"] - rounds[0]["score"], abs=1e-6)
    assert record["protocol"] == "tiny" and isinstance(record["expert_score"], float)


def test_run_dagger_aggregate_store_keeps_demos_and_tags_rounds(dagger_run, store_path):
    run_dir, record = dagger_run
    demos = DemoStore.load(store_path)
    store = DemoStore.load(run_dir / "data" / "aggregate", verify=True)
    manifest = store.manifest
    assert manifest["rounds"] == [0, 0, 1, 1, 2, 2] and manifest["episodes"] == 6
    assert len(store) == record["rounds"][-1]["total_frames"]
    assert manifest["episode_lengths"][2:] == [len(store.episode(i)) for i in range(2, 6)]
    head = store.frames[: len(demos)]
    for key in FRAME_KEYS:
        assert torch.equal(head[key], demos.frames[key]), key
    for i in range(2, 6):
        episode = store.episode(i)
        assert torch.equal(episode["step"], torch.arange(len(episode), dtype=torch.int32))

    rollout_seeds = [s for s, r in zip(manifest["seeds"], manifest["rounds"], strict=False) if r >= 1]
    assert rollout_seeds == [600000, 600001, 600002, 600003]
    # the shipped config's whole rollout range is disjoint from every other seed list
    d = compose_config("dagger").dagger
    everything = range(int(d.first_seed), int(d.first_seed) + int(d.rounds) * int(d.episodes))
    taken = set(COURSE_SEEDS) | set(range(100000, 200000)) | set(range(300000, 600000))
    for name in ("validation", "expert_check", "benchmark"):
        taken |= set(protocol_seeds(compose_config("evaluate", [f"protocol={name}"]).protocol))
    assert not taken & set(everything) and not taken & set(rollout_seeds)


def test_run_dagger_rounds_fine_tune_and_the_run_drives(dagger_run):
    run_dir, _ = dagger_run
    for i in range(3):
        assert (run_dir / f"round_{i}" / CHECKPOINT).is_file()
    config = torch.load(run_dir / "round_1" / CHECKPOINT, weights_only=True)["config"]
    assert Path(config["train"]["init_from"]) == run_dir / "round_0" / CHECKPOINT
    assert config["train"]["steps"] == 4
    assert Path(config["data"]["store"]) == run_dir / "data" / "aggregate"
    round_0 = torch.load(run_dir / "round_0" / CHECKPOINT, weights_only=True)["config"]
    assert round_0["train"]["init_from"] is None and round_0["train"]["steps"] == 6
    png = (run_dir / "plots" / "dagger.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 1000
    last = torch.load(run_dir / "round_2" / CHECKPOINT, weights_only=True)["network"]
    top = torch.load(run_dir / CHECKPOINT, weights_only=True)["network"]
    assert all(torch.equal(last[k], top[k]) for k in last)
    driver = load_driver(run_dir)
    driver.reset()
    action = driver(np.zeros((96, 96, 3), dtype=np.uint8))
    assert action.shape == (3,) and action.dtype == np.float32 and np.isfinite(action).all()


@pytest.mark.parametrize(
    "policy",
    [
        pytest.param([], id="regression"),
        pytest.param(["head=mixture", "head.components=2"], id="mixture", marks=pytest.mark.slow),
        pytest.param(["network=gru", "train.sequence_length=4"], id="gru", marks=pytest.mark.slow),
    ],
)
def test_cli_runs_the_rounds(store_path, tmp_path, policy):
    done = _cli(*_tiny_dagger(store_path, tmp_path), *policy, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "round 2" in done.stdout
    runs = list((tmp_path / "experiments" / "dagger").iterdir())
    assert len(runs) == 1 and (runs[0] / "dagger.json").is_file() and (runs[0] / CHECKPOINT).is_file()


@pytest.mark.slow
def test_cli_bad_beta_kind_is_one_error_line(store_path, tmp_path):
    done = _cli(*_tiny_dagger(store_path, tmp_path), "dagger.beta.kind=cosine", cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "dagger.beta.kind='cosine'" in errors[0]
