"""A bad configuration ends in one sentence naming the value and what to do.

Exit code != 0, no Traceback, nothing half-written. The command line is run only where
the exit code and the one-line form must be proven (one case per way an error reaches
``main``: a Hydra composition error, a ``ValueError``, a head's ``ValueError`` that Hydra's
``instantiate`` would wrap, a ``CheckpointError``; and collect's schema error); every other
case runs :func:`carbc.train.run_training` in-process, where the same exceptions surface
before ``main`` turns them into ``error: <message>`` and exit code 2, or the schema's
check of a command's config (:func:`carbc.config.schema.validate_command`, what every
command runs first) directly.

Decided here:

* a class set where two classes have the same flags (e.g. a duplicated action) is
  refused for training: the later class could never be a target (argmin takes the
  first), so its output would never be trained. Loading an old checkpoint with such a
  head still works (only the train command's schema check refuses it: ``check_trainable``);
* ``resume=true`` on a run directory without ``last.pt`` trains from step 1 and says so:
  the first start of a job that a cluster may requeue has nothing to resume yet.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import MissingConfigException

from carbc.config import compose_config
from carbc.config.schema import ConfigError, validate_command, validate_group, whole_number
from carbc.evaluate import run as run_evaluation
from carbc.learning.checkpoints import LAST, CheckpointError
from carbc.train import run_training
from tests.tiny import TINY

WRITTEN = ("checkpoint.pt", "last.pt", "run_info.json", "summary.json")  # what a failing run must not leave


@pytest.fixture(scope="module")
def store(store_path) -> Path:
    return store_path  # the session\'s tiny store (read only)


def _cfg(store: Path, root: Path, *overrides: str):
    return compose_config("train", [*TINY, f"data.store={store}", f"paths.root_dir='{root}'", *overrides])


def _train_cli(store: Path, root: Path, *overrides: str) -> subprocess.CompletedProcess:
    args = [*TINY, f"data.store='{store}'", f"paths.root_dir='{root}'", *overrides]
    return subprocess.run([sys.executable, "-m", "carbc.train", *args], capture_output=True, text=True, timeout=300)


def _nothing_written(root: Path) -> None:
    assert not [p for name in WRITTEN for p in root.rglob(name)], sorted(root.rglob("*"))
    for run_dir in (root / "experiments" / "train").glob("*"):  # Hydra's own record of the command, no more
        assert {p.name for p in run_dir.iterdir()} <= {".hydra", "train.log"}, sorted(run_dir.iterdir())


def _one_sentence(done: subprocess.CompletedProcess, *names: str) -> str:
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and done.stderr.strip().splitlines()[-1] == errors[0], done.stderr[-3000:]
    for name in names:
        assert name in errors[0], errors[0]
    return errors[0]


def _refused(store: Path, tmp_path: Path, error: type[Exception], *overrides: str) -> str:
    """Train in-process; the run must fail with ``error`` in one line, writing nothing."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with pytest.raises(error) as caught:
        run_training(_cfg(store, tmp_path, *overrides), run_dir)
    message = str(caught.value)
    assert "\n" not in message, message
    assert not list(run_dir.iterdir())
    _nothing_written(tmp_path)
    return message


# ---------------------------------------------------------------- the command line


def test_unknown_group_option_is_hydras_own_message(store, tmp_path):
    done = _train_cli(store, tmp_path, "head=nonsense")
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-3000:]
    assert "Could not find 'head/nonsense'" in done.stderr
    assert "Available options in 'head'" in done.stderr and "regression" in done.stderr
    assert not (tmp_path / "experiments").exists()  # composition fails before any run directory exists
    with pytest.raises(MissingConfigException, match="network/huge"):  # the same for every group
        compose_config("train", ["network=huge"])


def test_frame_stack_of_zero_on_the_command_line(store, tmp_path):
    line = _one_sentence(_train_cli(store, tmp_path, "env.frame_stack=0"), "env.frame_stack=0", ">= 1")
    assert line == "error: env.frame_stack=0 must be >= 1 (1 = no stacking)"
    _nothing_written(tmp_path)


def test_a_class_of_two_numbers_on_the_command_line(store, tmp_path):
    """The head's ValueError reaches the user as is, not wrapped in Hydra's InstantiationException."""
    done = _train_cli(store, tmp_path, "head=classification", "head.classes.left=[-1,0]")
    line = _one_sentence(done, "head.classes.left=[-1, 0]", "[steer, gas, brake]")
    assert "InstantiationException" not in done.stderr and "full_key" not in done.stderr, line
    _nothing_written(tmp_path)


def test_init_from_a_missing_run_on_the_command_line(store, tmp_path):
    nope = tmp_path / "nope"
    _one_sentence(_train_cli(store, tmp_path, f"train.init_from='{nope}'"), "train.init_from=", str(nope))
    _nothing_written(tmp_path)


# ---------------------------------------------------------------- in-process: the same checks, every value


@pytest.mark.parametrize("value", ["0", "-1"])
def test_frame_stack_must_be_positive(store, tmp_path, value):
    message = _refused(store, tmp_path, ValueError, f"env.frame_stack={value}")
    assert message == f"env.frame_stack={value} must be >= 1 (1 = no stacking)"


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["head=classification", "head.classes.left=[-1,0]"], "head.classes.left=[-1, 0] must be 3 numbers"),
        (["head=classification", "head.classes.left=fast"], "head.classes.left='fast' must be 3 numbers"),
        (
            ["head=classification", "~head.classes", "+head.classes={only:[0,0.5,0]}"],
            "head.classes has ['only'], but a classification head needs at least 2 classes",
        ),
        (
            ["head=classification", "head.classes.left_gas=[-1,0,0]"],  # a duplicate of `left`
            "head.classes.left_gas=[-1.0, 0.0, 0.0] has the same flags (left) as head.classes.left",
        ),
        (
            ["head=classification", "head.classes.gas=[0,0.01,0]"],  # gas below gas_threshold: the flags of `none`...
            "head.classes.none=[0.0, 0.0, 0.0] has the same flags (none set) as head.classes.gas",
        ),  # ...which comes later
        (["head=classification", "head.decode=sideways"], "head.decode='sideways' is not one of argmax, expectation"),
        (["head=multilabel", "head.decode=sideways"], "head.decode='sideways' is not one of threshold, expectation"),
        (["head=multilabel", "head.targets=fuzzy"], "head.targets='fuzzy' is not one of hard, soft"),
    ],
)
def test_incompatible_heads_are_refused(store, tmp_path, overrides, expected):
    assert _refused(store, tmp_path, ValueError, *overrides).startswith(expected)


@pytest.mark.parametrize(
    "overrides",
    [
        ["optimizer.lr=0"],
        ["optimizer.lr=-1"],
        ["optimizer=sgd", "optimizer.lr=0"],
        ["optimizer=adamw", "optimizer.lr=fast"],
    ],
)
def test_learning_rate_must_be_positive(store, tmp_path, overrides):
    value = overrides[-1].split("=")[1]
    message = _refused(store, tmp_path, ValueError, *overrides)
    assert message == f"optimizer.lr={value} must be a number > 0 (e.g. optimizer.lr=1e-3)"


@pytest.mark.parametrize(
    "key", ["train.steps", "train.batch_size", "train.eval_every", "train.log_every", "train.threads"]
)
def test_counts_must_be_positive(store, tmp_path, key):
    assert _refused(store, tmp_path, ValueError, f"{key}=0") == f"{key}=0 must be a whole number >= 1"


@pytest.mark.parametrize("value", ["0", "many", "1.5"])
def test_workers_must_be_auto_or_positive(store, tmp_path, value):
    message = _refused(store, tmp_path, ValueError, f"workers={value}")
    assert message == f"workers={value} must be auto (the cores available) or a whole number >= 1"


def test_validation_episodes_cannot_be_negative(store, tmp_path):
    message = _refused(store, tmp_path, ValueError, "data.val_episodes=-1")
    assert message == "data.val_episodes=-1 must be from 0 to 1, leaving at least one of the 2 episodes for training"


@pytest.mark.parametrize("value", [0.0, 1.0, 1.5])
def test_a_validation_tail_must_be_a_fraction(store, tmp_path, value):
    message = _refused(store, tmp_path, ValueError, "data.val_episodes=2", f"data.val_tail={value}")
    assert message == f"data.val_tail={value} must be between 0 and 1 (a fraction of each run)"


@pytest.mark.parametrize("value", [1.0, -0.1, "'half'"])
def test_history_dropout_must_be_a_probability(store, tmp_path, value):
    message = _refused(store, tmp_path, ValueError, "network=gru", f"train.history_dropout={value}")
    assert message.startswith("train.history_dropout=")
    assert message.endswith("must be a probability in [0, 1) (0 turns it off)")


def test_history_dropout_needs_a_memory(store, tmp_path):
    message = _refused(store, tmp_path, ValueError, "train.history_dropout=0.5")
    assert message.startswith("train.history_dropout=0.5 cuts a recurrent network's training sequences;")


def test_init_from_a_directory_without_checkpoint(store, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    message = _refused(store, tmp_path, CheckpointError, f"train.init_from='{empty}'")
    assert message == (
        f"{empty / 'checkpoint.pt'} does not exist; give train.init_from=<a training run directory with checkpoint.pt>"
    )


def test_evaluate_a_missing_run_directory(tmp_path):
    cfg = compose_config("evaluate", ["policy=run", f"run_dir='{tmp_path / 'nope'}'", f"paths.root_dir='{tmp_path}'"])
    with pytest.raises(CheckpointError, match=r"nope does not exist; give run_dir=<a training run directory"):
        run_evaluation(cfg)
    with pytest.raises(ValueError, match=r"^policy=run needs run_dir=<training run directory>$"):
        run_evaluation(compose_config("evaluate", ["policy=run", f"paths.root_dir='{tmp_path}'"]))
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- the schema: every command, every group, once


def test_collect_refuses_a_bad_config_on_the_command_line(tmp_path):
    """collect composes with carbc's resolvers (it imports carbc.config) and ends a schema error in one line."""
    args = ["source=tape", f"paths.root_dir='{tmp_path}'"]
    done = subprocess.run([sys.executable, "-m", "carbc.collect", *args], capture_output=True, text=True, timeout=300)
    assert _one_sentence(done, "source='tape'") == "error: source='tape' is not one of expert, folder, minari"
    assert not (tmp_path / "experiments" / "demos").exists()


@pytest.mark.parametrize(
    "command, overrides, expected",
    [
        ("train", ["expert.steer_rate=0"], "expert.steer_rate=0 must be a number > 0"),
        ("train", ["expert.line_iterations=2.5"], "expert.line_iterations=2.5 must be a whole number >= 0"),
        ("train", ["env.mask_score=maybe"], "env.mask_score='maybe' must be true or false"),
        (
            "train",
            ["data.own_weight=0"],
            "data.own_weight=0 must be a number > 0 (1: the own stores' frames weigh as much as the demonstrations')",
        ),
        ("train", ["data.own_stores=[3]"], "data.own_stores[0]=3 must be a store's path"),
        (
            "train",
            ["data.own_stores=[a,b]", "data.own_weight=[1.0]"],
            "data.own_weight=[1.0] must hold one weight per own store (data.own_stores names 2), or be one number",
        ),
        ("train", ["data.own_stores=[a]", "data.own_weight=[-2]"], "data.own_weight[0]=-2 must be a number > 0"),
        (
            "train",
            ["env.color=sepia"],
            "env.color='sepia' is not one of rgb, gray; pick env.color=rgb or env.color=gray",
        ),
        ("train", ["data.noise.pedal_delay=2.5"], "data.noise.pedal_delay=2.5 must be a whole number of steps >= 0"),
        ("train", ["data.noise.stop_min_steer=1.5"], "data.noise.stop_min_steer=1.5 must be a number in [0, 1)"),
        ("train", ["data.balance=even"], "data.balance='even' is not one of none, class_weights, sampler"),
        ("train", ["data.val_from=other"], "data.val_from='other' is not one of all (every store), store (data"),
        ("train", ["augmentation.random=[blur]"], "augmentation.random=['blur'] names ['blur']; known: colour"),
        ("train", ["train.keyframe_weight=-1"], "train.keyframe_weight=-1 must be a number >= 0"),
        ("train", ["train.sequence_length=0"], "train.sequence_length=0 must be a whole number >= 1"),
        ("train", ["protocol.name=../../etc"], "protocol.name='../../etc' must be a plain name"),
        ("train", ["protocol.max_steps=0"], "protocol.max_steps=0 must be a whole number >= 1"),
        ("train", ["protocol.seeds=[1000,-1]"], "protocol.seeds[1]=-1 must be a whole number >= 0"),
        ("train", ["seeds.tests.first=1000"], "seeds.validation and seeds.tests share seed 1000"),
        ("train", ["seed=1.5"], "seed=1.5 must be a whole number"),
        ("train", ["resume=maybe"], "resume='maybe' must be true or false"),
        ("dagger", ["dagger.labels=robots"], "dagger.labels='robots' is not one of expert (DAgger), takeover (HG"),
        ("dagger", ["dagger.final=first"], "dagger.final='first' is not one of best (the round scored"),
        ("dagger", ["dagger.rounds=-1"], "dagger.rounds=-1 must be a whole number >= 0"),
        ("dagger", ["dagger.beta.kind=cosine"], "dagger.beta.kind='cosine' is not one of constant, linear, expon"),
        ("dagger", ["dagger.beta.start=1.5"], "dagger.beta.start=1.5 must be a number in [0, 1]"),
        ("dagger", ["gate.leave=5"], "gate.leave=5 must lie in (0, gate.enter=3]"),
        ("dagger", ["gate.min_steps=0"], "gate.min_steps=0 must be a whole number >= 1"),
        ("improve", [], "give run_dir=<a training run directory> to improve"),
        ("improve", ["run_dir=x", "improve.method=dqn"], "improve.method='dqn' is not one of self_imitation, ppo"),
        ("improve", ["run_dir=x", "improve.margin=1"], "improve.margin=1 must be a number in [0, 1)"),
        ("improve", ["run_dir=x", "improve.segment=5000"], "improve.segment=5000 must be a whole number of steps"),
        ("improve", ["run_dir=x", "improve.noise.pedal=-1"], "improve.noise.pedal=-1 must be a number in [0, 1]"),
        ("improve", ["run_dir=x", "+improve.noise.jitter=1"], "unknown improve.noise option(s) ['jitter']"),
        ("improve", ["run_dir=x", "improve.noise.pulse=0"], "improve.noise.pulse=0 must be a whole number >= 1"),
        ("improve", ["run_dir=x", "improve.noise.pause=-5"], "improve.noise.pause=-5 must be a whole number >= 0"),
        (
            "improve",
            ["run_dir=x", "improve.branch={lead:40,length:200,stalls:0,slow:0.5}"],
            "improve.branch.stalls=0 must be a whole number >= 1",
        ),
        (
            "improve",
            ["run_dir=x", "improve.branch={lead:40,length:200,stalls:2,slow:0.5,far:1}"],
            "unknown improve.branch option(s) ['far']",
        ),
        (
            "improve",
            ["run_dir=x", "improve.anchor={weight:0,slow:0.5,lead:1}"],
            "improve.anchor.weight=0 must be a number > 0",
        ),
        (
            "improve",
            ["run_dir=x", "improve.anchor={weight:1,slow:0.5}"],
            "improve.anchor has no lead; give improve.anchor.lead=",
        ),
        ("improve", ["run_dir=x", "improve.final=first"], "improve.final='first' is not one of best"),
        ("improve", ["run_dir=x", "improve=ppo", "improve.collector=mpi"], "improve.collector='mpi' is not one of"),
        (
            "improve",
            ["run_dir=x", "improve=ppo", "improve.frames_per_round=2500"],
            "improve.frames_per_round=2500 must be",
        ),
        ("improve", ["run_dir=x", "improve=ppo", "improve.minibatch=5000"], "improve.minibatch=5000 must be a whole"),
        ("evaluate", ["policy=robot"], "policy='robot' is not one of expert, run"),
        ("evaluate", ["policy=run"], "policy=run needs run_dir=<training run directory>"),
        ("evaluate", ["protocol@benchmark=leaderboard"], "protocol and benchmark are both named 'leaderboard'"),
        ("evaluate", ["video.fps=0"], "video.fps=0 must be a whole number >= 1"),
        ("evaluate", ["video.format=avi"], "video.format='avi' is not one of mp4, gif"),
        ("evaluate", ["video.episodes=[median]"], "video.episodes[0]='median' is neither best, worst nor a seed"),
        ("evaluate", ["workers=0"], "workers=0 must be auto (the cores available) or a whole number >= 1"),
        ("collect", ["source=folder"], "source=folder needs path=<folder of observation_%05d.npy"),
        ("collect", ["episodes=0"], "episodes=0 must be a whole number >= 1"),
        ("collect", ["noise.stop_every=0.5"], "noise.stop_every=0.5: give the mean steps between forced stops"),
        ("teach", ["mode=drive"], "mode='drive' is not one of record (you drive), correct (a policy drives"),
        (
            "teach",
            ["teacher=robot"],
            "teacher='robot' is not one of human (the arrow keys), expert (scripted takeovers), person",
        ),
        ("teach", ["teacher=expert"], "run_dir= and teacher=expert are for mode=correct"),
        ("teach", ["mode=correct"], "mode=correct needs run_dir=<a training run directory>"),
        (
            "teach",
            ["window=false"],
            "window=false needs a scripted teacher (teacher=person, or teacher=expert in mode=correct)",
        ),
        ("teach", ["runs=0"], "runs=0 must be a whole number >= 1"),
        ("teach", ["fps=0"], "fps=0 must be a whole number >= 1"),
    ],
)
def test_every_command_checks_its_whole_config_first(command, overrides, expected):
    """One sentence naming the key, before anything runs: what each command's first line does."""
    with pytest.raises(ConfigError) as caught:
        validate_command(command, compose_config(command, overrides))
    message = str(caught.value)
    assert message.startswith(expected) and "\n" not in message, message


def test_a_group_read_back_from_disk_is_checked_by_the_same_schema():
    """validate_group: what a checkpoint's or a manifest's config goes through (the head and network: the registry)."""
    env = {"id": "CarRacing-v3", "color": "gray", "mask_score": True, "frame_stack": 0}
    with pytest.raises(ConfigError, match=r"^env.frame_stack=0 must be >= 1 \(1 = no stacking\)$"):
        validate_group("env", env)
    assert validate_group("env", {**env, "frame_stack": 2}).frame_stack == 2  # older runs: no max_steps, no mask
    with pytest.raises(ConfigError, match=r"^unknown expert option\(s\) \['look_ahead'\]"):
        validate_group("expert", {"look_ahead": 3})
    with pytest.raises(ValueError, match=r"head._target_='os.system' is refused"):
        validate_group("head", {"_target_": "os.system"})
    with pytest.raises(ValueError, match=r"network._target_="):
        validate_group("network", {"_target_": "builtins.eval"})
    with pytest.raises(KeyError, match="no schema for config group 'logger'"):
        validate_group("logger", {})


@pytest.mark.parametrize("value", [True, 1.0, "2", -1, None])
def test_one_helper_for_a_whole_number_that_is_not_a_bool(value):
    with pytest.raises(ConfigError, match=rf"^k={value} must be a whole number >= 0$"):
        whole_number("k", value, 0)
    assert whole_number("k", 7, 0, 9) == 7
    with pytest.raises(ConfigError, match=r"^k=10 must be a whole number from 0 to 9$"):
        whole_number("k", 10, 0, 9)


# ---------------------------------------------------------------- resume without last.pt; init_from another network


@pytest.fixture(scope="module")
def fresh_resume(store, tmp_path_factory) -> tuple[Path, str]:
    """``resume=true`` on a run directory without ``last.pt``: trains from step 1, with a note."""
    import contextlib
    import io

    root = tmp_path_factory.mktemp("resume")
    run_dir = root / "nonexistent"  # what hydra.run.dir=<a new directory> gives run_training: an empty directory
    run_dir.mkdir()
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        run_training(_cfg(store, root, "resume=true"), run_dir)
    return run_dir, out.getvalue()


def test_resume_without_last_starts_fresh_and_says_so(fresh_resume):
    run_dir, out = fresh_resume
    assert f"resume=true: {run_dir} has no {LAST} yet, so training starts at step 1" in out
    assert "resuming" not in out
    assert (run_dir / "checkpoint.pt").is_file() and (run_dir / LAST).is_file()


def test_init_from_a_run_of_another_network_is_one_sentence(store, tmp_path, fresh_resume):
    run_dir, _ = fresh_resume
    message = _refused(store, tmp_path, CheckpointError, f"train.init_from='{run_dir}'", "network.hidden=[32]")
    assert message.startswith(f"train.init_from={run_dir}: its weights do not fit this network config (")
    assert message.endswith("); give a run of the same network") and "size mismatch" in message
