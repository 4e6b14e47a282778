"""Row ``collect``: expert collection steps per second against the expert on plain gymnasium.

carbc's expert collection (env pipeline + expert transform + store layout, one
process, :func:`carbc.demos.collection.collect_expert`) over the same scripted
expert driving plain gymnasium; alternating by episode, same seeds. Reported
only (no bound). Its episodes feed the ``storage``, ``training`` and ``memory`` rows.
"""

from __future__ import annotations

import gymnasium as gym
import torch

from carbc.bench.core import BENCH_SEEDS_START, Row, Sizes, Stopwatch
from carbc.demos.collection import collect_expert
from carbc.sim.expert import ScriptedExpert

__all__ = ["bench_collect", "raw_gymnasium_steps"]


def raw_gymnasium_steps(expert_cfg: dict, seeds: list[int], max_steps: int, env_id: str = "CarRacing-v3") -> int:
    """Drive plain gymnasium with the expert (no TorchRL); returns the steps taken."""
    env = gym.make(env_id)
    steps = 0
    for seed in seeds:
        env.reset(seed=seed)
        expert = ScriptedExpert(expert_cfg)
        for _ in range(max_steps):
            _, _, terminated, truncated, _ = env.step(expert.act(env.unwrapped))
            steps += 1
            if terminated or truncated:
                break
    env.close()
    return steps


def bench_collect(env_cfg: dict, expert_cfg: dict, sizes: Sizes) -> tuple[Row, list]:
    """Row ``collect``: carbc's expert collection (env pipeline + expert transform + store layout) in
    this process, over the expert on plain gymnasium; alternating by episode, same seeds.

    Also returns the collected episodes (for the ``storage`` and ``training`` rows).
    """
    watch, episodes = Stopwatch(), []

    def collect(seed: int) -> int:
        frames = collect_expert(env_cfg, expert_cfg, [seed], sizes.episode_steps, workers=1)[0]
        frames["episode"] = torch.full_like(frames["episode"], len(episodes))
        episodes.append(frames)
        return len(frames)

    for i in range(sizes.rounds):
        seed = BENCH_SEEDS_START + i
        watch.alternate(
            {
                "raw": lambda seed=seed: raw_gymnasium_steps(expert_cfg, [seed], sizes.episode_steps, env_cfg["id"]),
                "carbc": lambda seed=seed: collect(seed),
            },
            i,
        )
    row = Row(
        "collect",
        "carbc expert collection, 1 process",
        watch.rate("carbc"),
        "expert on plain gymnasium",
        watch.rate("raw"),
        "steps/s",
        None,
    )
    return row, episodes
