"""The fisheye model in wandcal's files: rig.json's ``model``, the known-intrinsics readers, the
exports, and the calibrate stage fitting it (known fisheye intrinsics, ``--intrinsics fisheye``)."""

from __future__ import annotations

import json
import tomllib

import cv2
import numpy as np
import pytest

from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig, Wand
from wandcal.calib.projection import normalize_pixels, project_points
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.cli import main
from wandcal.formats.export import export_rig, run_export
from wandcal.formats.intrinsics import read_intrinsics
from wandcal.formats.json_io import read_rig_json, rig_from_dict, rig_to_dict

W, H = 1280, 800
WAND = Wand(70.0, 140.0)
FISHEYE_K = [0.05, -0.01, 0.002, -0.0005]


def make_rig(fisheye=(1,)) -> Rig:
    """Three cameras 1.5-3 m from the origin looking at it; those in ``fisheye`` with OpenCV's
    fisheye model, the others pinhole with radial-tangential distortion."""
    rng = np.random.default_rng(1616)
    cams = []
    for k in range(3):
        if k in fisheye:
            intr = Intrinsics(470.0 + 10 * k, 471.0 + 10 * k, (W - 1) / 2 + 4, (H - 1) / 2 - 3, FISHEYE_K, "fisheye")
        else:
            intr = Intrinsics(900.0 + 50 * k, 901.0 + 50 * k, (W - 1) / 2 - 5, (H - 1) / 2 + 2,
                              [-0.2, 0.05, 1e-3, -5e-4, 0.01])
        R = matrix_from_rotvec(0.3 * rng.normal(size=3))
        cams.append(Camera(f"cam{k + 1}", W, H, intr, Pose(R, [50.0 * k, -30.0, 1500.0 + 700 * k])))
    return Rig(tuple(cams), "origin")


def write_rig(tmp_path, d) -> object:
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(d))
    return path


# --------------------------------------------------------------------------------------------- rig.json

def test_rig_json_writes_the_model_of_every_camera_and_reads_it_back():
    rig = make_rig()
    d = rig_to_dict(rig, WAND)
    assert [c["model"] for c in d["cameras"]] == ["pinhole", "fisheye", "pinhole"]
    assert len(d["cameras"][1]["dist"]) == 4 and len(d["cameras"][0]["dist"]) == 5
    back, _ = rig_from_dict(json.loads(json.dumps(d)))
    for a, b in zip(rig.cameras, back.cameras):
        assert a.intrinsics.model == b.intrinsics.model
        assert np.array_equal(a.intrinsics.dist, b.intrinsics.dist) and np.array_equal(a.intrinsics.K, b.intrinsics.K)


def test_rig_json_without_model_is_pinhole():
    d = rig_to_dict(make_rig(fisheye=()), WAND)
    for c in d["cameras"]:
        del c["model"]  # every rig.json written before the model existed
    rig, _ = rig_from_dict(d)
    assert all(c.intrinsics.model == "pinhole" for c in rig.cameras)


@pytest.mark.parametrize("model, dist, words", [
    ("fisheye", [0.0] * 5, r"cameras\[1\] \('cam2'\)\.dist \(fisheye k1, k2, k3, k4\) must be a length-4 array of "
                           r"numbers, got shape \(5,\)"),
    ("pinhole", [0.0] * 4, r"cameras\[1\] \('cam2'\)\.dist must be a length-5 array of numbers, got shape \(4,\)"),
    ("kannala", [0.0] * 4, r"cameras\[1\] \('cam2'\)\.model must be \"pinhole\" or \"fisheye\", got 'kannala'"),
    (None, [0.0] * 4, r"cameras\[1\] \('cam2'\)\.model must be \"pinhole\" or \"fisheye\", got None"),
])
def test_rig_json_bad_model_or_count_is_refused(tmp_path, capsys, model, dist, words):
    d = rig_to_dict(make_rig(), WAND)
    d["cameras"][1]["model"], d["cameras"][1]["dist"] = model, dist
    path = write_rig(tmp_path, d)
    with pytest.raises(ValueError, match=words):
        read_rig_json(path)
    assert main(["export", str(path), "--format", "anipose"]) == 2  # bad input: one line naming the file, exit 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "cam2" in err, err


def test_fisheye_rig_json_projects_with_the_fisheye_model():
    """The camera read from rig.json projects as cv2.fisheye.projectPoints (1e-9 px)."""
    cam = rig_from_dict(rig_to_dict(make_rig(), WAND))[0]["cam2"]
    X = np.random.default_rng(5).uniform(-400, 400, (50, 3))
    uv, depth = project_points(X, cam.intrinsics, cam.pose)
    assert np.all(depth > 0)
    ref, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(cam.pose.R)[0], cam.pose.t,
                                       cam.intrinsics.K, cam.intrinsics.dist)
    assert np.abs(uv - ref[:, 0]).max() < 1e-9


# ------------------------------------------------------------------------------------ known intrinsics

def test_intrinsics_json_fisheye_is_read(tmp_path):
    path = tmp_path / "intrinsics.json"
    path.write_text(json.dumps({"cam1": {"model": "fisheye", "K": [[470, 0, 640], [0, 470, 400], [0, 0, 1]],
                                         "dist": FISHEYE_K},
                                "cam2": {"K": [[900, 0, 640], [0, 900, 400], [0, 0, 1]], "dist": [0.1, 0, 0, 0, 0]}}))
    known = read_intrinsics(path)
    assert known.cameras["cam1"].is_fisheye and known.cameras["cam1"].dist.tolist() == FISHEYE_K
    assert known.cameras["cam2"].model == "pinhole"


@pytest.mark.parametrize("fmt, name", [("anipose", "calibration.toml"), ("opencv", "calibration.yml")])
def test_fisheye_export_reads_back_exactly(tmp_path, fmt, name):
    rig = make_rig()
    export_rig(rig, fmt, tmp_path / name)
    known = read_intrinsics(tmp_path / name)
    for cam in rig.cameras:
        k = known.cameras[cam.name]
        assert k.model == cam.intrinsics.model
        assert np.array_equal(k.K, cam.intrinsics.K) and np.array_equal(k.dist, cam.intrinsics.dist)


def test_anipose_export_has_aniposelib_fisheye_flag(tmp_path):
    """aniposelib's FisheyeCamera: ``fisheye = true`` and 4 distortions; a pinhole camera has no flag
    (as aniposelib's Camera writes it)."""
    export_rig(make_rig(), "anipose", tmp_path / "calibration.toml")
    data = tomllib.loads((tmp_path / "calibration.toml").read_text())
    assert data["cam_1"]["fisheye"] is True and data["cam_1"]["distortions"] == FISHEYE_K
    assert "fisheye" not in data["cam_0"] and len(data["cam_0"]["distortions"]) == 5


def test_anipose_fisheye_flag_must_be_a_bool(tmp_path):
    text = ('[cam_0]\nname = "cam1"\nsize = [1280, 800]\nmatrix = [[470.0, 0.0, 640.0], [0.0, 470.0, 400.0], '
            '[0.0, 0.0, 1.0]]\ndistortions = [0.0, 0.0, 0.0, 0.0]\nfisheye = "yes"\n')
    (tmp_path / "calibration.toml").write_text(text)
    with pytest.raises(ValueError, match=r"calibration.toml: \[cam_0\] \('cam1'\): fisheye must be true or false"):
        read_intrinsics(tmp_path / "calibration.toml")
    (tmp_path / "calibration.toml").write_text(text.replace('"yes"', "true").replace("[0.0, 0.0, 0.0, 0.0]",
                                                                                     "[0.0, 0.0, 0.0, 0.0, 0.0]"))
    with pytest.raises(ValueError, match="a fisheye camera's dist must be the 4 terms k1, k2, k3, k4, got 5"):
        read_intrinsics(tmp_path / "calibration.toml")


def test_opencv_export_writes_every_model_and_a_file_without_one_is_pinhole(tmp_path):
    export_rig(make_rig(), "opencv", tmp_path / "calibration.yml")
    fs = cv2.FileStorage(str(tmp_path / "calibration.yml"), cv2.FILE_STORAGE_READ)
    assert [fs.getNode(f"camera_{i}_model").string() for i in range(3)] == ["pinhole", "fisheye", "pinhole"]
    assert fs.getNode("camera_1_dist").mat().shape == (1, 4)
    fs.release()
    out = cv2.FileStorage(str(tmp_path / "other.yml"), cv2.FILE_STORAGE_WRITE)  # another tool's file: no model key
    out.write("n_cameras", 1)
    out.write("camera_0_name", "cam1")
    out.write("camera_0_K", np.array([[900.0, 0, 640], [0, 900, 400], [0, 0, 1]]))
    out.write("camera_0_dist", np.array([[0.1, 0.0, 0.0, 0.0, 0.0]]))
    out.release()
    assert read_intrinsics(tmp_path / "other.yml").cameras["cam1"].model == "pinhole"


# ------------------------------------------------------------------------------------------- exports

def test_dlt_export_of_a_fisheye_rig_warns_and_writes_no_profile(tmp_path, caplog):
    """The DLT holds K [R | t] only: for a fisheye camera it is right for pixels undistorted with the
    fisheye model (checked: a point projected with the fisheye model, undistorted, then through the
    DLT in DLTdv's 1-based pixels, to 1e-6 px); no Bouguet profile is written, and a warning says so."""
    rig = make_rig()
    path = write_rig(tmp_path, rig_to_dict(rig, WAND))
    report = run_export(path, "dlt")
    assert report["files"] == [str(tmp_path / "dltCoefs.csv")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dltCoefs.csv", "rig.json"]
    assert len(report["warnings"]) == 1 and "camera 'cam2': fisheye lens" in report["warnings"][0]
    assert "the rig's camera profile is not written" in report["warnings"][0]
    L = np.loadtxt(tmp_path / "dltCoefs.csv", delimiter=",")[:, 1]
    cam = rig["cam2"]
    X = np.random.default_rng(6).uniform(-300, 300, (20, 3))
    uv, _ = project_points(X, cam.intrinsics, cam.pose)
    xy = normalize_pixels(uv, cam.intrinsics)
    undistorted = xy * [cam.intrinsics.fx, cam.intrinsics.fy] + [cam.intrinsics.cx, cam.intrinsics.cy] + 1.0
    den = X @ L[8:11] + 1.0
    by_dlt = np.column_stack([(X @ L[0:3] + L[3]) / den, (X @ L[4:7] + L[7]) / den])
    assert np.abs(by_dlt - undistorted).max() < 1e-6


@pytest.mark.parametrize("fmt", ["pose2sim", "easywand", "argus", "mcsc"])
def test_formats_that_cannot_hold_fisheye_refuse_it_through_the_api(tmp_path, fmt):
    with pytest.raises(ValueError, match=r"cameras\[1\] \('cam2'\): model 'fisheye' cannot be written as " + fmt):
        export_rig(make_rig(), fmt, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------ the calibrate stage

def _fisheye_session(tmp_path, fisheye, n_samples=300, seed=3):
    """A noise-free work folder of four aimed cameras (1024 x 768), those in ``fisheye`` OpenCV
    fisheye lenses (tests/calib/test_bundle_fisheye.py's ring); returns ``(folder, truth)``."""
    from wandcal.bench.bundle import fisheye_ring
    from wandcal.renders.observations import generate_observations

    from .conftest import Scene, write_session

    scene = fisheye_ring(which=fisheye)
    sess = generate_observations(scene, n_samples, 0.0, np.random.default_rng(seed))
    folder = tmp_path / "work"
    write_session(folder, Scene(scene.rig, scene.wand, sess.markers_mm, sess.obs))
    return folder, scene.rig


def _worst_errors(rig, truth):
    from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame

    e = compare_rigs(rig_in_camera_frame(rig, "cam0"), rig_in_camera_frame(truth, "cam0"))
    return max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)


def test_calibrate_fits_known_fisheye_intrinsics_as_fisheye(tmp_path, capsys):
    """Known intrinsics with one fisheye camera (the others pinhole) through the CLI: exit 0, each
    camera in rig.json in its own model, noise-free to the truth (worst camera measured 0 % focal,
    5e-14 deg, 2e-12 mm: the prior's auto model refines f and pp; bounded at 1e-4 of each)."""
    folder, truth = _fisheye_session(tmp_path, (1,))
    known = {c.name: {"model": c.intrinsics.model, "K": c.intrinsics.K.tolist(), "dist": c.intrinsics.dist.tolist()}
             for c in truth.cameras}
    (tmp_path / "known.json").write_text(json.dumps(known))
    out = tmp_path / "out"
    code = main(["calibrate", str(folder), "-o", str(out), "--wand", "70,140", "--intrinsics-from",
                 str(tmp_path / "known.json")])
    assert code == 0, capsys.readouterr().err
    rig = read_rig_json(out / "rig.json")[0]
    assert [c.intrinsics.model for c in rig.cameras] == ["pinhole", "fisheye", "pinhole", "pinhole"]
    assert max(_worst_errors(rig, truth)) < 1e-4


def test_calibrate_intrinsics_fisheye_fits_every_camera_as_fisheye(tmp_path, capsys):
    """``--intrinsics fisheye`` on three fisheye cameras, no known intrinsics (the start a pinhole
    rig): exit 0, every camera fisheye in rig.json, report.json's model "fisheye", noise-free to
    the truth (worst camera measured 2e-9 % focal, 1e-8 deg, 4e-7 mm; bounded at 1e-4 of each)."""
    folder, truth = _fisheye_session(tmp_path, (0, 1, 2, 3))
    out = tmp_path / "out"
    code = main(["calibrate", str(folder), "-o", str(out), "--wand", "70,140", "--intrinsics", "fisheye"])
    assert code == 0, capsys.readouterr().err
    rig = read_rig_json(out / "rig.json")[0]
    assert all(c.intrinsics.is_fisheye for c in rig.cameras)
    assert json.loads((out / "report.json").read_text())["bundle"]["model"] == "fisheye"
    assert max(_worst_errors(rig, truth)) < 1e-4


def test_api_rig_of_fisheye_cameras_projects_and_triangulates(tmp_path):
    """wandcal.api.Rig.load of a rig.json with a fisheye camera: project then triangulate gives the
    points back (noise-free, to 1e-6 mm; measured 2e-12), the fisheye camera's pixels undistorted with
    its own model."""
    from wandcal.api import Rig as ApiRig

    path = write_rig(tmp_path, rig_to_dict(make_rig(fisheye=(0, 1)), WAND))
    rig = ApiRig.load(path)
    assert [c.intrinsics.model for c in rig.cameras] == ["fisheye", "fisheye", "pinhole"]
    X = np.random.default_rng(7).uniform(-300, 300, (40, 3))
    back = rig.triangulate(rig.project(X))
    assert np.abs(back - X).max() < 1e-6
