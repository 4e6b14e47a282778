"""The course folder format: ``observation_%05d.npy`` + ``action_%05d.npy`` pairs.

Round trip through :func:`write_folder` / :func:`read_folder`, every kind of bad input
(each must raise :class:`DemoDataError` naming the file or folder and the problem),
and the ``python -m carbc.collect source=folder`` command line on good and bad folders.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from carbc.demos.course_format import read_folder, read_runs, run_starts, write_folder
from carbc.demos.store import DemoDataError, DemoStore, episode_frames

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 4


def random_frames(n: int = N_FRAMES, seed: int = 0, episode: int = 0):
    """``n`` frames with random pixels and valid actions (including the range ends)."""
    rng = np.random.default_rng(seed)
    pixels = rng.integers(0, 256, size=(n, 96, 96, 3), dtype=np.uint8)
    action = np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n), rng.uniform(0, 1, n)], axis=1).astype(np.float32)
    action[0] = [-1.0, 0.0, 1.0]  # the bounds themselves are valid
    action[-1] = [1.0, 1.0, 0.0]
    reward = rng.normal(size=n).astype(np.float32)
    return episode_frames(pixels, action, reward, episode)


def good_folder(folder: Path, n: int = N_FRAMES, seed: int = 0) -> Path:
    return write_folder(random_frames(n, seed), folder)


# --------------------------------------------------------------------- round trip
def test_round_trip_pixels_and_actions_identical(tmp_path):
    frames = random_frames(5, seed=1)
    folder = write_folder(frames, tmp_path / "course")
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted([f"observation_{i:05d}.npy" for i in range(5)] + [f"action_{i:05d}.npy" for i in range(5)])

    back = read_folder(folder, episode=3)
    assert back.batch_size == torch.Size([5])
    assert back["pixels"].dtype == torch.uint8
    assert torch.equal(back["pixels"], frames["pixels"])
    assert back["action"].dtype == torch.float32
    assert torch.equal(back["action"], frames["action"])
    assert torch.equal(back["episode"], torch.full((5,), 3, dtype=torch.int32))
    assert torch.equal(back["step"], torch.arange(5, dtype=torch.int32))
    assert back["done"][:, 0].tolist() == [False, False, False, False, True]


def test_written_files_are_plain_npy(tmp_path):
    frames = random_frames(2)
    folder = write_folder(frames, tmp_path / "course")
    observation = np.load(folder / "observation_00001.npy", allow_pickle=False)
    action = np.load(folder / "action_00001.npy", allow_pickle=False)
    assert observation.dtype == np.uint8 and observation.shape == (96, 96, 3)
    assert action.shape == (3,) and np.issubdtype(action.dtype, np.floating)
    np.testing.assert_array_equal(observation, frames["pixels"][1].numpy())
    np.testing.assert_array_equal(action, frames["action"][1].numpy())


def test_float64_actions_are_accepted(tmp_path):
    folder = good_folder(tmp_path / "course", n=2)
    np.save(folder / "action_00001.npy", np.array([0.25, 0.5, 0.0], dtype=np.float64))
    back = read_folder(folder)
    assert back["action"][1].tolist() == [0.25, 0.5, 0.0]


def test_write_folder_into_empty_existing_folder(tmp_path):
    (tmp_path / "course").mkdir()
    frames = random_frames(2)
    write_folder(frames, tmp_path / "course")
    assert torch.equal(read_folder(tmp_path / "course")["pixels"], frames["pixels"])


def test_write_folder_refuses_non_empty_folder(tmp_path):
    folder = tmp_path / "course"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    with pytest.raises(DemoDataError, match="not empty") as caught:
        write_folder(random_frames(2), folder)
    assert str(folder) in str(caught.value)
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


# --------------------------------------------------------------------- bad inputs
# Each maker damages a good folder and returns (the path the message must name,
# words the message must contain).
def _missing_action(folder):
    (folder / "action_00001.npy").unlink()
    return folder / "observation_00001.npy", ["action_00001.npy", "missing"]


def _missing_observation(folder):
    (folder / "observation_00002.npy").unlink()
    return folder / "action_00002.npy", ["observation_00002.npy", "missing"]


def _observation_shape(folder):
    np.save(folder / "observation_00001.npy", np.zeros((96, 96), dtype=np.uint8))
    return folder / "observation_00001.npy", ["shape", "(96, 96)"]


def _observation_channels_first(folder):
    np.save(folder / "observation_00001.npy", np.zeros((3, 96, 96), dtype=np.uint8))
    return folder / "observation_00001.npy", ["shape", "(3, 96, 96)"]


def _observation_dtype(folder):
    np.save(folder / "observation_00002.npy", np.zeros((96, 96, 3), dtype=np.float32))
    return folder / "observation_00002.npy", ["dtype", "float32"]


def _action_shape(folder):
    np.save(folder / "action_00001.npy", np.array([0.0, 0.5], dtype=np.float32))
    return folder / "action_00001.npy", ["shape", "(2,)"]


def _action_nan(folder):
    np.save(folder / "action_00001.npy", np.array([0.0, np.nan, 0.0], dtype=np.float32))
    return folder / "action_00001.npy", ["NaN"]


def _action_inf(folder):
    np.save(folder / "action_00002.npy", np.array([np.inf, 0.5, 0.0], dtype=np.float32))
    return folder / "action_00002.npy", ["inf"]


def _steer_out_of_range(folder):
    np.save(folder / "action_00001.npy", np.array([1.5, 0.5, 0.0], dtype=np.float32))
    return folder / "action_00001.npy", ["out of range", "1.5"]


def _gas_out_of_range(folder):
    np.save(folder / "action_00003.npy", np.array([0.0, -0.1, 0.0], dtype=np.float32))
    return folder / "action_00003.npy", ["out of range"]


def _truncated_observation(folder):
    path = folder / "observation_00001.npy"
    path.write_bytes(path.read_bytes()[:1000])
    return path, ["cannot be read"]


def _truncated_action(folder):
    path = folder / "action_00002.npy"
    path.write_bytes(path.read_bytes()[:-4])
    return path, ["cannot be read"]


def _not_npy(folder):
    path = folder / "observation_00002.npy"
    path.write_bytes(np.random.default_rng(5).bytes(500))
    return path, ["cannot be read"]


def _pickled_observation(folder):
    path = folder / "observation_00001.npy"
    np.save(path, np.array([{"pixels": 1}, None], dtype=object), allow_pickle=True)
    return path, ["cannot be read", "pickle"]


def _pickled_action(folder):
    path = folder / "action_00000.npy"
    np.save(path, np.array([0.0, 0.5, "boom"], dtype=object), allow_pickle=True)
    return path, ["cannot be read", "pickle"]


def _gap_in_numbering(folder):
    for index in (1, 3):  # leaves 00000 and 00002
        (folder / f"observation_{index:05d}.npy").unlink()
        (folder / f"action_{index:05d}.npy").unlink()
    return folder, ["00001", "missing", "00002"]


BAD_FILES = {
    "missing action": _missing_action,
    "missing observation": _missing_observation,
    "observation shape": _observation_shape,
    "observation channels first": _observation_channels_first,
    "observation dtype": _observation_dtype,
    "action shape": _action_shape,
    "action NaN": _action_nan,
    "action inf": _action_inf,
    "steer 1.5": _steer_out_of_range,
    "gas -0.1": _gas_out_of_range,
    "truncated observation": _truncated_observation,
    "truncated action": _truncated_action,
    "not npy": _not_npy,
    "pickled observation": _pickled_observation,
    "pickled action": _pickled_action,
    "gap in numbering": _gap_in_numbering,
}


def bad_folder(root: Path, case: str) -> tuple[Path, Path, list[str]]:
    folder = good_folder(root / case.replace(" ", "_"))
    named, words = BAD_FILES[case](folder)
    return folder, named, words


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_folder_raises_naming_file_and_problem(tmp_path, case):
    folder, named, words = bad_folder(tmp_path, case)
    with pytest.raises(DemoDataError) as caught:
        read_folder(folder)
    message = str(caught.value)
    assert str(named) in message, message
    for word in words:
        assert word in message, (word, message)


def test_empty_folder(tmp_path):
    folder = tmp_path / "empty"
    folder.mkdir()
    (folder / "README.txt").write_text("not a frame")  # unrelated files do not count
    with pytest.raises(DemoDataError, match="holds no observation") as caught:
        read_folder(folder)
    assert str(folder) in str(caught.value)


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_path_that_is_not_a_folder(tmp_path, kind):
    path = tmp_path / "nothing_here"
    if kind == "file":
        path = good_folder(tmp_path / "course") / "observation_00000.npy"
    with pytest.raises(DemoDataError, match="is not a folder") as caught:
        read_folder(path)
    assert str(path) in str(caught.value)


# --------------------------------------------------------------------- command line
# The CLI starts Python + torch (several seconds), so the few runs start together.
CLI_CASES = ("good", "action NaN", "truncated observation")


def _store_name(case: str) -> str:
    return "cli-" + case.replace(" ", "-")


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """``{case: (completed process, root_dir, folder)}`` for CLI_CASES, run in parallel."""
    env = {k: v for k, v in os.environ.items() if k != "CARBC_ROOT"}
    started = {}
    for case in CLI_CASES:
        root = tmp_path_factory.mktemp("cli_root")
        folders = tmp_path_factory.mktemp("cli_folders")
        if case == "good":
            folder, named = good_folder(folders / "good", n=3, seed=7), None
        else:
            folder, named, _ = bad_folder(folders, case)
        command = [
            sys.executable,
            "-m",
            "carbc.collect",
            "source=folder",
            f"path={folder}",
            f"paths.root_dir={root}",
            f"name={_store_name(case)}",
        ]
        process = subprocess.Popen(
            command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        started[case] = (process, root, folder, named)
    results = {}
    for case, (process, root, folder, named) in started.items():
        stdout, stderr = process.communicate(timeout=120)
        results[case] = (process.returncode, stdout, stderr, root, folder, named)
    return results


def _only_hydra_log_dirs(experiments: Path) -> None:
    """Nothing under ``experiments/`` but Hydra's ``collect/<date>_<time>/`` log directories."""
    demos = experiments / "demos"
    assert not demos.exists() or list(demos.iterdir()) == [], sorted(p.name for p in demos.iterdir())
    for entry in experiments.iterdir():
        if entry.name == "demos":
            continue
        assert entry.name == "collect" and entry.is_dir(), entry
        for run in entry.iterdir():  # a Hydra run directory: its log and .hydra/, nothing else
            assert {p.name for p in run.iterdir()} <= {".hydra", "collect.log"}, run


@pytest.mark.parametrize("case", [c for c in CLI_CASES if c != "good"])
def test_cli_bad_folder_reports_one_error_line_and_writes_nothing(cli_runs, case):
    returncode, stdout, stderr, root, _folder, named = cli_runs[case]
    assert returncode != 0, (stdout, stderr)
    assert "Traceback" not in stderr, stderr
    error_lines = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(error_lines) == 1, stderr
    assert str(named) in error_lines[0], error_lines
    assert not (root / "experiments" / "demos" / _store_name(case)).exists()
    _only_hydra_log_dirs(root / "experiments")
    # nothing else appeared in the root (no stray store, no staging directory)
    assert sorted(p.name for p in root.iterdir()) == ["experiments"]


def test_cli_good_folder_writes_store(cli_runs):
    returncode, stdout, stderr, root, folder, _ = cli_runs["good"]
    assert returncode == 0, (stdout, stderr)
    assert "Traceback" not in stderr, stderr
    store_path = root / "experiments" / "demos" / _store_name("good")
    store = DemoStore.load(store_path, verify=True)
    expected = read_folder(folder)
    assert len(store) == 3
    assert torch.equal(store.frames["pixels"], expected["pixels"])
    assert torch.equal(store.frames["action"], expected["action"])
    assert store.manifest["source"] == "folder"
    assert store.manifest["episodes"] == 1
    assert Path(store.manifest["path"]) == folder.resolve()
    assert sorted(p.name for p in store_path.parent.iterdir()) == [_store_name("good")]


# --------------------------------------------------------------------- runs back to back
def _plain_runs(runs: list[tuple[int, int, int]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Plain gymnasium runs ``(seed, steps, standing)``: the car stands ``standing`` steps, then drives and brakes."""
    env, out = gym.make("CarRacing-v3"), []
    for seed, steps, standing in runs:
        frame, _ = env.reset(seed=seed)
        frames, actions = [], []
        for t in range(steps):
            gas = 0.0 if t < standing else 0.6
            action = np.array([0.3 * np.sin(t / 9), gas, 0.8 if t > steps - 15 else 0.0], dtype=np.float32)
            frames.append(frame)
            actions.append(action)
            frame, *_ = env.step(action)
        out.append((np.stack(frames), np.stack(actions)))
    env.close()
    return out


def _write_runs(folder: Path, runs) -> Path:
    folder.mkdir()
    index = 0
    for frames, actions in runs:
        for frame, action in zip(frames, actions, strict=True):
            np.save(folder / f"observation_{index:05d}.npy", frame)
            np.save(folder / f"action_{index:05d}.npy", action)
            index += 1
    return folder


@pytest.fixture(scope="module")
def three_runs():
    # different lengths; the second stands still while the camera zooms in, the third ends at a standstill
    return _plain_runs([(31, 70, 0), (32, 45, 30), (33, 90, 0)])


def test_a_folder_of_runs_back_to_back_imports_one_episode_per_run(three_runs, tmp_path):
    folder = _write_runs(tmp_path / "runs", three_runs)
    lengths = [len(frames) for frames, _ in three_runs]
    assert run_starts(read_folder(folder)["pixels"]) == [0, 70, 115]
    episodes = read_runs(folder)
    assert [len(e) for e in episodes] == lengths
    for k, (episode, (frames, actions)) in enumerate(zip(episodes, three_runs, strict=True)):
        assert (episode["episode"] == k).all() and episode["step"].tolist() == list(range(len(frames)))
        assert episode["done"][:, 0].tolist() == [False] * (len(frames) - 1) + [True]
        assert np.array_equal(episode["pixels"].numpy(), frames) and np.array_equal(episode["action"].numpy(), actions)


def test_a_folder_of_one_run_stays_one_episode(three_runs, tmp_path):
    for k, run in enumerate(three_runs):
        (episode,) = read_runs(_write_runs(tmp_path / f"run{k}", [run]))
        assert len(episode) == len(run[0])


def test_collect_imports_a_multi_run_folder_as_its_runs(three_runs, tmp_path):
    folder = _write_runs(tmp_path / "runs", three_runs)
    command = [sys.executable, "-m", "carbc.collect", "source=folder", f"path={folder}", f"paths.root_dir={tmp_path}"]
    done = subprocess.run([*command, "name=runs"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "3 runs of 70, 45, 90 frames" in done.stdout
    store = DemoStore.load(tmp_path / "experiments" / "demos" / "runs", verify=True)
    assert store.manifest["episodes"] == 3 and [len(store.episode(k)) for k in range(3)] == [70, 45, 90]
