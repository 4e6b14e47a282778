"""carbc's own buildable parts by name: what a config read back from disk may build.

A checkpoint (or a run's ``.hydra/config.yaml``) names its codec and network by
``_target_``. Handing such a config to ``hydra.utils.instantiate`` would call whatever
importable callable a crafted file names, with the arguments it gives (Hydra blocks only a
few). So heads and networks are built only from this registry: a class registers itself
under its import path (``@register("head")``), and :func:`build` refuses any other target,
any nested ``_target_`` and any Hydra instantiation flag before anything is called.

:func:`check_saved_config` is what every reader of a saved config calls (checkpoints,
``.hydra/config.yaml``): the head and the network as above, ``env.id`` (gymnasium imports
the module named before the colon of an id such as ``helpers:CarRacing-v3``), and every
other ``_target_`` anywhere in the config, which must name one of :data:`LIBRARY_TARGETS`.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping

from omegaconf import DictConfig, OmegaConf

from carbc.config.schema import validate_group

__all__ = [
    "GROUPS",
    "LIBRARY_TARGETS",
    "build",
    "check",
    "check_saved_config",
    "register",
    "registered",
    "targets_of",
]

GROUPS = ("head", "network")
_CLASSES: dict[str, dict[str, type]] = {group: {} for group in GROUPS}
# The library classes a saved config may name outside its head and network: conf/'s optimizers,
# schedulers and loggers (a test checks that every target in conf/ is allowed).
LIBRARY_TARGETS = frozenset(
    {
        *(f"torch.optim.{name}" for name in ("Adam", "AdamW", "SGD", "RMSprop")),
        *(
            f"torch.optim.lr_scheduler.{name}"
            for name in ("CosineAnnealingLR", "StepLR", "MultiStepLR", "ExponentialLR", "LinearLR", "ConstantLR")
        ),
        *(
            f"torchrl.record.loggers.{name}"
            for name in ("CSVLogger", "TensorboardLogger", "MLFlowLogger", "WandbLogger")
        ),
    }
)
_LIBRARY_FLAGS = ("_target_", "_partial_")  # an optimizer or scheduler is built later with its parameters
_OWN_MODULES = ("carbc.learning.codecs", "carbc.learning.networks")  # where carbc's classes register themselves
# Import paths of the same classes in older run directories (before learning/ held them), so those load.
_FORMER_MODULES = {"carbc.actions.": "carbc.learning.codecs.", "carbc.models.": "carbc.learning.networks."}


def register(group: str) -> Callable[[type], type]:
    """Class decorator: make ``cls`` buildable as ``group._target_=<its module>.<its name>``."""

    def add(cls: type) -> type:
        _CLASSES[group][f"{cls.__module__}.{cls.__qualname__}"] = cls
        return cls

    return add


def registered(group: str) -> list[str]:
    """The targets ``group`` may name."""
    for module in _OWN_MODULES:  # fixed names: importing them is what fills the registry
        importlib.import_module(module)
    return sorted(_CLASSES[group])


def _target(group: str, cfg: Mapping) -> str:
    target = cfg.get("_target_")
    for former, current in _FORMER_MODULES.items():
        if isinstance(target, str) and target.startswith(former):
            target = current + target.removeprefix(former)
    return target


def _nested_target(value, path: str) -> str | None:
    """The dotted path of the first ``_target_`` (or other Hydra flag) inside ``value``, if any."""
    if isinstance(value, Mapping):
        for key, child in value.items():
            if str(key).startswith("_") and str(key).endswith("_"):
                return f"{path}.{key}"
            found = _nested_target(child, f"{path}.{key}")
            if found:
                return found
    elif isinstance(value, list | tuple):
        for i, child in enumerate(value):
            found = _nested_target(child, f"{path}[{i}]")
            if found:
                return found
    return None


def check(group: str, cfg) -> type:
    """The registered class ``cfg`` names; ``ValueError`` (one sentence) for anything else.

    Nothing the config names is imported or called: the target is looked up by name among
    carbc's own classes, and options that could make Hydra build more (a nested
    ``_target_``, ``_args_``, ``_partial_``, ...) are refused.
    """
    registered(group)  # fills the registry
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{group} is {cfg!r}, not a config with a _target_")
    target = _target(group, cfg)
    cls = _CLASSES[group].get(target)
    if cls is None:
        raise ValueError(
            f"{group}._target_={cfg.get('_target_')!r} is refused: only carbc's own {group} classes "
            f"can be built ({', '.join(registered(group))})"
        )
    for key, value in cfg.items():
        flag = (
            f"{group}.{key}"
            if key != "_target_" and str(key).startswith("_")
            else _nested_target(value, f"{group}.{key}")
        )
        if flag:
            raise ValueError(f"{flag} is refused: a {group} config names plain options of {target}, nothing to build")
    return cls


def build(group: str, cfg, **extra):
    """Construct the registered class that ``cfg`` names with its options (and ``extra``), after :func:`check`."""
    cls = check(group, cfg)
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    options = {k: v for k, v in cfg.items() if k != "_target_"}
    try:
        inspect.signature(cls).bind(**options, **extra)
    except TypeError as error:  # an option the class does not take
        raise ValueError(f"{group}: {error} ({cls.__name__}); drop the option or pick another {group}") from None
    return cls(**options, **extra)


def targets_of(config) -> frozenset[str]:
    """Every ``_target_`` named anywhere in ``config`` (none for ``None``)."""
    if isinstance(config, DictConfig):
        config = OmegaConf.to_container(config, resolve=False)
    if isinstance(config, Mapping):
        own = {config["_target_"]} if isinstance(config.get("_target_"), str) else set()
        return frozenset(own.union(*(targets_of(child) for child in config.values())))
    if isinstance(config, list | tuple):
        return frozenset().union(*(targets_of(child) for child in config))
    return frozenset()


def _library_targets(value, path: str, allowed: frozenset[str]) -> None:
    """Refuse any ``_target_`` in ``value`` that is not one of ``allowed``, or another Hydra flag."""
    if isinstance(value, Mapping):
        target = value.get("_target_")
        if target is not None and target not in allowed:
            raise ValueError(
                f"{path + '.' if path else ''}_target_={target!r} is refused: a saved config may name only "
                f"carbc's own classes and the library classes of conf/ ({', '.join(sorted(LIBRARY_TARGETS))})"
            )
        for key, child in value.items():
            name = f"{path}.{key}" if path else str(key)
            if str(key).startswith("_") and str(key).endswith("_") and not (target and key in _LIBRARY_FLAGS):
                raise ValueError(f"{name} is refused: a saved config holds plain options, nothing to build")
            _library_targets(child, name, allowed)
    elif isinstance(value, list | tuple):
        for i, child in enumerate(value):
            _library_targets(child, f"{path}[{i}]", allowed)


def check_saved_config(config, allowed: frozenset[str] = frozenset()) -> None:
    """Check a config read back from disk before anything of it is built; ``ValueError`` (one sentence) if not.

    Its head and network must name carbc's own classes (:func:`check`), its ``env.id`` an env
    carbc drives, and any other ``_target_`` one of :data:`LIBRARY_TARGETS` or of ``allowed``
    (the targets of a config the user gave this very command, e.g. a logger of their own that
    ``resume=true`` finds again in the run's ``last.pt``). Nothing is imported.
    """
    if isinstance(config, DictConfig):
        config = OmegaConf.to_container(config, resolve=False)
    for group in GROUPS:
        check(group, config.get(group))
    validate_group("env", config.get("env"))  # its id above all: gymnasium imports a module an id names
    _library_targets({k: v for k, v in config.items() if k not in GROUPS}, "", LIBRARY_TARGETS | allowed)
