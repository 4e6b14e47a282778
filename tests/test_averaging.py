"""The weights' averages: the moving one (``train.ema_decay``) and a fine-tuning's share (``train.interpolate``)."""

from __future__ import annotations

import pytest
import torch

from carbc.learning.averaging import WeightAverage, interpolate
from carbc.learning.checkpoints import CHECKPOINT, LAST, CheckpointError
from tests.tiny import train_tiny


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4))


def test_the_average_follows_the_warmed_up_decay_and_copies_integer_buffers():
    net = _net()
    average = WeightAverage(net, decay=0.9)
    expected = net[0].weight.detach().clone()
    for n in range(30):
        with torch.no_grad():
            net[0].weight.add_(1.0)  # a known trajectory of weights
        net.train()(torch.randn(5, 3))  # batch norm's running statistics and step count move
        keep = min(0.9, (1 + n) / (10 + n))
        assert average.current_decay() == pytest.approx(keep)
        average.update(net)
        expected = keep * expected + (1 - keep) * net[0].weight.detach()
    torch.testing.assert_close(average.weights["0.weight"], expected)
    assert not torch.equal(average.weights["0.weight"], net[0].weight)  # it lags behind the weights
    assert int(average.weights["1.num_batches_tracked"]) == 30  # copied, not averaged
    assert not torch.equal(average.weights["1.running_mean"], net[1].running_mean)  # averaged


def test_applied_swaps_the_average_in_and_the_weights_back():
    net = _net()
    average = WeightAverage(net, decay=0.5)
    with torch.no_grad():
        net[0].weight.mul_(3.0)
    average.update(net)
    own = {key: value.clone() for key, value in net.state_dict().items()}
    with average.applied(net):
        assert torch.equal(net[0].weight, average.weights["0.weight"])
    assert all(torch.equal(value, own[key]) for key, value in net.state_dict().items())


@pytest.mark.parametrize("decay", [1.0, -0.1, "high", True])
def test_a_bad_decay_is_one_sentence(store_path, tmp_path, decay):
    with pytest.raises(ValueError, match=r"^train.ema_decay=.* must be a number in \[0, 1\)"):
        train_tiny(store_path, tmp_path, f"train.ema_decay={decay}")
    assert not (tmp_path / CHECKPOINT).exists()


def test_a_run_validates_and_keeps_the_average_and_resumes_it_exactly(store_path, tmp_path, capsys):
    common = ("train.ema_decay=0.9", "train.checkpoint=last", "train.scheduler=null", "augmentation=all")
    train_tiny(store_path, tmp_path / "whole", *common)
    kept = torch.load(tmp_path / "whole" / CHECKPOINT, weights_only=True)["network"]
    last = torch.load(tmp_path / "whole" / LAST, weights_only=True)
    assert last["average"]["updates"] == 6 and last["average"]["decay"] == 0.9
    assert all(torch.equal(kept[key], value) for key, value in last["average"]["weights"].items())
    assert not torch.equal(kept["head.2.weight"], last["network"]["head.2.weight"])  # driven: the average

    train_tiny(store_path, tmp_path / "split", *common, "train.steps=3")
    train_tiny(store_path, tmp_path / "split", *common, "resume=true", "seed=99")  # only a real resume can match
    assert "after step 3" in capsys.readouterr().out
    split = torch.load(tmp_path / "split" / CHECKPOINT, weights_only=True)["network"]
    assert all(torch.equal(kept[key], split[key]) for key in kept)

    train_tiny(store_path, tmp_path / "plain", *common[1:])  # the same run, unaveraged
    plain = torch.load(tmp_path / "plain" / CHECKPOINT, weights_only=True)["network"]
    assert not torch.equal(plain["head.2.weight"], kept["head.2.weight"])


def test_resuming_with_another_decay_is_one_sentence(store_path, tmp_path):
    train_tiny(store_path, tmp_path, "train.ema_decay=0.9", "train.steps=3")
    with pytest.raises(CheckpointError, match=r"trained with train.ema_decay=0.9, this config has train.ema_decay=0;"):
        train_tiny(store_path, tmp_path, "resume=true")


# ------------------------------------------------------------------ a fine-tuning's share (train.interpolate)
def test_interpolate_moves_float_tensors_by_the_share_and_takes_integer_buffers_from_the_end():
    start, end = _net().state_dict(), _net().state_dict()
    end = {k: v + 2 if v.is_floating_point() else v + 7 for k, v in end.items()}
    mixed = interpolate(start, end, 0.25)
    torch.testing.assert_close(mixed["0.weight"], start["0.weight"] + 0.5)
    torch.testing.assert_close(mixed["1.running_var"], start["1.running_var"] + 0.5)
    assert int(mixed["1.num_batches_tracked"]) == int(end["1.num_batches_tracked"])
    with pytest.raises(ValueError, match="not of one network"):
        interpolate(start, {"0.weight": end["0.weight"]}, 0.5)


def test_a_fine_tuning_keeps_its_share_of_the_change_and_resumes_from_the_tuned_weights(store_path, tmp_path):
    train_tiny(store_path, tmp_path / "base")
    tuning = (f"train.init_from='{tmp_path / 'base'}'", "train.checkpoint=last", "train.scheduler=null", "seed=3")
    train_tiny(store_path, tmp_path / "tuned", *tuning)
    train_tiny(store_path, tmp_path / "half", *tuning, "train.interpolate=0.5")
    base, end, mid = (
        torch.load(tmp_path / name / CHECKPOINT, weights_only=True)["network"] for name in ("base", "tuned", "half")
    )
    for key, value in end.items():
        if value.is_floating_point():
            torch.testing.assert_close(mid[key], base[key] + 0.5 * (value - base[key]))
        else:
            assert torch.equal(mid[key], value)
    assert not torch.equal(mid["head.2.weight"], end["head.2.weight"])
    last = torch.load(tmp_path / "half" / LAST, weights_only=True)["network"]
    assert all(torch.equal(last[key], value) for key, value in end.items())  # resume=true goes on from the tuned


@pytest.mark.parametrize(("value", "message"), [(0, "must be a number in \\(0, 1\\]"), (0.5, "needs train.init_from")])
def test_a_bad_share_is_one_sentence(store_path, tmp_path, value, message):
    with pytest.raises(ValueError, match=rf"^train.interpolate={value}.* {message}"):
        train_tiny(store_path, tmp_path, f"train.interpolate={value}")
    assert not (tmp_path / CHECKPOINT).exists()
