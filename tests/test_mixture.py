"""The Gaussian-mixture head: its likelihood, its K=1 case, and that it keeps two modes apart where MSE cannot."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from carbc.evaluation.episodes import run_episode
from carbc.learning.codecs import MixtureCodec, RegressionCodec
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import RunSpec, build_codec, load_driver
from tests.tiny import drive_gymnasium, train_tiny


def _loss(codec, scores: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    network = TensorDictModule(nn.Identity(), in_keys=["observation"], out_keys=["scores"])
    batch = TensorDict(observation=scores, action=actions, batch_size=scores.shape[:1])
    return CloningLoss(network, codec, reduction="none")(batch)


def test_nll_is_the_mixture_density_written_out():
    torch.manual_seed(0)
    codec = MixtureCodec(components=3, min_std=0.05, over="action")
    scores, actions = torch.randn(6, 21), torch.rand(6, 3) * torch.tensor([2.0, 1.0, 1.0]) - torch.tensor([1.0, 0, 0])
    logits, means, stds = codec.parameters(scores)
    weights = logits.softmax(-1)
    density = (
        weights
        * torch.exp(-0.5 * (((actions[:, None] - means) / stds) ** 2)).prod(-1)
        / ((2 * math.pi) ** 1.5 * stds.prod(-1))
    ).sum(-1)
    out = _loss(codec, scores, actions)
    assert torch.allclose(out["loss_nll"], -density.log(), atol=1e-4)
    assert torch.allclose(out["loss_nll"], -codec.distribution(scores).log_prob(actions))
    assert (
        (stds >= 0.05).all() and (means[..., 0].abs() < 1).all() and ((means[..., 1:] > 0) & (means[..., 1:] < 1)).all()
    )


def test_one_component_is_a_diagonal_gaussian():
    torch.manual_seed(1)
    codec = MixtureCodec(components=1, over="action")
    scores, actions = torch.randn(5, 7), torch.rand(5, 3)
    _, means, stds = codec.parameters(scores)
    gaussian = torch.distributions.Normal(means[:, 0], stds[:, 0]).log_prob(actions).sum(-1)
    assert torch.allclose(_loss(codec, scores, actions)["loss_nll"], -gaussian, atol=1e-5)
    for decode in ("mode", "mean"):  # one component: the most likely mean is the mean
        codec.decode = decode
        assert torch.allclose(codec.scores_to_action(scores), means[:, 0])


def _fit(codec, actions: torch.Tensor, steps: int = 300) -> nn.Module:
    """Fit a tiny network on a constant input: what it can output is all the data tells it."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(1, 32), nn.Tanh(), nn.Linear(32, codec.num_outputs))
    loss = CloningLoss(TensorDictModule(net, in_keys=["observation"], out_keys=["scores"]), codec)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    batch = TensorDict(observation=torch.ones(len(actions), 1), action=actions, batch_size=[len(actions)])
    for _ in range(steps):
        optimizer.zero_grad()
        loss(batch)[loss.loss_key].backward()
        optimizer.step()
    return net


@pytest.mark.slow
@pytest.mark.parametrize("over", ["steer", "action"])
def test_the_mixture_keeps_two_modes_where_mse_averages_them(over):
    """Half the demonstrations steer -0.6, half +0.6 at the same frame."""
    generator = torch.Generator().manual_seed(0)
    steer = torch.where(torch.rand(128, generator=generator) < 0.5, -0.6, 0.6)
    actions = torch.stack(
        [steer + 0.02 * torch.randn(128, generator=generator), torch.full((128,), 0.3), torch.zeros(128)], dim=-1
    ).clamp(-1, 1)
    one, mixture = torch.ones(1, 1), MixtureCodec(components=3, over=over)
    mse_net, mixture_net = _fit(RegressionCodec(), actions), _fit(mixture, actions)
    with torch.no_grad():
        mse = RegressionCodec().scores_to_action(mse_net(one))[0]
        scores = mixture_net(one)
        logits, means, _ = mixture.parameters(scores)
        action = mixture.scores_to_action(scores)[0]
    assert abs(float(mse[0])) < 0.15  # MSE lands between the modes: an action nobody demonstrated
    assert abs(abs(float(action[0])) - 0.6) < 0.1  # the mixture drives one of the demonstrated modes
    weights, steers = logits.softmax(-1)[0], means[0, :, 0]
    for mode in (-0.6, 0.6):  # both modes carry weight
        assert weights[(steers - mode).abs() < 0.1].sum() > 0.3
    mixture.decode = "mean"
    assert abs(float(mixture.scores_to_action(scores)[0, 0])) < 0.15  # its mean is MSE's answer


def test_the_steering_mixture_with_pedals_by_cross_entropy():
    """``over="steer"``: a 1-D mixture's NLL plus the pedals' BCE or MSE; the pedals decode as their sigmoids."""
    torch.manual_seed(2)
    codec = MixtureCodec(components=3, min_std=0.05, over="steer", pedals="bce", pedal_weight=1.0)
    assert codec.num_outputs == 11
    scores = torch.randn(6, 11)
    actions = torch.stack([torch.rand(6) * 2 - 1, (torch.rand(6) > 0.5).float(), 0.8 * (torch.rand(6) > 0.7)], -1)
    logits, means, stds = codec.parameters(scores)
    assert means.shape == stds.shape == (6, 3, 1)
    weights = logits.softmax(-1)
    steer = actions[:, :1]
    density = (
        weights
        * torch.exp(-0.5 * ((steer - means[..., 0]) / stds[..., 0]) ** 2)
        / (math.sqrt(2 * math.pi) * stds[..., 0])
    ).sum(-1)
    p = scores[:, -2:].sigmoid()
    bce = -(actions[:, 1:] * p.log() + (1 - actions[:, 1:]) * (1 - p).log()).sum(-1)
    assert torch.allclose(_loss(codec, scores, actions)["loss_nll"], -density.log() + bce, atol=1e-4)
    for decode in ("mode", "mean", "sample"):
        codec.decode = decode
        assert torch.allclose(codec.scores_to_action(scores)[:, 1:], p)
    codec.pedals = "mse"  # the regression head's pedal loss
    mse = (p - actions[:, 1:]).square().sum(-1)
    assert torch.allclose(_loss(codec, scores, actions)["loss_nll"], -density.log() + mse, atol=1e-4)
    codec.pedal_weight = 300.0  # only the pedals' term is weighted
    assert torch.allclose(_loss(codec, scores, actions)["loss_nll"], -density.log() + 300 * mse, atol=1e-3)


def test_beta_nll_weights_each_sample_by_its_variance():
    """β-NLL: the NLL times the (detached) mixture variance^β; at β = 1 one component's mean gets MSE's gradient."""
    torch.manual_seed(3)
    plain, weighted = MixtureCodec(components=2, over="steer"), MixtureCodec(components=2, over="steer", beta=0.5)
    scores, actions = torch.randn(5, 8), torch.rand(5, 3) * torch.tensor([2.0, 1.0, 1.0]) - torch.tensor([1.0, 0, 0])
    logits, means, stds = plain.parameters(scores)
    w = logits.softmax(-1)
    variance = (w * (stds[..., 0] ** 2 + means[..., 0] ** 2)).sum(-1) - (w * means[..., 0]).sum(-1) ** 2
    torch.testing.assert_close(plain.variance(scores)[..., 0], variance)
    nll = -plain.distribution(scores).log_prob(actions[:, :1])
    pedals = _loss(plain, scores, actions)["loss_nll"] - nll
    torch.testing.assert_close(_loss(weighted, scores, actions)["loss_nll"], nll * variance.sqrt() + pedals)
    one = MixtureCodec(components=1, over="steer", beta=1.0)  # raw scores: logit, mean, std, gas, brake
    raw = torch.randn(5, 5, requires_grad=True)
    one.loss(raw, actions).sum().backward()
    mean = one.parameters(raw.detach())[1][:, 0]
    expected = (mean - actions[:, :1]) * (1 - mean**2)  # d/d raw of (tanh(raw) - x)^2 / 2
    torch.testing.assert_close(raw.grad[:, 1:2], expected)


@pytest.mark.parametrize("over", ["steer", "action"])
def test_mean_weight_adds_the_decoded_means_squared_error(over):
    """mean_weight: + λ × (the mixture's mean − the demonstrated action)², the mean being what decode=mean drives."""
    torch.manual_seed(4)
    plain = MixtureCodec(components=3, over=over, pedal_weight=7.0)
    weighted = MixtureCodec(components=3, over=over, pedal_weight=7.0, mean_weight=20.0, decode="mean")
    scores = torch.randn(6, plain.num_outputs)
    actions = torch.rand(6, 3) * torch.tensor([2.0, 1.0, 1.0]) - torch.tensor([1.0, 0, 0])
    logits, means, _ = plain.parameters(scores)
    mean = (logits.softmax(-1)[..., None] * means).sum(-2)  # [6, D]
    d = mean.shape[-1]
    torch.testing.assert_close(weighted.scores_to_action(scores)[:, :d], mean)
    squared_error = (mean - actions[:, :d]).square().mean(-1)
    torch.testing.assert_close(
        _loss(weighted, scores, actions)["loss_nll"], _loss(plain, scores, actions)["loss_nll"] + 20.0 * squared_error
    )
    raw = scores.clone().requires_grad_(True)  # the term reaches the mixing weights, not only the means
    MixtureCodec(components=3, over=over, mean_weight=1.0).loss(raw, actions).sum().backward()
    plain_raw = scores.clone().requires_grad_(True)
    MixtureCodec(components=3, over=over).loss(plain_raw, actions).sum().backward()
    assert not torch.allclose(raw.grad[:, :3], plain_raw.grad[:, :3])


def test_mode_is_the_densest_mean_not_the_heaviest_components():
    """A heavy component wide in steering loses to a lighter, sharp one: the mode is where the density peaks."""
    codec = MixtureCodec(components=2, logit_scale=1.0, over="action")
    raw_means = torch.tensor([[-2.0, 1.0, -3.0], [1.0, 1.0, -3.0]])
    raw_stds = torch.tensor([[3.0, -5.0, -5.0], [-5.0, -5.0, -5.0]])  # component 0: steering std ~3
    scores = torch.cat([torch.tensor([2.0, 0.0]), raw_means.flatten(), raw_stds.flatten()])
    logits, means, stds = codec.parameters(scores)
    assert logits.softmax(-1)[0] > 0.85 and stds[0, 0] > 2.5 and stds[1, 0] < 0.05
    assert not torch.allclose(means[0], means[1])
    assert torch.equal(codec.scores_to_action(scores), means[1])  # the sharp component's mean


@pytest.mark.parametrize("over", ["steer", "action"])
def test_sampled_actions_stay_in_the_action_box(over):
    codec = MixtureCodec(components=4, decode="sample", over=over)
    scores = torch.randn(2000, codec.num_outputs) * 3
    actions = codec.scores_to_action(scores)
    assert (actions[:, 0].abs() <= 1).all() and (actions[:, 1:] >= 0).all() and (actions[:, 1:] <= 1).all()
    again = codec.scores_to_action(scores)
    inside = actions[:, 0].abs() < 1  # clipped draws repeat
    assert (actions != again).any(-1)[inside].float().mean() > 0.9  # it does sample: the same scores, other actions


@pytest.mark.parametrize(
    "option, value, match",
    [
        ("components", 0, "head.components"),
        ("min_std", 0.0, "min_std"),
        ("decode", "argmax", "head.decode"),
        ("logit_scale", 0.0, "head.logit_scale"),
        ("over", "gas", "head.over"),
        ("pedals", "l1", "head.pedals"),
        ("beta", 1.5, "head.beta"),
        ("pedal_weight", 0.0, "head.pedal_weight"),
        ("mean_weight", -1.0, "head.mean_weight"),
    ],
)
def test_bad_mixture_options_are_one_sentence(option, value, match):
    cfg = {"_target_": "carbc.learning.codecs.MixtureCodec", "over": "steer", option: value}  # over: no default
    with pytest.raises(ValueError, match=match):
        build_codec(cfg)


def test_a_mixture_run_trains_and_drives_through_load_driver(store_path, tmp_path):
    summary = train_tiny(store_path, tmp_path, "head=mixture", "head.components=2")
    assert summary["protocol"] == "tiny" and math.isfinite(summary["score"])
    episode = run_episode((RunSpec(str(tmp_path)), 1000, 10, ("action", "scores")))
    assert episode.trace["scores"].shape == (10, 8)  # 3 K + 2: the default mixes the steering only
    actions = drive_gymnasium(load_driver(tmp_path), 1000, 10)
    assert np.array_equal(actions, episode.trace["action"])  # one inference path
