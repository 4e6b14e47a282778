"""``make bench`` / ``python -m carbc.bench``: throughput ratios measured side by side in one run.

These machines are noisy (2 cores shared with other jobs), so no absolute time is a
target: every figure is the ratio of two measurements taken in the same run, in
alternating short blocks, so that the machine's noise falls on both sides alike.
One table, also written as JSON (``--out``, default ``experiments/bench/bench.json``).
The rows, one module each (its docstring says what it measures against what):

==========================  ===================================================  =======  =================
rows                        ratio                                                bound    module
==========================  ===================================================  =======  =================
``env``, ``gymenv``         ``make_env`` / bare ``GymEnv`` ÷ plain gymnasium     >= 0.90  :mod:`.env`
``collect``                 expert collection ÷ the expert on plain gymnasium    (info)   :mod:`.collect`
``training``                real training path ÷ plain PyTorch loop              >= 0.85  :mod:`.training`
``image_cache``             real path ÷ itself with ``data.image_cache=true``    >= 0.85  :mod:`.training`
``memory``                  peak-memory growth per frame ÷ one RGB frame         <= 1.2   :mod:`.memory`
``memory_cache``            the same with ``data.image_cache=true``              (info)   :mod:`.memory`
``storage``                 bytes on disk per stored step ÷ one RGB frame        <= 1.1   :mod:`.storage`
``inference``, ``network``  ``Driver.act`` / forward alone ÷ one gymnasium step  <= 0.10  :mod:`.inference`
``collector``               PPO's TorchRL collector ÷ plain gymnasium processes  >= 0.90  :mod:`.collector`
``scaling_<w>``             evaluation speed-up on w workers ÷ plain processes'  >= 0.90  :mod:`.scaling`
==========================  ===================================================  =======  =================

For ``memory``, ``storage``, ``inference`` and ``network`` the ratio is a cost: lower
is better. :mod:`.core` holds what the rows share (:class:`Sizes`, :class:`Row`,
:class:`Stopwatch`, the table), :mod:`.run` the orchestration and the command line.
Everything runs with one config: the default ``make train`` pipeline
(``conf/train.yaml``), plus any overrides given (``python -m carbc.bench
env.frame_stack=4`` measures a 4-frame policy); the untrained policies' speed does
not depend on their weights. Seeds are ``seeds.bench.first + i`` (conf/seeds.yaml: 400000+i).
"""

from carbc.bench.collect import bench_collect
from carbc.bench.collector import bench_collector
from carbc.bench.core import BENCH_OVERRIDES, BENCH_SEEDS_START, DEFAULT, QUICK, Row, Sizes, Stopwatch, format_table
from carbc.bench.env import bench_env
from carbc.bench.inference import bench_inference
from carbc.bench.memory import bench_memory
from carbc.bench.run import ROW_ORDER, main, run_bench
from carbc.bench.scaling import bench_scaling
from carbc.bench.storage import bench_storage
from carbc.bench.training import bench_training

__all__ = [
    "BENCH_OVERRIDES",
    "BENCH_SEEDS_START",
    "DEFAULT",
    "QUICK",
    "ROW_ORDER",
    "Row",
    "Sizes",
    "Stopwatch",
    "bench_collect",
    "bench_collector",
    "bench_env",
    "bench_inference",
    "bench_memory",
    "bench_scaling",
    "bench_storage",
    "bench_training",
    "format_table",
    "main",
    "run_bench",
]
