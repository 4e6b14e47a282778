"""``make train`` / ``python -m carbc.train``: one reproducible behavioural-cloning run.

1. **data** — open the demonstration store (``data.store``), or the expert store the
   ``data`` group names, collecting it first if it does not exist (and reusing it
   when it exists with the same expert config);
2. **buffer** — training rows (train episodes + materialised augmentation) and
   validation rows (held-out episodes), observations rebuilt at sample time;
3. **loss / optimiser** — :class:`~carbc.learning.loss.CloningLoss` for the head, the
   optimiser and optional LR schedule from their config groups;
4. **train** — ``train.steps`` gradient steps, metrics to ``metrics/`` (a TorchRL
   logger from ``conf/logger/``: CSV by default, TensorBoard by config), validation
   every ``train.eval_every`` steps, the best validation checkpoint kept as
   ``checkpoint.pt`` and the latest state as ``last.pt`` (``resume=true``);
   Ctrl-C (or SIGTERM) finishes the current step, saves it to ``last.pt`` and stops
   (exit code 130; 143 for SIGTERM) with the command that continues the run;
5. **score** — the course leaderboard (``protocol``), printed, saved to
   ``eval/<protocol>.json`` and returned (for Hydra sweepers).

Everything lands in the Hydra run directory, which rebuilds the policy alone.
"""

from __future__ import annotations

import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torchrl.modules import set_recurrent_mode
from torchrl.record.loggers import CSVLogger
from tqdm.auto import tqdm

from carbc.collect import collect_expert_store
from carbc.config import user_errors
from carbc.demos.store import DemoDataError, DemoStore, concat_episodes, package_versions
from carbc.sim.env import observation_channels
from carbc.evaluate import evaluate_protocol, write_report
from carbc.files import atomic_write_text, write_json
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import CHECKPOINT, CheckpointError, build_codec, build_policy, read_checkpoint, save_checkpoint
from carbc.reports.scoring import print_scores
from carbc.learning.training_data import StackedObservation, build_rows, make_buffer, split_episodes, trajectories

LAST = "last.pt"  # the latest state (weights, optimiser, RNG) for resume=true

__all__ = ["obtain_store", "class_balance", "git_state", "check_config", "run_training", "TrainingInterrupted",
           "main"]


def git_state() -> dict:
    """The commit of the carbc checkout and whether it had uncommitted changes."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30).stdout

    try:
        commit = git("rev-parse", "HEAD").strip() or "unknown"
        dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", None
    return {"commit": commit, "dirty": dirty}


def obtain_store(cfg: DictConfig) -> DemoStore:
    """The store to train on: ``data.store``, or the expert store named by ``data`` (collected if missing)."""
    if cfg.data.store:
        return DemoStore.load(cfg.data.store)
    data = cfg.data
    path = Path(cfg.paths.demos_dir) / data.name
    expert = OmegaConf.to_container(cfg.expert, resolve=True)
    if path.exists():
        store = DemoStore.load(path)
        if store.manifest.get("expert") != expert:
            raise DemoDataError(f"{path} was recorded with another expert config; delete it, or set "
                                f"data.store={path} to train on it anyway")
        print(f"reusing demonstrations {path} ({len(store)} frames)")
        return store
    seeds = [int(data.first_seed) + i for i in range(int(data.episodes))]
    # finished episodes survive a kill; the same command then collects only the missing ones
    return collect_expert_store(path, OmegaConf.to_container(cfg.env, resolve=True), expert, seeds,
                                int(data.max_steps), int(cfg.workers))


def class_balance(codec, actions: torch.Tensor, mode: str) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """``(loss weights, per-row sampling weights)`` against class imbalance.

    ``class_weights``: inverse-frequency weights in the loss (CE: per class; BCE:
    positive weight per label). ``sampler``: rows drawn with probability inverse to
    their class frequency. ``none``: neither. Regression and mixture heads have no classes.
    """
    if mode == "none" or codec.kind in ("regression", "mixture"):  # continuous heads have no classes
        return None, None
    if mode not in ("class_weights", "sampler"):
        raise ValueError(f"data.balance={mode!r} is not one of none, class_weights, sampler")
    targets = codec.targets(actions)
    if codec.kind == "classification":
        counts = torch.bincount(targets, minlength=codec.num_outputs).float()
        inverse = counts.sum() / counts.clamp_min(1) / codec.num_outputs
        return (inverse, None) if mode == "class_weights" else (None, inverse[targets])
    positives = targets.sum(0)
    pos_weight = (len(targets) - positives) / positives.clamp_min(1)
    if mode == "class_weights":
        return pos_weight, None
    rarity = (targets * pos_weight).sum(-1) + 1.0  # rows with rare labels are drawn more
    return None, rarity


def check_config(cfg: DictConfig) -> None:
    """Refuse a bad configuration with one sentence (``ValueError``) before any data is collected or file written."""
    for key in ("train.steps", "train.batch_size", "train.eval_every", "train.log_every", "train.threads",
                "train.sequence_length", "workers"):
        value = OmegaConf.select(cfg, key)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"{key}={value} must be a whole number >= 1")
    lr = cfg.optimizer.get("lr")
    if lr is not None and not (isinstance(lr, (int, float)) and not isinstance(lr, bool) and lr > 0):
        raise ValueError(f"optimizer.lr={lr} must be a number > 0 (e.g. optimizer.lr=1e-3)")
    observation_channels(OmegaConf.to_container(cfg.env, resolve=True))  # env.color, env.frame_stack
    codec = build_codec(cfg.head)  # the head's own checks (head.classes, head.decode, ...)
    shadowed = codec.shadowed() if codec.kind == "classification" else {}
    if shadowed:
        name, earlier = next(iter(shadowed.items()))
        k = codec.names.index(name)
        flags = "+".join(f for f, on in zip(("left", "right", "gas", "brake"), codec.class_flags[k].tolist()) if on)
        raise ValueError(f"head.classes.{name}={codec.class_actions[k].tolist()} has the same flags "
                         f"({flags or 'none set'}) as head.classes.{earlier} under the head's thresholds, so no "
                         f"demonstration could ever be its target; give it another action or remove it")


@torch.no_grad()
def _validate(loss: CloningLoss, rows, stack: StackedObservation, batch_size: int,
              recurrent: bool = False) -> dict[str, float]:
    """Mean loss and metrics over all validation rows (no augmentation).

    ``rows`` are the validation rows without ``pixels``; ``stack`` is built once from
    their pixels (what the training buffer's samples go through). A recurrent policy
    runs each validation episode as one sequence from its first step.
    """
    if recurrent:
        chunks = trajectories(rows)
    else:
        chunks = [rows[start : start + batch_size] for start in range(0, len(rows), batch_size)]
    loss.network.eval()
    totals: dict[str, float] = {}
    with set_recurrent_mode(True):
        for chunk in chunks:
            batch = stack(chunk).unsqueeze(0) if recurrent else stack(chunk)  # one sequence [1, T]
            for key, value in loss(batch).items():
                totals[key] = totals.get(key, 0.0) + float(value) * len(chunk)
    loss.network.train()
    return {key: value / len(rows) for key, value in totals.items()}


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM: ``signum``) stopped training after ``step``, whose whole state is in ``run_dir / last.pt``."""

    def __init__(self, run_dir: Path, step: int, signum: int = signal.SIGINT):
        super().__init__(f"training stopped after step {step}; {Path(run_dir) / LAST} holds it")
        self.run_dir, self.step, self.signum = Path(run_dir), step, int(signum)


class _StopAfterStep:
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
        print(f"\ninterrupt ({signal.Signals(signum).name}): stopping after this step and saving it "
              "(Ctrl-C again to stop at once, unsaved)", file=sys.stderr, flush=True)

    def __enter__(self) -> _StopAfterStep:
        if threading.current_thread() is threading.main_thread():
            self._previous = {signum: signal.signal(signum, self._handle) for signum in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)


def _trim_metrics(logger, last_step: int) -> None:
    """On resume: drop CSV metric rows after ``last_step`` (or half written), logged by the run that stopped.

    The resumed run logs those steps again; without this the CSVs would hold them twice.
    Other loggers (TensorBoard) keep both; their viewers show the later values.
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


def _resume_state(run_dir: Path, policy, optimizer, scheduler, generator) -> tuple[int, float]:
    """Restore weights, optimiser, scheduler and RNG from ``run_dir / last.pt``; returns (its step, best value)."""
    file = run_dir / LAST
    advice = f"delete it to train {run_dir} again from step 1"
    last = read_checkpoint(file, key="hydra.run.dir", advice=advice)
    missing = [key for key in ("optimizer", "scheduler", "rng", "step", "best") if key not in last]
    if missing:
        raise CheckpointError(f"{file} is not a readable carbc checkpoint: it lacks {', '.join(missing)}; {advice}")
    try:
        policy.network.load_state_dict(last["network"])
        optimizer.load_state_dict(last["optimizer"])
        if scheduler is not None:
            scheduler.load_state_dict(last["scheduler"])
        torch.set_rng_state(last["rng"]["torch"])
        generator.set_state(last["rng"]["generator"])
    except (RuntimeError, ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"{file} does not fit this config ({' '.join(str(error).split())[:300]}); resume "
                              f"with the overrides that started the run, or {advice}") from None
    return int(last["step"]), float(last["best"])


def run_training(cfg: DictConfig, run_dir: Path) -> dict:
    """Train one policy into ``run_dir``; returns a summary (scores included)."""
    check_config(cfg)
    torch.manual_seed(int(cfg.seed))
    torch.set_num_threads(int(cfg.train.threads))
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    started = time.perf_counter()
    init = read_checkpoint(cfg.train.init_from, key="train.init_from") if cfg.train.get("init_from") else None

    store = obtain_store(cfg)
    extra = [DemoStore.load(path) for path in cfg.data.get("extra_stores") or []]
    frames = concat_episodes([store.frames, *(s.frames for s in extra)])  # into RAM: histories are gathered at random
    episodes = int(frames["episode"].max()) + 1
    train_eps, val_eps = split_episodes(range(episodes), int(cfg.data.val_episodes))
    aug = cfg.augmentation
    train_rows = build_rows(frames, train_eps, list(aug.materialise), int(cfg.env.frame_stack))
    val_rows = val_stack = None
    if val_eps:  # the validation images are built once a run; every validation reuses them
        val_rows = build_rows(frames, val_eps, [], int(cfg.env.frame_stack))
        val_stack = StackedObservation(val_rows["pixels"], env_cfg)
        val_rows = val_rows.exclude("pixels")

    policy = build_policy(env_cfg, cfg.network, cfg.head)
    if init is not None:  # fine-tuning: start from another run's weights
        try:
            policy.network.load_state_dict(init["network"])
        except RuntimeError as error:
            raise CheckpointError(f"train.init_from={cfg.train.init_from}: its weights do not fit this network "
                                  f"config ({' '.join(str(error).split())}); give a run of the same network") from None
    loss_weights, sample_weights = class_balance(policy.codec, train_rows["action"], cfg.data.balance)
    is_ce = policy.codec.kind == "classification"
    loss = CloningLoss(policy.scores_module, policy.codec, class_weights=loss_weights if is_ce else None,
                       pos_weight=None if is_ce else loss_weights)
    generator = torch.Generator().manual_seed(int(cfg.seed))
    buffer = make_buffer(train_rows, env_cfg, int(cfg.train.batch_size), random=list(aug.random),
                         random_options=OmegaConf.to_container(aug.options, resolve=True), weights=sample_weights,
                         generator=generator,
                         sequence_length=int(cfg.train.sequence_length) if policy.recurrent else None)
    optimizer = instantiate(cfg.optimizer)(policy.network.parameters())
    scheduler = instantiate(cfg.train.scheduler)(optimizer) if cfg.train.scheduler else None

    logger = instantiate(cfg.logger, log_dir=str(run_dir))
    config = OmegaConf.to_container(cfg, resolve=True)
    info = {"git": git_state(), "versions": package_versions(), "data": {
        "store": str(store.path), **{k: store.manifest[k] for k in ("episodes", "frames", "content_sha256")
                                    if k in store.manifest},
        "extra_stores": [{"store": str(s.path), **{k: s.manifest[k] for k in ("source", "episodes", "frames",
                                                                               "content_sha256") if k in s.manifest}}
                         for s in extra],
        "train_episodes": train_eps, "val_episodes": val_eps,
        "augmented_rows": int((train_rows["augmentation"] != 0).sum())}}
    write_json(run_dir / "run_info.json", info)

    def state(step: int, **more) -> dict:
        return {"network": policy.network.state_dict(), "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict() if scheduler is not None else {}, "config": config,
                "step": step, **info, **more}

    def save_last(step: int, **more) -> None:
        rng = {"torch": torch.get_rng_state(), "generator": generator.get_state()}
        save_checkpoint(run_dir / LAST, state(step, best=best, rng=rng, **more))

    first_step, best = 1, float("inf")
    if cfg.resume and (run_dir / LAST).is_file():
        done, best = _resume_state(run_dir, policy, optimizer, scheduler, generator)
        first_step = done + 1
        _trim_metrics(logger, done)
        print(f"resuming {run_dir} after step {done}")
    elif cfg.resume:  # e.g. the first start of a job that a cluster may requeue: nothing to resume yet
        print(f"resume=true: {run_dir} has no {LAST} yet, so training starts at step 1 "
              f"(give hydra.run.dir=<the run directory> to continue a run)")
    steps = int(cfg.train.steps)
    sequence = int(cfg.train.sequence_length) if policy.recurrent else None
    with _StopAfterStep() as stop, tqdm(range(first_step, steps + 1), desc="train", unit="step", dynamic_ncols=True,
                                        initial=first_step - 1, total=steps) as bar:
        for step in bar:
            batch = buffer.sample() if sequence is None else buffer.sample().reshape(-1, sequence)
            with set_recurrent_mode(True):  # a recurrent policy trains on [B, T] sequences
                out = loss(batch)
            optimizer.zero_grad()
            out[loss.loss_key].backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            if step % int(cfg.train.log_every) == 0:
                out = out.detach()
                bar.set_postfix({k: f"{float(v):.3f}" for k, v in out.items()})
                for key, value in out.items():
                    logger.log_scalar(f"train/{key}", float(value), step=step)
            evaluated = step % int(cfg.train.eval_every) == 0 or step == steps
            if evaluated:
                metrics = _validate(loss, val_rows, val_stack, 256, policy.recurrent) if val_rows is not None else {}
                for key, value in metrics.items():
                    logger.log_scalar(f"val/{key}", value, step=step)
                value = metrics.get(loss.loss_key, -float(step))  # no validation episodes: keep the latest
                if value < best:
                    best = value
                    save_checkpoint(run_dir / CHECKPOINT, state(step, val=metrics))
                save_last(step, val=metrics)
            if stop.requested:  # Ctrl-C: this step is complete; save it (once) and stop
                if not evaluated:
                    save_last(step, val={})
                raise TrainingInterrupted(run_dir, step, stop.requested)
    train_seconds = time.perf_counter() - started

    protocol = OmegaConf.to_container(cfg.protocol, resolve=True)
    report, episodes = evaluate_protocol({"kind": "run", "run_dir": str(run_dir)}, protocol, int(cfg.workers))
    total = print_scores([e.score for e in episodes],
                         f"{protocol['name']}, {len(episodes)} seeds, {protocol['max_steps']} steps")
    write_report(run_dir, report)
    logger.log_scalar(f"eval/{protocol['name']}", total, step=int(cfg.train.steps))
    summary = {"score": total, "protocol": protocol["name"], "best_val_loss": best,
               "train_seconds": train_seconds, "total_seconds": time.perf_counter() - started}
    write_json(run_dir / "summary.json", summary)
    return summary


def _resume_command(run_dir: Path) -> str:
    """This command line with ``resume=true hydra.run.dir=<run_dir>``: what continues the run."""
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith(("resume=", "hydra.run.dir="))]
    return shlex.join(["python", "-m", "carbc.train", *overrides, "resume=true",
                       f"hydra.run.dir={run_dir}"])


def _interrupted(run_dir: Path, stop: KeyboardInterrupt) -> str:
    """What a Ctrl-C left behind, and the command that continues (one line)."""
    if isinstance(stop, TrainingInterrupted):
        return f"interrupted: {run_dir / LAST} holds step {stop.step}; continue with: {_resume_command(run_dir)}"
    if (run_dir / LAST).is_file():
        return f"interrupted: continue from the state in {run_dir / LAST} with: {_resume_command(run_dir)}"
    return "interrupted before any training state was saved; run the command again to start over"


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        with user_errors(DemoDataError, CheckpointError, ValueError):
            summary = run_training(cfg, run_dir)
    except KeyboardInterrupt as stop:  # Ctrl-C or SIGTERM: no traceback, the way back in
        print(_interrupted(run_dir, stop), file=sys.stderr)
        sys.exit(128 + getattr(stop, "signum", signal.SIGINT))  # the shell's code for the signal: 130, 143
    print(f"run directory: {run_dir}  (train {summary['train_seconds']:.0f} s, total {summary['total_seconds']:.0f} s)")
    return summary["score"]


if __name__ == "__main__":
    main()
