"""Benchmarks are commands, not timed tests: these only check that they run and report sanely."""

from pipeline.bench import format_bench_table
from pipeline.bench_scale import _run_one


def test_scale_child_calibrates_a_small_ring_and_reports_memory():
    """2 cameras x 120 samples: a child process calibrates and reports time, memory and errors
    (noise 0.5 px; the two cameras face each other across the ring, so the bands are loose)."""
    r = _run_one(2, 120)
    assert r["n_views"] == 240 and r["time_s"] > 0 and 20 < r["peak_rss_mb"] < 4096
    assert 0 < r["worst_focal_pct"] < 3 and 0 < r["worst_position_mm"] < 50


def test_format_bench_table_prints_every_row():
    text = format_bench_table({"title": "t", "machine": "m", "tables": [
        {"title": "x", "columns": ["a", "b"], "rows": [[1, 2.5], ["z", float("nan")]], "notes": ["n"]}]})
    assert "machine: m" in text and "2.500" in text and "  n" in text and text.count("\n") >= 6
