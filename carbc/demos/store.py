"""The demonstration store: raw frames in a TorchRL replay buffer on disk.

A store is a directory::

    <store>/manifest.json     episodes, seeds, frames, source/expert config, versions, hash
    <store>/buffer/           TensorDictReplayBuffer(LazyMemmapStorage).dumps(...)

Every frame is stored once, raw (no observation, stack or mirrored copy on disk): ``pixels`` uint8 [96,96,3], ``action``
float32 [3] (steer, gas, brake) taken in that frame, ``reward`` float32 received for
it, ``episode`` / ``step`` int32, ``done`` bool (last frame of its episode).
Observations, sensors and frame stacks are rebuilt at sample time by the env's own
transforms (:func:`carbc.sim.env.observation_transforms`).

Stores are written atomically: into a temporary sibling directory renamed into
place at the end, so a failed write leaves nothing behind and never replaces an
existing store half-way.

A store collected episode by episode keeps its finished episodes in a
:class:`PartialStore` beside it (``<parent>/.<store>.partial/``, one file per episode),
so a crash or ``kill -9`` mid-collection loses only the episodes in progress and the
same command, run again, collects only the missing ones.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from carbc.files import atomic_directory, atomic_path, write_json

__all__ = [
    "FRAME_KEYS",
    "MANIFEST",
    "DemoDataError",
    "DemoStore",
    "PartialStore",
    "PixelTable",
    "append_episodes",
    "concat_episodes",
    "episode_frames",
    "load_episode",
    "load_own_store",
    "package_versions",
    "save_episode",
]

FRAME_KEYS = ("pixels", "action", "reward", "episode", "step", "done")
MANIFEST = "manifest.json"
BUFFER = "buffer"
FORMAT_VERSION = 1
PARTIAL_JOB = "job.json"


class DemoDataError(ValueError):
    """A demonstration file, folder or store is unusable; the message says which and why."""


def package_versions() -> dict[str, str]:
    """Versions of the packages a store's content depends on."""
    names = ("carbc", "torch", "torchrl", "tensordict", "gymnasium", "numpy")
    versions = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def episode_frames(pixels, action, reward, episode: int) -> TensorDict:
    """One episode's frames in the store's layout (``done`` marks the last frame)."""
    pixels = torch.as_tensor(pixels, dtype=torch.uint8)
    n = pixels.shape[0]
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        pixels=pixels,
        action=torch.as_tensor(action, dtype=torch.float32).reshape(n, 3),
        reward=torch.as_tensor(reward, dtype=torch.float32).reshape(n, 1),
        episode=torch.full((n,), episode, dtype=torch.int32),
        step=torch.arange(n, dtype=torch.int32),
        done=done,
        batch_size=[n],
    )


def load_own_store(path: str | os.PathLike, source: str) -> DemoStore | None:
    """The ``source`` store at ``path`` to append to, or None if there is none yet.

    Only a store of that source is appended to (a human store by ``make teach``, a
    correction store by ``make correct``); anything else there is an error naming it.
    """
    path = Path(path)
    if not path.exists():
        return None
    if not (path / MANIFEST).is_file():
        kind = "a file" if path.is_file() else "a folder without manifest.json"
        raise DemoDataError(
            f"{path} exists but is not a demonstration store ({kind}); choose another name= or move it away"
        )
    store = DemoStore.load(path)
    found = store.manifest.get("source")
    if found != source:
        raise DemoDataError(
            f"{path} is a {found!r} store, not a {source!r} one; only stores of that kind are appended to, "
            "choose another name="
        )
    lengths, seeds = store.manifest.get("episode_lengths", []), store.manifest.get("seeds", [])
    if sum(lengths) != len(store) or len(seeds) != len(lengths):
        raise DemoDataError(f"{path / MANIFEST}: episode_lengths / seeds do not match its frames; re-create the store")
    return store


def append_episodes(
    path: str | os.PathLike, source: str, episodes: Sequence[TensorDict], lists: dict[str, list], info: dict
) -> DemoStore:
    """Append ``episodes`` to the ``source`` store at ``path`` (created if absent), rewriting it atomically.

    Args:
        episodes: new episodes (:func:`episode_frames`); they are renumbered after the stored ones.
        lists: manifest lists extended by the new entries (``seeds``: one per episode, and
            any per-episode or per-run tags); a list the old manifest lacks starts empty.
        info: other manifest fields, written as given.
    """
    old = load_own_store(path, source)
    kept = list(old.frames.split(old.manifest["episode_lengths"], 0)) if old is not None else []
    new = []
    for offset, episode in enumerate(episodes):
        episode = episode.clone()
        episode["episode"] = torch.full_like(episode["episode"], len(kept) + offset)
        new.append(episode)
    manifest = old.manifest if old is not None else {}
    merged = {key: [*manifest.get(key, []), *values] for key, values in lists.items()}
    return DemoStore.write(path, [*kept, *new], info={**info, "source": source, **merged}, overwrite=True)


def concat_episodes(frame_sets: Sequence[TensorDict]) -> TensorDict:
    """Frames of several stores as one set in RAM, episodes renumbered 0, 1, ... in order."""
    parts, offset = [], 0
    for frames in frame_sets:
        frames = frames.clone()  # out of the memory map
        if len(frames):
            frames["episode"] = frames["episode"] - frames["episode"].min() + offset
            offset = int(frames["episode"].max()) + 1
        parts.append(frames)
    return torch.cat(parts, 0)


class PixelTable:
    """The raw frames (``pixels``) of several stores as one table, left where they are.

    Row ``i`` is the ``i``-th frame of the stores taken in order, as
    :func:`concat_episodes` numbers them. Indexing with a tensor of rows gathers just
    those frames (a new tensor of the index's shape + ``[96, 96, 3]``); nothing else is
    read, so a table over memory-mapped stores costs no RAM beyond the pages read.
    """

    def __init__(self, parts: Sequence[torch.Tensor]):
        self.parts = [part for part in parts if len(part)]
        if not self.parts:
            raise DemoDataError("no frames: every store given is empty")
        shapes = {(tuple(part.shape[1:]), part.dtype) for part in self.parts}
        if len(shapes) != 1:
            raise DemoDataError(f"the stores' frames differ in shape or dtype: {sorted(map(str, shapes))}")
        sizes = torch.tensor([len(part) for part in self.parts])
        self.starts = torch.cat([torch.zeros(1, dtype=torch.long), sizes.cumsum(0)])  # part k: rows starts[k]..

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getitem__(self, rows: torch.Tensor) -> torch.Tensor:
        rows = torch.as_tensor(rows, dtype=torch.long)
        frame = self.parts[0].shape[1:]
        if rows.numel() and (rows.min() < 0 or rows.max() >= len(self)):
            raise IndexError(f"frame rows must be in 0..{len(self) - 1}")
        flat = rows.flatten()
        # index_select: about 5 times faster than advanced indexing for a batch of frames
        if len(self.parts) == 1:
            return torch.as_tensor(self.parts[0]).index_select(0, flat).reshape(*rows.shape, *frame)
        part = torch.bucketize(flat, self.starts[1:], right=True)
        out = torch.empty((len(flat), *frame), dtype=self.parts[0].dtype)
        for k in part.unique().tolist():
            where = (part == k).nonzero().squeeze(-1)
            out.index_copy_(0, where, torch.as_tensor(self.parts[k]).index_select(0, flat[where] - self.starts[k]))
        return out.reshape(*rows.shape, *frame)


def _content_hash(frames: TensorDict) -> str:
    digest = hashlib.sha256()
    for key in FRAME_KEYS:
        tensor = frames[key].contiguous()
        digest.update(key.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(
            tensor.view(torch.uint8).numpy().tobytes() if tensor.dtype != torch.bool else tensor.numpy().tobytes()
        )
    return digest.hexdigest()


def _check_files(storage_dir: Path, layout: dict, frames: int) -> None:
    """Every key's memmap file exists with the size the manifest implies.

    Checked before loading: TorchRL would silently re-grow a truncated file with zeros.
    """
    for key, spec in layout.items():
        file = storage_dir / f"{key}.memmap"
        try:
            dtype = getattr(torch, str(spec["dtype"]).removeprefix("torch."))
            expected = frames * math.prod(spec["shape"]) * dtype.itemsize
        except (AttributeError, KeyError, TypeError) as error:
            raise DemoDataError(
                f"{storage_dir.parents[1] / MANIFEST}: bad layout for {key!r} ({error}); re-create the store"
            ) from None
        size = file.stat().st_size if file.is_file() else None
        if size != expected:
            problem = "is missing" if size is None else f"has {size} bytes, expected {expected}"
            raise DemoDataError(f"{file} {problem}; the store is damaged, re-create it")


def _make_buffer(size: int, scratch_dir: Path | None) -> TensorDictReplayBuffer:
    storage = LazyMemmapStorage(max(size, 1), scratch_dir=scratch_dir, existsok=True)
    return TensorDictReplayBuffer(storage=storage)


class DemoStore:
    """A saved set of demonstration episodes.

    Use :meth:`write` to create one from episodes, :meth:`load` to open one. The
    replay buffer (``store.buffer``) samples raw frames; ``store.frames`` is the
    whole memory-mapped TensorDict, in episode order.
    """

    def __init__(self, path: Path, buffer: TensorDictReplayBuffer, manifest: dict):
        self.path = Path(path)
        self.buffer = buffer
        self.manifest = manifest

    # ---------------------------------------------------------------- writing
    @staticmethod
    def check_writable(path: str | os.PathLike, overwrite: bool = False) -> None:
        """Refuse (:class:`DemoDataError`) to write a store over an existing one unless ``overwrite``.

        :meth:`write` checks it; call it first to refuse before spending time collecting.
        """
        if Path(path).exists() and not overwrite:
            raise DemoDataError(f"{path} already exists; pass overwrite=true or choose another name")

    @classmethod
    def write(
        cls, path: str | os.PathLike, episodes: Sequence[TensorDict], info: dict | None = None, overwrite: bool = False
    ) -> DemoStore:
        """Write ``episodes`` (each from :func:`episode_frames`) as a new store at ``path``.

        Args:
            path: the store directory; it must not exist unless ``overwrite``.
            episodes: one TensorDict of frames per episode, in order.
            info: extra manifest fields (source, seeds, expert config, ...).
            overwrite: replace an existing store (only once the new one is complete).
        """
        path = Path(path)
        cls.check_writable(path, overwrite)
        if not episodes:
            raise DemoDataError(f"no episodes to write to {path}")
        missing = sorted({k for e in episodes for k in FRAME_KEYS if k not in e.keys()})
        if missing:
            raise DemoDataError(f"episodes for {path} lack the keys {missing}")
        frames = torch.cat([e.select(*FRAME_KEYS) for e in episodes], 0)

        with atomic_directory(path) as staging:
            buffer = _make_buffer(len(frames), staging / BUFFER / "storage")
            buffer.extend(frames)
            buffer.dumps(staging / BUFFER)
            manifest = {
                "format": FORMAT_VERSION,
                **(info or {}),
                "episodes": int(frames["episode"].unique().numel()),
                "episode_lengths": [len(e) for e in episodes],
                "frames": len(frames),
                "keys": {k: {"dtype": str(frames[k].dtype), "shape": list(frames[k].shape[1:])} for k in FRAME_KEYS},
                "versions": package_versions(),
                "content_sha256": _content_hash(frames),
            }
            write_json(staging / MANIFEST, manifest)
        return cls.load(path)

    # ---------------------------------------------------------------- reading
    @classmethod
    def load(cls, path: str | os.PathLike, verify: bool = False) -> DemoStore:
        """Open the store at ``path`` (memory-mapped; nothing is copied into RAM).

        Args:
            verify: recompute the content hash and compare it with the manifest.
        """
        path = Path(path)
        manifest_path = path / MANIFEST
        if not manifest_path.is_file():
            raise DemoDataError(f"{path} is not a demonstration store (no {MANIFEST}); run `make demos` to make one")
        try:
            manifest = json.loads(manifest_path.read_text())
            frames_expected = int(manifest["frames"])
            expected_hash = str(manifest["content_sha256"])
            layout = {key: manifest["keys"][key] for key in FRAME_KEYS}
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as error:
            raise DemoDataError(
                f"{manifest_path} is unreadable ({type(error).__name__}: {error}); re-create the store"
            ) from None
        _check_files(path / BUFFER / "storage", layout, frames_expected)
        buffer = _make_buffer(frames_expected, path / BUFFER / "storage")
        try:
            buffer.loads(path / BUFFER)
        except Exception as error:  # a truncated or missing memmap file, a bad metadata file
            raise DemoDataError(
                f"{path / BUFFER} is damaged ({type(error).__name__}: {error}); re-create the store"
            ) from None
        store = cls(path, buffer, manifest)
        if len(buffer) != frames_expected:
            raise DemoDataError(
                f"{path} holds {len(buffer)} frames but its manifest says {frames_expected}; re-create the store"
            )
        if verify and _content_hash(store.frames) != expected_hash:
            raise DemoDataError(f"{path}: content does not match the manifest's hash; re-create the store")
        return store

    @property
    def frames(self) -> TensorDict:
        """All frames (memory-mapped), in the order they were written."""
        return self.buffer.storage[: len(self.buffer)]

    def __len__(self) -> int:
        return len(self.buffer)

    def episode(self, index: int) -> TensorDict:
        """The frames of the ``index``-th stored episode."""
        frames = self.frames
        return frames[frames["episode"] == index]

    def bytes_on_disk(self) -> int:
        """Bytes of the stored frames (the memmap files)."""
        return sum(p.stat().st_size for p in (self.path / BUFFER).rglob("*.memmap"))

    def __repr__(self) -> str:
        return f"DemoStore({str(self.path)!r}, episodes={self.manifest['episodes']}, frames={len(self)})"


# -------------------------------------------------------------------- collection in progress
def save_episode(directory: str | os.PathLike, seed: int, frames: TensorDict) -> Path:
    """Write one finished episode (frames from :func:`episode_frames`) as ``<directory>/seed-<seed>.pt``, atomically.

    Plain tensors only (read back with ``weights_only=True``); a temporary file is
    renamed into place, so the file is either whole or absent.
    """
    file = Path(directory) / f"seed-{seed}.pt"
    with atomic_path(file) as tmp:
        torch.save({key: frames[key].contiguous() for key in FRAME_KEYS}, tmp)
    return file


def load_episode(file: str | os.PathLike) -> TensorDict:
    """One episode written by :func:`save_episode`, checked; :class:`DemoDataError` if unusable."""
    file = Path(file)
    try:
        data = torch.load(file, map_location="cpu", weights_only=True)
        frames = TensorDict({key: data[key] for key in FRAME_KEYS}, batch_size=[len(data["pixels"])])
    except Exception as error:
        raise DemoDataError(f"{file} is not a readable episode ({type(error).__name__}); delete it") from None
    if not len(frames) or not bool(frames["done"][-1]) or bool(frames["done"][:-1].any()):
        raise DemoDataError(f"{file} does not hold one whole episode; delete it")
    return frames


class PartialStore:
    """The finished episodes of a store still being collected, one file each, in ``<parent>/.<store>.partial/``.

    ``job.json`` there records what is being collected (``job``: the settings every
    episode's frames depend on, e.g. env and expert config, step limit, versions);
    ``seed-<seed>.pt`` holds each finished episode (:func:`save_episode`). Use::

        partial = PartialStore(store_path, job)
        done = partial.start()          # {seed: frames} finished by an earlier, interrupted run
        ... collect the other seeds, save_episode(partial.path, seed, frames) each ...
        DemoStore.write(store_path, episodes)
        partial.remove()                # only once the store is in place
    """

    def __init__(self, store_path: str | os.PathLike, job: dict):
        store_path = Path(store_path)
        self.path = store_path.with_name(f".{store_path.name}.partial")
        self.job = json.loads(json.dumps(job))  # as it reads back from job.json
        self.discarded: list[str] = []  # what start() threw away of an earlier run, and why

    def start(self) -> dict[int, TensorDict]:
        """Create the directory, or continue it: the finished episodes by seed.

        Episodes of another job (other settings) are discarded, as are unreadable
        files (:attr:`discarded` says so); temporary files of interrupted writes are ignored.
        """
        if self.path.exists() and self._recorded_job() != self.job:
            self.discarded.append(f"discarded {self.path}: its episodes were recorded with other settings")
            shutil.rmtree(self.path)
        if not self.path.exists():
            self.path.mkdir(parents=True)
            write_json(self.path / PARTIAL_JOB, self.job)  # first: a directory without it holds no episodes
            return {}
        finished = {}
        for file in sorted(self.path.glob("seed-*.pt")):
            try:
                finished[int(file.stem.removeprefix("seed-"))] = load_episode(file)
            except ValueError:  # a damaged file (DemoDataError) or a stray name
                self.discarded.append(f"discarded {file}: unreadable, so its episode is recorded again")
                file.unlink()
        return finished

    def _recorded_job(self) -> dict | None:
        try:
            return json.loads((self.path / PARTIAL_JOB).read_text())
        except (OSError, ValueError):
            return None

    def remove(self) -> None:
        """Delete the directory (once the store holding its episodes is written)."""
        shutil.rmtree(self.path, ignore_errors=True)
