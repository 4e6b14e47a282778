"""Every seed range is written once (conf/seeds.yaml), no two overlap, and every seed list lies in its range.

A seed range is a set of ints: ``seeds.<name>.first`` .. ``first + count - 1`` (the course:
its 10 seeds). The ranges are compared as sets, exactly (``teach``'s holds a billion
seeds, so a range stays a ``range``, never a materialised set). Every list a config
or the code drives (a protocol, the demonstrations, DAgger's rollouts, train.selection,
teach's random first track) is composed from the real configs and must lie inside the
range named for it.
"""

from __future__ import annotations

import itertools

import pytest
from omegaconf import OmegaConf

from carbc.config import CONF_DIR, compose_config
from carbc.config.schema import ConfigError, validate_group
from carbc.config.seeds import SEEDS_FILE, course_seeds, seed_range, seed_ranges
from carbc.evaluation.protocols import protocol_seeds

COMMANDS = ("train", "evaluate", "collect", "teach", "dagger")
PROTOCOLS = sorted(p.stem for p in (CONF_DIR / "protocol").glob("*.yaml"))
# which range each protocol of conf/protocol/ draws from
PROTOCOL_RANGES = {
    "leaderboard": "course",
    "validation": "validation",
    "validation10": "validation",
    "validation50": "validation",
    "validation_person": "validation",
    "benchmark": "benchmark",
    "expert_check": "expert_check",
}


def _as_set(name: str) -> range | frozenset[int]:
    """Range ``name`` as a set of ints: a ``range`` (exact membership and bounds), the course a frozenset."""
    return frozenset(course_seeds()) if name == "course" else seed_range(name).seeds()


def _overlap(a: range | frozenset[int], b: range | frozenset[int]) -> set[int]:
    """The ints in both ``a`` and ``b`` (for two ranges: its first one at most, enough to say they overlap)."""
    if isinstance(a, range) and isinstance(b, range):
        first, stop = max(a.start, b.start), min(a.stop, b.stop)
        return {first} if first < stop else set()
    small, other = (a, b) if isinstance(a, frozenset) else (b, a)
    return {seed for seed in small if seed in other}


def _inside(seeds, name: str) -> bool:
    whole = _as_set(name)
    return bool(seeds) and all(seed in whole for seed in seeds)


def test_every_command_composes_the_one_seeds_file():
    written = OmegaConf.to_container(OmegaConf.load(SEEDS_FILE), resolve=True)
    for command in COMMANDS:
        assert OmegaConf.to_container(compose_config(command).seeds, resolve=True) == written, command
    assert set(written) == {"course", *seed_ranges()}


def test_no_two_ranges_overlap():
    names = ["course", *seed_ranges()]
    assert len(names) == 11 and len(course_seeds()) == len(set(course_seeds())) == 10
    for a, b in itertools.combinations(names, 2):
        assert not _overlap(_as_set(a), _as_set(b)), f"seeds.{a} and seeds.{b} overlap"


def test_an_overlapping_range_is_refused_when_a_command_starts():
    cfg = compose_config("train", ["seeds.tests.first=100500"])  # inside the demonstrations' range
    with pytest.raises(ConfigError, match=r"^seeds\.demonstrations and seeds\.tests share seed 100500;"):
        validate_group("seeds", cfg.seeds)
    course = compose_config("train", ["seeds.validation.first=22597000"])  # holds a course seed
    with pytest.raises(ConfigError, match=r"share seed 22597174"):
        validate_group("seeds", course.seeds)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_every_protocol_draws_from_its_range_and_has_a_name_of_its_own(protocol):
    assert protocol in PROTOCOL_RANGES, f"conf/protocol/{protocol}.yaml: name the seed range it draws from"
    cfg = OmegaConf.to_container(compose_config("evaluate", [f"protocol={protocol}"]).protocol, resolve=True)
    assert cfg["name"] == protocol  # its report is eval/<name>.json: one file per protocol
    assert _inside(protocol_seeds(cfg), PROTOCOL_RANGES[protocol])


def test_the_leaderboard_is_the_course():
    cfg = compose_config("evaluate")
    assert protocol_seeds(OmegaConf.to_container(cfg.protocol, resolve=True)) == list(course_seeds())
    assert cfg.benchmark.name == "benchmark" and protocol_seeds(
        OmegaConf.to_container(cfg.benchmark, resolve=True)
    ) == list(seed_range("benchmark").seeds(100))


def test_the_search_and_the_validation_protocols_write_their_own_reports():
    """Two protocols once were both named `validation` (10 x 600 in the Optuna search, 20 x 1000) and
    wrote the same eval/validation.json: the search's is validation10 now."""
    search = compose_config("train", ["hparams_search=optuna"]).protocol
    validation = compose_config("evaluate", ["protocol=validation"]).protocol
    assert (search.name, search.count, search.max_steps) == ("validation10", 10, 600)
    assert (validation.name, validation.count, validation.max_steps) == ("validation", 20, 1000)
    assert _inside(protocol_seeds(OmegaConf.to_container(search, resolve=True)), "validation")


def test_demonstrations_selection_dagger_and_improvement_rollouts_lie_in_their_ranges():
    train = compose_config("train")
    data = train.data
    assert _inside(range(data.first_seed, data.first_seed + data.episodes), "demonstrations")
    collect = compose_config("collect")
    assert _inside(range(collect.first_seed, collect.first_seed + collect.episodes), "demonstrations")
    selection = OmegaConf.to_container(train.train.selection, resolve=True)
    assert _inside(protocol_seeds(selection), "selection")
    for overrides in ([], ["experiment=dagger"], ["experiment=hg_dagger"]):
        dagger = validate_group("dagger", compose_config("dagger", overrides).dagger)
        rollouts = [seed for i in range(1, dagger.rounds + 1) for seed in dagger.rollout_seeds(i)]
        assert len(set(rollouts)) == len(rollouts) and _inside(rollouts, "dagger"), overrides
    improve = validate_group("improve", compose_config("improve").improve)
    drives = [seed for i in range(1, improve.rounds + 1) for seed in improve.rollout_seeds(i)]
    assert len(set(drives)) == len(drives) and _inside(drives, "improve")


def test_code_that_draws_seeds_reads_the_ranges():
    from carbc.demos.session import RANDOM_SEEDS

    teach = seed_range("teach")
    assert RANDOM_SEEDS == (teach.first, teach.stop) == (10**9, 2**31 - 1)  # randrange: [1e9, 2^31 - 1)
    assert seed_range("bench").first == 400000  # make bench's episodes (carbc.bench reads it)


def test_the_test_suite_drives_its_own_or_validation_seeds():
    """The tiny runs score on a validation seed; tests that record (teach, correct) use 700000+."""
    from tests.tiny import TINY

    listed = next(o for o in TINY if o.startswith("protocol.seeds=")).split("=", 1)[1]
    assert _inside([int(seed) for seed in listed.strip("[]").split(",")], "validation")
    assert 700000 in _as_set("tests")
