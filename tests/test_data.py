"""The demonstration store (:class:`carbc.demos.store.DemoStore`): write, reload in a new
process, manifest, verification, size on disk, atomic writes, damaged stores, sampling."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
import torch

from carbc.demos.store import (
    FRAME_KEYS,
    DemoDataError,
    DemoStore,
    PixelTable,
    concat_episodes,
    episode_frames,
)

LENGTHS = (5, 7)
FRAME_BYTES = 96 * 96 * 3  # 27648: one raw uint8 observation


def make_episodes(lengths=LENGTHS, seed: int = 0):
    rng = np.random.default_rng(seed)
    episodes = []
    for index, n in enumerate(lengths):
        pixels = rng.integers(0, 256, size=(n, 96, 96, 3), dtype=np.uint8)
        action = np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n), rng.uniform(0, 1, n)], axis=1)
        reward = rng.normal(size=n)
        episodes.append(episode_frames(pixels, action, reward, index))
    return episodes


def expected_frames(episodes) -> dict[str, torch.Tensor]:
    return {key: torch.cat([e[key] for e in episodes], 0) for key in FRAME_KEYS}


def plain(tensor) -> torch.Tensor:
    """A plain in-RAM copy of a (possibly memory-mapped) tensor."""
    return tensor.as_subclass(torch.Tensor).clone()


def assert_frames_equal(frames, expected: dict[str, torch.Tensor]) -> None:
    for key, want in expected.items():
        got = frames[key]
        assert got.dtype == want.dtype, key
        assert got.shape == want.shape, key
        assert torch.equal(plain(got), want), key


def memmap_file(store_path: Path, key: str) -> Path:
    files = list((store_path / "buffer").rglob(f"{key}.memmap"))
    assert len(files) == 1, files
    return files[0]


@pytest.fixture
def episodes():
    return make_episodes()


@pytest.fixture
def store(tmp_path, episodes):
    return DemoStore.write(tmp_path / "demos" / "store", episodes, info={"source": "test", "seeds": [11, 12]})


@pytest.fixture
def store_path(tmp_path, episodes) -> Path:
    """A freshly written store, with no open store (memory map) left in this process."""
    path = tmp_path / "demos" / "store"
    DemoStore.write(path, episodes)
    return path


# --------------------------------------------------------------------- round trip
def test_written_store_matches_episodes(store, episodes):
    assert len(store) == sum(LENGTHS)
    assert_frames_equal(store.frames, expected_frames(episodes))
    for index, episode in enumerate(episodes):
        assert_frames_equal(store.episode(index), {k: episode[k] for k in FRAME_KEYS})


def test_load_in_a_new_process_gives_identical_frames(store, episodes, tmp_path):
    out = tmp_path / "loaded.pt"
    script = textwrap.dedent(
        """
        import sys, torch
        from carbc.demos.store import DemoStore
        store = DemoStore.load(sys.argv[1])
        frames = store.frames.to_dict()
        torch.save({k: v.as_subclass(torch.Tensor).clone() for k, v in frames.items()}, sys.argv[2])
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(store.path), str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    loaded = torch.load(out)
    for key in FRAME_KEYS:
        assert key in loaded, (key, sorted(loaded))
    assert_frames_equal(loaded, expected_frames(episodes))


# --------------------------------------------------------------------- manifest
def test_manifest_fields(store, episodes):
    manifest = json.loads((store.path / "manifest.json").read_text())
    assert manifest == store.manifest
    assert manifest["source"] == "test" and manifest["seeds"] == [11, 12]  # info is kept
    assert manifest["episodes"] == 2
    assert manifest["frames"] == sum(LENGTHS)
    assert manifest["episode_lengths"] == list(LENGTHS)
    assert manifest["keys"] == {
        "pixels": {"dtype": "torch.uint8", "shape": [96, 96, 3]},
        "action": {"dtype": "torch.float32", "shape": [3]},
        "reward": {"dtype": "torch.float32", "shape": [1]},
        "episode": {"dtype": "torch.int32", "shape": []},
        "step": {"dtype": "torch.int32", "shape": []},
        "done": {"dtype": "torch.bool", "shape": [1]},
    }
    for name in ("torch", "torchrl", "tensordict", "gymnasium", "numpy"):
        assert manifest["versions"][name] == metadata.version(name)
    assert "carbc" in manifest["versions"]
    assert re.fullmatch(r"[0-9a-f]{64}", manifest["content_sha256"])


def test_content_hash_depends_on_content_only(tmp_path, episodes):
    first = DemoStore.write(tmp_path / "a", episodes)
    same = DemoStore.write(tmp_path / "b", make_episodes())
    changed = make_episodes()
    changed[1]["pixels"][3, 10, 20, 1] ^= 1
    other = DemoStore.write(tmp_path / "c", changed)
    assert first.manifest["content_sha256"] == same.manifest["content_sha256"]
    assert first.manifest["content_sha256"] != other.manifest["content_sha256"]


def test_verify_passes_on_intact_store(store):
    loaded = DemoStore.load(store.path, verify=True)
    assert len(loaded) == len(store)


def test_verify_detects_a_corrupted_pixel_byte(store_path):
    path = store_path
    pixels = memmap_file(path, "pixels")
    data = bytearray(pixels.read_bytes())
    data[len(data) // 2] ^= 0xFF
    pixels.write_bytes(bytes(data))
    with pytest.raises(DemoDataError, match="hash") as caught:
        DemoStore.load(path, verify=True)
    assert str(path) in str(caught.value)


def test_bytes_on_disk_per_step(store):
    per_step = store.bytes_on_disk() / len(store)
    assert FRAME_BYTES <= per_step <= 1.1 * FRAME_BYTES


# --------------------------------------------------------------------- atomic writes
def test_existing_store_is_not_overwritten_without_overwrite(store, episodes):
    other = make_episodes((3,), seed=9)
    with pytest.raises(DemoDataError, match="already exists") as caught:
        DemoStore.write(store.path, other)
    assert str(store.path) in str(caught.value)
    kept = DemoStore.load(store.path, verify=True)
    assert_frames_equal(kept.frames, expected_frames(episodes))
    assert sorted(os.listdir(store.path.parent)) == ["store"]


def test_overwrite_replaces_the_store(store):
    other = make_episodes((3, 2, 4), seed=9)
    replaced = DemoStore.write(store.path, other, overwrite=True)
    assert replaced.manifest["episode_lengths"] == [3, 2, 4]
    loaded = DemoStore.load(store.path, verify=True)
    assert len(loaded) == 9
    assert_frames_equal(loaded.frames, expected_frames(other))
    assert sorted(os.listdir(store.path.parent)) == ["store"]  # no staging directory left


def _lacking_everywhere(episodes):
    return [e.exclude("reward") for e in episodes]


def _lacking_in_one(episodes):
    return [episodes[0], episodes[1].exclude("done")]


@pytest.mark.parametrize("damage", [_lacking_everywhere, _lacking_in_one], ids=["all episodes", "one episode"])
def test_episodes_lacking_a_key_write_nothing(tmp_path, episodes, damage):
    parent = tmp_path / "demos"
    parent.mkdir()
    with pytest.raises(DemoDataError, match="lack"):
        DemoStore.write(parent / "store", damage(episodes))
    assert os.listdir(parent) == []


def test_no_episodes_write_nothing(tmp_path):
    parent = tmp_path / "demos"
    parent.mkdir()
    with pytest.raises(DemoDataError, match="no episodes"):
        DemoStore.write(parent / "store", [])
    assert os.listdir(parent) == []


def test_failure_after_staging_leaves_nothing_behind(tmp_path, episodes):
    # the manifest cannot be serialised: this fails after the buffer was written to staging
    parent = tmp_path / "demos"
    with pytest.raises(TypeError):
        DemoStore.write(parent / "store", episodes, info={"expert": object()})
    assert os.listdir(parent) == []


def test_failed_overwrite_keeps_the_old_store(store, episodes):
    with pytest.raises(TypeError):
        DemoStore.write(store.path, make_episodes((3,), seed=9), info={"expert": object()}, overwrite=True)
    assert sorted(os.listdir(store.path.parent)) == ["store"]
    kept = DemoStore.load(store.path, verify=True)
    assert_frames_equal(kept.frames, expected_frames(episodes))


# --------------------------------------------------------------------- damaged stores
def test_load_a_folder_that_is_not_a_store(tmp_path):
    folder = tmp_path / "not_a_store"
    folder.mkdir()
    (folder / "observation_00000.npy").write_bytes(b"whatever")
    with pytest.raises(DemoDataError, match="not a demonstration store") as caught:
        DemoStore.load(folder)
    assert str(folder) in str(caught.value)


def test_load_a_missing_path(tmp_path):
    with pytest.raises(DemoDataError, match="not a demonstration store") as caught:
        DemoStore.load(tmp_path / "nowhere")
    assert str(tmp_path / "nowhere") in str(caught.value)


GARBAGE_MANIFESTS = {
    "binary": b"\x00\xff\xfe garbage \x80",
    "truncated json": b'{"format": 1, "frames": 12',
    "json list": b"[1, 2, 3]",
    "json null": b"null",
    "no frames": b'{"format": 1}',
    "frames not a number": b'{"frames": "many"}',
}


@pytest.mark.parametrize("content", list(GARBAGE_MANIFESTS.values()), ids=list(GARBAGE_MANIFESTS))
def test_load_with_garbage_manifest(store, content):
    manifest = store.path / "manifest.json"
    manifest.write_bytes(content)
    with pytest.raises(DemoDataError) as caught:
        DemoStore.load(store.path)
    assert str(manifest) in str(caught.value)


def test_verify_with_manifest_lacking_the_hash(store):
    manifest = store.path / "manifest.json"
    fields = json.loads(manifest.read_text())
    del fields["content_sha256"]
    manifest.write_text(json.dumps(fields))
    with pytest.raises(DemoDataError) as caught:
        DemoStore.load(store.path, verify=True)
    assert str(store.path) in str(caught.value)


def test_manifest_frame_count_mismatch(store):
    manifest = store.path / "manifest.json"
    fields = json.loads(manifest.read_text())
    fields["frames"] += 1
    manifest.write_text(json.dumps(fields))
    with pytest.raises(DemoDataError, match="expected") as caught:  # the files are one frame short
        DemoStore.load(store.path)
    assert str(store.path) in str(caught.value)


def _delete(path: Path) -> None:
    path.unlink()


def _truncate_half(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _truncate_one_byte(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-1])


@pytest.mark.parametrize(
    "key, damage",
    [("pixels", _delete), ("action", _delete), ("pixels", _truncate_half), ("action", _truncate_one_byte)],
    ids=["pixels deleted", "action deleted", "pixels truncated", "action truncated"],
)
def test_load_with_damaged_memmap_file(store_path, key, damage):
    path = store_path
    target = memmap_file(path, key)
    damage(target)
    size_after_damage = target.stat().st_size if target.exists() else None
    with pytest.raises(DemoDataError) as caught:
        DemoStore.load(path)  # without verify: a missing or short file must still be noticed
    assert str(path) in str(caught.value)
    # loading must not "repair" the store by creating or zero-extending the file
    assert (target.stat().st_size if target.exists() else None) == size_after_damage


@pytest.mark.parametrize("name", ["meta.json", "storage_metadata.json"])
def test_load_with_damaged_buffer_metadata(store_path, name):
    path = store_path
    files = list((path / "buffer").rglob(name))
    assert len(files) == 1, files
    files[0].unlink()
    with pytest.raises(DemoDataError, match="damaged") as caught:
        DemoStore.load(path)
    assert str(path) in str(caught.value)


def test_load_with_buffer_directory_removed(store_path):
    shutil.rmtree(store_path / "buffer")
    with pytest.raises(DemoDataError) as caught:
        DemoStore.load(store_path)
    assert str(store_path) in str(caught.value)


# --------------------------------------------------------------------- sampling
def test_buffer_samples_raw_frames(store):
    batch = store.buffer.sample(8)
    assert batch["pixels"].dtype == torch.uint8
    assert batch["pixels"].shape == (8, 96, 96, 3)
    assert batch["action"].shape == (8, 3)


def test_loaded_buffer_samples_stored_frames(store, episodes):
    loaded = DemoStore.load(store.path)
    batch = loaded.buffer.sample(8)
    assert batch["pixels"].dtype == torch.uint8
    assert batch["pixels"].shape == (8, 96, 96, 3)
    pixels = expected_frames(episodes)["pixels"]
    for sample in batch["pixels"]:
        assert any(torch.equal(plain(sample), frame) for frame in pixels)


def test_concat_episodes_renumbers_in_order():
    a = torch.cat(
        [
            episode_frames(torch.zeros(2, 96, 96, 3), torch.zeros(2, 3), torch.zeros(2), 0),
            episode_frames(torch.ones(1, 96, 96, 3), torch.zeros(1, 3), torch.zeros(1), 1),
        ]
    )
    b = episode_frames(torch.full((2, 96, 96, 3), 7), torch.ones(2, 3), torch.ones(2), 5)
    both = concat_episodes([a, b])
    assert both["episode"].tolist() == [0, 0, 1, 2, 2]
    assert torch.equal(both["pixels"][3:], b["pixels"]) and b["episode"].tolist() == [5, 5]  # inputs untouched


def test_pixel_table_reads_rows_across_stores_in_concat_order(tmp_path):
    """Row i of a table over several stores is frame i of concat_episodes, read from the memory maps."""
    a = DemoStore.write(
        tmp_path / "a", [episode_frames(torch.randint(0, 255, (3, 96, 96, 3)), torch.zeros(3, 3), torch.zeros(3), 0)]
    )
    b = DemoStore.write(
        tmp_path / "b", [episode_frames(torch.randint(0, 255, (4, 96, 96, 3)), torch.zeros(4, 3), torch.zeros(4), 0)]
    )
    table = PixelTable([a.frames["pixels"], b.frames["pixels"]])
    everything = concat_episodes([a.frames, b.frames])["pixels"]
    rows = torch.tensor([[6, 0], [3, 2], [5, 5]])
    assert len(table) == 7 and torch.equal(table[rows], everything[rows])
    with pytest.raises(IndexError, match=r"0\.\.6"):
        table[torch.tensor([7])]
