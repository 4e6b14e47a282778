"""CloningLoss (carbc.learning.loss) on a tiny real network, one parametrized set per head."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from carbc.learning.codecs import squash
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import build_policy

CONF = Path(__file__).resolve().parents[1] / "conf"
ENV_CFG = {"id": "CarRacing-v3", "color": "gray", "mask_score": True, "frame_stack": 2, "max_steps": 1000}
TINY = {"channels": [4, 8], "kernels": [5, 3], "strides": [4, 4], "hidden": [16]}
B = 16

HEADS = ["classification", "multilabel", "regression"]
LOSS_KEYS = {"classification": "loss_ce", "multilabel": "loss_bce", "regression": "loss_mse"}
METRICS = {
    "classification": {"accuracy"},
    "multilabel": {"accuracy_left", "accuracy_right", "accuracy_gas", "accuracy_brake", "accuracy"},
    "regression": {"error_steer", "error_gas", "error_brake"},
}


def make_policy(head: str, seed: int = 0, head_overrides: dict | None = None, **network_overrides):
    torch.manual_seed(seed)
    network_cfg = OmegaConf.merge(OmegaConf.load(CONF / "network" / "small.yaml"), TINY, network_overrides)
    head_cfg = OmegaConf.merge(OmegaConf.load(CONF / "head" / f"{head}.yaml"), head_overrides or {})
    return build_policy(ENV_CFG, network_cfg, head_cfg)


def make_batch(seed: int = 0, batch: int = B, action_key: str = "action") -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    steer = torch.rand(batch, generator=g) * 2 - 1
    gas = torch.rand(batch, generator=g) * (torch.rand(batch, generator=g) < 0.6)
    brake = torch.rand(batch, generator=g) * (torch.rand(batch, generator=g) < 0.3)
    return TensorDict(
        {
            "observation": torch.rand(batch, 2, 96, 96, generator=g),
            "sensors": torch.rand(batch, 7, generator=g) * 2 - 1,
            action_key: torch.stack([steer, gas, brake], dim=-1),
        },
        batch_size=[batch],
    )


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """A tiny network is fastest on one thread (and does not slow down on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(params=HEADS)
def head(request) -> str:
    return request.param


def test_batch_is_made_of_valid_actions():
    action = make_batch()["action"]
    assert action.shape == (B, 3)
    assert ((action[:, 0] >= -1) & (action[:, 0] <= 1)).all()
    assert ((action[:, 1:] >= 0) & (action[:, 1:] <= 1)).all()


def test_policy_network_is_tiny_and_fits_the_head(head):
    policy = make_policy(head)
    assert policy.codec.kind == head
    scores = policy.scores_module(make_batch())["scores"]
    assert scores.shape == (B, policy.codec.num_outputs)
    assert sum(p.numel() for p in policy.network.parameters()) < 10_000


def test_output_keys_and_metrics(head):
    policy = make_policy(head)
    loss_fn = CloningLoss(policy.scores_module, policy.codec)
    assert loss_fn.loss_key == LOSS_KEYS[head]
    assert loss_fn.out_keys == [LOSS_KEYS[head]]
    assert loss_fn.in_keys == ["action", "observation"]
    out = loss_fn(make_batch())
    assert set(out.keys()) == {LOSS_KEYS[head]} | METRICS[head]
    loss = out[LOSS_KEYS[head]]
    assert loss.shape == () and loss.requires_grad and torch.isfinite(loss)
    for name in METRICS[head]:
        value = out[name]
        assert value.shape == () and not value.requires_grad, name
        if name.startswith("accuracy"):
            assert 0.0 <= value.item() <= 1.0, name
        else:
            assert value.item() >= 0.0, name


def test_input_batch_is_not_modified(head):
    policy = make_policy(head)
    batch = make_batch()
    keys = set(batch.keys())
    CloningLoss(policy.scores_module, policy.codec)(batch)
    assert set(batch.keys()) == keys


def test_loss_and_metrics_match_the_functional_definitions(head):
    policy = make_policy(head)
    batch = make_batch()
    out = CloningLoss(policy.scores_module, policy.codec)(batch)
    with torch.no_grad():
        scores = policy.network(batch["observation"])
    targets = policy.codec.targets(batch["action"])
    if head == "classification":
        torch.testing.assert_close(out["loss_ce"].detach(), F.cross_entropy(scores, targets))
        torch.testing.assert_close(out["accuracy"], (scores.argmax(-1) == targets).float().mean())
    elif head == "multilabel":
        torch.testing.assert_close(out["loss_bce"].detach(), F.binary_cross_entropy_with_logits(scores, targets))
        correct = (scores.sigmoid() > 0.5).float() == targets
        for i, name in enumerate(["left", "right", "gas", "brake"]):
            torch.testing.assert_close(out[f"accuracy_{name}"], correct[:, i].float().mean())
        torch.testing.assert_close(out["accuracy"], correct.all(-1).float().mean())
    else:
        predicted = squash(scores)
        torch.testing.assert_close(out["loss_mse"].detach(), F.mse_loss(predicted, batch["action"]))
        for i, name in enumerate(["steer", "gas", "brake"]):
            torch.testing.assert_close(out[f"error_{name}"], (predicted[:, i] - batch["action"][:, i]).abs().mean())


def test_reductions(head):
    policy = make_policy(head)
    batch = make_batch()
    key = LOSS_KEYS[head]
    values = {
        r: CloningLoss(policy.scores_module, policy.codec, reduction=r)(batch)[key] for r in ("mean", "sum", "none")
    }
    assert values["mean"].shape == () and values["sum"].shape == ()
    assert values["none"].shape == (B,)
    assert (values["none"] >= 0).all()
    torch.testing.assert_close(values["sum"], B * values["mean"])
    torch.testing.assert_close(values["none"].mean(), values["mean"])
    torch.testing.assert_close(values["none"].sum(), values["sum"])


def test_sample_weights_scale_each_samples_loss(head):
    """A batch's ``sample_weight`` (keyframe weighting) multiplies each sample's loss; none leaves it as it was."""
    policy = make_policy(head)
    batch = make_batch()
    key = LOSS_KEYS[head]
    loss = CloningLoss(policy.scores_module, policy.codec, reduction="none")
    plain = loss(batch)[key]
    weights = torch.linspace(0.0, 2.0, B)
    weighted = loss(batch.clone().set("sample_weight", weights))[key]
    torch.testing.assert_close(weighted, plain * weights)
    mean = CloningLoss(policy.scores_module, policy.codec)(batch.clone().set("sample_weight", weights))[key]
    torch.testing.assert_close(mean, (plain * weights).mean())


def test_invalid_reduction_raises(head):
    policy = make_policy(head)
    with pytest.raises(ValueError, match="reduction"):
        CloningLoss(policy.scores_module, policy.codec, reduction="max")


def test_gradients_reach_every_parameter(head):
    policy = make_policy(head)
    loss_fn = CloningLoss(policy.scores_module, policy.codec)
    # the loss module owns the network's parameters (one optimizer over loss_fn.parameters())
    assert {id(p) for p in loss_fn.parameters()} == {id(p) for p in policy.network.parameters()}
    loss_fn(make_batch())[LOSS_KEYS[head]].backward()
    for name, p in policy.network.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert (p.grad != 0).any(), name


def test_set_keys(head):
    policy = make_policy(head)
    module = TensorDictModule(policy.network, in_keys=["observation"], out_keys=["my_scores"])
    loss_fn = CloningLoss(module, policy.codec)
    assert loss_fn.in_keys == ["action", "observation"]  # cached before set_keys ...
    loss_fn.set_keys(action="expert_action", scores="my_scores")
    assert loss_fn.tensor_keys.action == "expert_action"
    assert loss_fn.tensor_keys.scores == "my_scores"
    assert loss_fn.in_keys == ["expert_action", "observation"]  # ... and refreshed after it
    batch = make_batch(action_key="expert_action")
    assert "action" not in batch.keys()
    out = loss_fn(batch)
    # the same value as with the default keys on the same data and weights
    reference = CloningLoss(policy.scores_module, policy.codec)(make_batch())
    torch.testing.assert_close(out[LOSS_KEYS[head]], reference[LOSS_KEYS[head]])
    with pytest.raises(ValueError):
        loss_fn.set_keys(not_a_key="x")


def test_loss_falls_on_a_fixed_batch(head):
    policy = make_policy(head)
    loss_fn = CloningLoss(policy.scores_module, policy.codec)
    batch = make_batch()
    optimizer = torch.optim.Adam(loss_fn.parameters(), lr=1e-2)
    key = LOSS_KEYS[head]
    with torch.no_grad():
        start = loss_fn(batch)[key].item()
    for _ in range(60):
        optimizer.zero_grad()
        loss = loss_fn(batch)[key]
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        end = loss_fn(batch)[key].item()
    assert end < 0.5 * start, (start, end)


def test_class_weights_change_the_loss():
    policy = make_policy("classification")
    batch = make_batch()
    n = policy.codec.num_outputs
    targets = policy.codec.targets(batch["action"])
    assert targets.unique().numel() > 1  # weights can only matter with several classes present
    plain = CloningLoss(policy.scores_module, policy.codec)(batch)["loss_ce"]
    ones = CloningLoss(policy.scores_module, policy.codec, weight=torch.ones(n))(batch)["loss_ce"]
    weighted = CloningLoss(policy.scores_module, policy.codec, weight=torch.arange(1, n + 1).float())(batch)["loss_ce"]
    torch.testing.assert_close(ones, plain)
    assert not torch.isclose(weighted, plain)
    # per sample, a weight scales that sample's loss by its class's weight
    weights = torch.arange(1, n + 1).float()
    none_plain = CloningLoss(policy.scores_module, policy.codec, reduction="none")(batch)["loss_ce"]
    none_weighted = CloningLoss(policy.scores_module, policy.codec, weight=weights, reduction="none")(batch)["loss_ce"]
    torch.testing.assert_close(none_weighted, none_plain * weights[targets])


def test_pos_weight_changes_the_loss():
    policy = make_policy("multilabel")
    batch = make_batch()
    assert policy.codec.targets(batch["action"]).sum() > 0  # pos_weight only acts on positive labels
    plain = CloningLoss(policy.scores_module, policy.codec)(batch)["loss_bce"]
    ones = CloningLoss(policy.scores_module, policy.codec, weight=torch.ones(4))(batch)["loss_bce"]
    weighted = CloningLoss(policy.scores_module, policy.codec, weight=torch.tensor([2.0, 2.0, 0.5, 3.0]))(batch)[
        "loss_bce"
    ]
    torch.testing.assert_close(ones, plain)
    assert not torch.isclose(weighted, plain)


def test_weights_are_float_buffers():
    policy = make_policy("classification")
    loss_fn = CloningLoss(policy.scores_module, policy.codec, weight=[1.0] * policy.codec.num_outputs)
    assert "weight" in dict(loss_fn.named_buffers())
    assert loss_fn.weight.dtype == torch.float32


def test_network_with_sensors_consumes_them(head):
    policy = make_policy(head, use_sensors=True)
    assert policy.scores_module.in_keys == ["observation", "sensors"]
    loss_fn = CloningLoss(policy.scores_module, policy.codec)
    assert loss_fn.in_keys == ["action", "observation", "sensors"]
    batch = make_batch()
    other = batch.clone()
    other["sensors"] = -batch["sensors"]
    with torch.no_grad():
        scores = policy.scores_module(batch.clone())["scores"]
        other_scores = policy.scores_module(other.clone())["scores"]
        assert not torch.allclose(scores, other_scores)
        assert not torch.isclose(loss_fn(batch)[LOSS_KEYS[head]], loss_fn(other)[LOSS_KEYS[head]])
    # and its sensor weights get gradients
    loss_fn(batch)[LOSS_KEYS[head]].backward()
    for name, p in policy.network.named_parameters():
        assert p.grad is not None and (p.grad != 0).any(), name
    # without sensors in the batch it fails loudly
    with pytest.raises((KeyError, ValueError), match="sensors"):
        loss_fn(batch.exclude("sensors"))


def test_multilabel_soft_targets_loss_and_accuracy():
    """BCE against soft targets; a label counts as correct when the decision matches target > 0.5."""
    policy = make_policy("multilabel", head_overrides={"targets": "soft"})
    batch = make_batch()
    out = CloningLoss(policy.scores_module, policy.codec)(batch)
    with torch.no_grad():
        scores = policy.network(batch["observation"])
    targets = policy.codec.targets(batch["action"])
    assert ((targets > 0) & (targets < 1)).any()  # genuinely soft
    torch.testing.assert_close(out["loss_bce"].detach(), F.binary_cross_entropy_with_logits(scores, targets))
    correct = (scores > 0) == (targets > 0.5)
    torch.testing.assert_close(out["accuracy"], correct.all(-1).float().mean())


def test_the_readmes_new_head_is_one_class_and_one_config():
    """README "Adding a head": its codec class and config file train through CloningLoss unchanged."""
    import re

    import carbc.learning.codecs as codecs
    from carbc.learning import registry

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme[readme.index("## Adding a head") :]
    python, yaml = re.findall(r"```(?:python|yaml)\n(.*?)```", section, flags=re.S)[:2]
    namespace = dict(vars(codecs))
    exec(compile(python, "README.md", "exec"), namespace)  # defines and registers the class in codecs' namespace
    target = "carbc.learning.codecs.HuberCodec"
    try:
        policy = build_policy(
            ENV_CFG, OmegaConf.merge(OmegaConf.load(CONF / "network" / "small.yaml"), TINY), OmegaConf.create(yaml)
        )
        out = CloningLoss(policy.scores_module, policy.codec)(make_batch())
        assert set(out.keys()) == {"loss_huber", "error_steer", "error_gas", "error_brake"}
        out["loss_huber"].backward()
    finally:
        registry._CLASSES["head"].pop(target, None)
