"""Benchmarks are commands, not timed tests: these only check that they run and report sanely."""

import pytest

from wandcal.bench.scale import _run_one, median_run, parse_sizes
from wandcal.bench.tables import format_bench_table


def test_scale_child_calibrates_a_small_ring_and_reports_memory():
    """2 cameras x 120 samples: a child process calibrates and reports time, memory and errors
    (noise 0.5 px; the two cameras face each other across the ring, so the bands are loose)."""
    r = _run_one(2, 120, oracle=True)
    assert r["n_views"] == 240 and r["time_s"] > 0 and 20 < r["peak_rss_mb"] < 4096
    assert 0 < r["worst_focal_pct"] < 3 and 0 < r["worst_position_mm"] < 50 and 0 < r["worst_rotation_deg"] < 5
    assert isinstance(r["n_rejected"], int) and r["n_rejected"] >= 0
    stages = [r[k] for k in ("read_s", "start_s", "bundle_s", "model_s", "report_s")]
    assert min(stages) >= 0 and abs(sum(stages) - r["time_s"]) < 1e-9 * r["time_s"]  # the stages make the total
    # the oracle (the chosen model, started from the truth) runs and lands in the calibration's loose band
    assert r["oracle_s"] > 0 and 0 < r["oracle_worst_mm"] < 50
    assert r["cpu_s"] > 0 and r["oracle_cpu_s"] > 0  # process CPU beside the wall times


def test_scale_repeats_are_medians_of_their_runs():
    """--repeat: each time the median of the runs', the ratios the median of each run's own ratio
    (the median of ratios 4.0, 2.0, 3.0 is 3.0, not 7 / 2.2), the rest the first run's, which
    every run must share."""
    runs = [dict(time_s=t, oracle_s=o, cpu_s=t, oracle_cpu_s=o / 2, read_s=t / 4, start_s=0.1, bundle_s=0.1,
                 model_s=0.1, report_s=0.1, peak_rss_mb=m, model=k)
            for t, o, m, k in ((8.0, 2.0, 100.0, "f"), (7.0, 3.5, 300.0, "f"), (6.0, 2.0, 200.0, "f"))]
    r = median_run(runs)
    assert r["time_s"] == 7.0 and r["oracle_s"] == 2.0 and r["read_s"] == 1.75 and r["peak_rss_mb"] == 200.0
    assert r["ratio"] == 3.0 and r["cpu_ratio"] == 6.0 and r["model"] == "f"
    with pytest.raises(RuntimeError, match="disagree on model"):
        median_run([dict(runs[0], model="f"), dict(runs[0], model="full")])


def test_bench_repeat_is_checked(capsys):
    from wandcal.cli import main

    assert main(["bench", "scale", "--repeat", "0"]) == 2
    assert "--repeat must be a positive integer, got 0" in capsys.readouterr().err
    assert main(["bench", "lens", "--repeat", "2"]) == 2
    assert "--repeat is an option of `wandcal bench scale`" in capsys.readouterr().err


def test_scale_sizes_are_parsed_and_checked():
    assert parse_sizes("24x5000, 48X20000") == [(24, 5000), (48, 20000)]
    for bad in ("24", "1x500", "24x10", "ax5", "24x5000,"):
        with pytest.raises(ValueError, match="--sizes must be CAMERASxSAMPLES"):
            parse_sizes(bad)


def test_format_bench_table_prints_every_row():
    text = format_bench_table({"title": "t", "machine": "m", "tables": [
        {"title": "x", "columns": ["a", "b"], "rows": [[1, 2.5], ["z", float("nan")]], "notes": ["n"]}]})
    assert "machine: m" in text and "2.500" in text and "  n" in text and text.count("\n") >= 6


def test_bench_bundle_scores_and_honesty_table():
    """rejection_scores on a hand-made list (one swapped view found, one marker view found with
    the wrong marker, one good view listed as "sample"), and the honesty table for one seed:
    both scenes, every free parameter counted (stereo: 2 focal + 3 rotation + 3 position; ring3:
    3 x (f, cx, cy, k1, k2) + 2 x 6 pose values), sane shares (measured 87.5 % of 8 within 2
    sigma, RMS z 1.30 for stereo; one seed is few values, so only a loose band)."""
    from wandcal.bench.bundle import honesty_table, rejection_scores

    rec = [dict(camera="cam1", frame=3, reason="swapped"), dict(camera="cam2", frame=5, reason="marker", marker="A"),
           dict(camera="cam0", frame=5, reason="sample")]
    sc = rejection_scores(rec, {("cam1", 3): "swapped", ("cam2", 5): "marker B"})
    assert sc["recall"] == 1.0 and abs(sc["precision"] - 2 / 3) < 1e-12 and sc["cause_precision"] == 1.0
    assert sc["right_cause"] == 0.5 and sc["sample_precision"] == 1.0 and sc["reasons"]["sample"] == 1
    table = honesty_table(1)
    assert [r[0] for r in table["rows"]] == ["stereo", "ring3"]
    assert [r[3] for r in table["rows"]] == [8, 27]
    for row in table["rows"]:
        assert 50.0 <= row[4] <= 100.0 and 0.2 < row[5] < 3.0, row
