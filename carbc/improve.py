"""``make improve RUN=<run dir>`` / ``python -m carbc.improve run_dir=<run>``: a cloned policy improves itself.

Cloning stops at its teacher; the env's reward does not. ``improve=self_imitation``
(the default, ``conf/improve/``) is reward-filtered self-imitation (expert iteration):

* round 0 is the parent run, scored on ``protocol`` (validation seeds);
* round i = 1..R: the previous round's policy drives ``improve.episodes`` episodes of
  its own seed range twice, noise-free and with :class:`~carbc.improvement.exploration.ExplorationNoise`;
  the exploring drive's stretches that covered the road in fewer frames than the
  noise-free one (:func:`~carbc.improvement.segments.faster_segments`) become a store
  (``data/segments_<i>/``, their executed actions the labels); the policy fine-tunes
  ``improve.steps_per_round`` steps from the previous round's weights on the parent's
  demonstrations plus every round's segments (validating on the demonstrations), with
  the parent's own training config, and is scored on ``protocol``; with ``improve.anchor``
  the noise-free drives' steady stretches (``data/anchor_<i>/``, the round's only) train
  beside them, so the policy keeps its driving where it drove well.

Rounds stop at ``improve.rounds`` or before one would pass ``improve.budget_steps`` env
steps. The run directory rebuilds its policy alone, like a training run's: ``round_<i>/``
(complete training runs), ``checkpoint.pt`` (the ``improve.final`` round's: ``best``
by its validation score, or ``last``), ``summary.json`` and ``eval/<protocol>.json``
of that round, ``improve.json`` (the parent, per-round env steps, segments, frames,
scores and each round's gain over round 0 seed by seed with its standard error, the
expert's score on the same seeds, wall time) and ``plots/improve.png``.
``resume=true hydra.run.dir=<run dir>`` continues after the last finished round (a
kill loses at most the round in progress).
"""

from __future__ import annotations

import json
import shutil
import statistics
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from carbc.config import user_errors
from carbc.config.schema import ConfigError, improve_settings, validate_command
from carbc.demos.collection import training_stores
from carbc.demos.store import DemoDataError, DemoStore, episode_frames
from carbc.evaluation.episodes import run_episode, run_episodes
from carbc.evaluation.protocols import (
    cached_evaluation,
    evaluate_protocol,
    expert_reference,
    final_round,
    gain_text,
    remember_evaluation,
    round_gain,
    write_report,
)
from carbc.files import write_json
from carbc.improvement.exploration import NoisyRunSpec, noisy_window
from carbc.improvement.ppo import collector_seed, make_collector, make_ppo, ppo_batches
from carbc.improvement.segments import faster_segments, stalls, steady_windows
from carbc.learning.buffers import make_training_data, own_weights
from carbc.learning.checkpoints import CHECKPOINT, CheckpointError, read_checkpoint, save_checkpoint
from carbc.learning.policy import RunSpec, make_policy
from carbc.sim.workers import map_episodes, worker_count
from carbc.train import run_training

__all__ = ["explore_round", "exploring_drives", "kept_windows", "main", "noise_seed", "round_config", "run_improvement"]

RECORD = "improve.json"
EXTENSIBLE = ("rounds", "budget_steps", "final")  # settings a resumed run may change: how long it goes, what it keeps


def round_config(
    base: dict, improve, protocol: dict, workers, init_from: Path, segments: list[Path], anchor: Path | None = None
) -> DictConfig:
    """The parent run's training config as one round's fine-tuning: its data plus ``segments``, from ``init_from``.

    The parent's own stores (a parent that is itself an improvement round) keep their weights.
    ``anchor``: the round's store of the learner's own steady driving (``improve.anchor``), of its weight.
    """
    cfg = OmegaConf.create(base)
    stores = [*(cfg.data.get("own_stores") or []), *(str(s) for s in segments)]
    weights = [*own_weights(cfg.data), *[improve.segment_weight] * len(segments)]
    if anchor is not None:
        stores, weights = [*stores, str(anchor)], [*weights, improve.anchor.weight]
    cfg.data.own_stores = stores
    # one number when every store weighs the same (as every round did before the anchor)
    cfg.data.own_weight = weights if len(set(weights)) > 1 else (weights or [improve.segment_weight])[0]
    cfg.train.steps = improve.steps_per_round
    cfg.train.init_from = str(init_from)
    cfg.train.interpolate = improve.interpolate
    cfg.train.checkpoint = "last"  # the loss on the teacher's frames rises as the policy outgrows it
    if cfg.train.get("scheduler") and "T_max" in cfg.train.scheduler:
        cfg.train.scheduler.T_max = improve.steps_per_round  # the parent's schedule, over this round's steps
    if improve.lr is not None:
        cfg.optimizer.lr = improve.lr
    cfg.protocol = protocol
    cfg.workers = workers
    cfg.resume = False
    return cfg


def noise_seed(seed: int, index: int, attempt: int, start: int = 0) -> int:
    """The exploring noise's seed for round ``index``'s ``attempt``-th drive (from 0) of episode ``seed``.

    ``start``: the step a branching drive's noise starts at (0: a drive noisy from its first step).
    """
    key = f"{seed}:{index}" if attempt == 0 else f"{seed}:{index}:{attempt}"  # the first: as before tries existed
    return zlib.crc32((key if start == 0 else f"{key}@{start}").encode())


TRACE = ("pixels", "action", "reward")  # what an exploring drive keeps: a kept stretch's frames, labels, rewards


def exploring_drives(improve, own: dict[int, np.ndarray]) -> list[tuple[int, int, int, int]]:
    """``(seed, attempt, start, max_steps)`` of a round's exploring drives; ``own``: each seed's noise-free rewards.

    Without ``improve.branch`` each seed is driven ``improve.tries`` times, noisy from its first step.
    With it, each of the noise-free drive's first ``branch.stalls`` stalls
    (:func:`~carbc.improvement.segments.stalls`) is branched off ``branch.lead`` steps before it,
    ``improve.tries`` times, each branch driven ``branch.length`` steps past its branching point.
    """
    branch = improve.branch
    drives = []
    for seed, rewards in own.items():
        if branch is None:
            drives += [(seed, k, 0, improve.max_steps) for k in range(improve.tries)]
            continue
        for stall in stalls(rewards, improve.segment, branch.slow, branch.stalls):
            start = max(0, stall - branch.lead)
            steps = min(improve.max_steps, start + branch.length)
            drives += [(seed, k, start, steps) for k in range(improve.tries)]
    return drives


def kept_windows(improve, drive: tuple, rewards, own_rewards) -> list[tuple[int, int]]:
    """The stretches of exploring ``drive`` (:func:`exploring_drives`' tuple) to imitate: ``[(start, stop), ...]``.

    ``rewards``: its rewards; ``own_rewards``: the noise-free drive's of its seed. Windows that
    covered the road faster (:func:`~carbc.improvement.segments.faster_segments`), each of
    which a pulse of the noise drove (``improve.noise.pulse``: not the policy's own actions
    between two pulses) and, for a branch cut at its length, whose ``improve.horizon`` it drove.
    """
    _, _, branched, steps = drive
    cut = steps < improve.max_steps and len(rewards) == steps  # a branch stopped at its length
    noise = improve.noise.values()

    def allowed(start: int, stop: int) -> bool:
        return not (cut and stop + improve.horizon > steps) and noisy_window(noise, branched, start, stop)

    return faster_segments(rewards, own_rewards, improve.segment, improve.margin, improve.horizon, allowed)


def explore_round(learner: Path, improve, seeds: list[int], index: int, workers: int) -> dict:
    """``learner`` drives ``seeds`` once noise-free, then its exploring drives (:func:`exploring_drives`).

    Each exploring drive is judged against the noise-free drive of its seed; a branch cut
    short at its ``branch.length`` keeps no window whose ``improve.horizon`` it did not drive,
    and with pulsed noise (``improve.noise.pulse``) only the windows a pulse drove are kept.

    Returns ``segments`` (store episodes, numbered from 0), ``env_steps``,
    ``kept_steps``, ``drives`` (the exploring drives), the two kinds' mean returns
    (``policy_return``, ``noisy_return``: 0 when no stall was branched off) and ``anchor``:
    with ``improve.anchor``, the noise-free drives' steady stretches
    (:func:`~carbc.improvement.segments.steady_windows`) as store episodes, else ``[]``.
    """
    learner = str(learner)
    anchor = improve.anchor
    keep = TRACE if anchor else ("reward",)
    own = run_episodes(RunSpec(learner), seeds, improve.max_steps, workers, keep=keep, desc=f"round {index}: own")
    own_drive = dict(zip(seeds, own, strict=True))
    noise = improve.noise.values()
    drives = exploring_drives(improve, {seed: e.trace["reward"] for seed, e in own_drive.items()})
    jobs = [
        (NoisyRunSpec(learner, noise, noise_seed(seed, index, k, start), start), seed, steps, TRACE)
        for seed, k, start, steps in drives
    ]
    noisy = map_episodes(
        run_episode,
        jobs,
        workers,
        f"round {index}: exploring",
        lambda e: e.score.steps,
        preload=[NoisyRunSpec.__module__],
    )
    segments = []
    for drive, explored in zip(drives, noisy, strict=True):
        windows = kept_windows(improve, drive, explored.trace["reward"], own_drive[drive[0]].trace["reward"])
        segments += _stretches(explored.trace, windows, len(segments))
    steady = []
    for drive in own if anchor else []:
        windows = steady_windows(drive.trace["reward"], improve.segment, anchor.slow, anchor.lead)
        steady += _stretches(drive.trace, windows, len(steady))
    steps = sum(e.score.steps for e in own) + sum(e.score.steps for e in noisy)
    return {
        "segments": segments,
        "anchor": steady,
        "env_steps": steps,
        "kept_steps": sum(len(s) for s in segments),
        "drives": len(noisy),
        "policy_return": sum(e.score.reward for e in own) / len(own),
        "noisy_return": sum(e.score.reward for e in noisy) / len(noisy) if noisy else 0.0,
    }


def _stretches(trace: dict, windows: list[tuple[int, int]], first: int) -> list:
    """Store episodes (numbered from ``first``) of a drive's ``trace`` (:data:`TRACE`) over ``windows``."""
    return [
        episode_frames(trace["pixels"][a:b], trace["action"][a:b], trace["reward"][a:b], first + i)
        for i, (a, b) in enumerate(windows)
    ]


def _start(run_dir: Path, resume: bool, settings: dict) -> dict | None:
    """The record to continue (``resume=true``), its unfinished round's leftovers removed; None to start afresh.

    ``settings``: this command's ``improve`` group, which must be the one the run started with.
    """
    file = run_dir / RECORD
    if not resume or not file.is_file():
        if resume:
            print(f"resume=true: {run_dir} has no {RECORD} yet, so the improvement starts at round 0")
        return None
    record = json.loads(file.read_text())
    try:  # a setting added since the run started is at its default there
        started = improve_settings(record.get("improve") or {})
    except ConfigError as error:
        raise ValueError(
            f"{file} records improve settings this carbc cannot read ({error}); its rounds cannot be resumed: "
            f"give another hydra.run.dir"
        ) from error
    now = improve_settings(settings)
    if started.keys() != now.keys() or any(started[k] != now[k] for k in now.keys() - set(EXTENSIBLE)):
        raise ValueError(
            f"{file} was started with other improve settings ({record.get('improve')}); resume with the overrides "
            f"that started it (improve.rounds, budget_steps and final may change), or give another hydra.run.dir"
        )
    record["improve"] = settings
    done = len(record["rounds"])
    data = run_dir / "data"
    for leftover in [*run_dir.glob("round_*"), *data.glob("segments_*"), *data.glob("anchor_*")]:
        if int(leftover.name.rpartition("_")[2]) >= done:
            shutil.rmtree(leftover)
    print(f"resuming {run_dir} after round {done - 1}")
    return record


def run_improvement(cfg: DictConfig, run_dir: Path) -> dict:
    """All rounds into ``run_dir``; returns the record (also ``improve.json``)."""
    run_dir = Path(run_dir)
    improve = validate_command("improve", cfg)["improve"]  # every group, once, before any episode runs
    parent = Path(cfg.run_dir)
    base = read_checkpoint(parent, key="run_dir", advice="give run_dir=<a finished training run>")["config"]
    # a parent trained before one of today's seed ranges existed: its rounds train with that range too
    base["seeds"] = {**OmegaConf.to_container(cfg.seeds, resolve=True), **base.get("seeds", {})}
    training_stores(OmegaConf.create(base))  # every round trains on them: a moved store is one error before any drive
    protocol = OmegaConf.to_container(cfg.protocol, resolve=True)
    workers = worker_count(cfg.workers)
    started = time.perf_counter()
    settings = OmegaConf.to_container(cfg.improve, resolve=True)
    record = _start(run_dir, bool(cfg.resume), settings)
    if record is None:
        expert = expert_reference(protocol, base["env"], base["expert"], workers, Path(cfg.paths.expert_cache))
        report, cached = cached_evaluation(RunSpec(str(parent)), protocol, workers, Path(cfg.paths.score_cache))
        if cached:
            print(f"round 0: the parent's {protocol['name']} score from the cache (the same checkpoint, torch and CPU)")
        write_report(run_dir / "round_0", report)
        record = {
            "parent": str(parent.resolve()),
            "method": improve.method,
            "improve": settings,
            "protocol": protocol["name"],
            "expert_score": sum(s.reward for s in expert) / len(expert),
            "rounds": [
                {
                    "round": 0,
                    "score": report["summary"]["mean"],
                    "env_steps": report["summary"]["steps"],
                    "segment_steps": 0,
                    "seconds": time.perf_counter() - started,
                }
            ],
        }
        write_json(run_dir / RECORD, record)
    rounds = _self_imitation_rounds if improve.method == "self_imitation" else _ppo_rounds
    for entry in rounds(improve, base, parent, protocol, cfg.workers, run_dir, record):
        scored = run_dir / f"round_{entry['round']}"
        report = json.loads((scored / "eval" / f"{protocol['name']}.json").read_text())
        remember_evaluation(RunSpec(str(scored)), protocol, report, Path(cfg.paths.score_cache))
        entry["gain"] = round_gain(run_dir, entry["round"], protocol["name"])
        record["rounds"].append(entry)
        write_json(run_dir / RECORD, record)
        print(
            f"round {entry['round']}: {protocol['name']} {entry['score']:.2f}, {gain_text(entry['gain'])} "
            f"({entry['env_steps']} env steps)"
        )
    return _finish(run_dir, record, improve.final, protocol)


def _over_budget(improve, record: dict, next_round_steps: int) -> bool:
    """Whether a round of ``next_round_steps`` env steps (its validation included) would pass the budget."""
    used = sum(r["env_steps"] for r in record["rounds"])
    if used + next_round_steps <= improve.budget_steps:
        return False
    index = len(record["rounds"])
    print(f"improve.budget_steps={improve.budget_steps}: {used} env steps used, round {index} would pass it")
    return True


def _self_imitation_rounds(improve, base, parent, protocol, workers, run_dir, record) -> Iterator[dict]:
    """Self-imitation's rounds after the last recorded one: explore, filter, fine-tune, score; one entry each."""
    validation_steps = record["rounds"][0]["env_steps"]
    # at most: drives may end early
    drives = improve.tries * (1 if improve.branch is None else improve.branch.stalls)  # a track's exploring drives
    round_steps = (1 + drives) * improve.episodes * improve.max_steps + validation_steps
    for index in range(len(record["rounds"]), improve.rounds + 1):
        if _over_budget(improve, record, round_steps):
            return
        round_started = time.perf_counter()
        learner = parent if index == 1 else run_dir / f"round_{index - 1}"
        stores = sorted((run_dir / "data").glob("segments_*"), key=lambda p: int(p.name.rpartition("_")[2]))
        explored = explore_round(learner, improve, improve.rollout_seeds(index), index, worker_count(workers))
        if explored["segments"]:
            info = {"source": "self_imitation", "round": index, "learner": str(learner), "max_steps": improve.max_steps}
            stores.append(DemoStore.write(run_dir / "data" / f"segments_{index}", explored["segments"], info=info).path)
        anchor = None  # only this round's: the driving of the learner it fine-tunes
        if explored["anchor"]:
            info = {"source": "self_imitation_anchor", "round": index, "learner": str(learner)}
            anchor = DemoStore.write(run_dir / "data" / f"anchor_{index}", explored["anchor"], info=info).path
        init = learner / CHECKPOINT if learner.is_dir() else learner
        cfg = round_config(base, improve, protocol, workers, init, stores, anchor)
        summary = run_training(cfg, run_dir / f"round_{index}")
        print(
            f"round {index}: kept {explored['kept_steps']} steps of faster driving; "
            f"own return {explored['policy_return']:.1f}, exploring {explored['noisy_return']:.1f}"
        )
        yield {
            "round": index,
            "score": summary["score"],
            "env_steps": explored["env_steps"] + validation_steps,
            "segment_steps": explored["kept_steps"],
            "anchor_steps": sum(len(e) for e in explored["anchor"]),
            "exploring_drives": explored["drives"],
            "policy_return": explored["policy_return"],
            "noisy_return": explored["noisy_return"],
            "seconds": time.perf_counter() - round_started,
        }


PPO_STATE = "ppo_state.pt"  # in round_<i>/: improve=ppo's whole state after that round, for resume=true


def _ppo_rounds(improve, base, parent, protocol, workers, run_dir, record) -> Iterator[dict]:
    """PPO's rounds after the last recorded one: ``frames_per_round`` env steps of fine-tuning, then a score."""
    validation_steps = record["rounds"][0]["env_steps"]
    left = improve.rounds + 1 - len(record["rounds"])
    if left <= 0 or _over_budget(improve, record, improve.frames_per_round + validation_steps):
        return
    train_cfg = OmegaConf.create(base)
    train_cfg.train.init_from = str(parent)
    torch.manual_seed(int(train_cfg.seed))
    torch.set_num_threads(int(train_cfg.train.threads))
    policy = make_policy(train_cfg)
    policy.network.eval()  # frozen batch-norm statistics: the collectors and the update see one function
    parts = make_ppo(policy, base, improve)
    optimizer = torch.optim.Adam(list(parts.parameters()), lr=improve.lr)
    generator = torch.Generator().manual_seed(int(train_cfg.seed))
    stores = training_stores(train_cfg)
    demonstrations = make_training_data(train_cfg, stores, policy, generator).buffer
    batches = 0
    if len(record["rounds"]) > 1:  # resume: the state after the last finished round
        file = run_dir / f"round_{len(record['rounds']) - 1}" / PPO_STATE
        state = read_checkpoint(file, key="hydra.run.dir", advice="delete the run directory to start over")
        policy.network.load_state_dict(state["network"])
        parts.gaussian.load_state_dict(state["gaussian"])
        parts.critic.load_state_dict(state["critic"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"])
        batches = int(state["batches"])
    round_started = time.perf_counter()  # the collectors' start-up counts in the first round's time
    seed = collector_seed(improve, batches)  # a resumed run drives fresh training episodes
    collector = make_collector(
        parts, base["env"], improve, worker_count(workers), left * improve.frames_per_round, seed=seed
    )
    frames, returns, losses = 0, [], []
    try:
        with tqdm(total=improve.frames_per_round, desc=f"ppo round {len(record['rounds'])}", unit="step") as bar:
            for info in ppo_batches(parts, collector, improve, optimizer, demonstrations.sample, batches, generator):
                batches += 1
                frames += info["frames"]
                returns += info["returns"]
                losses.append(info)
                bar.update(info["frames"])
                if returns:
                    bar.set_postfix(mean_return=f"{statistics.fmean(returns):.1f}", std=f"{info['std'][0]:.3f}")
                if frames < improve.frames_per_round:
                    continue
                index = len(record["rounds"])
                out = run_dir / f"round_{index}"
                save_checkpoint(
                    out / CHECKPOINT,
                    {"network": policy.network.state_dict(), "config": base, "improved_from": str(parent)},
                )
                report, _ = evaluate_protocol(RunSpec(str(out)), protocol, worker_count(workers))
                write_report(out, report)
                save_checkpoint(
                    out / PPO_STATE,
                    {
                        "network": policy.network.state_dict(),
                        "config": base,
                        "gaussian": parts.gaussian.state_dict(),
                        "critic": parts.critic.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "generator": generator.get_state(),
                        "batches": batches,
                    },
                )
                yield {
                    "round": index,
                    "score": report["summary"]["mean"],
                    "env_steps": frames + report["summary"]["steps"],
                    "segment_steps": 0,
                    "policy_return": statistics.fmean(returns) if returns else None,
                    "episodes": len(returns),
                    "collector_seed": seed,  # the seed of the collector that drove it (TorchRL's set_seed)
                    "reward_per_step": statistics.fmean(b["reward_per_step"] for b in losses),
                    "std": info["std"],
                    **{k: statistics.fmean(b[k] for b in losses if k in b) for k in ("loss_objective", "loss_critic")},
                    "seconds": time.perf_counter() - round_started,
                }
                if index == improve.rounds or _over_budget(
                    improve, record, improve.frames_per_round + validation_steps
                ):
                    return
                frames, returns, losses, round_started = 0, [], [], time.perf_counter()
                bar.reset()
                bar.set_description(f"ppo round {index + 1}")
    finally:
        collector.shutdown()


def _finish(run_dir: Path, record: dict, final: str, protocol: dict) -> dict:
    """The ``final`` round's checkpoint, summary and report as the run's own; the curve."""
    rounds = record["rounds"]
    record["final_round"] = final_round(record, final)
    chosen = rounds[record["final_round"]]  # rounds are recorded in order, from round 0
    record["env_steps"] = sum(r["env_steps"] for r in rounds)
    write_json(run_dir / RECORD, record)
    if chosen["round"] == 0:
        source = Path(record["parent"]) / CHECKPOINT
    else:
        source = run_dir / f"round_{chosen['round']}" / CHECKPOINT
    shutil.copyfile(source, run_dir / CHECKPOINT)
    name = protocol["name"]
    (run_dir / "eval").mkdir(exist_ok=True)
    for suffix in (".json", ".csv"):
        shutil.copyfile(
            run_dir / f"round_{chosen['round']}" / "eval" / f"{name}{suffix}", run_dir / "eval" / f"{name}{suffix}"
        )
    write_json(
        run_dir / "summary.json",
        {"score": chosen["score"], "protocol": name, "final_round": chosen["round"], "parent": record["parent"]},
    )
    from carbc.reports.plots import rounds_curve

    bars = ("segment_steps", "kept steps") if record["method"] == "self_imitation" else ("env_steps", "env steps")
    rounds_curve(record, run_dir / "plots" / "improve.png", "improvement round", bars)
    return record


@hydra.main(config_path="../conf", config_name="improve", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    with user_errors(DemoDataError, CheckpointError, ValueError):
        record = run_improvement(cfg, run_dir)
    for r in record["rounds"]:
        kept = f"  kept {r['segment_steps']}" if record["method"] == "self_imitation" else ""
        returns = f"  mean return {r['policy_return']:.1f}" if r.get("policy_return") is not None else ""
        gain = f"  ({gain_text(r['gain'])})" if r.get("gain") else ""
        print(f"round {r['round']}  env steps {r['env_steps']}{kept}{returns}  score {r['score']:.2f}{gain}")
    chosen = record["rounds"][record["final_round"]]
    print(
        f"expert on {record['protocol']}: {record['expert_score']:.2f}; kept round {record['final_round']} "
        f"({chosen['score']:.2f}); {record['env_steps']} env steps; run directory: {run_dir}"
    )
    return chosen["score"]


if __name__ == "__main__":
    main()
