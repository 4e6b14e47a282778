"""A fast dev run of `python -m carbc.train`, then the run directory on its own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from carbc.learning.checkpoints import CheckpointError
from carbc.learning.policy import load_policy
from tests.tiny import assert_ships_what_evaluation_scored


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("root")
    done = _run(
        "carbc.train",
        "experiment=fast_dev_run",
        f"paths.root_dir={root}",
        "env.frame_stack=2",
        "head=classification",
        "data.balance=class_weights",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "total score (fast_dev_run, 2 seeds, 30 steps)" in done.stdout
    runs = list((root / "experiments" / "fast_dev_run").iterdir())
    assert len(runs) == 1
    return runs[0]


def test_run_directory_is_complete(run_dir):
    for name in ("checkpoint.pt", "summary.json", "eval/fast_dev_run.json", ".hydra/config.yaml"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "metrics").rglob("*.csv")), "TorchRL CSV logger wrote no metrics"
    score = json.loads((run_dir / "summary.json").read_text())["score"]
    logged = (run_dir / "metrics" / "scalars" / "eval" / "fast_dev_run.csv").read_text().split()
    step, value = logged[-1].split(",")
    assert int(float(step)) == 20 and float(value) == pytest.approx(score)  # the leaderboard-style score, logged
    checkpoint = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert checkpoint["config"]["env"]["frame_stack"] == 2
    assert checkpoint["data"]["train_episodes"] == [0] and checkpoint["data"]["val_episodes"] == [1]
    assert checkpoint["data"]["augmented_rows"] == 60  # the default recipe mirrors every training frame
    assert "torchrl" in checkpoint["versions"]


def test_what_a_user_ships_drives_what_evaluation_scored(run_dir):
    """A classification head on 2 stacked frames (the regression head: ``tests/test_scoring.py``)."""
    assert_ships_what_evaluation_scored(run_dir, seed=1001, steps=120)


def test_evaluate_rebuilds_the_run_and_reproduces_its_scores(run_dir):
    done = _run(
        "carbc.evaluate",
        "policy=run",
        f"run_dir={run_dir}",
        f"paths.root_dir={run_dir.parents[2]}",
        "protocol=leaderboard",
        "protocol.name=again",
        "protocol.seeds=[1000,1001]",
        "protocol.max_steps=30",
        "workers=1",
        "benchmark=null",
        "compare_expert=false",
        "plots=false",
        "video.episodes=[]",
    )
    assert done.returncode == 0, done.stderr[-3000:]
    first = json.loads((run_dir / "eval" / "fast_dev_run.json").read_text())["episodes"]
    again = json.loads((run_dir / "eval" / "again.json").read_text())["episodes"]
    assert [e["reward"] for e in first] == [e["reward"] for e in again]  # 2 workers then 1: same scores


def test_bad_run_directory_is_one_sentence(tmp_path):
    done = _run("carbc.evaluate", "policy=run", f"run_dir={tmp_path / 'nope'}", f"paths.root_dir={tmp_path}")
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert done.stderr.strip().startswith("error:") and "nope" in done.stderr
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable carbc checkpoint"):
        load_policy(tmp_path)


def test_demonstrations_of_another_expert_are_not_reused_silently(run_dir):
    root = run_dir.parents[2]  # <root>/experiments/fast_dev_run/<date>_<time>
    done = _run("carbc.train", "experiment=fast_dev_run", f"paths.root_dir={root}", "expert.max_speed=80")
    assert done.returncode == 2 and "another expert config" in done.stderr and "Traceback" not in done.stderr
