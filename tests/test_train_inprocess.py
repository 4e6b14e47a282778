"""Tiny in-process training runs: every head trains, runs are bit-identical, resume continues exactly."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from carbc.learning.checkpoints import LAST
from carbc.learning.policy import Policy
from carbc.learning.trainer import RunState, driving_score, training_device
from tests.tiny import TINY, train_tiny

_train = train_tiny


def _weights(run_dir: Path) -> dict:
    return torch.load(run_dir / LAST, weights_only=True)["network"]


@pytest.mark.parametrize("head", ["classification", "multilabel", "regression"])
def test_every_head_trains_and_drives(store_path, tmp_path, head):
    summary = _train(store_path, tmp_path, f"head={head}", "data.balance=sampler", "env.frame_stack=2")
    assert summary["protocol"] == "tiny" and isinstance(summary["score"], float)
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert {"network", "optimizer", "scheduler", "config", "versions", "data", "git", "machine"} <= set(checkpoint)
    assert checkpoint["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert checkpoint["config"]["head"]["_target_"].endswith(
        {"classification": "ClassCodec", "multilabel": "MultiLabelCodec", "regression": "RegressionCodec"}[head]
    )
    assert (tmp_path / "run_info.json").is_file()


def test_same_config_and_seed_give_bit_identical_weights(store_path, tmp_path):
    _train(store_path, tmp_path / "a", "augmentation=all", "network=strong", *TINY[-4:])
    _train(store_path, tmp_path / "b", "augmentation=all", "network=strong", *TINY[-4:])
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)
    _train(store_path, tmp_path / "c", "augmentation=all", "network=strong", *TINY[-4:], "seed=1")
    assert not all(torch.equal(a[k], v) for k, v in _weights(tmp_path / "c").items())


def test_resume_continues_exactly_where_it_stopped(store_path, tmp_path, capsys):
    common = ("augmentation=all", "train.scheduler=null")
    _train(store_path, tmp_path / "whole", *common)
    _train(store_path, tmp_path / "split", *common, "train.steps=3")  # "interrupted" after step 3
    # another seed: only a real resume (weights, optimiser and RNG restored) can match
    _train(store_path, tmp_path / "split", *common, "resume=true", "seed=99")
    assert "after step 3" in capsys.readouterr().out
    whole, split = _weights(tmp_path / "whole"), _weights(tmp_path / "split")
    assert torch.load(tmp_path / "split" / LAST, weights_only=True)["step"] == 6
    assert all(torch.equal(whole[k], split[k]) for k in whole)


def test_extra_stores_join_the_training_set(store_path, tmp_path):
    """Demonstrations from several stores (e.g. expert + human) train together, episodes renumbered."""
    summary = _train(store_path, tmp_path, f"data.extra_stores=['{store_path}']", "data.val_episodes=1")
    assert isinstance(summary["score"], float)
    data = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["data"]
    assert data["train_episodes"] == [0, 1, 2] and data["val_episodes"] == [3]
    assert [s["store"] for s in data["extra_stores"]] == [str(store_path)]


def test_too_few_episodes_validate_on_the_last_frames_of_each_run(store_path, tmp_path, capsys):
    """``data.val_episodes`` >= the episodes held: the last ``data.val_tail`` of each run validates (said in a line)."""
    summary = _train(store_path, tmp_path, "data.val_episodes=2")
    assert math.isfinite(summary["best_val_loss"])
    out = capsys.readouterr().out
    assert "data.val_episodes=2, but the stores hold 2 episodes: validating on the last 10% of each run instead" in out
    data = torch.load(tmp_path / "checkpoint.pt", weights_only=True)["data"]
    assert data["train_episodes"] == [0, 1] and data["val_episodes"] == [2, 3]  # the two runs' tails


def test_train_device_auto_is_cuda_exactly_when_torch_sees_a_gpu(monkeypatch):
    cfg = OmegaConf.create({"train": {"device": "auto", "deterministic": False}})
    for seen, expected in ((True, "cuda"), (False, "cpu")):
        monkeypatch.setattr(torch.cuda, "is_available", lambda seen=seen: seen)
        assert training_device(cfg) == torch.device(expected)


def test_deterministic_algorithms_change_nothing_on_the_cpu(store_path, tmp_path):
    """``train.deterministic=true`` costs nothing here: CPU training is bit-reproducible either way."""
    _train(store_path, tmp_path / "cpu", "train.device=cpu")
    try:
        _train(store_path, tmp_path / "deterministic", "train.device=cpu", "train.deterministic=true")
    finally:
        torch.use_deterministic_algorithms(False)
    cpu = _weights(tmp_path / "cpu")
    assert all(torch.equal(cpu[k], v) for k, v in _weights(tmp_path / "deterministic").items())


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
@pytest.mark.parametrize("device", ["cuda", "cuda:1"])
def test_a_cuda_device_without_a_gpu_is_one_sentence(store_path, tmp_path, device):
    with pytest.raises(ValueError, match=rf"^train.device={device}, but torch sees no CUDA GPU"):
        _train(store_path, tmp_path, f"train.device={device}")
    assert not (tmp_path / "checkpoint.pt").exists()


def test_an_unknown_device_is_one_sentence(store_path, tmp_path):
    with pytest.raises(ValueError, match=r"^train.device=tpu is not one of auto, cpu, cuda"):
        _train(store_path, tmp_path, "train.device=tpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_run_trained_on_the_gpu_drives_and_resumes_on_the_cpu(store_path, tmp_path):
    from carbc.learning.policy import load_driver

    _train(store_path, tmp_path / "gpu", "train.device=cuda", "train.deterministic=true")
    checkpoint = torch.load(tmp_path / "gpu" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert all(torch.isfinite(v).all() for v in checkpoint["network"].values() if v.is_floating_point())
    driver = load_driver(tmp_path / "gpu")  # on the CPU, as evaluation workers load it
    assert driver.act(torch.zeros(96, 96, 3, dtype=torch.uint8).numpy()).shape == (3,)
    _train(store_path, tmp_path / "gpu", "train.device=cpu", "resume=true", "train.steps=9")
    assert torch.load(tmp_path / "gpu" / LAST, weights_only=True)["step"] == 9


@pytest.mark.parametrize("keep, kept_step", [("best", 2), ("last", 3)])
def test_train_checkpoint_keeps_the_lowest_validation_or_the_latest(tmp_path, keep, kept_step):
    """``train.checkpoint``: ``checkpoint.pt`` holds the lowest validation loss's weights, or the latest ones."""
    network = torch.nn.Linear(2, 1)
    optimizer = torch.optim.SGD(network.parameters(), lr=0.1)
    run = RunState(tmp_path, Policy(None, network, None, None), optimizer, None, torch.Generator(), {}, {}, keep=keep)
    for step, value in [(1, 3.0), (2, 1.0), (3, 2.0)]:
        with torch.no_grad():
            network.bias.fill_(step)  # weights that say which step they are from
        run.save(step, {"loss": value}, value)
    kept = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert kept["step"] == kept_step and float(kept["network"]["bias"]) == kept_step
    assert run.best == 1.0 and torch.load(tmp_path / LAST, weights_only=True)["best"] == 1.0


def test_an_unknown_train_checkpoint_is_one_sentence(store_path, tmp_path):
    with pytest.raises(ValueError, match=r"^train.checkpoint='worst' is not one of best, last, driving$"):
        _train(store_path, tmp_path, "train.checkpoint=worst")
    assert not (tmp_path / "checkpoint.pt").exists()


SELECTION = ("train.checkpoint=driving", "train.selection.count=2", "train.selection.max_steps=30")


def test_train_checkpoint_driving_keeps_the_validation_that_drove_best(store_path, tmp_path):
    """``train.checkpoint=driving``: every validation's weights drive the selection seeds; the best driver is kept."""
    summary = _train(store_path, tmp_path, *SELECTION)
    logged = (tmp_path / "metrics" / "scalars" / "val" / "driving.csv").read_text().split()
    driven = {int(step): float(value) for step, value in (line.split(",") for line in logged)}
    assert list(driven) == [3, 6]  # every validation drove
    best = max(driven.values())
    kept = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert kept["step"] == min(step for step, value in driven.items() if value == best)  # the first of the best
    assert summary["best_driving"] == best == kept["val"]["driving"] and summary["best_val_loss"] is None
    assert math.isfinite(kept["val"]["loss_mse"])  # the validation loss is still measured and kept
    # the kept weights drive the two selection seeds (800000, 800001) to the recorded score again
    protocol = {"seeds": [800000, 800001], "max_steps": 30}
    assert driving_score(tmp_path / "checkpoint.pt", protocol, workers=1) == best
    assert not (tmp_path / RunState.CANDIDATE).exists()


def test_a_resumed_driving_run_keeps_what_the_whole_run_keeps(store_path, tmp_path):
    """``resume=true`` carries the best driving score so far: the split run keeps the whole run's checkpoint."""
    common = (*SELECTION, "train.scheduler=null")  # the schedule's length would follow train.steps
    whole = _train(store_path, tmp_path / "whole", *common)
    _train(store_path, tmp_path / "split", *common, "train.steps=3")
    split = _train(store_path, tmp_path / "split", *common, "resume=true")
    assert split["best_driving"] == whole["best_driving"]
    kept = [torch.load(tmp_path / run / "checkpoint.pt", weights_only=True) for run in ("whole", "split")]
    assert kept[0]["step"] == kept[1]["step"]
    assert all(torch.equal(v, kept[1]["network"][k]) for k, v in kept[0]["network"].items())


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.selection.count=0", r"^train.selection.count=0 must be a whole number >= 1$"),
        ("train.selection.max_steps=-5", r"^train.selection.max_steps=-5 must be a whole number >= 1$"),
        ("train.selection.seeds=[]", r"^train.selection.seeds=\[\] names no episode"),
    ],
)
def test_a_bad_train_selection_is_one_sentence(store_path, tmp_path, override, message):
    with pytest.raises(ValueError, match=message):
        _train(store_path, tmp_path, *SELECTION, override)
    assert not (tmp_path / "checkpoint.pt").exists()
