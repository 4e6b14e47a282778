"""The training buffer: same observations as the env, mirror augmentation, episode split."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from carbc.demos.store import DemoStore, episode_frames
from carbc.learning.augment import (
    AUGMENTATIONS,
    RandomColour,
    RandomNoise,
    RandomShift,
    mirror_actions,
    mirror_dashboards_,
    mirror_frames,
)
from carbc.learning.buffers import make_buffer
from carbc.learning.observations import StackedObservation
from carbc.learning.rows import build_rows, keyframe_weights
from carbc.learning.splits import split_episodes, split_tails
from carbc.sim.env import make_env, observation_transforms
from carbc.sim.transforms import ABS_COLUMNS, read_sensors
from tests.conftest import VALIDATION_SEED


@pytest.fixture(scope="module")
def env_rollout(env_cfg):
    """A 30-step random-action episode of the env with a 3-frame stack."""
    cfg = {**env_cfg, "frame_stack": 3, "color": "gray"}
    env = make_env(cfg)
    torch.manual_seed(0)
    td = env.rollout(30, auto_reset=False, tensordict=env.reset(seed=VALIDATION_SEED))
    return cfg, td


def _frames_of(td, episode=0) -> TensorDict:
    return episode_frames(td["pixels"], td["action"], td["next", "reward"], episode)


def test_buffer_observations_equal_the_envs(env_rollout):
    cfg, td = env_rollout
    frames = _frames_of(td)
    rows = build_rows(frames, [0], [], frame_stack=3)
    assert "pixels" not in rows.keys()  # rows point at frames; no image is copied
    buffer = make_buffer(rows, frames["pixels"], cfg, batch_size=8)
    sample = buffer.sample()
    index = sample["index"]
    assert torch.equal(sample["observation"], td["observation"][index])  # the stack CatFrames built
    assert torch.equal(sample["sensors"], td["sensors"][index])
    assert torch.equal(sample["action"], td["action"][index])


@pytest.mark.parametrize("color", ["gray", "rgb"])
def test_cached_images_equal_transforms_run_per_sample(env_rollout, color):
    cfg, td = env_rollout
    cfg = {**cfg, "color": color}
    frames = _frames_of(td)
    rows = build_rows(frames, [0], ["mirror"], frame_stack=3)
    cached = StackedObservation(frames["pixels"], rows, cfg, cache=True)
    per_sample = StackedObservation(frames["pixels"], rows, cfg)
    assert cached.images is not None and per_sample.images is None
    batch = rows[torch.tensor([0, 1, 5, 29, 30, 31, 59])]
    a, b = cached(batch.clone()), per_sample(batch.clone())
    assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["sensors"], b["sensors"])


def test_stacks_never_cross_episodes(env_rollout):
    _cfg, td = env_rollout
    frames = torch.cat([_frames_of(td, 0), _frames_of(td, 1)])
    rows = build_rows(frames, [0, 1], [], frame_stack=3)
    first_of_second = int((rows["episode"] == 1).nonzero()[0])
    assert rows["history"][first_of_second].tolist() == [first_of_second] * 3
    assert rows["history"][first_of_second + 1].tolist() == [first_of_second] * 2 + [first_of_second + 1]


@pytest.mark.parametrize("color", ["gray", "rgb"])
def test_mirror_rows_are_tagged_and_audit_back_to_their_source(env_rollout, color):
    cfg, td = env_rollout
    cfg = {**cfg, "frame_stack": 1, "color": color}
    frames = _frames_of(td)
    rows = build_rows(frames, [0], ["mirror"], frame_stack=1)
    mirrored = rows[rows["augmentation"] == AUGMENTATIONS["mirror"]]
    assert len(mirrored) == len(frames) == (rows["augmentation"] == 0).sum()
    # a mirrored row's sample is the env's observation of the mirrored frame
    observed = StackedObservation(frames["pixels"], rows, cfg)(mirrored.clone())
    expected = observation_transforms(cfg, stack=False)(
        TensorDict(pixels=mirror_frames(frames["pixels"][mirrored["source"]]), batch_size=[len(mirrored)])
    )
    assert torch.equal(observed["observation"], expected["observation"])
    assert torch.equal(observed["sensors"], expected["sensors"])
    assert torch.equal(mirrored["action"][:, 0], -frames["action"][mirrored["source"], 0])
    assert torch.equal(mirrored["action"][:, 1:], frames["action"][mirrored["source"], 1:])


def test_mirrored_sensors_are_the_mirrored_cars(driven_episode):
    frames = torch.from_numpy(driven_episode["frame"])
    original, mirrored = read_sensors(frames), read_sensors(mirror_frames(frames))
    assert torch.allclose(mirrored[:, 0], original[:, 0])  # speed
    assert torch.allclose(mirrored[:, [1, 2, 3, 4]], original[:, [2, 1, 4, 3]], atol=1e-3)  # wheels swap sides
    assert torch.allclose(mirrored[:, 5:], -original[:, 5:], atol=1e-3)  # steering, gyroscope change sign
    # the road is flipped, the dashboard is not: the score digits stay where they were
    assert torch.equal(mirror_frames(frames)[:, 84:, :12], frames[:, 84:, :12])
    assert torch.equal(mirror_frames(frames)[:, :84], frames[:, :84].flip(-2))


def test_mirror_matches_the_simulator_for_a_mirrored_turn():
    """Steer left, then (new env, same seed) steer right: the dashboard readings mirror."""
    import gymnasium as gym

    frames = {}
    for steer in (-0.6, 0.6):
        env = gym.make("CarRacing-v3")
        env.reset(seed=VALIDATION_SEED)
        for t in range(45):  # a few steps of turning from standstill-ish: the car barely moves
            frame, *_ = env.step(np.array([0.0 if t < 40 else steer, 0.2, 0.0], dtype=np.float32))
        frames[steer] = torch.from_numpy(frame)
    mirrored_left = read_sensors(mirror_frames(frames[-0.6]))
    right = read_sensors(frames[0.6])
    # the simulator's steering is symmetric: a mirrored left turn reads as the right turn
    assert torch.isclose(mirrored_left[5], right[5], atol=0.02)
    assert torch.isclose(mirrored_left[0], right[0], atol=0.02)


def test_mirror_by_one_gather_equals_the_flips_it_stands_for(driven_episode):
    """mirror_frames gathers by precomputed positions: the same bytes as flipping road and bars, then the ABS redraw."""
    from carbc.learning.augment import _ABS_SWAP, _abs_coverage, _reflect

    frames = torch.cat([torch.from_numpy(driven_episode["frame"][::7]), torch.randint(0, 256, (5, 96, 96, 3))])
    frames = frames.to(torch.uint8)
    mirrored = mirror_frames(frames)
    abs_cols = slice(16, 27)
    expected = _reflect(frames)
    assert torch.equal(mirrored[..., :, : abs_cols.start, :], expected[..., :, : abs_cols.start, :])
    assert torch.equal(mirrored[..., :, abs_cols.stop :, :], expected[..., :, abs_cols.stop :, :])
    assert torch.equal(mirrored[..., :84, abs_cols, :], expected[..., :84, abs_cols, :])
    assert torch.equal(mirror_frames(mirrored[:3])[..., :84, :, :], frames[:3, :84])  # mirroring twice: the road back
    pairs = frames[:62].reshape(2, 31, 96, 96, 3)  # any batch shape
    assert torch.equal(mirror_frames(pairs).reshape(-1, 96, 96, 3), mirrored[:62])
    # the ABS redraw, by its definition: the swapped wheels' full columns weighted by their coverage, rounded
    profiles = torch.stack([frames[:, 84:, c, :].float() for c in ABS_COLUMNS], dim=-3)[:, list(_ABS_SWAP)]
    redrawn = torch.einsum("kc,...krh->...rch", _abs_coverage(), profiles).round().clamp(0, 255).to(torch.uint8)
    assert torch.equal(mirrored[:, 84:, abs_cols, :], redrawn)
    # in place on chosen frames of a batch (the training buffer's way): those dashboards only
    which = torch.tensor([0, 3, 4, len(frames) - 1])
    expected_batch = frames.clone()
    expected_batch[which, 84:] = mirrored[which, 84:]
    assert torch.equal(mirror_dashboards_(frames.clone(), which), expected_batch)
    with pytest.raises(ValueError, match="mirror_dashboards_ takes"):
        mirror_dashboards_(frames[:, :84], which)
    with pytest.raises(IndexError, match="frame indices"):
        mirror_dashboards_(frames.clone(), torch.tensor([len(frames)]))


def test_mirror_actions_only_negate_steering():
    actions = torch.tensor([[0.3, 0.5, 0.0], [-1.0, 0.0, 0.8]])
    assert torch.equal(mirror_actions(actions), torch.tensor([[-0.3, 0.5, 0.0], [1.0, 0.0, 0.8]]))


@pytest.mark.parametrize("transform", [RandomColour(), RandomShift(pixels=3), RandomNoise(std=0.05)])
def test_random_augmentations_change_samples_and_stay_in_range(transform):
    obs = torch.rand(6, 2, 96, 96)
    out = transform(TensorDict(observation=obs.clone(), batch_size=[6]))["observation"]
    assert out.shape == obs.shape and out.min() >= 0 and out.max() <= 1
    assert not torch.equal(out, obs)
    transform.eval()  # a replay buffer does this: augmentation must not switch off
    again = transform(TensorDict(observation=obs.clone(), batch_size=[6]))["observation"]
    assert not torch.equal(again, obs)


def test_shift_keeps_the_dashboard():
    obs = torch.rand(4, 1, 96, 96)
    out = RandomShift(pixels=4)(TensorDict(observation=obs.clone(), batch_size=[4]))["observation"]
    assert torch.equal(out[..., 84:, :], obs[..., 84:, :])


def _shift_one_by_one(obs: torch.Tensor, pixels: int, generator: torch.Generator) -> torch.Tensor:
    """RandomShift as it was: the same draws, then each sample's road cut from its replicate-padded copy."""
    flat = obs.reshape(-1, *obs.shape[-3:])
    padded = torch.nn.functional.pad(flat[..., :84, :], (pixels,) * 4, mode="replicate")
    shifts = torch.randint(0, 2 * pixels + 1, (flat.shape[0], 2), generator=generator)
    out = flat.clone()
    for i, (dy, dx) in enumerate(shifts.tolist()):
        out[i, :, :84, :] = padded[i, :, dy : dy + 84, dx : dx + flat.shape[-1]]
    return out.reshape(obs.shape)


@pytest.mark.parametrize("pixels, shape", [(4, (7, 2, 96, 96)), (1, (3, 5, 1, 96, 96)), (6, (1, 96, 96))])
def test_the_batched_shift_equals_the_per_sample_one(pixels, shape):
    obs = torch.rand(shape, generator=torch.Generator().manual_seed(3))
    transform = RandomShift(pixels=pixels, generator=torch.Generator().manual_seed(5))
    reference = torch.Generator().manual_seed(5)
    for _ in range(3):  # both generators move on alike
        got = transform(TensorDict(observation=obs.clone(), batch_size=shape[:-3]))["observation"]
        assert torch.equal(got, _shift_one_by_one(obs, pixels, reference))
    assert torch.equal(transform.generator.get_state(), reference.get_state())


def test_split_is_by_episode():
    train, val = split_episodes(range(10), 2)
    assert train == list(range(8)) and val == [8, 9]
    with pytest.raises(ValueError, match="val_episodes"):
        split_episodes(range(2), 2)


def test_a_validation_tail_from_each_run_when_episodes_are_too_few():
    """``split_tails``: each episode's last frames validate, as an episode of their own, stacks starting afresh."""
    frames = torch.cat(
        [
            episode_frames(torch.zeros(n, 96, 96, 3, dtype=torch.uint8), torch.zeros(n, 3), torch.zeros(n), e)
            for e, n in enumerate([20, 7, 1])
        ]
    )
    split, train, val = split_tails(frames, 0.1)
    assert train == [0, 1, 2] and val == [3, 4]  # the 1-frame episode only trains
    assert split["episode"].tolist() == [0] * 18 + [3] * 2 + [1] * 6 + [4] + [2]
    assert split["step"].tolist() == [*range(18), 0, 1, *range(6), 0, 0]
    assert split["done"][:, 0].nonzero().squeeze(-1).tolist() == [17, 19, 25, 26, 27]
    assert torch.equal(frames["episode"], torch.tensor([0] * 20 + [1] * 7 + [2], dtype=torch.int32))  # not modified
    rows = build_rows(split, val, [], frame_stack=4)
    assert (
        rows["history"].min() >= 0 and (rows["source"][rows["history"]] >= 18).all()
    )  # never reaches back into training
    assert rows["source"].tolist() == [18, 19, 26]


def test_weighted_sampler_prefers_heavy_rows(env_rollout):
    cfg, td = env_rollout
    frames = _frames_of(td)
    rows = build_rows(frames, [0], [], frame_stack=1)
    weights = torch.full((len(rows),), 1e-3)
    weights[:3] = 1.0
    buffer = make_buffer(rows, frames["pixels"], {**cfg, "frame_stack": 1}, batch_size=64, weights=weights)
    assert (buffer.sample()["index"] < 3).float().mean() > 0.8


def test_keyframe_weights_stress_the_experts_changes_of_action(driven_episode):
    """Rows where the expert's label changes weigh more, as the change; the mean weight is 1; mirrors weigh alike."""
    n = len(driven_episode["action"])
    actions = torch.as_tensor(np.stack(driven_episode["action"]), dtype=torch.float32)
    frames = episode_frames(torch.zeros(n, 96, 96, 3, dtype=torch.uint8), actions, torch.zeros(n), 0)
    frames = torch.cat([frames, episode_frames(frames["pixels"], actions, torch.zeros(n), 1)])
    rows = build_rows(frames, [0, 1], ["mirror"], frame_stack=1)
    weights = keyframe_weights(rows, 1.0)
    torch.testing.assert_close(weights.mean(), torch.tensor(1.0))
    change = torch.zeros(len(rows))
    change[1:] = (rows["action"][1:] - rows["action"][:-1]).abs().sum(-1)
    first = rows["is_init"][:, 0]
    assert first.sum() == 4 and (weights[first] == weights.min()).all()  # no previous step: the least weight
    inside = ~first
    by_change = weights[inside][change[inside].argsort()]
    assert (by_change.diff() >= 0).all()  # more change, more weight
    changed = change > 0.5  # the expert's gas and brake switch on and off
    assert changed.any() and weights[changed].min() > 3 * weights[inside & ~changed].max() / 2
    torch.testing.assert_close(weights[: 2 * n], weights[2 * n :])  # a mirrored copy changes as its source
    assert torch.equal(keyframe_weights(rows, 0.0), torch.ones(len(rows)))
    with pytest.raises(ValueError, match=r"train\.keyframe_weight=-1"):
        keyframe_weights(rows, -1.0)


def test_the_drivers_frame_history_equals_the_envs_stacks(env_rollout):
    """``FrameHistory`` (the driver's, frame by frame) gives ``CatFrames``' stacks, also after a reset."""
    from carbc.sim.history import FrameHistory

    cfg, td = env_rollout
    observe = observation_transforms(cfg, stack=False)
    images = observe(TensorDict(pixels=td["pixels"], batch_size=td.batch_size))["observation"]
    history = FrameHistory(3)
    for episode in range(2):  # the second pass starts after reset(): the stack starts again from its first frame
        history.reset()
        for t in range(len(td)):
            assert torch.equal(history.push(images[t]), td["observation"][t]), (episode, t)


def test_older_dashboards_are_hidden_alike_in_the_env_the_buffer_and_the_driver(env_rollout):
    """env.mask_older_dashboards: every frame of a stack but the newest loses its strip, the same on every side."""
    from carbc.sim.history import FrameHistory

    cfg, plain = env_rollout
    cfg = {**cfg, "mask_older_dashboards": True}
    env = make_env(cfg)
    torch.manual_seed(0)  # the fixture's random actions again: the same episode
    td = env.rollout(30, auto_reset=False, tensordict=env.reset(seed=VALIDATION_SEED))
    assert torch.equal(td["pixels"], plain["pixels"])
    older, newest = td["observation"][:, :2], td["observation"][:, 2:]
    assert (older[..., 84:, :] == 0).all() and torch.equal(older[..., :84, :], plain["observation"][:, :2, :84, :])
    assert torch.equal(newest, plain["observation"][:, 2:]) and newest[..., 84:, 12:].any()
    frames = _frames_of(td)
    for cache in (False, True):
        sample = make_buffer(build_rows(frames, [0], [], 3), frames["pixels"], cfg, batch_size=8, image_cache=cache)
        sample = sample.sample()
        assert torch.equal(sample["observation"], td["observation"][sample["index"]])
    images = observation_transforms(cfg, stack=False)(TensorDict(pixels=td["pixels"], batch_size=td.batch_size))
    history = FrameHistory(3, mask_older_dashboards=True)
    for t in range(len(td)):
        assert torch.equal(history.push(images["observation"][t]), td["observation"][t]), t


def test_training_data_reads_frames_from_the_store_and_trains_as_the_image_cache_does(store_path, tmp_path):
    """No image is copied into RAM: the buffer reads the store's memory map; the cache only changes speed."""
    from tensordict import MemoryMappedTensor

    from carbc.config import compose_config
    from carbc.learning.buffers import make_training_data
    from carbc.learning.policy import make_policy
    from tests.tiny import TINY

    batches = {}
    for cache in (False, True):
        cfg = compose_config("train", [*TINY, f"data.store={store_path}", f"data.image_cache={cache}"])
        torch.manual_seed(0)
        data = make_training_data(cfg, [DemoStore.load(store_path)], make_policy(cfg), torch.Generator().manual_seed(0))
        stack = data.buffer.transform[0]
        assert "pixels" not in data.buffer.storage[:].keys()
        if cache:
            assert stack.pixels is None and stack.images is not None
        else:
            assert stack.images is None
            assert all(isinstance(part, MemoryMappedTensor) for part in stack.pixels.parts)
        batches[cache] = [data.buffer.sample() for _ in range(3)]
    for plain, cached in zip(batches[False], batches[True], strict=True):
        assert "sample_weight" not in plain.keys()  # train.keyframe_weight=0: unweighted
        assert torch.equal(plain["observation"], cached["observation"])
        assert torch.equal(plain["sensors"], cached["sensors"])
        assert torch.equal(plain["action"], cached["action"])
    # data.store=null names an expert store that does not exist: building the buffer never collects it
    cfg = compose_config("train", [*TINY, f"paths.root_dir='{tmp_path}'", "train.keyframe_weight=1"])
    data = make_training_data(cfg, [DemoStore.load(store_path)], make_policy(cfg), torch.Generator().manual_seed(0))
    assert data.manifest()["store"] == str(store_path) and not (tmp_path / "experiments").exists()
    rows = data.buffer.storage[:]
    torch.testing.assert_close(rows["sample_weight"], keyframe_weights(rows, 1.0))
    assert data.buffer.sample()["sample_weight"].shape == (int(cfg.train.batch_size),)


def test_extra_weight_weighs_the_extra_stores_frames_alone(store_path):
    """``data.extra_weight``: every row of an extra store (its mirrored copy too) weighs that much; the store's 1."""
    from carbc.config import compose_config
    from carbc.learning.buffers import make_training_data
    from carbc.learning.policy import make_policy
    from tests.tiny import TINY

    store = DemoStore.load(store_path)
    cfg = compose_config(
        "train", [*TINY, f"data.store={store_path}", f"data.extra_stores=[{store_path}]", "data.extra_weight=3"]
    )
    data = make_training_data(cfg, [store, store], make_policy(cfg), torch.Generator().manual_seed(0))
    rows = data.buffer.storage[:]
    extra = rows["episode"] >= int(store.manifest["episodes"])  # the extra store's episodes come after
    assert extra.any() and (~extra).any()
    assert (rows["sample_weight"][extra] == 3).all() and (rows["sample_weight"][~extra] == 1).all()
    plain = compose_config("train", [*TINY, f"data.store={store_path}", f"data.extra_stores=[{store_path}]"])
    rows = make_training_data(plain, [store, store], make_policy(plain), torch.Generator().manual_seed(0)).buffer
    assert "sample_weight" not in rows.storage[:].keys()  # the default: unweighted, as before


def test_own_stores_train_as_driven_with_their_weight(store_path):
    """``data.own_stores``: every episode trains (none validates), its labels are the store's own
    even when ``data.keys`` relabels the demonstrations, and each of its rows weighs ``data.own_weight``."""
    from carbc.config import compose_config
    from carbc.learning.buffers import make_training_data
    from carbc.learning.policy import make_policy
    from tests.tiny import TINY

    store = DemoStore.load(store_path)
    taught = int(store.manifest["episodes"])
    keys = ["data.keys.lag=3", "data.keys.smooth=5", "augmentation=none"]
    cfg = compose_config(
        "train", [*TINY, *keys, f"data.store={store_path}", f"data.own_stores=[{store_path}]", "data.own_weight=4"]
    )
    data = make_training_data(cfg, [store, store], make_policy(cfg), torch.Generator().manual_seed(0))
    assert data.train_episodes[-taught:] == list(range(taught, 2 * taught)) and max(data.val_episodes) < taught
    rows = data.buffer.storage[:]
    own = rows["episode"] >= taught
    assert own.sum() == len(store.frames) and (rows["sample_weight"][own] == 4).all()
    assert (rows["sample_weight"][~own] == 1).all()
    torch.testing.assert_close(rows["action"][own], store.frames["action"][rows["source"][own] - len(store.frames)])
    relabelled = rows["action"][~own] != store.frames["action"][rows["source"][~own]]
    assert relabelled.any()  # the demonstrations' labels are the keys' (lag, smoothing), the own stores' are not
