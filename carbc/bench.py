"""``make bench`` / ``python -m carbc.bench``: throughput measured side by side in one run.

These machines are noisy, so every figure is printed next to a baseline measured
in the same run, and the ratios are what to compare across machines.

Sections:

* ``collect``: the scripted expert driving plain gymnasium in this process (the
  baseline), then carbc's collection (TorchRL env pipeline + expert transform +
  store layout) on 1 and on 2 worker processes, over the same seeds and steps.
  Worker start-up is included: it is what a user waits for.
* ``evaluate``: a policy (the default network and head, untrained: its speed does
  not depend on its weights) scored by :func:`carbc.scoring.score` on the same
  seeds with 1 and with 2 worker processes; the ratio is the parallel speed-up.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import gymnasium as gym
from omegaconf import OmegaConf

from carbc.collect import collect_expert
from carbc.config import compose_config, group_dict
from carbc.expert import ScriptedExpert
from carbc.policy import CHECKPOINT, build_policy, save_checkpoint
from carbc.scoring import score

__all__ = ["raw_gymnasium_steps", "bench_collect", "bench_evaluate", "main"]

BENCH_SEEDS_START = 400000  # disjoint from course, demo, validation and check seeds


def raw_gymnasium_steps(expert_cfg: dict, seeds: list[int], max_steps: int) -> int:
    """Drive plain gymnasium with the expert (no TorchRL); returns the steps taken."""
    env = gym.make("CarRacing-v3")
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


def _timed(fn, *args):
    start = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - start


def bench_collect(episodes: int, max_steps: int, env_cfg: dict, expert_cfg: dict) -> list[tuple[str, int, float]]:
    """Rows ``(name, steps, seconds)``: raw gymnasium, then carbc collection on 1 and 2 workers."""
    seeds = [BENCH_SEEDS_START + i for i in range(episodes)]
    rows = []
    steps, seconds = _timed(raw_gymnasium_steps, expert_cfg, seeds, max_steps)
    rows.append(("raw gymnasium + expert, 1 process", steps, seconds))
    for workers in (1, 2):
        frames, seconds = _timed(collect_expert, env_cfg, expert_cfg, seeds, max_steps, workers)
        rows.append((f"carbc collect, {workers} worker{'s' if workers > 1 else ''}", sum(map(len, frames)), seconds))
    return rows


def bench_evaluate(episodes: int, max_steps: int) -> list[tuple[str, int, float]]:
    """Rows ``(name, steps, seconds)``: an untrained default policy scored on 1, then 2 workers."""
    cfg = compose_config("train", ["paths.root_dir=."])
    policy = build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)
    seeds = [BENCH_SEEDS_START + i for i in range(episodes)]
    rows = []
    with tempfile.TemporaryDirectory(prefix="carbc-bench-") as run_dir:
        save_checkpoint(Path(run_dir) / CHECKPOINT, {"network": policy.network.state_dict(),
                                                     "config": OmegaConf.to_container(cfg, resolve=True)})
        driver = {"kind": "run", "run_dir": run_dir}
        for workers in (1, 2):
            scores, seconds = _timed(score, driver, seeds, max_steps, workers)
            rows.append((f"carbc evaluate, {workers} worker{'s' if workers > 1 else ''}",
                         sum(s.steps for s in scores), seconds))
    return rows


def _print_table(rows: list[tuple[str, int, float]], baseline: str = "x raw") -> None:
    base = rows[0][1] / rows[0][2]
    print(f"{'':38s} {'steps':>7s} {'s':>7s} {'steps/s':>8s} {baseline:>6s}")
    for name, steps, seconds in rows:
        rate = steps / seconds
        print(f"{name:38s} {steps:7d} {seconds:7.1f} {rate:8.1f} {rate / base:6.2f}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=6, help="episodes per measurement (default 6)")
    parser.add_argument("--max-steps", type=int, default=500, help="steps per episode at most (default 500)")
    args = parser.parse_args(argv)
    cfg = compose_config("collect")
    print(f"== collect: {args.episodes} expert episodes x <= {args.max_steps} steps ==")
    _print_table(bench_collect(args.episodes, args.max_steps, group_dict(cfg, "env"), group_dict(cfg, "expert")))
    print(f"== evaluate: {args.episodes} policy episodes x <= {args.max_steps} steps ==")
    _print_table(bench_evaluate(args.episodes, args.max_steps), baseline="x 1 wk")


if __name__ == "__main__":
    main()
