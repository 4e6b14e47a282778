"""``python -m carbc.evaluate``: score a driver on protocols, and write its reports.

``make evaluate RUN=<run dir>`` rebuilds the policy from the run directory alone and
runs two protocols (``conf/protocol/``):

* ``protocol`` (default ``leaderboard``: the 10 course seeds, 600 steps), printed in
  the course's output form (``episode k  reward r``, then the total);
* ``benchmark`` (default 100 held-out seeds, 1000 steps): mean ± std, min, median,
  share of laps finished, share of steps with all wheels on grass. ``benchmark=null``
  skips it; ``protocol=validation`` etc. pick other seed lists and step counts.

Every report also holds the scripted expert's score on the same seeds and the
policy ÷ expert ratio (``compare_expert``); expert scores are cached under
``paths.expert_cache`` keyed by expert config, seeds and steps, a trained run's under
``paths.score_cache`` keyed by its checkpoint (:func:`~carbc.evaluation.protocols.cached_evaluation`:
a protocol whose traces no plot needs is not driven again). Results go to
``eval/<protocol>.json`` and ``eval/<protocol>.csv`` (per seed) in the run directory
(this command's Hydra directory for ``policy=expert``), plots to ``plots/`` and
videos of chosen episodes (default: best and worst of the first protocol) to ``videos/``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from carbc.config import user_errors
from carbc.config.schema import validate_command
from carbc.evaluation.episodes import DriverSpec, EpisodeScore, EvaluationError, ExpertSpec, print_scores
from carbc.evaluation.protocols import (
    cached_evaluation,
    evaluate_protocol,
    expert_reference,
    protocol_seeds,
    remember_evaluation,
    write_report,
)
from carbc.learning.checkpoints import CheckpointError
from carbc.learning.policy import RunSpec, load_policy
from carbc.sim.workers import worker_count

__all__ = ["main"]


def print_summary(report: dict) -> None:
    """One line: mean ± std, min, median, laps, grass and the expert ratio."""
    s, p = report["summary"], report["protocol"]
    line = (
        f"{p['name']} ({s['episodes']} seeds, {p['max_steps']} steps): {s['mean']:.1f} ± {s['std']:.1f}, "
        f"min {s['min']:.1f}, median {s['median']:.1f}, laps finished {100 * s['lap_share']:.0f} %, "
        f"all wheels on grass {100 * s['grass_share']:.1f} % of steps"
    )
    if report["ratio"] is not None:
        line += f"; expert {report['expert']['summary']['mean']:.1f}, policy ÷ expert {report['ratio']:.3f}"
    for steps, at in s.get("at", {}).items():
        line += f"; over the first {steps} steps {at['mean']:.1f} ± {at['std']:.1f}"
    print(line)


def _video_seeds(report: dict, choices) -> list[tuple[str, int]]:
    """(label, seed) of the chosen episodes: ``best``, ``worst`` or a seed of the protocol."""
    episodes = report["episodes"]
    picked = []
    for choice in choices:
        if choice == "best":
            picked.append(("best", max(episodes, key=lambda e: e["reward"])["seed"]))
        elif choice == "worst":
            picked.append(("worst", min(episodes, key=lambda e: e["reward"])["seed"]))
        elif str(choice).lstrip("-").isdigit() and int(choice) in {e["seed"] for e in episodes}:
            picked.append(("seed", int(choice)))
        else:
            raise ValueError(
                f"video.episodes: {choice!r} is neither best, worst nor a seed of protocol {report['protocol']['name']}"
            )
    return list(dict.fromkeys(picked))


def write_videos(out_dir: Path, driver: DriverSpec, report: dict, video_cfg: dict) -> list[Path]:
    """Re-drive the chosen episodes with pixels kept and write them with an action overlay."""
    from carbc.reports.video import (
        record_episode,  # imageio only when videos are asked for
    )

    paths = []
    for label, seed in _video_seeds(report, video_cfg["episodes"]):
        path = Path(out_dir) / "videos" / f"{report['protocol']['name']}_{label}_{seed}.{video_cfg['format']}"
        reward = record_episode(
            driver,
            seed,
            report["protocol"]["max_steps"],
            path,
            fps=int(video_cfg["fps"]),
            scale=int(video_cfg["scale"]),
            expert_overlay=bool(video_cfg["expert_overlay"]),
        )
        scored = next(e["reward"] for e in report["episodes"] if e["seed"] == seed)
        if abs(reward - scored) > 1e-3:
            print(
                f"warning: the video of seed {seed} scored {reward:.2f}, the evaluation {scored:.2f}", file=sys.stderr
            )
        paths.append(path)
    return paths


def write_plots(out_dir: Path, reports: list[dict], traces: list[dict], codec) -> list[Path]:
    """Learning curves (runs), per-seed bars, and action plots from the first protocol's traces."""
    from carbc.reports import plots

    out_dir = Path(out_dir)
    paths = []
    if (out_dir / "metrics" / "scalars").is_dir():
        paths.append(plots.learning_curves(out_dir, out_dir / "plots" / "learning_curves.png"))
    for report in reports:
        paths.append(plots.score_bars(report, out_dir / "plots" / f"scores_{report['protocol']['name']}.png"))
    labelled = [t for t in traces if t and "expert_action" in t]
    if labelled:
        name = reports[0]["protocol"]["name"]
        policy_actions = np.concatenate([t["action"] for t in labelled])
        expert_actions = np.concatenate([t["expert_action"] for t in labelled])
        paths.append(plots.action_histograms(policy_actions, expert_actions, out_dir / "plots" / f"actions_{name}.png"))
        if codec is not None and codec.kind == "classification":
            chosen = np.concatenate([t["scores"].argmax(-1) for t in labelled])
            demanded = codec.targets(torch.from_numpy(expert_actions)).numpy()
            paths.append(
                plots.confusion_matrix(
                    demanded,
                    chosen,
                    codec.names,
                    out_dir / "plots" / f"confusion_{name}.png",
                    title=f"classes on {name} states: expert (rows) vs policy",
                )
            )
    return paths


def _driver(cfg: DictConfig) -> tuple[DriverSpec, Path, object]:
    """(driver, output directory, codec or None) from the (checked) command line."""
    expert_cfg = OmegaConf.to_container(cfg.expert, resolve=True)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    if cfg.policy == "expert":
        return ExpertSpec(env_cfg, expert_cfg), Path(HydraConfig.get().runtime.output_dir), None
    codec = load_policy(str(cfg.run_dir))[0].codec  # fails here, with one sentence, not in a worker
    return RunSpec(str(cfg.run_dir), expert_cfg), Path(cfg.run_dir), codec


def run(cfg: DictConfig) -> list[dict]:
    """Evaluate on ``protocol`` (and ``benchmark``); write reports, plots and videos."""
    validate_command("evaluate", cfg)  # every group (policy, protocols' names, video, ...) before any episode
    driver, out_dir, codec = _driver(cfg)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    protocols = [OmegaConf.to_container(p, resolve=True) for p in (cfg.protocol, cfg.get("benchmark")) if p]
    _video_seeds(
        {"protocol": protocols[0], "episodes": [{"seed": s, "reward": 0} for s in protocol_seeds(protocols[0])]},
        cfg.video.episodes or [],
    )  # a bad video choice fails before any episode runs or report is written
    workers = worker_count(cfg.workers)
    reports, traces = [], []
    for k, protocol in enumerate(protocols):
        reference = None
        if cfg.compare_expert and driver.kind == "run":
            reference = expert_reference(protocol, env_cfg, driver.expert, workers, Path(cfg.paths.expert_cache))
        keep = ("action", "scores", "expert_action") if k == 0 and driver.kind == "run" and cfg.plots else ()
        if driver.kind == "run" and not keep:  # a score alone: the cache has it when this checkpoint drove these seeds
            report, cached = cached_evaluation(driver, protocol, workers, Path(cfg.paths.score_cache), reference)
            episodes = []  # no traces: none are asked for
            if cached:
                print(f"{protocol['name']}: the run's scores from the cache (the same checkpoint, torch and CPU)")
        else:
            report, episodes = evaluate_protocol(driver, protocol, workers, reference, keep=keep)
            if driver.kind == "run":
                remember_evaluation(driver, protocol, report, Path(cfg.paths.score_cache))
        if driver.kind == "expert" and cfg.compare_expert:  # the expert is its own reference
            report["expert"], report["ratio"] = {"summary": report["summary"]}, 1.0
        if k == 0:
            scores = [EpisodeScore(**e) for e in report["episodes"]]
            print_scores(
                scores, f"{protocol['name']}, {len(scores)} seeds, {protocol['max_steps']} steps, policy={driver.kind}"
            )
            traces = [e.trace for e in episodes]
        print_summary(report)
        for path in write_report(out_dir, report):
            print(f"wrote {path}")
        reports.append(report)
    if cfg.plots:
        for path in write_plots(out_dir, reports, traces, codec):
            print(f"wrote {path}")
    if cfg.video.episodes:
        for path in write_videos(out_dir, driver, reports[0], OmegaConf.to_container(cfg.video, resolve=True)):
            print(f"wrote {path}")
    return reports


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> float:
    with user_errors(CheckpointError, EvaluationError, ValueError):
        reports = run(cfg)
    return reports[0]["summary"]["mean"]


if __name__ == "__main__":
    main()
