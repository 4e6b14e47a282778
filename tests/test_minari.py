"""Minari datasets in and out: an export/import round trip, Minari and TorchRL reading the export, bad datasets.

Everything stays in a temporary local Minari root (``MINARI_DATASETS_PATH``): no network.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
from minari.data_collector import EpisodeBuffer

from carbc.demos.minari_format import export_minari, read_minari
from carbc.demos.store import DemoDataError, DemoStore

FRAME_KEYS = ("pixels", "action", "reward", "episode", "step", "done")


@pytest.fixture(scope="module")
def expert_store(store_path, expert_cfg, tmp_path_factory) -> Path:
    """The tiny store's episodes with what a recorded expert store's manifest says: seeds and the expert config."""
    tiny = DemoStore.load(store_path)
    episodes = [tiny.episode(k) for k in range(tiny.manifest["episodes"])]
    info = {"source": "expert", "seeds": [100000, 100001], "expert": expert_cfg}
    return DemoStore.write(tmp_path_factory.mktemp("minari_store") / "expert", episodes, info=info).path


@pytest.fixture
def minari_root(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def test_export_then_import_gives_an_identical_store(expert_store, minari_root, tmp_path):
    store = DemoStore.load(expert_store)
    export_minari(store, "carbc/tiny-v0")
    episodes, info = read_minari("carbc/tiny-v0")
    back = DemoStore.write(tmp_path / "back", episodes, info=info)
    for key in FRAME_KEYS:
        assert torch.equal(back.frames[key], store.frames[key]), key
    assert back.manifest["content_sha256"] == store.manifest["content_sha256"]
    assert back.manifest["episode_lengths"] == store.manifest["episode_lengths"]
    assert info["seeds"] == store.manifest["seeds"] and info["source"] == "minari"
    assert info["exported_from"]["content_sha256"] == store.manifest["content_sha256"]


def test_minari_reads_what_we_write(expert_store, minari_root):
    store = DemoStore.load(expert_store)
    export_minari(store, "carbc/tiny-v0")
    dataset = minari.load_dataset("carbc/tiny-v0")
    assert dataset.total_episodes == 2 and dataset.total_steps == len(store)
    assert dataset.spec.env_spec.id == "CarRacing-v3"
    metadata = list(dataset.storage.get_episode_metadata([0, 1]))
    assert [m["seed"] for m in metadata] == store.manifest["seeds"]
    assert {m["source"] for m in metadata} == {"expert"} and json.loads(metadata[0]["expert"]) == store.manifest[
        "expert"
    ]
    first = next(dataset.iterate_episodes())
    frames = store.episode(0)
    assert first.observations.shape == (len(frames) + 1, 96, 96, 3) and first.observations.dtype == np.uint8
    assert np.array_equal(first.observations[:-1], frames["pixels"].numpy())  # lossless (no JPEG)
    assert np.array_equal(first.actions, frames["action"].numpy())
    assert first.truncations[-1] and not first.terminations.any() and not first.truncations[:-1].any()


def test_torchrls_minari_replay_reads_the_export_offline(store_path, minari_root, tmp_path):
    from torchrl.data.datasets import MinariExperienceReplay

    export_minari(DemoStore.load(store_path), "carbc/tiny-v0")
    replay = MinariExperienceReplay(
        "carbc/tiny-v0", batch_size=4, root=tmp_path / "torchrl", download=False, load_from_local_minari=True
    )
    batch = replay.sample()
    assert batch["observation"].shape == (4, 96, 96, 3) and batch["action"].shape == (4, 3)


def test_an_export_refuses_a_taken_or_malformed_id(store_path, minari_root):
    store = DemoStore.load(store_path)
    export_minari(store, "carbc/tiny-v0")
    with pytest.raises(DemoDataError, match=r"export_minari=carbc/tiny-v0: .* already exists"):
        export_minari(store, "carbc/tiny-v0")
    with pytest.raises(DemoDataError, match=r"export_minari=no version: a Minari dataset id is"):
        export_minari(store, "no version")


def _dataset(dataset_id: str, observations=None, actions=None, action_space=None, observation_space=None, env=None):
    """A one-episode local dataset with the given (possibly bad) contents."""
    observations = np.zeros((4, 96, 96, 3), np.uint8) if observations is None else observations
    actions = np.zeros((3, 3), np.float32) if actions is None else actions
    steps = len(actions)
    buffer = EpisodeBuffer(
        id=0,
        observations=observations,
        actions=actions,
        rewards=np.zeros(steps),
        terminations=np.zeros(steps, bool),
        truncations=np.arange(steps) == steps - 1,
    )
    minari.create_dataset_from_buffers(
        dataset_id,
        [buffer],
        env=env,
        observation_space=observation_space or gym.spaces.Box(0, 255, (96, 96, 3), np.uint8),
        action_space=action_space or gym.spaces.Box(-1, 1, (3,), np.float32),
        data_format="hdf5",
        jpeg_encoding=False,
    )


BAD = {
    "missing": (None, "Minari dataset bad/missing-v0 is not in the local root"),
    "observation space": (
        {
            "observations": np.zeros((4, 64, 64, 3), np.uint8),
            "observation_space": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8),
        },
        "its observation space is Box(0, 255, (64, 64, 3), uint8), expected uint8 pixels (96, 96, 3)",
    ),
    "action space": (
        {"actions": np.zeros((3, 2), np.float32), "action_space": gym.spaces.Box(-1, 1, (2,), np.float32)},
        "its action space is Box(-1.0, 1.0, (2,), float32), expected a 3-dimensional Box",
    ),
    "NaN action": (
        {"actions": np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0]], np.float32)},
        "episode 0: action [nan, 0.0, 0.0] contains NaN or inf",
    ),
    "action out of range": (
        {
            "actions": np.array([[0, 0, 0], [0, 1.5, 0], [0, 0, 0]], np.float32),
            "action_space": gym.spaces.Box(-2, 2, (3,)),
        },
        "episode 0: action [0.0, 1.5, 0.0] is out of range",
    ),
    "other env": ({"env": "MountainCarContinuous-v0"}, "was recorded in MountainCarContinuous-v0, not CarRacing-v3"),
}


@pytest.mark.parametrize(
    "case", [pytest.param(case, marks=[] if case == "missing" else pytest.mark.slow) for case in BAD]
)  # each case is a whole command-line run: one in the default suite
def test_a_bad_dataset_is_one_error_line_exit_2_and_nothing_written(case, minari_root, tmp_path):
    contents, expected = BAD[case]
    dataset_id = "bad/missing-v0" if contents is None else f"bad/{case.replace(' ', '-')}-v0"
    if contents is not None:
        _dataset(dataset_id, **contents)
    env = {**os.environ, "MINARI_DATASETS_PATH": str(minari_root)}
    command = ["carbc.collect", "source=minari", f"dataset={dataset_id}", f"paths.root_dir={tmp_path}", "name=bad"]
    done = subprocess.run([sys.executable, "-m", *command], capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 2, done.stderr[-2000:]
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert dataset_id in errors[0] and expected in errors[0], errors[0]
    assert not (tmp_path / "experiments" / "demos" / "bad").exists()
