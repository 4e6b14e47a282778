"""Memory on a trained single frame (``network=gru_residual``): it starts as the frame, trains only its memory,
and drives the same in the env and the plain-numpy driver."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from carbc.evaluation.episodes import run_episode
from carbc.learning.checkpoints import CheckpointError
from carbc.learning.networks import ConvPolicyNet, ResidualMemoryNet
from carbc.learning.policy import RunSpec, load_driver, load_policy
from tests.tiny import drive_gymnasium, train_tiny

RESIDUAL = ["network=gru_residual", "train.sequence_length=4", "network.hidden_size=8"]


@pytest.fixture(scope="module")
def frame_run(store_path, tmp_path_factory) -> Path:
    """A tiny single-frame run (the default network, the tests' small conv stack)."""
    run_dir = tmp_path_factory.mktemp("frame")
    train_tiny(store_path, run_dir)
    return run_dir


@pytest.fixture(scope="module")
def residual_run(store_path, frame_run, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("residual")
    train_tiny(store_path, run_dir, *RESIDUAL, f"train.frame_from='{frame_run}'", "network.window=4")
    return run_dir


def _sequence(module, observations: torch.Tensor) -> torch.Tensor:
    """The scores of ``observations`` [T, ...] as one sequence from a zero state: [T, K]."""
    is_init = torch.zeros(1, len(observations), 1, dtype=torch.bool)
    is_init[0, 0] = True
    batch = TensorDict(observation=observations[None], is_init=is_init, batch_size=[1, len(observations)])
    with torch.no_grad(), set_recurrent_mode(True):
        return module(batch)["scores"][0]


def test_before_training_it_is_the_single_frame():
    """The correction starts at zero: the scores are the frame's, bit for bit, whatever the memory holds."""
    torch.manual_seed(0)
    options = {"channels": [4, 8], "kernels": [5, 3], "strides": [4, 4], "hidden": [16], "batch_norm": True}
    frame = ConvPolicyNet(1, 3, **options).eval()
    network = ResidualMemoryNet(1, 3, hidden_size=8, **options)
    network.frame.load_state_dict(frame.state_dict())
    network.eval()
    observations = torch.rand(6, 1, 96, 96)
    with torch.no_grad():
        assert torch.equal(_sequence(network.tensordict_module(["observation"]), observations), frame(observations))


@torch.no_grad()
def test_with_pedals_from_the_frame_the_memory_steers_only():
    """``pedals_from_frame``: whatever the correction has learned, gas and brake are the frame's own scores."""
    torch.manual_seed(0)
    options = {"channels": [4], "kernels": [5], "strides": [8], "hidden": [8]}
    network = ResidualMemoryNet(1, 3, hidden_size=8, pedals_from_frame=True, pedal_outputs=(1, 2), **options).eval()
    assert network.correction[-1].out_features == 1
    torch.nn.init.normal_(network.correction[-1].weight)  # as if trained
    observations = torch.rand(5, 1, 96, 96)
    scores, frame = _sequence(network.tensordict_module(["observation"]), observations), network.frame(observations)
    assert torch.equal(scores[:, 1:], frame[:, 1:]) and not torch.allclose(scores[:, 0], frame[:, 0])
    with pytest.raises(ValueError, match=r"pedals_from_frame=true needs a head whose gas and brake"):
        ResidualMemoryNet(1, 3, pedals_from_frame=True, pedal_outputs=None, **options)


def test_a_frozen_frame_keeps_its_weights_and_statistics_in_training_mode():
    network = ResidualMemoryNet(
        1, 3, hidden_size=8, channels=[4], kernels=[5], strides=[8], hidden=[8], batch_norm=True
    )
    network.train()
    assert network.training and not network.frame.training  # batch norm statistics are not updated
    assert not any(p.requires_grad for p in network.frame.parameters())
    assert all(p.requires_grad for name, p in network.named_parameters() if not name.startswith("frame."))
    unfrozen = ResidualMemoryNet(1, 3, frozen_frame=False, channels=[4], kernels=[5], strides=[8], hidden=[8])
    assert unfrozen.frame.training and all(p.requires_grad for p in unfrozen.frame.parameters())


def test_training_moves_only_the_memory(frame_run, residual_run):
    """The trained run holds the given frame's tensors unchanged (batch norm buffers included); its memory
    has learned a correction that depends on the past frames."""
    frame = torch.load(frame_run / "checkpoint.pt", weights_only=True)["network"]
    trained = torch.load(residual_run / "checkpoint.pt", weights_only=True)["network"]
    assert frame and all(torch.equal(trained[f"frame.{key}"], value) for key, value in frame.items())
    assert trained["correction.1.weight"].abs().sum() > 0
    policy, cfg = load_policy(residual_run)
    assert cfg["train"]["frame_from"] == str(frame_run)
    observations = torch.rand(4, 1, 96, 96)
    together = _sequence(policy.scores_module, observations)
    alone = torch.cat([_sequence(policy.scores_module, o[None]) for o in observations])
    assert torch.allclose(together[0], alone[0]) and not torch.allclose(together[1:], alone[1:])


def test_fine_tuning_a_residual_run_needs_no_frame_run(store_path, residual_run, tmp_path):
    """``train.init_from`` of a residual run holds its frame: no ``train.frame_from``, and the frame stays frozen."""
    train_tiny(store_path, tmp_path, *RESIDUAL, "network.window=4", f"train.init_from='{residual_run}'")
    before = torch.load(residual_run / "checkpoint.pt", weights_only=True)["network"]
    after = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["network"]
    frame = [key for key in before if key.startswith("frame.")]
    assert frame and all(torch.equal(after[key], before[key]) for key in frame)
    assert not torch.equal(after["correction.1.weight"], before["correction.1.weight"])


def test_it_drives_the_same_in_the_env_and_the_driver(residual_run):
    episode = run_episode((RunSpec(str(residual_run)), 1003, 12, ("action",)))
    actions = drive_gymnasium(load_driver(residual_run), 1003, 12)
    assert np.array_equal(actions, episode.trace["action"])  # one inference path


def _refused(store_path, tmp_path, *overrides) -> str:
    """Training refuses with one sentence (``CheckpointError``) and writes nothing."""
    run_dir = tmp_path / "run"
    with pytest.raises(CheckpointError) as caught:
        train_tiny(store_path, run_dir, *overrides)
    assert "\n" not in str(caught.value) and not list(run_dir.iterdir())
    return str(caught.value)


def test_a_frozen_frame_needs_a_run_to_take_it_from(store_path, tmp_path):
    message = _refused(store_path, tmp_path, *RESIDUAL)
    assert message.startswith("this network adds memory to a trained single-frame policy: give train.frame_from=")


def test_a_frame_run_must_fit(store_path, frame_run, tmp_path):
    """Another network, another head, or a network without a frame: each refused, naming train.frame_from."""
    source = f"train.frame_from='{frame_run}'"
    message = _refused(store_path, tmp_path, source)
    assert message.startswith(f"train.frame_from={frame_run}: this network has no single frame to load;")
    message = _refused(store_path, tmp_path, *RESIDUAL, source, "network.hidden=[32]")
    assert message.startswith(f"train.frame_from={frame_run}: its weights do not fit this network's single frame")
    message = _refused(store_path, tmp_path, *RESIDUAL, source, "head=multilabel")
    assert (
        message.startswith(f"train.frame_from={frame_run}: its head ")
        and "give a run trained with the same head" in message
    )
