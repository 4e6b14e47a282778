"""Hydra multiruns of `python -m carbc.train`: job directories, sweep reports, Optuna, launchers.

Every run here is a real subprocess (``python -m carbc.train -m ...``) on a tiny
demonstration store (:func:`tests.tiny.tiny_store`) with the :data:`tests.tiny.TINY`
overrides, so each job trains a few steps and scores one 10-step episode.
"""

from __future__ import annotations

import json
import pickle
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import get_class
from omegaconf import OmegaConf

from carbc.config import CONF_DIR, compose_config
from carbc.config.resolvers import MAX_NAME, job_dir_name
from tests.tiny import TINY

STAMP = re.compile(r"\d{4}-\d{2}-\d{2}_\d{2}-\d{2}-\d{2}")
LAUNCHERS = {  # conf/hydra/launcher/<name>.yaml -> the Hydra launcher class it selects
    "parallel": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
    "cluster": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
    "cluster_local": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher",
}
SWEEPERS = {"optuna": "hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper"}  # conf/hparams_search/
CODECS = {"classification": "carbc.learning.codecs.ClassCodec", "regression": "carbc.learning.codecs.RegressionCodec"}


@pytest.fixture(scope="module")
def store(store_path) -> Path:
    return store_path  # the session\'s tiny store (read only)


def _train(
    store: Path, root: Path, *overrides: str, multirun: bool = True, name_root: bool = True
) -> subprocess.CompletedProcess:
    """``python -m carbc.train [-m] ...`` in ``root`` (its experiments/ go there), tiny and on ``store``.

    ``name_root=False`` leaves ``paths.root_dir`` to its default (the working directory).
    """
    root.mkdir(parents=True, exist_ok=True)
    args = [
        sys.executable,
        "-m",
        "carbc.train",
        *(["-m"] if multirun else []),
        *([f"paths.root_dir='{root}'"] if name_root else []),
        f"data.store='{store}'",
        *TINY,
        *overrides,
    ]
    done = subprocess.run(args, check=False, capture_output=True, text=True, timeout=600, cwd=root)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return done


def _sweep_dir(root: Path, task: str) -> Path:
    """The one ``<root>/experiments/<task>/multirun/<date>_<time>/`` a multirun made."""
    sweeps = list((root / "experiments" / task / "multirun").iterdir())
    assert len(sweeps) == 1, sweeps
    assert STAMP.fullmatch(sweeps[0].name), sweeps[0].name
    return sweeps[0]


def _jobs(sweep: Path) -> list[Path]:
    """The job directories of a sweep, by job number."""
    jobs = [p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return sorted(jobs, key=lambda p: int(p.name.split("_", 1)[0]))


def _assert_complete_job(job: Path, num: int) -> dict:
    """A job directory holds what a single run's does, named by the carbc_job_dir resolver; returns its config."""
    for name in (
        "checkpoint.pt",
        "last.pt",
        "summary.json",
        "run_info.json",
        "eval/tiny.json",
        ".hydra/config.yaml",
        ".hydra/overrides.yaml",
        ".hydra/hydra.yaml",
    ):
        assert (job / name).is_file(), f"{job.name}: no {name}"
    assert list((job / "metrics").rglob("*.csv")), f"{job.name}: no metrics"
    hydra_cfg = OmegaConf.load(job / ".hydra" / "hydra.yaml").hydra
    assert hydra_cfg.job.num == num
    assert job.name == job_dir_name(num, hydra_cfg.job.override_dirname)  # <num>_<its overrides>, one level
    assert job.name.startswith(f"{num}_") and "/" not in job.name and len(job.name) <= MAX_NAME + len(f"{num}_")
    assert Path(hydra_cfg.runtime.output_dir) == job
    summary = json.loads((job / "summary.json").read_text())
    assert summary["protocol"] == "tiny" and isinstance(summary["score"], float)
    config = torch.load(job / "checkpoint.pt", map_location="cpu", weights_only=True)["config"]
    saved = OmegaConf.load(job / ".hydra" / "config.yaml")  # unresolved; the checkpoint's is resolved
    assert config["head"] == OmegaConf.to_container(saved.head) and config["env"] == OmegaConf.to_container(saved.env)
    return config


def _assert_report_lists(sweep: Path, jobs: list[Path]) -> None:
    markdown = (sweep / "report.md").read_text()
    assert f"{len(jobs)} runs" in markdown
    for job in jobs:
        assert f"| {job.name} |" in markdown, job.name
    assert (sweep / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- job directory names


def test_job_dir_name_is_safe_short_and_deterministic():
    # what Hydra hands over with conf/hydra/default.yaml's separators (item_sep "__", kv_sep "-")
    assert job_dir_name(0, "head-regression__seed-1") == "0_head-regression__seed-1"
    assert job_dir_name(3, "") == "3_defaults"  # a job without overrides
    # values as typed: a list, a path, quotes, spaces, a negative number
    assert job_dir_name(2, "augmentation.random-[shift,noise]__seed--1") == "2_augmentation.random-shift+noise__seed--1"
    assert job_dir_name("7", r"train.init_from-/a/b\c") == "7_train.init_from-_a_b_c"
    assert job_dir_name(4, "head.decode-'expectation'__x-{a: 1}__y-${z}~ *?$") == (
        "4_head.decode-expectation__x-a__1__y-_z_____"
    )
    assert job_dir_name(1, "x-a\0b=c,d") == "1_x-a_b_c+d"
    exact = "k-" + "v" * (MAX_NAME - 2)
    assert job_dir_name(12, exact) == f"12_{exact}"  # MAX_NAME characters: kept whole
    long_a, long_b = "a-" + "x" * 300 + "__b-1", "a-" + "x" * 300 + "__b-2"  # the same first 300 characters
    for long in (long_a, long_b, exact + "v"):
        name = job_dir_name(12, long)
        assert len(name) == MAX_NAME + len("12_")  # cut to MAX_NAME characters after the prefix
        assert name.startswith("12_" + long[: MAX_NAME - 9]) and re.fullmatch(r".*@[0-9a-f]{8}", name)
    assert job_dir_name(12, long_a) != job_dir_name(12, long_b)  # the hash of the whole name tells them apart
    assert job_dir_name(12, long_a) == job_dir_name("12", long_a)  # deterministic (no per-process hash seed)
    long_path = "/".join(["dir"] * 100)
    assert "/" not in job_dir_name(0, long_path) and len(job_dir_name(0, long_path)) == MAX_NAME + 2
    parser = OverridesParser.create()
    for name in (job_dir_name(5, "a-[x,y]__b-'q r'__c-{d: e}"), job_dir_name(9, long_a)):
        (override,) = parser.parse_overrides([f"run_dir=experiments/train/multirun/x/{name}"])  # no quoting needed
        assert override.value() == f"experiments/train/multirun/x/{name}" and not override.is_sweep_override()


def test_job_dir_name_settings_are_hydra_s_own():
    job = compose_hydra(
        [
            "head=classification",
            "workers=1",
            "train.threads=1",
            "resume=false",
            "seed=3",
            "augmentation.random=[shift,noise]",
        ]
    ).hydra.job
    assert job.override_dirname == "augmentation.random-[shift,noise]__head-classification__seed-3"  # bookkeeping out
    assert job_dir_name(0, job.override_dirname) == "0_augmentation.random-shift+noise__head-classification__seed-3"


# --------------------------------------------------------------------------- basic sweeper


def test_two_job_multirun_has_one_complete_directory_per_job_and_a_report(store, tmp_path):
    done = _train(store, tmp_path, "head=classification,regression", name_root=False)  # as `make sweep` runs
    sweep = _sweep_dir(tmp_path, "train")
    assert (sweep / "multirun.yaml").is_file()
    jobs = _jobs(sweep)
    assert len(jobs) == 2
    for num, (job, head) in enumerate(zip(jobs, ("classification", "regression"), strict=True)):
        assert job.name.startswith(f"{num}_") and f"__head-{head}__" in job.name
        assert "," not in job.name and "=" not in job.name and "network.channels-4+8" in job.name  # TINY's list
        assert "paths.root_dir" not in job.name and "data.store" not in job.name  # excluded from names
        assert "workers" not in job.name
        config = _assert_complete_job(job, num)
        assert config["head"]["_target_"] == CODECS[head]
        assert f"head={head}" in OmegaConf.load(job / ".hydra" / "overrides.yaml")
        # the job directory is one unquoted override, as `make evaluate RUN=<job dir>` passes it
        assert compose_config("evaluate", ["policy=run", f"run_dir={job}"]).run_dir == str(job)
    _assert_report_lists(sweep, jobs)
    markdown = (sweep / "report.md").read_text()
    for job, head in zip(jobs, ("classification", "regression"), strict=True):  # the config group's option
        assert f"| {job.name} | {head} |" in markdown
    assert f"sweep report: {sweep / 'report.md'}" in done.stdout


# --------------------------------------------------------------------------- Optuna


@pytest.fixture(scope="module")
def optuna_sweeps(store, tmp_path_factory) -> list[Path]:
    """The same 2-trial Optuna search twice: with ``-m``, and without (hparams_search sets hydra.mode)."""
    sweeps = []
    for multirun in (True, False):
        root = tmp_path_factory.mktemp("optuna")
        _train(store, root, "hparams_search=optuna", "hydra.sweeper.n_trials=2", multirun=multirun)
        sweeps.append(_sweep_dir(root, "hparams_search"))
    return sweeps


def _sampled(job: Path, keys) -> dict:
    """The values the sweeper gave a job for the searched ``keys`` (from its overrides.yaml)."""
    pairs = (line.split("=", 1) for line in OmegaConf.load(job / ".hydra" / "overrides.yaml"))
    return {key: value for key, value in pairs if key in set(keys)}


@pytest.mark.slow
def test_optuna_search_runs_its_trials_and_writes_the_best(optuna_sweeps):
    sweep = optuna_sweeps[0]
    space = compose_hydra(["hparams_search=optuna"]).hydra.sweeper.params
    searched = set(space) - {"train.batch_size"}  # TINY fixes train.batch_size=8: a command-line value wins
    jobs = _jobs(sweep)
    assert len(jobs) == 2
    scores = []
    for num, job in enumerate(jobs):
        config = _assert_complete_job(job, num)
        assert config["task_name"] == "hparams_search" and config["protocol"]["seeds"] == [1000]  # tiny protocol won
        assert config["train"]["batch_size"] == 8
        sampled = _sampled(job, space)
        assert set(sampled) == set(space) and sampled["train.batch_size"] == "8"  # fixed, not sampled
        assert 1e-4 <= float(sampled["optimizer.lr"]) <= 3e-3 and config["optimizer"]["lr"] == float(
            sampled["optimizer.lr"]
        )
        assert 0.0 <= float(sampled["network.dropout"]) <= 0.5
        assert int(sampled["env.frame_stack"]) in (1, 2, 4) and config["env"]["frame_stack"] == int(
            sampled["env.frame_stack"]
        )
        assert sampled["augmentation"] in ("none", "mirror", "mirror_colour_shift")
        scores.append(json.loads((job / "summary.json").read_text())["score"])
    results = OmegaConf.load(sweep / "optimization_results.yaml")
    assert set(results.best_params) == searched
    assert results.best_value == pytest.approx(max(scores))  # maximised: the score main returns
    best = [_sampled(job, searched) for job, score in zip(jobs, scores, strict=False) if score == results.best_value]
    assert {k: str(v) for k, v in results.best_params.items()} in best  # the params of a best trial
    _assert_report_lists(sweep, jobs)


@pytest.mark.slow
def test_optuna_search_is_reproducible(optuna_sweeps):
    first, again = optuna_sweeps
    keys = compose_hydra(["hparams_search=optuna"]).hydra.sweeper.params
    assert [_sampled(job, keys) for job in _jobs(first)] == [_sampled(job, keys) for job in _jobs(again)]
    assert [job.name for job in _jobs(first)] == [job.name for job in _jobs(again)]
    assert OmegaConf.load(first / "optimization_results.yaml") == OmegaConf.load(again / "optimization_results.yaml")


# --------------------------------------------------------------------------- launchers


@pytest.mark.slow
def test_cluster_local_launcher_runs_a_job_through_submitit(store, tmp_path):
    done = _train(store, tmp_path, "hydra/launcher=cluster_local", "head=classification")
    assert "Submitit 'local' sweep output dir" in done.stdout
    sweep = _sweep_dir(tmp_path, "train")
    (job,) = _jobs(sweep)
    _assert_complete_job(job, 0)
    _assert_report_lists(sweep, [job])
    logs = [p for p in (sweep / ".submitit").iterdir() if p.name.isdigit()]  # .submitit/<job id>/
    assert len(logs) == 1, list((sweep / ".submitit").iterdir())
    (out,) = logs[0].glob("*_0_log.out")
    assert "total score (tiny, 1 seeds, 10 steps)" in out.read_text()
    (result,) = logs[0].glob("*_0_result.pkl")
    status, job_return = pickle.loads(result.read_bytes())
    assert status == "success"
    assert job_return.return_value == pytest.approx(json.loads((job / "summary.json").read_text())["score"])


@pytest.mark.slow
def test_parallel_launcher_runs_two_jobs_with_joblib(store, tmp_path):
    done = _train(
        store, tmp_path, "hydra/launcher=parallel", "train.threads=1", "workers=1", "head=classification,regression"
    )
    assert "Joblib.Parallel(n_jobs=2" in done.stdout
    sweep = _sweep_dir(tmp_path, "train")
    jobs = _jobs(sweep)
    assert len(jobs) == 2
    for num, (job, head) in enumerate(zip(jobs, ("classification", "regression"), strict=False)):
        config = _assert_complete_job(job, num)
        assert config["head"]["_target_"] == CODECS[head] and config["train"]["threads"] == 1
        launcher = OmegaConf.load(job / ".hydra" / "hydra.yaml").hydra.launcher._target_
        assert launcher == LAUNCHERS["parallel"]
    _assert_report_lists(sweep, jobs)


# --------------------------------------------------------------------------- configs compose


def compose_hydra(overrides):
    """``conf/train.yaml`` composed with ``overrides``, the ``hydra`` node included."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides), return_hydra_config=True)


def _names(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


@pytest.mark.parametrize("name", _names("hydra/launcher"))
def test_every_launcher_config_composes(name):
    assert name in LAUNCHERS, f"conf/hydra/launcher/{name}.yaml: add the launcher it selects to LAUNCHERS"
    cfg = compose_hydra([f"hydra/launcher={name}"])
    launcher = OmegaConf.to_container(cfg.hydra.launcher)  # unresolved: ${hydra.sweep.dir} needs a run
    assert launcher["_target_"] == LAUNCHERS[name]
    get_class(launcher["_target_"])  # the plugin is installed
    if name.startswith("cluster"):  # logs in the sweep directory, a time limit, CPU-only by default
        assert launcher["submitit_folder"] == "${hydra.sweep.dir}/.submitit/%j"
        assert launcher["timeout_min"] > 0 and launcher["gpus_per_node"] == 0
    else:
        assert launcher["n_jobs"] == 2
    sweep = OmegaConf.to_container(cfg.hydra.sweep)
    assert sweep["subdir"] == "${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}"


@pytest.mark.parametrize("name", _names("hparams_search"))
def test_every_search_config_composes(name):
    assert name in SWEEPERS, f"conf/hparams_search/{name}.yaml: add the sweeper it selects to SWEEPERS"
    cfg = compose_hydra([f"hparams_search={name}"])
    assert cfg.hydra.sweeper._target_ == SWEEPERS[name]
    get_class(cfg.hydra.sweeper._target_)
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN" and cfg.task_name == "hparams_search"
    assert cfg.protocol.name == "validation10"  # tuned on validation seeds, never the course's
    assert cfg.hydra.sweeper.direction == "maximize" and cfg.hydra.sweeper.sampler.seed is not None
    parser = OverridesParser.create()
    for key, value in cfg.hydra.sweeper.params.items():
        (override,) = parser.parse_overrides([f"{key}={value}"])
        assert override.is_sweep_override(), f"{key}: {value}"
        if (CONF_DIR / key).is_dir():  # a config group: every choice is one of its files
            options = list(override.sweep_string_iterator())
            assert options and all((CONF_DIR / key / f"{option}.yaml").is_file() for option in options), key
        else:
            assert OmegaConf.select(cfg, key) is not None, f"{key} is not in the config"
    with pytest.raises(Exception, match="Multiple values for hparams_search"):
        compose_hydra([f"+hparams_search={name}"])  # train.yaml has the slot: no '+'


def test_heads_sweep_experiment_sweeps_heads_times_augmentations():
    cfg = compose_hydra(["experiment=heads_sweep"])
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN" and cfg.task_name == "heads_sweep"
    params = cfg.hydra.sweeper.params
    assert set(params) == {"head", "augmentation"}
    heads, augmentations = params.head.split(","), params.augmentation.split(",")
    assert heads == ["classification", "multilabel_fine", "regression", "mixture"]
    assert augmentations == ["none", "mirror"]
    for head in heads:
        for augmentation in augmentations:  # each of the 8 jobs composes
            job = compose_hydra(["experiment=heads_sweep", f"head={head}", f"augmentation={augmentation}"])
            choices = job.hydra.runtime.choices
            assert (choices.head, choices.augmentation, choices.experiment) == (head, augmentation, "heads_sweep")
            assert job.head._target_.startswith("carbc.learning.codecs.")
