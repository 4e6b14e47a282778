"""PNG figures of a run: learning curves, per-seed scores, confusion matrices, action histograms.

Every figure is drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, so
nothing touches pyplot's global state (no backend switch, no open-figure registry, safe
in worker processes and on headless machines). Every function writes its PNG
atomically (:func:`carbc.files.atomic_path`: a hidden temporary file beside the target,
then ``os.replace``; on any error the temporary file is removed and the error re-raised),
creates parent directories, and returns the path it wrote.

Inputs are the run directory's own files:

- ``metrics/scalars/<split>/<name>.csv``: TorchRL's ``CSVLogger`` output, one
  ``step,value`` line per logged value, no header; ``split`` is ``train``, ``val`` or
  ``eval``. See :func:`read_scalars`.
- ``eval/<protocol>.json``: an evaluation report (``protocol``, ``policy``, ``summary``,
  ``expert``, ``ratio``, ``episodes``). See :func:`score_bars`.

``read_scalars`` and ``confusion_counts`` need only numpy; the figures need matplotlib,
imported on first use.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from carbc.files import atomic_path
from carbc.sim.actions import ACTION_HIGH, ACTION_LOW, ACTION_NAMES

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "ACTION_BOUNDS",
    "ACTION_NAMES",
    "SPLITS",
    "action_histograms",
    "confusion_counts",
    "confusion_matrix",
    "dagger_curve",
    "learning_curves",
    "read_scalars",
    "rounds_curve",
    "score_bars",
    "score_comparison",
    "style_disagreement",
]

SPLITS = ("train", "val", "eval")
"""Known metric splits, in the order they are read and drawn (others follow, sorted)."""

ACTION_BOUNDS = tuple(zip(ACTION_LOW, ACTION_HIGH, strict=True))  # (low, high) of steer, gas, brake

SCALARS_DIR = Path("metrics") / "scalars"
_SPLIT_STYLE = {"train": {"color": "tab:blue"}, "val": {"color": "tab:orange"}, "eval": {"color": "tab:green"}}
_DPI = 100

Series = tuple[np.ndarray, np.ndarray]


# --------------------------------------------------------------------------- reading


def _parse_step(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        value = float(text)  # "50.0" from a logger given a float step; anything else raises
        if not value.is_integer():
            raise
        return int(value)


def _read_csv(path: Path) -> Series | None:
    """``(steps, values)`` of one CSVLogger file, sorted by step; ``None`` if it holds no rows."""
    rows: dict[int, float] = {}
    with path.open() as f:
        for number, line in enumerate(f, start=1):
            line = line.strip()
            if not line:
                continue
            parts = line.split(",")
            try:
                if len(parts) != 2:
                    raise ValueError
                step, value = _parse_step(parts[0]), float(parts[1])
            except ValueError:
                raise ValueError(
                    f"{path} line {number}: expected 'step,value' (e.g. '50,0.625'), got {line!r}; "
                    "fix or delete that line"
                ) from None
            rows[step] = value  # a resumed run appends again from its last checkpoint: the later value wins
    if not rows:
        return None
    steps = np.fromiter(sorted(rows), dtype=np.int64, count=len(rows))
    values = np.array([rows[int(s)] for s in steps], dtype=np.float64)
    return steps, values


def _split_order(split: str) -> tuple[int, str]:
    return (SPLITS.index(split), "") if split in SPLITS else (len(SPLITS), split)


def read_scalars(run_dir: str | os.PathLike) -> dict[str, dict[str, Series]]:
    """A run's logged scalars: ``{split: {name: (steps, values)}}``.

    Reads ``<run_dir>/metrics/scalars/<split>/<name>.csv`` (TorchRL ``CSVLogger``: lines
    ``step,value``, no header). ``steps`` is an int64 array sorted ascending, ``values``
    the matching float64 array. Where a step was logged twice (a resumed run logs again
    from its last checkpoint) the later line wins. Empty files are skipped, and so are
    splits left with no series; names nested below a split keep their ``/``. Splits are
    ordered ``train``, ``val``, ``eval``, then any others by name; names within a split
    by name. A run without the folder gives ``{}``.

    Raises:
        ValueError: a line that is not ``step,value``, naming the file and line number.
    """
    root = Path(run_dir) / SCALARS_DIR
    if not root.is_dir():
        return {}
    out: dict[str, dict[str, Series]] = {}
    for split_dir in sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: _split_order(p.name)):
        series: dict[str, Series] = {}
        for path in sorted(split_dir.rglob("*.csv")):
            data = _read_csv(path)
            if data is not None:
                series[path.relative_to(split_dir).with_suffix("").as_posix()] = data
        if series:
            out[split_dir.name] = series
    return out


def _metric_names(scalars: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Every metric name across splits: ``loss_*`` first, then the rest, each group sorted."""
    names = {name for series in scalars.values() for name in series}
    return sorted(names, key=lambda n: (not n.startswith("loss"), n))


# --------------------------------------------------------------------------- figure plumbing


def _figure(width: float, height: float) -> Figure:
    """A bare Agg figure, not registered with pyplot."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("carbc.reports.plots needs matplotlib to draw figures: pip install matplotlib") from exc
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out: str | os.PathLike) -> Path:
    """Write ``fig`` to ``out`` as PNG, atomically, and release the figure."""
    out = Path(out)
    try:
        with atomic_path(out) as tmp:
            fig.savefig(tmp, format="png", dpi=_DPI)
    finally:
        fig.clear()
    return out


@contextmanager
def _drawing(width: float, height: float, out: str | os.PathLike) -> Iterator[Figure]:
    """``with _drawing(w, h, out) as fig:`` draw on ``fig``; it is saved to ``out`` on exit."""
    fig = _figure(width, height)
    try:
        yield fig
    except BaseException:
        fig.clear()
        raise
    _save(fig, out)


def _array(x: Any, dtype: Any = None) -> np.ndarray:
    """A numpy copy of a numpy array, torch tensor (any device, with or without grad) or sequence."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


# --------------------------------------------------------------------------- figures


def learning_curves(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Learning curves of a run: one subplot per metric, its splits overlaid.

    Metrics are those of :func:`read_scalars`; ``loss_*`` subplots come first, then the
    rest by name. Within a subplot, the train, val (and eval) series of that name are
    drawn against the optimizer step, with a legend. ``lr`` is drawn on a log axis.

    Args:
        run_dir: the run directory (holding ``metrics/scalars``).
        out: the PNG to write; default ``<run_dir>/plots/learning_curves.png``.

    Returns:
        The path written.

    Raises:
        ValueError: the run has no scalars (or a CSV line is malformed, see :func:`read_scalars`).
    """
    run_dir = Path(run_dir)
    out = run_dir / "plots" / "learning_curves.png" if out is None else Path(out)
    scalars = read_scalars(run_dir)
    if not scalars:
        raise ValueError(
            f"{run_dir} has no metrics under {SCALARS_DIR.as_posix()}; train it first "
            "(python -m carbc.train) or pass a run directory that has been trained with the CSV logger"
        )
    names = _metric_names(scalars)
    ncols = min(3, len(names))
    nrows = math.ceil(len(names) / ncols)
    with _drawing(4.2 * ncols, 3.0 * nrows + 0.4, out) as fig:
        axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
        for ax, name in zip(axes, names, strict=False):
            for split, series in scalars.items():
                if name not in series:
                    continue
                steps, values = series[name]
                few = len(steps) <= 20
                ax.plot(
                    steps,
                    values,
                    label=split,
                    marker="o" if few else None,
                    markersize=3,
                    linewidth=1.2,
                    **_SPLIT_STYLE.get(split, {}),
                )
            if name == "lr" and all(np.all(s[name][1] > 0) for s in scalars.values() if name in s):
                ax.set_yscale("log")
            ax.set_title(name)
            ax.set_xlabel("optimizer step")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
        for ax in axes[len(names) :]:
            ax.set_visible(False)
        fig.suptitle(f"learning curves: {run_dir.name or run_dir}")
    return out


def _summary_mean(summary: Mapping[str, Any] | None, fallback: Sequence[float]) -> float | None:
    if summary is not None and summary.get("mean") is not None:
        return float(summary["mean"])
    return float(np.mean(fallback)) if len(fallback) else None


def score_bars(report: Mapping[str, Any], out: str | os.PathLike) -> Path:
    """Per-seed rewards of an evaluation report, policy beside expert.

    One group per episode (x labels = seeds): the policy's reward, and the expert's
    reward on the same seed where ``expert_reward`` is not null. Horizontal lines mark
    the policy's and the expert's mean (from the report's summaries, else the episodes);
    the title names the protocol, both means and the ratio.

    Args:
        report: the dict of an ``eval/<protocol>.json`` report.
        out: the PNG to write.

    Returns:
        The path written.

    Raises:
        ValueError: the report has no episodes.
    """
    episodes = list(report.get("episodes") or [])
    if not episodes:
        raise ValueError("the evaluation report has no episodes to plot; run carbc.evaluate again")
    protocol = report.get("protocol") or {}
    name = protocol.get("name", "evaluation") if isinstance(protocol, Mapping) else str(protocol)
    policy = str(report.get("policy") or "policy")
    seeds = [str(e.get("seed", i)) for i, e in enumerate(episodes)]
    rewards = np.array([float(e["reward"]) for e in episodes])
    expert = np.array([np.nan if e.get("expert_reward") is None else float(e["expert_reward"]) for e in episodes])
    has_expert = ~np.isnan(expert)

    policy_mean = _summary_mean(report.get("summary"), rewards)
    expert_report = report.get("expert") or {}
    expert_mean = _summary_mean(expert_report.get("summary"), expert[has_expert])
    ratio = report.get("ratio")

    n = len(episodes)
    x = np.arange(n)
    width = 0.4 if has_expert.any() else 0.7
    shift = width / 2 if has_expert.any() else 0.0
    title = [f"{name}: {policy} mean {policy_mean:.1f}"]
    if expert_mean is not None:
        title.append(f"expert mean {expert_mean:.1f}")
    if ratio is not None:
        title.append(f"ratio {float(ratio):.2f}")

    with _drawing(min(max(6.0, 0.45 * n + 2.0), 30.0), 4.2, out) as fig:
        ax = fig.subplots()
        ax.bar(x - shift, rewards, width, label=policy, color="tab:blue")
        if has_expert.any():
            ax.bar(x[has_expert] + shift, expert[has_expert], width, label="expert", color="tab:gray")
        ax.axhline(policy_mean, color="tab:blue", linestyle="--", linewidth=1.2, label=f"{policy} mean")
        if expert_mean is not None:
            ax.axhline(expert_mean, color="black", linestyle=":", linewidth=1.2, label="expert mean")
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_xticks(x, seeds, **({"rotation": 90, "fontsize": "small"} if n > 15 else {}))
        ax.set_xlabel("seed")
        ax.set_ylabel("episode reward")
        ax.set_title(", ".join(title))
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize="small", loc="best")
    return Path(out)


def confusion_counts(true: Any, predicted: Any, n: int) -> np.ndarray:
    """Confusion counts of two class-index arrays: ``[n, n]`` int64, rows = true, columns = predicted.

    ``true`` and ``predicted`` are integer class indices in ``[0, n)`` of the same length
    (numpy arrays, torch tensors or sequences; any shape, flattened).

    Raises:
        ValueError: lengths differ, values are not integers, or an index lies outside ``[0, n)``.
    """
    t = _array(true).ravel()
    p = _array(predicted).ravel()
    if t.shape != p.shape:
        raise ValueError(f"true and predicted classes differ in length ({t.size} vs {p.size})")
    for label, a in (("true", t), ("predicted", p)):
        if a.size and not (
            np.issubdtype(a.dtype, np.integer)
            or np.issubdtype(a.dtype, np.bool_)
            or (np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a)))
        ):
            raise ValueError(f"{label} classes must be integer class indices, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= n):
            raise ValueError(f"{label} classes must lie in [0, {n}), got values in [{a.min()}, {a.max()}]")
    t, p = t.astype(np.int64), p.astype(np.int64)
    return np.bincount(t * n + p, minlength=n * n).reshape(n, n)


def confusion_matrix(
    true_classes: Any,
    predicted_classes: Any,
    class_names: Sequence[str],
    out: str | os.PathLike,
    title: str = "policy vs expert action classes",
) -> Path:
    """A confusion matrix of action classes: rows = expert (true) class, columns = policy class.

    Cells print the counts; their colour is the count's share of its row (what the
    policy does when the expert takes that class), so rare classes stay readable.
    The title adds the overall agreement (trace / total).

    Args:
        true_classes: the expert's class index per sample (numpy or torch, integers).
        predicted_classes: the policy's class index per sample.
        class_names: one name per class, in index order (both axes).
        out: the PNG to write.
        title: the figure title.

    Returns:
        The path written.
    """
    names = [str(c) for c in class_names]
    n = len(names)
    if n == 0:
        raise ValueError("class_names is empty; pass one name per action class")
    counts = confusion_counts(true_classes, predicted_classes, n)
    rows = counts.sum(axis=1, keepdims=True)
    share = np.divide(counts, rows, out=np.zeros(counts.shape, dtype=np.float64), where=rows > 0)
    total = int(counts.sum())
    agreement = f"agreement {np.trace(counts) / total:.1%} of {total}" if total else "no samples"
    side = max(4.5, 0.7 * n + 2.5)
    with _drawing(side + 1.0, side, out) as fig:
        ax = fig.subplots()
        image = ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0)
        fontsize = "small" if n <= 10 else "x-small"
        for i in range(n):
            for j in range(n):
                ax.text(
                    j,
                    i,
                    str(counts[i, j]),
                    ha="center",
                    va="center",
                    fontsize=fontsize,
                    color="white" if share[i, j] > 0.5 else "black",
                )
        ax.set_xticks(np.arange(n), names, rotation=45 if n > 4 else 0, ha="right" if n > 4 else "center")
        ax.set_yticks(np.arange(n), names)
        ax.set_xlabel("policy class")
        ax.set_ylabel("expert class")
        ax.set_title(f"{title} ({agreement})")
        fig.colorbar(image, ax=ax, label="share of the expert class (row)")
    return Path(out)


def _actions(actions: Any, label: str) -> np.ndarray:
    a = _array(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{label} actions must have shape [N, 3] (steer, gas, brake), got {list(a.shape)}")
    if a.shape[0] == 0:
        raise ValueError(f"{label} actions are empty; nothing to plot")
    return a


def action_histograms(policy_actions: Any, expert_actions: Any, out: str | os.PathLike, bins: int = 40) -> Path:
    """Histograms of steer, gas and brake, the policy's overlaid on the expert's.

    Both use the same ``bins`` bins over the action bounds (steer ``[-1, 1]``, gas and
    brake ``[0, 1]``; values outside are counted in the edge bins), and the y axis is
    the share of each driver's steps, so the two compare even when their counts differ.

    Args:
        policy_actions: ``[N, 3]`` actions of the policy (numpy or torch).
        expert_actions: ``[M, 3]`` actions of the expert.
        out: the PNG to write.
        bins: bins per component.

    Returns:
        The path written.
    """
    policy = _actions(policy_actions, "policy")
    expert = _actions(expert_actions, "expert")
    with _drawing(12.0, 3.6, out) as fig:
        axes = fig.subplots(1, 3)
        for k, (ax, name, (lo, hi)) in enumerate(zip(axes, ACTION_NAMES, ACTION_BOUNDS, strict=False)):
            edges = np.linspace(lo, hi, bins + 1)
            for data, label, color in (
                (expert, f"expert (N={len(expert)})", "tab:gray"),
                (policy, f"policy (N={len(policy)})", "tab:blue"),
            ):
                values = np.clip(data[:, k], lo, hi)
                ax.hist(
                    values,
                    bins=edges,
                    weights=np.full(len(values), 1.0 / len(values)),
                    histtype="stepfilled",
                    alpha=0.45,
                    color=color,
                    edgecolor=color,
                    label=label,
                )
            ax.set_xlim(lo, hi)
            ax.set_title(name)
            ax.set_xlabel(name)
            ax.set_ylabel("share of steps")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
        fig.suptitle("actions: policy vs expert")
    return Path(out)


def score_comparison(
    labels: Sequence[str],
    means: Sequence[float],
    stds: Sequence[float | None],
    out: str | os.PathLike,
    expert_mean: float | None = None,
    title: str = "mean score per run",
) -> Path:
    """Horizontal bars comparing runs' mean scores, first label on top.

    Error bars show ``stds`` where given (``None`` draws none); a vertical line marks
    ``expert_mean`` when given. Each bar is labelled with its mean.

    Args:
        labels: one label per run.
        means: mean score per run.
        stds: standard deviation per run, or ``None`` for a run without one.
        out: the PNG to write.
        expert_mean: the expert's mean score on the same protocol, if known.
        title: the figure title.

    Returns:
        The path written.

    Raises:
        ValueError: no runs, or the three lists differ in length.
    """
    labels = [str(label) for label in labels]
    n = len(labels)
    if n == 0:
        raise ValueError("score_comparison needs at least one run")
    if len(means) != n or len(stds) != n:
        raise ValueError(f"labels, means and stds differ in length ({n}, {len(means)}, {len(stds)})")
    y = np.arange(n)
    mean = np.array(means, dtype=np.float64)
    has_std = np.array([s is not None for s in stds])
    std = np.array([0.0 if s is None else float(s) for s in stds])
    longest = max(len(label) for label in labels)
    with _drawing(min(6.0 + 0.08 * longest, 14.0), max(2.5, 0.45 * n + 1.5), out) as fig:
        ax = fig.subplots()
        ax.barh(y, mean, height=0.6, color="tab:blue")
        if has_std.any():
            ax.errorbar(
                mean[has_std], y[has_std], xerr=std[has_std], fmt="none", ecolor="black", capsize=3, linewidth=1.0
            )
        for yi, m, s in zip(y, mean, std, strict=False):
            ax.annotate(
                f"{m:.1f}",
                (m + s if m >= 0 else m - s, yi),
                xytext=(4 if m >= 0 else -4, 0),
                textcoords="offset points",
                va="center",
                ha="left" if m >= 0 else "right",
                fontsize="small",
            )
        if expert_mean is not None:
            ax.axvline(
                float(expert_mean),
                color="black",
                linestyle="--",
                linewidth=1.2,
                label=f"expert mean {float(expert_mean):.1f}",
            )
            ax.legend(fontsize="small", loc="lower right")
        ax.axvline(0.0, color="black", linewidth=0.6)
        ax.set_yticks(y, labels)
        ax.invert_yaxis()
        ax.margins(x=0.12)
        ax.set_xlabel("mean score")
        ax.set_title(title)
        ax.grid(True, axis="x", alpha=0.3)
    return Path(out)


def dagger_curve(record: Mapping[str, Any], out: str | os.PathLike) -> Path:
    """Score per DAgger round (policy) beside the expert's score, labelled frames on a second axis.

    Args:
        record: ``dagger.json`` of a DAgger run: ``rounds`` (``round``, ``score``,
            ``labelled_frames``), ``expert_score`` and ``protocol``.
        out: the PNG to write.
    """
    name = "HG-DAgger" if record.get("labels") == "takeover" else "DAgger"
    # HG-DAgger's labelled frames are the takeover steps
    return rounds_curve(record, out, f"{name} round", ("labelled_frames", "labelled frames (cumulative)"))


def rounds_curve(record: Mapping[str, Any], out: str | os.PathLike, what: str, bars: tuple[str, str]) -> Path:
    """Score per round (policy) beside the expert's score, one count per round as bars on a second axis.

    Args:
        record: ``rounds`` (``round``, ``score``, the bars' key, and ``gain`` where recorded: its
            ``stderr`` is the round's error bar), ``expert_score`` and ``protocol``.
        out: the PNG to write.
        what: the x axis (``DAgger round``); the title is its score per round.
        bars: ``(key, label)`` of the per-round count drawn as bars.
    """
    rounds = list(record.get("rounds") or [])
    if not rounds:
        raise ValueError(f"the record has no rounds to plot ({what})")
    x = np.array([r["round"] for r in rounds])
    key, label = bars
    with _drawing(6.5, 4.0, out) as fig:
        ax = fig.subplots()
        # each round's error bar: the standard error of its gain over round 0, seed by seed
        spread = [(r.get("gain") or {}).get("stderr") or 0.0 for r in rounds]
        scores = [r["score"] for r in rounds]
        ax.errorbar(x, scores, yerr=spread, marker="o", color="tab:blue", capsize=3, label="policy (± paired s.e.)")
        if record.get("expert_score") is not None:
            ax.axhline(float(record["expert_score"]), color="tab:orange", linestyle="--", label="expert")
        ax.set_xlabel(what)
        ax.set_ylabel(f"score ({record.get('protocol', 'protocol')})")
        ax.set_xticks(x)
        ax.grid(alpha=0.3)
        counts = ax.twinx()
        counts.bar(x, [r[key] for r in rounds], alpha=0.2, color="gray", label=label)
        counts.set_ylabel(label)
        lines, labels = ax.get_legend_handles_labels()
        patches, patch_labels = counts.get_legend_handles_labels()
        ax.legend(lines + patches, labels + patch_labels, loc="best", fontsize="small")
        ax.set_zorder(counts.get_zorder() + 1)
        ax.patch.set_visible(False)
        fig.suptitle(f"{what.split()[0]}: score per round")
    return Path(out)


def style_disagreement(frames: Sequence[Mapping[str, Any]], out: str | os.PathLike) -> Path:
    """Frames where the demonstrators' styles disagree: what they did, what regression and the mixture do.

    Args:
        frames: one mapping per frame: ``pixels`` uint8 ``[96, 96, 3]``, ``step``,
            ``styles`` ``{name: steer}`` (each style's demonstrated steering for that
            state), optionally ``regression`` (steer) and ``mixture``
            (``weights [K]``, ``means [K]``, ``stds [K]``: the steering components).
        out: the PNG to write.
    """
    if not frames:
        raise ValueError("no frames to draw")
    steer = np.linspace(-1.0, 1.0, 401)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    with _drawing(9.0, 2.3 * len(frames), out) as fig:
        axes = fig.subplots(len(frames), 2, squeeze=False, width_ratios=[1, 3])
        for (image_ax, ax), frame in zip(axes, frames, strict=True):
            image_ax.imshow(_array(frame["pixels"], np.uint8))
            image_ax.set_title(f"step {frame['step']}", fontsize="small")
            image_ax.axis("off")
            mixture = frame.get("mixture")
            if mixture is not None:
                weights, means, stds = (_array(mixture[k], float) for k in ("weights", "means", "stds"))
                density = (
                    weights[:, None]
                    * np.exp(-0.5 * ((steer[None] - means[:, None]) / stds[:, None]) ** 2)
                    / (stds[:, None] * math.sqrt(2 * math.pi))
                ).sum(0)
                ax.fill_between(
                    steer, density / density.max(), color="tab:red", alpha=0.15, label="mixture density (scaled)"
                )
                ax.errorbar(means, 0.5 * np.ones_like(means), xerr=stds, fmt="none", ecolor="tab:red", alpha=0.6)
                ax.scatter(
                    means,
                    0.5 * np.ones_like(means),
                    s=20 + 300 * weights,
                    color="tab:red",
                    label="mixture components (size = weight)",
                    zorder=3,
                )
            for colour, (name, value) in zip(colours, frame["styles"].items(), strict=False):
                ax.axvline(float(value), color=colour, linewidth=2, label=f"demonstrated: {name}")
            if frame.get("regression") is not None:
                ax.axvline(float(frame["regression"]), color="black", linestyle="--", label="regression (MSE)")
            ax.set_xlim(-1, 1)
            ax.set_ylim(0, 1.05)
            ax.set_yticks([])
            ax.set_xlabel("steer (left < 0 < right)")
        handles, labels = axes[0, 1].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize="small")
        fig.suptitle("Where the demonstrators' styles disagree")
    return Path(out)
