"""Faults: work killed (``kill -9``) or interrupted (Ctrl-C) continues exactly; bad checkpoints are refused.

* training killed with SIGKILL, then the same command with ``resume=true``: the final
  weights and metric CSVs are those of an uninterrupted run, bit for bit;
* training interrupted with SIGINT or SIGTERM: it saves the current step, exits 130 / 143 with the command
  that continues, and that command finishes the run bit-identically;
* collection killed with SIGKILL mid-episode: the finished episodes are intact, the one
  in progress leaves nothing, and the same command collects only the missing episodes
  into a store equal to an uninterrupted one;
* a truncated checkpoint, or one holding pickled code, is one clear sentence (and the
  code never runs), in-process and on the command line; so is a truncated ``last.pt``.

Every process is a real ``python -m carbc.<entry point>`` and every signal a real one.
To stop a process at a chosen point without racing the clock, the test drives it
through Hydra's own extension points: training logs through :class:`PausingLogger`
(``logger._target_``), collection runs a :class:`~tests.processes.PauseMidEpisode` callback
(``hydra.callbacks``). Each writes a marker file at its point and waits there; the test
sees the marker and sends the signal. Both pause only once (no marker yet), so the very
same command line, run again, goes straight through.
"""

from __future__ import annotations

import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.record.loggers import CSVLogger

from carbc.config import compose_config, group_dict
from carbc.demos.collection import collect_expert_store
from carbc.demos.store import FRAME_KEYS, DemoStore, load_episode
from carbc.learning.checkpoints import CHECKPOINT, LAST, CheckpointError, read_checkpoint
from tests.processes import REPO, WAIT_S, pause, start, wait_until
from tests.test_bad_config import _one_sentence
from tests.tiny import TINY, train_tiny


def _with(base: list[str], *overrides: str) -> list[str]:
    """``base`` Hydra overrides with some keys set to other values (a key may be given only once)."""
    keys = {o.split("=", 1)[0] for o in overrides}
    return [o for o in base if o.split("=", 1)[0] not in keys] + list(overrides)


# 40 steps, validation and last.pt every 5, every step logged (so any step can be a pause point)
TRAIN = _with(TINY, "train.steps=40", "train.eval_every=5", "train.log_every=1", "augmentation=all")
SEEDS = [100000, 100001, 100002, 100003]
COLLECT = ["episodes=4", "max_steps=40", "workers=1", "name=four"]


# ---------------------------------------------------------------- pause points (they run in the child process)


class PausingLogger(CSVLogger):
    """The CSV logger, except that the first time ``pause_at`` is logged it pauses (:func:`_pause`).

    No pause when ``marker`` already exists: a resumed run goes straight through.
    """

    def __init__(self, exp_name: str, log_dir: str, pause_at: int, marker: str, release: str | None = None):
        super().__init__(exp_name=exp_name, log_dir=log_dir)
        self.pause_at, self.marker = pause_at, Path(marker)
        self.release = Path(release) if release else None

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        super().log_scalar(name, value, step=step)
        if step == self.pause_at and not self.marker.exists():
            pause(self.marker, self.release)


# ---------------------------------------------------------------- processes


def _run(args: list[str], log: Path) -> tuple[int, str]:
    """Run a command line (``python -m ...``) to its end; (exit code, its output)."""
    with open(log, "w") as out:
        code = subprocess.run(
            [sys.executable, *args[1:]], cwd=REPO, stdout=out, stderr=subprocess.STDOUT, timeout=WAIT_S
        ).returncode
    return code, log.read_text()


# ---------------------------------------------------------------- training


@pytest.fixture(scope="module")
def store(store_path) -> Path:
    return store_path  # the session\'s tiny store (read only)


def _train_args(store: Path, root: Path, run_dir: Path, *more: str) -> list[str]:
    return [
        "python",
        "-m",
        "carbc.train",
        *TRAIN,
        f"data.store='{store}'",
        f"paths.root_dir='{root}'",
        f"hydra.run.dir='{run_dir}'",
        *more,
    ]


def _pausing(at: int, marker: Path, release: Path | None = None) -> list[str]:
    return [
        "logger._target_=tests.test_faults.PausingLogger",
        f"+logger.pause_at={at}",
        f"+logger.marker='{marker}'",
        *([f"+logger.release='{release}'"] if release else []),
    ]


def _metrics(run_dir: Path) -> dict[str, str]:
    scalars = run_dir / "metrics" / "scalars"
    return {str(f.relative_to(scalars)): f.read_text() for f in sorted(scalars.rglob("*.csv"))}


@pytest.fixture(scope="module")
def whole(store, tmp_path_factory) -> Path:
    """The uninterrupted run every interrupted one must reproduce."""
    root = tmp_path_factory.mktemp("whole")
    code, out = _run(_train_args(store, root, root / "run"), root / "train.log")
    assert code == 0, out[-3000:]
    return root / "run"


def _assert_same_run(run_dir: Path, whole: Path) -> None:
    got, want = (torch.load(d / LAST, weights_only=True) for d in (run_dir, whole))
    assert got["step"] == want["step"] == 40
    assert got["network"].keys() == want["network"].keys()
    assert all(torch.equal(got["network"][k], want["network"][k]) for k in want["network"])
    assert _metrics(run_dir) == _metrics(whole)  # every step logged once, with the same values


@pytest.mark.slow
def test_kill_9_mid_training_then_resume_is_bit_identical(store, whole, tmp_path):
    run_dir, marker = tmp_path / "run", tmp_path / "paused"
    args = _train_args(store, tmp_path, run_dir, *_pausing(17, marker))
    training = start("carbc.train", args[3:], tmp_path / "killed.log")
    wait_until(marker.exists, training, tmp_path / "killed.log")
    assert torch.load(run_dir / LAST, weights_only=True)["step"] == 15  # the last save before step 17
    training.send_signal(signal.SIGKILL)
    assert training.wait(timeout=WAIT_S) == -signal.SIGKILL

    code, out = _run([*args, "resume=true"], tmp_path / "resumed.log")  # the same command, resume=true
    assert code == 0, out[-3000:]
    assert f"resuming {run_dir} after step 15" in out  # steps 16, 17 are done again, not logged twice
    _assert_same_run(run_dir, whole)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_or_sigterm_saves_the_current_step_and_the_printed_command_resumes_it(store, whole, tmp_path, signum):
    run_dir, marker, release, log = tmp_path / "run", tmp_path / "paused", tmp_path / "go", tmp_path / "signal.log"
    training = start("carbc.train", _train_args(store, tmp_path, run_dir, *_pausing(12, marker, release))[3:], log)
    wait_until(marker.exists, training, log)
    training.send_signal(signum)  # during step 12 (not a validation step)
    name = signal.Signals(signum).name
    wait_until(lambda: f"interrupt ({name}): stopping after this step" in log.read_text(), training, log)
    release.touch()
    assert training.wait(timeout=WAIT_S) == 128 + signum  # 130, 143: what a shell reports for the signal
    out = log.read_text()
    assert "Traceback" not in out, out[-3000:]
    assert torch.load(run_dir / LAST, weights_only=True)["step"] == 12
    line = out.strip().splitlines()[-1]
    assert line.startswith(f"interrupted: {run_dir / LAST} holds step 12; continue with: python -m carbc.train "), line
    command = shlex.split(line.split("continue with: ", 1)[1])
    assert command[-2:] == ["resume=true", f"hydra.run.dir={run_dir}"]

    code, out = _run(command, tmp_path / "resumed.log")
    assert code == 0, out[-3000:]
    assert f"resuming {run_dir} after step 12" in out
    _assert_same_run(run_dir, whole)


# ---------------------------------------------------------------- collection


@pytest.mark.slow
def test_kill_9_mid_collection_keeps_finished_episodes_and_the_rerun_fills_in_the_rest(tmp_path):
    demos = tmp_path / "experiments" / "demos"
    partial, marker = demos / ".four.partial", tmp_path / "paused"
    first = partial / f"seed-{SEEDS[0]}.pt"
    args = [
        *COLLECT,
        f"paths.root_dir='{tmp_path}'",
        "+hydra.callbacks.pause._target_=tests.processes.PauseMidEpisode",
        f"+hydra.callbacks.pause.after='{first}'",
        f"+hydra.callbacks.pause.marker='{marker}'",
    ]
    collecting = start("carbc.collect", args, tmp_path / "killed.log")
    wait_until(marker.exists, collecting, tmp_path / "killed.log")  # 20 steps into the second episode
    collecting.send_signal(signal.SIGKILL)
    assert collecting.wait(timeout=WAIT_S) == -signal.SIGKILL

    cfg = compose_config("collect")
    want = collect_expert_store(
        tmp_path / "uninterrupted", group_dict(cfg, "env"), group_dict(cfg, "expert"), SEEDS, 40, 1, noise=cfg.noise
    )[0]  # collect.yaml's defaults, its DART noise included
    assert not (demos / "four").exists()  # no store yet; the finished episode is whole, the second left nothing
    assert sorted(p.name for p in partial.iterdir()) == ["job.json", first.name]
    assert (load_episode(first) == want.episode(0).select(*FRAME_KEYS)).all()
    (partial / f".seed-{SEEDS[1]}.pt.1234.tmp").write_bytes(first.read_bytes()[:1000])  # as a kill mid-write leaves
    damaged = partial / f"seed-{SEEDS[3]}.pt"  # as a crash of the machine (not of the process) might leave
    damaged.write_bytes(first.read_bytes()[:1000])

    code, out = _run(["python", "-m", "carbc.collect", *args], tmp_path / "rerun.log")  # the same command
    assert code == 0, out[-3000:]
    assert f"discarded {damaged}: unreadable, so its episode is recorded again" in out
    assert f"1 of 4 episodes already recorded, collecting the 3 missing (seeds {SEEDS[1:]})" in out
    got = DemoStore.load(demos / "four", verify=True)
    assert got.manifest == want.manifest  # same frames (content hash), seeds, lengths, expert config
    assert all(torch.equal(got.frames[k], want.frames[k]) for k in want.frames.keys())
    assert not partial.exists()


# ---------------------------------------------------------------- damaged and hostile checkpoints


class _WritesAFile:
    """Pickles as a call to ``open(path, "w")``: code that runs on ``torch.load(weights_only=False)``."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return open, (str(self.path), "w")


@pytest.fixture
def bad_checkpoints(whole, tmp_path) -> dict[str, tuple[Path, str]]:
    """Run directories whose ``checkpoint.pt`` is truncated / holds pickled code, with the reason expected."""
    truncated, hostile = tmp_path / "truncated", tmp_path / "hostile"
    truncated.mkdir()
    hostile.mkdir()
    data = (whole / CHECKPOINT).read_bytes()
    (truncated / CHECKPOINT).write_bytes(data[: len(data) // 2])
    torch.save({"network": _WritesAFile(tmp_path / "pwned"), "config": {"env": {}}}, hostile / CHECKPOINT)
    return {
        "truncated": (truncated, f"it is truncated or damaged ({len(data) // 2} bytes; "),
        "pickled code": (
            hostile,
            "it holds pickled code or objects, which torch.load(weights_only=True) refuses to run",
        ),
    }


@pytest.mark.parametrize("kind", ["truncated", "pickled code"])
def test_a_bad_checkpoint_is_one_clear_sentence(bad_checkpoints, tmp_path, kind):
    run_dir, reason = bad_checkpoints[kind]
    file = run_dir / CHECKPOINT
    with pytest.raises(CheckpointError) as caught:
        read_checkpoint(run_dir)
    message = str(caught.value)
    assert message.startswith(f"{file} is not a readable carbc checkpoint: {reason}"), message
    assert message.endswith("; re-train or pick another run") and "\n" not in message, message

    done = subprocess.run(
        [sys.executable, "-m", "carbc.evaluate", "policy=run", f"run_dir='{run_dir}'", f"paths.root_dir='{tmp_path}'"],
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert _one_sentence(done, str(file), reason) == f"error: {message}"
    assert not (tmp_path / "pwned").exists()  # the pickled code never ran


def test_the_hostile_checkpoint_really_holds_code(bad_checkpoints, tmp_path):
    """The control: what ``weights_only=False`` would have done with it."""
    torch.load(bad_checkpoints["pickled code"][0] / CHECKPOINT, weights_only=False)
    assert (tmp_path / "pwned").exists()


def test_resume_from_a_truncated_last_pt_is_one_clear_sentence(store, whole, tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    data = (whole / LAST).read_bytes()
    (run_dir / LAST).write_bytes(data[: len(data) // 3])
    with pytest.raises(CheckpointError) as caught:
        train_tiny(store, run_dir, "resume=true")
    message = str(caught.value)
    assert message.startswith(f"{run_dir / LAST} is not a readable carbc checkpoint: it is truncated or damaged (")
    assert message.endswith(f"; delete it to train {run_dir} again from step 1") and "\n" not in message, message


def test_resume_with_another_network_is_one_clear_sentence(store, whole, tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / LAST).write_bytes((whole / LAST).read_bytes())
    with pytest.raises(CheckpointError) as caught:
        train_tiny(store, run_dir, "resume=true", "network.hidden=[32]")
    message = str(caught.value)
    assert message.startswith(f"{run_dir / LAST} does not fit this config (") and "size mismatch" in message
    assert (
        message.endswith(
            f"resume with the overrides that started the run, or delete it to train {run_dir} again from step 1"
        )
        and "\n" not in message
    ), message
