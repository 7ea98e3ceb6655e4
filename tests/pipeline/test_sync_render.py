"""Unsynchronised rendered sessions calibrated end to end: the synchronizer finds every camera's
start offset, and the calibration equals that of the same data matched on the true session clock.

``ci-small`` (4 cameras, 30 Hz) with start offsets up to +-50 frames per camera (so up to 100
between two cameras), 0.5 ms time-stamp jitter and dropped frames. The jitter is real: the
cameras expose up to 1.5 ms apart, so the wand moves between their images and a jittered session
calibrates less well than a synchronised one whatever the synchronizer does; the comparison that
isolates the synchronizer is with the true session clock (``ground_truth/camera_frames.csv``).
"""

import csv
import dataclasses
import json
import shutil

import numpy as np
import pytest

from calib.camera import Wand
from calib.evaluate import compare_rigs, rig_in_camera_frame
from pipeline.calibrate import run_calibrate
from pipeline.cli import main
from pipeline.io import read_json, read_rig_json, write_json_atomic, write_observations_csv
from pipeline.render_cmd import run_render
from sample_renders.presets import ci_small
from sample_renders.render import plan_session
from sample_renders.timing import SyncConfig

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


def _assert_same_rig(a, b):
    for e in compare_rigs(a, b):
        assert e.focal_pct < 1e-6 and e.rotation_deg < 1e-5 and e.position_mm < 1e-5, e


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
    assert "sync.jitter_ms = -1.0: must be a number >= 0" in capsys.readouterr().err


def test_ground_truth_by_frame_number_calibrates_like_the_session_clock(tmp_path):
    """The ground truth of a render (exact projections; seed 3, 240 frames, 3 % dropped) written
    with each camera's own frame numbers and no time_s: every offset is recovered (measured
    relative to cam1: cam0 +16, cam2 -55, cam3 -16 frames, confidence 0.75-0.88), and the rig is
    the one calibrated from the same rows matched on the true session clock (time_s), to 1e-6 %.
    Errors against ground_truth/rig.json, worst camera, measured: focal 0.089 %, rotation
    0.019 deg, position 2.9 mm, all from the 0.5 ms jitter (the same session without jitter
    calibrates exactly: 2e-13 %); bands (0, 0.3 %], (0, 0.06 deg], (0, 6 mm]."""
    plan = plan_session(_scene(0.03), 240, np.random.default_rng(3))
    obs = plan.observations()
    cameras = {c.name: {"width": c.width, "height": c.height} for c in plan.render_scene.cameras}
    for name, times in (("own", None), ("clock", plan.frame_times())):
        (tmp_path / name).mkdir()
        write_json_atomic(tmp_path / name / "cameras.json", cameras)
        write_observations_csv(tmp_path / name / "observations.csv", obs, time_s=times)
    own = run_calibrate(tmp_path / "own", tmp_path / "own_out", WAND)
    clock = run_calibrate(tmp_path / "clock", tmp_path / "clock_out", WAND)
    assert own["sync"]["matched_by"] == "frame" and clock["sync"]["matched_by"] == "time_s"
    truth = {cp.camera.name: cp.clock.offset_frames for cp in plan.cameras}
    ref = own["sync"]["reference"]
    est = {n: c["offset_frames"] for n, c in own["sync"]["cameras"].items()}
    assert est == {n: truth[n] - truth[ref] for n in truth}, f"estimated {est}, true {truth} (frames)"
    assert all(c["offset_frames"] == 0 for c in clock["sync"]["cameras"].values())
    rig_own, _ = read_rig_json(tmp_path / "own_out" / "rig.json")
    rig_clock, _ = read_rig_json(tmp_path / "clock_out" / "rig.json")
    _assert_same_rig(rig_own, rig_clock)
    focal, rot, pos = _worst_errors(rig_own, plan.render_scene.scene.rig, own["reference"])
    assert 0 < focal <= 0.3 and 0 < rot <= 0.06 and 0 < pos <= 6.0, \
        f"worst focal {focal:.4f} %, rotation {rot:.4f} deg, position {pos:.2f} mm"


@pytest.fixture(scope="module")
def unsynchronised(tmp_path_factory):
    """``wandcal render ci-small --seed 3 --frames 240 --sync-offset 50 --jitter-ms 0.5`` with 2 %
    of the frames dropped, calibrated from its frames (detection into OUT/work)."""
    base = tmp_path_factory.mktemp("unsync")
    run_render(_scene(), base / "session", seed=3, n_frames=240, progress=False)
    report = run_calibrate(base / "session", base / "out", WAND, jobs=2)
    return base, report


def test_frames_end_to_end_recovers_every_offset(unsynchronised):
    """Timestamps start at 0 in every camera; the offsets found (whole frames added to them)
    are the true ones (measured relative to cam1: cam0 +16, cam2 -55, cam3 -16; confidence
    0.82-0.89, bound 0.6) and applied; the report says so."""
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
    assert json.loads((base / "out" / "report.json").read_text())["sync"] == sync


def test_frames_end_to_end_calibrates_like_the_session_clock(unsynchronised):
    """The same detected rows with the true session times (camera_frames.csv) in place of the
    cameras' own time stamps give the same samples and the same rig, to 1e-6 %. Errors against
    ground_truth/rig.json, worst camera, measured (seed 3): focal 0.081 %, rotation 0.020 deg,
    position 2.7 mm (seeds 5, 6: 0.16 / 0.07 %, 0.038 / 0.027 deg, 3.7 / 1.5 mm); the same
    sessions synchronised and without jitter: 0.006-0.013 %, 0.001-0.002 deg, 0.18-0.35 mm.
    Bands (0, 0.4 %], (0, 0.1 deg], (0, 8 mm]: twice the worst jittered seed."""
    base, report = unsynchronised
    session, work = base / "session", base / "out" / "work"
    true_time = {}
    with open(session / "ground_truth" / "camera_frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            true_time[(row["camera"], row["frame"])] = row["time_s"]
    clock = base / "clock"
    clock.mkdir()
    shutil.copy(work / "cameras.json", clock / "cameras.json")
    with open(work / "observations.csv", newline="") as f, open(clock / "observations.csv", "w", newline="") as g:
        rows = csv.DictReader(f)
        writer = csv.DictWriter(g, rows.fieldnames, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "time_s": true_time[(row["camera"], row["frame"])]})
    oracle = run_calibrate(clock, base / "clock_out", WAND)
    assert all(c["offset_frames"] == 0 for c in oracle["sync"]["cameras"].values())
    assert oracle["n_samples"] == report["n_samples"]
    rig, _ = read_rig_json(base / "out" / "rig.json")
    _assert_same_rig(rig, read_rig_json(base / "clock_out" / "rig.json")[0])
    truth, _ = read_rig_json(session / "ground_truth" / "rig.json")
    focal, rot, pos = _worst_errors(rig, truth, report["reference"])
    assert 0 < focal <= 0.4 and 0 < rot <= 0.1 and 0 < pos <= 8.0, \
        f"worst focal {focal:.4f} %, rotation {rot:.4f} deg, position {pos:.2f} mm"
