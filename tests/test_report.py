"""``carbc.report``: two real tiny training runs summarised into a Markdown table and a bar plot."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from carbc.config import compose_config
from carbc.report import find_runs, main, markdown_table, summarise, write_report
from tests.tiny import TINY, tiny_store, train_tiny

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ROOT = Path(__file__).resolve().parents[1]
needs_matplotlib = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None,
                                      reason="the report's plot needs matplotlib")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A "sweep" directory with two real runs: classification (scored on a protocol named
    leaderboard, as training does it) and regression (scored on ``tiny``, with a Hydra
    ``.hydra/config.yaml`` holding interpolations, one of them unresolvable here)."""
    store = tiny_store(tmp_path_factory.mktemp("demos") / "tiny")
    sweep = tmp_path_factory.mktemp("trained") / "sweep"
    for head, extra in (("classification", ["protocol.name=leaderboard"]), ("regression", [])):
        run_dir = sweep / f"head={head}"
        train_tiny(store, run_dir, f"head={head}", *extra)
        if head == "regression":
            cfg = compose_config("train", [*TINY, f"data.store={store}", f"head={head}"])
            cfg.paths.root_dir = "${hydra:runtime.cwd}"  # as Hydra saves it: unresolvable outside Hydra
            (run_dir / ".hydra").mkdir()
            OmegaConf.save(cfg, run_dir / ".hydra" / "config.yaml")
    return sweep


@pytest.fixture
def sweep(trained, tmp_path) -> Path:
    """A private copy of the trained runs (tests add and break files)."""
    return Path(shutil.copytree(trained, tmp_path / "experiments" / "sweep"))


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _new_report(name: str, mean: float, std: float, ratio: float, expert_mean: float) -> dict:
    summary = {"mean": mean, "std": std, "min": mean - std, "median": mean, "max": mean + std, "lap_share": 0.0,
               "grass_share": 0.1, "episodes": 2}
    return {"protocol": {"name": name, "max_steps": 600}, "policy": "run", "summary": summary,
            "expert": {"summary": {**summary, "mean": expert_mean}}, "ratio": ratio,
            "episodes": [{"seed": 1, "reward": mean - std, "steps": 600, "terminated": False},
                         {"seed": 2, "reward": mean + std, "steps": 600, "terminated": False}]}


def _old_report(name: str, rewards: list[float]) -> dict:
    return {"protocol": {"name": name, "seeds": [1, 2], "max_steps": 600}, "policy": "run",
            "mean": sum(rewards) / len(rewards),
            "episodes": [{"seed": i, "reward": r, "steps": 600, "terminated": False} for i, r in enumerate(rewards)]}


def test_table_shows_both_runs_and_the_choice_that_differs(sweep):
    rows = summarise(find_runs([sweep]))
    assert [row["run"].name for row in rows] == ["head=classification", "head=regression"]  # scored one first
    assert {row["choices"]["head"] for row in rows} == {"ClassCodec", "RegressionCodec"}
    # implied by the head's target, ignored bookkeeping, and the unresolvable root: no columns
    assert not any(key.startswith(("head.classes", "paths", "protocol", "data.store", "logger"))
                   for key in rows[0]["choices"])
    classification, regression = rows
    summary = json.loads((sweep / "head=classification" / "summary.json").read_text())
    assert summary["protocol"] == "leaderboard" and classification["leaderboard"] == pytest.approx(summary["score"])
    assert regression["leaderboard"] is None and regression["benchmark"] is None and regression["ratio"] is None
    assert regression["label"] == "head=RegressionCodec"

    table = markdown_table(rows, relative_to=sweep).splitlines()
    assert table[0] == "| run | head | score (protocol) | leaderboard | benchmark | × expert | train s |"
    assert table[2].startswith(f"| head=classification | ClassCodec | {summary['score']:.1f} (leaderboard) | "
                               f"{summary['score']:.1f} | – | – | ")
    regression_score = json.loads((sweep / "head=regression" / "summary.json").read_text())["score"]
    assert table[3].startswith(f"| head=regression | RegressionCodec | {regression_score:.1f} (tiny) | – | – | – | ")

    alone = summarise([sweep / "head=regression"])  # one run: nothing differs
    assert alone[0]["choices"] == {} and alone[0]["label"] == "head=regression"


@needs_matplotlib
def test_new_and_old_report_formats_fill_leaderboard_benchmark_and_ratio(sweep, capsys):
    classification, regression = sweep / "head=classification", sweep / "head=regression"
    _write_json(regression / "eval" / "leaderboard.json", _new_report("leaderboard", 512.3, 40.5, 0.63, 813.2))
    _write_json(regression / "eval" / "benchmark.json", _old_report("benchmark", [100.0, 300.0]))
    _write_json(classification / "eval" / "benchmark.json", _new_report("benchmark", 321.0, 12.0, 0.4, 802.5))

    rows = summarise(find_runs([sweep]))
    assert [row["run"].name for row in rows] == ["head=regression", "head=classification"]
    top, second = rows
    assert (top["leaderboard"], top["leaderboard_std"], top["ratio"], top["expert_mean"]) == (512.3, 40.5, 0.63, 813.2)
    assert (top["benchmark"], top["benchmark_std"]) == (200.0, pytest.approx(100.0))  # std from old episodes
    assert second["ratio"] == 0.4 and second["benchmark"] == 321.0  # the leaderboard report (old) has none

    assert main([str(sweep)]) == 0
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if line.startswith("| head=regression"))
    assert line.startswith("| head=regression | RegressionCodec | ") and " (tiny) | 512.3 | 200.0 ± 100.0 | 0.63 | " in line
    assert "| 321.0 ± 12.0 | 0.40 |" in out
    md, png = sweep / "report.md", sweep / "report.png"
    assert f"wrote {md}" in out and f"wrote {png}" in out
    assert line in md.read_text()
    assert png.read_bytes().startswith(PNG_SIGNATURE)
    assert not [p for p in sweep.iterdir() if "tmp" in p.name]  # atomic writes leave no temporary files


@needs_matplotlib
def test_runs_are_found_by_directory_glob_and_file_and_deduplicated(sweep, tmp_path):
    both = [sweep / "head=classification", sweep / "head=regression"]
    assert find_runs([tmp_path]) == both  # recursive from a grandparent
    assert find_runs([f"{sweep}/head=*"]) == both
    assert find_runs([f"{tmp_path}/**/summary.json"]) == both
    assert find_runs([both[1], both[1], f"{sweep}/*regression", both[0]]) == both
    assert find_runs([sweep / "head=regression" / "eval"]) == []

    md, png = write_report(both, out=tmp_path / "reports", name="heads")
    assert md == tmp_path / "reports" / "heads.md" and png.read_bytes().startswith(PNG_SIGNATURE)
    assert "| ../experiments/sweep/head=regression | RegressionCodec |" in md.read_text()


def test_no_runs_is_one_error_line_and_nothing_written(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty), f"{tmp_path}/nothing-*"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(empty) in err[0] and "nothing-*" in err[0]
    assert list(tmp_path.rglob("*.*")) == []


@pytest.mark.parametrize("broken", ["summary.json", "checkpoint.pt", "eval/tiny.json"])
def test_a_corrupt_run_file_is_named_and_nothing_is_written(sweep, capsys, broken):
    file = sweep / "head=regression" / broken
    file.write_bytes(b"{not json" if file.suffix == ".json" else b"not a checkpoint")
    assert main([str(sweep)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(file) in err[0]
    assert captured.out == ""
    assert not (sweep / "report.md").exists() and not (sweep / "report.png").exists()


@needs_matplotlib
def test_command_line_smoke(sweep):
    done = subprocess.run([sys.executable, "-m", "carbc.report", str(sweep), "--name", "smoke"], check=False, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "RegressionCodec" in done.stdout and (sweep / "smoke.md").is_file()
    assert (sweep / "smoke.png").read_bytes().startswith(PNG_SIGNATURE)


def test_without_matplotlib_the_report_is_one_error_and_nothing_written(sweep, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    assert main([str(sweep), "--out", str(sweep / "reports")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "pip install matplotlib" in err[0]
    assert not (sweep / "reports").exists()


def test_the_hydra_config_is_preferred_to_the_checkpoint_config(sweep):
    hydra_config = sweep / "head=regression" / ".hydra" / "config.yaml"
    cfg = OmegaConf.load(hydra_config)
    cfg.seed, cfg.train.scheduler.T_max = 7, "${train.steps}"
    OmegaConf.save(cfg, hydra_config)
    rows = {row["run"].name: row["choices"] for row in summarise(find_runs([sweep]))}
    assert rows["head=regression"]["seed"] == "7" and rows["head=classification"]["seed"] == "0"
    assert not any(value.startswith("${") for choices in rows.values() for value in choices.values())
