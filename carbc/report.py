"""``python -m carbc.report <dirs or globs>``: one table and one plot for many training runs.

A *run* is a directory holding ``checkpoint.pt`` and ``summary.json`` (what
``python -m carbc.train`` leaves). Each argument is a run, a directory searched
recursively for runs (a Hydra multirun sweep, ``experiments/``), or a glob
(``experiments/heads_*/*``, ``**`` allowed). For every run the report reads

* ``summary.json`` — the training-time score on its protocol and the training time;
* the resolved config — ``.hydra/config.yaml`` when present, else the one saved in
  ``checkpoint.pt`` (which is read in any case, so a broken checkpoint is caught);
* ``eval/*.json`` — evaluation reports, old (``mean`` + episodes) or new
  (``summary`` / ``expert`` / ``ratio``) format.

The Markdown table has one row per run and one column per config choice on which the
runs differ (``head``: ``ClassCodec`` vs ``RegressionCodec``, ``optimizer.lr``, ...),
then the course ``leaderboard`` score, the ``benchmark`` mean ± std, the ratio to the
expert and the training seconds; rows are sorted by leaderboard score. It is written
to ``<out>/<name>.md`` next to a bar plot ``<out>/<name>.png``; ``out`` defaults to the
deepest directory holding all the runs. Bad files end in one ``error:`` line, exit
code 2, and nothing written.

    python -m carbc.report experiments/train/multirun/2026-12-12_10-00-00
    python -m carbc.report 'experiments/heads_*/*' --out experiments --name heads
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import statistics
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["IGNORED_KEYS", "ReportError", "find_runs", "is_run", "main", "markdown_table", "read_eval_report",
           "summarise", "write_report"]

SUMMARY = "summary.json"
CHECKPOINT = "checkpoint.pt"
HYDRA_CONFIG = Path(".hydra") / "config.yaml"
# config keys (and everything under them) that are bookkeeping, not choices
IGNORED_KEYS = ("paths", "hydra", "task_name", "logger", "protocol", "data.store")
MISSING = "–"
NO_MATPLOTLIB = "the report's plot needs matplotlib, which is not installed; pip install matplotlib, then rerun"
MAX_LABEL = 60  # plot labels: the differing choices, or the run's path when they are longer


class ReportError(ValueError):
    """A run's file cannot be read; the message names it."""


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
    return {"score": _number(data["score"], file, "score"), "protocol": str(data.get("protocol", "")),
            "best_val_loss": _number(data.get("best_val_loss"), file, "best_val_loss", optional=True),
            "train_seconds": _number(data.get("train_seconds"), file, "train_seconds", optional=True),
            "total_seconds": _number(data.get("total_seconds"), file, "total_seconds", optional=True)}


def _read_checkpoint_config(run: Path) -> dict:
    file = run / CHECKPOINT
    try:
        checkpoint = torch.load(file, map_location="cpu", weights_only=True, mmap=True)
        config = checkpoint["config"]
    except Exception as error:  # noqa: BLE001 - torch raises many kinds for a broken file
        raise ReportError(f"{file} is not a readable carbc checkpoint ({type(error).__name__}: {error}); "
                          f"re-train or delete the run") from None
    if not isinstance(config, dict):
        raise ReportError(f"{file} holds no config dict; re-train or delete the run")
    return config


def _flatten_plain(value, prefix: str, out: dict) -> None:
    if isinstance(value, dict) and value:
        for key, child in value.items():
            _flatten_plain(child, f"{prefix}.{key}" if prefix else str(key), out)
    else:
        out[prefix] = value


def _flatten_omegaconf(node, prefix: str, fallback: dict, out: dict) -> None:
    """Flatten a loaded (unresolved) Hydra config, resolving leaf by leaf.

    A leaf whose interpolation cannot be resolved here (``${hydra:...}`` outside Hydra)
    takes the checkpoint's resolved value, else stays the raw interpolation string.
    """
    for key in node:
        dotted = f"{prefix}.{key}" if prefix else str(key)
        try:
            child = node[key]
            if isinstance(child, ListConfig):
                child = OmegaConf.to_container(child, resolve=True)
        except Exception:  # noqa: BLE001 - any resolution failure falls back
            child = fallback.get(dotted, OmegaConf.to_container(node, resolve=False)[key])
        if isinstance(child, DictConfig) and len(child):
            _flatten_omegaconf(child, dotted, fallback, out)
        else:
            out[dotted] = OmegaConf.to_container(child, resolve=False) if isinstance(child, DictConfig) else child


def _read_config(run: Path) -> dict:
    """The run's resolved config, flattened to dotted keys."""
    checkpoint_config: dict = {}
    _flatten_plain(_read_checkpoint_config(run), "", checkpoint_config)
    file = run / HYDRA_CONFIG
    if not file.is_file():
        return checkpoint_config
    try:
        loaded = OmegaConf.load(file)
    except Exception as error:  # noqa: BLE001 - YAML and OmegaConf errors alike
        raise ReportError(f"{file} is not a readable config ({type(error).__name__}: {error}); "
                          f"fix or delete it") from None
    if not isinstance(loaded, DictConfig):
        raise ReportError(f"{file} holds no config mapping; fix or delete it")
    flat: dict = {}
    _flatten_omegaconf(loaded, "", checkpoint_config, flat)
    return flat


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
    return {"file": file, "mean": mean, "std": std,
            "ratio": _number(data.get("ratio"), file, "ratio", optional=True), "expert_mean": expert_mean,
            "episodes": len(episodes) if episodes else (summary or {}).get("episodes"),
            "protocol": protocol.get("name") if isinstance(protocol, dict) else protocol}


# --------------------------------------------------------------------------- comparing runs


def _ignored(key: str) -> bool:
    return any(key == prefix or key.startswith(prefix + ".") for prefix in IGNORED_KEYS)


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


def _column_name(key: str) -> str:
    return key.removesuffix("._target_") if key != "_target_" else key


def _differing_choices(configs: list[dict]) -> list[str]:
    """The config keys on which the runs differ, in config order.

    A key that only some runs have, under a node whose ``_target_`` differs, is left out
    when it is implied by that target: every run with the same target has the same
    value (``head.classes.*`` of the ``ClassCodec`` runs against a ``RegressionCodec``).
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

    return [k for k in differing if not implied(k)]


def summarise(runs: Sequence[os.PathLike | str]) -> list[dict]:
    """One row per run, sorted by leaderboard score (best first, runs without one last).

    Each row holds ``run`` (Path), ``label`` (short name for plots), ``choices``
    (column -> shown value, the same columns for every row), ``leaderboard`` /
    ``leaderboard_std``, ``benchmark`` / ``benchmark_std``, ``ratio``, ``expert_mean``,
    ``train_seconds``, the ``summary`` and the ``reports`` (``eval/*.json`` by stem).
    Raises :class:`ReportError` naming the first unreadable file.
    """
    runs = [Path(r) for r in runs]
    read = []
    for run in runs:
        summary = _read_summary(run)
        config = _read_config(run)
        reports = {f.stem: read_eval_report(f) for f in sorted((run / "eval").glob("*.json"))}
        read.append((run, summary, config, reports))
    choice_keys = _differing_choices([config for _, _, config, _ in read])
    rows = []
    for run, summary, config, reports in read:
        choices = {_column_name(k): _format_choice(k, config[k]) if k in config else MISSING for k in choice_keys}
        leaderboard, benchmark = reports.get("leaderboard"), reports.get("benchmark")
        if leaderboard is not None:
            lb_mean, lb_std = leaderboard["mean"], leaderboard["std"]
        elif summary["protocol"] == "leaderboard":
            lb_mean, lb_std = summary["score"], None
        else:
            lb_mean = lb_std = None
        ratio = next((r["ratio"] for r in (leaderboard, benchmark) if r is not None and r["ratio"] is not None), None)
        expert_mean = next((r["expert_mean"] for r in (leaderboard, benchmark)
                            if r is not None and r["expert_mean"] is not None), None)
        rows.append({"run": run, "choices": choices, "leaderboard": lb_mean,
                     "leaderboard_std": lb_std, "benchmark": benchmark["mean"] if benchmark else None,
                     "benchmark_std": benchmark["std"] if benchmark else None, "ratio": ratio,
                     "expert_mean": expert_mean, "train_seconds": summary["train_seconds"], "summary": summary,
                     "reports": reports})
    base = _common_parent(runs) if runs else Path()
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


def _common_parent(runs: Sequence[Path]) -> Path:
    return Path(os.path.commonpath([str(Path(r).resolve().parent) for r in runs]))


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_table(rows: Sequence[dict], relative_to: os.PathLike | str | None = None) -> str:
    """The rows as a Markdown table; run paths relative to ``relative_to`` (default: their common parent)."""
    if not rows:
        return ""
    base = Path(relative_to) if relative_to is not None else _common_parent([r["run"] for r in rows])
    columns = ["run", *rows[0]["choices"], "score (protocol)", "leaderboard", "benchmark", "× expert", "train s"]
    lines = ["| " + " | ".join(_cell(c) for c in columns) + " |", "|" + " --- |" * len(columns)]

    def number(value, spec: str) -> str:
        return MISSING if value is None or not math.isfinite(value) else format(value, spec)

    for row in rows:
        benchmark = MISSING if row["benchmark"] is None else (
            number(row["benchmark"], ".1f") + ("" if row["benchmark_std"] is None
                                               else f" ± {number(row['benchmark_std'], '.1f')}"))
        trained = row["summary"]
        score = f"{number(trained.get('score'), '.1f')} ({trained.get('protocol', MISSING)})"
        cells = [Path(os.path.relpath(row["run"], base)).as_posix(), *row["choices"].values(), score,
                 number(row["leaderboard"], ".1f"), benchmark, number(row["ratio"], ".2f"),
                 number(row["train_seconds"], ".0f")]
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


def write_report(runs: Sequence[os.PathLike | str], out: os.PathLike | str | None = None,
                 name: str = "report") -> tuple[Path, Path]:
    """Write ``<out>/<name>.md`` and ``<out>/<name>.png`` for ``runs``; returns both paths.

    ``out`` defaults to the deepest directory holding all runs. Every run is read before
    anything is written, and both files are written atomically, so an unreadable run
    (:class:`ReportError`) leaves nothing behind.
    """
    runs = [Path(r).resolve() for r in runs]
    if not runs:
        raise ReportError("no runs to report on")
    rows = summarise(runs)
    return _write(rows, Path(out) if out is not None else _common_parent(runs), name)


def _write(rows: Sequence[dict], out: Path, name: str) -> tuple[Path, Path]:
    """Write the table and the plot of ``rows`` (both atomically)."""
    from carbc.reports.plots import score_comparison  # matplotlib only when a plot is drawn

    try:
        import matplotlib  # noqa: F401 - fail before anything is written
    except ImportError:
        raise ReportError(NO_MATPLOTLIB) from None
    out.mkdir(parents=True, exist_ok=True)
    md_path, png_path = out / f"{name}.md", out / f"{name}.png"
    key, shown, std_key, title = _plotted(rows)
    means = [r["summary"]["score"] if key == "score" else r[key] for r in shown]
    stds = [r[std_key] if std_key else None for r in shown]
    expert_mean = None if key == "score" else next(
        (r["expert_mean"] for r in shown if r["expert_mean"] is not None), None)
    text = (f"# {name}\n\n{len(rows)} runs (paths relative to this file). score (protocol): the score "
            f"training printed, on the protocol it used; leaderboard: mean of "
            f"eval/leaderboard.json, else the training-time score when training scored the leaderboard protocol; "
            f"benchmark: mean ± std of eval/benchmark.json; × expert: the leaderboard (else benchmark) report's "
            f"ratio to the expert; train s: training seconds.\n\n{markdown_table(rows, relative_to=out)}")
    tmp = out / f".{name}.md.{os.getpid()}.tmp"
    try:
        tmp.write_text(text)
        try:
            score_comparison([r["label"] for r in shown], means, stds, png_path, expert_mean=expert_mean,
                             title=f"{name}: {title}")
        except ImportError:
            raise ReportError(NO_MATPLOTLIB) from None
        os.replace(tmp, md_path)  # the table last: it appears only with its plot
    finally:
        tmp.unlink(missing_ok=True)
    return md_path, png_path


# --------------------------------------------------------------------------- command line


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m carbc.report <dirs or globs> [--out DIR] [--name NAME]``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m carbc.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="run directories, directories holding runs, or globs")
    parser.add_argument("--out", default=None, help="output directory (default: the runs' common parent)")
    parser.add_argument("--name", default="report", help="file name stem of the .md and .png (default: report)")
    args = parser.parse_args(argv)
    runs = find_runs(args.paths)
    if not runs:
        print(f"error: no training runs (directories with {CHECKPOINT} and {SUMMARY}) found in "
              f"{', '.join(args.paths)}; pass run directories, a sweep directory or a glob", file=sys.stderr)
        return 2
    try:
        rows = summarise(runs)
        out = Path(args.out) if args.out is not None else _common_parent(runs)
        md_path, png_path = _write(rows, out, args.name)
    except ReportError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"error: cannot write the report to {out} ({error}); pick another --out", file=sys.stderr)
        return 2
    print(markdown_table(rows, relative_to=out), end="")
    print(f"wrote {md_path}\nwrote {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
