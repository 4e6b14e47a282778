"""Experiment trackers: every logger gets the same scalars, the resolved config and the final score, offline."""

from __future__ import annotations

import importlib.util

import pytest

from carbc.learning.loggers import LoggerError
from tests.tiny import train_tiny

SCALARS = {"train/loss_mse", "val/loss_mse", "eval/tiny"}


def _train(store_path, tmp_path, logger: str, *more: str) -> dict:
    return train_tiny(store_path, tmp_path, f"logger={logger}", *more)


def test_csv_logs_the_scalars_and_the_config(store_path, tmp_path):
    _train(store_path, tmp_path, "csv")
    scalars = tmp_path / "metrics" / "scalars"
    assert {f"{p.parent.name}/{p.stem}" for p in scalars.glob("*/*.csv")} >= SCALARS
    (hparams,) = (tmp_path / "metrics" / "texts").glob("hparams*.txt")
    assert "train.steps: 6" in hparams.read_text()


@pytest.mark.slow
def test_tensorboard_logs_the_scalars_and_the_config(store_path, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _train(store_path, tmp_path, "tensorboard")
    scalars = EventAccumulator(str(tmp_path / "metrics"))  # the hparams go to a sub-run of their own
    scalars.Reload()
    assert set(scalars.Tags()["scalars"]) >= SCALARS
    (hparams,) = [p for p in (tmp_path / "metrics").iterdir() if p.is_dir() and p.name != "videos"]
    assert b"train.steps" in b"".join(f.read_bytes() for f in hparams.iterdir())


@pytest.mark.slow
def test_wandb_offline_logs_the_scalars_and_the_config(store_path, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_SILENT", "true")
    _train(store_path, tmp_path, "wandb", "logger.offline=true")
    (run,) = (tmp_path / "metrics" / "wandb").glob("offline-run-*/run-*.wandb")
    records = run.read_bytes()  # W&B's own record log (protobuf): its keys are stored as they are
    for key in (*SCALARS, "train.steps", "head._target_"):
        assert key.encode() in records, key


@pytest.mark.slow
def test_mlflow_logs_the_scalars_and_the_config_in_a_local_store(store_path, tmp_path):
    from mlflow.tracking import MlflowClient

    summary = _train(store_path, tmp_path, "mlflow")
    client = MlflowClient(f"sqlite:///{tmp_path / 'metrics' / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("carbc").experiment_id])
    assert set(run.data.metrics) >= SCALARS and run.data.metrics["eval/tiny"] == pytest.approx(summary["score"])
    assert run.data.params["train.steps"] == "6" and run.info.status == "FINISHED"


@pytest.mark.parametrize("logger, module", [("wandb", "wandb"), ("mlflow", "mlflow"), ("tensorboard", "tensorboard")])
def test_a_missing_tracker_package_is_one_sentence_naming_its_extra(store_path, tmp_path, monkeypatch, logger, module):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else real(name, *a))
    with pytest.raises(LoggerError) as refused:
        _train(store_path, tmp_path, logger)
    needs = f"logger={logger} needs the {module} package, which is not installed"
    assert str(refused.value) == f"{needs}; install it with pip install -e '.[{logger}]'"
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "metrics").exists()
