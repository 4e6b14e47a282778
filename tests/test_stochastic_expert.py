"""The stochastic expert: two styles (left / right of the racing line), reproducible from its seed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from carbc.config import compose_config, group_dict
from carbc.sim.expert import ScriptedExpert
from tests.conftest import VALIDATION_SEED


@pytest.fixture(scope="module")
def stochastic_cfg() -> dict:
    return group_dict(compose_config("collect", ["expert=stochastic", "expert.style_steps=60"]), "expert")


def _drive(expert_cfg: dict, steps: int = 300, seed: int = VALIDATION_SEED) -> dict[str, np.ndarray]:
    """Drive plain gymnasium; per step the action, the style and the car's signed offset from the centre line."""
    env = gym.make("CarRacing-v3")
    env.reset(seed=seed)
    sim = env.unwrapped
    centre = np.asarray([(x, y) for _, _, x, y in sim.track])
    expert = ScriptedExpert(expert_cfg)
    record = {"action": [], "style": [], "offset": [], "reward": []}
    for _ in range(steps):
        action = expert.act(sim)
        _, reward, terminated, truncated, _ = env.step(action)
        position = np.asarray(sim.car.hull.position)
        i = int(np.argmin(np.linalg.norm(centre - position, axis=1)))
        tangent = centre[(i + 1) % len(centre)] - centre[i - 1]
        away = position - centre[i]
        record["offset"].append((tangent[0] * away[1] - tangent[1] * away[0]) / np.linalg.norm(tangent))  # left > 0
        record["action"].append(action)
        record["style"].append(expert.style)
        record["reward"].append(reward)
        if terminated or truncated:
            break
    env.close()
    return {k: np.asarray(v) for k, v in record.items()}


@pytest.mark.slow
def test_same_seed_same_demonstration(stochastic_cfg):
    a, b = _drive(stochastic_cfg, 150), _drive(stochastic_cfg, 150)
    assert np.array_equal(a["action"], b["action"]) and np.array_equal(a["style"], b["style"])
    other = _drive({**stochastic_cfg, "style_seed": 1}, 150)
    assert not np.array_equal(a["action"], other["action"])


@pytest.mark.slow
def test_both_styles_drive_their_own_side_of_the_road(stochastic_cfg):
    run = _drive({**stochastic_cfg, "steer_noise": 0.0}, 600)
    styles = run["style"]
    assert set(styles[80:].tolist()) == {0, 1}  # both styles show up within one episode
    # steps past the start whose style has held for 40 steps: the car has reached its lane
    settled = np.array([t >= 80 and len(set(styles[t - 40 : t + 1])) == 1 for t in range(len(styles))])
    left = run["offset"][(run["style"] == 0) & settled].mean()
    right = run["offset"][(run["style"] == 1) & settled].mean()
    assert left > right + 1.0  # style 0 keeps left of style 1 (the lanes are 2 x 1.5 m apart)
    assert run["reward"].sum() > 500  # and it still drives well: 600 steps of a validation track


def test_noise_perturbs_the_steering_only(stochastic_cfg):
    quiet = _drive({**stochastic_cfg, "steer_noise": 0.0, "lane_offset": 0.0}, 40)
    default = _drive(group_dict(compose_config("collect"), "expert"), 40)
    assert np.array_equal(quiet["action"], default["action"])  # no styles, no noise: the deterministic expert
    noisy = _drive({**stochastic_cfg, "lane_offset": 0.0}, 40)
    assert not np.allclose(noisy["action"][:, 0], quiet["action"][:, 0])
    assert np.abs(noisy["action"][:, 0]).max() <= 1.0
