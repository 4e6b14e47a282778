"""A run directory never runs code: crafted checkpoints that name other callables are refused by every reader.

Each crafted ``checkpoint.pt`` (or ``last.pt``) holds only tensors and plain data, so
``torch.load(weights_only=True)`` reads it; what it tries is to make carbc *build* an
arbitrary callable from its ``head`` or ``network`` config, the way
``hydra.utils.instantiate`` would. Every target here writes a file if it is ever called;
each test checks that the reader refuses with one sentence naming the file and the
target, and that no file appeared. The report's own reader of ``.hydra/config.yaml``
is covered in ``tests/test_report.py``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from carbc.learning import registry
from carbc.learning.checkpoints import CHECKPOINT, LAST, CheckpointError, read_checkpoint
from carbc.learning.policy import build_policy, load_driver
from tests.tiny import train_tiny

WAIT_S = 600


def _callables(out: Path) -> dict[str, dict]:
    """Configs naming stdlib and third-party callables, each of which writes ``out`` if it is called."""
    return {
        "builtins.open": {"_target_": "builtins.open", "file": str(out), "mode": "w"},
        "io.open": {"_target_": "io.open", "file": str(out), "mode": "w"},
        "os.system": {"_target_": "os.system", "command": f"touch {out}"},
        "subprocess.run": {"_target_": "subprocess.run", "args": ["touch", str(out)]},
        "pathlib.Path.touch": {"_target_": "pathlib.Path.touch", "self": str(out)},
        "shutil.copyfile": {"_target_": "shutil.copyfile", "src": __file__, "dst": str(out)},
        "numpy.save": {"_target_": "numpy.save", "file": str(out), "arr": [1, 2]},
        "torch.save": {"_target_": "torch.save", "obj": [1], "f": str(out)},
        "hydra.utils.instantiate": {
            "_target_": "hydra.utils.instantiate",
            "config": {"_target_": "builtins.open", "file": str(out), "mode": "w"},
        },
        # carbc's own module, but not a buildable class: a file writer
        "carbc.files.atomic_write_text": {"_target_": "carbc.files.atomic_write_text", "path": str(out), "text": "x"},
        # a carbc class with a callable hidden in its options (Hydra would build it first)
        "nested _target_": {
            "_target_": "carbc.learning.codecs.ClassCodec",
            "classes": {"_target_": "builtins.open", "file": str(out), "mode": "w"},
        },
        "_args_": {"_target_": "carbc.learning.codecs.RegressionCodec", "_args_": [str(out)]},
    }


def _written(out: Path) -> list[Path]:
    """The files a crafted callable wrote (``numpy.save`` appends ``.npy``)."""
    return sorted(out.parent.glob(f"{out.name}*"))


@pytest.fixture(scope="module")
def run(store_path, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("security") / "run"
    train_tiny(store_path, run_dir)
    return run_dir


def _crafted(run: Path, where: Path, group: str, cfg: dict, name: str = CHECKPOINT) -> Path:
    """A copy of ``run``'s checkpoint whose ``group`` config is ``cfg``, as ``where / name``."""
    checkpoint = torch.load(run / CHECKPOINT if name == CHECKPOINT else run / LAST, weights_only=True)
    checkpoint["config"][group] = cfg
    where.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint, where / name)
    return where


@pytest.mark.parametrize("group", registry.GROUPS)
@pytest.mark.parametrize("target", list(_callables(Path("x"))))
def test_a_checkpoint_naming_another_callable_is_refused(run, tmp_path, group, target):
    out = tmp_path / "pwned"
    crafted = _crafted(run, tmp_path / "crafted", group, _callables(out)[target])
    for read in (read_checkpoint, load_driver):
        with pytest.raises(CheckpointError) as caught:
            read(crafted)
        message = str(caught.value)
        assert message.startswith(f"{crafted / CHECKPOINT}: {group}") and "refused" in message, message
        assert "\n" not in message
    assert not _written(out)


def test_the_refusal_names_the_target_and_the_allowed_classes(run, tmp_path):
    crafted = _crafted(run, tmp_path / "crafted", "network", {"_target_": "os.system", "command": "true"})
    with pytest.raises(CheckpointError) as caught:
        read_checkpoint(crafted)
    message = str(caught.value)
    assert "network._target_='os.system' is refused" in message
    assert all(name in message for name in registry.registered("network")), message


def test_a_config_from_the_command_line_builds_only_carbc_classes_too(run, tmp_path):
    """``build_policy`` is the one builder: a fresh config naming a callable is refused the same way."""
    out = tmp_path / "pwned"
    config = torch.load(run / CHECKPOINT, weights_only=True)["config"]
    with pytest.raises(ValueError, match=r"head._target_='builtins.open' is refused"):
        build_policy(config["env"], config["network"], _callables(out)["builtins.open"])
    assert not _written(out)


def test_the_registry_builds_carbc_classes(run):
    config = torch.load(run / CHECKPOINT, weights_only=True)["config"]
    policy = build_policy(config["env"], config["network"], config["head"])
    assert type(policy.codec).__name__ == "RegressionCodec" and type(policy.network).__name__ == "ConvPolicyNet"
    # older run directories name the classes by their former modules
    former = {**config["head"], "_target_": "carbc.actions.RegressionCodec"}
    assert (
        type(
            build_policy(config["env"], {**config["network"], "_target_": "carbc.models.ConvPolicyNet"}, former).codec
        ).__name__
        == "RegressionCodec"
    )


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=WAIT_S, cwd=cwd)


def _one_error_line(done: subprocess.CompletedProcess, *needles: str) -> None:
    assert done.returncode == 2, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and all(n in errors[0] for n in needles), done.stderr[-3000:]


@pytest.mark.parametrize("target", ["builtins.open", pytest.param("os.system", marks=pytest.mark.slow)])
def test_evaluate_refuses_a_crafted_run_and_writes_nothing(run, tmp_path, target):
    out = tmp_path / "pwned"
    crafted = _crafted(run, tmp_path / "crafted", "head", _callables(out)[target])
    done = _cli("-m", "carbc.evaluate", "policy=run", f"run_dir={crafted}", f"paths.root_dir={tmp_path}", cwd=tmp_path)
    _one_error_line(done, str(crafted / CHECKPOINT), f"head._target_='{target}' is refused")
    assert not _written(out)
    assert sorted(p.name for p in crafted.iterdir()) == [CHECKPOINT]  # no eval/, plots/ or videos/


def test_init_from_and_resume_refuse_a_crafted_checkpoint(run, store_path, tmp_path):
    out = tmp_path / "pwned"
    crafted = _crafted(run, tmp_path / "crafted", "network", _callables(out)["numpy.save"])
    with pytest.raises(CheckpointError, match=r"network._target_='numpy.save' is refused"):
        train_tiny(store_path, tmp_path / "fine_tune", f"train.init_from={crafted}")
    resumed = _crafted(run, tmp_path / "resumed", "head", _callables(out)["torch.save"], name=LAST)
    with pytest.raises(CheckpointError, match=r"head._target_='torch.save' is refused"):
        train_tiny(store_path, resumed, "resume=true")
    assert not _written(out)
    assert not (tmp_path / "fine_tune" / CHECKPOINT).exists() and not (resumed / CHECKPOINT).exists()


@pytest.mark.parametrize("target", ["builtins.open", "numpy.save", "torch.save", "nested _target_"])
def test_the_crafted_configs_really_write_files_when_instantiated(tmp_path, target):
    """The control: what ``hydra.utils.instantiate`` would do with them (it blocks only a few, e.g. os.system)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    out = tmp_path / "pwned"
    try:
        result = instantiate(_callables(out)[target])
        if hasattr(result, "close"):
            result.close()
    except InstantiationException:  # the nested case: the file is written before ClassCodec rejects its classes
        pass
    assert _written(out)


def test_an_env_id_that_imports_a_module_is_refused_from_inside_the_run_folder(run, tmp_path):
    """``env.id=helpers:CarRacing-v3`` with a ``helpers.py`` beside it: gymnasium would import and run it."""
    out = tmp_path / "pwned"
    crafted = tmp_path / "crafted"
    crafted.mkdir()
    checkpoint = torch.load(run / CHECKPOINT, weights_only=True)
    checkpoint["config"]["env"]["id"] = "helpers:CarRacing-v3"
    torch.save(checkpoint, crafted / CHECKPOINT)
    (crafted / "helpers.py").write_text(f"open({str(out)!r}, 'w').write('ran')\n")
    done = _cli("-m", "carbc.evaluate", "policy=run", "run_dir=.", f"paths.root_dir={tmp_path}", cwd=crafted)
    _one_error_line(done, CHECKPOINT, "env.id='helpers:CarRacing-v3' is refused")
    assert not _written(out)
    assert sorted(p.name for p in crafted.iterdir()) == [CHECKPOINT, "helpers.py"]  # no eval/, plots/ or videos/
    for read in (read_checkpoint, load_driver):
        with pytest.raises(CheckpointError, match=r"env.id='helpers:CarRacing-v3' is refused"):
            read(crafted)
    assert "helpers" not in sys.modules and not _written(out)


@pytest.mark.parametrize("key", ["optimizer", "train.scheduler", "logger", "augmentation"])
@pytest.mark.parametrize("target", ["builtins.open", "carbc.files.atomic_write_text"])
def test_any_other_target_in_a_saved_config_is_refused(run, tmp_path, key, target):
    """Not only the head and the network: every ``_target_`` anywhere in the saved config names an allowed class."""
    out = tmp_path / "pwned"
    checkpoint = torch.load(run / CHECKPOINT, weights_only=True)
    *parents, last = key.split(".")
    node = checkpoint["config"]
    for name in parents:
        node = node[name]
    node[last] = {"_target_": target, "file": str(out), "path": str(out), "text": "x"}
    (tmp_path / "crafted").mkdir()
    torch.save(checkpoint, tmp_path / "crafted" / CHECKPOINT)
    with pytest.raises(CheckpointError, match=rf"{key}._target_='{target}' is refused") as caught:
        load_driver(tmp_path / "crafted")
    assert "\n" not in str(caught.value)
    assert not _written(out)


def test_every_target_that_conf_names_is_allowed_in_a_saved_config(run):
    """The allow-list is not too short: the real optimizers, schedulers and loggers load."""
    from carbc.config import CONF_DIR

    targets = set()
    for file in CONF_DIR.rglob("*.yaml"):
        if file.parent.name not in ("hydra", "hparams_search", "launcher"):
            targets |= {line.split(":", 1)[1].strip() for line in file.read_text().splitlines() if "_target_:" in line}
    own = {t for group in registry.GROUPS for t in registry.registered(group)}
    assert targets and targets <= registry.LIBRARY_TARGETS | own, targets - registry.LIBRARY_TARGETS - own


def test_a_network_config_that_does_not_fit_its_weights_is_refused_before_it_is_built(run, tmp_path):
    """A crafted layer size would allocate terabytes: it is refused from the shapes alone (``meta`` device)."""
    checkpoint = torch.load(run / CHECKPOINT, weights_only=True)
    checkpoint["config"]["network"]["hidden"] = [10**12]
    (tmp_path / "crafted").mkdir()
    torch.save(checkpoint, tmp_path / "crafted" / CHECKPOINT)
    with pytest.raises(
        CheckpointError, match=r"its network config does not fit its weights \(head\.0\.weight"
    ) as caught:
        load_driver(tmp_path / "crafted")
    assert "\n" not in str(caught.value) and "re-train or pick another run" in str(caught.value)


def test_resume_trusts_only_the_targets_its_own_command_names(run, store_path, tmp_path):
    """A logger of the user's own survives ``resume=true`` (the same command names it); another is refused."""
    out = tmp_path / "pwned"
    resumed = _crafted(run, tmp_path / "resumed", "logger", {"_target_": "builtins.open", "file": str(out)}, name=LAST)
    with pytest.raises(CheckpointError, match=r"logger._target_='builtins.open' is refused"):
        train_tiny(store_path, resumed, "resume=true")
    assert not _written(out) and not (resumed / CHECKPOINT).exists()
    checkpoint = torch.load(resumed / LAST, weights_only=True)
    assert "builtins.open" in registry.targets_of(checkpoint["config"])
    registry.check_saved_config(checkpoint["config"], allowed=frozenset({"builtins.open"}))  # named by the command
