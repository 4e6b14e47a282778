"""Every option of every config group composes, and its objects instantiate."""

from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensordict import TensorDict

from carbc.config import CONF_DIR, compose_config, group_dict
from carbc.learning.policy import build_policy
from carbc.sim.env import observation_transforms


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def test_groups_have_the_documented_options():
    assert {"small", "strong"} <= set(_options("network"))
    assert {"classification", "multilabel", "regression"} <= set(_options("head"))
    assert {"adam", "adamw", "sgd"} <= set(_options("optimizer"))
    assert {"none", "mirror", "colour", "shift", "noise"} <= set(_options("augmentation"))


@pytest.mark.parametrize("network", _options("network"))
@pytest.mark.parametrize("head", _options("head"))
def test_network_and_head_instantiate_for_the_env(network, head):
    cfg = compose_config("train", [f"network={network}", f"head={head}", "env.frame_stack=2", "env.color=rgb"])
    policy = build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)
    obs = torch.rand(2, 6, 96, 96)  # rgb x 2 frames: channels follow the env config
    batch = TensorDict(observation=obs, sensors=torch.rand(2, 7), batch_size=[2])
    if policy.recurrent:  # a first step: the hidden state starts from zero
        batch["is_init"] = torch.ones(2, 1, dtype=torch.bool)
    assert policy.scores_module(batch)["scores"].shape == (2, policy.codec.num_outputs)


@pytest.mark.parametrize("optimizer", _options("optimizer"))
def test_optimizers_are_partials(optimizer):
    cfg = compose_config("train", [f"optimizer={optimizer}"])
    params = [torch.nn.Parameter(torch.zeros(3))]
    opt = instantiate(cfg.optimizer)(params)
    assert isinstance(opt, torch.optim.Optimizer)
    scheduler = instantiate(cfg.train.scheduler)(opt)
    assert isinstance(scheduler, torch.optim.lr_scheduler.LRScheduler)


@pytest.mark.parametrize("augmentation", _options("augmentation"))
def test_augmentations_compose(augmentation):
    from carbc.learning.augment import RANDOM_AUGMENTATIONS, random_augmentations

    cfg = compose_config("train", [f"augmentation={augmentation}"])
    assert set(cfg.augmentation.materialise) <= {"mirror"}
    transforms = random_augmentations(list(cfg.augmentation.random), OmegaConf.to_container(cfg.augmentation.options))
    assert len(transforms) == len(cfg.augmentation.random) and set(cfg.augmentation.random) <= set(RANDOM_AUGMENTATIONS)


@pytest.mark.parametrize("experiment", _options("experiment"))
def test_experiment_recipes_compose(experiment):
    cfg = compose_config("train", [f"experiment={experiment}"])
    observation_transforms(group_dict(cfg, "env"))
    build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)


BEND_STOPS_RECURRENT = ["experiment=recurrent_short", "data.noise.stop_every=35", "data.noise.stop_min_steer=0.3"]
STOCHASTIC_BEND_STOPS = [
    "data.noise.steer=0.1",
    "data.noise.correlation=0.9",
    "data.noise.stop_every=35",
    "data.noise.stop_min_steer=0.3",
]


@pytest.mark.parametrize(
    ("experiment", "measured"),
    [
        ("stack4", ["env.frame_stack=4"]),
        ("stack4_masked", ["env.frame_stack=4", "env.mask_older_dashboards=true"]),
        ("recurrent_window", ["experiment=recurrent_fast", "network.window=16"]),
        ("recurrent_short", ["experiment=recurrent_window", "train.sequence_length=4"]),
        ("stops", ["data.noise.stop_every=400"]),
        ("recurrent_stops", ["experiment=recurrent_window", "data.noise.stop_every=400"]),
        ("keyframes", ["experiment=stops", "train.keyframe_weight=1"]),
        ("recurrent_keyframes", ["experiment=recurrent_stops", "train.keyframe_weight=1"]),
        ("bend_stops", ["data.noise.stop_every=35", "data.noise.stop_min_steer=0.3"]),
        ("recurrent_bend_stops", BEND_STOPS_RECURRENT),
        ("recurrent_frame_pedals", [*BEND_STOPS_RECURRENT, "network.pedals_from_frame=true"]),
        ("recurrent_history_dropout", ["experiment=recurrent_frame_pedals", "train.history_dropout=0.5"]),
        ("stochastic_bend_stops", ["experiment=stochastic_demos", *STOCHASTIC_BEND_STOPS, "train.checkpoint=last"]),
        ("stochastic_bend_mixture", ["experiment=stochastic_mixture", *STOCHASTIC_BEND_STOPS]),
        ("stochastic_mean_mixture", ["experiment=stochastic_bend_mixture", "head.mean_weight=500"]),
    ],
)
def test_history_recipes_are_the_measured_overrides(experiment, measured):
    """The history rows of experiments/README.md were measured as overrides; the recipes equal them."""
    recipe = OmegaConf.to_container(compose_config("train", [f"experiment={experiment}"]), resolve=True)
    default = OmegaConf.to_container(compose_config("train", measured), resolve=True)
    assert recipe["task_name"] == experiment and default == {**recipe, "task_name": default["task_name"]}


def test_dagger_headline_recipe_is_the_measured_run():
    """experiment=dagger_headline pins the run measured in experiments/README.md: the rounds of `make dagger`
    on top of the default of its time (the small net, clean demonstrations)."""
    measured = ["network=small", "data.noise.steer=0.0", "data.noise.correlation=0.0"]
    default = compose_config("dagger", measured)
    recipe = compose_config("dagger", ["experiment=dagger_headline"])
    assert default.task_name == "dagger" and recipe.task_name == "dagger_headline"
    assert recipe.data.name == "expert-20x1000-seed100000"  # the clean store's name, as before DART
    assert OmegaConf.to_container(default) == {**OmegaConf.to_container(recipe), "task_name": "dagger"}
    # recipes and command-line overrides win over the dagger group's values
    assert compose_config("dagger", ["experiment=dagger_headline", "dagger.rounds=2"]).dagger.rounds == 2
    assert "dagger" not in compose_config("train")


@pytest.mark.parametrize("name", ["collect", "evaluate", "train"])
@pytest.mark.parametrize("protocol", _options("protocol"))
def test_entry_point_configs_compose(name, protocol):
    overrides = [] if name == "collect" else [f"protocol={protocol}"]
    cfg = compose_config(name, overrides)
    assert cfg.env.id == "CarRacing-v3"


@pytest.mark.parametrize("logger", _options("logger"))
def test_logger_configs_name_torchrl_loggers(logger):
    cfg = compose_config("train", [f"logger={logger}"])
    assert cfg.logger._target_.startswith("torchrl.record.loggers.")


def test_store_names_say_how_the_demonstrations_were_recorded():
    """`make demos` records the store `make train` needs; clean stores and imports keep their old names."""
    assert compose_config("train").data.name == "expert-dart0.1-rho0.9-20x1000-seed100000"
    assert compose_config("collect").name == compose_config("train").data.name
    assert compose_config("train", ["data.noise.steer=0"]).data.name == "expert-20x1000-seed100000"
    stops = ["data.noise.stop_every=400"]
    assert compose_config("train", stops).data.name == "expert-dart0.1-rho0.9-stops400x30-20x1000-seed100000"
    assert compose_config("train", [*stops, "data.noise.steer=0"]).data.name == "expert-stops400x30-20x1000-seed100000"
    assert compose_config("collect", ["noise.stop_every=400"]).name == compose_config("train", stops).data.name
    stochastic = compose_config("train", ["experiment=stochastic_demos"]).data.name
    assert stochastic == "expert-stochastic-20x1000-seed100000"  # as recorded before stops existed
    stochastic_stops = compose_config("train", ["experiment=stochastic_demos", *stops]).data.name
    assert stochastic_stops == "expert-stochastic-stops400x30-20x1000-seed100000"
    pulses = compose_config("train", [*stops, "data.noise.stop_steps=10"]).data.name
    assert pulses == "expert-dart0.1-rho0.9-stops400x10-20x1000-seed100000"  # not the 30-step stops' store
    delayed = compose_config("train", ["data.noise.pedal_delay=3", *stops]).data.name
    assert delayed == "expert-dart0.1-rho0.9-delay3-stops400x30-20x1000-seed100000"
    assert compose_config("collect", ["noise.pedal_delay=3"]).name == "expert-dart0.1-rho0.9-delay3-20x1000-seed100000"
    bends = compose_config("train", ["data.noise.stop_every=35", "data.noise.stop_min_steer=0.3"]).data.name
    assert bends == "expert-dart0.1-rho0.9-stops35x30-bend0.3-20x1000-seed100000"
    assert compose_config("collect", ["noise.stop_every=35", "noise.stop_min_steer=0.3"]).name == bends
    assert compose_config("collect", ["source=folder", "path=x"]).name == "folder-20x1000-seed100000"
