"""carbc's own buildable parts by name: what a config read back from disk may build.

A checkpoint (or a run's ``.hydra/config.yaml``) names its codec and network by
``_target_``. Handing such a config to ``hydra.utils.instantiate`` would call whatever
importable callable a crafted file names, with the arguments it gives (Hydra blocks only a
few). So heads and networks are built only from this registry: a class registers itself
under its import path (``@register("head")``), and :func:`build` refuses any other target,
any nested ``_target_`` and any Hydra instantiation flag before anything is called.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping

from omegaconf import DictConfig, OmegaConf

__all__ = ["GROUPS", "build", "check", "register", "registered"]

GROUPS = ("head", "network")
_CLASSES: dict[str, dict[str, type]] = {group: {} for group in GROUPS}
_OWN_MODULES = ("carbc.learning.codecs", "carbc.learning.networks")  # where carbc's classes register themselves
# Import paths of the same classes before the layout of issue 14, so older run directories load.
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
