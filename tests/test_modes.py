"""carbc.modes: the frames where the styles disagree, and the PNG of what each head does there."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from carbc.config import compose_config, group_dict
from carbc.modes import label_styles, main, pick_frames
from tests.tiny import train_tiny


@pytest.fixture(scope="module")
def runs(store_path, tmp_path_factory) -> tuple[Path, Path]:
    store = store_path
    regression, mixture = tmp_path_factory.mktemp("regression"), tmp_path_factory.mktemp("mixture")
    train_tiny(store, regression)
    train_tiny(store, mixture, "head=mixture", "head.components=3", "expert=stochastic")
    return regression, mixture


def test_picked_frames_are_where_the_style_labels_differ_most():
    cfg = compose_config("train", ["expert=stochastic", "expert.style_steps=40"])
    rollout = label_styles(group_dict(cfg, "env"), group_dict(cfg, "expert"), 1003, 200)
    steps = pick_frames(rollout, 3, skip=60, apart=20)
    gap = (rollout["style_0"][:, 0] - rollout["style_1"][:, 0]).abs()
    assert len(steps) == 3 and min(steps) >= 60 and all(b - a >= 20 for a, b in itertools.pairwise(steps))
    assert float(gap[steps].min()) > float(gap[60:].median())  # disagreement well above the typical gap
    assert int(gap[60:].argmax()) + 60 in steps  # the largest gap is always drawn


def test_modes_png_from_a_regression_and_a_mixture_run(runs, tmp_path, capsys):
    regression, mixture = runs
    out = main(
        [
            "--regression",
            str(regression),
            "--mixture",
            str(mixture),
            "--steps",
            "150",
            "--frames",
            "2",
            "--out",
            str(tmp_path / "modes.png"),
        ]
    )
    assert out.is_file() and out.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_modes_refuses_runs_of_the_wrong_head(runs, tmp_path, capsys):
    regression, _ = runs
    with pytest.raises(SystemExit) as exit_info:
        main(["--regression", str(regression), "--mixture", str(regression), "--out", str(tmp_path / "x.png")])
    assert exit_info.value.code == 2
    assert "regression head; give a mixture run" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
