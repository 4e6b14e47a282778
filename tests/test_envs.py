"""The TorchRL env pipeline: seeding, specs for every option, observation layout."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from carbc.envs import make_env, observation_channels

SEEDS = (0, 7, 123456)


def _cfg(env_cfg, **changes):
    return {**env_cfg, **changes}


@pytest.mark.parametrize("seed", SEEDS)
def test_reset_seed_gives_gymnasiums_episode(env_cfg, seed):
    env = make_env(env_cfg)
    td = env.reset(seed=seed)
    plain = gym.make("CarRacing-v3")
    frame, _ = plain.reset(seed=seed)
    assert env.base_env._env.unwrapped.track == plain.unwrapped.track
    assert np.array_equal(td["pixels"].numpy(), frame)


def test_different_seeds_give_different_tracks(env_cfg):
    env = make_env(env_cfg)
    env.reset(seed=SEEDS[0])
    first = list(env.base_env._env.unwrapped.track)
    env.reset(seed=SEEDS[1])
    assert env.base_env._env.unwrapped.track != first


@pytest.mark.parametrize(
    "color,mask_score,frame_stack", list(itertools.product(["rgb", "gray"], [True, False], [1, 2, 4]))
)
def test_specs_and_shapes_for_every_option(env_cfg, color, mask_score, frame_stack):
    cfg = _cfg(env_cfg, color=color, mask_score=mask_score, frame_stack=frame_stack)
    env = make_env(cfg)
    check_env_specs(env, seed=None)
    td = env.rollout(3, auto_reset=False, tensordict=env.reset(seed=SEEDS[0]))
    channels = observation_channels(cfg)
    assert channels == (3 if color == "rgb" else 1) * frame_stack
    assert td["next", "observation"].shape == (3, channels, 96, 96)
    assert td["next", "observation"].dtype == torch.float32
    assert td["next", "sensors"].shape == (3, 7)
    assert td["next", "pixels"].dtype == torch.uint8
    score_area = td["next", "observation"][..., 84:96, 0:12]
    assert (score_area == 0).all() == mask_score  # the digits are bright when shown


def test_frame_stack_holds_the_previous_frames(env_cfg):
    env = make_env(_cfg(env_cfg, frame_stack=3))
    td = env.rollout(4, auto_reset=False, tensordict=env.reset(seed=SEEDS[0]))
    stacked = td["next", "observation"]
    # the newest frame is the last channel; the previous step's newest is one slot earlier
    assert torch.equal(stacked[2, 1], stacked[1, 2])
    assert torch.equal(stacked[3, 0], stacked[1, 2])


def test_step_counter_truncates_at_max_steps(env_cfg):
    env = make_env(_cfg(env_cfg, max_steps=5))
    td = env.rollout(50, auto_reset=False, tensordict=env.reset(seed=SEEDS[0]))
    assert td.shape[0] == 5 and bool(td["next", "truncated"][-1])


@pytest.mark.parametrize("change", [{"color": "sepia"}, {"frame_stack": 0}])
def test_bad_option_is_one_clear_error(env_cfg, change):
    with pytest.raises(ValueError, match=next(iter(change))):
        make_env(_cfg(env_cfg, **change))
