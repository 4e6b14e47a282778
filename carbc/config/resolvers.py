"""carbc's OmegaConf resolvers, registered whenever :mod:`carbc.config` is imported.

* ``${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}`` (:func:`job_dir_name`):
  a multirun job's directory. Job directories are named by Hydra's own
  ``hydra.job.override_dirname``, with the separators set in ``conf/hydra/default.yaml``
  (``hydra.job.config.override_dirname``): ``item_sep: __``, ``kv_sep: '-'`` and bookkeeping
  keys excluded, so ``head=multilabel_fine augmentation=mirror`` is job
  ``<n>_augmentation-mirror__head-multilabel_fine``. The resolver only prefixes the job
  number, cleans the overrides' *values* (a list ``[shift,noise]``, a path ``a/b``, quotes)
  and caps the length (with a hash of the rest): Hydra copies values as typed, and a comma,
  ``=`` or bracket in a name would need quoting in a Hydra override (``run_dir=<job dir>``),
  a ``/`` would nest directories.
* ``${carbc_cwd:}``: the working directory, absolute (the default ``paths.root_dir``).
* ``${carbc_dart_tag:<noise node>,<source>}`` (:func:`dart_tag`): how a store was recorded, in its name.

Nothing here imports more than OmegaConf: the entry points, the tests and Hydra's
callbacks all import :mod:`carbc.config`, and ``import carbc`` stays light.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from pathlib import Path

from omegaconf import OmegaConf

__all__ = ["MAX_NAME", "dart_tag", "job_dir_name", "register_resolvers"]

MAX_NAME = 120  # characters of a job directory name after "<num>_" (file systems allow 255 bytes)
# Kept in names: what a shell word and an unquoted Hydra override value both take as they are.
UNSAFE = re.compile(r"[^A-Za-z0-9._+%@-]")


def job_dir_name(num: int | str, override_dirname: str) -> str:
    """``<num>_<overrides>``: list commas as ``+``, brackets and quotes dropped, any other unsafe character
    (``/``, spaces, ``=``, ...) as ``_``; a name over :data:`MAX_NAME` characters is cut and ends in a hash."""
    name = re.sub(r"[\[\](){}'\"]", "", str(override_dirname).replace(",", "+"))
    name = UNSAFE.sub("_", name) or "defaults"
    if len(name) > MAX_NAME:
        digest = hashlib.sha256(name.encode()).hexdigest()[:8]
        name = f"{name[: MAX_NAME - 9]}@{digest}"
    return f"{num}_{name}"


def dart_tag(noise: Mapping, source: str = "expert") -> str:
    """The part of a store's name that says how it was recorded, from its ``noise`` config node:
    ``-dart<steer>-rho<correlation>``, then ``-delay<pedal_delay>`` with delayed pedals and
    ``-stops<stop_every>x<stop_steps>`` with forced stops (``-bend<stop_min_steer>`` after it when
    they start only in bends); nothing for clean expert demonstrations (their names stay as they
    were) and for imports."""
    if source != "expert":
        return ""
    steer, delay, every = noise.get("steer", 0), noise.get("pedal_delay", 0), noise.get("stop_every", 0)
    tag = f"-dart{steer}-rho{noise.get('correlation')}" if steer else ""
    tag += f"-delay{delay}" if delay else ""
    if every:
        tag += f"-stops{every}x{noise.get('stop_steps')}"
        tag += f"-bend{noise['stop_min_steer']}" if noise.get("stop_min_steer", 0) else ""
    return tag


def register_resolvers() -> None:
    """Register ``carbc_job_dir``, ``carbc_cwd`` and ``carbc_dart_tag`` with OmegaConf (idempotent).

    ``carbc_cwd`` (the working directory, absolute) is the default ``paths.root_dir``:
    unlike ``hydra:runtime.cwd`` it also resolves where Hydra's own config is not set
    yet — the multirun sweep directory — and outside Hydra. ``carbc_dart_tag`` is
    :func:`dart_tag`, for store names.
    """
    for name, resolver in (
        ("carbc_job_dir", job_dir_name),
        ("carbc_cwd", lambda: str(Path.cwd())),
        ("carbc_dart_tag", dart_tag),
    ):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver)
