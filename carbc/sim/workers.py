"""Whole episodes spread over worker processes.

Collection and evaluation work in whole episodes, each named by its seed. Running
one episode per task in a pool of processes scales with cores, where TorchRL's
``ParallelEnv`` synchronises every step (``experiments/README.md`` compares them).
Results come back in job order, so they do not depend on the number of workers.

Workers are forked from a ``forkserver`` that has imported the work function's module
once (with it torch, TorchRL, gymnasium: seconds per process with ``spawn``); forking
from it is safe with torch's thread pools, unlike forking the main process.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import TypeVar

import torch
from tqdm.auto import tqdm

__all__ = ["map_episodes"]

Job = TypeVar("Job")
Result = TypeVar("Result")


_PRELOAD = ["carbc.reports.scoring", "carbc.collect"]


def _init_worker() -> None:
    torch.set_num_threads(1)  # one episode per core: no oversubscription


def map_episodes(
    work: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int = 2,
    desc: str = "episodes",
    steps_of: Callable[[Result], int] | None = None,
) -> list[Result]:
    """``[work(job) for job in jobs]`` over ``workers`` processes, with a progress bar.

    Args:
        work: a module-level function (it is sent to ``spawn``-ed processes).
        jobs: picklable job descriptions, e.g. (config, seed) tuples.
        workers: processes; 1 runs in this process (no start-up cost).
        desc: progress-bar label.
        steps_of: optional ``result -> env steps``, to show steps/s on the bar.
    """
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    results: list = [None] * len(jobs)
    steps = 0
    with tqdm(total=len(jobs), desc=desc, unit="ep", dynamic_ncols=True) as bar:

        def record(index: int, result) -> None:
            nonlocal steps
            results[index] = result
            if steps_of is not None:
                steps += steps_of(result)
                bar.set_postfix(steps=steps, steps_per_s=f"{steps / max(bar.format_dict['elapsed'], 1e-9):.0f}")
            bar.update()

        if workers == 1 or len(jobs) <= 1:
            threads = torch.get_num_threads()
            torch.set_num_threads(1)  # as in a worker: batch-1 inference is fastest on one thread
            try:
                for index, job in enumerate(jobs):
                    record(index, work(job))
            finally:
                torch.set_num_threads(threads)
        else:
            context = mp.get_context("forkserver")
            context.set_forkserver_preload([work.__module__])  # the work's imports, once for every worker
            with context.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
                for index, result in pool.imap_unordered(_indexed, [(work, i, job) for i, job in enumerate(jobs)]):
                    record(index, result)
    return results


def _indexed(task: tuple[Callable, int, object]) -> tuple[int, object]:
    work, index, job = task
    return index, work(job)
