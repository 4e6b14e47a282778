"""The recurrent (GRU) policy: sequence sampling, hidden-state resets, training and driving agree."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from carbc.demos.store import DemoStore
from carbc.evaluation.episodes import run_episode
from carbc.learning.buffers import make_buffer
from carbc.learning.networks import RECURRENT_STATE, RECURRENT_WINDOW, RecurrentPolicyNet
from carbc.learning.policy import Driver, RunSpec, build_policy, load_driver, load_policy
from carbc.learning.rows import build_rows, drop_history, trajectories
from tests.tiny import drive_gymnasium, train_tiny

GRU = ["network=gru", "train.sequence_length=4"]


@pytest.fixture(scope="module")
def gru_run(store_path, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("gru")
    train_tiny(store_path, run_dir, *GRU)
    return run_dir


def test_sequences_stay_inside_one_episode_copy(store_path, env_cfg):
    """Every sampled sequence is T consecutive steps of one trajectory (never across episodes or copies)."""
    frames = DemoStore.load(store_path).frames
    rows = build_rows(frames, [0, 1], ["mirror"], frame_stack=1)  # 4 trajectories: 2 episodes x (plain, mirror)
    assert rows["trajectory"].unique().tolist() == [0, 1, 2, 3]
    assert [len(t) for t in trajectories(rows)] == [40, 40, 40, 40]
    buffer = make_buffer(rows, frames["pixels"], env_cfg, batch_size=48, sequence_length=8)
    torch.manual_seed(0)
    starts = set()
    for _ in range(30):
        batch = buffer.sample().reshape(-1, 8)
        assert batch.shape == (6, 8) and batch["observation"].shape == (6, 8, 1, 96, 96)
        for sequence in batch:
            assert (sequence["trajectory"] == sequence["trajectory"][0]).all()
            assert (sequence["augmentation"] == sequence["augmentation"][0]).all()
            assert torch.equal(sequence["step"] - sequence["step"][0], torch.arange(8))
            # SliceSampler marks each slice's first step is_init: the GRU starts it from a zero state
            assert sequence["is_init"][0].item() and not sequence["is_init"][1:].any()
            starts.add(int(sequence["step"][0]))
    assert 0 in starts and max(starts) <= 40 - 8  # episode starts are drawn; no slice runs past an end


def test_sequences_need_whole_slices_and_no_weighted_sampler(store_path, env_cfg):
    frames = DemoStore.load(store_path).frames
    rows = build_rows(frames, [0], [], frame_stack=1)
    with pytest.raises(ValueError, match=r"multiple of train\.sequence_length"):
        make_buffer(rows, frames["pixels"], env_cfg, batch_size=10, sequence_length=4)
    with pytest.raises(ValueError, match=r"data\.balance=sampler"):
        make_buffer(rows, frames["pixels"], env_cfg, batch_size=8, sequence_length=4, weights=torch.ones(len(rows)))


def _steps(module, observations, is_init, state=None, key=RECURRENT_STATE):
    """Run the module one step at a time, carrying the state ``key``; scores [T, K] and the last state."""
    scores = []
    for observation, init in zip(observations, is_init, strict=True):
        step = TensorDict(observation=observation[None], is_init=torch.tensor([[bool(init)]]), batch_size=[1])
        if state is not None:
            step[key] = state
        step = module(step)
        state = step["next", key]
        scores.append(step["scores"][0])
    return torch.stack(scores), state


@torch.no_grad()
@pytest.mark.parametrize("skip", [False, True])
def test_hidden_state_resets_at_episode_start(skip):
    torch.manual_seed(0)
    network = RecurrentPolicyNet(
        1, 3, hidden_size=8, embedding=8, skip=skip, channels=[4], kernels=[5], strides=[8], hidden=[8]
    )
    module = network.tensordict_module(["observation"])
    observations = torch.rand(6, 1, 96, 96)
    first = [True, False, False, False, False, False]
    fresh, _ = _steps(module, observations, first)
    _, carried = _steps(module, torch.rand(5, 1, 96, 96), first[:5])
    assert carried.abs().sum() > 0
    again, _ = _steps(module, observations, first, state=carried)  # is_init wipes the carried state
    assert torch.allclose(fresh, again)
    no_reset, _ = _steps(module, observations, [False] * 6, state=carried)
    assert not torch.allclose(fresh, no_reset)  # the state does carry memory
    # a [1, T] sequence with an episode start in the middle equals two step-by-step episodes
    is_init = torch.tensor([True, False, False, True, False, False])
    sequence = TensorDict(observation=observations[None], is_init=is_init[None, :, None], batch_size=[1, 6])
    with set_recurrent_mode(True):
        together = module(sequence)["scores"][0]
    stepped, _ = _steps(module, observations, is_init.tolist())
    assert torch.allclose(together, stepped, atol=1e-6)


@torch.no_grad()
def test_skip_connection_feeds_the_current_frame_to_the_scores():
    """With ``skip``, the scores read the frame's features beside the memory: silence the memory and they still move."""
    torch.manual_seed(0)
    network = RecurrentPolicyNet(1, 3, hidden_size=8, embedding=6, skip=True, channels=[4], kernels=[5], strides=[8])
    module = network.tensordict_module(["observation"])
    linear = network.output[-1]
    assert linear.in_features == 8 + 6
    linear.weight[:, :8] = 0  # the GRU's columns: what is left is the 1-frame path
    observations = torch.rand(4, 1, 96, 96)
    fresh, _ = _steps(module, observations, [True] * 4)
    carried, _ = _steps(module, observations, [True, False, False, False])
    assert torch.allclose(fresh, carried)  # memory no longer matters ...
    assert not torch.allclose(fresh[0], fresh[1])  # ... but the frame does
    expected = linear(torch.nn.functional.leaky_relu(torch.cat([torch.zeros(4, 8), network.encoder(observations)], -1)))
    assert torch.allclose(fresh, expected, atol=1e-6)


def _sequence_scores(module, observations):
    """The scores of ``observations`` [T, ...] as one training sequence from a zero state: [T, K]."""
    is_init = torch.zeros(1, len(observations), 1, dtype=torch.bool)
    is_init[:, 0] = True
    sequence = TensorDict(observation=observations[None], is_init=is_init, batch_size=[1, len(observations)])
    with set_recurrent_mode(True):
        return module(sequence)["scores"][0]


@torch.no_grad()
def test_windowed_memory_drives_as_training_sequences_see_the_frames():
    """With ``window=W`` step t scores as the W-th step of a training sequence over the last W frames; the weights,
    the training path and, within the first W steps, the driving are those of the carried state."""
    torch.manual_seed(0)
    options = {"hidden_size": 8, "embedding": 8, "channels": [4], "kernels": [5], "strides": [8], "hidden": [8]}
    carried = RecurrentPolicyNet(1, 3, **options)
    windowed = RecurrentPolicyNet(1, 3, window=3, **options)
    windowed.load_state_dict(carried.state_dict())  # the same parameter names: old checkpoints load
    assert windowed.state_key == RECURRENT_WINDOW and carried.state_key == RECURRENT_STATE
    module, reference = windowed.tensordict_module(["observation"]), carried.tensordict_module(["observation"])
    observations = torch.rand(7, 1, 96, 96)
    first = [True] + [False] * 6
    scores, window = _steps(module, observations, first, key=RECURRENT_WINDOW)
    assert window.shape == (1, 3, 8 + 1)
    carried_scores, _ = _steps(reference, observations, first)
    assert torch.allclose(scores[:3], carried_scores[:3], atol=1e-6)  # the window still holds the whole episode
    assert not torch.allclose(scores[3:], carried_scores[3:])  # then it forgets what carrying keeps
    for t in range(7):
        expected = _sequence_scores(reference, observations[max(0, t - 2) : t + 1])[-1]
        assert torch.allclose(scores[t], expected, atol=1e-6)
    # a new episode empties the window, whatever it held
    again, _ = _steps(module, observations, first, state=window, key=RECURRENT_WINDOW)
    assert torch.allclose(again, scores)
    # training runs the GRU itself
    assert torch.allclose(_sequence_scores(module, observations), _sequence_scores(reference, observations))
    # a batch of envs at different steps of their episodes, as one module call
    batch = TensorDict(observation=observations[:2], is_init=torch.tensor([[True], [False]]), batch_size=[2])
    batch[RECURRENT_WINDOW] = torch.cat([torch.zeros(1, 3, 9), window])
    batch = module(batch)
    assert torch.allclose(batch["scores"][0], scores[0], atol=1e-6)
    frames_kept = torch.cat([observations[5:7], observations[1:2]])
    assert torch.allclose(batch["scores"][1], _sequence_scores(reference, frames_kept)[-1], atol=1e-6)


def _sequence_of(module, observations, sensors):
    """Scores [T, K] of one training sequence from a zero state, with the frames' ``sensors`` [T, 7]."""
    is_init = torch.zeros(1, len(observations), 1, dtype=torch.bool)
    is_init[:, 0] = True
    sequence = TensorDict(
        observation=observations[None], sensors=sensors[None], is_init=is_init, batch_size=[1, len(observations)]
    )
    with set_recurrent_mode(True):
        return module(sequence)["scores"][0]


@torch.no_grad()
def test_a_road_only_memory_remembers_no_dashboard():
    """``memory_dashboard=False``: no dashboard pixel reaches the scores, the current sensors do and past ones do
    not, and the road of past frames still does (the memory works)."""
    torch.manual_seed(0)
    options = {"hidden_size": 8, "embedding": 8, "channels": [4], "kernels": [5], "strides": [8], "hidden": [8]}
    network = RecurrentPolicyNet(1, 3, memory_dashboard=False, **options)
    assert network.use_sensors and network.output[0].in_features == 8 + 7
    module = network.tensordict_module(["observation", "sensors"])
    observations, sensors = torch.rand(5, 1, 96, 96), torch.rand(5, 7) * 2 - 1
    scores = _sequence_of(module, observations, sensors)
    other_dashboards = observations.clone()
    other_dashboards[..., 84:, :] = torch.rand(5, 1, 12, 96)
    assert torch.equal(_sequence_of(module, other_dashboards, sensors), scores)
    past_sensors = sensors.clone()
    past_sensors[:4] = 0  # only the newest step's sensors kept
    assert torch.equal(_sequence_of(module, observations, past_sensors)[-1], scores[-1])
    now = sensors.clone()
    now[-1, 0] += 1.0  # the current speed
    assert not torch.allclose(_sequence_of(module, observations, now)[-1], scores[-1])
    other_road = observations.clone()
    other_road[0, :, :84] = torch.rand(1, 84, 96)
    assert not torch.allclose(_sequence_of(module, other_road, sensors)[-1], scores[-1])
    # the default memory sees the dashboard
    seeing = RecurrentPolicyNet(1, 3, **options).tensordict_module(["observation"])
    assert not torch.allclose(_sequence_scores(seeing, other_dashboards), _sequence_scores(seeing, observations))


def test_a_road_only_memory_trains_and_drives_as_it_rolls_out(store_path, tmp_path):
    """Trained with ``network.memory_dashboard=false`` (and a window), the env rollout and the plain-numpy
    driver, each reading the sensors from the frame, drive the same."""
    train_tiny(store_path, tmp_path, *GRU, "network.memory_dashboard=false", "network.window=4")
    policy, cfg = load_policy(tmp_path)
    assert cfg["network"]["memory_dashboard"] is False and policy.network.use_sensors
    episode = run_episode((RunSpec(str(tmp_path)), 1003, 12, ("action",)))
    actions = drive_gymnasium(load_driver(tmp_path), 1003, 12)
    assert np.array_equal(actions, episode.trace["action"])  # one inference path


@torch.no_grad()
@pytest.mark.parametrize("head", ["regression", "multilabel", "mixture"])
def test_pedals_from_the_frame_forget_the_past_and_the_steering_remembers(env_cfg, head):
    """``pedals_from_frame``: the head's gas and brake scores depend on the current frame alone, the
    other scores (the steering's) on the past frames too, and the scores keep the head's layout."""
    torch.manual_seed(0)
    network_cfg = {
        "_target_": "carbc.learning.networks.RecurrentPolicyNet",
        "pedals_from_frame": True,
        "hidden_size": 8,
        "embedding": 8,
        "channels": [4],
        "kernels": [5],
        "strides": [8],
        "hidden": [8],
    }
    head_cfg = {
        "_target_": {
            "regression": "carbc.learning.codecs.RegressionCodec",
            "multilabel": "carbc.learning.codecs.MultiLabelCodec",
            "mixture": "carbc.learning.codecs.MixtureCodec",
        }[head]
    }
    if head == "mixture":
        head_cfg["over"] = "steer"
    policy = build_policy({**env_cfg, "frame_stack": 1}, network_cfg, head_cfg)
    pedals = list(policy.codec.pedal_outputs)
    steering = [i for i in range(policy.codec.num_outputs) if i not in pedals]
    observations = torch.rand(5, 1, 96, 96)
    scores = _sequence_scores(policy.scores_module, observations)
    assert scores.shape == (5, policy.codec.num_outputs)
    other_past = observations.clone()
    other_past[:4] = torch.rand(4, 1, 96, 96)
    changed = _sequence_scores(policy.scores_module, other_past)
    assert torch.equal(changed[-1, pedals], scores[-1, pedals])
    assert not torch.allclose(changed[-1, steering], scores[-1, steering])
    network = policy.network
    frame_pedals = network.frame_output(network.encoder(observations[-1:]))[0]
    assert torch.allclose(scores[-1, pedals], frame_pedals)


def test_pedals_from_the_frame_need_their_own_scores(env_cfg):
    network_cfg = {"_target_": "carbc.learning.networks.RecurrentPolicyNet", "pedals_from_frame": True}
    with pytest.raises(ValueError, match=r"pedals_from_frame=true needs a head whose gas and brake"):
        build_policy(env_cfg, network_cfg, {"_target_": "carbc.learning.codecs.ClassCodec"})
    with pytest.raises(ValueError, match=r"needs network\.memory_dashboard=true"):
        build_policy(
            env_cfg, {**network_cfg, "memory_dashboard": False}, {"_target_": "carbc.learning.codecs.RegressionCodec"}
        )


def test_pedals_from_the_frame_train_and_drive_as_they_roll_out(store_path, tmp_path):
    """Trained with ``network.pedals_from_frame=true`` (and a window), the env rollout and the plain-numpy
    driver drive the same."""
    train_tiny(store_path, tmp_path, *GRU, "network.pedals_from_frame=true", "network.window=4")
    policy, cfg = load_policy(tmp_path)
    assert cfg["network"]["pedals_from_frame"] is True and policy.network.pedal_outputs == [1, 2]
    episode = run_episode((RunSpec(str(tmp_path)), 1003, 12, ("action",)))
    actions = drive_gymnasium(load_driver(tmp_path), 1003, 12)
    assert np.array_equal(actions, episode.trace["action"])  # one inference path


@pytest.mark.parametrize("window", [0, -2, True, 2.5, "16"])
def test_window_must_be_a_positive_frame_count(window):
    with pytest.raises(ValueError, match=rf"^network.window={window} must be a number of frames >= 1"):
        RecurrentPolicyNet(1, 3, window=window, channels=[4], kernels=[5], strides=[8])


def test_gru_input_is_normalised_whatever_the_features_scale():
    """Large conv features would saturate the GRU's gates (every output one constant): they are layer-normalised."""
    torch.manual_seed(0)
    network = RecurrentPolicyNet(1, 3, hidden_size=8, embedding=16, channels=[4], kernels=[5], strides=[8], hidden=[8])
    module = network.tensordict_module(["observation"])
    for scale in (1.0, 1000.0):
        step = TensorDict(
            observation=scale * torch.rand(5, 1, 96, 96), is_init=torch.ones(5, 1, dtype=torch.bool), batch_size=[5]
        )
        embedding = module(step)["embedding"]
        assert torch.allclose(embedding.mean(-1), torch.zeros(5), atol=1e-4)
        assert torch.allclose(embedding.std(-1, unbiased=False), torch.ones(5), atol=1e-2)


def test_rollout_primes_and_carries_the_state(gru_run, env_cfg):
    """In the env, the state starts at zero on reset and changes as the episode goes on."""
    episode = run_episode((RunSpec(str(gru_run)), 1000, 12, ("scores", "action")))
    policy, cfg = load_policy(gru_run)
    assert policy.recurrent and cfg["network"]["_target_"].endswith("RecurrentPolicyNet")
    from carbc.sim.env import make_env

    env = make_env(cfg["env"], extra_transforms=policy.env_transforms())
    with torch.no_grad():
        rollout = env.rollout(12, policy.actor, auto_reset=False, tensordict=env.reset(seed=1000))
    env.close()
    assert rollout["is_init"][0].item() and not rollout["is_init"][1:].any()
    assert rollout[RECURRENT_STATE][0].abs().sum() == 0
    assert rollout[RECURRENT_STATE][1:].abs().sum(dim=(-2, -1)).gt(0).all()
    assert torch.equal(rollout["next", RECURRENT_STATE][:-1], rollout[RECURRENT_STATE][1:])
    assert np.allclose(episode.trace["action"], rollout["action"].numpy())
    # the same episode as one training sequence gives the same scores as driving step by step
    with torch.no_grad(), set_recurrent_mode(True):
        sequence = policy.scores_module(rollout.select("observation", "is_init").unsqueeze(0))
    assert torch.allclose(sequence["scores"][0], rollout["scores"], atol=1e-5)


def test_load_driver_carries_and_resets_the_state(gru_run):
    """The plain-numpy driver drives exactly as the TorchRL rollout, and reset() forgets the episode."""
    episode = run_episode((RunSpec(str(gru_run)), 1001, 15, ("action",)))
    driver, env = load_driver(gru_run), gym.make("CarRacing-v3")
    # the second episode repeats the first only if reset() clears the hidden state
    actions = [drive_gymnasium(driver, 1001, 15, env) for _ in range(2)]
    env.close()
    assert driver.state is not None
    assert np.array_equal(actions[0], episode.trace["action"])  # one inference path
    assert np.array_equal(actions[0], actions[1])


def test_windowed_rollout_and_driver_agree(gru_run):
    """A trained GRU driven with ``network.window``: the env primes an empty window, the rollout carries it, each
    step scores as a training sequence over the last frames, and the plain-numpy driver drives the same."""
    from carbc.sim.env import make_env

    trained, cfg = load_policy(gru_run)
    policy = build_policy(cfg["env"], {**cfg["network"], "window": 4}, cfg["head"])
    policy.network.load_state_dict(trained.network.state_dict())
    policy.network.eval()
    env = make_env(cfg["env"], extra_transforms=policy.env_transforms())
    with torch.no_grad():
        rollout = env.rollout(10, policy.actor, auto_reset=False, tensordict=env.reset(seed=1002))
    env.close()
    assert rollout[RECURRENT_WINDOW][0].abs().sum() == 0
    assert torch.equal(rollout["next", RECURRENT_WINDOW][:-1], rollout[RECURRENT_WINDOW][1:])
    assert rollout["next", RECURRENT_WINDOW][:, :, -1].sum(-1).tolist() == [1, 2, 3, 4, 4, 4, 4, 4, 4, 4]
    with torch.no_grad():
        for t in (2, 9):
            frames = rollout["observation"][max(0, t - 3) : t + 1]
            expected = _sequence_scores(trained.scores_module, frames)[-1]
            assert torch.allclose(rollout["scores"][t], expected, atol=1e-5)
    actions = drive_gymnasium(Driver(policy, cfg["env"]), 1002, 10)
    assert np.allclose(actions, rollout["action"].numpy(), atol=1e-5)


def test_window_leaves_training_alone(gru_run, store_path, tmp_path):
    """``network.window`` changes only how the policy drives: training with it gives the same weights."""
    train_tiny(store_path, tmp_path, *GRU, "network.window=4")
    windowed = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert windowed["config"]["network"]["window"] == 4
    carried = torch.load(gru_run / "checkpoint.pt", weights_only=True)["network"]
    assert windowed["network"].keys() == carried.keys()
    assert all(torch.equal(windowed["network"][k], carried[k]) for k in carried)


def test_keyframe_weighting_reaches_the_sequences_loss(gru_run, store_path, tmp_path):
    """``train.keyframe_weight`` weights each step of the ``[B, T]`` sequences: other weights than without it."""
    train_tiny(store_path, tmp_path, *GRU, "train.keyframe_weight=1")
    weighted = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["network"]
    plain = torch.load(gru_run / "checkpoint.pt", weights_only=True)["network"]
    assert weighted.keys() == plain.keys()
    assert not all(torch.equal(weighted[k], plain[k]) for k in plain)


def test_history_dropout_cuts_sequences_at_random_steps():
    """Each step is also marked ``is_init`` with the probability; sequence starts stay marked; seeded draws repeat."""
    is_init = torch.zeros(2000, 4, 1, dtype=torch.bool)
    is_init[:, 0] = True

    def cut(probability, seed=0):
        batch = TensorDict(is_init=is_init.clone(), batch_size=[2000, 4])
        return drop_history(batch, probability, torch.Generator().manual_seed(seed))["is_init"]

    assert torch.equal(cut(0.0), is_init)
    half = cut(0.5)
    assert half[:, 0].all() and abs(half[:, 1:].float().mean().item() - 0.5) < 0.03
    assert torch.equal(half, cut(0.5)) and not torch.equal(half, cut(0.5, seed=1))


@torch.no_grad()
def test_a_cut_sequence_remembers_nothing_before_the_cut():
    """Where history dropout marks a step, the GRU's scores from there on are those of a sequence starting there."""
    torch.manual_seed(0)
    module = RecurrentPolicyNet(1, 3, hidden_size=16, embedding=16, channels=[4], kernels=[5], strides=[4], hidden=[8])
    module = module.tensordict_module(["observation"]).eval()
    observations = torch.rand(6, 1, 96, 96)
    is_init = torch.zeros(1, 6, 1, dtype=torch.bool)
    is_init[:, [0, 3]] = True
    sequence = TensorDict(observation=observations[None], is_init=is_init, batch_size=[1, 6])
    with set_recurrent_mode(True):
        scores = module(sequence)["scores"][0]
    assert torch.allclose(scores[3:], _sequence_scores(module, observations[3:]), atol=1e-6)
    assert not torch.allclose(scores[:3], _sequence_scores(module, observations[1:4]), atol=1e-3)


def test_history_dropout_reaches_the_training_sequences(gru_run, store_path, tmp_path):
    """``train.history_dropout`` changes what the GRU trains on: other weights than without it."""
    train_tiny(store_path, tmp_path, *GRU, "train.history_dropout=0.5")
    cut = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["network"]
    plain = torch.load(gru_run / "checkpoint.pt", weights_only=True)["network"]
    assert not all(torch.equal(cut[k], plain[k]) for k in plain)


@pytest.mark.parametrize("dropout", ["0", "0.5"])
def test_recurrent_training_resumes_exactly(store_path, tmp_path, dropout):
    """Sequences and history dropout draw from the saved RNG: a run interrupted and resumed matches a whole one."""
    common = (*GRU, "train.scheduler=null", f"train.history_dropout={dropout}")
    train_tiny(store_path, tmp_path / "whole", *common)
    train_tiny(store_path, tmp_path / "split", *common, "train.steps=3")
    train_tiny(store_path, tmp_path / "split", *common, "resume=true", "seed=5")
    whole = torch.load(tmp_path / "whole" / "last.pt", weights_only=True)["network"]
    split = torch.load(tmp_path / "split" / "last.pt", weights_only=True)["network"]
    assert all(torch.equal(whole[k], split[k]) for k in whole)
