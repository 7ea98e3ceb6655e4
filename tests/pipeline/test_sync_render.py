"""Unsynchronised rendered sessions calibrated end to end: the synchronizer finds every camera's
start offset, matches the cameras below a frame, and the calibration is that of a synchronised
session.

``ci-small`` (4 cameras, 30 Hz) with start offsets up to +-50 frames per camera (so up to 100
between two cameras), 0.5 ms time-stamp jitter and dropped frames. The jitter is real: the
cameras expose up to 3 ms apart, so the wand moves between their images (about 10 px per frame).
Each sample is formed at a reference frame's instant with the other cameras interpolated to it
(:mod:`wandcal.sync.subframe`); with the nearest frames instead, the calibration is ten times worse
than a synchronised session's. The true session clock (``ground_truth/camera_frames.csv``) in
place of the cameras' own time stamps isolates the offsets.

Errors against ``ground_truth/rig.json``, worst camera, ``wandcal render ci-small --frames 240
--sync-offset 50`` with 2 % of frames dropped, calibrated from its frames, seeds 3, 5, 6, 7, 8, 9:

- synchronised (``--jitter-ms 0``): focal 0.0042-0.0114 %, rotation 0.0007-0.0014 deg, position
  0.146-0.363 mm;
- 0.5 ms jitter, interpolated (cubic, the default): 0.0047-0.0115 %, 0.0007-0.0023 deg,
  0.149-0.396 mm (linear, seeds 3, 5, 6: 0.021-0.032 %, 0.0034-0.1 deg, 0.56-3.8 mm);
- 0.5 ms jitter, nearest frames (interpolation off), seeds 3, 5, 6: 0.073-0.162 %,
  0.020-0.038 deg, 1.5-3.7 mm.
"""

import csv
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import Wand
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.stages.report import format_calibration_summary
from wandcal.cli import main
from wandcal.formats.json_io import read_json, read_rig_json, write_json_atomic, write_observations_csv
from wandcal.render_cmd import run_render
from wandcal.renders.presets import ci_small
from wandcal.renders.render import plan_session
from wandcal.renders.timing import SyncConfig

WAND = Wand(70.0, 140.0)
SYNC = SyncConfig(max_offset_frames=50, jitter_ms=0.5)


def _scene(dropped_rate=0.02):
    rs = ci_small()
    return dataclasses.replace(rs, sync=SYNC, faults=dataclasses.replace(rs.faults, dropped_rate=dropped_rate))


def _true_offsets(faults: dict, reference: str) -> dict:
    clock = {n: c["clock"]["start_offset_frames"] for n, c in faults["cameras"].items()}
    return {n: clock[n] - clock[reference] for n in clock}


def _worst_errors(rig, truth, reference) -> tuple:
    errs = compare_rigs(rig, rig_in_camera_frame(truth, reference))
    return tuple(max(getattr(e, k) for e in errs) for k in ("focal_pct", "rotation_deg", "position_mm"))


def _assert_close_rigs(a, b, focal_pct, rotation_deg, position_mm):
    for e in compare_rigs(a, b):
        assert e.focal_pct < focal_pct and e.rotation_deg < rotation_deg and e.position_mm < position_mm, e


def test_render_cli_makes_unsynchronised_cameras(tmp_path, capsys):
    """``--sync-offset``, ``--jitter-ms`` and ``--clock-ppm`` replace the preset's clocks; the
    true offsets are in ground_truth/faults.json; a bad value names the key."""
    out = tmp_path / "s"
    assert main(["render", "ci-small", "-o", str(out), "--frames", "2", "--seed", "3", "--sync-offset", "50",
                 "--jitter-ms", "0.5"]) == 0
    faults = read_json(out / "ground_truth" / "faults.json")
    assert faults["sync"] == {"max_offset_frames": 50, "clock_ppm": 0.0, "jitter_ms": 0.5}
    offsets = [c["clock"]["start_offset_frames"] for c in faults["cameras"].values()]
    assert all(-50 <= o <= 50 for o in offsets) and len(set(offsets)) > 1
    assert "offset" in capsys.readouterr().out
    assert main(["render", "ci-small", "-o", str(tmp_path / "t"), "--frames", "2", "--jitter-ms", "-1"]) == 2
    assert "sync.jitter_ms must be a number >= 0, got -1.0 (float)" in capsys.readouterr().err


def test_ground_truth_by_frame_number_and_by_the_session_clock(tmp_path):
    """The ground truth of a render (exact projections; seed 3, 240 frames, 3 % dropped) written
    with each camera's own frame numbers and no time_s: every offset is recovered (measured
    relative to cam1: cam0 +16, cam2 -55, cam3 -16 frames, confidence 0.75-0.88), and equal
    frame numbers (after the offsets) are matched whole, so the 0.5 ms jitter stays in the rig:
    worst focal 0.089 %, rotation 0.019 deg, position 2.9 mm, bands (0, 0.3 %], (0, 0.06 deg],
    (0, 6 mm]. The same rows with the true session times (time_s): interpolated to the
    reference's instants, measured 0.0008 %, 0.0001 deg, 0.023 mm (the same session without
    jitter calibrates exactly, 2e-13 %); bands (0, 0.004 %], (0, 0.0005 deg], (0, 0.1 mm]."""
    plan = plan_session(_scene(0.03), 240, np.random.default_rng(3))
    obs = plan.observations()
    cameras = {c.name: {"width": c.width, "height": c.height} for c in plan.render_scene.cameras}
    for name, times in (("own", None), ("clock", plan.frame_times())):
        (tmp_path / name).mkdir()
        write_json_atomic(tmp_path / name / "cameras.json", cameras)
        write_observations_csv(tmp_path / name / "observations.csv", obs, time_s=times)
    own = run_calibrate(tmp_path / "own", tmp_path / "own_out", CalibrateConfig(WAND)).report
    clock = run_calibrate(tmp_path / "clock", tmp_path / "clock_out", CalibrateConfig(WAND)).report
    assert own["sync"]["matched_by"] == "frame" and own["sync"]["subframe"] is None
    assert clock["sync"]["matched_by"] == "time_s" and clock["sync"]["subframe"]["n_interpolated"] > 500
    truth = {cp.camera.name: cp.clock.offset_frames for cp in plan.cameras}
    ref = own["sync"]["reference"]
    est = {n: c["offset_frames"] for n, c in own["sync"]["cameras"].items()}
    assert est == {n: truth[n] - truth[ref] for n in truth}, f"estimated {est}, true {truth} (frames)"
    assert all(c["offset_frames"] == 0 for c in clock["sync"]["cameras"].values())
    for name, report, bands in (("own", own, (0.3, 0.06, 6.0)), ("clock", clock, (0.004, 0.0005, 0.1))):
        rig, _ = read_rig_json(tmp_path / f"{name}_out" / "rig.json")
        focal, rot, pos = _worst_errors(rig, plan.render_scene.scene.rig, report["reference"])
        assert 0 < focal <= bands[0] and 0 < rot <= bands[1] and 0 < pos <= bands[2], \
            f"{name}: worst focal {focal:.5f} %, rotation {rot:.5f} deg, position {pos:.4f} mm"


def _retimed(work: Path, folder: Path, time_of) -> Path:
    """A work folder with ``work``'s cameras.json and observations.csv, each row's ``time_s``
    replaced by ``time_of(row)``."""
    folder.mkdir()
    shutil.copy(work / "cameras.json", folder / "cameras.json")
    with open(work / "observations.csv", newline="") as f, open(folder / "observations.csv", "w", newline="") as g:
        rows = csv.DictReader(f)
        writer = csv.DictWriter(g, rows.fieldnames, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "time_s": time_of(row)})
    return folder


def _with_true_times(base: Path, name: str) -> Path:
    """``base / name``: the fixture's detected rows with the true session times
    (``ground_truth/camera_frames.csv``) in place of the cameras' own time stamps."""
    true_time = {}
    with open(base / "session" / "ground_truth" / "camera_frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            true_time[(row["camera"], row["frame"])] = row["time_s"]
    return _retimed(base / "out" / "work", base / name, lambda row: true_time[(row["camera"], row["frame"])])


@pytest.fixture(scope="module")
def unsynchronised(tmp_path_factory):
    """``wandcal render ci-small --seed 3 --frames 240 --sync-offset 50 --jitter-ms 0.5`` with 2 %
    of the frames dropped, calibrated from its frames (detection into OUT/work)."""
    base = tmp_path_factory.mktemp("unsync")
    run_render(_scene(), base / "session", seed=3, n_frames=240, progress=False)
    report = run_calibrate(base / "session", base / "out", CalibrateConfig(WAND, jobs=2)).report
    return base, report


def test_frames_end_to_end_recovers_every_offset(unsynchronised):
    """Timestamps start at 0 in every camera; the offsets found (whole frames added to them)
    are the true ones (measured relative to cam1: cam0 +16, cam2 -55, cam3 -16; confidence
    0.82-0.89, bound 0.6) and applied; the report says so. Below a frame: every non-reference
    view interpolated or extrapolated (564 and 22 measured; none nearest or dropped), and no
    fractional shift applied (the jitter is in the time stamps; best shifts 0.001-0.012 ms)."""
    base, report = unsynchronised
    sync = report["sync"]
    assert sync["matched_by"] == "time_s" and abs(sync["period_s"] - 1 / 30) < 1e-6
    faults = read_json(base / "session" / "ground_truth" / "faults.json")
    est = {n: c["offset_frames"] for n, c in sync["cameras"].items()}
    assert est == _true_offsets(faults, sync["reference"])
    assert max(abs(v) for v in est.values()) > 30  # really unsynchronised
    for name, c in sync["cameras"].items():
        assert c["applied"], f"{name}: {c['status']}"
        assert c["status"] == "reference" or c["confidence"] > 0.6, (name, c)
    sub = sync["subframe"]
    assert sub["reference"] == sync["reference"] and sub["n_interpolated"] > 500, sub
    assert sub["n_nearest"] + sub["n_dropped"] <= 5, sub
    for name, c in sub["cameras"].items():
        assert c["clock"] is None or (not c["clock"]["applied"] and abs(c["clock"]["estimate_shift_s"]) < 1e-4), c
    assert json.loads((base / "out" / "report.json").read_text())["sync"] == sync


def test_frames_end_to_end_calibrates_like_a_synchronised_session(unsynchronised):
    """Errors against ground_truth/rig.json, worst camera, seed 3: focal 0.0054 %, rotation
    0.0017 deg, position 0.149 mm (the synchronised session: 0.0042 %, 0.0009 deg, 0.146 mm;
    the nearest frames: 0.081 %, 0.020 deg, 2.7 mm). Bands 1.5 times the synchronised band's top
    over six seeds (module docstring): (0, 0.017 %], (0, 0.0021 deg], (0, 0.54 mm]. The same
    detected rows with the true session times (camera_frames.csv) in place of the cameras' own
    time stamps give as many samples and the same rig to 0.002 %, 0.0005 deg, 0.03 mm
    (measured 0.0003 %, 0.00006 deg, 0.008 mm: the offsets are whole periods of the period
    fitted to the jittered stamps, a few microseconds off over 55 frames)."""
    base, report = unsynchronised
    session = base / "session"
    clock = _with_true_times(base, "clock")
    oracle = run_calibrate(clock, base / "clock_out", CalibrateConfig(WAND)).report
    assert all(c["offset_frames"] == 0 for c in oracle["sync"]["cameras"].values())
    assert oracle["n_samples"] == report["n_samples"]
    rig, _ = read_rig_json(base / "out" / "rig.json")
    _assert_close_rigs(rig, read_rig_json(base / "clock_out" / "rig.json")[0], 0.002, 0.0005, 0.03)
    truth, _ = read_rig_json(session / "ground_truth" / "rig.json")
    focal, rot, pos = _worst_errors(rig, truth, report["reference"])
    assert 0 < focal <= 0.017 and 0 < rot <= 0.0021 and 0 < pos <= 0.54, \
        f"worst focal {focal:.5f} %, rotation {rot:.5f} deg, position {pos:.4f} mm"


def test_fractional_start_offsets_found_end_to_end(unsynchronised):
    """The renderer's start offsets are whole frames; a real camera's are not. The detected rows
    with 0.4, -0.25 and 0.1 of a frame added to the time stamps of the three cameras other than
    the reference: every fraction is found from the wand (measured within 0.012 ms of the
    truth, bound 0.2 ms; median Sampson distance 98-99 % lower) and applied, and the rig is that
    of the unshifted rows to 0.0035 %, 0.0007 deg, 0.052 mm (bounds 0.01 %, 0.002 deg, 0.15 mm;
    seeds 5, 6 measured 0.0026 / 0.0007 %, 0.0003 / 0.0002 deg, 0.058 / 0.014 mm). Without the
    fractions found (``refine="off"``) the same rows calibrate to 3.0 %, 1.7 deg, 72 mm."""
    base, report = unsynchronised
    work = base / "out" / "work"
    others = sorted(n for n in report["sync"]["cameras"] if n != report["sync"]["reference"])
    added = dict(zip(others, np.array([0.4, -0.25, 0.1]) / 30.0))
    shifted = _retimed(work, base / "fractional",
                       lambda row: f"{float(row['time_s']) + added.get(row['camera'], 0.0):.7f}")
    out = run_calibrate(shifted, base / "fractional_out", CalibrateConfig(WAND)).report
    sync = out["sync"]
    assert {n: c["offset_frames"] for n, c in sync["cameras"].items()} == \
        {n: c["offset_frames"] for n, c in report["sync"]["cameras"].items()}
    for name, extra in added.items():
        clock = sync["subframe"]["cameras"][name]["clock"]
        assert clock["applied"] and abs(clock["shift_s"] + extra) < 2e-4 and clock["improvement"] > 0.9, (name, clock)
    # the bundle adjustment confirms every true shift (wandcal.stages.bundle.check_clock_shifts):
    # pixel noise measured 0.0082 px with the three shifts, 0.23-0.32 px without each (bound 2 times)
    checks = sync["clock_checks"]
    assert [(c["camera"], c["undone"]) for c in checks] == [(n, False) for n in added], checks
    assert all(c["sigma_px_without"] > 2 * c["sigma_px_with"] for c in checks), checks
    rig, _ = read_rig_json(base / "fractional_out" / "rig.json")
    _assert_close_rigs(rig, read_rig_json(base / "out" / "rig.json")[0], 0.01, 0.002, 0.15)


def test_a_wrong_clock_shift_is_undone_by_the_bundle_adjustment(unsynchronised, monkeypatch):
    """The epipolar check can apply a shift to a synchronised camera when the lens is distorted
    (studio12: -0.23 ms on cam3, rotation error 0.02 -> 0.24 deg). Here the rows with the true
    session times, and the check made to apply +0.2 of a frame (6.7 ms) to one camera: the
    bundle adjustment fits better without it (pixel noise measured 0.0081 px without, 0.262 px
    with; bound 5 times), so the shift is undone, the report says so, and the rig is that of the same rows
    without the fault to 0.002 %, 0.0005 deg, 0.03 mm (the bands of the test above). A second
    run into the same folder reuses the verdict (stage ``clocks``) and gives the same rig."""
    import wandcal.sync.match as sync_module

    base, _ = unsynchronised
    rows = _with_true_times(base, "wrong_clock")
    oracle = run_calibrate(rows, base / "wrong_clock_oracle", CalibrateConfig(WAND)).report
    victim = sorted(n for n in oracle["sync"]["cameras"] if n != oracle["sync"]["reference"])[0]
    real = sync_module.refine_clock

    def wrong(name, *args, **kwargs):
        fit = real(name, *args, **kwargs)
        return dataclasses.replace(fit, shift_s=0.2 / 30, applied=True, status="applied") if name == victim else fit

    monkeypatch.setattr(sync_module, "refine_clock", wrong)
    for run in range(2):
        out = run_calibrate(rows, base / "wrong_clock_out", CalibrateConfig(WAND)).report
        assert out["stages"]["clocks"] == ("computed", "reused")[run]
        checks = out["sync"]["clock_checks"]
        assert [(c["camera"], c["undone"]) for c in checks] == [(victim, True)], checks
        assert checks[0]["sigma_px_with"] > 5 * checks[0]["sigma_px_without"], checks
        # the report still says why the model was chosen (the first fit's score test and held-out
        # scores): with the wrong shift the score test at f's fit does not pass, so every model is
        # fitted; the same choice as without the fault, where the test passes and only f is fitted
        scores, tests = out["bundle"]["model_scores_px"], out["bundle"]["model_tests"]
        assert len(scores) >= 4 and any(t["chi2"] > t["limit"] or t["camera_chi2"] > t["camera_limit"]
                                        for t in tests.values()), (scores, tests)
        assert out["bundle"]["model"] == oracle["bundle"]["model"] == "f", (out["bundle"]["model"], scores)
        assert set(oracle["bundle"]["model_scores_px"]) == {"f"}, oracle["bundle"]["model_tests"]
        clock = out["sync"]["subframe"]["cameras"][victim]["clock"]
        assert not clock["applied"] and clock["shift_s"] == 0.0 and clock["status"].startswith("undone"), clock
        summary = format_calibration_summary(out)
        assert "clock shifts applied" not in summary and f"clock shifts undone, the bundle adjustment fitting " \
            f"better without them: {victim} (+6.67 ms" in summary, summary
        _assert_close_rigs(read_rig_json(base / "wrong_clock_out" / "rig.json")[0],
                           read_rig_json(base / "wrong_clock_oracle" / "rig.json")[0], 0.002, 0.0005, 0.03)


def test_a_clock_check_that_cannot_run_keeps_the_shift(unsynchronised, monkeypatch):
    """When the bundle adjustment without a camera's shift fails (a ValueError or a
    CalibrationError, e.g. no view of that camera left to match), the shift stays as the
    epipolar check applied it and the calibration goes on: no verdict is listed."""
    import wandcal.stages.bundle as bundle_step
    import wandcal.sync.match as sync_module

    base, _ = unsynchronised
    rows = _with_true_times(base, "unchecked_clock")
    real_refine, real_bundle, calls = sync_module.refine_clock, bundle_step.bundle_adjust, []

    def wrong(name, *args, **kwargs):
        fit = real_refine(name, *args, **kwargs)
        return dataclasses.replace(fit, shift_s=0.05 / 30, applied=True, status="applied") if name == "cam0" else fit

    def second_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            raise ValueError("initial rig cameras cam0 have no observations")
        return real_bundle(*args, **kwargs)

    monkeypatch.setattr(sync_module, "refine_clock", wrong)
    monkeypatch.setattr(bundle_step, "bundle_adjust", second_fails)
    out = run_calibrate(rows, base / "unchecked_clock_out", CalibrateConfig(WAND)).report
    assert len(calls) == 2 and out["sync"]["clock_checks"] == []
    assert out["sync"]["subframe"]["cameras"]["cam0"]["clock"]["applied"]


def test_recording_draws_each_cameras_blobs_at_its_sample(unsynchronised):
    """With offsets up to 55 frames, each camera frame's blobs are drawn at the sample it was
    matched to (wandcal.sync.match.SyncResult.timeline), not at its own frame number: at a sample, the
    observed (interpolated) A lies on one of that camera's blobs — within 2 px in >= 95 % of the
    samples (measured: 0.01-0.8 px, the motion within a fraction of a frame; at the camera's own
    frame numbers it would be tens of px off)."""
    pytest.importorskip("rerun")
    from tests.pipeline.test_viz import _read

    base, report = unsynchronised
    again = run_calibrate(base / "session", base / "out", CalibrateConfig(WAND, rerun=True)).report  # every stage reused
    assert again["stages"] == {"detect": "reused", "start": "reused", "bundle": "reused"}
    data = _read(base / "out" / "recording.rrd")

    def rows(entity):
        out = {}
        for chunk in data[entity]["chunks"]:
            batch = chunk.to_record_batch()
            if "frame" not in batch.schema.names or "Points2D:positions" not in batch.schema.names:
                continue  # static parts (draw order)
            times = batch.column("frame").to_pylist()
            pos = batch.column("Points2D:positions").to_pylist()
            for t, p in zip(times, pos):
                out[int(t)] = np.asarray(p, np.float64).reshape(-1, 2)
        return out

    moved = [n for n, c in report["sync"]["cameras"].items() if abs(c["offset_frames"]) > 30]
    assert moved
    for name in moved:
        observed, blobs = rows(f"/world/{name}/image/observed"), rows(f"/world/{name}/image/blobs")
        common = sorted(set(observed) & set(blobs))
        assert len(common) > 50, name
        near = [np.min(np.linalg.norm(blobs[t] - observed[t][0], axis=1)) < 2.0 for t in common]
        assert np.mean(near) >= 0.95, (name, np.mean(near))
