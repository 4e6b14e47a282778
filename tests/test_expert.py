"""The scripted expert: drives well, looks human, works as a TorchRL policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from carbc.sim.env import make_env
from carbc.sim.expert import STOP_BRAKE, DelayedPedals, ExpertConfig, ForcedStops
from carbc.sim.teacher import ExpertAction, expert_policy, expert_rollout
from tests.conftest import VALIDATION_SEED


def test_short_episode_scores_and_stays_on_track(driven_episode):
    assert driven_episode["reward"].sum() > 250  # ~ 30+ % of the tiles in 400 steps
    assert not driven_episode["grass"].any()


def test_actions_look_human(driven_episode):
    steer, gas, brake = driven_episode["action"].T
    assert np.abs(np.diff(steer)).max() <= 0.25 + 1e-6  # smooth hands
    assert not ((gas > 0) & (np.abs(steer) > 0.5)).any()  # no gas while steering hard
    assert not ((gas > 0) & (brake > 0)).any()
    assert (brake > 0).any()  # it brakes before curves
    assert (brake < 0.9).all()  # never locks the wheels


def test_torchrl_policy_matches_the_plain_function(env_cfg, expert_cfg, driven_episode):
    rollout = expert_rollout(env_cfg, expert_cfg, VALIDATION_SEED, 60)
    assert torch.allclose(rollout["action"], torch.from_numpy(driven_episode["action"][:60]))


def test_expert_labels_every_state_whoever_drives(env_cfg, expert_cfg):
    env = make_env(env_cfg, extra_transforms=[ExpertAction(expert_cfg)])
    td = env.rollout(10, auto_reset=False, tensordict=env.reset(seed=VALIDATION_SEED))  # random actions
    assert td["next", "expert_action"].shape == (10, 3)
    assert env.observation_spec["expert_action"].is_in(td["next", "expert_action"][0])
    assert expert_policy().out_keys == ["action"]


def test_unknown_option_names_it():
    with pytest.raises(ValueError, match="look_ahead"):
        ExpertConfig.from_mapping({"look_ahead": 3})


def test_config_file_and_dataclass_defaults_agree(expert_cfg):
    assert ExpertConfig.from_mapping(expert_cfg) == ExpertConfig()


def test_racing_line_stays_on_the_road_and_is_smoother():
    import gymnasium as gym

    from carbc.sim.expert import ROAD_HALF_WIDTH, racing_line

    env = gym.make("CarRacing-v3")
    env.reset(seed=VALIDATION_SEED)
    centre = np.asarray([(x, y) for _, _, x, y in env.unwrapped.track])
    line = racing_line(centre, max_offset=4.0, iterations=300)
    assert np.linalg.norm(line - centre, axis=1).max() <= 4.0 + 1e-9 < ROAD_HALF_WIDTH

    def bending(path):  # summed squared second differences: how much the path bends
        return float((np.roll(path, -1, 0) - 2 * path + np.roll(path, 1, 0)).__pow__(2).sum())

    assert bending(line) < 0.8 * bending(centre)
    assert np.array_equal(racing_line(centre, 4.0, 0), centre)


NOISE = {"steer": 0.3, "correlation": 0.9}


def test_dart_recording_executes_noisy_steering_and_keeps_the_experts_clean_labels(env_cfg, expert_cfg):
    """DART: the executed steering carries correlated noise; each label is what the expert says in that state."""
    import gymnasium as gym

    from carbc.sim.expert import ScriptedExpert

    rollout = expert_rollout(env_cfg, expert_cfg, VALIDATION_SEED, 80, NOISE)
    executed, labels = rollout["action"], rollout["expert_action"]
    assert (executed[:, 0] - labels[:, 0]).abs().max() > 0.1 and torch.equal(executed[:, 1:], labels[:, 1:])
    assert ((executed[:, 0] >= -1) & (executed[:, 0] <= 1)).all()
    env = gym.make("CarRacing-v3")  # replay the executed actions on plain gymnasium, asking a fresh expert
    env.reset(seed=VALIDATION_SEED)
    expert = ScriptedExpert(expert_cfg)
    for label, action in zip(labels.numpy(), executed.numpy(), strict=True):
        np.testing.assert_allclose(expert.act(env.unwrapped), label, atol=1e-6)
        env.step(action)
    env.close()
    again = expert_rollout(env_cfg, expert_cfg, VALIDATION_SEED, 80, NOISE)
    assert torch.equal(again["action"], executed)  # seeded by the episode


def test_dart_stores_record_their_noise_and_are_not_mixed_up_with_clean_ones(env_cfg, expert_cfg, tmp_path):
    from carbc.demos.collection import StoreMismatch, collect_expert_store

    clean = collect_expert_store(tmp_path / "clean", env_cfg, expert_cfg, [100000], 30, workers=1)[0]
    noisy = collect_expert_store(tmp_path / "noisy", env_cfg, expert_cfg, [100000], 30, workers=1, noise=NOISE)[0]
    assert "noise" not in clean.manifest and noisy.manifest["noise"] == NOISE
    assert not torch.equal(clean.frames["pixels"], noisy.frames["pixels"])  # other states were visited
    with pytest.raises(StoreMismatch, match="recording noise"):
        collect_expert_store(tmp_path / "clean", env_cfg, expert_cfg, [100000], 30, workers=1, noise=NOISE)
    assert collect_expert_store(tmp_path / "noisy", env_cfg, expert_cfg, [100000], 30, 1, noise=NOISE)[1] is False


def test_forced_stops_brake_for_their_length_and_leave_the_steering():
    stops, label = ForcedStops(every=5, steps=3, seed=7), torch.tensor([0.3, 1.0, 0.0])
    executed = torch.stack([stops(label) for _ in range(200)])
    braking = (executed[:, 2] == STOP_BRAKE).tolist()
    assert torch.equal(executed[:, 0], label[0].expand(200)) and (executed[braking, 1] == 0).all()
    runs = [len(run) for run in "".join("x" if b else " " for b in braking).split()]
    assert len(runs) > 10 and 3 in runs and all(run % 3 == 0 for run in runs[:-1])  # back-to-back stops: 6, 9
    again = ForcedStops(every=5, steps=3, seed=7)
    assert torch.equal(torch.stack([again(label) for _ in range(200)]), executed)  # seeded by the episode
    with pytest.raises(ValueError, match="stop_every"):
        ForcedStops(every=0.5, steps=3)


def test_bend_stops_start_only_where_the_steering_is_hard():
    stops = ForcedStops(every=2, steps=4, seed=3, min_steer=0.3)
    steering = [0.1] * 40 + [-0.4] * 40 + [0.2] * 40
    executed = torch.stack([stops(torch.tensor([steer, 1.0, 0.0])) for steer in steering])
    braking = (executed[:, 2] == STOP_BRAKE).nonzero().flatten()
    assert len(braking) > 8 and braking.min() >= 40 and braking.max() < 80 + 4  # a stop begun at 79 runs on
    assert torch.equal(executed[:, 0], torch.tensor(steering))
    with pytest.raises(ValueError, match="stop_min_steer"):
        ForcedStops(every=2, steps=4, min_steer=1.0)


def test_forced_stops_show_the_expert_driving_off_from_a_standstill(env_cfg, expert_cfg):
    """A recording with stops stands still mid-track; there the label is the expert's gas, and the car drives off."""
    stops = {"steer": 0.0, "correlation": 0.0, "stop_every": 60, "stop_steps": 30}
    rollout = expert_rollout(env_cfg, expert_cfg, VALIDATION_SEED, 260, stops)
    speed, labels, executed = rollout["sensors"][:, 0], rollout["expert_action"], rollout["action"]
    forced = (executed[:, 2] == STOP_BRAKE) & (labels[:, 2] != STOP_BRAKE)
    standing = (speed < 0.02) & (torch.arange(len(speed)) > 60)  # past the start's own standstill
    assert forced.any() and standing.any()
    assert (labels[standing, 1] > 0).any()  # standing still, the expert says: gas
    assert speed[int(standing.nonzero()[-1]) :].max() > 0.05  # and it drives off again
    assert torch.equal(executed[~forced], labels[~forced])  # no other noise asked for: elsewhere it drives itself


def test_delayed_pedals_lag_the_labels_by_their_delay_and_leave_the_steering():
    delayed = DelayedPedals(3)
    labels = torch.tensor([[0.1 * t, t % 2, t / 10] for t in range(12)], dtype=torch.float32)
    executed = torch.stack([delayed(label) for label in labels])
    assert torch.equal(executed[:, 0], labels[:, 0])
    assert torch.equal(executed[3:, 1:], labels[:-3, 1:])
    assert not executed[:3, 1:].any()  # no pedals before the first label
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="pedal_delay"):
            DelayedPedals(bad)


def test_delayed_pedals_drive_the_real_car_late_and_label_it_on_time(env_cfg, expert_cfg):
    """Recorded with a delay, the car's pedals are the expert's labels of three steps before; steering is its own."""
    rollout = expert_rollout(env_cfg, expert_cfg, VALIDATION_SEED, 150, {"steer": 0.0, "pedal_delay": 3})
    labels, executed = rollout["expert_action"], rollout["action"]
    assert torch.equal(executed[3:, 1:], labels[:-3, 1:]) and torch.equal(executed[:, 0], labels[:, 0])
    parted = (executed[:, 1:] != labels[:, 1:]).any(-1)
    assert 3 < parted.sum() < len(parted) // 2  # they part where the expert's pedals change, not everywhere


def test_stores_with_stops_record_them_and_bad_stops_are_refused():
    from carbc.config.schema import ConfigError
    from carbc.demos.collection import recording_noise

    assert recording_noise(NOISE) == NOISE  # stores recorded before stops keep their manifests
    assert recording_noise({"steer": 0.0, "stop_every": 400}) == {
        "steer": 0.0,
        "correlation": 0.0,
        "stop_every": 400.0,
        "stop_steps": 30,
    }
    assert recording_noise({"steer": 0.0, "stop_every": 0}) is None
    assert recording_noise({"steer": 0.0, "pedal_delay": 3}) == {"steer": 0.0, "correlation": 0.0, "pedal_delay": 3}
    assert recording_noise({**NOISE, "pedal_delay": 0}) == NOISE
    for bad in (2.5, -1, "3"):
        with pytest.raises(ConfigError, match="pedal_delay"):
            recording_noise({"pedal_delay": bad})
    bends = {**NOISE, "stop_every": 35, "stop_steps": 30, "stop_min_steer": 0.3}
    assert recording_noise(bends) == {**NOISE, "stop_every": 35.0, "stop_steps": 30, "stop_min_steer": 0.3}
    anywhere = recording_noise({**bends, "stop_min_steer": 0})
    assert "stop_min_steer" not in anywhere  # the stops-anywhere stores keep their manifests
    for bad in (1.5, -0.2, "0.3"):
        with pytest.raises(ConfigError, match="stop_min_steer"):
            recording_noise({**bends, "stop_min_steer": bad})
    for bad in ({"stop_every": 0.5}, {"stop_every": 400, "stop_steps": 0}, {"stop_every": 400, "stop_steps": 2.5}):
        with pytest.raises(ConfigError, match="stop_every"):
            recording_noise(bad)
