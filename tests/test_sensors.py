"""SensorStrip against the simulator's true state, while the expert drives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from carbc.sim.env import make_env
from carbc.sim.transforms import SENSOR_NAMES, SensorStrip, read_sensors

ZOOM_FRAMES = 50  # the camera zooms in over the first ~50 frames; the strip does not move


@pytest.fixture(scope="module")
def readings(driven_episode):
    return read_sensors(torch.from_numpy(driven_episode["frame"])).numpy()


def _check(sensor, truth, min_abs=0.0):
    assert np.corrcoef(sensor, truth)[0, 1] >= 0.95
    clear = np.abs(truth) > min_abs  # signs of near-zero values are noise
    assert clear.sum() > 20
    assert (np.sign(sensor[clear]) == np.sign(truth[clear])).mean() >= 0.98


def test_episode_exercises_the_sensors(driven_episode):
    # a test of signs needs both turn directions and real speed
    assert driven_episode["speed"].max() > 40
    assert (driven_episode["wheel_angle"] > 0.1).any() and (driven_episode["wheel_angle"] < -0.1).any()


def test_speed(readings, driven_episode):
    _check(readings[:, 0], driven_episode["speed"], min_abs=5.0)


@pytest.mark.parametrize("wheel", range(4))
def test_abs(readings, driven_episode, wheel):
    _check(readings[:, 1 + wheel], driven_episode["omega"][:, wheel], min_abs=10.0)


def test_steering(readings, driven_episode):
    _check(readings[:, 5], driven_episode["wheel_angle"], min_abs=0.02)


def test_gyroscope(readings, driven_episode):
    _check(readings[:, 6], driven_episode["gyro"], min_abs=0.1)


def test_scaled_to_unit_range(readings):
    assert readings[:, :5].min() >= 0.0 and readings[:, :5].max() <= 1.2
    assert np.abs(readings[:, 5:]).max() <= 1.2


def test_batch_equals_single_frames(driven_episode):
    frames = torch.from_numpy(driven_episode["frame"][:64])
    batch = read_sensors(frames.reshape(8, 8, 96, 96, 3))
    single = torch.stack([read_sensors(f) for f in frames])
    assert batch.shape == (8, 8, len(SENSOR_NAMES))
    assert torch.allclose(batch.reshape(64, -1), single)


def test_transform_on_a_sampled_batch(driven_episode):
    from tensordict import TensorDict

    td = TensorDict(pixels=torch.from_numpy(driven_episode["frame"][:16]), batch_size=[16])
    out = SensorStrip()(td)
    assert out["sensors"].shape == (16, 7) and out["sensors"].dtype == torch.float32
    assert "pixels" in out.keys()


def test_env_declares_and_writes_sensors(env_cfg):
    env = make_env(env_cfg)
    assert env.observation_spec["sensors"].shape == (7,)
    td = env.rollout(5, auto_reset=False, tensordict=env.reset(seed=3))
    assert torch.equal(td["next", "sensors"], read_sensors(td["next", "pixels"]))


def test_rejects_frames_of_the_wrong_size():
    with pytest.raises(ValueError, match="96, 96, 3"):
        read_sensors(torch.zeros(64, 64, 3, dtype=torch.uint8))
