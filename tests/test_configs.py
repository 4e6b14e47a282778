"""Every option of every config group composes, and its objects instantiate."""

from __future__ import annotations

import inspect
import subprocess
import sys

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensordict import TensorDict

from carbc.config import CONF_DIR, compose_config, group_dict
from carbc.config.schema import AUGMENTATIONS, ExpertConfig, GateConfig, validate_command, validate_group
from carbc.learning.augment import RANDOM_AUGMENTATIONS
from carbc.learning.codecs import KEYBOARD_CLASSES, MixtureCodec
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


STOCHASTIC_BEND_STOPS = [
    "data.noise.steer=0.1",
    "data.noise.correlation=0.9",
    "data.noise.stop_every=35",
    "data.noise.stop_min_steer=0.3",
]
# the stochastic expert's own demonstrations (no DART noise, no stops, the lowest loss kept):
# the stochastic recipe's store name with the other options undone
STOCHASTIC_DEMOS = [
    "experiment=stochastic_regression",
    "data.noise.steer=0.0",
    "data.noise.correlation=0.0",
    "data.noise.stop_every=0",
    "data.noise.stop_min_steer=0",
    "train.checkpoint=best",
]
# the windowed GRU over 4 frames (32 sequences of 4 steps per batch of 128), as measured
WINDOWED_GRU_4 = [
    "network=gru_fast",
    "train.batch_size=128",
    "train.sequence_length=4",
    "env.frame_stack=1",
    "network.window=4",
]


@pytest.mark.parametrize(
    ("experiment", "measured"),
    [
        ("bend_stops", ["data.noise.stop_every=35", "data.noise.stop_min_steer=0.3"]),
        (
            "memory",
            [
                "experiment=bend_stops",
                "network=gru_residual",
                "network.window=4",
                "network.pedals_from_frame=true",
                "train.batch_size=128",
                "train.sequence_length=4",
                "train.history_dropout=0.5",
                "train.checkpoint=driving",
            ],
        ),
        ("stochastic_regression", [*STOCHASTIC_DEMOS, *STOCHASTIC_BEND_STOPS, "train.checkpoint=last"]),
        (
            "stochastic_mixture",
            [
                *STOCHASTIC_DEMOS,
                *STOCHASTIC_BEND_STOPS,
                "head=mixture",
                "head.decode=mean",
                "head.mean_weight=500",
                "train.checkpoint=last",
            ],
        ),
    ],
)
def test_history_recipes_are_the_measured_overrides(experiment, measured):
    """The rows of experiments/README.md were measured as overrides; the recipes equal them."""
    recipe = OmegaConf.to_container(compose_config("train", [f"experiment={experiment}"]), resolve=True)
    default = OmegaConf.to_container(compose_config("train", measured), resolve=True)
    assert recipe["task_name"] == experiment and default == {**recipe, "task_name": default["task_name"]}


def test_the_person_improvement_recipe_is_the_measured_overrides():
    """``improve=from_person`` is self-imitation with the overrides its experiments/README.md rows name."""
    measured = [
        "improve.branch={lead:40,length:200,stalls:2,slow:0.5}",
        "improve.tries=3",
        "improve.noise.steer=0.1",
        "improve.noise.pedal=0.15",
        "improve.noise.press_on=false",
        "improve.anchor={weight:1.0,slow:0.5,lead:1}",
    ]
    recipe = OmegaConf.to_container(compose_config("improve", ["improve=from_person"]), resolve=True)
    assert recipe == OmegaConf.to_container(compose_config("improve", measured), resolve=True)
    assert recipe["improve"]["method"] == "self_imitation"


@pytest.mark.parametrize(
    "overrides",
    [
        ["env.frame_stack=4", "env.mask_older_dashboards=true"],
        ["network=gru_fast", "train.batch_size=128", "train.sequence_length=16", "network.window=16"],
        [*WINDOWED_GRU_4, "data.noise.stop_every=400", "train.keyframe_weight=1"],
        ["experiment=bend_stops", *WINDOWED_GRU_4, "network.pedals_from_frame=true", "train.history_dropout=0.5"],
        ["experiment=memory", "network.pedals_from_frame=false"],
        ["experiment=stochastic_mixture", "head.mean_weight=0.0"],
        [*STOCHASTIC_DEMOS, "head=mixture", "head.decode=mean", "train.checkpoint=last"],
    ],
    ids=[
        "stack4_masked",
        "recurrent_window",
        "recurrent_keyframes",
        "recurrent_history_dropout",
        "memory_every_score",
        "mixture_nll_only",
        "stochastic_demos_mixture",
    ],
)
def test_the_logs_override_lists_compose(overrides):
    """experiments/LOG.md gives its rows as override lists: the lists compose, and their policies build."""
    cfg = compose_config("train", overrides)
    observation_transforms(group_dict(cfg, "env"))
    build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)


def test_dagger_recipe_is_the_measured_run():
    """experiment=dagger pins the run measured in experiments/README.md: the rounds of `make dagger`
    on top of the default of its time (the small net, clean demonstrations)."""
    measured = ["network=small", "data.noise.steer=0.0", "data.noise.correlation=0.0"]
    default = compose_config("dagger", measured)
    recipe = compose_config("dagger", ["experiment=dagger"])
    assert default.task_name == "dagger" and recipe.task_name == "dagger"
    assert recipe.data.name == "expert-20x1000-seed100000"  # the clean store's name, as before DART
    assert OmegaConf.to_container(default) == OmegaConf.to_container(recipe)
    # recipes and command-line overrides win over the dagger group's values
    assert compose_config("dagger", ["experiment=dagger", "dagger.rounds=2"]).dagger.rounds == 2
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
    stochastic = compose_config("train", STOCHASTIC_DEMOS).data.name
    assert stochastic == "expert-stochastic-20x1000-seed100000"  # as recorded before stops existed
    stochastic_stops = compose_config("train", [*STOCHASTIC_DEMOS, *stops]).data.name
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


# ---------------------------------------------------------------- one schema, one default, a light import


@pytest.mark.parametrize("command", ["train", "evaluate", "collect", "teach", "dagger"])
def test_every_command_config_passes_the_schema(command):
    """What the commands check when they start (carbc.config.schema) accepts the configs they ship."""
    overrides = ["policy=run", "run_dir=somewhere"] if command == "evaluate" else []
    checked = validate_command(command, compose_config(command, overrides))
    assert {"seeds", "env", "expert"} <= set(checked)


@pytest.mark.parametrize("experiment", _options("experiment"))
def test_every_experiment_recipe_passes_the_schema(experiment):
    command = "dagger" if "dagger" in experiment else "train"
    checked = validate_command(command, compose_config(command, [f"experiment={experiment}"]))
    assert {"data", "train", "head", "network"} <= set(checked)


@pytest.mark.parametrize("protocol", _options("protocol"))
def test_every_protocol_passes_the_schema(protocol):
    checked = validate_group("protocol", compose_config("evaluate", [f"protocol={protocol}"]).protocol)
    assert checked.name == protocol and checked.seed_list()


def _plain(value):
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def test_a_knob_has_one_default():
    """A head's or network's option has no default in code, or one that a config of its class gives it.

    (MixtureCodec once defaulted to over=action and pedal_weight=1 while conf/head/mixture.yaml,
    its only config, gives steer and 500; ClassCodec's assign and grid were stated by no
    config of the keyboard head.)
    """
    from carbc.learning import registry

    given: dict[type, dict[str, list]] = {}
    for group in ("head", "network"):
        for option in _options(group):
            cfg = group_dict(compose_config("train", [f"{group}={option}"]), group)
            options = given.setdefault(registry.check(group, cfg), {})
            for key, value in cfg.items():
                options.setdefault(key, []).append(_plain(value))
    assert len(given) >= 7
    for cls, options in given.items():
        for name, parameter in inspect.signature(cls.__init__).parameters.items():
            if name in options and parameter.default is not inspect.Parameter.empty:
                assert _plain(parameter.default) in options[name], f"{cls.__name__}({name}={parameter.default!r})"
    with pytest.raises(TypeError, match="over"):  # the config says it, so the code asks for it
        MixtureCodec(components=2)


def test_the_classes_defaults_are_their_configs():
    """ExpertConfig's and GateConfig's defaults (a config read back without a key) are conf/'s values."""
    expert = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "expert" / "default.yaml"))
    assert ExpertConfig() == ExpertConfig.from_mapping(expert) == ExpertConfig.from_mapping(None)
    assert {key: getattr(ExpertConfig(), key) for key in expert} == expert
    gate = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "gate" / "default.yaml"))
    assert GateConfig() == GateConfig.from_mapping(gate) and GateConfig().values() == gate
    keyboard = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "head" / "classification.yaml"))["classes"]
    assert keyboard == KEYBOARD_CLASSES  # what ClassCodec(classes=None) means
    assert set(AUGMENTATIONS["random"]) == set(RANDOM_AUGMENTATIONS)  # the schema's names are the transforms'


def test_import_carbc_loads_nothing_heavy():
    """`import carbc` (and carbc.config: the resolvers, the schema, the seeds) loads neither torch nor TorchRL."""
    code = (
        "import sys, carbc; assert 'torch' not in sys.modules, 'carbc'; "
        "import carbc.config, carbc.config.schema, carbc.config.seeds; carbc.config.seeds.seed_ranges(); "
        "from omegaconf import OmegaConf; assert OmegaConf.has_resolver('carbc_dart_tag'); "
        "heavy = sorted(m for m in ('torch', 'torchrl', 'tensordict', 'gymnasium') if m in sys.modules); "
        "assert not heavy, heavy"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
