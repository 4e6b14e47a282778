"""Checkpoints: written atomically, read back as plain data only, checked before anything is built.

A run directory's ``checkpoint.pt`` (best validation) and ``last.pt`` (for
``resume=true``) hold state dicts, the resolved config, package versions and the
data manifest. :func:`read_checkpoint` is the one reader, for every command that
opens one (evaluation, ``load_driver``, ``train.init_from``, ``resume=true``,
``carbc.report``, DAgger): ``torch.load(weights_only=True)`` unpickles only tensors
and plain data, and the codec and network configs inside must name carbc's own
classes (:mod:`carbc.learning.registry`), its ``env.id`` an env carbc drives, and any other
``_target_`` a known library class, so a shared run directory never runs code.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch

from carbc.files import atomic_path
from carbc.learning import registry

__all__ = ["CHECKPOINT", "LAST", "CheckpointError", "read_checkpoint", "save_checkpoint"]

CHECKPOINT = "checkpoint.pt"  # the best validation state: what evaluation drives
LAST = "last.pt"  # the latest state (weights, optimiser, RNG) for resume=true


class CheckpointError(RuntimeError):
    """A run directory or checkpoint is missing or unusable; the message says which."""


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write ``state`` (``network`` state dict, resolved ``config``, ...) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _load_failure(file: Path, error: Exception) -> str:
    """Why ``torch.load(file, weights_only=True)`` failed, in one clause."""
    if isinstance(error, pickle.UnpicklingError):  # torch's refusal of anything but tensors and plain data
        return "it holds pickled code or objects, which torch.load(weights_only=True) refuses to run"
    first = " ".join(str(error).split()).split(". ")[0]
    what = f"{type(error).__name__}: {first}" if first else type(error).__name__
    return f"it is truncated or damaged ({file.stat().st_size} bytes; {what})"


def read_checkpoint(
    run_dir,
    key: str = "run_dir",
    advice: str = "re-train or pick another run",
    mmap: bool = False,
    allowed: frozenset[str] = frozenset(),
) -> dict:
    """The checkpoint of a run directory (or a checkpoint file), checked; :class:`CheckpointError` if unusable.

    Args:
        run_dir: a run directory (its ``checkpoint.pt``) or a checkpoint file.
        key: the setting that named ``run_dir``, for the error message.
        advice: what the user should do with an unusable file.
        mmap: map the tensors instead of reading them (for callers that only need the config).
        allowed: more ``_target_`` names the saved config may hold: those of the config this
            very command was given (:func:`registry.targets_of`), e.g. a logger of the user's own
            that a run started by the same command line saved.
    """
    run_dir = Path(run_dir)
    file = run_dir / CHECKPOINT if run_dir.is_dir() else run_dir
    if not file.is_file():
        raise CheckpointError(f"{file} does not exist; give {key}=<a training run directory with {CHECKPOINT}>")
    try:
        checkpoint = torch.load(file, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as error:
        raise CheckpointError(
            f"{file} is not a readable carbc checkpoint: {_load_failure(file, error)}; {advice}"
        ) from None
    config = checkpoint.get("config") if isinstance(checkpoint, dict) else None
    if not (isinstance(config, dict) and "network" in checkpoint and "env" in config):  # what every load needs
        raise CheckpointError(
            f"{file} is not a readable carbc checkpoint: it lacks the network weights or the resolved config; {advice}"
        )
    try:
        registry.check_saved_config(config, allowed=allowed)
    except ValueError as error:
        raise CheckpointError(f"{file}: {error}; {advice}") from None
    return checkpoint
