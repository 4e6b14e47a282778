"""Rows ``scaling_<w>``: evaluation's speed-up on ``w`` workers against plain gymnasium's.

For w = 2 .. the cores available: carbc's evaluation steps/s on ``w`` workers
over its steps/s on 1 (:func:`carbc.evaluation.episodes.score`, worker
start-up included), over plain gymnasium's speed-up, the same episodes spread over ``w``
fresh processes over 1. Bound: ratio >= 0.90.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

from carbc.bench.core import BENCH_SEEDS_START, Row, Sizes, Stopwatch
from carbc.bench.env import RawCarRacing
from carbc.evaluation.episodes import score
from carbc.learning.policy import RunSpec
from carbc.sim.workers import available_cores

__all__ = ["bench_scaling"]


def _plain_episode(job: tuple[str, int, int]) -> int:
    """One plain gymnasium episode (``job = (env id, seed, steps)``) with the fixed action; its step count."""
    env_id, seed, steps = job
    env = RawCarRacing(env_id)
    env.reset(seed)
    env.steps(steps)
    env.env.close()
    return steps


def _plain_processes(env_id: str, seeds: list[int], steps: int, workers: int) -> int:
    """Plain gymnasium episodes spread over a fresh pool of ``workers`` processes (the scaling baseline)."""
    jobs = [(env_id, seed, steps) for seed in seeds]
    if workers == 1:
        return sum(map(_plain_episode, jobs))
    pool = multiprocessing.get_context("forkserver").Pool(workers)
    try:
        return sum(pool.imap_unordered(_plain_episode, jobs))
    finally:
        pool.close()  # a clean exit, not the context manager's terminate()
        pool.join()


def bench_scaling(run_dir: Path, env_id: str, sizes: Sizes, cores: int | None = None) -> list[Row]:
    """Rows ``scaling_<w>`` for 2 .. ``cores`` workers: carbc's evaluation speed-up over 1 worker
    (:func:`carbc.evaluation.episodes.score`, worker start-up included) over plain gymnasium's, the
    same episodes spread over as many plain processes. Each worker count gets
    ``evaluate_episodes / 2`` episodes per worker; the two sides alternate.
    """
    cores = cores or available_cores()
    driver = RunSpec(str(run_dir))
    per_worker = max(1, sizes.evaluate_episodes // 2)
    score(driver, [BENCH_SEEDS_START, BENCH_SEEDS_START + 1], 1, workers=2)  # start the forkserver once
    watch = Stopwatch()

    def seeds(workers: int) -> list[int]:
        return [BENCH_SEEDS_START + i for i in range(per_worker * workers)]

    def carbc_steps(workers: int) -> int:
        return sum(s.steps for s in score(driver, seeds(workers), sizes.episode_steps, workers))

    for turn in range(sizes.evaluate_rounds):
        contenders = {}
        for w in range(1, cores + 1):
            contenders[f"carbc {w}"] = lambda w=w: carbc_steps(w)
            contenders[f"plain {w}"] = lambda w=w: _plain_processes(env_id, seeds(w), sizes.episode_steps, w)
        watch.alternate(contenders, turn)
    rate = watch.rate
    return [
        Row(
            f"scaling_{w}",
            f"carbc evaluation steps/s, {w} workers ÷ 1 ({rate(f'carbc {w}'):.0f} ÷ {rate('carbc 1'):.0f})",
            rate(f"carbc {w}") / rate("carbc 1"),
            f"plain gymnasium, {w} processes ÷ 1 ({rate(f'plain {w}'):.0f} ÷ {rate('plain 1'):.0f})",
            rate(f"plain {w}") / rate("plain 1"),
            "x 1 worker",
            0.9,
        )
        for w in range(2, cores + 1)
    ]
