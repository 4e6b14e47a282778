"""Compose carbc's Hydra configs outside an entry point (benchmarks, tests, notebooks)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

__all__ = ["CONF_DIR", "compose_config", "group_dict", "user_errors"]

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose_config(name: str, overrides=()) -> DictConfig:
    """Compose ``conf/<name>.yaml`` with Hydra ``overrides``, as the entry points would."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def group_dict(cfg: DictConfig, group: str) -> dict:
    """A config group as a plain, resolved dict (what workers and factories take)."""
    return OmegaConf.to_container(cfg[group], resolve=True)


@contextmanager
def user_errors(*kinds: type[BaseException]) -> Iterator[None]:
    """In an entry point: an error of ``kinds`` (bad input) becomes one ``error:`` line and exit code 2."""
    try:
        yield
    except kinds as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
