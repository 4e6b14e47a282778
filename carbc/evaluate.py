"""``python -m carbc.evaluate``: score a driver the way the course leaderboard does.

An episode with seed ``s`` is ``env.reset(seed=s)``; it runs for the protocol's
``max_steps`` or until it terminates (lap finished, or off the playfield with -100)
and scores the sum of its rewards. The protocol's score is the mean over its seeds.
Output follows the course: ``episode k  reward r`` per seed, then the total.

Drivers: ``policy=expert`` (the scripted expert, ``conf/expert/``) or ``policy=run
run_dir=<dir>`` (a trained policy, rebuilt from its run directory alone). Results
go to ``eval/<protocol>.json`` in the run directory (or this command's own Hydra
directory for the expert).
"""

from __future__ import annotations

import functools
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from carbc.envs import make_env
from carbc.expert import expert_rollout
from carbc.policy import CheckpointError, load_policy
from carbc.rollouts import map_episodes

__all__ = ["EpisodeScore", "protocol_seeds", "score_episode", "score", "print_scores", "main"]


@dataclass
class EpisodeScore:
    """One scored episode."""

    seed: int
    reward: float
    steps: int
    terminated: bool


def protocol_seeds(protocol) -> list[int]:
    """The protocol's seeds: an explicit ``seeds`` list, or ``first_seed`` + ``count``."""
    if protocol.get("seeds") is not None:
        return [int(s) for s in protocol["seeds"]]
    return [int(protocol["first_seed"]) + i for i in range(int(protocol["count"]))]


@functools.lru_cache(maxsize=4)
def _run_policy(run_dir: str):
    """A run's actor and env config, loaded once per worker process."""
    policy, cfg = load_policy(run_dir)
    return policy.actor, cfg["env"]


def _rollout(driver: dict, seed: int, max_steps: int):
    if driver["kind"] == "expert":
        return expert_rollout(driver["env"], driver["expert"], seed, max_steps)
    actor, env_cfg = _run_policy(driver["run_dir"])
    env = make_env(env_cfg)
    try:
        with torch.no_grad():
            return env.rollout(max_steps, actor, auto_reset=False, tensordict=env.reset(seed=seed),
                               break_when_any_done=True)
    finally:
        env.close()


def score_episode(job: tuple[dict, int, int]) -> EpisodeScore:
    """Score one episode: ``job = (driver, seed, max_steps)``.

    ``driver`` is ``{"kind": "expert", "env": ..., "expert": ...}`` or
    ``{"kind": "run", "run_dir": ...}``.
    """
    driver, seed, max_steps = job
    rollout = _rollout(driver, seed, max_steps)
    return EpisodeScore(seed=seed, reward=float(rollout["next", "reward"].sum()), steps=rollout.shape[0],
                        terminated=bool(rollout["next", "terminated"][-1]))


def score(driver: dict, seeds: list[int], max_steps: int, workers: int, desc: str = "episodes") -> list[EpisodeScore]:
    """Score ``driver`` on ``seeds`` (results in seed order, whatever ``workers`` is)."""
    jobs = [(driver, seed, max_steps) for seed in seeds]
    return map_episodes(score_episode, jobs, workers=workers, desc=desc, steps_of=lambda s: s.steps)


def print_scores(scores: list[EpisodeScore], label: str) -> float:
    """Print the course's output form and return the mean."""
    for k, s in enumerate(scores):
        print(f"episode {k}  reward {s.reward:.2f}")
    total = sum(s.reward for s in scores) / len(scores)
    print(f"total score ({label}): {total:.2f}")
    return total


def write_report(out_dir: Path, protocol: dict, policy: str, scores: list[EpisodeScore]) -> Path:
    """``<out_dir>/eval/<protocol>.json`` with the per-seed scores."""
    out = Path(out_dir) / "eval" / f"{protocol['name']}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    mean = sum(s.reward for s in scores) / len(scores)
    out.write_text(json.dumps({"protocol": protocol, "policy": policy, "mean": mean,
                               "episodes": [asdict(s) for s in scores]}, indent=2) + "\n")
    return out


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    if cfg.policy == "expert":
        driver = {"kind": "expert", "env": OmegaConf.to_container(cfg.env, resolve=True),
                  "expert": OmegaConf.to_container(cfg.expert, resolve=True)}
        out_dir = Path(HydraConfig.get().runtime.output_dir)
    elif cfg.policy == "run":
        if not cfg.run_dir:
            print("error: policy=run needs run_dir=<training run directory>", file=sys.stderr)
            sys.exit(2)
        try:
            _run_policy(str(cfg.run_dir))  # fail here, with one sentence, not in a worker
        except CheckpointError as error:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)
        driver = {"kind": "run", "run_dir": str(cfg.run_dir)}
        out_dir = Path(cfg.run_dir)
    else:
        print(f"error: policy={cfg.policy!r} is not one of expert, run", file=sys.stderr)
        sys.exit(2)
    protocol = OmegaConf.to_container(cfg.protocol, resolve=True)
    scores = score(driver, protocol_seeds(protocol), int(protocol["max_steps"]), int(cfg.workers),
                   desc=f"{cfg.policy} episodes")
    print_scores(scores, f"{protocol['name']}, {len(scores)} seeds, {protocol['max_steps']} steps, policy={cfg.policy}")
    print(f"wrote {write_report(out_dir, protocol, cfg.policy, scores)}")


if __name__ == "__main__":
    main()
