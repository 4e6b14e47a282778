"""The seed ranges of ``conf/seeds.yaml``, for the code that draws seeds itself.

Every seed list carbc uses is a range of ``conf/seeds.yaml`` (composed into every
command's config as ``seeds``): the configs refer to a range by interpolation
(``first_seed: ${seeds.validation.first}``), and code that needs one outside a composed
config (``make bench``'s episodes, ``make teach``'s random first track, the course seeds
that teach refuses) reads it here. The ranges are disjoint (checked by
:class:`~carbc.config.schema.SeedsConfig` whenever a command starts, and by
tests/test_seeds.py).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from omegaconf import OmegaConf

from carbc.config import CONF_DIR

__all__ = ["SEEDS_FILE", "SeedRange", "course_seeds", "seed_range", "seed_ranges"]

SEEDS_FILE = CONF_DIR / "seeds.yaml"


@dataclass(frozen=True)
class SeedRange:
    """Seeds ``first .. first + count - 1``, reserved for one use (``name``)."""

    name: str
    first: int
    count: int

    @property
    def stop(self) -> int:
        """One past the last seed."""
        return self.first + self.count

    def seeds(self, count: int | None = None) -> range:
        """The range's first ``count`` seeds (all of them by default); more than it holds is an error."""
        count = self.count if count is None else count
        if not 0 <= count <= self.count:
            raise ValueError(f"seeds.{self.name} holds {self.count} seeds, not {count}")
        return range(self.first, self.first + count)

    def __contains__(self, seed) -> bool:
        return self.first <= seed < self.stop


@functools.cache
def _loaded() -> dict:
    from carbc.config.schema import validate_group  # checked once: types, and no two ranges overlap

    values = OmegaConf.to_container(OmegaConf.load(SEEDS_FILE), resolve=True)
    validate_group("seeds", values)
    return values


def seed_ranges() -> dict[str, SeedRange]:
    """Every range of ``conf/seeds.yaml`` by name, the course's (a list of seeds) left out: :func:`course_seeds`."""
    ranges = {name: block for name, block in _loaded().items() if name != "course"}
    return {name: SeedRange(name, block["first"], block["count"]) for name, block in ranges.items()}


def seed_range(name: str) -> SeedRange:
    """The range ``name`` of ``conf/seeds.yaml`` (``validation``, ``bench``, ``teach``, ...)."""
    ranges = seed_ranges()
    if name not in ranges:
        raise KeyError(f"conf/seeds.yaml has no range {name!r}; it has {', '.join(ranges)}")
    return ranges[name]


def course_seeds() -> tuple[int, ...]:
    """The course leaderboard's seeds (``seeds.course``): for scoring only, never driven to tune or record."""
    return tuple(int(seed) for seed in _loaded()["course"])
