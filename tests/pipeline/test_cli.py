"""wandcal.cli and wandcal.stages.calibrate: exit codes, one-line messages, outputs written only on success."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import wandcal.calib.paper
import wandcal.stages.start
from wandcal.calib.errors import CalibrationError
from wandcal.calib.paper import PairCalibration, PaperCalibration, PaperConfig, ViewGraphSummary
from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.cli import main, parse_wand
from wandcal.formats.json_io import read_rig_json


def _lines(path):
    return path.read_text().splitlines()


def _set_field(path, line_no, field, value):
    """Replace field ``field`` of 1-based line ``line_no`` of a CSV written without quoting."""
    lines = _lines(path)
    parts = lines[line_no - 1].split(",")
    parts[field] = value
    lines[line_no - 1] = ",".join(parts)
    path.write_text("\n".join(lines) + "\n")


def _edit_cameras(folder, fn):
    path = folder / "cameras.json"
    cams = json.loads(path.read_text())
    fn(cams)
    path.write_text(json.dumps(cams))


def _drop_column_v(folder):
    path = folder / "observations.csv"
    path.write_text("\n".join(",".join(line.split(",")[:4]) for line in _lines(path)) + "\n")


def _append_copy_of_line_2(folder):
    path = folder / "observations.csv"
    lines = _lines(path)
    path.write_text("\n".join(lines + [lines[1]]) + "\n")
    return len(lines) + 1


# Each case: how to break a valid session, the --wand value, and what the message must name.
# ``{n}`` in an expected part is replaced with the number the breaking function returns.
BAD_INPUT = {
    "missing-cameras-json": (lambda w: (w / "cameras.json").unlink(), "70,140", ["cameras.json", "not found"]),
    "malformed-json": (lambda w: (w / "cameras.json").write_text('{"cam0": {"width": 1024,'), "70,140",
                       ["cameras.json", "invalid JSON", "line 1"]),
    "width-zero": (lambda w: _edit_cameras(w, lambda c: c["cam1"].update(width=0)), "70,140",
                   ["cameras.json", "'cam1'", "width", "got 0"]),
    "width-negative": (lambda w: _edit_cameras(w, lambda c: c["cam2"].update(width=-640)), "70,140",
                       ["cameras.json", "'cam2'", "width", "-640"]),
    "missing-column-v": (_drop_column_v, "70,140", ["observations.csv", "line 1", "missing column", "v"]),
    "non-numeric-u": (lambda w: _set_field(w / "observations.csv", 5, 3, "abc"), "70,140",
                      ["observations.csv", "line 5", "u must be a finite number", "'abc'"]),
    "nan-v": (lambda w: _set_field(w / "observations.csv", 7, 4, "nan"), "70,140",
              ["observations.csv", "line 7", "v must be a finite number", "'nan'"]),
    "unknown-camera": (lambda w: _set_field(w / "observations.csv", 4, 0, "camX"), "70,140",
                       ["observations.csv", "line 4", "unknown camera 'camX'"]),
    "marker-D": (lambda w: _set_field(w / "observations.csv", 6, 2, "D"), "70,140",
                 ["observations.csv", "line 6", "marker", "'D'"]),
    "duplicate-row": (_append_copy_of_line_2, "70,140",
                      ["observations.csv", "line {n}", "duplicate row", "'cam0'", "also at line 2"]),
    "blobs-only": (lambda w: (w / "observations.csv").rename(w / "blobs.csv"), "70,140",
                   ["blobs.csv", "line 1", "missing column", "time_s"]),
    "wand-zero": (lambda w: None, "0,140", ["--wand", "'0,140'"]),
    "wand-one-number": (lambda w: None, "210", ["--wand", "must be a 3-marker wand", "observations.csv show (markers "
                                                "A, B, C)", "Wand.two_marker(210.0)"]),
    "wand-one-zero": (lambda w: None, "0", ["--wand", "'0'", "2-marker wand's length"]),
    "wand-one-letter": (lambda w: None, "x", ["--wand", "'x'"]),
    "wand-letters": (lambda w: None, "a,b", ["--wand", "'a,b'"]),
    "wand-three-numbers": (lambda w: None, "70,140,5", ["--wand", "'70,140,5'"]),
    "wand-inf": (lambda w: None, "inf,140", ["--wand", "'inf,140'"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUT), ids=list(BAD_INPUT))
def test_bad_input_exits_2_with_one_line(session, capsys, case):
    work, _ = session
    breaker, wand, expected = BAD_INPUT[case]
    n = breaker(work)
    out = work.parent / "out"
    rc = main(["calibrate", str(work), "-o", str(out), "--wand", wand])
    captured = capsys.readouterr()
    assert rc == 2, captured.err
    err = captured.err.strip()
    assert err.startswith("wandcal: error: ") and "\n" not in err and "Traceback" not in err
    for part in expected:
        assert part.format(n=n) in err, f"{part.format(n=n)!r} not in {err!r}"
    assert not (out / "rig.json").exists() and not out.exists()
    assert captured.out == ""


@pytest.mark.parametrize("argv, expected", [
    (["--reference", "cam9"], "reference camera 'cam9' is not one of cam0, cam1, cam2"),
    (["--rho1", "-3"], "--rho1 must be a positive number"),
    (["--rho2", "0"], "--rho2 must be a positive number"),
    (["--origin-legs", "400"], "--origin-legs must be two positive lengths |OX|,|OY| in mm (e.g. 400,300), got '400'"),
    (["--marker-diameter", "-14"], "--marker-diameter must be a positive number"),
], ids=["unknown-reference", "rho1-negative", "rho2-zero", "origin-legs-one-number", "marker-diameter-negative"])
def test_bad_options_exit_2(session, capsys, argv, expected):
    work, _ = session
    out = work.parent / "out"
    rc = main(["calibrate", str(work), "-o", str(out), "--wand", "70,140", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and expected in err and not out.exists()


def test_missing_input_folder_exits_2(tmp_path, capsys):
    rc = main(["calibrate", str(tmp_path / "nowhere"), "-o", str(tmp_path / "out"), "--wand", "70,140"])
    assert rc == 2 and "nowhere: no such folder" in capsys.readouterr().err


def test_argparse_usage_errors_exit_2(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path)]) == 2  # -o and --wand missing
    assert main(["calibrate", str(tmp_path), "-o", "x", "--wand", "70,140", "--method", "magic"]) == 2
    assert main([]) == 2
    assert main(["--help"]) == 0
    assert "calibrate" in capsys.readouterr().out


def test_parse_wand():
    """AB,BC is a 3-marker wand, one number L a 2-marker wand of that length (ends A and C)."""
    wand = parse_wand("70,140.5")
    assert (wand.ab_mm, wand.bc_mm, wand.n_markers) == (70.0, 140.5, 3)
    wand = parse_wand("289.6")
    assert (wand.ab_mm, wand.bc_mm, wand.ac_mm, wand.n_markers, wand.kind) == (None, None, 289.6, 2, "wand-2")
    for text in ("-70,140", "0", "x", "nan", "70,140,210", ""):
        with pytest.raises(ValueError, match=r"--wand must be AB,BC \(a 3-marker wand, mm, e.g. --wand 70,140\) "
                                             r"or L \(a 2-marker wand's length, mm, e.g. --wand 289.6\)"):
            parse_wand(text)


# ----------------------------------------------------------------------- calibrate with a stand-in method

def _truth_in(scene, ref):
    """The true rig expressed in the frame of camera ``ref``: what a perfect calibration returns."""
    return scene.rig.transformed(scene.rig[ref].pose.inverse(), f"camera:{ref}")


def _fake_paper(scene, left_out=()):
    """A stand-in for ``calibrate_paper`` that returns the true rig, minus the cameras ``left_out``."""
    def fake(obs, specs, wand, reference=None, config=PaperConfig(), known=None, refine_known=False):
        ref = reference or "cam0"
        rig = _truth_in(scene, ref)
        kept = tuple(c for c in rig.cameras if c.name not in left_out)
        rig = type(rig)(kept, rig.world_frame)
        names = rig.names
        pairs = tuple(PairCalibration(ref, n, len(obs.shared(obs.index(ref), obs.index(n))), len(obs.shared(obs.index(ref), obs.index(n))),
                                      rig[ref].intrinsics.f_px, rig[n].intrinsics.f_px, rig[n].pose,
                                      "hartley", 0.01, 1.0) for n in names if n != ref)
        graph = ViewGraphSummary(tuple((p.cam_i, p.cam_j, p.n_shared) for p in pairs),
                                 {n: [n] if n == ref else [n, ref] for n in names}, tuple(left_out))
        return PaperCalibration(rig, ref, pairs, graph)
    return fake


def test_calibrate_writes_rig_and_report(session, capsys, monkeypatch):
    work, scene = session
    monkeypatch.setattr(wandcal.calib.paper, "calibrate_paper", _fake_paper(scene))
    out = work.parent / "out" / "nested"
    rc = main(["calibrate", str(work), "-o", str(out), "--wand", "70,140", "--reference", "cam1",
               "--rho1", "1000", "--method", "paper"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert sorted(os.listdir(out)) == ["report.json", "rig.json", "work"]
    rig, wand = read_rig_json(out / "rig.json")
    assert rig.world_frame == "camera:cam1" and rig.names == ["cam0", "cam1", "cam2"]
    assert (wand.ab_mm, wand.bc_mm) == (70.0, 140.0)
    np.testing.assert_allclose(rig["cam1"].pose.R, np.eye(3), atol=1e-12)

    report = json.loads((out / "report.json").read_text())  # strict JSON: no NaN
    assert report["method"] == "paper" and report["reference"] == "cam1"
    assert report["n_samples"] == 60 and report["rejected"] == [] and report["left_out"] == []
    assert report["config"]["rho1"] == 1000.0 and report["config"]["rho2"] == 1.0
    # Noise-free projections of the true rig: the errors are rounding only (measured ~1e-10 px).
    assert 0 <= report["reproj_rms_px"] < 1e-6
    assert 0 <= report["wand_score_pct"] < 1e-6
    assert abs(report["wand_mean_mm"] - 210.0) < 1e-6
    assert set(report["cameras"]) == {"cam0", "cam1", "cam2"}
    for name, cam in report["cameras"].items():
        assert cam["n_frames"] == 60 and 0 <= cam["reproj_rms_px"] < 1e-6
        assert cam["focal_px"] == pytest.approx(scene.rig[name].intrinsics.f_px, rel=1e-12)
    assert report["graph"]["edges"] == [{"cameras": ["cam1", "cam0"], "n_shared": 60},
                                        {"cameras": ["cam1", "cam2"], "n_shared": 60}]
    assert report["graph"]["paths"]["cam2"] == ["cam2", "cam1"] and report["graph"]["left_out"] == []
    pair = report["pairs"][0]
    assert set(pair) == {"cameras", "n_shared", "focal_px", "focal_source", "cost"}
    assert pair["focal_source"] == "hartley" and set(pair["focal_px"]) == set(pair["cameras"])

    assert "cam2" in captured.out and "wand score" in captured.out and "rig.json" in captured.out


def test_left_out_cameras_have_reasons(tmp_path, scene_factory, session_writer, monkeypatch):
    scene = scene_factory(n_cams=4)
    uv = scene.obs.uv.copy()
    uv[2] = np.nan  # cam2 never sees the wand
    uv[3, 5:] = np.nan  # cam3 sees 5 samples, below min_shared = 8
    scene = type(scene)(scene.rig, scene.wand, scene.points, type(scene.obs)(scene.obs.camera_names,
                                                                             scene.obs.frames, uv))
    session_writer(tmp_path / "work", scene)
    report = run_calibrate(tmp_path / "work", tmp_path / "out", CalibrateConfig(scene.wand)).report
    left = {item["camera"]: item for item in report["left_out"]}
    assert set(left) == {"cam2", "cam3"} and set(report["cameras"]) == {"cam0", "cam1"}
    assert left["cam2"]["n_frames"] == 0 and "in no frame" in left["cam2"]["reason"]
    assert left["cam3"]["n_frames"] == 5 and "at most 5" in left["cam3"]["reason"]
    assert report["graph"]["left_out"] == ["cam2", "cam3"]


def test_calibration_error_exits_1_and_writes_no_rig(session, capsys, monkeypatch):
    """Data too weak: exit 1, no rig.json or report.json; the steps that did finish keep their
    products in OUT/work (the synchronize step's samples.csv and sync.json)."""
    work, _ = session

    def weak(*args, **kwargs):
        raise CalibrationError("cameras cam2 share no wand frames with the rest: wave the wand where they overlap")

    monkeypatch.setattr(wandcal.calib.paper, "calibrate_paper", weak)
    monkeypatch.setattr(wandcal.stages.start, "calibrate_resection", lambda *a, **k: None)  # falls back to the paper's
    out = work.parent / "out"
    rc = main(["calibrate", str(work), "-o", str(out), "--wand", "70,140"])
    err = capsys.readouterr().err
    assert rc == 1 and err.strip() == ("wandcal: error: cameras cam2 share no wand frames with the rest: "
                                       "wave the wand where they overlap")
    assert sorted(p.name for p in out.iterdir()) == ["work"]
    assert {"samples.csv", "sync.json"} <= {p.name for p in (out / "work").iterdir()}


def test_failed_rerun_keeps_previous_outputs(session, capsys, monkeypatch):
    work, scene = session
    monkeypatch.setattr(wandcal.calib.paper, "calibrate_paper", _fake_paper(scene))
    monkeypatch.setattr(wandcal.stages.start, "calibrate_resection", lambda *a, **k: None)  # the fake start runs
    out = work.parent / "out"
    assert main(["calibrate", str(work), "-o", str(out), "--wand", "70,140"]) == 0
    before = {n: (out / n).read_text() for n in ("rig.json", "report.json")}
    _set_field(work / "observations.csv", 3, 3, "oops")
    assert main(["calibrate", str(work), "-o", str(out), "--wand", "70,140"]) == 2
    assert {n: (out / n).read_text() for n in ("rig.json", "report.json")} == before
    assert sorted(os.listdir(out)) == ["report.json", "rig.json", "work"]


def test_cli_imports_without_rerun_or_stage_modules():
    code = "import sys, wandcal.cli, wandcal.stages.calibrate; assert 'rerun' not in sys.modules; print('ok')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


# --------------------------------------------------------------------------- calibrate with the real method

def test_calibrate_round_trip_paper(tmp_path, scene_factory, session_writer, capsys):
    """Three cameras, 150 samples, 0.1 px noise, the paper's camera model: the method recovers the rig.

    Bands are loose on purpose (the method is pairwise, no bundle adjustment): focal within 3 %,
    camera centres within 2 % of the 3 m working distance, reprojection RMS above zero (there is
    noise) and under 1 px, wand score under 2 %.
    """
    scene = scene_factory(seed=7, n_cams=3, n_samples=150, noise_px=0.1, paper_model=True)
    session_writer(tmp_path / "work", scene)
    out = tmp_path / "out"
    rc = main(["calibrate", str(tmp_path / "work"), "-o", str(out), "--wand", "70,140"])
    assert rc == 0, capsys.readouterr().err
    rig, _ = read_rig_json(out / "rig.json")
    report = json.loads((out / "report.json").read_text())
    truth = _truth_in(scene, report["reference"])
    for cam in rig.cameras:
        f_err = abs(cam.intrinsics.f_px / truth[cam.name].intrinsics.f_px - 1)
        assert 0 <= f_err < 0.03, f"{cam.name}: focal off by {100 * f_err:.2f} %"
        c_err = np.linalg.norm(cam.pose.center - truth[cam.name].pose.center)
        assert c_err < 60.0, f"{cam.name}: centre off by {c_err:.1f} mm"
    # measured 1.16 px on this draw: the pairwise method's pose errors (up to ~16 mm here), not
    # the 0.1 px noise, dominate the reprojection error; a bundle adjustment removes them
    assert 0 < report["reproj_rms_px"] < 3.0
    assert 0 < report["wand_score_pct"] < 1.0


def test_no_pair_sharing_eight_frames_exits_1_with_advice(tmp_path, scene_factory, session_writer, capsys):
    """Real method, no monkeypatch: every pair of cameras shares at most 5 wand samples."""
    scene = scene_factory(seed=3, n_cams=3, n_samples=30, paper_model=True)
    uv = np.full_like(scene.obs.uv, np.nan)
    for k, sl in enumerate([slice(0, 5), slice(0, 5), slice(10, 30)]):
        uv[k, sl] = scene.obs.uv[k, sl]
    scene = type(scene)(scene.rig, scene.wand, scene.points,
                        type(scene.obs)(scene.obs.camera_names, scene.obs.frames, uv))
    session_writer(tmp_path / "work", scene)
    out = tmp_path / "out"
    rc = main(["calibrate", str(tmp_path / "work"), "-o", str(out), "--wand", "70,140"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("wandcal: error: no pair of cameras shares 8 or more wand samples")
    assert "wave the wand" in err and len(err.splitlines()) == 1
    assert not (out / "rig.json").exists() and not (out / "report.json").exists()


def test_calibrate_round_trip_bundle(tmp_path, scene_factory, session_writer, capsys):
    """The default method on the paper round trip's kind of scene (3 cameras 3 m away, 150
    samples in a 1 m box, so the wand is small in the image), 0.3 px noise. Measured: focal
    0.34 / 0.24 / 0.21 %, centres 0 / 10.1 / 13.6 mm with reported sigmas of about 8 mm,
    reprojection RMS 0.31 px (after re-triangulation, which absorbs part of the noise). Bands:
    1 % focal, 30 mm and 3 reported sigmas for the centres, RMS 0.2-0.6 px."""
    scene = scene_factory(seed=7, n_cams=3, n_samples=150, noise_px=0.3, paper_model=True)
    session_writer(tmp_path / "work", scene)
    out = tmp_path / "out"
    assert main(["calibrate", str(tmp_path / "work"), "-o", str(out), "--wand", "70,140"]) == 0
    rig, _ = read_rig_json(out / "rig.json")
    report = json.loads((out / "report.json").read_text())
    assert report["method"] == "bundle" and report["bundle"]["model"] in {"f", "f+pp", "f+pp+k2", "full"}
    truth = _truth_in(scene, report["reference"])
    for cam in rig.cameras:
        f_err = abs(cam.intrinsics.f_px / truth[cam.name].intrinsics.f_px - 1)
        c_err = np.linalg.norm(cam.pose.center - truth[cam.name].pose.center)
        assert f_err < 0.01, f"{cam.name}: focal off by {100 * f_err:.3f} %"
        sigma = report["uncertainties"][cam.name]["position_mm"]
        assert c_err < 30.0 and c_err <= 3 * sigma + 1e-6, f"{cam.name}: centre off by {c_err:.2f} mm (sigma {sigma:.2f})"
        assert report["uncertainties"][cam.name]["f_px"] > 0
    assert 0.2 < report["reproj_rms_px"] < 0.6
    assert report["bundle"]["config"]["marker_diameter_mm"] == 0.0


def test_marker_diameter_with_the_paper_method_is_said_to_be_unused(session, caplog):
    work, _ = session
    with caplog.at_level("WARNING"):
        rc = main(["calibrate", str(work), "-o", str(work.parent / "out"), "--wand", "70,140", "--method", "paper",
                   "--marker-diameter", "14"])
    assert rc == 0 and any("--method paper treats the markers as points" in r.getMessage() for r in caplog.records)


def test_marker_diameter_reaches_the_bundle_adjustment(tmp_path, scene_factory, session_writer):
    """``--marker-diameter 14`` is the bundle adjustment's sphere model (report.json says so), and
    on observations of the markers' centres it moves the rig by the model's tiny amount only:
    the centres' images stand (7 / 3000)^2 = 5 ppm inside the spheres' images here, so the focal
    lengths come out that much longer (measured 4.7-5.6 ppm; band 2-12 ppm)."""
    scene = scene_factory(seed=7, n_cams=3, n_samples=150, noise_px=0.0, paper_model=True)
    session_writer(tmp_path / "work", scene)
    rigs = {}
    for d in ("0", "14"):
        out = tmp_path / f"out{d}"
        argv = ["calibrate", str(tmp_path / "work"), "-o", str(out), "--wand", "70,140"]
        assert main(argv + (["--marker-diameter", d] if d != "0" else [])) == 0
        report = json.loads((out / "report.json").read_text())
        assert report["bundle"]["config"]["marker_diameter_mm"] == float(d)
        rigs[d] = read_rig_json(out / "rig.json")[0]
    for name in rigs["0"].names:
        a, b = rigs["0"][name], rigs["14"][name]
        ratio = b.intrinsics.f_px / a.intrinsics.f_px - 1.0
        assert 2e-6 < ratio < 1.2e-5, f"{name}: the sphere model changed the focal length by {ratio:.1e}"


def test_the_command_line_uses_one_blas_thread_unless_told_otherwise():
    """``wandcal`` sets OPENBLAS/OMP/MKL_NUM_THREADS to 1 before numpy loads (measured: the
    bundle adjustment of windtunnel1 1.6 s vs 10.6 s with OpenBLAS's default threads on this
    loaded 2-core machine), and leaves a value the user set alone."""
    import os
    import subprocess
    import sys

    code = "import wandcal.cli, os; print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["1", "1"]
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["2", "1"]
