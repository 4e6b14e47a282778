"""Hydra multirun support: job directory names, and a report when the last job ends.

* ``${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}`` (registered on
  ``import carbc``) names each job's directory ``<job number>_<its overrides>``, made
  safe for the file system and shortened (with a hash of the rest) when very long.
* :class:`SweepReport`, configured in ``conf/hydra/default.yaml``
  (``hydra.callbacks.sweep_report``): every ``-m`` run of training (basic sweeper,
  Optuna, any launcher) ends with ``report.md`` and ``report.png``
  (:mod:`carbc.report`) in its sweep directory.
"""

from __future__ import annotations

import hashlib
import re
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

__all__ = ["job_dir_name", "register_resolvers", "SweepReport"]

MAX_NAME = 120  # characters of a job directory name (file systems allow 255 bytes)


def job_dir_name(num: int | str, override_dirname: str) -> str:
    """``<num>_<overrides>``: path separators replaced, long names cut and hashed."""
    name = re.sub(r"[/\\\0]", "_", str(override_dirname)) or "defaults"
    if len(name) > MAX_NAME:
        digest = hashlib.sha256(name.encode()).hexdigest()[:8]
        name = f"{name[:MAX_NAME - 9]}~{digest}"
    return f"{num}_{name}"


def register_resolvers() -> None:
    """Register ``carbc_job_dir`` and ``carbc_cwd`` with OmegaConf (idempotent).

    ``carbc_cwd`` (the working directory, absolute) is the default ``paths.root_dir``:
    unlike ``hydra:runtime.cwd`` it also resolves where Hydra's own config is not set
    yet — the multirun sweep directory — and outside Hydra.
    """
    if not OmegaConf.has_resolver("carbc_job_dir"):
        OmegaConf.register_new_resolver("carbc_job_dir", job_dir_name)
    if not OmegaConf.has_resolver("carbc_cwd"):
        OmegaConf.register_new_resolver("carbc_cwd", lambda: str(Path.cwd()))


class SweepReport(Callback):
    """Write the comparison table and plot of a multirun's jobs into its sweep directory."""

    def __init__(self, name: str = "report"):
        self.name = name

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from carbc.report import ReportError, find_runs, write_report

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
