"""Hydra multirun support: a report when the last job ends.

:class:`SweepReport`, configured in ``conf/hydra/default.yaml``
(``hydra.callbacks.sweep_report``): every ``-m`` run of training (basic sweeper,
Optuna, any launcher) ends with ``report.md`` and ``report.png``
(:mod:`carbc.reports.tables`) in its sweep directory. Its jobs' directory names come
from the ``carbc_job_dir`` resolver (:func:`carbc.config.resolvers.job_dir_name`).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

__all__ = ["SweepReport"]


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
