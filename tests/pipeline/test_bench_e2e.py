"""``wandcal bench e2e`` runs and reports sanely (a small ci-small render; not a timed test)."""

import csv

import numpy as np
import pytest

from wandcal.bench.e2e import detector_rms_px, run_bench_e2e


def test_detector_rms_matches_only_common_markers(tmp_path):
    rows = [("cam0", 1, "A", 10.0, 20.0), ("cam0", 1, "B", 30.0, 40.0), ("cam1", 2, "C", 5.0, 5.0)]
    for name, shift in (("det.csv", (0.3, 0.4)), ("gt.csv", (0.0, 0.0))):
        with open(tmp_path / name, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["camera", "frame", "marker", "u", "v"])
            for r in rows[: 2 if name == "det.csv" else 3]:
                w.writerow([*r[:3], r[3] + shift[0], r[4] + shift[1]])
    rms, n = detector_rms_px(tmp_path / "det.csv", tmp_path / "gt.csv")
    assert n == 2 and rms == pytest.approx(0.5, abs=1e-12)  # a 0.3, 0.4 px shift is 0.5 px away


def test_bench_e2e_small_session():
    """60 frames of ci-small: every row present, the frames run and the noisy-truth run both
    within the loose bands of a short session (measured 240 frames: 0.007 %, 0.001 deg, 0.23 mm),
    the exact truth near zero (noise-free, measured < 1e-4 mm)."""
    report = run_bench_e2e(presets={"ci-small": 60})
    rows = report["tables"][0]["rows"]
    assert [r[1] for r in rows] == ["frames", "truth + detector noise", "truth, exact", "frames / (truth + noise)"]
    frames, noisy, exact = rows[0], rows[1], rows[2]
    for r in (frames, noisy):
        assert 0 < r[6] < 0.5 and 0 < r[7] < 0.2 and 0 < r[8] < 10, r
    assert exact[8] < 1e-3
    assert frames[10] > 0 and frames[11] > 0 and np.isfinite(frames[12])
    from wandcal.bench.e2e import NOISE_SEEDS

    note = report["tables"][0]["notes"][0]
    draws = note.split("truth + detector noise, worst camera of each draw: ")[1].split(";")[0].split(", ")
    assert len(draws) == NOISE_SEEDS and all(d.endswith(" mm") for d in draws)  # each draw's worst camera


def _write_obs(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["camera", "frame", "marker", "u", "v"])
        w.writerows(rows)


def test_end_labelling_finds_the_majority_and_counts_the_rest(tmp_path):
    """Three views with both ends: two named the other way round from the truth, one as the truth;
    the ends 100 px apart, the detections 0.3, 0.4 px off: swapped, 2 of 3 consistent, and the
    RMS under the swap takes 0.5 px from the four ends of the swapped views and (-99.7, 0.4),
    (100.3, 0.4) px from the third view's, now crossed."""
    from wandcal.bench.e2e import end_labelling

    truth, det = [], []
    for frame, swap in ((1, True), (2, True), (3, False)):
        a, c = (10.0 + frame, 20.0), (110.0 + frame, 20.0)
        truth += [("cam0", frame, "A", *a), ("cam0", frame, "C", *c)]
        da, dc = (c, a) if swap else (a, c)
        det += [("cam0", frame, "A", da[0] + 0.3, da[1] + 0.4), ("cam0", frame, "C", dc[0] + 0.3, dc[1] + 0.4)]
    _write_obs(tmp_path / "gt.csv", truth)
    _write_obs(tmp_path / "det.csv", det)
    assert end_labelling(tmp_path / "det.csv", tmp_path / "gt.csv") == (True, 3, 2)
    rms, n = detector_rms_px(tmp_path / "det.csv", tmp_path / "gt.csv", swap_ends=True)
    assert n == 6 and rms == pytest.approx(np.sqrt((4 * 0.25 + 99.7**2 + 100.3**2 + 2 * 0.4**2) / 6), abs=1e-9)
    _write_obs(tmp_path / "det_same.csv", [r for r in det if r[1] == 3])
    assert end_labelling(tmp_path / "det_same.csv", tmp_path / "gt.csv") == (False, 1, 1)


def test_bench_e2e_two_marker_observation_half(monkeypatch):
    """ci-small-2m, 60 frames, the frames run replaced by a refusal (as a pipeline that cannot identify a
    2-marker wand from frames gives): its row says so, the noise is the blob centroids' error, and the
    ground-truth runs calibrate within the bands of a short session (measured 60 frames, 2 noise
    draws: noisy 0.03 %, 0.004 deg, 0.79 mm; exact 0.007 %, 0.011 deg, 0.35 mm: not ~0, the
    unsynchronised cameras' samples are interpolated to the reference camera's instants; noisy with
    the cameras' own clocks 0.16 %, 0.24 deg, 14 mm: 60 frames fix the offsets and clock rates
    poorly, hence its wider band; 240 frames, exact: 0.26 mm)."""
    import wandcal.bench.e2e as e2e

    monkeypatch.setattr(e2e, "_frames_run", lambda *a: {"refused": "a 2-marker wand cannot be identified here"})
    monkeypatch.setattr(e2e, "NOISE_SEEDS", 2)  # the medians of 2 noise draws: a short test
    report = run_bench_e2e(presets={"ci-small-2m": 60})
    table = report["tables"][0]
    rows = table["rows"]
    assert [r[1] for r in rows] == ["frames: not supported", "truth + detector noise", "truth, exact",
                                    "truth + noise, camera clocks", "frames / (truth + noise)",
                                    "frames / (truth + noise, camera clocks)"]
    assert all(np.isnan(v) for v in rows[0][4:] if isinstance(v, float))
    noisy, exact, clocks = rows[1], rows[2], rows[3]
    assert noisy[2] == 4 and noisy[4] > 40
    for r in (noisy, exact):
        assert 0 < r[6] < 0.5 and 0 < r[7] < 0.2 and 0 < r[8] < 10, r
    assert exact[8] < 3.0
    assert 0 < clocks[6] < 1.0 and 0 < clocks[7] < 1.0 and 0 < clocks[8] < 60, clocks
    note = table["notes"][0]
    assert "frames refused: a 2-marker wand cannot be identified here" in note and "blob centroids" in note
    rms = float(note.split("RMS ")[1].split(" px")[0])
    assert 0 < rms < 0.1, note  # measured 0.012 px: 20 mm balls, noise 1 DN


def test_bench_e2e_a_run_too_weak_to_calibrate_is_a_row_left_empty(monkeypatch):
    """A run the pipeline finds too weak (CalibrationError; here every camera-clocks run, as studio12-2m's
    camera seen in 12 frames makes it) is named in the notes, its row empty when no noise draw
    calibrated; the other rows are computed as before."""
    import wandcal.bench.e2e as e2e
    import wandcal.stages.calibrate as calibrate
    from wandcal.calib.errors import CalibrationError

    real = calibrate.run_calibrate

    def weak_clocks(work, out, config):
        if "clocks" in str(work):
            raise CalibrationError("bundle adjustment: cameras cam2 (0) see fewer than 5 wand samples\nmore")
        return real(work, out, config)

    monkeypatch.setattr(e2e, "_frames_run", lambda *a: {"refused": "not here"})
    monkeypatch.setattr(e2e, "NOISE_SEEDS", 1)
    monkeypatch.setattr(calibrate, "run_calibrate", weak_clocks)
    table = run_bench_e2e(presets={"ci-small-2m": 40})["tables"][0]
    rows = {r[1]: r for r in table["rows"]}
    assert all(np.isnan(v) for v in rows["truth + noise, camera clocks"][4:] if isinstance(v, float))
    assert 0 < rows["truth + detector noise"][8] < 10
    assert ("truth + noise, camera clocks failed (noise seed 0 of 1): bundle adjustment: cameras cam2 (0) see "
            "fewer than 5 wand samples") in table["notes"][0] and "more" not in table["notes"][0]



def test_camera_errors_of_a_rig_up_to_scale(tmp_path):
    """A rig without a scale (a single LED: report.json scale source "none") is compared at the scale
    nearest the truth's camera centres: the truth in its reference camera's frame, shrunk 0.37 times,
    has errors ~0 (a noise-free round trip: 1e-9); the same rig said to have its scale ("cameras", as
    --scale gives) is compared as it is, its centres 0.63 times their distance from the reference off."""
    import json

    from wandcal.bench.e2e import _camera_errors
    from wandcal.calib.camera import Wand
    from wandcal.calib.evaluate import rig_in_camera_frame
    from wandcal.calib.scale import scaled_rig
    from wandcal.formats.json_io import read_rig_json, rig_to_dict
    from wandcal.renders.sample_session import SAMPLE_DIR

    truth, _ = read_rig_json(SAMPLE_DIR / "ground_truth" / "rig.json")
    ref = truth.names[1]
    est = scaled_rig(rig_in_camera_frame(truth, ref), 0.37)
    (tmp_path / "rig.json").write_text(json.dumps(rig_to_dict(est, Wand.led())))
    for source in ("none", "cameras"):
        (tmp_path / "report.json").write_text(json.dumps({"reference": ref, "scale": {"source": source}}))
        errors = _camera_errors(tmp_path, truth)
        assert sorted(errors) == sorted(truth.names)
        assert max(e[0] for e in errors.values()) < 1e-9 and max(e[1] for e in errors.values()) < 1e-6
        far = {c.name: 0.63 / 0.37 * np.linalg.norm(c.pose.center) for c in est.cameras}
        for name, e in errors.items():
            assert e[2] == pytest.approx(0.0 if source == "none" else far[name], abs=1e-9), (source, name)


def test_bench_e2e_single_led(monkeypatch):
    """ci-small-led, 120 frames (seed 2, as tests/pipeline/test_led.py), one noise draw: the frames run
    with --object led and every ground-truth run compared up to scale, the wand score empty (no wand),
    the camera-clocks row and its ratio present, each run's model named in the notes. Measured: frames
    0.071 %, 0.028 deg, 1.99 mm (as test_led.py's); camera clocks 0.065 %, 0.026 deg, 1.91 mm (it
    shares the frames' clock estimation, hence the same bands), their ratio 1.04 in position; the
    true times with noise 0.73 mm, exact 0.041 mm (interpolated to the reference camera's instants)."""
    import wandcal.bench.e2e as e2e

    monkeypatch.setattr(e2e, "NOISE_SEEDS", 1)
    table = run_bench_e2e(presets={"ci-small-led": 120}, seed=2)["tables"][0]
    rows = {r[1]: r for r in table["rows"]}
    assert list(rows) == ["frames", "truth + detector noise", "truth, exact", "truth + noise, camera clocks",
                          "frames / (truth + noise)", "frames / (truth + noise, camera clocks)"]
    frames, clocks = rows["frames"], rows["truth + noise, camera clocks"]
    assert frames[2] == 4 and np.isnan(frames[9])
    for r in (frames, clocks):
        assert 0 < r[6] < 0.3 and 0 < r[7] < 0.1 and 0 < r[8] < 6.0, r
    assert 0 < rows["truth + detector noise"][8] < 3.0 and rows["truth, exact"][8] < 0.5
    assert 0.3 < rows["frames / (truth + noise, camera clocks)"][8] < 3.0
    note = table["notes"][0]
    assert "frames model " in note and "truth + noise, camera clocks model " in note, note
    rms = float(note.split("RMS ")[1].split(" px")[0])
    assert 0 < rms < 0.3, note  # helper D measured 0.081 px on 120 frames of this session (test_led_detect)


def test_fused_detections_counts_fused_frames_with_measured_markers(tmp_path):
    """Two fused camera frames; the detection measured two markers in one of them, one marker in a
    frame that is not fused: (2, 1, 2)."""
    from wandcal.bench.e2e import fused_detections

    (tmp_path / "fused.csv").write_text("camera,frame,markers,gap_px\ncam0,3,AB,0.5\ncam1,7,ABC,0.1\n")
    (tmp_path / "obs.csv").write_text("camera,frame,marker,u,v\ncam0,3,A,1,2\ncam0,3,B,2,3\ncam0,4,A,1,1\n"
                                      "cam1,8,A,5,5\n")
    assert fused_detections(tmp_path / "obs.csv", tmp_path / "fused.csv") == (2, 1, 2)
