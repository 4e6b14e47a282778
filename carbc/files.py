"""Files and directories written atomically: staged beside the target, then renamed into place.

A reader (or a crash, even ``kill -9``) never sees half a file: it finds the old one or
the new one, and at most a stale temporary file beside it (a dot-name ending in
``.tmp<suffix>``), which no reader looks at. Every write in carbc that a user could
find half-done goes through :func:`atomic_path` or :func:`atomic_directory`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_directory", "atomic_path", "atomic_write_text", "replace_directory", "write_json"]


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """``with atomic_path(target) as tmp: write(tmp)``: ``tmp`` replaces ``target`` once the block succeeds.

    ``tmp`` is in the same directory (so the rename is atomic) and keeps the target's
    suffix (so writers that pick a format by suffix pick the right one). Parent
    directories are created; on any error ``tmp`` is removed and ``target`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # gone already after a successful replace


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | os.PathLike, data) -> Path:
    """``data`` as indented JSON at ``path``, atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def replace_directory(staging: Path, path: Path) -> None:
    """Move a finished directory into place; an old one at ``path`` is removed only after the new one is in."""
    if not path.exists():
        staging.rename(path)
        return
    retired = path.with_name(f".{path.name}.old-{os.getpid()}")
    path.rename(retired)
    try:
        staging.rename(path)
    except BaseException:
        retired.rename(path)
        raise
    shutil.rmtree(retired, ignore_errors=True)


@contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """``with atomic_directory(target) as staging: fill(staging)``: ``staging`` replaces ``target`` on success.

    On any error the staging directory is removed and ``target`` (old or absent) is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield staging
        replace_directory(staging, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)  # gone already after a successful move
