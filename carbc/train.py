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
   ``checkpoint.pt`` (``train.checkpoint``: the lowest loss, the latest, or the best
   driver on ``train.selection``'s seeds) and the latest state as ``last.pt`` (``resume=true``); with
   ``train.ema_decay`` > 0, validation and ``checkpoint.pt`` use the weights' moving average;
   Ctrl-C (or SIGTERM) finishes the current step, saves it to ``last.pt`` and stops
   (exit code 130; 143 for SIGTERM) with the command that continues the run;
5. **score** — the course leaderboard (``protocol``), printed, saved to
   ``eval/<protocol>.json`` and returned (for Hydra sweepers).

Everything lands in the Hydra run directory, which rebuilds the policy alone.
"""

from __future__ import annotations

import shlex
import signal
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.modules import set_recurrent_mode
from tqdm.auto import tqdm

from carbc.config import user_errors
from carbc.config.schema import validate_command
from carbc.demos.collection import training_stores
from carbc.demos.store import DemoDataError, package_versions
from carbc.evaluation.episodes import print_scores
from carbc.evaluation.protocols import evaluate_protocol, write_report
from carbc.files import write_json
from carbc.learning import registry
from carbc.learning.averaging import WeightAverage, interpolate
from carbc.learning.buffers import make_training_data
from carbc.learning.checkpoints import CHECKPOINT, LAST, CheckpointError, read_checkpoint, save_checkpoint
from carbc.learning.loggers import check_logger, close_logger, make_logger
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import RunSpec, make_policy
from carbc.learning.rows import drop_history
from carbc.learning.trainer import (
    RunState,
    StopAfterStep,
    TrainingInterrupted,
    git_state,
    history_dropout,
    machine_state,
    make_optimizer,
    selection_protocol,
    training_device,
)
from carbc.sim.workers import worker_count

__all__ = ["main", "run_training"]


def run_training(cfg: DictConfig, run_dir: Path) -> dict:
    """Train one policy into ``run_dir``; returns a summary (scores included)."""
    validate_command("train", cfg)  # every group's types and ranges: one sentence before anything is written
    check_logger(cfg.logger)  # its package is installed
    torch.manual_seed(int(cfg.seed))
    torch.set_num_threads(int(cfg.train.threads))
    started = time.perf_counter()

    device = training_device(cfg)  # batches, network, loss and optimiser; envs stay on CPU workers
    policy = make_policy(cfg)
    dropout = history_dropout(cfg, policy.recurrent)
    generator = torch.Generator().manual_seed(int(cfg.seed))
    stores = training_stores(cfg)  # may collect
    data = make_training_data(cfg, stores, policy, generator)
    policy.network.to(device)
    loss = CloningLoss(policy.scores_module, policy.codec, weight=data.loss_weight).to(device)
    optimizer, scheduler = make_optimizer(cfg, policy.network)
    decay = float(cfg.train.ema_decay)
    average = WeightAverage(policy.network, decay) if decay > 0 else None
    logger = make_logger(cfg.logger, run_dir, OmegaConf.to_container(cfg, resolve=True))
    info = {"git": git_state(), "machine": machine_state(), "versions": package_versions(), "data": data.manifest()}
    write_json(run_dir / "run_info.json", info)
    config = OmegaConf.to_container(cfg, resolve=True)
    keep = cfg.train.checkpoint
    selection = selection_protocol(cfg) if keep == "driving" else None
    workers = worker_count(cfg.workers)  # evaluation processes: the selection's and the final protocol's
    run = RunState(run_dir, policy, optimizer, scheduler, generator, config, info, keep=keep, average=average)

    first_step = run.resume(logger) if cfg.resume else 1
    steps = int(cfg.train.steps)
    sequence = int(cfg.train.sequence_length) if policy.recurrent else None
    with (
        StopAfterStep() as stop,
        tqdm(
            range(first_step, steps + 1),
            desc="train",
            unit="step",
            dynamic_ncols=True,
            initial=first_step - 1,
            total=steps,
        ) as bar,
    ):
        for step in bar:
            batch = data.buffer.sample() if sequence is None else data.buffer.sample().reshape(-1, sequence)
            if dropout:
                batch = drop_history(batch, dropout, generator)
            if device.type != "cpu":  # sampled on the CPU; no per-step copy there
                batch = batch.to(device, non_blocking=True)
            with set_recurrent_mode(True):  # a recurrent policy trains on [B, T] sequences
                out = loss(batch)
            optimizer.zero_grad()
            out[loss.loss_key].backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            if average is not None:
                average.update(policy.network)
            if step % int(cfg.train.log_every) == 0:
                out = out.detach()
                bar.set_postfix({k: f"{float(v):.3f}" for k, v in out.items()})
                for key, value in out.items():
                    logger.log_scalar(f"train/{key}", float(value), step=step)
            evaluated = step % int(cfg.train.eval_every) == 0 or step == steps
            if evaluated:
                with average.applied(policy.network) if average is not None else nullcontext():
                    metrics = data.validation(loss, device) if data.validation is not None else {}
                rank = metrics.get(loss.loss_key, -float(step))  # lowest is kept; no validation: the latest
                if selection is not None:  # train.checkpoint=driving: the best driver is kept
                    metrics["driving"] = run.drive(step, metrics, selection, workers)
                    rank = -metrics["driving"]
                for key, value in metrics.items():
                    logger.log_scalar(f"val/{key}", value, step=step)
                run.save(step, metrics, rank)
            if stop.requested:  # Ctrl-C: this step is complete; save it (once) and stop
                if not evaluated:
                    run.save_last(step, {})
                raise TrainingInterrupted(run_dir, step, stop.requested)
    train_seconds = time.perf_counter() - started
    if float(cfg.train.get("interpolate", 1.0)) < 1:
        _keep_share_of_fine_tuning(run_dir / CHECKPOINT, cfg)

    protocol = OmegaConf.to_container(cfg.protocol, resolve=True)
    report, episodes = evaluate_protocol(RunSpec(str(run_dir), allowed=registry.targets_of(cfg)), protocol, workers)
    total = print_scores(
        [e.score for e in episodes], f"{protocol['name']}, {len(episodes)} seeds, {protocol['max_steps']} steps"
    )
    write_report(run_dir, report)
    logger.log_scalar(f"eval/{protocol['name']}", total, step=steps)
    summary = {
        "score": total,
        "protocol": protocol["name"],
        "best_val_loss": run.best if selection is None else None,
        **({"best_driving": -run.best} if selection is not None else {}),
        "train_seconds": train_seconds,
        "total_seconds": time.perf_counter() - started,
    }
    write_json(run_dir / "summary.json", summary)
    close_logger(logger)
    return summary


def _keep_share_of_fine_tuning(file: Path, cfg: DictConfig) -> None:
    """Move ``checkpoint.pt``'s weights back towards ``train.init_from``'s: keep ``train.interpolate`` of the change."""
    share = float(cfg.train.interpolate)
    state = read_checkpoint(file, allowed=registry.targets_of(cfg))
    start = read_checkpoint(cfg.train.init_from, key="train.init_from")["network"]
    state["network"] = interpolate(start, state["network"], share)
    save_checkpoint(file, state)


def _resume_command(run_dir: Path) -> str:
    """This command line with ``resume=true hydra.run.dir=<run_dir>``: what continues the run."""
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith(("resume=", "hydra.run.dir="))]
    return shlex.join(["python", "-m", "carbc.train", *overrides, "resume=true", f"hydra.run.dir={run_dir}"])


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
