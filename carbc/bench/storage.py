"""Row ``storage``: bytes on disk per stored step (a cost).

All the files of a :class:`carbc.demos.store.DemoStore` holding the collected
episodes, per stored step, over one raw RGB frame (96x96x3, 27,648 B). Bound:
ratio <= 1.1.
"""

from __future__ import annotations

from carbc.bench.core import RGB_FRAME_BYTES, Row
from carbc.demos.store import DemoStore

__all__ = ["bench_storage"]


def bench_storage(store: DemoStore) -> Row:
    """Row ``storage``: bytes of all the store's files per stored step, over one RGB frame."""
    stored = sum(f.stat().st_size for f in store.path.rglob("*") if f.is_file())
    return Row(
        "storage",
        "DemoStore bytes on disk per step",
        stored / len(store),
        "one RGB frame 96x96x3",
        RGB_FRAME_BYTES,
        "B/step",
        1.1,
        better="lower",
    )
