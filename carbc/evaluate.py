"""``python -m carbc.evaluate``: score a driver the way the course leaderboard does.

An episode with seed ``s`` is ``env.reset(seed=s)``; it runs for the protocol's
``max_steps`` or until it terminates (lap finished, or off the playfield with -100)
and scores the sum of its rewards. The protocol's score is the mean over its seeds.
Output follows the course: ``episode k  reward r`` per seed, then the total.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from carbc.expert import expert_rollout
from carbc.rollouts import map_episodes

__all__ = ["EpisodeScore", "protocol_seeds", "score_expert_episode", "score_expert", "main"]

POLICIES = ("expert",)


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


def score_expert_episode(job: tuple[dict, dict, int, int]) -> EpisodeScore:
    """Drive one episode with the scripted expert: ``job = (env_cfg, expert_cfg, seed, max_steps)``."""
    env_cfg, expert_cfg, seed, max_steps = job
    rollout = expert_rollout(env_cfg, expert_cfg, seed, max_steps)
    return EpisodeScore(
        seed=seed,
        reward=float(rollout["next", "reward"].sum()),
        steps=rollout.shape[0],
        terminated=bool(rollout["next", "terminated"][-1]),
    )


def score_expert(env_cfg: dict, expert_cfg: dict, seeds: list[int], max_steps: int, workers: int) -> list[EpisodeScore]:
    """Score the scripted expert on ``seeds`` (results in seed order)."""
    jobs = [(env_cfg, expert_cfg, seed, max_steps) for seed in seeds]
    return map_episodes(score_expert_episode, jobs, workers=workers, desc="expert episodes", steps_of=lambda s: s.steps)


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    if cfg.policy not in POLICIES:
        print(f"error: policy={cfg.policy!r} is not one of {POLICIES}", file=sys.stderr)
        sys.exit(2)
    seeds = protocol_seeds(cfg.protocol)
    scores = score_expert(
        OmegaConf.to_container(cfg.env, resolve=True),
        OmegaConf.to_container(cfg.expert, resolve=True),
        seeds,
        int(cfg.protocol.max_steps),
        int(cfg.workers),
    )
    for k, score in enumerate(scores):
        print(f"episode {k}  reward {score.reward:.2f}")
    total = sum(s.reward for s in scores) / len(scores)
    print(f"total score ({cfg.protocol.name}, {len(scores)} seeds, {cfg.protocol.max_steps} steps, "
          f"policy={cfg.policy}): {total:.2f}")
    out = Path(HydraConfig.get().runtime.output_dir) / "eval" / f"{cfg.protocol.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"protocol": OmegaConf.to_container(cfg.protocol, resolve=True), "policy": cfg.policy,
                               "mean": total, "episodes": [asdict(s) for s in scores]}, indent=2) + "\n")


if __name__ == "__main__":
    main()
