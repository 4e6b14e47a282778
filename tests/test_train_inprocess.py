"""Tiny in-process training runs: every head trains, runs are bit-identical, resume continues exactly."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from carbc.collect import collect_expert
from carbc.config import compose_config, group_dict
from carbc.data import DemoStore
from carbc.train import LAST, run_training

TINY = ["train.steps=6", "train.eval_every=3", "train.log_every=2", "train.batch_size=8", "data.val_episodes=1",
        "protocol.name=tiny", "protocol.seeds=[1000]", "protocol.max_steps=10", "workers=1",
        "network.channels=[4,8]", "network.kernels=[5,3]", "network.strides=[4,4]", "network.hidden=[16]"]


@pytest.fixture(scope="module")
def store_path(tmp_path_factory) -> Path:
    cfg = compose_config("train")
    episodes = collect_expert(group_dict(cfg, "env"), group_dict(cfg, "expert"), [100000, 100001], 40, workers=1)
    path = tmp_path_factory.mktemp("demos") / "tiny"
    DemoStore.write(path, episodes, info={"source": "expert"})
    return path


def _train(store_path: Path, run_dir: Path, *overrides: str) -> dict:
    cfg = compose_config("train", [*TINY, f"data.store={store_path}", f"paths.root_dir={run_dir}", *overrides])
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_training(cfg, run_dir)


def _weights(run_dir: Path) -> dict:
    return torch.load(run_dir / LAST, weights_only=True)["network"]


@pytest.mark.parametrize("head", ["classification", "multilabel", "regression"])
def test_every_head_trains_and_drives(store_path, tmp_path, head):
    summary = _train(store_path, tmp_path, f"head={head}", "data.balance=sampler", "env.frame_stack=2")
    assert summary["protocol"] == "tiny" and isinstance(summary["score"], float)
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert {"network", "optimizer", "scheduler", "config", "versions", "data", "git"} <= set(checkpoint)
    assert checkpoint["config"]["head"]["_target_"].endswith(
        {"classification": "ClassCodec", "multilabel": "MultiLabelCodec", "regression": "RegressionCodec"}[head])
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
