"""Scoring protocols: a driver on a protocol's seeds, beside the expert, as reports on disk.

A protocol (``conf/protocol/``) is a named seed list and a step count. :func:`evaluate_protocol`
runs a driver on it; :func:`expert_reference` gives the scripted expert's scores on the
same seeds (cached under ``paths.expert_cache``, keyed by expert config, seeds and steps);
:func:`cached_evaluation` a trained run's, cached by its checkpoint's bytes (``paths.score_cache``);
:func:`write_report` writes ``eval/<protocol>.json`` and ``.csv`` (one row per seed);
:func:`paired_gain` compares two reports of one protocol seed by seed.
Training scores its run with these, ``carbc.evaluate`` its protocol and benchmark, DAgger its rounds.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import statistics
import sys
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import torch

from carbc.config.schema import ROUND_FINALS, choice
from carbc.evaluation.episodes import DriverSpec, Episode, EpisodeScore, ExpertSpec, run_episodes, summarise
from carbc.files import atomic_write_text, write_json

__all__ = [
    "CSV_FIELDS",
    "cached_evaluation",
    "checkpoint_identity",
    "evaluate_protocol",
    "expert_reference",
    "final_round",
    "gain_text",
    "paired_gain",
    "protocol_report",
    "protocol_seeds",
    "remember_evaluation",
    "round_gain",
    "write_report",
]

CSV_FIELDS = ["seed", "reward", "steps", "terminated", "lap_finished", "grass_steps", "expert_reward"]


def protocol_seeds(protocol: Mapping) -> list[int]:
    """The protocol's seeds: an explicit ``seeds`` list, or ``first_seed`` + ``count``."""
    if protocol.get("seeds") is not None:
        return [int(s) for s in protocol["seeds"]]
    return [int(protocol["first_seed"]) + i for i in range(int(protocol["count"]))]


def _cache_file(cache_dir: Path, protocol: dict, who: dict) -> Path:
    """The file of ``who``'s episodes on ``protocol`` (``who``: ``{"expert": config}`` or a checkpoint's identity)."""
    key = {**who, "seeds": protocol_seeds(protocol), "max_steps": protocol["max_steps"]}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cache_dir) / f"{protocol['name']}-{digest}.json"


def expert_reference(
    protocol: dict, env_cfg: dict, expert_cfg: dict, workers: int, cache_dir: Path | None
) -> list[EpisodeScore]:
    """The expert's scores on the protocol's seeds, from the cache when it has them."""
    file = _cache_file(cache_dir, protocol, {"expert": expert_cfg}) if cache_dir is not None else None
    if file is not None and file.is_file():
        try:
            return [EpisodeScore(**e) for e in json.loads(file.read_text())["episodes"]]
        except (ValueError, KeyError, TypeError):
            print(f"warning: ignoring the unreadable expert cache {file}; scoring the expert again", file=sys.stderr)
    driver = ExpertSpec(env_cfg, expert_cfg)
    scores = [
        e.score
        for e in run_episodes(
            driver,
            protocol_seeds(protocol),
            protocol["max_steps"],
            workers,
            desc=f"expert reference ({protocol['name']})",
        )
    ]
    if file is not None:
        write_json(file, {"protocol": protocol, "expert": expert_cfg, "episodes": [asdict(s) for s in scores]})
    return scores


def evaluate_protocol(
    driver: DriverSpec,
    protocol: dict,
    workers: int,
    reference: list[EpisodeScore] | None = None,
    keep: tuple[str, ...] = (),
) -> tuple[dict, list[Episode]]:
    """Run ``driver`` on ``protocol``; returns the report (see :func:`write_report`) and the episodes."""
    episodes = run_episodes(
        driver,
        protocol_seeds(protocol),
        protocol["max_steps"],
        workers,
        keep=keep,
        desc=f"{driver.kind} episodes ({protocol['name']})",
        also_at=protocol.get("also_at") or (),
    )
    return protocol_report(driver, protocol, [e.score for e in episodes], reference), episodes


def protocol_report(
    driver: DriverSpec, protocol: dict, scores: list[EpisodeScore], reference: list[EpisodeScore] | None = None
) -> dict:
    """The report of ``driver``'s ``scores`` on ``protocol``, beside the expert's ``reference`` (None: none)."""
    expert = None
    if reference is not None:
        for s, r in zip(scores, reference, strict=True):
            s.expert_reward = r.reward
        expert = {"summary": summarise(reference)}
    summary = summarise(scores)
    ratio = summary["mean"] / expert["summary"]["mean"] if expert and expert["summary"]["mean"] else None
    return {
        "protocol": protocol,
        "policy": driver.kind,
        "run_dir": driver.run_dir,
        "summary": summary,
        "expert": expert,
        "ratio": ratio,
        "episodes": [asdict(s) for s in scores],
    }


def checkpoint_identity(file: Path) -> dict:
    """What a checkpoint's scores depend on: its bytes, and the torch build and CPU kernels that run it."""
    digest = hashlib.sha256(Path(file).read_bytes()).hexdigest()
    return {"checkpoint": digest, "torch": torch.__version__, "cpu": torch.backends.cpu.get_cpu_capability()}


def cached_evaluation(
    driver: DriverSpec,
    protocol: dict,
    workers: int,
    cache_dir: Path,
    reference: list[EpisodeScore] | None = None,
) -> tuple[dict, bool]:
    """:func:`evaluate_protocol`'s report of a trained ``driver``, and whether it came from the cache.

    ``driver``: a run's driver spec with a ``checkpoint_file`` (:class:`~carbc.learning.policy.RunSpec`);
    ``reference``: the expert's scores to report beside it.

    The cache under ``cache_dir`` is keyed by :func:`checkpoint_identity`, the seeds and the step
    count: the same checkpoint on the same torch and CPU kernels drives the same episodes.
    """
    cache = _score_file(driver, protocol, cache_dir)
    if cache.is_file():
        try:
            report = json.loads(cache.read_text())
            if report["protocol"] == protocol and len(report["episodes"]) == len(protocol_seeds(protocol)):
                return protocol_report(driver, protocol, _own_scores(report), reference), True
        except (ValueError, KeyError, TypeError):
            pass
        print(f"warning: ignoring the unreadable score cache {cache}; scoring the run again", file=sys.stderr)
    report, _ = evaluate_protocol(driver, protocol, workers, reference)
    remember_evaluation(driver, protocol, report, cache_dir)
    return report, False


def remember_evaluation(driver: DriverSpec, protocol: dict, report: dict, cache_dir: Path) -> None:
    """Keep ``report``, a trained ``driver``'s on ``protocol``, for :func:`cached_evaluation`.

    A round of ``make improve`` scored on its validation seeds: a later run that starts from
    it (or from the run that kept it) takes its round 0 from here; ``make evaluate``'s
    first protocol, driven for its plots' traces, is kept here for the next evaluation.
    """
    write_json(_score_file(driver, protocol, cache_dir), protocol_report(driver, protocol, _own_scores(report)))


def _own_scores(report: dict) -> list[EpisodeScore]:
    """A report's episode scores without the expert's beside them."""
    return [EpisodeScore(**{**e, "expert_reward": None}) for e in report["episodes"]]


def _score_file(driver: DriverSpec, protocol: dict, cache_dir: Path) -> Path:
    """The score cache's file for a trained ``driver`` (a ``checkpoint_file``) on ``protocol``."""
    who = {**checkpoint_identity(driver.checkpoint_file), "also_at": list(protocol.get("also_at") or [])}
    return _cache_file(cache_dir, protocol, who)


def write_report(out_dir: Path, report: dict) -> tuple[Path, Path]:
    """``<out_dir>/eval/<protocol>.json`` (report) and ``.csv`` (one row per seed), atomically."""
    name = report["protocol"]["name"]
    base = Path(out_dir) / "eval"
    json_path, csv_path = base / f"{name}.json", base / f"{name}.csv"
    write_json(json_path, report)
    rows = io.StringIO()
    writer = csv.DictWriter(rows, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: e[k] for k in CSV_FIELDS} for e in report["episodes"])
    atomic_write_text(csv_path, rows.getvalue())
    return json_path, csv_path


def final_round(record: Mapping, final: str) -> int:
    """The round whose policy a run of rounds keeps (DAgger, ``make improve``): ``last``, or ``best``.

    ``best`` is the highest score on the rounds' protocol, the earliest of equal scores
    (fewer labels, fewer env steps): it picks by driving, not by a loss; score the rounds on
    validation seeds (``protocol=validation50``), never on the course's, to keep it honest.
    """
    choice("final", final, ROUND_FINALS)
    rounds = record["rounds"]
    if final == "last":
        return int(rounds[-1]["round"])
    return int(max(rounds, key=lambda r: r["score"])["round"])


def paired_gain(report: Mapping, baseline: Mapping) -> dict:
    """``report``'s mean gain over ``baseline`` seed by seed, and that mean's standard error.

    Two reports of one protocol drive the same seeds, so each seed's difference leaves out
    the seeds' own spread (one track is harder than another for every driver): the
    standard error of the mean difference says whether a change is more than noise, where
    the two means' standard deviations cannot. Returns ``{"mean", "stderr", "episodes"}``
    (``stderr`` None for one seed). Raises ``ValueError`` when the reports' seeds differ.
    """
    ours = {int(e["seed"]): float(e["reward"]) for e in report["episodes"]}
    theirs = {int(e["seed"]): float(e["reward"]) for e in baseline["episodes"]}
    if set(ours) != set(theirs) or not ours:
        name = report.get("protocol", {}).get("name")
        raise ValueError(
            f"the two {name} reports drove different seeds ({len(ours)} and {len(theirs)}, "
            f"{len(set(ours) ^ set(theirs))} not in both): score both on one protocol to compare them"
        )
    gains = [ours[seed] - theirs[seed] for seed in sorted(ours)]
    stderr = statistics.stdev(gains) / math.sqrt(len(gains)) if len(gains) > 1 else None
    return {"mean": statistics.fmean(gains), "stderr": stderr, "episodes": len(gains)}


def round_gain(run_dir: Path, index: int, name: str) -> dict:
    """Round ``index``'s :func:`paired_gain` over round 0 (DAgger, improve: ``round_<i>/eval/<name>.json``)."""
    report, first = (
        json.loads((Path(run_dir) / f"round_{i}" / "eval" / f"{name}.json").read_text()) for i in (index, 0)
    )
    return paired_gain(report, first)


def gain_text(gain: Mapping) -> str:
    """A :func:`paired_gain` as ``+12.30 ± 4.10 over round 0 on the same seeds`` (± left out for one seed)."""
    spread = f" ± {gain['stderr']:.2f}" if gain.get("stderr") is not None else ""
    return f"{gain['mean']:+.2f}{spread} over round 0 on the same seeds"
