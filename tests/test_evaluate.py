"""``python -m carbc.evaluate`` on real tiny runs: reports, plots, videos, expert cache, bad input."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from carbc.config import compose_config, group_dict
from carbc.evaluate import run
from carbc.evaluation.protocols import expert_reference, gain_text, paired_gain, protocol_seeds
from carbc.learning.checkpoints import CHECKPOINT, read_checkpoint, save_checkpoint
from tests.tiny import train_tiny

SUMMARY_KEYS = {"mean", "std", "min", "median", "max", "lap_share", "grass_share", "episodes", "steps"}
CSV_HEADER = "seed,reward,steps,terminated,lap_finished,grass_steps,expert_reward"
E2E = [
    "protocol=validation",
    "protocol.name=val",
    "protocol.count=2",
    "protocol.max_steps=20",
    "benchmark.count=2",
    "benchmark.max_steps=20",
    "workers=2",
    "video.format=gif",
]


def _evaluate(*overrides: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONIOENCODING": "utf-8"}
    return subprocess.run(
        [sys.executable, "-m", "carbc.evaluate", *overrides],
        check=False,
        capture_output=True,
        text=True,
        encoding="utf-8",
        timeout=600,
        cwd=cwd,
        env=env,
    )


def _listing(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir()) if directory.is_dir() else []


def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 100 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny(store_path, tmp_path_factory) -> dict:
    """A real tiny run (regression head) and its demonstration store."""
    root = tmp_path_factory.mktemp("evaluate")
    train_tiny(store_path, root / "run")
    return {"store": store_path, "run": root / "run"}


@pytest.fixture(scope="module")
def end_to_end(tiny, tmp_path_factory) -> dict:
    """One full command-line evaluation of the tiny run: validation + benchmark, plots, gif videos."""
    root = tmp_path_factory.mktemp("e2e_root")
    done = _evaluate("policy=run", f"run_dir='{tiny['run']}'", *E2E, f"paths.root_dir='{root}'", cwd=root)
    return {"done": done, "root": root, "run": tiny["run"]}


def test_command_line_end_to_end(end_to_end):
    done, run_dir, root = end_to_end["done"], end_to_end["run"], end_to_end["root"]
    assert done.returncode == 0, done.stderr[-3000:]
    assert "episode 0  reward" in done.stdout and "episode 1  reward" in done.stdout
    assert "total score (val, 2 seeds, 20 steps" in done.stdout
    assert "policy ÷ expert" in done.stdout

    cache = sorted((root / "experiments" / "expert_scores").glob("*.json"))
    assert len(cache) == 2, cache
    expert_rewards = {}
    for file in cache:
        expert_rewards.update({e["seed"]: e["reward"] for e in json.loads(file.read_text())["episodes"]})

    for name, seeds in (("val", [1000, 1001]), ("benchmark", [500000, 500001])):
        report = json.loads((run_dir / "eval" / f"{name}.json").read_text())
        assert report["policy"] == "run" and report["protocol"]["name"] == name
        assert set(report["summary"]) == SUMMARY_KEYS
        assert report["summary"]["episodes"] == 2 and report["summary"]["steps"] == 40
        assert set(report["expert"]["summary"]) == SUMMARY_KEYS
        assert report["ratio"] == report["summary"]["mean"] / report["expert"]["summary"]["mean"]
        episodes = report["episodes"]
        assert [e["seed"] for e in episodes] == seeds
        assert all(e["expert_reward"] == expert_rewards[e["seed"]] for e in episodes)
        assert report["summary"]["mean"] == pytest.approx(sum(e["reward"] for e in episodes) / 2)

        lines = (run_dir / "eval" / f"{name}.csv").read_text().splitlines()
        assert lines[0] == CSV_HEADER and len(lines) == 3
        for row, episode in zip(csv.DictReader(lines), episodes, strict=True):
            assert int(row["seed"]) == episode["seed"] and int(row["steps"]) == episode["steps"] == 20
            assert float(row["reward"]) == episode["reward"]
            assert float(row["expert_reward"]) == episode["expert_reward"]
            assert int(row["grass_steps"]) == episode["grass_steps"]
            assert row["terminated"] == str(episode["terminated"])
            assert row["lap_finished"] == str(episode["lap_finished"])

    for name in ("learning_curves", "scores_val", "scores_benchmark", "actions_val"):
        assert _is_png(run_dir / "plots" / f"{name}.png"), name
    assert not (run_dir / "plots" / "confusion_val.png").exists()  # a regression head has no classes

    episodes = json.loads((run_dir / "eval" / "val.json").read_text())["episodes"]
    best = max(episodes, key=lambda e: e["reward"])["seed"]
    worst = min(episodes, key=lambda e: e["reward"])["seed"]
    expected = {f"val_best_{best}.gif", f"val_worst_{worst}.gif"}  # one file each, even if best is worst
    assert set(_listing(run_dir / "videos")) == expected
    for name in expected:
        data = (run_dir / "videos" / name).read_bytes()
        assert data[:4] == b"GIF8" and len(data) > 1000


def test_a_second_evaluation_of_the_same_checkpoint_takes_its_scores_from_the_cache(end_to_end, tmp_path):
    """The first call kept both protocols' scores (the one driven for its plots too); a score alone drives nothing."""
    root, run_dir = end_to_end["root"], end_to_end["run"]
    assert end_to_end["done"].returncode == 0
    assert len(list((root / "experiments" / "run_scores").glob("*.json"))) == 2
    first = {name: json.loads((run_dir / "eval" / f"{name}.json").read_text()) for name in ("val", "benchmark")}
    scores_only = [*E2E, f"paths.root_dir='{root}'", "plots=false", "video.episodes=[]"]
    again = _evaluate("policy=run", f"run_dir='{run_dir}'", *scores_only, cwd=root)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "run episodes" not in again.stderr and "expert reference" not in again.stderr
    assert "val: the run's scores from the cache" in again.stdout and "benchmark: the run's scores" in again.stdout
    for name, report in first.items():
        assert json.loads((run_dir / "eval" / f"{name}.json").read_text()) == report  # the expert beside it too
    # another checkpoint is another key: a copy of the run with changed weights drives again
    other = tmp_path / "other"
    shutil.copytree(run_dir, other)
    checkpoint = read_checkpoint(other)
    key = next(k for k, v in checkpoint["network"].items() if v.is_floating_point())
    checkpoint["network"][key] = checkpoint["network"][key] + 1e-3
    save_checkpoint(other / CHECKPOINT, checkpoint)
    moved = _evaluate("policy=run", f"run_dir='{other}'", *scores_only, cwd=root)
    assert moved.returncode == 0, moved.stderr[-3000:]
    assert "run episodes (val)" in moved.stderr and "from the cache" not in moved.stdout


@pytest.mark.slow
def test_a_second_call_reuses_the_expert_cache(end_to_end):
    root = end_to_end["root"]
    assert end_to_end["done"].returncode == 0
    assert "expert reference" in end_to_end["done"].stderr  # the first call scored the expert
    cache = sorted((root / "experiments" / "expert_scores").glob("*.json"))
    stamps = {f: f.stat().st_mtime_ns for f in cache}
    again = _evaluate("policy=run", f"run_dir='{end_to_end['run']}'", *E2E, f"paths.root_dir='{root}'", cwd=root)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "expert reference" not in again.stderr
    assert "policy ÷ expert" in again.stdout
    assert sorted((root / "experiments" / "expert_scores").glob("*.json")) == cache
    assert {f: f.stat().st_mtime_ns for f in cache} == stamps


def _evaluate_in_process(run_dir: Path, root: Path) -> list[dict]:
    cfg = compose_config(
        "evaluate",
        [
            "policy=run",
            f"run_dir='{run_dir}'",
            "protocol=validation",
            "protocol.name=val",
            "protocol.seeds=[1000]",
            "protocol.max_steps=10",
            "benchmark=null",
            "compare_expert=false",
            "video.episodes=[]",
            "workers=1",
            f"paths.root_dir='{root}'",
        ],
    )
    return run(cfg)


def test_classification_runs_get_a_confusion_matrix(tiny, tmp_path):
    classes = tmp_path / "classification"
    train_tiny(tiny["store"], classes, "head=classification")
    regression = tmp_path / "regression"
    train_tiny(tiny["store"], regression)
    for run_dir in (classes, regression):
        reports = _evaluate_in_process(run_dir, tmp_path)
        assert [r["protocol"]["name"] for r in reports] == ["val"] and reports[0]["expert"] is None
        assert _is_png(run_dir / "plots" / "actions_val.png")
    assert _is_png(classes / "plots" / "confusion_val.png")
    assert not (regression / "plots" / "confusion_val.png").exists()


def test_the_expert_is_its_own_reference(tmp_path):
    done = _evaluate(
        "policy=expert",
        "protocol=validation",
        "protocol.name=val",
        "protocol.count=2",
        "protocol.max_steps=20",
        "benchmark=null",
        "video.episodes=[]",
        "workers=1",
        f"paths.root_dir='{tmp_path}'",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "total score (val, 2 seeds, 20 steps, policy=expert)" in done.stdout
    found = list(tmp_path.glob("experiments/evaluate/*/eval/val.json"))
    assert len(found) == 1, found
    report = json.loads(found[0].read_text())
    assert report["policy"] == "expert" and report["ratio"] == 1.0
    assert report["expert"]["summary"] == report["summary"]
    assert (found[0].parent / "val.csv").is_file()
    assert not (found[0].parents[1] / "videos").exists()
    assert not (tmp_path / "experiments" / "expert_scores").exists()  # no need to score the expert twice


SMALL = ["protocol=validation", "protocol.name=bad", "protocol.count=2", "protocol.max_steps=5"]
BAD = {
    "missing run": (["policy=run", "run_dir='{tmp}/nope'", *SMALL], "nope"),
    "unknown policy": (["policy=nobody", "run_dir='{run}'", *SMALL], "nobody"),
    "video of a seed outside the protocol": (
        ["policy=run", "run_dir='{run}'", *SMALL, "video.episodes=[12345]"],
        "12345",
    ),
    "protocol named like the benchmark": (
        ["policy=run", "run_dir='{run}'", "protocol=benchmark", "protocol.count=1", "protocol.max_steps=5"],
        "both named",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_sentence_and_writes_nothing(case, tiny, tmp_path):
    overrides, named = BAD[case]
    run_dir = tiny["run"]
    before = _listing(run_dir / "eval")
    args = [
        *(o.format(tmp=tmp_path, run=run_dir) for o in overrides),
        "benchmark.count=1",
        "benchmark.max_steps=5",
        "workers=1",
        f"paths.root_dir='{tmp_path}'",
    ]
    done = _evaluate(*args, cwd=tmp_path)
    assert done.returncode == 2, (done.stdout[-2000:], done.stderr[-3000:])
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and named in errors[0], done.stderr[-3000:]
    assert done.stderr.strip().startswith("error:")
    assert _listing(run_dir / "eval") == before
    assert not (tmp_path / "nope").exists()
    assert not (tmp_path / "experiments" / "expert_scores").exists()  # failed before scoring anything


def test_expert_reference_cache(env_cfg, expert_cfg, tmp_path, capsys):
    protocol = {"name": "cached", "seeds": [1000, 1001], "max_steps": 10}
    first = expert_reference(protocol, env_cfg, expert_cfg, 1, tmp_path)
    assert [s.seed for s in first] == [1000, 1001] and all(s.steps == 10 for s in first)
    assert "expert reference (cached)" in capsys.readouterr().err
    (file,) = tmp_path.glob("cached-*.json")
    stamp = file.stat().st_mtime_ns

    assert expert_reference(protocol, env_cfg, expert_cfg, 1, tmp_path) == first
    assert "expert reference" not in capsys.readouterr().err  # read, not scored
    assert file.stat().st_mtime_ns == stamp

    for corrupt in ("{not json", json.dumps({"episodes": [{"seed": 1000}]})):
        file.write_text(corrupt)
        assert expert_reference(protocol, env_cfg, expert_cfg, 1, tmp_path) == first
        err = capsys.readouterr().err
        assert "warning:" in err and str(file) in err and "expert reference (cached)" in err
        assert [e["reward"] for e in json.loads(file.read_text())["episodes"]] == [s.reward for s in first]

    slower = {**expert_cfg, "max_speed": expert_cfg["max_speed"] - 30.0}
    expert_reference(protocol, env_cfg, slower, 1, tmp_path)
    files = sorted(tmp_path.glob("cached-*.json"))
    assert len(files) == 2 and file in files
    other = next(f for f in files if f != file)
    assert json.loads(other.read_text())["expert"]["max_speed"] == slower["max_speed"]
    longer = {**protocol, "max_steps": 11}
    expert_reference(longer, env_cfg, expert_cfg, 1, tmp_path)
    assert len(list(tmp_path.glob("cached-*.json"))) == 3  # steps are part of the key too


def test_benchmark_seeds_are_held_out():
    from carbc.bench import BENCH_SEEDS_START

    cfg = compose_config("evaluate")
    benchmark = group_dict(cfg, "benchmark")
    seeds = protocol_seeds(benchmark)
    assert benchmark["name"] == "benchmark" and benchmark["max_steps"] == 1000
    assert len(seeds) == len(set(seeds)) == 100

    course = set(protocol_seeds(group_dict(cfg, "protocol")))
    assert group_dict(cfg, "protocol")["name"] == "leaderboard" and len(course) == 10
    data = group_dict(compose_config("train"), "data")
    validation = protocol_seeds(group_dict(compose_config("evaluate", ["protocol=validation"]), "protocol"))
    check = protocol_seeds(group_dict(compose_config("evaluate", ["protocol=expert_check"]), "protocol"))
    demos = range(data["first_seed"], data["first_seed"] + data["episodes"])
    assert set(demos) <= set(range(100000, 101000))
    assert set(validation) <= set(range(1000, 2000))
    assert set(check) <= set(range(300000, 301000))
    assert BENCH_SEEDS_START == 400000
    used = (
        course
        | set(range(100000, 101000))
        | set(range(1000, 2000))
        | set(range(300000, 301000))
        | set(range(400000, 401000))
    )
    assert not set(seeds) & used


@pytest.mark.slow
def test_a_multirun_evaluates_several_runs_through_the_cluster_launcher(tiny, tmp_path):
    """``python -m carbc.evaluate -m run_dir=<a>,<b> hydra/launcher=cluster_local``: each run scored in its own job."""
    runs = [tiny["run"], tmp_path / "second"]
    train_tiny(tiny["store"], runs[1], "seed=1")
    for run_dir in runs:  # only this command's reports count
        for report in (run_dir / "eval").glob("multi.*"):
            report.unlink()
    done = _evaluate(
        "-m",
        "policy=run",
        f"run_dir={runs[0]},{runs[1]}",
        "hydra/launcher=cluster_local",
        "protocol=leaderboard",
        "protocol.name=multi",
        "protocol.seeds=[1000]",
        "protocol.max_steps=10",
        "benchmark=null",
        "compare_expert=false",
        "plots=false",
        "video.episodes=[]",
        "workers=1",
        f"paths.root_dir='{tmp_path}'",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    sweeps = list((tmp_path / "experiments" / "evaluate" / "multirun").iterdir())
    assert len(sweeps) == 1 and len([d for d in sweeps[0].iterdir() if d.name[:2] in ("0_", "1_")]) == 2
    for run_dir in runs:
        report = json.loads((run_dir / "eval" / "multi.json").read_text())
        assert report["run_dir"] == str(run_dir) and report["summary"]["episodes"] == 1


def _report(rewards: dict[int, float]) -> dict:
    return {"protocol": {"name": "validation50"}, "episodes": [{"seed": k, "reward": v} for k, v in rewards.items()]}


def test_a_paired_gain_compares_seed_by_seed_with_its_standard_error():
    before = _report({1000: 100.0, 1001: 900.0, 1002: 500.0})
    after = _report({1002: 530.0, 1000: 110.0, 1001: 920.0})  # another order: matched by seed
    gain = paired_gain(after, before)
    assert gain["mean"] == pytest.approx(20.0) and gain["episodes"] == 3
    assert gain["stderr"] == pytest.approx(10.0 / 3**0.5)  # the differences 10, 20, 30: std 10
    assert gain_text(gain) == "+20.00 ± 5.77 over round 0 on the same seeds"
    one = paired_gain(_report({1000: 90.0}), _report({1000: 100.0}))
    assert one["stderr"] is None and gain_text(one) == "-10.00 over round 0 on the same seeds"
    with pytest.raises(ValueError, match="validation50 reports drove different seeds"):
        paired_gain(after, _report({1000: 100.0, 1001: 900.0, 1003: 500.0}))
