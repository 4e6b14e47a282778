"""Action codecs (carbc.learning.codecs): round trips, the flag rule, decoding and shapes."""

from __future__ import annotations

import itertools

import pytest
import torch

from carbc.learning.codecs import (
    KEYBOARD_CLASSES,
    ClassCodec,
    MultiLabelCodec,
    RegressionCodec,
    action_flags,
)

# A class set without the keyboard's combinations: used to exercise the nearest-class rule.
CUSTOM_CLASSES = {
    "straight": [0.0, 0.0, 0.0],
    "left": [-1.0, 0.0, 0.0],
    "right": [1.0, 0.0, 0.0],
    "gas": [0.0, 1.0, 0.0],
}


def one_hot_scores(num_classes: int, k: int, big: float = 20.0) -> torch.Tensor:
    scores = torch.zeros(num_classes)
    scores[k] = big
    return scores


def random_actions(*shape: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    steer = torch.rand(*shape, generator=g) * 2 - 1
    gas = torch.rand(*shape, generator=g) * (torch.rand(*shape, generator=g) < 0.5)
    brake = torch.rand(*shape, generator=g) * (torch.rand(*shape, generator=g) < 0.3)
    return torch.stack([steer, gas, brake], dim=-1)


# ---------------------------------------------------------------- the flag rule


def test_action_flags_follow_the_documented_rule():
    actions = torch.tensor(
        [
            [-0.1, 0.0, 0.0],  # steer <= -threshold: left (boundary included)
            [-0.099, 0.0, 0.0],  # inside the dead zone: nothing
            [0.1, 0.0, 0.0],  # steer >= threshold: right (boundary included)
            [0.0, 0.05, 0.0],  # gas must be > threshold: not gas
            [0.0, 0.051, 0.0],  # gas
            [0.0, 0.0, 0.05],  # brake must be > threshold: not brake
            [0.0, 0.0, 0.06],  # brake
        ]
    )
    expected = torch.tensor(
        [
            [1, 0, 0, 0],
            [0, 0, 0, 0],
            [0, 1, 0, 0],
            [0, 0, 0, 0],
            [0, 0, 1, 0],
            [0, 0, 0, 0],
            [0, 0, 0, 1],
        ],
        dtype=torch.float32,
    )
    flags = action_flags(actions, 0.1, 0.05, 0.05)
    assert flags.dtype == torch.float32
    torch.testing.assert_close(flags, expected)


# ---------------------------------------------------------------- ClassCodec


@pytest.mark.parametrize("classes", [None, CUSTOM_CLASSES], ids=["keyboard", "custom"])
def test_class_codec_round_trip_of_class_actions(classes):
    codec = ClassCodec(classes)
    n = len(classes or KEYBOARD_CLASSES)
    assert codec.num_outputs == n
    assert codec.names == list(classes or KEYBOARD_CLASSES)
    assert codec.kind == "classification"
    targets = codec.targets(codec.class_actions)
    assert targets.dtype == torch.int64
    torch.testing.assert_close(targets, torch.arange(n))


def test_nearest_assignment_gives_finer_steering_classes():
    """``assign="nearest"``: each action's class is the nearest class action, finer than the flags can tell."""
    grid = {"steer": [-0.3, -0.1, 0.0, 0.1, 0.3], "pedals": {"gas": [1.0, 0.0], "brake": [0.0, 0.8]}}
    codec = ClassCodec(grid=grid, assign="nearest", decode="expectation")
    assert codec.num_outputs == 10 and codec.names[:2] == ["gas-0.30", "gas-0.10"] and codec.names[5] == "brake-0.30"
    torch.testing.assert_close(codec.targets(codec.class_actions), torch.arange(10))
    actions = torch.tensor([[0.04, 1.0, 0.0], [0.06, 1.0, 0.0], [-0.25, 0.0, 0.8], [0.9, 0.7, 0.0]])
    assert [codec.names[k] for k in codec.targets(actions)] == ["gas+0.00", "gas+0.10", "brake-0.30", "gas+0.30"]
    two = torch.full((10,), -30.0)
    two[[3, 4]] = 0.0  # half gas+0.10, half gas+0.30: expectation decodes between the angles
    torch.testing.assert_close(codec.scores_to_action(two), torch.tensor([0.2, 1.0, 0.0]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"grid": {"steer": [0.0], "pedals": {"gas": [1.0]}}}, "head.grid="),
        ({"grid": {"steer": [], "pedals": {"gas": [1.0, 0.0]}}}, "head.grid="),
        ({"grid": {"steer": [0.0, 0.1], "pedals": {"gas": [1.0, 0.0]}}, "classes": {"a": [0, 0, 0]}}, "both set"),
        ({"assign": "closest"}, "head.assign='closest' is not one of flags, nearest"),
    ],
)
def test_bad_class_grids_are_one_sentence(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ClassCodec(**kwargs)


def test_a_duplicate_class_action_is_refused_under_nearest():
    codec = ClassCodec({"a": [0.1, 1.0, 0.0], "b": [0.1, 1.0, 0.0], "c": [0.0, 0.0, 0.0]}, assign="nearest")
    with pytest.raises(ValueError, match=r"head.classes.b=\[0.1.*the same action as head.classes.a"):
        codec.check_trainable()


def test_keyboard_is_the_default_class_set():
    codec = ClassCodec()
    torch.testing.assert_close(codec.class_actions, torch.tensor(list(KEYBOARD_CLASSES.values())))
    assert codec.names == list(KEYBOARD_CLASSES)


@pytest.mark.parametrize("classes", [None, CUSTOM_CLASSES], ids=["keyboard", "custom"])
@pytest.mark.parametrize("decode", ["argmax", "expectation"])
def test_class_codec_decodes_one_hot_scores_to_the_class_action(classes, decode):
    codec = ClassCodec(classes, decode=decode)
    table = torch.tensor(list((classes or KEYBOARD_CLASSES).values()))
    for k in range(codec.num_outputs):
        action = codec.scores_to_action(one_hot_scores(codec.num_outputs, k))
        assert action.shape == (3,)
        torch.testing.assert_close(action, table[k], atol=1e-6, rtol=0)
        assert codec.targets(action).item() == k
    # all at once, as a batch
    scores = torch.stack([one_hot_scores(codec.num_outputs, k) for k in range(codec.num_outputs)])
    torch.testing.assert_close(codec.scores_to_action(scores), table, atol=1e-6, rtol=0)


@pytest.mark.parametrize(
    "action, name",
    [
        ([-0.05, 1.0, 0.0], "gas"),  # small steer is no steer
        ([-0.3, 0.0, 0.0], "left"),
        ([0.3, 0.0, 0.0], "right"),
        ([0.5, 0.3, 0.0], "right_gas"),
        ([-0.9, 0.2, 0.0], "left_gas"),
        ([-1.0, 0.0, 0.4], "left_brake"),
        ([0.7, 0.0, 1.0], "right_brake"),
        ([0.0, 0.0, 0.3], "brake"),
        ([0.02, 0.01, 0.01], "none"),
    ],
)
def test_continuous_expert_actions_map_to_keyboard_classes(action, name):
    codec = ClassCodec()
    assert codec.names[codec.targets(torch.tensor(action)).item()] == name


def test_unmatched_flags_go_to_the_nearest_class_ties_to_the_earlier():
    codec = ClassCodec(CUSTOM_CLASSES)
    names = codec.names
    cases = {
        # left + gas: 1 flag from "left" and from "gas", 2 from "straight", 3 from "right" -> "left" (earlier)
        (-0.5, 1.0, 0.0): "left",
        # right + gas: 1 from "right" and from "gas" -> "right" (earlier)
        (0.5, 1.0, 0.0): "right",
        # brake alone: 1 flag from "straight", 2 from every other -> "straight"
        (0.0, 0.0, 0.9): "straight",
        # gas + brake: 1 from "gas", 2 from "straight" -> "gas"
        (0.0, 0.8, 0.9): "gas",
        # left + brake: 1 from "left", 2 from "straight" -> "left"
        (-0.8, 0.0, 0.9): "left",
    }
    actions = torch.tensor(list(cases))
    got = [names[i] for i in codec.targets(actions).tolist()]
    assert got == list(cases.values())
    # the same actions with the keyboard set have exact matches, except gas + brake
    keyboard = ClassCodec()
    assert [keyboard.names[i] for i in keyboard.targets(actions[:2]).tolist()] == ["left_gas", "right_gas"]


def test_custom_thresholds_move_the_dead_zone():
    codec = ClassCodec(steer_threshold=0.5, gas_threshold=0.4, brake_threshold=0.6)
    names = codec.names
    assert names[codec.targets(torch.tensor([-0.3, 0.3, 0.5])).item()] == "none"
    assert names[codec.targets(torch.tensor([-0.5, 0.41, 0.0])).item()] == "left_gas"
    assert names[codec.targets(torch.tensor([0.0, 0.0, 0.61])).item()] == "brake"


def test_expectation_decode_is_the_probability_weighted_mean():
    classes = {"a": [-1.0, 0.0, 0.0], "b": [1.0, 0.5, 0.0], "c": [0.0, 0.0, 0.8]}
    codec = ClassCodec(classes, decode="expectation")
    scores = torch.tensor([2.0, 0.0, 1.0])
    e = torch.exp(scores)
    p = e / e.sum()
    expected = torch.tensor(
        [
            -1.0 * p[0] + 1.0 * p[1] + 0.0 * p[2],
            0.5 * p[1],
            0.8 * p[2],
        ]
    )
    torch.testing.assert_close(codec.scores_to_action(scores), expected)
    # argmax, by contrast, gives the most likely class's action exactly
    torch.testing.assert_close(ClassCodec(classes).scores_to_action(scores), torch.tensor(classes["a"]))
    # equal scores: the plain mean of the class actions
    torch.testing.assert_close(codec.scores_to_action(torch.zeros(3)), codec.class_actions.mean(0))


def test_class_codec_bad_configs_raise():
    with pytest.raises(ValueError, match="at least 2 classes"):
        ClassCodec({"only": [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="decode"):
        ClassCodec(decode="mode")
    with pytest.raises(ValueError, match=r"\[steer, gas, brake\]"):
        ClassCodec({"a": [0.0, 0.0], "b": [1.0, 0.0]})


@pytest.mark.parametrize("decode", ["argmax", "expectation"])
@pytest.mark.parametrize("shape", [(5,), (4, 6)], ids=["B", "BxT"])
def test_class_codec_batch_shapes(decode, shape):
    codec = ClassCodec(decode=decode)
    actions = random_actions(*shape)
    targets = codec.targets(actions)
    assert targets.shape == shape and targets.dtype == torch.int64
    # per-sample targets equal the batched ones
    flat = torch.stack([codec.targets(a) for a in actions.reshape(-1, 3)])
    torch.testing.assert_close(targets.reshape(-1), flat)
    scores = torch.randn(*shape, codec.num_outputs, generator=torch.Generator().manual_seed(1))
    decoded = codec.scores_to_action(scores)
    assert decoded.shape == (*shape, 3)
    flat = torch.stack([codec.scores_to_action(s) for s in scores.reshape(-1, codec.num_outputs)])
    torch.testing.assert_close(decoded.reshape(-1, 3), flat)


# ---------------------------------------------------------------- MultiLabelCodec


def test_multilabel_targets_are_the_flags():
    codec = MultiLabelCodec()
    assert codec.kind == "multilabel" and codec.num_outputs == 4
    assert tuple(codec.names) == ("left", "right", "gas", "brake")
    actions = torch.tensor([[-0.05, 1.0, 0.0], [-0.3, 0.0, 0.0], [0.5, 0.3, 0.0], [0.2, 0.0, 0.9]])
    expected = torch.tensor([[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 1, 0], [0, 1, 0, 1]], dtype=torch.float32)
    torch.testing.assert_close(codec.targets(actions), expected)


@pytest.mark.parametrize(
    "labels", list(itertools.product([0.0, 1.0], repeat=4)), ids=lambda labels: "".join(str(int(v)) for v in labels)
)
def test_multilabel_round_trip_of_every_label_combination(labels):
    codec = MultiLabelCodec()
    labels = torch.tensor(labels)
    scores = torch.where(labels > 0, 10.0, -10.0)
    action = codec.scores_to_action(scores)
    assert action.shape == (3,)
    left, right, gas, brake = labels.tolist()
    torch.testing.assert_close(action[1:], torch.tensor([0.5 * gas, 0.8 * brake]))
    if left and right:
        # left and right together cancel: straight ahead, and the labels say neither
        assert action[0].item() == 0.0
        expected = torch.tensor([0.0, 0.0, gas, brake])
    else:
        assert action[0].item() == right - left
        expected = labels
    torch.testing.assert_close(codec.targets(action), expected)


def test_multilabel_decode_thresholds_and_values():
    codec = MultiLabelCodec(thresholds=(0.9, 0.5, 0.2, 0.99), steer=0.6, gas=1.0, brake=0.3)
    p = torch.tensor([0.8, 0.4, 0.3, 0.95])  # left below 0.9, right below 0.5, gas above 0.2, brake below 0.99
    scores = torch.log(p / (1 - p))
    torch.testing.assert_close(codec.scores_to_action(scores), torch.tensor([0.0, 1.0, 0.0]))
    p = torch.tensor([0.95, 0.1, 0.1, 0.999])
    torch.testing.assert_close(codec.scores_to_action(torch.log(p / (1 - p))), torch.tensor([-0.6, 0.0, 0.3]))


def test_multilabel_bad_thresholds_raise():
    with pytest.raises(ValueError, match="thresholds"):
        MultiLabelCodec(thresholds=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="thresholds"):
        MultiLabelCodec(thresholds=(0.5,) * 5)


@pytest.mark.parametrize("shape", [(5,), (4, 6)], ids=["B", "BxT"])
def test_multilabel_batch_shapes(shape):
    codec = MultiLabelCodec()
    actions = random_actions(*shape)
    targets = codec.targets(actions)
    assert targets.shape == (*shape, 4) and targets.dtype == torch.float32
    scores = torch.randn(*shape, 4, generator=torch.Generator().manual_seed(2))
    decoded = codec.scores_to_action(scores)
    assert decoded.shape == (*shape, 3)
    flat = torch.stack([codec.scores_to_action(s) for s in scores.reshape(-1, 4)])
    torch.testing.assert_close(decoded.reshape(-1, 3), flat)


# ---------------------------------------------------------------- RegressionCodec


def test_regression_targets_are_the_identity():
    codec = RegressionCodec()
    assert codec.kind == "regression" and codec.num_outputs == 3
    actions = random_actions(7)
    torch.testing.assert_close(codec.targets(actions), actions)
    assert codec.targets(actions.double()).dtype == torch.float32


def test_regression_squash_stays_inside_the_bounds():
    codec = RegressionCodec()
    g = torch.Generator().manual_seed(3)
    scores = torch.cat(
        [
            torch.randn(64, 3, generator=g) * 5,
            torch.tensor([[1e4, 1e4, 1e4], [-1e4, -1e4, -1e4], [30.0, 30.0, 30.0], [-30.0, -30.0, -30.0]]),
        ]
    )
    action = codec.scores_to_action(scores)
    steer, gas, brake = action.unbind(-1)
    # saturates at the bounds for huge scores in float32, but never leaves them
    assert ((steer >= -1) & (steer <= 1)).all()
    assert ((gas >= 0) & (gas <= 1)).all() and ((brake >= 0) & (brake <= 1)).all()
    # moderate scores stay strictly inside
    moderate = codec.scores_to_action(torch.randn(64, 3, generator=g) * 3)
    assert (moderate[:, 0].abs() < 1).all()
    assert ((moderate[:, 1:] > 0) & (moderate[:, 1:] < 1)).all()
    # the exact squash: tanh for steer, sigmoid for gas and brake
    s = torch.tensor([0.3, -0.7, 1.2])
    torch.testing.assert_close(codec.scores_to_action(s), torch.stack([s[0].tanh(), s[1].sigmoid(), s[2].sigmoid()]))
    torch.testing.assert_close(codec.scores_to_action(torch.zeros(3)), torch.tensor([0.0, 0.5, 0.5]))


@pytest.mark.parametrize("shape", [(5,), (4, 6)], ids=["B", "BxT"])
def test_regression_batch_shapes(shape):
    codec = RegressionCodec()
    actions = random_actions(*shape)
    assert codec.targets(actions).shape == (*shape, 3)
    scores = torch.randn(*shape, 3, generator=torch.Generator().manual_seed(4))
    assert codec.scores_to_action(scores).shape == (*shape, 3)


def test_multilabel_expectation_decoding_scales_every_value_by_probability():
    logits = torch.tensor([[0.0, 2.0, -1.0, 3.0]])  # p(left)=0.5, p(right)=0.88, p(gas)=0.27, p(brake)=0.95
    p = torch.sigmoid(logits)[0]
    codec = MultiLabelCodec(decode="expectation", steer=1.0, gas=1.0, brake=0.8)
    action = codec.scores_to_action(logits)[0]
    assert torch.allclose(action, torch.stack([p[1] - p[0], p[2], 0.8 * p[3]]))
    codec = MultiLabelCodec(decode="expectation_threshold_brake", steer=1.0, gas=1.0, brake=0.8)
    action = codec.scores_to_action(logits)[0]
    assert torch.allclose(action, torch.stack([p[1] - p[0], p[2], torch.tensor(0.8)]))  # brake on or off
    with pytest.raises(ValueError, match="decode"):
        MultiLabelCodec(decode="soft")


def test_multilabel_soft_targets_are_fractions_of_the_label_values():
    codec = MultiLabelCodec(targets="soft", steer=0.5, gas=1.0, brake=0.8)
    actions = torch.tensor([[-0.25, 1.0, 0.0], [0.1, 0.4, 0.8], [-0.9, 0.0, 0.4], [0.0, 0.0, 0.0]])
    expected = torch.tensor([[0.5, 0.0, 1.0, 0.0], [0.0, 0.2, 0.4, 1.0], [1.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(codec.targets(actions), expected)


def test_multilabel_soft_targets_decode_back_to_the_action_by_expectation():
    codec = MultiLabelCodec(targets="soft", decode="expectation", steer=0.5, gas=1.0, brake=0.8)
    actions = torch.tensor([[-0.3, 0.7, 0.0], [0.45, 0.2, 0.8], [0.0, 1.0, 0.0]])
    targets = codec.targets(actions).clamp(1e-6, 1 - 1e-6)
    decoded = codec.scores_to_action(torch.logit(targets))  # brake decodes by its threshold: 0 or 0.8
    torch.testing.assert_close(decoded, actions, atol=1e-5, rtol=0)


def test_multilabel_bad_target_kind_and_values_raise():
    with pytest.raises(ValueError, match="targets='fuzzy'"):
        MultiLabelCodec(targets="fuzzy")
    with pytest.raises(ValueError, match="must be > 0"):
        MultiLabelCodec(steer=0.0)
