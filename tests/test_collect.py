"""Expert collection: deterministic per seed whatever the worker count, and the CLI end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import torch

from carbc.demos.collection import collect_expert
from carbc.demos.store import DemoStore

SEEDS = [100000, 100001]


def test_same_frames_for_one_and_two_workers(env_cfg, expert_cfg):
    one = collect_expert(env_cfg, expert_cfg, SEEDS, 25, workers=1)
    two = collect_expert(env_cfg, expert_cfg, SEEDS, 25, workers=2)
    for a, b in zip(one, two, strict=True):
        assert (a == b).all()
    assert [int(e["episode"][0]) for e in two] == [0, 1]
    assert bool(two[0]["done"][-1]) and not two[0]["done"][:-1].any()


def test_make_demos_command_writes_a_store(tmp_path):
    command = [
        sys.executable,
        "-m",
        "carbc.collect",
        "episodes=2",
        "max_steps=30",
        "name=tiny",
        f"paths.root_dir={tmp_path}",
    ]
    run = subprocess.run(
        [*command, f"export_folder={tmp_path / 'course'}"], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    store = DemoStore.load(tmp_path / "experiments" / "demos" / "tiny", verify=True)
    assert len(store) == 60 and store.manifest["seeds"] == SEEDS
    assert store.manifest["expert"]["lateral_accel"] > 0
    assert json.loads((store.path / "manifest.json").read_text())["frames"] == 60
    assert len(list((tmp_path / "course").glob("observation_*.npy"))) == 60
    # the stored action of each frame is what the expert did in it: steering starts near 0, gas on
    assert torch.all(store.frames["action"][:5, 1] > 0)
    # a second run of the same collection reuses the store and says so
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"reusing demonstrations {store.path} (60 frames, recorded with the same settings)" in again.stdout
    assert "wrote" not in again.stdout
    assert DemoStore.load(store.path, verify=True).manifest == store.manifest
    # one with other settings under the same name is refused, in one line naming the store and what to do
    other = subprocess.run([*command, "expert.max_speed=80"], capture_output=True, text=True, timeout=300)
    assert other.returncode == 2 and "Traceback" not in other.stderr, other.stderr[-3000:]
    (line,) = other.stderr.strip().splitlines()
    assert line == (
        f"error: {store.path} already exists, recorded with another expert config; "
        "pass overwrite=true to replace it, or choose another name"
    ), line
    assert DemoStore.load(store.path, verify=True).manifest == store.manifest  # untouched
