"""Shared fixtures: the default env config, one expert-driven episode with its true state, a tiny store."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from carbc.config import compose_config, group_dict
from carbc.sim.expert import ScriptedExpert
from tests.tiny import tiny_store

VALIDATION_SEED = 1002  # a validation seed with turns both ways; tests never use the course seeds


@pytest.fixture(scope="session")
def env_cfg() -> dict:
    return group_dict(compose_config("collect"), "env")


@pytest.fixture(scope="session")
def expert_cfg() -> dict:
    return group_dict(compose_config("collect"), "expert")


@pytest.fixture(scope="session")
def store_path(tmp_path_factory) -> Path:
    """The tiny demonstration store (read only: tests that write stores make their own)."""
    return tiny_store(tmp_path_factory.mktemp("demos") / "tiny")


@pytest.fixture(scope="session")
def driven_episode(expert_cfg):
    """400 steps of the expert on plain gymnasium: frames, actions and the simulator's state."""
    env = gym.make("CarRacing-v3")
    env.reset(seed=VALIDATION_SEED)
    sim = env.unwrapped
    expert = ScriptedExpert(expert_cfg)
    record = {k: [] for k in ("frame", "action", "reward", "speed", "omega", "wheel_angle", "gyro", "grass")}
    for _ in range(400):
        action = expert.act(sim)
        frame, reward, terminated, truncated, _ = env.step(action)
        record["frame"].append(frame)
        record["action"].append(action)
        record["reward"].append(reward)
        record["speed"].append(math.hypot(*sim.car.hull.linearVelocity))
        record["omega"].append([w.omega for w in sim.car.wheels])
        record["wheel_angle"].append(sim.car.wheels[0].joint.angle)
        record["gyro"].append(sim.car.hull.angularVelocity)
        record["grass"].append(all(len(w.tiles) == 0 for w in sim.car.wheels))
        if terminated or truncated:
            break
    env.close()
    return {k: np.asarray(v) for k, v in record.items()}
