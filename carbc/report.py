"""``python -m carbc.report <dirs or globs>``: one table and one plot for many training runs.

Each argument is a run (a directory holding ``checkpoint.pt`` and ``summary.json``, what
``python -m carbc.train`` leaves), a directory searched recursively for runs (a Hydra
multirun sweep, ``experiments/``), or a glob (``experiments/heads_*/*``, ``**`` allowed).
The Markdown table has one row per run and one column per choice on which the runs
differ (``head``: ``multilabel`` vs ``multilabel_fine``, ``optimizer.lr``, ... from Hydra's
``.hydra/`` record; see :mod:`carbc.reports.tables`), then the training-time score, the
course ``leaderboard`` score, the ``benchmark`` mean ± std, the ratio to the expert and
the training seconds; rows are sorted by leaderboard score. It is written to
``<out>/<name>.md`` next to a bar plot ``<out>/<name>.png``; ``out`` defaults to the
deepest directory holding all the runs. A bad or refused file ends in one ``error:``
line, exit code 2, and nothing written.

    python -m carbc.report experiments/train/multirun/2026-12-12_10-00-00
    python -m carbc.report 'experiments/heads_*/*' --out experiments --name heads
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from carbc.learning.checkpoints import CHECKPOINT
from carbc.reports.tables import SUMMARY, ReportError, common_parent, find_runs, markdown_table, summarise, write_rows

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m carbc.report <dirs or globs> [--out DIR] [--name NAME]``; returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m carbc.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="run directories, directories holding runs, or globs")
    parser.add_argument("--out", default=None, help="output directory (default: the runs' common parent)")
    parser.add_argument("--name", default="report", help="file name stem of the .md and .png (default: report)")
    args = parser.parse_args(argv)
    runs = find_runs(args.paths)
    if not runs:
        print(
            f"error: no training runs (directories with {CHECKPOINT} and {SUMMARY}) found in "
            f"{', '.join(args.paths)}; pass run directories, a sweep directory or a glob",
            file=sys.stderr,
        )
        return 2
    out = Path(args.out) if args.out is not None else common_parent(runs)
    try:
        rows = summarise(runs)
        md_path, png_path = write_rows(rows, out, args.name)
    except ReportError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"error: cannot write the report to {out} ({error}); pick another --out", file=sys.stderr)
        return 2
    print(markdown_table(rows, relative_to=out), end="")
    print(f"wrote {md_path}\nwrote {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
