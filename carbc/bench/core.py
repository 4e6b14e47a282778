"""What every row of ``make bench`` shares: the sizes, the row, the stopwatch, the table.

Every figure is the ratio of two measurements taken in the same run, in
alternating short blocks (:meth:`Stopwatch.alternate`, the order rotating), so
that the machine's noise falls on both sides alike; a :class:`Row` holds the two
and checks their ratio against its bound.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass

from carbc.config.seeds import seed_range

__all__ = [
    "BENCH_OVERRIDES",
    "BENCH_SEEDS_START",
    "DEFAULT",
    "FIXED_ACTION",
    "QUICK",
    "RGB_FRAME_BYTES",
    "Row",
    "Sizes",
    "Stopwatch",
    "format_table",
]

BENCH_SEEDS_START = seed_range("bench").first  # conf/seeds.yaml: disjoint from every other seed range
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
