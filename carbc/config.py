"""Compose carbc's Hydra configs outside an entry point (benchmarks, tests, notebooks)."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

__all__ = ["CONF_DIR", "compose_config", "group_dict"]

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose_config(name: str, overrides=()) -> DictConfig:
    """Compose ``conf/<name>.yaml`` with Hydra ``overrides``, as the entry points would."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def group_dict(cfg: DictConfig, group: str) -> dict:
    """A config group as a plain, resolved dict (what workers and factories take)."""
    return OmegaConf.to_container(cfg[group], resolve=True)
