"""carbc.reports.plots on real files: a hand-written CSVLogger metrics tree, eval reports, PNGs read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from carbc.reports.plots import (
    _metric_names,
    action_histograms,
    confusion_counts,
    confusion_matrix,
    learning_curves,
    read_scalars,
    score_bars,
    score_comparison,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

# TorchRL CSVLogger files, exactly as it writes them: "step,value\n", no header. Some rows
# out of order, and step 100 of train/loss_ce logged twice (a resumed run appends again).
METRICS = {
    "train/loss_ce.csv": "50,0.9\n150,0.5\n100,0.8\n100,0.7\n",
    "train/accuracy.csv": "50,0.25\n100,0.5\n150,0.625\n",
    "train/lr.csv": "50,0.001\n100,0.0005\n150,0.00025\n",
    "train/empty.csv": "",
    "val/loss_ce.csv": "100,0.75\n150,0.6\n",
    "val/accuracy.csv": "100,0.5\n150,0.5625\n",
    "val/error_steer.csv": "150,nan\n",
    "eval/score.csv": "150,635.5\n",
}


def write_run(root: Path, files: dict[str, str] = METRICS) -> Path:
    run = root / "run"
    for name, text in files.items():
        path = run / "metrics" / "scalars" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return run


def report(expert: bool = True) -> dict:
    seeds = list(range(1000, 1010))
    rewards = [612.3, 700.0, 300.2, 650.0, 800.0, -20.5, 640.0, 655.0, 690.0, 720.0]
    experts = [790.1, 810.0, None, 805.5, 820.0, 799.0, 801.0, 812.0, 795.0, 808.0] if expert else [None] * 10
    summary = {
        "mean": float(np.mean(rewards)),
        "std": float(np.std(rewards)),
        "min": min(rewards),
        "median": float(np.median(rewards)),
        "max": max(rewards),
        "lap_share": 0.0,
        "grass_share": 0.01,
        "episodes": 10,
    }
    known = [e for e in experts if e is not None]
    return {
        "protocol": {"name": "leaderboard", "max_steps": 600, "seeds": seeds},
        "policy": "run",
        "summary": summary,
        "expert": {"summary": {**summary, "mean": float(np.mean(known))}} if expert else None,
        "ratio": summary["mean"] / float(np.mean(known)) if expert else None,
        "episodes": [
            {
                "seed": s,
                "reward": r,
                "steps": 600,
                "terminated": False,
                "lap_finished": False,
                "grass_steps": 3,
                "expert_reward": e,
            }
            for s, r, e in zip(seeds, rewards, experts, strict=False)
        ],
    }


def check_png(path: Path) -> None:
    """A complete PNG, readable, larger than 100x100, with no temporary file left beside it."""
    import matplotlib.image as mpimg

    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not list(path.parent.glob("*.tmp.png"))


def no_open_figures() -> bool:
    from matplotlib._pylab_helpers import Gcf

    return Gcf.get_num_fig_managers() == 0


# ---------------------------------------------------------------- reading (numpy only)


def test_read_scalars_parses_the_tree_exactly(tmp_path):
    scalars = read_scalars(write_run(tmp_path))
    assert list(scalars) == ["train", "val", "eval"]
    assert sorted(scalars["train"]) == ["accuracy", "loss_ce", "lr"]  # the empty file is skipped
    assert sorted(scalars["val"]) == ["accuracy", "error_steer", "loss_ce"]
    steps, values = scalars["train"]["loss_ce"]
    assert steps.dtype == np.int64 and values.dtype == np.float64
    np.testing.assert_array_equal(steps, [50, 100, 150])
    np.testing.assert_array_equal(values, [0.9, 0.7, 0.5])  # sorted; the later line for step 100 wins
    np.testing.assert_array_equal(scalars["train"]["lr"][1], [0.001, 0.0005, 0.00025])
    np.testing.assert_array_equal(scalars["val"]["accuracy"][0], [100, 150])
    np.testing.assert_array_equal(scalars["val"]["accuracy"][1], [0.5, 0.5625])
    assert np.isnan(scalars["val"]["error_steer"][1][0])
    np.testing.assert_array_equal(scalars["eval"]["score"][0], [150])
    np.testing.assert_array_equal(scalars["eval"]["score"][1], [635.5])


def test_metric_order_puts_losses_first(tmp_path):
    names = _metric_names(read_scalars(write_run(tmp_path)))
    assert names == ["loss_ce", "accuracy", "error_steer", "lr", "score"]


def test_read_scalars_without_metrics_is_empty(tmp_path):
    assert read_scalars(tmp_path) == {}
    assert read_scalars(write_run(tmp_path, {"train/loss_ce.csv": ""})) == {}


@pytest.mark.parametrize("bad", ["100;0.7", "step,value", "100,0.7,1", "100,abc", "1.5,0.2"])
def test_malformed_line_names_file_and_line(tmp_path, bad):
    run = write_run(tmp_path, {"train/loss_ce.csv": f"50,0.9\n\n{bad}\n", "val/loss_ce.csv": "50,1.0\n"})
    with pytest.raises(ValueError, match=r"loss_ce\.csv line 3") as info:
        read_scalars(run)
    assert "train" in str(info.value)


def test_confusion_counts_matches_a_hand_count():
    true = np.array([0, 0, 1, 2, 2, 2, 1, 0])
    predicted = np.array([0, 1, 1, 2, 0, 2, 1, 0])
    expected = np.array([[2, 1, 0], [0, 2, 0], [1, 0, 2]])
    counts = confusion_counts(true, predicted, 3)
    np.testing.assert_array_equal(counts, expected)
    assert counts.dtype == np.int64
    np.testing.assert_array_equal(confusion_counts(torch.from_numpy(true), torch.from_numpy(predicted), 3), expected)
    np.testing.assert_array_equal(confusion_counts(true, predicted, 4)[:3, :3], expected)  # an unused class
    np.testing.assert_array_equal(confusion_counts([], [], 2), np.zeros((2, 2)))


def test_confusion_counts_rejects_bad_input():
    with pytest.raises(ValueError, match="differ in length"):
        confusion_counts([0, 1], [0], 2)
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        confusion_counts([0, 2], [0, 1], 2)
    with pytest.raises(ValueError, match="integer"):
        confusion_counts([0.5, 1.0], [0, 1], 2)


def test_learning_curves_on_an_empty_run_raises(tmp_path):
    (tmp_path / "run" / "metrics" / "scalars" / "train").mkdir(parents=True)
    (tmp_path / "run" / "metrics" / "scalars" / "train" / "loss_ce.csv").write_text("")
    for run in (tmp_path / "run", tmp_path / "missing"):
        with pytest.raises(ValueError, match="has no metrics under metrics/scalars"):
            learning_curves(run)
    assert not (tmp_path / "run" / "plots").exists()


def test_bad_figure_inputs_raise_before_writing(tmp_path):
    with pytest.raises(ValueError, match="no episodes"):
        score_bars({**report(), "episodes": []}, tmp_path / "bars.png")
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        action_histograms(np.zeros((5, 2)), np.zeros((5, 3)), tmp_path / "actions.png")
    with pytest.raises(ValueError, match="empty"):
        action_histograms(np.zeros((0, 3)), np.zeros((5, 3)), tmp_path / "actions.png")
    with pytest.raises(ValueError, match="differ in length"):
        score_comparison(["a", "b"], [1.0], [None, None], tmp_path / "compare.png")
    with pytest.raises(ValueError, match="at least one run"):
        score_comparison([], [], [], tmp_path / "compare.png")
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        confusion_matrix([0, 1, 2], [0, 1, 1], ["a", "b"], tmp_path / "cm.png")
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- figures (need matplotlib)


@pytest.fixture
def plots():
    pytest.importorskip("matplotlib")
    import carbc.reports.plots

    yield carbc.reports.plots
    assert no_open_figures()  # nothing went through pyplot's registry


def test_learning_curves_default_path(tmp_path, plots):
    run = write_run(tmp_path)
    path = plots.learning_curves(run)
    assert path == run / "plots" / "learning_curves.png"
    check_png(path)


def test_learning_curves_explicit_out_and_single_split(tmp_path, plots):
    run = write_run(tmp_path, {"train/loss_mse.csv": "10,1.0\n20,0.5\n"})
    path = plots.learning_curves(run, tmp_path / "figs" / "curves.png")
    assert path == tmp_path / "figs" / "curves.png"
    check_png(path)


@pytest.mark.parametrize("expert", [True, False])
def test_score_bars(tmp_path, plots, expert):
    path = plots.score_bars(report(expert), tmp_path / "plots" / "leaderboard.png")
    check_png(path)


def test_confusion_matrix(tmp_path, plots):
    g = np.random.default_rng(0)
    true = g.integers(0, 5, 300)
    predicted = np.where(g.random(300) < 0.7, true, g.integers(0, 5, 300))
    names = ["left", "right", "gas", "brake", "none"]
    check_png(plots.confusion_matrix(true, predicted, names, tmp_path / "cm.png"))
    check_png(
        plots.confusion_matrix(
            torch.from_numpy(true), torch.from_numpy(predicted), names, tmp_path / "cm_torch.png", title="validation"
        )
    )


def test_action_histograms(tmp_path, plots):
    g = np.random.default_rng(1)
    expert = np.stack([g.uniform(-1, 1, 500), g.uniform(0, 1, 500), (g.random(500) < 0.1) * 0.8], axis=1)
    policy = torch.tensor(np.clip(expert[:200] + g.normal(0, 0.1, (200, 3)), -1.2, 1.2))
    check_png(plots.action_histograms(policy, expert, tmp_path / "actions.png"))


def test_score_comparison(tmp_path, plots):
    path = plots.score_comparison(
        ["expert-bc small", "bc + dagger", "bc regression"],
        [635.0, 702.5, -40.0],
        [120.1, None, 30.0],
        tmp_path / "compare.png",
        expert_mean=810.0,
    )
    check_png(path)
    check_png(plots.score_comparison(["one"], [1.0], [None], tmp_path / "one.png"))


def test_failed_write_leaves_no_temp_file(tmp_path, plots):
    target = tmp_path / "taken.png"
    target.mkdir()  # os.replace onto a directory fails after the temporary PNG was written
    with pytest.raises(OSError):
        plots.score_comparison(["a"], [1.0], [None], target)
    assert not list(tmp_path.glob("*.tmp.png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.png"]


def test_rewriting_replaces_the_file(tmp_path, plots):
    out = tmp_path / "bars.png"
    out.write_bytes(b"old")
    plots.score_bars(report(), out)
    check_png(out)
