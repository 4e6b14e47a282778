"""``make bench`` / ``python -m carbc.bench``: throughput ratios measured side by side in one run.

These machines are noisy (2 cores shared with other jobs), so no absolute time is a
target: every figure is the ratio of two measurements taken in the same run, in
alternating short blocks (the order rotating), so that the machine's noise falls
on both sides alike. One table, also written as JSON (``--out``):

======================  ===============================================  ===============================  =========
row                     measured                                         baseline                         bound
======================  ===============================================  ===============================  =========
``env``                 ``make_env`` pipeline, ``env.step`` loop, fixed   plain ``gym.make`` CarRacing-v3,  >= 0.90
                        action, steps/s                                  same action, seeds, steps
``gymenv``              TorchRL ``GymEnv`` with no transform, same loop   the same plain gymnasium         (info)
``collect``             carbc expert collection (one process), steps/s   expert on plain gymnasium        (info)
``scaling_<w>``         evaluation speed-up on w workers over 1          plain gymnasium's speed-up,      >= 0.90
                        (:func:`carbc.reports.scoring.score`), w = 2 ..  w processes over 1, same
                        the cores available                              episodes
``training``            samples/s through the real path (``build_rows``  plain PyTorch loop, same net,    >= 0.85
                        + ``make_buffer`` + ``CloningLoss`` + optimiser)  pre-built tensors in RAM
``image_cache``         the same real path (images built per sample)     the real path with              >= 0.85
                                                                         ``data.image_cache=true``
``memory``              growth of training's peak memory per             one RGB frame, 27,648 B          <= 1.2
                        demonstration frame, between two store sizes
``memory_cache``        the same with ``data.image_cache=true``          one RGB frame                    (info)
``storage``             bytes on disk per stored step (``DemoStore``)    one RGB frame, 27,648 B          <= 1.1
``inference``           ``Driver.act`` per step (batch 1, one thread)    one plain gymnasium step         <= 0.10
``network``             the network's forward alone, same conditions     one plain gymnasium step         (info)
======================  ===============================================  ===============================  =========

For ``memory``, ``storage``, ``inference`` and ``network`` the ratio is a cost: lower is better. Everything
runs with one config: the default ``make train`` pipeline (``conf/train.yaml``: gray single
frames, the default network, head and augmentation), plus any overrides given
(``python -m carbc.bench env.frame_stack=4`` measures a 4-frame policy); the untrained
policies' speed does not depend on their weights. Seeds are ``400000+i``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import multiprocessing
import platform
import resource
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import GymEnv

from carbc.config import compose_config, group_dict
from carbc.demos.collection import collect_expert
from carbc.demos.store import DemoStore, package_versions
from carbc.files import write_json
from carbc.learning.checkpoints import CHECKPOINT, save_checkpoint
from carbc.learning.loss import CloningLoss
from carbc.learning.policy import build_policy, load_driver, make_policy
from carbc.learning.trainer import machine_state, make_optimizer
from carbc.learning.training_data import StackedObservation, build_rows, configured_buffer, make_training_data
from carbc.reports.scoring import score
from carbc.sim.env import make_env, observation_channels, torch_threads
from carbc.sim.expert import ScriptedExpert
from carbc.sim.transforms import SENSOR_NAMES
from carbc.sim.workers import available_cores

__all__ = [
    "BENCH_OVERRIDES",
    "Row",
    "Sizes",
    "Stopwatch",
    "bench_collect",
    "bench_env",
    "bench_inference",
    "bench_memory",
    "bench_scaling",
    "bench_storage",
    "bench_training",
    "main",
    "run_bench",
]

BENCH_SEEDS_START = 400000  # disjoint from course, demo, validation and check seeds
BENCH_OVERRIDES = ["paths.root_dir=."]  # the default pipeline (before 2026-12-16: env.frame_stack=4)
RGB_FRAME_BYTES = 96 * 96 * 3
FIXED_ACTION = (0.0, 0.3, 0.0)  # straight on, gentle gas: the env rows' policy


@dataclass(frozen=True)
class Sizes:
    """How much each row measures: ``rounds`` alternations of blocks of ``block`` steps."""

    rounds: int = 3  # env, inference, training: alternations; collect, evaluate: episodes per side
    env_steps: int = 300  # env row: steps per round (one seed per round)
    block: int = 50  # env and inference rows: steps per block
    episode_steps: int = 300  # collect and evaluate rows: steps per episode at most
    train_block: int = 10  # training row: gradient steps per block
    evaluate_rounds: int = 2  # scaling rows: alternations of every worker count, carbc and plain
    evaluate_episodes: int = 4  # scaling rows: twice the episodes per worker in each measurement
    memory_frames: tuple[int, int] = (2000, 8000)  # memory rows: the two store sizes (frames)
    memory_steps: int = 20  # memory rows: gradient steps after the data is built


DEFAULT = Sizes()
QUICK = Sizes(
    rounds=2,
    env_steps=10,
    block=5,
    episode_steps=12,
    train_block=2,
    evaluate_rounds=1,
    evaluate_episodes=2,
    memory_frames=(240, 960),
    memory_steps=2,
)


@dataclass
class Row:
    """One line of the table: ``ratio = measured / baseline``, checked against ``bound``.

    ``better`` says which way is good: ``"higher"`` rows pass when ``ratio >= bound``
    (throughput), ``"lower"`` rows when ``ratio <= bound`` (costs). ``bound`` is
    ``None`` for rows that are only reported.
    """

    name: str
    measured: str  # what was measured, in words
    measured_value: float
    baseline: str
    baseline_value: float
    unit: str
    bound: float | None
    better: str = "higher"

    @property
    def ratio(self) -> float:
        return self.measured_value / self.baseline_value

    @property
    def passed(self) -> bool | None:
        if self.bound is None:
            return None
        return self.ratio >= self.bound if self.better == "higher" else self.ratio <= self.bound

    def as_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio, "passed": self.passed}


class Stopwatch:
    """Seconds and items (steps, samples) accumulated per contender."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.items: dict[str, int] = defaultdict(int)

    def run(self, name: str, work: Callable[[], int]) -> None:
        """Time ``work()``, which returns how many items it processed."""
        start = time.perf_counter()
        items = work()
        self.seconds[name] += time.perf_counter() - start
        self.items[name] += items

    def alternate(self, contenders: dict[str, Callable[[], int]], turn: int) -> None:
        """Run every contender once, the order rotated by ``turn`` so none is always first."""
        names = list(contenders)
        for name in names[turn % len(names) :] + names[: turn % len(names)]:
            self.run(name, contenders[name])

    def rate(self, name: str) -> float:
        """Items per second."""
        return self.items[name] / self.seconds[name]


# ----------------------------------------------------------------------- env steps
class RawCarRacing:
    """Plain gymnasium ``CarRacing-v3`` (no TorchRL) driven by a fixed action; re-seeded at an episode's end."""

    def __init__(self, env_id: str):
        self.env = gym.make(env_id)
        self.action = np.array(FIXED_ACTION, dtype=np.float32)
        self.seed = None
        self.frames: list[np.ndarray] = []  # the last block's frames

    def reset(self, seed: int) -> None:
        self.seed = seed
        self.env.reset(seed=seed)

    def steps(self, n: int) -> int:
        self.frames = []
        for _ in range(n):
            frame, _, terminated, truncated, _ = self.env.step(self.action)
            self.frames.append(frame)
            if terminated or truncated:
                self.env.reset(seed=self.seed)
        return n


class _FixedAction(TensorDictModuleBase):
    """A TorchRL policy writing the same ``action`` at every step."""

    def __init__(self, action):
        super().__init__()
        self.in_keys, self.out_keys = [], ["action"]
        self.action = torch.tensor(action)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("action", self.action.clone())


class PipelineCarRacing:
    """carbc's env (:func:`carbc.sim.env.make_env`) driven by a fixed action, one ``env.step`` at a time.

    The step loop (``step_and_maybe_reset``) measures the pipeline itself; a
    rollout's trajectory assembly (stacking every step's tensors) is part of the
    ``collect`` row instead.
    """

    def __init__(self, env_cfg: dict, env=None):
        self.env = make_env(env_cfg) if env is None else env
        self.policy = _FixedAction(FIXED_ACTION)
        self.state = None

    def reset(self, seed: int) -> None:
        self.state = self.env.reset(seed=seed)

    def steps(self, n: int) -> int:
        for _ in range(n):  # an episode's end resets (unseeded): the raw side re-seeds, same cost
            _, self.state = self.env.step_and_maybe_reset(self.policy(self.state))
        return n


def bench_env(env_cfg: dict, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``env``: the TorchRL pipeline's steps/s over plain gymnasium's, same action, seeds and steps;
    and ``gymenv``: TorchRL's ``GymEnv`` with no transform at all, the same loop (what any pipeline
    built on it cannot beat), measured in the same alternation.
    """
    raw, pipeline = RawCarRacing(env_cfg["id"]), PipelineCarRacing(env_cfg)
    bare = PipelineCarRacing(env_cfg, env=GymEnv(env_cfg["id"], max_episode_steps=int(env_cfg["max_steps"])))
    watch, turn = Stopwatch(), 0
    for i in range(sizes.rounds):
        for side in (raw, pipeline, bare):
            side.reset(BENCH_SEEDS_START + i)
        for _ in range(max(1, sizes.env_steps // sizes.block)):
            watch.alternate(
                {
                    "raw": lambda: raw.steps(sizes.block),
                    "pipeline": lambda: pipeline.steps(sizes.block),
                    "bare": lambda: bare.steps(sizes.block),
                },
                turn,
            )
            turn += 1
    return (
        Row(
            "env",
            f"make_env pipeline ({env_cfg['color']}, {env_cfg['frame_stack']}-frame stack, sensors), env.step loop",
            watch.rate("pipeline"),
            "plain gymnasium CarRacing-v3",
            watch.rate("raw"),
            "steps/s",
            0.90,
        ),
        Row(
            "gymenv",
            "TorchRL GymEnv, no transform, same loop",
            watch.rate("bare"),
            "plain gymnasium CarRacing-v3",
            watch.rate("raw"),
            "steps/s",
            None,
        ),
    )


def bench_inference(run_dir: Path, env_cfg: dict, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``inference``: ``Driver.act`` (batch 1, one thread, as in evaluation workers) per plain env step,
    and ``network``: the network's forward alone on the same observations (what ``act`` cannot go below).

    Blocks of plain gymnasium steps alternate with the driver acting on the frames
    the last block produced (an episode's frames, in order), then with the network
    run on one stacked observation per frame.
    """
    raw, driver = RawCarRacing(env_cfg["id"]), load_driver(run_dir)
    step = TensorDict(
        observation=torch.zeros(1, observation_channels(env_cfg), 96, 96),
        sensors=torch.zeros(1, len(SENSOR_NAMES)),
        batch_size=[1],
    )
    if driver.policy.recurrent:
        step["is_init"] = torch.ones(1, 1, dtype=torch.bool)
    watch = Stopwatch()

    def act() -> int:
        for frame in raw.frames:
            driver.act(frame)
        return len(raw.frames)

    @torch.no_grad()
    def forward() -> int:
        for _ in raw.frames:
            driver.policy.scores_module(step.copy())
        return len(raw.frames)

    with torch_threads(1):
        for i in range(sizes.rounds):
            raw.reset(BENCH_SEEDS_START + i)
            driver.reset()
            for turn in range(max(1, sizes.env_steps // sizes.block)):
                watch.run("env", lambda: raw.steps(sizes.block))
                watch.alternate({"act": act, "forward": forward}, turn)
    env_step = 1 / watch.rate("env")
    return (
        Row(
            "inference",
            "Driver.act time per step (batch 1, 1 thread)",
            1 / watch.rate("act"),
            "plain gymnasium step time",
            env_step,
            "s/step",
            0.10,
            better="lower",
        ),
        Row(
            "network",
            "network forward alone (batch 1, 1 thread)",
            1 / watch.rate("forward"),
            "plain gymnasium step time",
            env_step,
            "s/step",
            None,
            better="lower",
        ),
    )


# --------------------------------------------------------------- collect / evaluate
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


def untrained_run(run_dir: Path, cfg: DictConfig) -> Path:
    """A run directory holding an untrained policy of ``cfg`` (its speed does not depend on its weights)."""
    policy = build_policy(group_dict(cfg, "env"), cfg.network, cfg.head)
    save_checkpoint(
        run_dir / CHECKPOINT,
        {"network": policy.network.state_dict(), "config": OmegaConf.to_container(cfg, resolve=True)},
    )
    return run_dir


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
    (:func:`carbc.reports.scoring.score`, worker start-up included) over plain gymnasium's, the
    same episodes spread over as many plain processes. Each worker count gets
    ``evaluate_episodes / 2`` episodes per worker; the two sides alternate.
    """
    cores = cores or available_cores()
    driver = {"kind": "run", "run_dir": str(run_dir)}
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


# ------------------------------------------------------------------------- training
def _train_steps(loss: CloningLoss, buffer, optimizer, scheduler, batch_size: int) -> Callable[[int], int]:
    """``run_training``'s inner loop as ``steps(n) -> samples``."""

    def steps(n: int) -> int:
        for _ in range(n):
            out = loss(buffer.sample())
            optimizer.zero_grad()
            out[loss.loss_key].backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
        return n * batch_size

    return steps


def _real_training(cfg: DictConfig, frames, image_cache: bool) -> tuple[Callable[[int], int], TensorDictBase]:
    """``carbc.train.run_training``'s loop as ``steps(n) -> samples``, and the training rows it samples.

    Rows with the configured materialised augmentation and frame stack, the
    sample-time buffer transforms (images built per sample, or once with
    ``image_cache``), ``CloningLoss``, the optimiser and LR schedule.
    """
    env_cfg, aug = group_dict(cfg, "env"), cfg.augmentation
    episodes = sorted(int(e) for e in frames["episode"].unique())
    rows = build_rows(frames, episodes, list(aug.materialise), int(cfg.env.frame_stack))
    policy = build_policy(env_cfg, cfg.network, cfg.head)
    loss = CloningLoss(policy.scores_module, policy.codec)
    cfg = OmegaConf.merge(cfg, {"data": {"image_cache": image_cache}})
    buffer = configured_buffer(rows, frames["pixels"], cfg, torch.Generator().manual_seed(0))
    optimizer, scheduler = make_optimizer(cfg, policy.network)
    return _train_steps(loss, buffer, optimizer, scheduler, int(cfg.train.batch_size)), rows


def _plain_training(cfg: DictConfig, rows, pixels) -> Callable[[int], int]:
    """The same network in a plain PyTorch loop over pre-built observation and target tensors in RAM."""
    env_cfg = group_dict(cfg, "env")
    observations = StackedObservation(pixels, rows, env_cfg, cache=True)(rows.clone())["observation"]
    policy = build_policy(env_cfg, cfg.network, cfg.head)
    targets = policy.codec.targets(rows["action"])
    network, batch = policy.network, int(cfg.train.batch_size)
    optimizer = torch.optim.Adam(network.parameters(), lr=float(cfg.optimizer.lr))

    def steps(n: int) -> int:
        for _ in range(n):
            index = torch.randint(len(observations), (batch,))
            loss = F.mse_loss(network(observations[index]), targets[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return n * batch

    return steps


def bench_training(cfg: DictConfig, frames, sizes: Sizes) -> tuple[Row, Row]:
    """Rows ``training``: samples/s of the real training path over a plain PyTorch loop (same network,
    threads), and ``image_cache``: the real path over itself with every image built once in RAM."""
    with torch_threads(int(cfg.train.threads)):
        torch.manual_seed(0)
        real, rows = _real_training(cfg, frames, image_cache=False)
        cached, _ = _real_training(cfg, frames, image_cache=True)
        plain = _plain_training(cfg, rows, frames["pixels"])
        contenders = {
            "real": lambda: real(sizes.train_block),
            "cached": lambda: cached(sizes.train_block),
            "plain": lambda: plain(sizes.train_block),
        }
        Stopwatch().alternate(contenders, 0)  # warm-up: first calls allocate and pick kernels
        watch = Stopwatch()
        for turn in range(sizes.rounds):
            watch.alternate(contenders, turn)
    real_path = "build_rows + make_buffer + CloningLoss + optimizer"
    return (
        Row(
            "training",
            real_path,
            watch.rate("real"),
            "plain PyTorch loop, pre-built tensors",
            watch.rate("plain"),
            "samples/s",
            0.85,
        ),
        Row(
            "image_cache",
            f"{real_path}, images built per sample",
            watch.rate("real"),
            "the same with data.image_cache=true",
            watch.rate("cached"),
            "samples/s",
            0.85,
        ),
    )


# --------------------------------------------------------------------------- memory
def _peak_resident_bytes() -> int:
    """This process's peak resident memory (``VmHWM``) since the last :func:`_reset_peak`."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # not Linux: the peak since start (KiB)


def _reset_peak() -> None:
    """Start the peak-memory count afresh from here (Linux: ``/proc/self/clear_refs``; elsewhere a no-op)."""
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")


def _training_peak_bytes(store: str, overrides: list[str], steps: int) -> int:
    """Peak resident memory of a fresh process while it builds a run's training data from ``store`` and trains.

    The count starts after the imports and the config. Before training it reads every
    stored frame once, as a long run does, so the peak includes the page cache of the
    whole memory-mapped store.
    """
    torch.set_num_threads(1)
    cfg = compose_config("train", [*overrides, f"data.store={store}"])
    _reset_peak()
    policy = make_policy(cfg)
    data = make_training_data(cfg, policy, torch.Generator().manual_seed(0))
    for stored in data.stores:
        pixels = stored.frames["pixels"]
        for start in range(0, len(pixels), 1024):
            pixels[start : start + 1024].sum()
    loss = CloningLoss(policy.scores_module, policy.codec)
    optimizer, scheduler = make_optimizer(cfg, policy.network)
    _train_steps(loss, data.buffer, optimizer, scheduler, int(cfg.train.batch_size))(steps)
    return _peak_resident_bytes()


def _peak_in_fresh_process(store: Path, overrides: list[str], steps: int) -> int:
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(_training_peak_bytes, (str(store), overrides, steps))


def repeated_store(path: Path, episodes: list, frames: int) -> DemoStore:
    """A store of about ``frames`` frames: the given episodes repeated (memory depends on counts, not content)."""
    copies, total = [], 0
    while total < frames:
        episode = episodes[len(copies) % len(episodes)].clone()
        episode["episode"] = torch.full_like(episode["episode"], len(copies))
        copies.append(episode)
        total += len(episode)
    return DemoStore.write(path, copies, info={"source": "bench"})


def bench_memory(tmp: Path, episodes: list, overrides: list[str], sizes: Sizes) -> tuple[Row, Row, dict]:
    """Rows ``memory`` and ``memory_cache``: how much training's peak memory grows per demonstration frame.

    Each of two stores (``sizes.memory_frames``) is trained on in a fresh process
    (:func:`_training_peak_bytes`); the growth is the difference of the peaks over
    the difference of the frames, over one raw RGB frame. Also returns the peaks.
    """
    small, large = (repeated_store(tmp / f"memory-{n}", episodes, n) for n in sizes.memory_frames)
    peaks, rows = {}, []
    for name, cache in (("memory", False), ("memory_cache", True)):
        args = [*overrides, f"data.image_cache={cache}"]
        low, high = (_peak_in_fresh_process(store.path, args, sizes.memory_steps) for store in (small, large))
        peaks[name] = {"frames": [len(small), len(large)], "peak_bytes": [low, high]}
        rows.append(
            Row(
                name,
                f"peak memory growth per frame{' (data.image_cache=true)' if cache else ''}",
                (high - low) / (len(large) - len(small)),
                "one RGB frame 96x96x3",
                RGB_FRAME_BYTES,
                "B/frame",
                1.2 if not cache else None,
                better="lower",
            )
        )
    return rows[0], rows[1], peaks


def bench_storage(store: DemoStore) -> Row:
    """Row ``storage``: bytes of all the store's files per stored step, over one RGB frame."""
    stored = sum(f.stat().st_size for f in store.path.rglob("*") if f.is_file())
    return Row(
        "storage",
        "DemoStore bytes on disk per step",
        stored / len(store),
        "one RGB frame 96x96x3",
        RGB_FRAME_BYTES,
        "B/step",
        1.1,
        better="lower",
    )


# ---------------------------------------------------------------------- the table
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


def _number(value: float) -> str:
    return f"{value:,.0f}" if value >= 1000 else f"{value:.3g}" if value < 1 else f"{value:.1f}"


def format_table(rows: list[Row]) -> str:
    """The rows as a fixed-width table; the bound column shows which way is good."""
    header = ("row", "measured", "baseline", "ratio", "bound", "")
    lines = []
    for row in rows:
        bound = "(info)" if row.bound is None else f"{'>=' if row.better == 'higher' else '<='} {row.bound:.2f}"
        verdict = {None: "", True: "pass", False: "FAIL"}[row.passed]
        lines.append(
            (
                row.name,
                f"{_number(row.measured_value)} {row.unit}  {row.measured}",
                f"{_number(row.baseline_value)} {row.unit}  {row.baseline}",
                f"{row.ratio:.3f}",
                bound,
                verdict,
            )
        )
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip() for line in [header, *lines]
    )


def main(argv=None) -> list[Row]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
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


if __name__ == "__main__":
    main()
