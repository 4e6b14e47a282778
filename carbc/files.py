"""Small files written atomically: a temporary file beside the target, then ``os.replace``.

A reader (or a crash) never sees half a file: it finds the old one or the new one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["atomic_write_text", "write_json"]


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` (parent directories created) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | os.PathLike, data) -> Path:
    """``data`` as indented JSON at ``path``, atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")
