"""Stage caching and resume: a re-run redoes only what changed, an interrupted run resumes.

Run on the committed observations sample (3 cameras, 150 samples) through ``run_calibrate``.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

import wandcal.stages.bundle
import wandcal.calib.paper
import wandcal.stages.start
from wandcal.calib.bundle import BundleConfig
from wandcal.calib.camera import Wand
from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.cli import main
from wandcal.stages.cache import StageCache, fingerprint
from wandcal.renders.sample_session import SAMPLE_DIR

WAND = Wand(70.0, 140.0)


def _counting(monkeypatch, module, name, calls=None):
    calls = [] if calls is None else calls
    original = getattr(module, name)

    def wrapped(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)
    return calls


def _start_calls(monkeypatch):
    """Calls of either start (--method bundle's resection start, the paper's) in one list."""
    calls = _counting(monkeypatch, wandcal.calib.paper, "calibrate_paper")
    return _counting(monkeypatch, wandcal.stages.start, "calibrate_resection", calls)


def test_fingerprint_is_exact_and_order_stable():
    a = np.arange(6.0).reshape(2, 3)
    assert fingerprint("x", a, {"b": 1, "a": 2}) == fingerprint("x", a.copy(), {"a": 2, "b": 1})
    b = a.copy()
    b[1, 2] = np.nextafter(b[1, 2], 10)  # one ulp
    assert fingerprint("x", a) != fingerprint("x", b)
    assert fingerprint(BundleConfig()) != fingerprint(BundleConfig(intrinsics="f"))
    assert fingerprint(float("nan")) == fingerprint(float("nan"))
    with pytest.raises(TypeError, match="object"):
        fingerprint(object())


def test_rerun_reuses_every_stage_and_gives_the_same_rig(tmp_path, monkeypatch):
    out = tmp_path / "out"
    first = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    assert first["stages"] == {"detect": None, "start": "computed", "bundle": "computed"}
    rig_before = (out / "rig.json").read_text()
    start_calls = _start_calls(monkeypatch)
    bundle_calls = _counting(monkeypatch, wandcal.stages.bundle, "bundle_adjust")
    second = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    assert second["stages"] == {"detect": None, "start": "reused", "bundle": "reused"}
    assert start_calls == [] and bundle_calls == []
    assert (out / "rig.json").read_text() == rig_before
    for key in ("reproj_rms_px", "wand_score_pct", "rejected", "uncertainties", "cameras"):
        assert second[key] == first[key], key


def test_changed_option_redoes_only_later_stages(tmp_path, monkeypatch):
    out = tmp_path / "out"
    run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    start_calls = _start_calls(monkeypatch)
    changed = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND, bundle=BundleConfig(intrinsics="f+pp"))).report
    assert changed["stages"] == {"detect": None, "start": "reused", "bundle": "computed"}
    assert start_calls == [] and changed["bundle"]["model"] == "f+pp"
    # A different wand changes every stage.
    other = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(Wand(70.0, 141.0))).report
    assert other["stages"] == {"detect": None, "start": "computed", "bundle": "computed"}


def test_overwrite_recomputes(tmp_path):
    out = tmp_path / "out"
    run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    again = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND, overwrite=True)).report
    assert again["stages"] == {"detect": None, "start": "computed", "bundle": "computed"}


def test_interrupted_run_resumes_from_the_last_finished_stage(tmp_path, monkeypatch):
    """Ctrl-C during the bundle adjustment: no rig.json or report.json, the start is kept and
    the next run reuses it."""
    out = tmp_path / "out"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(wandcal.stages.bundle, "bundle_adjust", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    assert sorted(os.listdir(out)) == ["work"]
    assert sorted(os.listdir(out / "work")) == ["samples.csv", "start.stage.npz", "sync.json"]  # no temporary file left
    monkeypatch.undo()
    start_calls = _start_calls(monkeypatch)
    resumed = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    assert resumed["stages"] == {"detect": None, "start": "reused", "bundle": "computed"}
    assert start_calls == []
    fresh = run_calibrate(SAMPLE_DIR, tmp_path / "fresh", CalibrateConfig(WAND)).report
    assert json.loads((out / "rig.json").read_text()) == json.loads((tmp_path / "fresh" / "rig.json").read_text())
    assert resumed["wand_score_pct"] == fresh["wand_score_pct"]


def test_damaged_cache_is_recomputed_not_fatal(tmp_path):
    out = tmp_path / "out"
    run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    (out / "work" / "start.stage.npz").write_bytes(b"PK\x03\x04truncated")
    report = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    assert report["stages"]["start"] == "computed"


def test_stage_cache_keys(tmp_path):
    cache = StageCache(tmp_path / "w")
    assert cache.load("s", "k1") is None and not (tmp_path / "w").exists()
    cache.save("s", "k1", {"x": np.arange(3)})
    assert cache.load("s", "k2") is None
    np.testing.assert_array_equal(cache.load("s", "k1")["x"], np.arange(3))
    assert StageCache(tmp_path / "w", enabled=False).load("s", "k1") is None


def test_samples_csv_holds_every_matched_marker(tmp_path):
    out = tmp_path / "out"
    report = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(WAND)).report
    with open(out / "work" / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["sample", "camera", "marker", "u", "v"]
    with open(SAMPLE_DIR / "observations.csv", newline="") as f:
        n_obs = sum(1 for _ in csv.DictReader(f))
    assert len(rows) == n_obs  # hardware-synchronised sample: one row per observed marker
    assert len({r["sample"] for r in rows}) == report["n_samples_read"]
    samples = [int(r["sample"]) for r in rows]
    assert samples == sorted(samples)


def test_cli_overwrite_flag(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140"]) == 0
    assert main(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--overwrite"]) == 0
    assert json.loads((out / "report.json").read_text())["stages"]["start"] == "computed"


def test_summary_names_rejections_offsets_and_reused_stages():
    from wandcal.stages.report import format_calibration_summary

    report = {"cameras": {"cam0": {"n_frames": 10, "reproj_rms_px": 0.1, "focal_px": 800.0}}, "method": "bundle",
              "reference": "cam0", "n_samples": 10, "reproj_rms_px": 0.1, "wand_score_pct": 0.5, "wand_mean_mm": 210.0,
              "rejected": [{"reason": "marker"}, {"reason": "marker"}, {"reason": "swapped"}], "left_out": [],
              "sync": {"cameras": {"cam0": {"applied": True, "offset_frames": 0, "confidence": None},
                                   "cam1": {"applied": True, "offset_frames": -12, "confidence": 0.81},
                                   "cam2": {"applied": False, "offset_frames": 0, "confidence": 0.2,
                                            "status": "not applied, offset 0 kept: ambiguous"}}},
              "stages": {"detect": None, "start": "reused", "bundle": "computed"}}
    report["sync"]["subframe"] = {"reference": "cam0", "method": "cubic", "n_interpolated": 40, "n_dropped": 2,
                                  "cameras": {"cam1": {"clock": {"applied": True, "shift_s": 0.00525, "rate_ppm": 0.0}},
                                              "cam2": {"clock": None}}}
    text = format_calibration_summary(report)
    assert "single markers dropped 2, A/C swaps repaired 1" in text
    assert "start offsets applied: cam1 -12 frames (confidence 0.81)" in text
    assert "cam2 (not applied, offset 0 kept: ambiguous)" in text
    assert "reused from the work folder: start" in text
    assert "40 views interpolated (cubic), 2 left out; clock shifts applied: cam1 +5.25 ms" in text


def test_summary_says_when_the_score_test_chose_f_alone():
    """The bundle line names the score test only where it left f the one model fitted."""
    from wandcal.stages.report import format_calibration_summary

    tests = {"f+pp": {"chi2": 3.0, "dof": 4, "limit": 20.0, "camera": "cam0", "camera_chi2": 2.0, "camera_dof": 2,
                      "camera_limit": 14.0}}
    base = {"cameras": {"cam0": {"n_frames": 10, "reproj_rms_px": 0.1, "focal_px": 800.0}}, "method": "bundle",
            "reference": "cam0", "n_samples": 10, "reproj_rms_px": 0.1, "wand_score_pct": 0.5, "wand_mean_mm": 210.0,
            "rejected": [], "left_out": [], "stages": {}}
    bundle = {"model": "f", "sigma_px": 0.5, "n_samples_used": 10}
    alone = format_calibration_summary({**base, "bundle": {**bundle, "model_scores_px": {"f": 0.5}, "model_tests": tests}})
    walked = format_calibration_summary({**base, "bundle": {**bundle, "model_scores_px": {"f": 0.5, "f+pp": 0.51},
                                                             "model_tests": tests}})
    assert "auto: the score test at its fit leaves no richer model able to fit better by the least gain" in alone
    assert "score test" not in walked and "bundle adjustment: model f, pixel noise 0.500 px" in walked
