"""The parts of a training run around its loop: the device, the optimiser, the run's state, interruption.

(The config itself is checked by :func:`carbc.config.schema.validate_command` before a run starts.)

* :func:`training_device` is ``train.device`` on this machine;
* :func:`make_optimizer` builds the optimiser (``_partial_: true``) and the optional LR schedule;
* :class:`RunState` writes ``checkpoint.pt`` (best validation) and ``last.pt`` (everything
  ``resume=true`` needs: weights, optimiser, scheduler, RNG, step, best value, the weights'
  average) and restores them;
* :func:`driving_score` drives a validation's weights on ``train.selection``'s seeds
  (``train.checkpoint=driving``: the checkpoint chosen by driving, not by its loss);
* :class:`StopAfterStep` turns Ctrl-C / SIGTERM into a stop after the current step
  (:class:`TrainingInterrupted`).
"""

from __future__ import annotations

import os
import platform
import signal
import statistics
import subprocess
import sys
import threading
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import CSVLogger

from carbc.config.schema import CHECKPOINT_KEEPS
from carbc.evaluation.episodes import score
from carbc.evaluation.protocols import protocol_seeds
from carbc.files import atomic_write_text
from carbc.learning import registry
from carbc.learning.averaging import WeightAverage
from carbc.learning.checkpoints import CHECKPOINT, LAST, CheckpointError, read_checkpoint, save_checkpoint
from carbc.learning.policy import Policy, RunSpec

__all__ = [
    "RunState",
    "StopAfterStep",
    "TrainingInterrupted",
    "driving_score",
    "git_state",
    "history_dropout",
    "machine_state",
    "make_optimizer",
    "selection_protocol",
    "training_device",
]


def selection_protocol(cfg: DictConfig) -> dict:
    """``train.selection`` (``train.checkpoint=driving``'s episodes, checked by the schema) as a protocol dict."""
    return OmegaConf.to_container(cfg.train.selection, resolve=True)


def driving_score(checkpoint: Path, protocol: dict, workers: int, allowed: frozenset[str] = frozenset()) -> float:
    """The mean score of ``checkpoint``'s weights on ``protocol``'s seeds (episodes over ``workers`` processes).

    What ``train.checkpoint=driving`` keeps the best of: a low validation loss can
    belong to weights that drive worse (a likelihood that bottoms out early, a net that
    copies its previous action), so the checkpoint is chosen by how it drives, on seeds
    of its own (``train.selection``: ``seeds.selection`` of conf/seeds.yaml, used by nothing else).
    ``allowed``: the targets of the training's own config (:class:`~carbc.learning.policy.RunSpec`).
    """
    episodes = score(
        RunSpec(str(checkpoint), allowed=allowed),
        protocol_seeds(protocol),
        int(protocol["max_steps"]),
        workers,
        desc="selection episodes",
    )
    return statistics.fmean(e.reward for e in episodes)


def history_dropout(cfg: DictConfig, recurrent: bool) -> float:
    """``train.history_dropout`` (a probability in ``[0, 1)``, checked by the schema) for a policy's network.

    ``recurrent``: whether the network has a memory; a value above 0 for a network without
    one is refused (``ValueError``): there is no history to drop.
    """
    value = cfg.train.history_dropout
    if value and not recurrent:
        raise ValueError(
            f"train.history_dropout={value} cuts a recurrent network's training sequences; this network has no "
            "memory: use a recurrent one (network=gru or network=gru_fast) or train.history_dropout=0"
        )
    return float(value)


def training_device(cfg: DictConfig) -> torch.device:
    """``train.device``: ``auto`` (CUDA when torch sees a GPU, else the CPU), ``cpu`` or ``cuda[:N]``.

    With ``train.deterministic=true``, torch's deterministic algorithms are switched on
    (CUDA: cuBLAS's fixed workspace, no cuDNN benchmarking); on the CPU training is
    bit-reproducible either way. Raises ``ValueError`` (one sentence) for a device that
    is not there (the schema has checked that the setting names one).
    """
    value = str(cfg.train.device)
    if value == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(value)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(
                f"train.device={value}, but torch sees no CUDA GPU (torch {torch.__version__}); "
                f"use train.device=auto or cpu, or install a CUDA build of torch (README)"
            )
        if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
            raise ValueError(f"train.device={value}, but there are {torch.cuda.device_count()} CUDA devices")
    if cfg.train.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # read when cuBLAS starts
        torch.use_deterministic_algorithms(True)
        torch.backends.cudnn.benchmark = False
    return device


def make_optimizer(cfg: DictConfig, network: torch.nn.Module):
    """``(optimizer, scheduler or None)`` from the ``optimizer`` group and ``train.scheduler``."""
    optimizer = instantiate(cfg.optimizer)(network.parameters())
    scheduler = instantiate(cfg.train.scheduler)(optimizer) if cfg.train.scheduler else None
    return optimizer, scheduler


def git_state() -> dict:
    """The commit of the carbc checkout and whether it had uncommitted changes."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30).stdout

    try:
        commit = git("rev-parse", "HEAD").strip() or "unknown"
        dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", None
    return {"commit": commit, "dirty": dirty}


def machine_state() -> dict:
    """The CPU that trained: its model and the vector instructions torch's kernels use (``AVX2``, ``AVX512``).

    CPU training is bit-identical run to run on one kind of CPU, but another kind rounds
    differently (torch, MKL and oneDNN pick other kernels), so the same store, code and
    pins can train other weights (measured in experiments/LOG.md).
    Recorded so that two runs that differ can be told apart by their machines.
    """
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.partition(":")[2].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "threads": torch.get_num_threads()}


class RunState:
    """What a run directory keeps of a training run, and how ``resume=true`` gets it back.

    Every checkpoint holds the network, optimiser and scheduler states, the resolved
    ``config`` and ``info`` (git state, versions, data manifest); ``last.pt`` adds the
    RNG states and the best validation value so far.

    With a weight ``average`` (``train.ema_decay``), ``checkpoint.pt`` holds the average
    (what was validated) and ``last.pt`` the trained weights beside the average's state.

    ``keep`` (``train.checkpoint``) says which weights ``checkpoint.pt`` (what the run
    drives with) holds: ``best``, those of the lowest ``value`` (the validation loss;
    for ``driving``, minus the score on ``train.selection``'s seeds, see :meth:`drive`);
    ``last``, those of the latest validation. A likelihood's validation loss can bottom
    out early on weights that drive poorly: the mixture on the stochastic demonstrations
    had its lowest NLL at step 1000 of 3000, and those weights drove 356.8 on
    validation-50 against the last ones' 774.6 (experiments/LOG.md).
    """

    KEEP = CHECKPOINT_KEEPS  # train.checkpoint's choices (the schema's)
    CANDIDATE = "candidate.pt"  # a validation's weights while train.checkpoint=driving drives them

    def __init__(
        self,
        run_dir: Path,
        policy: Policy,
        optimizer,
        scheduler,
        generator: torch.Generator,
        config: dict,
        info: dict,
        keep: str = "best",
        average: WeightAverage | None = None,
    ):
        self.run_dir, self.policy, self.optimizer, self.scheduler = Path(run_dir), policy, optimizer, scheduler
        self.generator, self.config, self.info, self.keep = generator, config, info, keep
        self.average = average
        self.best = float("inf")

    def _state(self, step: int, network: dict | None = None, **more) -> dict:
        return {
            "network": self.policy.network.state_dict() if network is None else network,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict() if self.scheduler is not None else {},
            "config": self.config,
            "step": step,
            **self.info,
            **more,
        }

    def _kept(self, step: int, metrics: dict) -> dict:
        """What ``checkpoint.pt`` holds for this validation: the weights evaluated (the average, if any)."""
        return self._state(step, network=self.average.weights if self.average is not None else None, val=metrics)

    def save(self, step: int, metrics: dict, value: float) -> None:
        """After a validation: ``checkpoint.pt`` if ``value`` is the lowest yet (or ``keep="last"``); ``last.pt``."""
        improved = value < self.best
        self.best = min(self.best, value)
        if improved or self.keep == "last":
            save_checkpoint(self.run_dir / CHECKPOINT, self._kept(step, metrics))
        self.save_last(step, metrics)

    def drive(self, step: int, metrics: dict, protocol: dict, workers: int) -> float:
        """:func:`driving_score` of the weights :meth:`save` would keep now (in ``candidate.pt``, removed after)."""
        candidate = self.run_dir / self.CANDIDATE
        save_checkpoint(candidate, self._kept(step, metrics))
        try:
            return driving_score(candidate, protocol, workers, registry.targets_of(self.config))
        finally:
            candidate.unlink(missing_ok=True)

    def save_last(self, step: int, metrics: dict) -> None:
        rng = {"torch": torch.get_rng_state(), "generator": self.generator.get_state()}
        if torch.cuda.is_available():  # dropout on a GPU draws from its own generator
            rng["cuda"] = torch.cuda.get_rng_state_all()
        average = {"average": self.average.state_dict()} if self.average is not None else {}
        save_checkpoint(self.run_dir / LAST, self._state(step, best=self.best, rng=rng, val=metrics, **average))

    def resume(self, logger) -> int:
        """Restore ``last.pt`` if there is one; returns the first step to train (1 without one)."""
        file = self.run_dir / LAST
        if not file.is_file():  # e.g. the first start of a job that a cluster may requeue
            print(
                f"resume=true: {self.run_dir} has no {LAST} yet, so training starts at step 1 "
                f"(give hydra.run.dir=<the run directory> to continue a run)"
            )
            return 1
        advice = f"delete it to train {self.run_dir} again from step 1"
        last = read_checkpoint(file, key="hydra.run.dir", advice=advice, allowed=registry.targets_of(self.config))
        missing = [key for key in ("optimizer", "scheduler", "rng", "step", "best") if key not in last]
        if missing:
            raise CheckpointError(f"{file} is not a readable carbc checkpoint: it lacks {', '.join(missing)}; {advice}")
        saved = float(last["average"]["decay"]) if "average" in last else 0.0
        wanted = self.average.decay if self.average is not None else 0.0
        if saved != wanted:
            raise CheckpointError(
                f"{file} was trained with train.ema_decay={saved:g}, this config has train.ema_decay={wanted:g}; "
                f"resume with the overrides that started the run, or {advice}"
            )
        try:
            self.policy.network.load_state_dict(last["network"])
            self.optimizer.load_state_dict(last["optimizer"])
            if self.scheduler is not None:
                self.scheduler.load_state_dict(last["scheduler"])
            if self.average is not None:
                self.average.load_state_dict(last["average"])
            torch.set_rng_state(last["rng"]["torch"])
            self.generator.set_state(last["rng"]["generator"])
            if "cuda" in last["rng"] and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(last["rng"]["cuda"][: torch.cuda.device_count()])
        except (RuntimeError, ValueError, KeyError, TypeError) as error:
            raise CheckpointError(
                f"{file} does not fit this config ({' '.join(str(error).split())[:300]}); resume "
                f"with the overrides that started the run, or {advice}"
            ) from None
        done, self.best = int(last["step"]), float(last["best"])
        _trim_metrics(logger, done)
        print(f"resuming {self.run_dir} after step {done}")
        return done + 1


def _trim_metrics(logger, last_step: int) -> None:
    """On resume: drop CSV metric rows after ``last_step`` (or half written), logged by the run that stopped.

    The resumed run logs those steps again and TorchRL's ``CSVLogger`` appends to its files
    (it has no resume option), so without this the CSVs would hold them twice. Other loggers
    (TensorBoard) keep both; their viewers show the later values.
    """
    if not isinstance(logger, CSVLogger):
        return
    for file in sorted(Path(logger.experiment.log_dir, "scalars").rglob("*.csv")):
        lines = file.read_text().splitlines(keepends=True)
        kept = []
        for line in lines:
            step, _, value = line.partition(",")
            if line.endswith("\n") and step.isdigit() and value.strip() and int(step) <= last_step:
                kept.append(line)
        if len(kept) != len(lines):
            atomic_write_text(file, "".join(kept))


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM: ``signum``) stopped training after ``step``; ``run_dir / last.pt`` holds its whole state."""

    def __init__(self, run_dir: Path, step: int, signum: int = signal.SIGINT):
        super().__init__(f"training stopped after step {step}; {Path(run_dir) / LAST} holds it")
        self.run_dir, self.step, self.signum = Path(run_dir), step, int(signum)


class StopAfterStep:
    """While active, a first Ctrl-C (SIGINT) or SIGTERM only sets :attr:`requested`: the loop stops at the end
    of its step. SIGTERM is what ``kill``, ``docker stop`` and cluster schedulers (before a time limit or
    preemption) send.

    A second signal raises ``KeyboardInterrupt`` at once (the last saved ``last.pt``
    stays intact). Signal handlers can only be set in the main thread; elsewhere
    (e.g. a launcher's worker thread) the signals keep their usual effect.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested: int | None = None  # the signal that asked to stop
        self._previous: dict[int, object] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = signum
        print(
            f"\ninterrupt ({signal.Signals(signum).name}): stopping after this step and saving it "
            "(Ctrl-C again to stop at once, unsaved)",
            file=sys.stderr,
            flush=True,
        )

    def __enter__(self) -> StopAfterStep:
        if threading.current_thread() is threading.main_thread():
            self._previous = {signum: signal.signal(signum, self._handle) for signum in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
