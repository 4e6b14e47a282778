"""Whole episodes spread over worker processes.

Collection and evaluation work in whole episodes, each named by its seed. Running
one episode per task in a pool of processes scales with cores, where TorchRL's
``ParallelEnv`` synchronises every step (``experiments/LOG.md`` compares them).
Results come back in job order, so they do not depend on the number of workers.

Workers are forked from a ``forkserver`` that has imported the work function's module
once (with it torch, TorchRL, gymnasium: seconds per process with ``spawn``); forking
from it is safe with torch's thread pools, unlike forking the main process.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import torch
from tqdm.auto import tqdm

from carbc.config.schema import workers_setting

__all__ = ["available_cores", "map_episodes", "worker_count"]

Job = TypeVar("Job")
Result = TypeVar("Result")


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a cgroup CPU quota (containers)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:  # cgroup v2: "<quota> <period>" or "max <period>"
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, cores)


def worker_count(workers) -> int:
    """``workers`` as a process count: ``auto`` is :func:`available_cores`; else a whole number >= 1.

    Raises ``ConfigError`` (a ``ValueError``: one sentence naming ``workers``) for anything else.
    """
    workers = workers_setting(workers)  # carbc.config.schema: the one check of the setting
    return available_cores() if workers == "auto" else workers


def _init_worker() -> None:
    torch.set_num_threads(1)  # one episode per core: no oversubscription


def map_episodes(
    work: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int | str = 2,
    desc: str = "episodes",
    steps_of: Callable[[Result], int] | None = None,
    preload: Sequence[str] = (),
) -> list[Result]:
    """``[work(job) for job in jobs]`` over ``workers`` processes, with a progress bar.

    Args:
        work: a module-level function (workers fork from a ``forkserver`` that imported its module).
        jobs: picklable job descriptions, e.g. (config, seed) tuples.
        workers: processes (:func:`worker_count`: ``auto`` or a number); 1 runs in this
            process (no start-up cost).
        desc: progress-bar label.
        steps_of: optional ``result -> env steps``, to show steps/s on the bar.
        preload: more modules the jobs need, imported once in the forkserver (e.g. the
            module of a driver the jobs carry, which unpickling would import in every worker).
    """
    workers = worker_count(workers)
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
            context.set_forkserver_preload([work.__module__, *preload])  # the imports, once for every worker
            with context.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
                for index, result in pool.imap_unordered(_indexed, [(work, i, job) for i, job in enumerate(jobs)]):
                    record(index, result)
    return results


def _indexed(task: tuple[Callable, int, object]) -> tuple[int, object]:
    work, index, job = task
    return index, work(job)
