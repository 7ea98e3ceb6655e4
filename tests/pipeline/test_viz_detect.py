"""The detect stage in rerun: ``wandcal detect --rerun`` and the detection layers of a calibration.

Run on the committed frames sample (3 cameras x 150 frames, 2 static distractors per camera,
spurious blobs). Recordings are read back with ``rerun.chunk.RrdReader``; the counts asserted
are the ones the work files imply (blobs.csv rows, observations.csv wand frames), not numbers
the code was tuned to.
"""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.cli import main
from wandcal.stages.detect import run_detect
from wandcal.renders.sample_session import FRAMES_DIR as FRAMES_SAMPLE_DIR

pytest.importorskip("rerun")

from tests.pipeline.test_viz import _column, _read  # noqa: E402


@pytest.fixture(scope="module")
def detected(tmp_path_factory):
    work = tmp_path_factory.mktemp("vizdetect") / "work"
    report = run_detect(FRAMES_SAMPLE_DIR, work, progress=False, rerun=True)
    return work, report


def _csv_counts(path: Path, key) -> Counter:
    with open(path, newline="") as f:
        return Counter(key(row) for row in csv.DictReader(f))


def test_detect_recording_shows_every_blob_and_the_wand(detected):
    work, report = detected
    data = _read(work / "recording.rrd")
    blobs = _csv_counts(work / "blobs.csv", lambda r: r["camera"])
    wand_rows = _csv_counts(work / "observations.csv", lambda r: r["camera"])
    for cam, n_blobs in blobs.items():
        drawn = report["recording"]["cameras"][cam]
        n_wand = wand_rows[cam] // 3
        # 150 frames < 500: every frame with a blob is drawn; every blob once.
        assert drawn["n_blobs"] == n_blobs
        assert len(_column(data[f"/cameras/{cam}/blobs"], "Points2D:positions")) == n_frames_with_blobs(work, cam)
        # The wand: one row of three points per wand frame, as many as observations.csv holds.
        assert data[f"/cameras/{cam}/wand"]["frame"] == n_wand
        assert data[f"/cameras/{cam}/wand/line"]["frame"] == n_wand
        # The rest of the blobs are "not the wand".
        assert drawn["n_not_wand"] == n_blobs - 3 * n_wand
        assert data[f"/cameras/{cam}/static"]["static"] == 1
        # unlabelled: one "static" label per distractor overlapped the others (issue 19's screenshot)
        assert _column(data[f"/cameras/{cam}/static"], "Points2D:positions") and \
            not any(_column(data[f"/cameras/{cam}/static"], "Points2D:labels"))
        assert drawn["n_images"] == 20 and data[f"/cameras/{cam}/frame"]["frame"] == 20
        assert data[f"/plots/blobs_per_frame/{cam}"]["frame"] == n_frames_with_blobs(work, cam)
    assert "/summary" in data


def n_frames_with_blobs(work: Path, cam: str) -> int:
    with open(work / "blobs.csv", newline="") as f:
        return len({r["frame"] for r in csv.DictReader(f) if r["camera"] == cam})


def test_chosen_blobs_are_the_observed_wand(detected):
    """The A, B, C drawn are observations.csv's markers (within the CSV's printing precision)."""
    work, _ = detected
    data = _read(work / "recording.rrd")
    with open(work / "observations.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["camera"] == "cam0"]
    want = np.array([[float(r["u"]), float(r["v"])] for r in rows])
    got = np.concatenate([np.asarray(p, np.float64).reshape(-1, 2)
                          for p in _column(data["/cameras/cam0/wand"], "Points2D:positions")])
    assert got.shape == want.shape
    # Same frames in the same A, B, C order; blobs.csv and observations.csv both print 1e-4 px or finer.
    assert np.max(np.abs(np.sort(got, axis=0) - np.sort(want, axis=0))) < 1e-3


def test_reused_detection_is_recorded_too(detected, tmp_path):
    work, report = detected
    again = run_detect(FRAMES_SAMPLE_DIR, work, progress=False, reuse=True, rerun=True)
    assert again["reused"] is True
    assert again["recording"]["cameras"] == report["recording"]["cameras"]


def test_cli_detect_rerun(tmp_path, capsys):
    assert main(["detect", str(FRAMES_SAMPLE_DIR), "-o", str(tmp_path / "w"), "--rerun"]) == 0
    assert (tmp_path / "w" / "recording.rrd").is_file()
    assert "recording.rrd" in capsys.readouterr().out


def test_calibration_recording_has_detection_layers_and_origin(tmp_path):
    """Calibrating the frames with --origin --rerun: blobs, not-the-wand and raw frames in each
    camera's image; the origin triangle at its nominal legs in the world frame."""
    out = tmp_path / "out"
    gt = json.loads((FRAMES_SAMPLE_DIR / "ground_truth" / "origin.json").read_text())
    legs = [gt["leg_x_mm"], gt["leg_y_mm"]]
    report = run_calibrate(FRAMES_SAMPLE_DIR, out, CalibrateConfig(_wand(), origin_dir=FRAMES_SAMPLE_DIR / "origin", origin_legs_mm=tuple(legs), rerun=True)).report
    data = _read(out / "recording.rrd")
    # The per-axis sigmas stay along the axes the bundle adjustment used; the report says which.
    assert report["world_frame"] == "origin" and report["uncertainties_axes_frame"] == f"camera:{report['reference']}"
    blobs = _csv_counts(out / "work" / "blobs.csv", lambda r: r["camera"])
    for cam in ("cam0", "cam1", "cam2"):
        base = f"/world/{cam}/image"
        assert report["recording"]["detection"][cam]["n_blobs"] == blobs[cam]
        for layer in ("blobs", "not_wand", "frame"):
            assert data[f"{base}/{layer}"]["frame"] > 0, layer
        assert f"{base}/wand" not in data  # the calibration draws the wand as "observed"
    tri = np.asarray(_column(data["/world/origin"], "Points3D:positions")[0], np.float64).reshape(3, 3)
    nominal = np.array([[0.0, 0.0, 0.0], [legs[0], 0.0, 0.0], [0.0, legs[1], 0.0]])
    # Located from the rendered capture: the sample's rig is good to ~0.35 mm, the triangle fit to ~1 mm.
    assert 0.0 < np.max(np.abs(tri - nominal)) < 3.0


def _wand():
    from wandcal.calib.camera import Wand

    gt = json.loads((FRAMES_SAMPLE_DIR / "ground_truth" / "rig.json").read_text())["wand"]
    return Wand(gt["ab_mm"], gt["bc_mm"])


def test_layers_need_the_saved_identification(detected, tmp_path):
    """The recording draws the detect stage's own identification (wand_tracks.npz); a work folder
    without it is not reused by the detect stage but detected again, and drawn the same."""
    import shutil

    from wandcal.viz.detection import detection_layers

    work, report = detected
    saved = detection_layers(work)
    copy = tmp_path / "old"
    shutil.copytree(work, copy)
    (copy / "wand_tracks.npz").unlink()
    with pytest.raises(ValueError, match="wand_tracks.npz: missing"):
        detection_layers(copy)
    again = run_detect(FRAMES_SAMPLE_DIR, copy, progress=False, reuse=True)
    assert again["reused"] is False
    redone = detection_layers(copy)
    for name in saved:
        np.testing.assert_array_equal(saved[name].wand_index, redone[name].wand_index)
        assert saved[name].reasons == redone[name].reasons
