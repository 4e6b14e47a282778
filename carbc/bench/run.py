"""``make bench`` / ``python -m carbc.bench``: throughput ratios measured side by side in one run.

:func:`run_bench` measures every row (one module each, :data:`ROW_ORDER`, then the
``scaling_<w>`` rows) on one config; :func:`main` is the command line: it prints
the table and writes it, with the settings used, as JSON (``--out``).
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

from omegaconf import OmegaConf

from carbc.bench.collect import bench_collect
from carbc.bench.collector import bench_collector
from carbc.bench.core import BENCH_OVERRIDES, DEFAULT, QUICK, Row, Sizes, format_table
from carbc.bench.env import bench_env
from carbc.bench.inference import bench_inference, untrained_run
from carbc.bench.memory import bench_memory
from carbc.bench.scaling import bench_scaling
from carbc.bench.storage import bench_storage
from carbc.bench.training import bench_training
from carbc.config import compose_config, group_dict
from carbc.demos.store import DemoStore, package_versions
from carbc.files import write_json
from carbc.learning.trainer import machine_state

__all__ = ["ROW_ORDER", "main", "run_bench"]

ROW_ORDER = (
    "env",
    "gymenv",
    "collect",
    "training",
    "image_cache",
    "memory",
    "memory_cache",
    "storage",
    "inference",
    "network",
    "collector",
)


def run_bench(sizes: Sizes = DEFAULT, overrides=()) -> tuple[list[Row], dict]:
    """Measure every row (in :data:`ROW_ORDER`); returns the rows and the settings used."""
    cfg = compose_config("train", [*BENCH_OVERRIDES, *overrides])
    env_cfg, expert_cfg = group_dict(cfg, "env"), group_dict(cfg, "expert")
    rows = {}
    with tempfile.TemporaryDirectory(prefix="carbc-bench-") as tmp:
        tmp = Path(tmp)
        rows["env"], rows["gymenv"] = bench_env(env_cfg, sizes)
        rows["collect"], episodes = bench_collect(env_cfg, expert_cfg, sizes)
        store = DemoStore.write(tmp / "store", episodes, info={"source": "bench"})
        rows["storage"] = bench_storage(store)
        rows["training"], rows["image_cache"] = bench_training(cfg, store.frames, sizes)
        rows["memory"], rows["memory_cache"], peaks = bench_memory(tmp, episodes, [*BENCH_OVERRIDES, *overrides], sizes)
        run_dir = untrained_run(tmp, cfg)
        rows["inference"], rows["network"] = bench_inference(run_dir, env_cfg, sizes)
        rows["collector"] = bench_collector(run_dir, env_cfg, sizes)
        scaling = bench_scaling(run_dir, env_cfg["id"], sizes)
    settings = {
        "sizes": asdict(sizes),
        "overrides": [*BENCH_OVERRIDES, *overrides],
        "env": env_cfg,
        "network": OmegaConf.to_container(cfg.network),
        "head": cfg.head._target_,
        "augmentation": OmegaConf.to_container(cfg.augmentation, resolve=True),
        "batch_size": int(cfg.train.batch_size),
        "train_threads": int(cfg.train.threads),
        "memory_peaks": peaks,
        "machine": {**machine_state(), "platform": platform.platform(), "python": sys.version.split()[0]},
        "versions": package_versions(),
    }
    return [*(rows[name] for name in ROW_ORDER), *scaling], settings


def main(argv=None) -> list[Row]:
    parser = argparse.ArgumentParser(prog="python -m carbc.bench", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few steps per row (a smoke test, ratios are noisy)")
    parser.add_argument("--rounds", type=int, help="alternations per row (default 3)")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("experiments/bench/bench.json"),
        help="JSON output (default experiments/bench/bench.json)",
    )
    parser.add_argument("overrides", nargs="*", help="config overrides on top of conf/train.yaml, e.g. network=strong")
    args = parser.parse_args(argv)
    sizes = QUICK if args.quick else DEFAULT
    if args.rounds:
        sizes = replace(sizes, rounds=args.rounds)
    rows, settings = run_bench(sizes, args.overrides)
    print(format_table(rows))
    print(
        "ratio = measured / baseline, both measured in this run in alternating blocks; "
        "for memory, storage and inference (costs) lower is better"
    )
    failed = [row.name for row in rows if row.passed is False]
    write_json(args.out, {"rows": [row.as_dict() for row in rows], "failed": failed, "settings": settings})
    print(f"wrote {args.out}")
    if any(not math.isfinite(row.ratio) for row in rows):
        raise SystemExit("a ratio is not finite: a measurement took no time")
    return rows
