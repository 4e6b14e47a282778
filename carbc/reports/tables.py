"""Comparison tables of training runs: find them, read them, compare them, write Markdown + a plot.

A *run* is a directory holding ``checkpoint.pt`` and ``summary.json`` (what
``python -m carbc.train`` leaves). For every run the report reads

* ``summary.json`` — the training-time score on its protocol and the training time;
* ``checkpoint.pt`` — through :func:`carbc.learning.checkpoints.read_checkpoint`, the
  one checkpoint reader (plain data only, carbc's own head and network classes only),
  so a broken or crafted checkpoint is caught; its resolved config is kept;
* ``.hydra/config.yaml`` when present — only checked, as the checkpoint is: a ``head``
  or ``network`` whose ``_target_`` is not one of carbc's classes is refused;
* ``.hydra/hydra.yaml`` (``hydra.runtime.choices``: the option of every config group)
  and ``.hydra/overrides.yaml`` (the task overrides) — Hydra's record of what the run
  chose, read as plain YAML (no interpolation resolved, nothing instantiated);
* ``eval/*.json`` — evaluation reports, old (``mean`` + episodes) or new
  (``summary`` / ``expert`` / ``ratio``) format.

The table has one column per choice on which the runs differ. When every run has
Hydra's record these are the config-group options (``head``: ``multilabel`` vs
``multilabel_fine``, ``augmentation``, ...) and the overridden values
(``optimizer.lr``: the value the run used, from its checkpoint's resolved config);
bookkeeping (:data:`IGNORED_KEYS`, ``hydra/*`` groups) is left out. When some run has
none (DAgger's ``round_<i>/``, runs trained in-process) the runs' checkpoint configs
are compared key by key instead, a node's ``_target_`` shown by its class name
(``head``: ``ClassCodec`` vs ``RegressionCodec``).

Rows are sorted by the course ``leaderboard`` score, then come the ``benchmark``
mean ± std, the ratio to the expert and the training seconds. Any unreadable or
refused file raises :class:`ReportError` naming it before anything is written.
"""

from __future__ import annotations

import glob
import json
import math
import os
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path

import yaml

from carbc.learning import registry
from carbc.learning.checkpoints import CHECKPOINT, CheckpointError, read_checkpoint

__all__ = [
    "IGNORED_KEYS",
    "ReportError",
    "common_parent",
    "find_runs",
    "is_run",
    "markdown_table",
    "read_eval_report",
    "summarise",
    "write_report",
    "write_rows",
]

SUMMARY = "summary.json"
HYDRA_DIR = ".hydra"
# config keys and groups (and everything under them) that are bookkeeping, not choices
IGNORED_KEYS = ("paths", "hydra", "task_name", "logger", "protocol", "data.store", "resume")
MISSING = "–"
NO_MATPLOTLIB = "the report's plot needs matplotlib, which is not installed; pip install matplotlib, then rerun"
MAX_LABEL = 60  # plot labels: the differing choices, or the run's path when they are longer
ADVICE = "re-train or delete the run"


class ReportError(ValueError):
    """A run's file cannot be read, or is refused; the message names it."""


# --------------------------------------------------------------------------- discovery


def is_run(path: Path) -> bool:
    """Whether ``path`` is a training run directory (``checkpoint.pt`` and ``summary.json``)."""
    path = Path(path)
    return (path / CHECKPOINT).is_file() and (path / SUMMARY).is_file()


def find_runs(patterns: Iterable[str | os.PathLike]) -> list[Path]:
    """The run directories named by ``patterns`` (directories or globs), deduplicated, sorted.

    A match that is a run is taken as it is; a directory that is not is searched
    recursively; a run's ``summary.json`` or ``checkpoint.pt`` stands for its run.
    """
    runs: set[Path] = set()
    for pattern in patterns:
        pattern = os.fspath(pattern)
        matches = glob.glob(pattern, recursive=True) or ([pattern] if os.path.exists(pattern) else [])
        for match in map(Path, matches):
            if match.is_dir():
                if is_run(match):
                    runs.add(match.resolve())
                else:
                    runs.update(summary.parent.resolve() for summary in match.rglob(SUMMARY) if is_run(summary.parent))
            elif match.name in (SUMMARY, CHECKPOINT) and is_run(match.parent):
                runs.add(match.parent.resolve())
    return sorted(runs)


# --------------------------------------------------------------------------- reading one run


def _read_json(file: Path) -> dict:
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ReportError(f"{file} is not readable JSON ({error}); fix or delete it") from None
    if not isinstance(data, dict):
        raise ReportError(f"{file} holds a {type(data).__name__}, not a JSON object; fix or delete it")
    return data


def _read_yaml(file: Path, kind: type):
    """``file`` as plain YAML data of type ``kind``: no interpolation resolved, no tag constructed."""
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        first = " ".join(str(error).split())
        raise ReportError(f"{file} is not readable YAML ({type(error).__name__}: {first}); fix or delete it") from None
    if not isinstance(data, kind):
        raise ReportError(f"{file} holds a {type(data).__name__}, not a YAML {kind.__name__}; fix or delete it")
    return data


def _number(value, file: Path, key: str, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ReportError(f"{file}: {key} is {value!r}, not a number; fix or delete it")
    return float(value)


def _read_summary(run: Path) -> dict:
    file = run / SUMMARY
    data = _read_json(file)
    if "score" not in data:
        raise ReportError(f"{file} has no 'score'; re-run training or delete the run")
    return {
        "score": _number(data["score"], file, "score"),
        "protocol": str(data.get("protocol", "")),
        "best_val_loss": _number(data.get("best_val_loss"), file, "best_val_loss", optional=True),
        "train_seconds": _number(data.get("train_seconds"), file, "train_seconds", optional=True),
        "total_seconds": _number(data.get("total_seconds"), file, "total_seconds", optional=True),
    }


def _flatten(value, prefix: str, out: dict) -> dict:
    if isinstance(value, dict) and value:
        for key, child in value.items():
            _flatten(child, f"{prefix}.{key}" if prefix else str(key), out)
    else:
        out[prefix] = value
    return out


def _read_checkpoint_config(run: Path) -> dict:
    """The resolved config saved in the run's checkpoint, flattened to dotted keys."""
    try:
        checkpoint = read_checkpoint(run, key="paths", advice=ADVICE, mmap=True)
    except CheckpointError as error:
        raise ReportError(str(error)) from None
    return _flatten(checkpoint["config"], "", {})


def _check_hydra_config(run: Path) -> None:
    """Refuse a ``.hydra/config.yaml`` naming what a checkpoint may not (:func:`registry.check_saved_config`)."""
    file = run / HYDRA_DIR / "config.yaml"
    if not file.is_file():
        return
    config = _read_yaml(file, dict)
    try:
        registry.check_saved_config(config)
    except ValueError as error:
        raise ReportError(f"{file}: {error}; {ADVICE}") from None


def _ignored(key: str) -> bool:
    return any(key == prefix or key.startswith(prefix + ".") for prefix in IGNORED_KEYS)


def _ignored_group(group: str) -> bool:
    return _ignored(group.split("@", 1)[0].replace("/", "."))  # hydra/launcher, protocol@benchmark, ...


def _read_hydra_record(run: Path) -> dict | None:
    """Hydra's record of a run's choices: ``{"choices": {group: option}, "overrides": {key: value}}``.

    ``None`` when the run has no ``.hydra/hydra.yaml``. Groups are in config order;
    ``overrides`` holds only the task overrides that set values (a group's option is
    in ``choices`` already), each as typed on the command line, quotes removed.
    """
    file = run / HYDRA_DIR / "hydra.yaml"
    if not file.is_file():
        return None
    hydra = _read_yaml(file, dict).get("hydra")
    runtime = hydra.get("runtime") if isinstance(hydra, dict) else None
    choices = runtime.get("choices") if isinstance(runtime, dict) else None
    if not isinstance(choices, dict):
        raise ReportError(f"{file} has no hydra.runtime.choices mapping; fix or delete it")
    overrides_file = run / HYDRA_DIR / "overrides.yaml"
    lines = _read_yaml(overrides_file, list) if overrides_file.is_file() else []
    overrides = {}
    for line in map(str, lines):
        key, _, value = line.partition("=")
        key, value = key.lstrip("+~"), value.strip()
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        if key.split("@", 1)[0] not in choices and key not in choices and "/" not in key and not _ignored(key):
            overrides[key] = value
    # Hydra lists the groups last-composed first: reversed, they follow the defaults list
    return {
        "choices": {g: o for g, o in reversed(choices.items()) if not _ignored_group(str(g))},
        "overrides": overrides,
    }


def read_eval_report(file: Path) -> dict:
    """An ``eval/<protocol>.json`` report, either format, as ``mean, std, ratio, expert_mean, episodes``.

    New format: ``summary`` (``mean``, ``std``, ...), ``expert`` (``{"summary": ...}`` or
    null) and ``ratio``. Old format: ``mean`` and ``episodes`` only; the std is then
    computed from the episodes' rewards and there is no ratio.
    """
    file = Path(file)
    data = _read_json(file)
    summary = data.get("summary")
    episodes = data.get("episodes") or []
    if not isinstance(episodes, list):
        raise ReportError(f"{file}: episodes is not a list; fix or delete it")
    if isinstance(summary, dict) and "mean" in summary:
        mean = _number(summary["mean"], file, "summary.mean")
        std = _number(summary.get("std"), file, "summary.std", optional=True)
    elif "mean" in data:
        mean, std = _number(data["mean"], file, "mean"), None
    else:
        raise ReportError(f"{file} has neither summary.mean nor mean; fix or delete it")
    if std is None:
        try:
            rewards = [float(e["reward"]) for e in episodes]
        except (TypeError, KeyError, ValueError):
            raise ReportError(f"{file}: an episode has no numeric reward; fix or delete it") from None
        std = statistics.pstdev(rewards) if rewards else None
    expert = data.get("expert")
    expert_mean = None
    if isinstance(expert, dict):
        expert_summary = expert.get("summary") if isinstance(expert.get("summary"), dict) else expert
        expert_mean = _number(expert_summary.get("mean"), file, "expert.summary.mean", optional=True)
    protocol = data.get("protocol")
    return {
        "file": file,
        "mean": mean,
        "std": std,
        "ratio": _number(data.get("ratio"), file, "ratio", optional=True),
        "expert_mean": expert_mean,
        "episodes": len(episodes) if episodes else (summary or {}).get("episodes"),
        "protocol": protocol.get("name") if isinstance(protocol, dict) else protocol,
    }


# --------------------------------------------------------------------------- comparing runs


def _format_value(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ",".join(_format_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_format_value(v)}" for k, v in value.items()) + "}"
    return str(value)


def _format_choice(key: str, value) -> str:
    if key.endswith("_target_") and isinstance(value, str):
        return value.rsplit(".", 1)[-1]
    return _format_value(value)


def _differing_hydra_choices(configs: list[dict], records: list[dict]) -> list[dict]:
    """Per run, column -> shown value for the group options and overridden keys on which the runs differ.

    An overridden key shows the value the run used (its checkpoint's resolved config),
    also for runs that did not override it.
    """
    groups: dict[str, None] = {}
    keys: dict[str, None] = {}
    for record in records:
        groups.update(dict.fromkeys(record["choices"]))
        keys.update(dict.fromkeys(record["overrides"]))
    shown = []
    for config, record in zip(configs, records, strict=True):
        row = {g: _format_value(record["choices"][g]) if g in record["choices"] else MISSING for g in groups}
        for key in (k for k in keys if k not in groups):
            row[key] = _format_value(config[key]) if key in config else record["overrides"].get(key, MISSING)
        shown.append(row)
    columns = [k for k in shown[0] if len({row[k] for row in shown}) > 1] if shown else []
    return [{k: row[k] for k in columns} for row in shown]


def _differing_config_values(configs: list[dict]) -> list[dict]:
    """Per run, column -> shown value for the checkpoint config keys on which the runs differ, in config order.

    A node's ``_target_`` is shown under the node's name by its class name. A key that
    only some runs have, under a node whose ``_target_`` differs, is left out when it is
    implied by that target: every run with the same target has the same value
    (``head.classes.*`` of the ``ClassCodec`` runs against a ``RegressionCodec``).
    """
    keys: dict[str, None] = {}
    for config in configs:
        keys.update(dict.fromkeys(k for k in config if not _ignored(k)))
    differing = [k for k in keys if len({_format_choice(k, c[k]) if k in c else None for c in configs}) > 1]
    targets = [k for k in differing if k.endswith("_target_")]

    def implied(key: str) -> bool:
        if key.endswith("_target_") or all(key in c for c in configs):
            return False
        for target in targets:
            if key.startswith(target.removesuffix("_target_")):
                values: dict[str, set[str]] = {}
                for c in configs:
                    if key in c:
                        values.setdefault(_format_value(c.get(target)), set()).add(_format_value(c[key]))
                if all(len(v) == 1 for v in values.values()):
                    return True
        return False

    columns = [k for k in differing if not implied(k)]
    return [
        {
            (k.removesuffix("._target_") if k != "_target_" else k): _format_choice(k, c[k]) if k in c else MISSING
            for k in columns
        }
        for c in configs
    ]


def summarise(runs: Sequence[os.PathLike | str]) -> list[dict]:
    """One row per run, sorted by leaderboard score (best first, runs without one last).

    Each row holds ``run`` (Path), ``label`` (short name for plots), ``choices``
    (column -> shown value, the same columns for every row), ``choices_from``
    (``"hydra"`` or ``"checkpoint"``), ``leaderboard`` / ``leaderboard_std``,
    ``benchmark`` / ``benchmark_std``, ``ratio``, ``expert_mean``, ``train_seconds``,
    the ``summary`` and the ``reports`` (``eval/*.json`` by stem).
    Raises :class:`ReportError` naming the first unreadable or refused file.
    """
    runs = [Path(r) for r in runs]
    read = []
    for run in runs:
        summary = _read_summary(run)
        config = _read_checkpoint_config(run)
        _check_hydra_config(run)
        record = _read_hydra_record(run)
        reports = {f.stem: read_eval_report(f) for f in sorted((run / "eval").glob("*.json"))}
        read.append((run, summary, config, record, reports))
    configs, records = [r[2] for r in read], [r[3] for r in read]
    from_hydra = all(record is not None for record in records)
    all_choices = _differing_hydra_choices(configs, records) if from_hydra else _differing_config_values(configs)
    rows = []
    for (run, summary, _, _, reports), choices in zip(read, all_choices, strict=True):
        leaderboard, benchmark = reports.get("leaderboard"), reports.get("benchmark")
        if leaderboard is not None:
            lb_mean, lb_std = leaderboard["mean"], leaderboard["std"]
        elif summary["protocol"] == "leaderboard":
            lb_mean, lb_std = summary["score"], None
        else:
            lb_mean = lb_std = None
        ratio = next((r["ratio"] for r in (leaderboard, benchmark) if r is not None and r["ratio"] is not None), None)
        expert_mean = next(
            (r["expert_mean"] for r in (leaderboard, benchmark) if r is not None and r["expert_mean"] is not None), None
        )
        rows.append(
            {
                "run": run,
                "choices": choices,
                "choices_from": "hydra" if from_hydra else "checkpoint",
                "leaderboard": lb_mean,
                "leaderboard_std": lb_std,
                "benchmark": benchmark["mean"] if benchmark else None,
                "benchmark_std": benchmark["std"] if benchmark else None,
                "ratio": ratio,
                "expert_mean": expert_mean,
                "train_seconds": summary["train_seconds"],
                "summary": summary,
                "reports": reports,
            }
        )
    base = common_parent(runs) if runs else Path()
    for row in rows:
        path = Path(os.path.relpath(row["run"], base)).as_posix()
        label = ", ".join(f"{k}={v}" for k, v in row["choices"].items())
        row["label"] = label if label and len(label) <= MAX_LABEL else path
    labels = [row["label"] for row in rows]
    for row in rows:  # the same choices (a rerun): tell them apart by path
        if labels.count(row["label"]) > 1:
            row["label"] = Path(os.path.relpath(row["run"], base)).as_posix()

    def order(row: dict) -> tuple[bool, float]:
        score = row["leaderboard"]
        missing = score is None or not math.isfinite(score)
        return missing, 0.0 if missing else -score

    rows.sort(key=order)
    return rows


def common_parent(runs: Sequence[os.PathLike | str]) -> Path:
    """The deepest directory holding all ``runs`` (the report's default output directory)."""
    return Path(os.path.commonpath([str(Path(r).resolve().parent) for r in runs]))


# --------------------------------------------------------------------------- writing


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[dict], relative_to: os.PathLike | str | None = None) -> str:
    """The rows as a Markdown table; run paths relative to ``relative_to`` (default: their common parent)."""
    if not rows:
        return ""
    base = Path(relative_to) if relative_to is not None else common_parent([r["run"] for r in rows])
    columns = ["run", *rows[0]["choices"], "score (protocol)", "leaderboard", "benchmark", "× expert", "train s"]
    lines = ["| " + " | ".join(_cell(c) for c in columns) + " |", "|" + " --- |" * len(columns)]

    def number(value, spec: str) -> str:
        return MISSING if value is None or not math.isfinite(value) else format(value, spec)

    for row in rows:
        benchmark = (
            MISSING
            if row["benchmark"] is None
            else (
                number(row["benchmark"], ".1f")
                + ("" if row["benchmark_std"] is None else f" ± {number(row['benchmark_std'], '.1f')}")
            )
        )
        trained = row["summary"]
        score = f"{number(trained.get('score'), '.1f')} ({trained.get('protocol', MISSING)})"
        cells = [
            Path(os.path.relpath(row["run"], base)).as_posix(),
            *row["choices"].values(),
            score,
            number(row["leaderboard"], ".1f"),
            benchmark,
            number(row["ratio"], ".2f"),
            number(row["train_seconds"], ".0f"),
        ]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def _plotted(rows: Sequence[dict]) -> tuple[str, list[dict], str, str]:
    """What the plot shows: the leaderboard if any run has it, else the benchmark, else training scores."""
    for key, title in (("leaderboard", "course leaderboard"), ("benchmark", "benchmark")):
        shown = [r for r in rows if r[key] is not None]
        if shown:
            return key, shown, f"{key}_std", title
    protocols = sorted({r["summary"]["protocol"] for r in rows})
    return "score", list(rows), "", f"training-time score ({', '.join(protocols)})"


def write_report(
    runs: Sequence[os.PathLike | str], out: os.PathLike | str | None = None, name: str = "report"
) -> tuple[Path, Path]:
    """Write ``<out>/<name>.md`` and ``<out>/<name>.png`` for ``runs``; returns both paths.

    ``out`` defaults to the deepest directory holding all runs. Every run is read before
    anything is written, and both files are written atomically, so an unreadable run
    (:class:`ReportError`) leaves nothing behind.
    """
    runs = [Path(r).resolve() for r in runs]
    if not runs:
        raise ReportError("no runs to report on")
    rows = summarise(runs)
    return write_rows(rows, Path(out) if out is not None else common_parent(runs), name)


def write_rows(rows: Sequence[dict], out: os.PathLike | str, name: str = "report") -> tuple[Path, Path]:
    """Write the table and the plot of :func:`summarise`'s ``rows`` into ``out`` (both atomically)."""
    from carbc.reports.plots import score_comparison  # matplotlib only when a plot is drawn

    try:
        import matplotlib  # noqa: F401 - fail before anything is written
    except ImportError:
        raise ReportError(NO_MATPLOTLIB) from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md_path, png_path = out / f"{name}.md", out / f"{name}.png"
    key, shown, std_key, title = _plotted(rows)
    means = [r["summary"]["score"] if key == "score" else r[key] for r in shown]
    stds = [r[std_key] if std_key else None for r in shown]
    expert_mean = (
        None if key == "score" else next((r["expert_mean"] for r in shown if r["expert_mean"] is not None), None)
    )
    source = (
        "the config groups' options and the overridden values (from .hydra/)"
        if rows and rows[0]["choices_from"] == "hydra"
        else "the config values (from each checkpoint.pt)"
    )
    text = (
        f"# {name}\n\n{len(rows)} runs (paths relative to this file). Columns after run: {source} on "
        f"which the runs differ. score (protocol): the score "
        f"training printed, on the protocol it used; leaderboard: mean of "
        f"eval/leaderboard.json, else the training-time score when training scored the leaderboard protocol; "
        f"benchmark: mean ± std of eval/benchmark.json; × expert: the leaderboard (else benchmark) report's "
        f"ratio to the expert; train s: training seconds.\n\n{markdown_table(rows, relative_to=out)}"
    )
    tmp = out / f".{name}.md.{os.getpid()}.tmp"
    try:
        tmp.write_text(text)
        try:
            score_comparison(
                [r["label"] for r in shown], means, stds, png_path, expert_mean=expert_mean, title=f"{name}: {title}"
            )
        except ImportError:
            raise ReportError(NO_MATPLOTLIB) from None
        os.replace(tmp, md_path)  # the table last: it appears only with its plot
    finally:
        tmp.unlink(missing_ok=True)
    return md_path, png_path
