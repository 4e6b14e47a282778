"""Tiny real training runs for tests: a 2-episode expert store and a few optimizer steps."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from carbc.config import compose_config, group_dict
from carbc.demos.collection import collect_expert
from carbc.demos.store import DemoStore
from carbc.evaluation.episodes import run_episode
from carbc.learning.policy import RunSpec, load_driver
from carbc.train import run_training

__all__ = ["TINY", "assert_ships_what_evaluation_scored", "drive_gymnasium", "tiny_store", "train_tiny"]

TINY = [
    "train.steps=6",
    "train.eval_every=3",
    "train.log_every=2",
    "train.batch_size=8",
    "data.val_episodes=1",
    "protocol.name=tiny",
    "protocol.seeds=[1000]",
    "protocol.max_steps=10",
    "workers=1",
    "network.channels=[4,8]",
    "network.kernels=[5,3]",
    "network.strides=[4,4]",
    "network.hidden=[16]",
]


def tiny_store(path: Path) -> Path:
    """Two 40-step expert episodes (demonstration seeds 100000, 100001) written to ``path``."""
    cfg = compose_config("train")
    episodes = collect_expert(group_dict(cfg, "env"), group_dict(cfg, "expert"), [100000, 100001], 40, workers=1)
    return DemoStore.write(path, episodes, info={"source": "expert"}).path


def train_tiny(store: Path, run_dir: Path, *overrides: str) -> dict:
    """Train a tiny policy from ``store`` into ``run_dir`` (created); returns the run's summary."""
    cfg = compose_config("train", [*TINY, f"data.store={store}", f"paths.root_dir='{run_dir}'", *overrides])
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_training(cfg, run_dir)


def drive_gymnasium(driver, seed: int, steps: int, env: gym.Env | None = None) -> np.ndarray:
    """The actions ``[steps, 3]`` of a ``Driver`` on plain gymnasium's episode ``seed`` (reset first)."""
    own = env is None
    env = gym.make("CarRacing-v3") if own else env
    frame, _ = env.reset(seed=seed)
    driver.reset()
    actions = []
    for _ in range(steps):
        actions.append(driver(frame))
        frame, *_ = env.step(actions[-1])
    if own:
        env.close()
    return np.stack(actions)


def assert_ships_what_evaluation_scored(run_dir: Path, seed: int, steps: int) -> None:
    """One driving path: ``load_driver`` on plain gymnasium takes the evaluation rollout's actions bit for bit,
    and so scores its reward. Meant for a marginal (barely trained) policy, where 1e-7 changes an episode."""
    episode = run_episode((RunSpec(str(run_dir)), seed, steps, ("action",)))
    env = gym.make("CarRacing-v3")
    try:
        actions = drive_gymnasium(load_driver(run_dir), seed, steps, env)
        env.reset(seed=seed)
        reward = sum(float(env.step(action)[1]) for action in actions)
    finally:
        env.close()
    assert episode.score.steps == steps
    assert np.array_equal(actions, episode.trace["action"]), np.abs(actions - episode.trace["action"]).max()
    assert abs(reward - episode.score.reward) < 1e-3  # TorchRL sums float32 rewards, gymnasium gives floats
