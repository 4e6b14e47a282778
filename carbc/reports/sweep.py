"""Hydra multirun support: job directory names, and a report when the last job ends.

* Job directories are named by Hydra's own ``hydra.job.override_dirname``, with the
  separators set in ``conf/hydra/default.yaml`` (``hydra.job.config.override_dirname``):
  ``item_sep: __``, ``kv_sep: '-'`` and bookkeeping keys excluded, so
  ``head=multilabel_fine augmentation=mirror`` is job ``<n>_augmentation-mirror__head-multilabel_fine``.
  ``${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}`` (registered on
  ``import carbc``) only prefixes the job number, cleans the overrides' *values* (a list
  ``[shift,noise]``, a path ``a/b``, quotes) and caps the length (with a hash of the
  rest): Hydra copies values as typed, and a comma, ``=`` or bracket in a name would need
  quoting in a Hydra override (``run_dir=<job dir>``), a ``/`` would nest directories.
* :class:`SweepReport`, configured in ``conf/hydra/default.yaml``
  (``hydra.callbacks.sweep_report``): every ``-m`` run of training (basic sweeper,
  Optuna, any launcher) ends with ``report.md`` and ``report.png``
  (:mod:`carbc.reports.tables`) in its sweep directory.
"""

from __future__ import annotations

import hashlib
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

__all__ = ["SweepReport", "dart_tag", "job_dir_name", "register_resolvers"]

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


class SweepReport(Callback):
    """Write the comparison table and plot of a multirun's jobs into its sweep directory."""

    def __init__(self, name: str = "report"):
        self.name = name

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from carbc.reports.tables import ReportError, find_runs, write_report

        sweep_dir = Path(config.hydra.sweep.dir)
        runs = find_runs([sweep_dir]) if sweep_dir.is_dir() else []
        if not runs:  # e.g. an entry point other than training, or every job failed
            return
        try:
            markdown, plot = write_report(runs, out=sweep_dir, name=self.name)
        except (ReportError, OSError) as error:  # a report must not turn finished jobs into a failure
            print(f"warning: no sweep report: {error}", file=sys.stderr)
            return
        print(f"sweep report: {markdown} and {plot}")
