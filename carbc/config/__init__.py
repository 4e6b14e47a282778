"""carbc's configuration: composing the Hydra configs, their schema, the seed ranges and the resolvers.

* :func:`compose_config` / :func:`group_dict`: the configs outside an entry point
  (benchmarks, tests, notebooks), composed as the entry points compose them;
* :mod:`carbc.config.schema`: every config group's types and ranges, checked once when
  a command starts (:func:`~carbc.config.schema.validate_command`), and group by group
  for a config read back from disk (:func:`~carbc.config.schema.validate_group`);
* :mod:`carbc.config.seeds`: the seed ranges of ``conf/seeds.yaml``, one per use;
* :mod:`carbc.config.resolvers`: the ``carbc_*`` OmegaConf resolvers the configs use,
  registered on import of this package (every entry point imports it);
* :func:`user_errors`: an entry point's bad input as one ``error:`` line and exit code 2.

Importing it loads Hydra and OmegaConf, never torch.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from carbc.config.resolvers import register_resolvers

__all__ = ["CONF_DIR", "compose_config", "group_dict", "user_errors"]

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

register_resolvers()  # the configs name stores, job directories and the root directory with them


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
