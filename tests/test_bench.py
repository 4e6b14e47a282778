"""``make bench``: one table of side-by-side ratios, written as JSON (a quick run: the ratios are noisy)."""

from __future__ import annotations

import json
import math

import pytest

from carbc.bench import ROW_ORDER, Row, main
from carbc.sim.workers import available_cores


def test_row_bounds_read_the_right_way():
    assert Row("a", "", 9.0, "", 10.0, "steps/s", 0.85).passed
    assert not Row("a", "", 8.0, "", 10.0, "steps/s", 0.85).passed
    assert Row("b", "", 1.0, "", 10.0, "s/step", 0.10, better="lower").passed
    assert not Row("b", "", 2.0, "", 10.0, "s/step", 0.10, better="lower").passed
    assert Row("c", "", 1.0, "", 2.0, "x", None).passed is None


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    rows = main(["--quick", "--out", str(out)])
    return rows, json.loads(out.read_text())


@pytest.mark.slow
def test_quick_bench_writes_every_row_as_json(quick_bench):
    rows, written = quick_bench
    names = [*ROW_ORDER, *(f"scaling_{w}" for w in range(2, available_cores() + 1))]  # 2 .. the cores present
    assert [row.name for row in rows] == names
    assert [row["name"] for row in written["rows"]] == names
    for row in written["rows"]:
        assert row["measured_value"] > 0 and row["baseline_value"] > 0 and math.isfinite(row["ratio"])
        assert row["ratio"] == pytest.approx(row["measured_value"] / row["baseline_value"])
    assert written["failed"] == [row["name"] for row in written["rows"] if row["passed"] is False]
    assert written["settings"]["overrides"][0] == "paths.root_dir=."
    assert written["settings"]["env"]["frame_stack"] == 1  # the default pipeline
    assert {"cpu", "cpu_capability", "threads", "platform", "python"} <= set(written["settings"]["machine"])


@pytest.mark.slow
def test_stored_bytes_per_step_are_about_one_frame(quick_bench):
    storage = {row.name: row for row in quick_bench[0]}["storage"]
    # pixels (27,648 B) + action, reward, episode, step, done, index + the manifest spread over few steps
    assert 1.0 < storage.ratio < 1.1
