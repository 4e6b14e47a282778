"""Concurrent collection of one named store: one process collects, the others wait and reuse it.

Every process is a real ``python -m carbc.<entry point>``. To make two collections of
the same store overlap without racing the clock, :class:`~tests.processes.PauseMidEpisode` (a Hydra
callback) holds the first one mid-episode until the test sees the second one wait.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from carbc.config import compose_config, group_dict
from carbc.demos.collection import collect_expert_store
from carbc.demos.store import DemoStore
from tests.processes import start, wait_until

pytestmark = pytest.mark.slow  # real processes racing for one store

WAIT_S = 300  # generous: a stuck process fails the test, a slow machine does not
SEEDS = [100000, 100001]
COLLECT = ["episodes=2", "max_steps=30", "workers=1", "name=two"]
WAITS = "waiting for another process collecting"


def _finish(process: subprocess.Popen, log: Path) -> str:
    """Wait for ``process``; it must exit 0. Its output."""
    code = process.wait(timeout=WAIT_S)
    out = log.read_text()
    assert code == 0, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    return out


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> DemoStore:
    """The same two episodes collected by one process alone: what every concurrent collection must write."""
    cfg = compose_config("collect")
    path = tmp_path_factory.mktemp("single") / "two"
    env, expert = group_dict(cfg, "env"), group_dict(cfg, "expert")
    return collect_expert_store(path, env, expert, SEEDS, 30, workers=1, noise=cfg.noise)[0]  # with its DART noise


def _assert_one_store_like(demos: Path, single: DemoStore) -> None:
    """``demos`` holds the store ``two`` (equal to ``single``), its lock file, and nothing else."""
    assert sorted(p.name for p in demos.iterdir()) == [".two.lock", "two"]  # no .two.partial, no staging directory
    got = DemoStore.load(demos / "two", verify=True)
    assert got.manifest["content_sha256"] == single.manifest["content_sha256"]
    assert got.manifest == single.manifest  # same frames, seeds, lengths, expert and env config, versions
    assert json.loads((demos / "two" / "manifest.json").read_text())["seeds"] == SEEDS


def test_a_second_collection_of_the_same_store_waits_for_the_first_and_reuses_it(tmp_path, single):
    demos = tmp_path / "experiments" / "demos"
    marker, release = tmp_path / "paused", tmp_path / "release"
    args = [
        *COLLECT,
        f"paths.root_dir='{tmp_path}'",
        "+hydra.callbacks.pause._target_=tests.processes.PauseMidEpisode",
        f"+hydra.callbacks.pause.marker='{marker}'",
        f"+hydra.callbacks.pause.release='{release}'",
    ]
    first_log, second_log = tmp_path / "first.log", tmp_path / "second.log"
    first = start("carbc.collect", args, first_log)
    try:
        wait_until(marker.exists, [first], first_log)  # mid-episode, the store's lock held
        second = start("carbc.collect", args, second_log)  # the very same command
        try:
            # it waits (the fixed code), or it collects the store itself and ends (the race this test is about)
            wait_until(lambda: WAITS in second_log.read_text() or second.poll() is not None, [first], second_log)
            assert second.poll() is None, f"did not wait:\n{second_log.read_text()[-3000:]}"
            release.touch()
            first_out, second_out = _finish(first, first_log), _finish(second, second_log)
        finally:
            second.kill()
    finally:
        release.touch()
        first.kill()
    store = demos / "two"
    assert f"wrote 2 episodes, 60 frames to {store}" in first_out
    waits = [line for line in second_out.splitlines() if WAITS in line]
    assert waits == [f"{WAITS} {store}"], second_out[-3000:]
    assert f"reusing demonstrations {store} (60 frames" in second_out and "wrote" not in second_out
    _assert_one_store_like(demos, single)


def test_two_collections_of_the_same_store_started_at_once_write_it_once(tmp_path, single):
    demos = tmp_path / "experiments" / "demos"
    args = [*COLLECT, f"paths.root_dir='{tmp_path}'"]
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    processes = [start("carbc.collect", args, log) for log in logs]
    try:
        outs = [_finish(process, log) for process, log in zip(processes, logs, strict=True)]
    finally:
        for process in processes:
            process.kill()
    store = demos / "two"
    wrote = [out for out in outs if f"wrote 2 episodes, 60 frames to {store}" in out]
    reused = [out for out in outs if f"reusing demonstrations {store} (60 frames" in out]
    assert len(wrote) == 1 and len(reused) == 1, outs  # one collected; the other waited (or came late) and reused
    _assert_one_store_like(demos, single)


# ---------------------------------------------------------------- a sweep collecting its store


def test_a_parallel_sweep_from_no_store_collects_it_once_and_runs_every_job(tmp_path):
    args = [
        sys.executable,
        "-m",
        "carbc.train",
        "-m",
        "hydra/launcher=parallel",
        "train.threads=1",
        "workers=1",
        "head=regression,classification",
        "experiment=fast_dev_run",
        f"paths.root_dir='{tmp_path}'",
        # smaller than fast_dev_run where the store does not depend on it: the network, steps, scoring
        "train.steps=6",
        "train.eval_every=3",
        "train.log_every=2",
        "train.batch_size=8",
        "protocol.seeds=[1000]",
        "protocol.max_steps=10",
        "network.channels=[4,8]",
        "network.kernels=[5,3]",
        "network.strides=[4,4]",
        "network.hidden=[16]",
    ]
    done = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    (sweep,) = (tmp_path / "experiments" / "fast_dev_run" / "multirun").iterdir()
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(jobs) == 2, jobs
    for job in jobs:
        assert (job / "summary.json").is_file(), f"{job.name}: no summary.json"
    demos = tmp_path / "experiments" / "demos"
    name = "expert-dart0.1-rho0.9-2x60-seed100000"  # the default DART recording
    assert sorted(p.name for p in demos.iterdir()) == [f".{name}.lock", name]  # one store, no partial left
    store = DemoStore.load(demos / name, verify=True)
    assert store.manifest["seeds"] == SEEDS and store.manifest["episodes"] == 2
    # one job collected it; the other waited for it (or came after it) and reused it
    assert done.stdout.count(f"reusing demonstrations {store.path} (") == 1, done.stdout[-3000:]
    assert done.stdout.count(f"{WAITS} {store.path}") <= 1, done.stdout[-3000:]
