"""``carbc.report``: two real tiny training runs summarised into a Markdown table and a bar plot."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from carbc.config import CONF_DIR, compose_config
from carbc.report import main
from carbc.reports.tables import find_runs, markdown_table, summarise, write_report
from tests.tiny import TINY, train_tiny

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ROOT = Path(__file__).resolve().parents[1]
needs_matplotlib = pytest.mark.skipif(
    importlib.util.find_spec("matplotlib") is None, reason="the report's plot needs matplotlib"
)


@pytest.fixture(scope="module")
def store(store_path) -> Path:
    return store_path  # the session\'s tiny store (read only)


@pytest.fixture(scope="module")
def trained(store, tmp_path_factory) -> Path:
    """A "sweep" directory with two real runs, neither with Hydra's record of its choices
    (``.hydra/hydra.yaml``): classification (scored on a protocol named leaderboard, as
    training does it) and regression (scored on ``tiny``, with a Hydra
    ``.hydra/config.yaml`` holding interpolations, one of them unresolvable here)."""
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
    summary = {
        "mean": mean,
        "std": std,
        "min": mean - std,
        "median": mean,
        "max": mean + std,
        "lap_share": 0.0,
        "grass_share": 0.1,
        "episodes": 2,
    }
    return {
        "protocol": {"name": name, "max_steps": 600},
        "policy": "run",
        "summary": summary,
        "expert": {"summary": {**summary, "mean": expert_mean}},
        "ratio": ratio,
        "episodes": [
            {"seed": 1, "reward": mean - std, "steps": 600, "terminated": False},
            {"seed": 2, "reward": mean + std, "steps": 600, "terminated": False},
        ],
    }


def _old_report(name: str, rewards: list[float]) -> dict:
    return {
        "protocol": {"name": name, "seeds": [1, 2], "max_steps": 600},
        "policy": "run",
        "mean": sum(rewards) / len(rewards),
        "episodes": [{"seed": i, "reward": r, "steps": 600, "terminated": False} for i, r in enumerate(rewards)],
    }


def test_table_shows_both_runs_and_the_choice_that_differs(sweep):
    rows = summarise(find_runs([sweep]))
    assert [row["run"].name for row in rows] == ["head=classification", "head=regression"]  # scored one first
    assert {row["choices"]["head"] for row in rows} == {"ClassCodec", "RegressionCodec"}
    # implied by the head's target, ignored bookkeeping, and the unresolvable root: no columns
    assert not any(
        key.startswith(("head.classes", "paths", "protocol", "data.store", "logger")) for key in rows[0]["choices"]
    )
    classification, regression = rows
    summary = json.loads((sweep / "head=classification" / "summary.json").read_text())
    assert summary["protocol"] == "leaderboard" and classification["leaderboard"] == pytest.approx(summary["score"])
    assert regression["leaderboard"] is None and regression["benchmark"] is None and regression["ratio"] is None
    assert regression["label"] == "head=RegressionCodec"

    table = markdown_table(rows, relative_to=sweep).splitlines()
    assert table[0] == "| run | head | score (protocol) | leaderboard | benchmark | × expert | train s |"
    assert table[2].startswith(
        f"| head=classification | ClassCodec | {summary['score']:.1f} (leaderboard) | {summary['score']:.1f} | – | – | "
    )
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
    assert (
        line.startswith("| head=regression | RegressionCodec | ")
        and " (tiny) | 512.3 | 200.0 ± 100.0 | 0.63 | " in line
    )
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
    done = subprocess.run(
        [sys.executable, "-m", "carbc.report", str(sweep), "--name", "smoke"],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "RegressionCodec" in done.stdout and (sweep / "smoke.md").is_file()
    assert (sweep / "smoke.png").read_bytes().startswith(PNG_SIGNATURE)


def test_without_matplotlib_the_report_is_one_error_and_nothing_written(sweep, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    assert main([str(sweep), "--out", str(sweep / "reports")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "pip install matplotlib" in err[0]
    assert not (sweep / "reports").exists()


def _hydra_record(run_dir: Path, overrides: list[str]) -> None:
    """Write the ``.hydra/`` files Hydra leaves in a job directory (hydra.yaml, overrides.yaml,
    config.yaml, all unresolved), as if ``run_dir`` had been trained by ``python -m carbc.train overrides``."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides, return_hydra_config=True)
    hydra = OmegaConf.to_container(cfg.hydra, resolve=False, enum_to_str=True)
    (run_dir / ".hydra").mkdir(exist_ok=True)
    (run_dir / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": hydra}, sort_keys=False))
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(hydra["overrides"]["task"])))
    OmegaConf.save(compose_config("train", overrides), run_dir / ".hydra" / "config.yaml")


@pytest.fixture(scope="module")
def multilabel(store, tmp_path_factory) -> Path:
    """Three real runs with Hydra's records, as a sweep leaves them: ``head=multilabel``,
    ``head=multilabel_fine`` (the same codec class, other options), and ``multilabel_fine``
    with ``optimizer.lr=1e-4``."""
    sweep = tmp_path_factory.mktemp("multilabel") / "sweep"
    for name, overrides in (
        ("0_head-multilabel", ["head=multilabel"]),
        ("1_head-multilabel_fine", ["head=multilabel_fine"]),
        ("2_head-multilabel_fine__optimizer.lr-1e-4", ["head=multilabel_fine", "optimizer.lr=1e-4"]),
    ):
        run_dir = sweep / name
        train_tiny(store, run_dir, *overrides)
        _hydra_record(run_dir, [*TINY, f"data.store={store}", f"paths.root_dir='{run_dir}'", *overrides])
    return sweep


def test_the_hydra_choices_name_the_config_group_options(multilabel, capsys):
    runs = [multilabel / "0_head-multilabel", multilabel / "1_head-multilabel_fine"]
    rows = {row["run"].name: row for row in summarise(runs)}
    assert {name: row["choices"] for name, row in rows.items()} == {
        "0_head-multilabel": {"head": "multilabel"},
        "1_head-multilabel_fine": {"head": "multilabel_fine"},
    }
    assert {row["choices_from"] for row in rows.values()} == {"hydra"}
    assert rows["1_head-multilabel_fine"]["label"] == "head=multilabel_fine"
    table = markdown_table(list(rows.values()), relative_to=multilabel).splitlines()
    assert table[0] == "| run | head | score (protocol) | leaderboard | benchmark | × expert | train s |"
    assert any(line.startswith("| 1_head-multilabel_fine | multilabel_fine | ") for line in table)

    # an overridden value is a column too: the value each run used, from its checkpoint
    rows = {row["run"].name: row["choices"] for row in summarise(find_runs([multilabel]))}
    assert rows == {
        "0_head-multilabel": {"head": "multilabel", "optimizer.lr": "0.001"},
        "1_head-multilabel_fine": {"head": "multilabel_fine", "optimizer.lr": "0.001"},
        "2_head-multilabel_fine__optimizer.lr-1e-4": {"head": "multilabel_fine", "optimizer.lr": "0.0001"},
    }


def test_without_hydra_s_record_the_checkpoint_configs_are_compared(multilabel, tmp_path):
    sweep = Path(shutil.copytree(multilabel, tmp_path / "sweep"))
    (sweep / "1_head-multilabel_fine" / ".hydra" / "hydra.yaml").unlink()  # e.g. a run trained in-process
    rows = {row["run"].name: row for row in summarise(find_runs([sweep]))}
    assert {row["choices_from"] for row in rows.values()} == {"checkpoint"}
    fine, plain = rows["1_head-multilabel_fine"]["choices"], rows["0_head-multilabel"]["choices"]
    assert "head" not in fine  # the same class: only its options differ
    assert (plain["head.decode"], fine["head.decode"]) == ("threshold", "expectation")
    assert (plain["optimizer.lr"], rows["2_head-multilabel_fine__optimizer.lr-1e-4"]["choices"]["optimizer.lr"]) == (
        "0.001",
        "0.0001",
    )
    assert not any(key.startswith(("paths", "protocol", "data.store", "logger")) for key in fine)


def test_hydra_s_record_is_read_as_it_is_saved_without_resolving(sweep, capsys):
    classification, regression = sweep / "head=classification", sweep / "head=regression"
    _hydra_record(classification, [*TINY, "head=classification", "protocol.name=leaderboard", "seed=0"])
    _hydra_record(regression, [*TINY, "head=regression", "paths.root_dir=${hydra:runtime.cwd}"])
    hydra = yaml.safe_load((regression / ".hydra" / "hydra.yaml").read_text())["hydra"]
    assert hydra["job"]["num"] == "???" and "${" in hydra["run"]["dir"]  # unresolvable here: never resolved
    rows = {row["run"].name: row["choices"] for row in summarise(find_runs([sweep]))}
    # protocol and paths are bookkeeping; seed=0 is what both used
    assert rows == {"head=classification": {"head": "classification"}, "head=regression": {"head": "regression"}}
    (regression / ".hydra" / "overrides.yaml").write_text("[head=regression, seed=1, '+extra=[a,b]']\n")
    rows = {row["run"].name: row["choices"] for row in summarise(find_runs([sweep]))}
    # seed: the checkpoint's (both trained with 0); +extra is in no checkpoint: the value as typed
    assert rows["head=regression"] == {"head": "regression", "extra": "[a,b]"}
    assert rows["head=classification"] == {"head": "classification", "extra": "–"}

    (regression / ".hydra" / "hydra.yaml").write_text("hydra: {runtime: {}}\n")
    assert main([str(sweep)]) == 2  # a record without choices is named
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {regression / '.hydra' / 'hydra.yaml'} has no hydra.runtime")


SAFE_TARGETS = {"head": "carbc.learning.codecs.RegressionCodec", "network": "carbc.learning.networks.ConvPolicyNet"}


def _crafted(target: str, victim: Path) -> dict:
    """A node naming ``target`` with the arguments that would write (or remove) ``victim`` if it were built."""
    arguments = {
        "builtins.open": {"file": str(victim / "opened"), "mode": "w"},
        "os.system": {"command": f"touch {victim / 'system'}"},
        "pathlib.Path.write_text": {"_args_": [str(victim / "written"), "pwned"]},
        "shutil.rmtree": {"path": str(victim)},
        "numpy.save": {"file": str(victim / "saved.npy"), "arr": [1, 2]},
    }
    return {"_target_": target, **arguments[target]}


@pytest.mark.parametrize("group", ["head", "network"])
@pytest.mark.parametrize(
    "target", ["builtins.open", "os.system", "pathlib.Path.write_text", "shutil.rmtree", "numpy.save"]
)
def test_a_crafted_hydra_config_target_is_refused_and_nothing_runs(sweep, tmp_path, capsys, group, target):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep").write_text("still here")
    file = sweep / "head=regression" / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(file.read_text())
    assert cfg[group]["_target_"] == SAFE_TARGETS[group]
    cfg[group] = _crafted(target, victim)
    file.write_text(yaml.safe_dump(cfg))
    assert main([str(sweep)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(file) in err[0] and repr(target) in err[0], err
    assert captured.out == ""
    assert not (sweep / "report.md").exists() and not (sweep / "report.png").exists()
    assert sorted(p.name for p in victim.iterdir()) == ["keep"]  # nothing opened, touched, written or removed


@pytest.mark.slow
def test_the_command_line_refuses_a_crafted_hydra_config(sweep, tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    file = sweep / "head=regression" / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(file.read_text())
    cfg["network"] = _crafted("os.system", victim)
    file.write_text(yaml.safe_dump(cfg))
    done = subprocess.run(
        [sys.executable, "-m", "carbc.report", str(sweep)],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2 and done.stdout == ""
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {file}: network._target_='os.system' is refused"), err
    assert list(victim.iterdir()) == [] and not list(sweep.glob("report.*"))
