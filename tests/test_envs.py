"""The TorchRL env pipeline: seeding, specs for every option, observation layout, TorchRL's own step."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import (
    Compose,
    GrayScale,
    GymEnv,
    RenameTransform,
    ToTensorImage,
    TransformedEnv,
)
from torchrl.envs.transforms.functional import rgb_to_grayscale
from torchrl.envs.utils import check_env_specs

from carbc.sim.env import make_env, make_vector_env, observation_channels, observation_transforms, torch_threads
from carbc.sim.transforms import FrameImage

SEEDS = (0, 7, 123456)


def _cfg(env_cfg, **changes):
    return {**env_cfg, **changes}


@pytest.mark.parametrize("seed", SEEDS)
def test_reset_seed_gives_gymnasiums_episode(env_cfg, seed):
    env = make_env(env_cfg)
    td = env.reset(seed=seed)
    plain = gym.make("CarRacing-v3")
    frame, _ = plain.reset(seed=seed)
    assert env.base_env.unwrapped.track == plain.unwrapped.track
    assert np.array_equal(td["pixels"].numpy(), frame)


def test_different_seeds_give_different_tracks(env_cfg):
    env = make_env(env_cfg)
    env.reset(seed=SEEDS[0])
    first = list(env.base_env.unwrapped.track)
    env.reset(seed=SEEDS[1])
    assert env.base_env.unwrapped.track != first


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


def test_max_steps_truncates(env_cfg):
    env = make_env(_cfg(env_cfg, max_steps=5))
    td = env.rollout(50, auto_reset=False, tensordict=env.reset(seed=SEEDS[0]))
    assert td.shape[0] == 5 and bool(td["next", "truncated"][-1])


@pytest.mark.parametrize(
    "change", [{"color": "sepia"}, {"frame_stack": 0}, {"max_steps": 0}, {"mask_older_dashboards": "yes"}]
)
def test_bad_option_is_one_clear_error(env_cfg, change):
    with pytest.raises(ValueError, match=next(iter(change))):
        make_env(_cfg(env_cfg, **change))


@pytest.mark.parametrize("color,mask_score", list(itertools.product(["rgb", "gray"], [True, False])))
def test_frame_image_equals_torchrls_transforms_chained(env_cfg, color, mask_score):
    """FrameImage = ToTensorImage -> GrayScale -> score mask, to the bit: one frame, a batch, every pixel value."""
    env = make_env(env_cfg)
    frames = env.rollout(5, auto_reset=False, tensordict=env.reset(seed=SEEDS[1]))["next", "pixels"]
    chain = [ToTensorImage(in_keys=["pixels"], out_keys=["observation"], from_int=True)]
    if color == "gray":
        chain.append(GrayScale(in_keys=["observation"]))
    fused = FrameImage(gray=color == "gray", mask_score=mask_score)
    every_value = torch.randint(0, 256, (3, 2, 96, 96, 3), generator=torch.Generator().manual_seed(0)).to(torch.uint8)
    batch = torch.randint(0, 256, (2, 25, 96, 96, 3), generator=torch.Generator().manual_seed(1)).to(torch.uint8)
    for pixels in (frames, frames[0], every_value, batch, batch.flip(-2)):  # the last one not contiguous
        expected = Compose(*chain)(TensorDict(pixels=pixels, batch_size=pixels.shape[:-3]))["observation"].clone()
        if mask_score:
            expected[..., 84:96, 0:12] = 0
        with torch_threads(2):
            assert torch.equal(fused(TensorDict(pixels=pixels, batch_size=pixels.shape[:-3]))["observation"], expected)
    spec = GymEnv(env_cfg["id"]).observation_spec
    assert fused.transform_observation_spec(spec.clone()) == Compose(*chain).transform_observation_spec(spec.clone())


def test_the_gray_conversion_equals_torchrls_on_every_colour():
    """All 256³ colours: FrameImage's compiled gray pass = rgb_to_grayscale(ToTensorImage(.)) to the bit."""
    levels = torch.arange(256, dtype=torch.uint8)
    colours = torch.cartesian_prod(levels, levels, levels).to(torch.uint8).view(256 * 256, 256, 1, 3)
    expected = rgb_to_grayscale(colours.permute(0, 3, 1, 2).float() / 255)
    assert torch.equal(FrameImage(gray=True, mask_score=False).convert(colours), expected)


@pytest.mark.parametrize("frame_stack", [1, 4])
def test_the_env_step_equals_torchrls_transformed_env(env_cfg, frame_stack):
    """carbc's env (one thread) gives exactly what TorchRL's own TransformedEnv gives."""
    cfg = _cfg(env_cfg, frame_stack=frame_stack, max_steps=40)
    plain = TransformedEnv(GymEnv(cfg["id"], max_episode_steps=40), observation_transforms(cfg))
    ours = make_env(cfg)
    policy = lambda td: td.set("action", torch.tensor([0.3, 0.6, 0.0]))  # noqa: E731
    expected = plain.rollout(60, policy, auto_reset=False, tensordict=plain.reset(seed=SEEDS[2]))
    got = ours.rollout(60, policy, auto_reset=False, tensordict=ours.reset(seed=SEEDS[2]))
    assert got.shape == expected.shape == (40,)  # truncated at max_steps
    assert set(got.keys(True)) == set(expected.keys(True))
    assert (got == expected).all()


def test_a_transform_with_an_inverse_still_gets_its_inverse_pass(env_cfg):
    """An appended action-side transform (e.g. an action rescaling) gets TorchRL's inverse pass."""
    renamed = RenameTransform(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["steer_gas_brake"])
    env = make_env(env_cfg, extra_transforms=[renamed])
    td = env.reset(seed=SEEDS[0]).set("steer_gas_brake", torch.tensor([0.0, 1.0, 0.0]))
    stepped = env.step(td)  # without the inverse pass the base env would find no "action"
    assert stepped["next", "observation"].shape == (1, 96, 96)


def test_a_vector_envs_sub_envs_drive_make_envs_episodes(env_cfg):
    """make_vector_env: sub-env k of reset(seed=s) is make_env's episode of seed s + k, step for step."""
    cfg = _cfg(env_cfg, frame_stack=2, max_steps=8)
    actions = torch.rand(20, 2, 3, generator=torch.Generator().manual_seed(0)) * torch.tensor([2.0, 1.0, 0.2])
    actions[..., 0] -= 1.0
    vector = make_vector_env(cfg, 2)
    assert vector.batch_size == (2,)
    check_env_specs(vector, seed=None)
    state, steps = vector.reset(seed=SEEDS[1]), []
    for t in range(20):  # TorchRL's own loop: a finished sub-env is reset through the reset mask
        step, state = vector.step_and_maybe_reset(state.set("action", actions[t]))
        steps.append(step)
    vector.close()
    driven = torch.stack(steps, dim=1)  # [2, 20]
    # max_steps=8: each sub-env's episode ends at step 8, then the next starts where it was reset
    assert driven["next", "truncated"].squeeze(-1).nonzero()[:, 1].tolist() == [7, 15, 7, 15]
    for k in range(2):
        single = make_env(cfg)
        first = single.reset(seed=SEEDS[1] + k)
        alone = single.rollout(8, _Replay(actions[:8, k]), auto_reset=False, tensordict=first)
        single.close()
        for key in ("pixels", "observation", "sensors", "reward", "done"):
            assert torch.equal(driven[k, :8]["next", key], alone["next", key]), key
        assert torch.equal(driven[k, :8]["observation"], alone["observation"])


class _Replay:
    """A policy replaying ``actions`` one step at a time."""

    def __init__(self, actions: torch.Tensor):
        self.actions, self.step = actions, 0

    def __call__(self, tensordict):
        tensordict.set("action", self.actions[self.step])
        self.step += 1
        return tensordict
