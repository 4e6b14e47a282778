"""Row ``collector``: ``improve=ppo``'s TorchRL collection against plain gymnasium processes on the same cores.

carbc's PPO collector as ``make improve improve=ppo`` builds it
(:func:`carbc.improvement.ppo.make_collector`: TorchRL's ``MultiSyncCollector`` over one
env process per core, each with the run's env pipeline and its Gaussian policy, which
samples an action at every step; each process steps ``improve.envs_per_worker`` envs
together, one policy call for all), env steps per second, over plain gymnasium
``CarRacing-v3`` in as many persistent processes stepping a fixed action. Both sides are
measured after their start-up, in alternating blocks of about the same number of steps.
Bound: ratio >= 0.90.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

from carbc.bench.core import BENCH_SEEDS_START, Row, Sizes, Stopwatch
from carbc.bench.env import RawCarRacing
from carbc.config import compose_config
from carbc.config.schema import validate_group
from carbc.improvement.ppo import make_collector, make_ppo
from carbc.learning.policy import load_policy
from carbc.sim.workers import available_cores

__all__ = ["bench_collector"]

_ENV: RawCarRacing | None = None  # a plain process's env, kept from block to block


def _start_plain(env_id: str, seeds) -> None:
    global _ENV
    _ENV = RawCarRacing(env_id)
    _ENV.reset(seeds.get())


def _plain_block(steps: int) -> int:
    return _ENV.steps(steps)


def bench_collector(run_dir: Path, env_cfg: dict, sizes: Sizes, cores: int | None = None) -> Row:
    """Row ``collector``: PPO's collector over ``cores`` processes ÷ plain gymnasium in ``cores`` processes."""
    cores = cores or available_cores()
    policy, cfg = load_policy(run_dir)
    improve = compose_config("improve", ["improve=ppo"]).improve
    envs = int(improve.envs_per_worker)
    per_worker = envs * -(-max(2, sizes.episode_steps) // envs)  # steps of each process's block: whole vector steps
    improve.frames_per_batch = improve.frames_per_round = per_worker * cores  # one batch a block, one round
    improve.minibatch = cores
    improve = validate_group("improve", improve)
    parts = make_ppo(policy, cfg, improve)
    collector = make_collector(parts, env_cfg, improve, cores, total_frames=-1)
    context = multiprocessing.get_context("forkserver")
    seeds = context.Manager().Queue()
    for i in range(cores):
        seeds.put(BENCH_SEEDS_START + i)
    pool = context.Pool(cores, initializer=_start_plain, initargs=(env_cfg["id"], seeds))
    try:
        batches = iter(collector)
        next(batches)  # the workers' start-up
        pool.map(_plain_block, [1] * cores)  # likewise
        watch = Stopwatch()
        for turn in range(sizes.rounds):
            watch.alternate(
                {
                    "collector": lambda: next(batches).numel(),
                    "plain": lambda: sum(pool.map(_plain_block, [per_worker] * cores)),
                },
                turn,
            )
    finally:
        collector.shutdown()
        pool.close()
        pool.join()
    return Row(
        "collector",
        f"improve=ppo's MultiSyncCollector, {cores} env processes",
        watch.rate("collector"),
        f"plain gymnasium, {cores} processes",
        watch.rate("plain"),
        "steps/s",
        0.9,
    )
