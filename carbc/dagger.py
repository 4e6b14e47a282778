"""``make dagger`` / ``python -m carbc.dagger``: DAgger with the scripted expert.

Plain behavioural cloning only sees the expert's own states; once the learner drifts
it is in states no demonstration shows. DAgger (Ross et al., 2011) rolls out a
mixture of expert and learner, asks the expert what it would have done in every
visited state, aggregates those labelled frames and retrains:

* round 0: train on the demonstration store (``data``), as ``make train`` does;
* round i = 1..R: drive ``dagger.episodes`` episodes with the mixture policy (each
  step the expert's action with probability β_i, the learner's otherwise; seeds
  ``dagger.first_seed + ...``, disjoint from every evaluation list), label every
  frame with :class:`~carbc.sim.teacher.ExpertAction`, add the episodes to the data
  (tagged with their round in the store's manifest), train again (fine-tuning the
  previous round's weights when ``dagger.fine_tune``) and score on ``protocol``.

``dagger.labels=takeover`` is human-gated DAgger (HG-DAgger, Kelly et al., 2019) with
the scripted expert as the person: in each round the learner drives and the expert
takes the wheel only outside the corridor of ``conf/gate/``, through ``make correct``'s
own session (:class:`~carbc.demos.session.DrivingSession` with :class:`~carbc.sim.takeover.ExpertTakeover`).
Only the takeover steps are labelled; they are appended to ``data/corrections/`` (a
``source: correction`` store) and each round fine-tunes on the demonstrations plus
every correction so far (``data.extra_stores``), validating on the demonstrations alone.

Everything lands in one run directory: ``round_<i>/`` (a complete training run),
``data/aggregate/`` (the aggregated store, rewritten each round; its manifest's
``rounds`` tags each episode with the round that added it), ``dagger.json`` (per-round
β, frame counts, scores and each round's gain over round 0 seed by seed, the expert's
score on the same protocol, and the labelled frames it took to reach 0.95 × the
expert), ``plots/dagger.png`` and ``checkpoint.pt``
(the last round's, or with ``dagger.final=best`` the best-scoring round's, named by
``dagger.json``'s ``final_round``; ``load_driver(run_dir)`` drives it).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase

from carbc.config import user_errors
from carbc.config.schema import BetaConfig, validate_command
from carbc.demos.collection import obtain_store
from carbc.demos.session import DrivingSession, make_teach_env
from carbc.demos.store import DemoDataError, DemoStore, append_episodes, episode_frames
from carbc.evaluation.protocols import expert_reference, final_round, gain_text, round_gain
from carbc.files import write_json
from carbc.learning.checkpoints import CHECKPOINT, CheckpointError
from carbc.learning.policy import load_driver, load_policy
from carbc.sim.env import make_env
from carbc.sim.takeover import ExpertTakeover
from carbc.sim.teacher import ExpertAction
from carbc.sim.workers import map_episodes, worker_count
from carbc.train import run_training

__all__ = [
    "MixturePolicy",
    "beta_schedule",
    "dagger_episode",
    "main",
    "run_dagger",
    "takeover_episode",
]


def beta_schedule(schedule: Mapping, rounds: int) -> list[float]:
    """β for rounds 1..R: ``constant`` (start), ``linear`` (start -> end), ``exponential`` (start * decay^(i-1)).

    ``schedule`` (``dagger.beta``) is checked by the schema (:class:`~carbc.config.schema.BetaConfig`):
    every value in [0, 1], so every β is a probability.
    """
    return BetaConfig.from_mapping(schedule).betas(rounds)


class MixturePolicy:
    """Each step the expert's label (``expert_action``) with probability ``beta``, else the learner's action.

    The coin flips come from a generator seeded per episode, so a rollout is reproducible.
    ``expert_steps`` counts the steps the expert drove. The learner sees every step,
    also those the expert drives, so a recurrent learner's memory follows the episode.
    """

    def __init__(self, learner, beta: float, seed: int):
        self.learner, self.beta = learner, float(beta)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.expert_steps = 0

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        expert_drives = bool(torch.rand((), generator=self.generator) < self.beta)
        tensordict = self.learner(tensordict)
        if expert_drives:
            self.expert_steps += 1
            tensordict.set("action", tensordict["expert_action"].clone())
        return tensordict


def dagger_episode(job: tuple) -> tuple[TensorDict, torch.Tensor, int]:
    """One mixture episode: ``job = (env_cfg, expert_cfg, learner_run_dir, beta, seed, max_steps, index)``.

    Returns the store frames (``action`` = the expert's label for each visited state),
    the actions that were executed, and how many steps the expert drove.
    """
    env_cfg, expert_cfg, learner_run_dir, beta, seed, max_steps, index = job
    learner = load_policy(learner_run_dir)[0]
    env = make_env(env_cfg, extra_transforms=[*learner.env_transforms(), ExpertAction(expert_cfg)])
    policy = MixturePolicy(learner.actor, beta, seed)
    try:
        with torch.no_grad():
            rollout = env.rollout(
                max_steps, policy, auto_reset=False, tensordict=env.reset(seed=seed), break_when_any_done=True
            )
    finally:
        env.close()
    frames = episode_frames(rollout["pixels"], rollout["expert_action"], rollout["next", "reward"], index)
    return frames, rollout["action"].clone(), policy.expert_steps


def takeover_episode(job: tuple) -> dict:
    """One HG-DAgger episode: ``job = (env_cfg, expert_cfg, gate_cfg, learner_run_dir, seed, max_steps)``.

    The learner drives and the expert takes over outside the gate's corridor, in
    ``make correct``'s session without a window. Returns the saved run
    (:attr:`carbc.demos.session.DrivingSession.saved`): its takeover episodes and manifest lists.
    """
    env_cfg, expert_cfg, gate_cfg, learner_run_dir, seed, max_steps = job
    env = make_teach_env(env_cfg["id"], render_mode=None, max_steps=int(max_steps))
    try:
        teacher = DrivingSession(
            env,
            None,
            max_steps=int(max_steps),
            seed=seed,
            driver=load_driver(learner_run_dir),
            takeover=ExpertTakeover(expert_cfg, gate_cfg),
            corrected_run=str(learner_run_dir),
            runs=1,
        )
        teacher.run()
    finally:
        env.close()
    return teacher.saved[0]


def _round_cfg(
    cfg: DictConfig, store: Path, init_from: Path | None, steps: int, extra: Path | None = None
) -> DictConfig:
    round_cfg = cfg.copy()
    round_cfg.data.store = str(store)
    if extra is not None:  # HG-DAgger: the corrections train, the demonstrations validate
        round_cfg.data.extra_stores = [*cfg.data.extra_stores, str(extra)]
        round_cfg.data.val_from = "store"
    round_cfg.train.steps = steps
    round_cfg.train.init_from = str(init_from) if init_from is not None else None
    return round_cfg


def _first_round(cfg: DictConfig, store: Path, out: Path, protocol: str) -> dict:
    """Round 0: train on the demonstrations, or copy ``dagger.start_from`` (a run scored on ``protocol``)."""
    start = cfg.dagger.get("start_from")
    if not start:
        return run_training(_round_cfg(cfg, store, None, int(cfg.train.steps)), out)
    start = Path(start)
    if not (start / CHECKPOINT).is_file() or not (start / "summary.json").is_file():
        raise CheckpointError(
            f"dagger.start_from={start} is not a finished training run (no {CHECKPOINT} / summary.json)"
        )
    summary = json.loads((start / "summary.json").read_text())
    if summary.get("protocol") != protocol:
        raise ValueError(
            f"dagger.start_from={start} was scored on {summary.get('protocol')!r}, not protocol={protocol}; "
            f"score it there first (python -m carbc.evaluate ... protocol={protocol}) or pick that protocol"
        )
    shutil.copytree(start, out)
    return summary


def _takeover_round(
    cfg: DictConfig, learner: str, seeds: list[int], round_index: int, corrections: Path, demos: DemoStore
) -> dict:
    """HG-DAgger's rollouts of one round: the takeovers appended to ``corrections``.

    Returns ``takeover_steps``, ``takeovers``, ``store`` (the corrections' path, None while
    no takeover happened yet) and ``total`` (demonstration frames + corrections).
    """
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    expert_cfg = OmegaConf.to_container(cfg.expert, resolve=True)
    gate_cfg = OmegaConf.to_container(cfg.gate, resolve=True)
    max_steps = int(cfg.dagger.max_steps)
    runs = map_episodes(
        takeover_episode,
        [(env_cfg, expert_cfg, gate_cfg, learner, seed, max_steps) for seed in seeds],
        workers=worker_count(cfg.workers),
        desc=f"hg-dagger round {round_index}",
        steps_of=lambda r: r["lists"]["runs"][0]["steps"],
    )
    new = [episode for run in runs for episode in run["episodes"]]
    lists = {key: [v for run in runs for v in run["lists"][key]] for key in runs[0]["lists"]}
    lists["rounds"] = [round_index] * len(new)
    store = None
    if new or corrections.exists():
        info = {"max_steps": max_steps, "expert": expert_cfg, "gate": gate_cfg}
        store = append_episodes(corrections, "correction", new, lists, info)
    return {
        "takeover_steps": sum(len(e) for e in new),
        "takeovers": sum(run["lists"]["runs"][0]["takeovers"] for run in runs),
        "store": store.path if store is not None else None,
        "total": len(demos) + (len(store) if store is not None else 0),
    }


def run_dagger(cfg: DictConfig, run_dir: Path) -> dict:
    """All rounds into ``run_dir``; returns the per-round record (also ``dagger.json``)."""
    run_dir = Path(run_dir)
    checked = validate_command("dagger", cfg)["dagger"]  # every group, once, before any round runs
    d = cfg.dagger
    betas = checked.beta.betas(checked.rounds)  # HG-DAgger (labels=takeover) ignores β: its gate decides
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    expert_cfg = OmegaConf.to_container(cfg.expert, resolve=True)
    protocol = OmegaConf.to_container(cfg.protocol, resolve=True)

    demos = obtain_store(cfg)
    episodes = [demos.episode(i).clone() for i in range(int(demos.manifest["episodes"]))]
    if any(len(e) == 0 for e in episodes):
        raise DemoDataError(f"{demos.path}: episodes must be numbered 0..{len(episodes) - 1}; re-create the store")
    rounds_of = [0] * len(episodes)
    seeds_of = list(demos.manifest.get("seeds", [None] * len(episodes)))
    expert = expert_reference(protocol, env_cfg, expert_cfg, worker_count(cfg.workers), Path(cfg.paths.expert_cache))
    record = {
        "labels": d.labels,
        "betas": None if d.labels == "takeover" else betas,
        "protocol": protocol["name"],
        "expert_score": sum(s.reward for s in expert) / len(expert),
        "rounds": [],
    }

    summary = _first_round(cfg, demos.path, run_dir / "round_0", protocol["name"])
    record["rounds"].append(
        {
            "round": 0,
            "beta": 1.0,
            "new_frames": len(demos),
            "labelled_frames": 0,
            "expert_steps": len(demos),
            "total_frames": len(demos),
            "score": summary["score"],
        }
    )
    record["labelled_frames_to_95pct_expert"] = 0 if summary["score"] >= 0.95 * record["expert_score"] else None
    write_json(run_dir / "dagger.json", record)
    labelled = 0
    takeovers = d.labels == "takeover"
    corrections = run_dir / "data" / "corrections"
    for i, beta in enumerate(betas, start=1):
        seeds = checked.rollout_seeds(i)
        learner = str(run_dir / f"round_{i - 1}")
        if takeovers:
            took = _takeover_round(cfg, learner, seeds, i, corrections, demos)
            new_frames = expert_steps = took["takeover_steps"]
            data_store, extra, total = demos.path, took["store"], took["total"]
        else:
            jobs = [
                (env_cfg, expert_cfg, learner, beta, seed, int(d.max_steps), len(episodes) + k)
                for k, seed in enumerate(seeds)
            ]
            results = map_episodes(
                dagger_episode,
                jobs,
                workers=worker_count(cfg.workers),
                desc=f"dagger round {i} (β={beta:.2f})",
                steps_of=lambda r: len(r[0]),
            )
            new = [frames for frames, _, _ in results]
            new_frames = sum(len(f) for f in new)
            expert_steps = sum(steps for _, _, steps in results)
            episodes += new
            rounds_of += [i] * len(seeds)
            seeds_of += seeds
            store = DemoStore.write(
                run_dir / "data" / "aggregate",
                episodes,
                overwrite=True,
                info={
                    "source": "dagger",
                    "seeds": seeds_of,
                    "rounds": rounds_of,
                    "expert": expert_cfg,
                    "max_steps": int(d.max_steps),
                    "demonstrations": str(demos.path),
                },
            )
            data_store, extra, total = store.path, None, len(store)
        labelled += new_frames
        init = run_dir / f"round_{i - 1}" / CHECKPOINT if d.fine_tune else None
        steps = int(d.steps_per_round) if d.fine_tune else int(cfg.train.steps)
        summary = run_training(_round_cfg(cfg, data_store, init, steps, extra), run_dir / f"round_{i}")
        record["rounds"].append(
            {
                "round": i,
                "beta": None if takeovers else beta,
                "new_frames": new_frames,
                "labelled_frames": labelled,
                "expert_steps": expert_steps,
                "total_frames": total,
                "score": summary["score"],
                "gain": round_gain(run_dir, i, protocol["name"]),
                **({"takeovers": took["takeovers"]} if takeovers else {}),
            }
        )
        record["labelled_frames_to_95pct_expert"] = next(
            (r["labelled_frames"] for r in record["rounds"] if r["score"] >= 0.95 * record["expert_score"]), None
        )
        write_json(run_dir / "dagger.json", record)
    record["final_round"] = final_round(record, checked.final)
    write_json(run_dir / "dagger.json", record)
    shutil.copyfile(run_dir / f"round_{record['final_round']}" / CHECKPOINT, run_dir / CHECKPOINT)
    from carbc.reports.plots import dagger_curve

    dagger_curve(record, run_dir / "plots" / "dagger.png")
    return record


@hydra.main(config_path="../conf", config_name="dagger", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    with user_errors(DemoDataError, CheckpointError, ValueError):
        record = run_dagger(cfg, run_dir)
    for r in record["rounds"]:
        beta = f"β {r['beta']:.2f}  " if r["beta"] is not None else ""
        print(
            f"round {r['round']}  {beta}labelled {r['labelled_frames']}  frames {r['total_frames']}  "
            f"score {r['score']:.2f}" + (f"  ({gain_text(r['gain'])})" if r.get("gain") else "")
        )
    print(f"expert on {record['protocol']}: {record['expert_score']:.2f}; run directory: {run_dir}")
    return record["rounds"][-1]["score"]


if __name__ == "__main__":
    main()
