"""Experiment trackers: TorchRL's own loggers (``conf/logger/``), one run directory each.

``logger=csv`` (default), ``tensorboard``, ``wandb`` and ``mlflow`` are TorchRL's
``CSVLogger``, ``TensorboardLogger``, ``WandbLogger`` and ``MLFlowLogger``, built by
:func:`make_logger` into the run directory's ``metrics/``. Each gets the same scalars
(``train/*``, ``val/*``, ``eval/<protocol>``), the resolved config (``log_hparams``) at
the start, and is closed by :func:`close_logger` at the end, so the next run in the
same process starts a run of its own.

Offline: W&B with ``logger.offline=true`` (or ``WANDB_MODE=offline``) writes under
``metrics/wandb/``; MLflow defaults to a SQLite store, ``metrics/mlflow.db`` (MLflow
3.10 and newer refuse a plain file store), unless ``logger.tracking_uri`` names a server.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig

__all__ = ["EXTRAS", "LoggerError", "check_logger", "close_logger", "flat_config", "make_logger"]

# logger class -> (the module it imports, the pip extra that installs it)
EXTRAS = {
    "TensorboardLogger": ("tensorboard", "tensorboard"),
    "WandbLogger": ("wandb", "wandb"),
    "MLFlowLogger": ("mlflow", "mlflow"),
}


class LoggerError(ValueError):
    """A logger that cannot start (its package is missing); the message names the extra to install."""


def _missing(kind: str, detail: str) -> LoggerError:
    extra = EXTRAS[kind][1]
    return LoggerError(
        f"logger={extra} needs the {extra} package, which is not installed{detail}; "
        f"install it with pip install -e '.[{extra}]'"
    )


def check_logger(logger_cfg: DictConfig) -> None:
    """Refuse (:class:`LoggerError`, one sentence) a logger whose package is missing, before any work."""
    kind = str(logger_cfg._target_).rsplit(".", 1)[-1]
    if kind in EXTRAS and importlib.util.find_spec(EXTRAS[kind][0]) is None:
        raise _missing(kind, "")


def make_logger(logger_cfg: DictConfig, run_dir: Path, config: dict | None = None):
    """The TorchRL logger of ``logger_cfg``, writing into ``<run_dir>/metrics`` (``config``: logged as hparams)."""
    kind = str(logger_cfg._target_).rsplit(".", 1)[-1]
    overrides: dict = {"log_dir": str(run_dir)}
    if kind == "WandbLogger":  # its own directory (wandb/) under metrics/, beside the other trackers'
        overrides = {"log_dir": str(Path(run_dir) / "metrics")}
    if kind == "MLFlowLogger":
        overrides = {}
        if not logger_cfg.get("tracking_uri"):
            metrics = Path(run_dir) / "metrics"
            metrics.mkdir(parents=True, exist_ok=True)
            overrides = {
                "tracking_uri": f"sqlite:///{(metrics / 'mlflow.db').resolve()}",
                "artifact_location": str((metrics / "mlflow-artifacts").resolve()),
            }
    try:
        logger = instantiate(logger_cfg, **overrides)
    except ImportError as error:
        if kind not in EXTRAS:
            raise
        raise _missing(kind, f" ({error})") from None
    if config is not None:
        logger.log_hparams(flat_config(config))
    return logger


def flat_config(config: dict, prefix: str = "") -> dict:
    """``{"train.steps": 3000, ...}``: every tracker takes flat scalar hyperparameters (lists become strings)."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flat_config(value, f"{name}."))
        else:
            flat[name] = value if isinstance(value, bool | int | float | str) else str(value)
    return flat


def close_logger(logger) -> None:
    """Finish the tracker's run (W&B ``finish``, MLflow ``end_run``); CSV and TensorBoard flush."""
    kind = type(logger).__name__
    if kind == "WandbLogger":
        import wandb

        logger.experiment.finish()
        # finish() can return before W&B's service has written the run's records (offline: its
        # .wandb file held only its header under load); teardown waits for the service to exit
        wandb.teardown()
    elif kind == "MLFlowLogger":
        import mlflow

        mlflow.end_run()
    elif hasattr(getattr(logger, "experiment", None), "flush"):
        logger.experiment.flush()
