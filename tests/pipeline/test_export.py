"""wandcal.formats.export: rig.json to anipose, OpenCV, Pose2Sim, DLTdv, easyWand and Argus files, read back
the way each tool reads them.

Each exported file is read with the reader its tool uses (``tomllib`` standing in for the ``toml``
package of aniposelib and Pose2Sim; ``cv2.FileStorage`` for OpenCV), its cameras rebuilt the way
that tool rebuilds them (``cv2.Rodrigues`` of the rotation vector, the tool's units), and random
3-D points are projected through them with ``cv2.projectPoints`` (what aniposelib's
``Camera.project`` and Pose2Sim's reprojection call) and compared with wandcal's own projection
:func:`wandcal.calib.projection.project` of the rig.

Tolerance of the projection comparisons, ``PROJ_TOL_PX = 1e-9`` px: measured differences are
~1e-13 px (float64 rounding of the Rodrigues round trip and of the mm -> m scaling, with points
~3 m away and focal lengths ~1000 px); the bound leaves four orders of margin and still catches
any convention error (a transposed R, a wrong unit or a dropped coefficient moves points by
>= 1e-3 px).

The DLT formats (dlt, easywand, argus) are read back by small readers written here from the
documented layouts (11 comma-separated rows, one column per camera; the profile's 12 columns;
the tools' pixel conventions written out again here, not imported from wandcal), and projected
with DLTdv's formula; the profile is also read by wandcal's own importer. See the DLT section
below for the measured agreement.
"""

from __future__ import annotations

import json
import logging
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

import wandcal
from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig, Wand
from wandcal.calib.projection import project
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.cli import main
from wandcal.formats.export import (DEFAULT_FILENAMES, anipose_toml, argus_aspect_px, camera_profile_text, dlt_csv,
                                    export_rig, k3_dropped_px, opencv_yaml, pose2sim_toml, profile_path, run_export,
                                    toml_float, toml_string)
from wandcal.formats.json_io import rig_to_dict, write_json_atomic

PROJ_TOL_PX = 1e-9
WAND = Wand(70.0, 140.0)


def _look_at(center, target, roll_rad) -> Pose:
    """World-to-camera pose at ``center`` looking at ``target``, rolled by ``roll_rad`` about its axis."""
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    R = matrix_from_rotvec(roll_rad * np.array([0.0, 0.0, 1.0])) @ np.stack([x, np.cross(z, x), z])
    return Pose(R, -R @ center)


def make_rig(seed: int = 0, n_cams: int = 4, k3: bool = True, names=None) -> Rig:
    """Cameras 2.5-3.5 m from the origin all around it, with non-trivial R, t (the world origin is
    not a camera centre), fx != fy, off-centre principal points and full OpenCV distortion."""
    rng = np.random.default_rng(seed)
    names = names or [f"cam{i}" for i in range(n_cams)]
    cams = []
    for i, name in enumerate(names):
        angle = 2 * np.pi * i / len(names) + rng.uniform(-0.2, 0.2)
        center = rng.uniform(2500, 3500) * np.array([np.cos(angle), np.sin(angle), rng.uniform(0.1, 0.6)])
        f = rng.uniform(900, 1400)
        dist = [rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3),
                rng.uniform(-0.05, 0.05) if k3 else 0.0]
        intr = Intrinsics(f, f * rng.uniform(0.98, 1.02), 639.5 + rng.uniform(-15, 15), 479.5 + rng.uniform(-15, 15),
                          dist)
        cams.append(Camera(name, 1280, 960, intr, _look_at(center, rng.uniform(-100, 100, 3), rng.uniform(-0.5, 0.5))))
    return Rig(tuple(cams), "origin")


def write_rig(folder, rig: Rig):
    path = folder / "rig.json"
    write_json_atomic(path, rig_to_dict(rig, WAND))
    return path


def random_points_mm(seed: int = 1, n: int = 200) -> np.ndarray:
    """Points in a 1.2 m cube around the origin: in front of every camera of :func:`make_rig`."""
    return np.random.default_rng(seed).uniform(-600, 600, (n, 3))


def assert_projects_like_rig(rig: Rig, cams_back, points_mm, scale_to_file_unit: float):
    """``cams_back``: per camera (name, size, K, dist, rvec, tvec) as the tool holds them; the
    points are given to cv2.projectPoints in the file's unit (``points_mm * scale_to_file_unit``)."""
    assert [c[0] for c in cams_back] == rig.names
    for cam, (name, size, K, dist, rvec, tvec) in zip(rig.cameras, cams_back):
        assert list(size) == [cam.width, cam.height], name
        uv_tool, _ = cv2.projectPoints(points_mm * scale_to_file_unit, rvec, tvec, K, dist)
        uv_rig, depth = project(points_mm, cam)
        assert (depth > 0).all()
        err_px = np.abs(uv_tool.reshape(-1, 2) - uv_rig).max()
        assert err_px < PROJ_TOL_PX, f"camera {name}: read-back projection differs by {err_px:.3g} px"


# ------------------------------------------------------------------------------------------- TOML bits

def test_toml_float_reads_back_bit_exactly():
    rng = np.random.default_rng(0)
    values = [0.0, -0.0, 1.0, 800.0, 511.5, 1e-5, 1e16, 1.5e300, 5e-324, -2.2250738585072014e-308, 1 / 3, 0.1]
    values += list(rng.standard_normal(200) * 10.0 ** rng.integers(-20, 20, 200))
    for v in values:
        text = toml_float(v)
        back = tomllib.loads(f"x = {text}")["x"]
        assert isinstance(back, float), text
        assert back == v and math.copysign(1.0, back) == math.copysign(1.0, v), f"{v!r} -> {text} -> {back!r}"
    assert toml_float(np.float64(2.5)) == "2.5" and toml_float(3) == "3.0"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_toml_float_refuses_non_finite(bad):
    with pytest.raises(ValueError, match="non-finite"):
        toml_float(bad)


@pytest.mark.parametrize("name", ["cam0", 'say "hi"', "back\\slash", "tab\there", "new\nline", "del\x7f",
                                  "nul\x00", "caméra 東", "emoji 🎥"])
def test_toml_string_reads_back(name):
    assert tomllib.loads(f"name = {toml_string(name)}")["name"] == name


# ---------------------------------------------------------------------------------------------- anipose

def read_anipose(path):
    """As aniposelib's CameraGroup.load: tables sorted by key (as strings), 'metadata' left out;
    Camera.load_dict takes matrix, distortions, rotation (Rodrigues), translation, name, size."""
    with open(path, "rb") as f:
        master = tomllib.load(f)
    items = [master[k] for k in sorted(master) if k != "metadata"]
    cams = [(d["name"], d["size"], np.array(d["matrix"]), np.array(d["distortions"]), np.array(d["rotation"]),
             np.array(d["translation"])) for d in items]
    return cams, master


def test_anipose_export_projects_like_the_rig(tmp_path):
    rig = make_rig(seed=3, n_cams=4)
    report = run_export(write_rig(tmp_path, rig), "anipose")
    path = tmp_path / DEFAULT_FILENAMES["anipose"]
    assert report == {"path": str(path), "files": [str(path)], "format": "anipose", "n_cameras": 4, "warnings": []}
    cams, master = read_anipose(path)
    assert sorted(master) == ["cam_0", "cam_1", "cam_2", "cam_3", "metadata"]
    assert master["metadata"]["adjusted"] is False and master["metadata"]["units"] == "mm"
    for cam, (_, _, K, dist, rvec, tvec) in zip(rig.cameras, cams):
        assert np.array_equal(tvec, cam.pose.t), "anipose translation must be rig.json's t in mm, unchanged"
        assert np.array_equal(K, cam.intrinsics.K) and np.array_equal(dist, cam.intrinsics.dist)
        assert np.abs(cv2.Rodrigues(rvec)[0] - cam.pose.R).max() < 1e-14
    assert_projects_like_rig(rig, cams, random_points_mm(), 1.0)


def test_anipose_keys_keep_rig_order_past_ten_cameras(tmp_path):
    """aniposelib sorts table keys as strings (cam_10 < cam_2): keys are zero-padded then."""
    names = [f"cam{i}" for i in range(12)]
    rig = make_rig(seed=4, names=names)
    out = tmp_path / "calib_12.toml"
    run_export(write_rig(tmp_path, rig), "anipose", out)
    cams, master = read_anipose(out)
    assert [k for k in master if k != "metadata"] == [f"cam_{i:02d}" for i in range(12)]
    assert_projects_like_rig(rig, cams, random_points_mm(seed=5, n=50), 1.0)


def test_anipose_takes_any_camera_name(tmp_path):
    names = ['front "left"', "back\\right", "caméra", "1"]
    rig = make_rig(seed=6, names=names)
    cams, _ = read_anipose(run_export(write_rig(tmp_path, rig), "anipose")["path"])
    assert [c[0] for c in cams] == names


# --------------------------------------------------------------------------------------------- Pose2Sim

def read_pose2sim(path):
    """As Pose2Sim's retrieve_calib_params: tables in file order except 'metadata'; size, matrix,
    distortions (4), rotation (Rodrigues), translation (m)."""
    with open(path, "rb") as f:
        calib = tomllib.load(f)
    keys = [k for k in calib if k != "metadata" and isinstance(calib[k], dict)]
    cams = [(calib[k]["name"], calib[k]["size"], np.array(calib[k]["matrix"]), np.array(calib[k]["distortions"]),
             np.array(calib[k]["rotation"]), np.array(calib[k]["translation"])) for k in keys]
    return cams, calib


def test_pose2sim_export_projects_like_the_rig_in_metres(tmp_path):
    rig = make_rig(seed=7, n_cams=5, k3=False)
    report = run_export(write_rig(tmp_path, rig), "pose2sim")
    path = tmp_path / "Calib.toml"
    assert report["path"] == str(path) and report["n_cameras"] == 5 and report["warnings"] == []
    cams, calib = read_pose2sim(path)
    assert list(calib) == ["cam_01", "cam_02", "cam_03", "cam_04", "cam_05", "metadata"]
    assert calib["metadata"] == {"adjusted": False, "error": 0.0}
    for cam, key in zip(rig.cameras, calib):
        table = calib[key]
        assert table["fisheye"] is False and len(table["distortions"]) == 4
        assert all(isinstance(s, float) for s in table["size"])
        assert np.abs(np.array(table["translation"]) * 1000.0 - cam.pose.t).max() < 1e-9, "translation in metres"
    assert_projects_like_rig(rig, cams, random_points_mm(seed=8), 1e-3)


def test_pose2sim_drops_k3_with_a_warning(tmp_path, caplog):
    rig = make_rig(seed=9, n_cams=2, k3=True)
    with caplog.at_level(logging.WARNING, logger="wandcal.formats.export"):
        report = run_export(write_rig(tmp_path, rig), "pose2sim")
    assert len(report["warnings"]) == 2 and "'cam0'" in report["warnings"][0] and "k3" in report["warnings"][0]
    assert "Pose2Sim has no k3" in caplog.text
    cams, _ = read_pose2sim(report["path"])
    for cam, (_, _, _, dist, _, _) in zip(rig.cameras, cams):
        assert np.array_equal(dist, cam.intrinsics.dist[:4])
        assert k3_dropped_px(cam) > 0.01, "a |k3| of a few 1e-2 moves the corners of a 1280x960 image visibly"


def test_k3_dropped_px_is_zero_without_k3():
    assert all(k3_dropped_px(c) == 0.0 for c in make_rig(k3=False).cameras)


# ----------------------------------------------------------------------------------------------- OpenCV

def read_opencv(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    names_node = fs.getNode("camera_names")
    names = [names_node.at(i).string() for i in range(names_node.size())]
    assert int(fs.getNode("n_cameras").real()) == len(names)
    cams = []
    for i, name in enumerate(names):
        key = f"camera_{i}"
        assert fs.getNode(f"{key}_name").string() == name
        size_node = fs.getNode(f"{key}_size")
        size = [int(size_node.at(j).real()) for j in range(size_node.size())]
        R = fs.getNode(f"{key}_R").mat()
        cams.append((name, size, fs.getNode(f"{key}_K").mat(), fs.getNode(f"{key}_dist").mat(),
                     cv2.Rodrigues(R)[0], fs.getNode(f"{key}_t").mat()))
    meta = {"units": fs.getNode("units").string(), "world_frame": fs.getNode("world_frame").string()}
    fs.release()
    return cams, meta


def test_opencv_export_reads_back_exactly_with_filestorage(tmp_path):
    """Any camera name (digits, dots, spaces, non-ASCII): keys are by index, names are values."""
    names = ["cam0", "1", "cam.1", "front left", "caméra", "cam10"]
    rig = make_rig(seed=10, names=names)
    report = run_export(write_rig(tmp_path, rig), "opencv")
    assert report["path"] == str(tmp_path / "calibration.yml")
    cams, meta = read_opencv(report["path"])
    assert meta == {"units": "mm", "world_frame": "origin"}
    assert [c[0] for c in cams] == names
    fs = cv2.FileStorage(report["path"], cv2.FILE_STORAGE_READ)
    for i, cam in enumerate(rig.cameras):  # doubles are written with 17 significant digits: bit-exact
        assert np.array_equal(fs.getNode(f"camera_{i}_K").mat(), cam.intrinsics.K)
        assert np.array_equal(fs.getNode(f"camera_{i}_dist").mat(), cam.intrinsics.dist[None, :])
        assert np.array_equal(fs.getNode(f"camera_{i}_R").mat(), cam.pose.R)
        assert np.array_equal(fs.getNode(f"camera_{i}_t").mat(), cam.pose.t[:, None])
    fs.release()
    assert_projects_like_rig(rig, cams, random_points_mm(seed=11), 1.0)


def test_pure_writers_match_run_export(tmp_path):
    rig = make_rig(seed=12, n_cams=2)
    rig_path = write_rig(tmp_path, rig)
    for fmt, writer in (("anipose", anipose_toml), ("pose2sim", pose2sim_toml), ("opencv", opencv_yaml)):
        out = tmp_path / f"{fmt}.out"
        run_export(rig_path, fmt, out)
        assert out.read_text(encoding="utf-8") == writer(rig)


# -------------------------------------------------------------------------------------------- bad input

def test_output_replaced_atomically_and_o_path(tmp_path):
    rig_path = write_rig(tmp_path, make_rig(n_cams=2))
    out = tmp_path / "elsewhere.toml"
    out.write_text("old")
    assert run_export(rig_path, "anipose", out)["path"] == str(out)
    assert "[cam_1]" in out.read_text()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_missing_rig_names_the_file(tmp_path):
    with pytest.raises(ValueError, match="rig.json: file not found"):
        run_export(tmp_path / "rig.json", "anipose")


def test_bad_json_names_the_file(tmp_path):
    path = tmp_path / "rig.json"
    path.write_text('{"format": "wandcal-rig/1", ')
    with pytest.raises(ValueError, match=r"rig\.json: invalid JSON at line 1"):
        run_export(path, "opencv")


def test_invalid_rig_names_the_file_and_key(tmp_path):
    d = rig_to_dict(make_rig(n_cams=2), WAND)
    del d["cameras"][1]["K"]
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"rig\.json: cameras\[1\] \('cam1'\): missing key 'K'"):
        run_export(path, "pose2sim")


def test_unknown_format(tmp_path):
    with pytest.raises(ValueError, match="unknown export format 'colmap': expected one of anipose, opencv, pose2sim"):
        run_export(write_rig(tmp_path, make_rig(n_cams=2)), "colmap")


def test_unwritable_outputs(tmp_path, monkeypatch):
    rig_path = write_rig(tmp_path, make_rig(n_cams=2))
    with pytest.raises(ValueError, match="does not exist"):
        run_export(rig_path, "anipose", tmp_path / "no" / "calibration.toml")
    with pytest.raises(ValueError, match="is a folder"):
        run_export(rig_path, "anipose", tmp_path)
    with pytest.raises(ValueError, match="refusing to overwrite the input"):
        run_export(rig_path, "anipose", rig_path)

    def deny(path, text):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr("wandcal.formats.export.write_text_atomic", deny)
    with pytest.raises(ValueError, match=r"calibration\.toml: cannot write: Permission denied"):
        run_export(rig_path, "anipose")


# --------------------------------------------------------------------------------------------------- CLI

def test_cli_export_writes_and_prints(tmp_path, capsys):
    rig_path = write_rig(tmp_path, make_rig(n_cams=3))
    out = tmp_path / "mine.yml"
    assert main(["export", str(rig_path), "--format", "opencv", "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out and out.exists()
    assert main(["export", str(rig_path), "--format", "pose2sim"]) == 0
    assert (tmp_path / "Calib.toml").exists()


@pytest.mark.parametrize("case", ["missing", "bad_json", "unknown_format", "unwritable"])
def test_cli_export_bad_input_exits_2(tmp_path, capsys, case):
    rig_path = write_rig(tmp_path, make_rig(n_cams=2))
    argv = ["export", str(rig_path), "--format", "anipose"]
    expect = str(rig_path)
    if case == "missing":
        argv[1] = expect = str(tmp_path / "nowhere" / "rig.json")
    elif case == "bad_json":
        rig_path.write_text("{nope")
    elif case == "unknown_format":
        argv[3], expect = "colmap", "unknown export format 'colmap'"
    else:
        argv += ["-o", str(tmp_path / "missing_dir" / "calibration.toml")]
        expect = "missing_dir"
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("wandcal: error: ") and expect in err and err.count("\n") == 1 and "Traceback" not in err


# ------------------------------------------------------------------------- DLTdv, easyWand and Argus
#
# Measured (make_rig's cameras, 1280 x 960, f 900-1400 px, points 2.5-3.5 m away; seeds 21-40):
# the exported DLT reprojects like the rig's pinhole projection to <= 3.5e-13 px in either pixel
# origin, and the rig's distorted projection, undistorted with the exported profile (Bouguet's
# model inverted here by fixed-point iteration, in the tool's own pixels), lands on the DLT's
# projection to <= 3.5e-13 px: PROJ_TOL_PX = 1e-9 px as above. A convention error (0- vs
# 1-based, a flipped y, the sign of t1, AR inverted) moves points by far more than 1e-9 px.

DLT_FORMATS = {"dlt": ("dltCoefs.csv", "dltCoefs_profile.txt", "top-left"),
               "easywand": ("easywand_dltCoefs.csv", "easywand_profile.txt", "top-left"),
               "argus": ("argus-dlt-coefficients.csv", "argus-clicker-profile.txt", "bottom-left")}
WINDTUNNEL = Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "easywand_windtunnel1"


def read_dlt_coefficients(path, n_cams: int) -> np.ndarray:
    """DLTdv's dltCoefs.csv as documented: 11 lines, ``n_cams`` comma-separated numbers each, no
    header. Returns (11, n_cams): column c is camera c's L1..L11."""
    lines = path.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 11, f"{path.name}: {len(lines)} lines, expected 11 (one per coefficient)"
    rows = [[float(cell) for cell in line.split(",")] for line in lines]  # a header would not parse
    assert all(len(r) == n_cams for r in rows), f"{path.name}: expected {n_cams} columns in every row"
    return np.array(rows)


def read_profile_rows(path) -> list[dict]:
    """The easyWand / Argus camera profile as documented: one line per camera, white-space
    separated ``cam f width height cx cy AR k1 k2 t1 t2 k3``."""
    keys = ("cam", "f", "width", "height", "cx", "cy", "AR", "k1", "k2", "t1", "t2", "k3")
    rows = [dict(zip(keys, map(float, line.split()))) for line in path.read_text(encoding="utf-8").splitlines()]
    assert all(len(r) == 12 for r in rows)
    return rows


def dlt_project(L, points) -> np.ndarray:
    """DLTdv's projection of (n, 3) world points through one camera's 11 coefficients."""
    x, y, z = np.asarray(points, float).T
    w = L[8] * x + L[9] * y + L[10] * z + 1.0
    return np.stack([(L[0] * x + L[1] * y + L[2] * z + L[3]) / w, (L[4] * x + L[5] * y + L[6] * z + L[7]) / w], axis=1)


def dlt_reconstruct(coefs, xy) -> np.ndarray:
    """DLTdv's reconstruction: per point the linear least-squares solution of the two rows
    ``(X L9 - L1, X L10 - L2, X L11 - L3) . p = L4 - X`` (and ``Y`` with L5..L8) of every camera
    that sees it. ``coefs`` (11, n_cams), ``xy`` (n_cams, n, 2) tool pixels, NaN where unseen;
    (n, 3), NaN with fewer than two cameras."""
    out = np.full((xy.shape[1], 3), np.nan)
    for i in range(xy.shape[1]):
        A, b = [], []
        for c in range(xy.shape[0]):
            X, Y = xy[c, i]
            if np.isfinite(X) and np.isfinite(Y):
                L = coefs[:, c]
                A += [[X * L[8] - L[0], X * L[9] - L[1], X * L[10] - L[2]],
                      [Y * L[8] - L[4], Y * L[9] - L[5], Y * L[10] - L[6]]]
                b += [L[3] - X, L[7] - Y]
        if len(A) >= 4:
            out[i] = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]
    return out


def to_tool_pixels(uv, origin: str, height) -> np.ndarray:
    """OpenCV pixels to DLTdv 8 (top-left, 1-based) or DLTdv 7 / Argus (bottom-left) pixels."""
    uv = np.asarray(uv, float)
    return np.stack([uv[..., 0] + 1.0, uv[..., 1] + 1.0 if origin == "top-left" else height - uv[..., 1]], axis=-1)


def undistort_with_profile(xy, row: dict) -> np.ndarray:
    """Undistort tool pixels (n, 2) with a profile row, in the tool's own pixels: normalise with
    f, f * AR and (cx, cy), invert Bouguet's (k1, k2, t1, t2, k3) by fixed-point iteration, map back."""
    f, fy, cx, cy = row["f"], row["f"] * row["AR"], row["cx"], row["cy"]
    k1, k2, t1, t2, k3 = (row[k] for k in ("k1", "k2", "t1", "t2", "k3"))
    xd, yd = (xy[:, 0] - cx) / f, (xy[:, 1] - cy) / fy
    x, y = xd.copy(), yd.copy()
    for _ in range(200):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        x = (xd - (2 * t1 * x * y + t2 * (r2 + 2 * x * x))) / radial
        y = (yd - (t1 * (r2 + 2 * y * y) + 2 * t2 * x * y)) / radial
    return np.stack([x * f + cx, y * fy + cy], axis=1)


def undistorted_projection(points, cam: Camera) -> np.ndarray:
    """The rig's pinhole projection K [R | t] (no distortion), OpenCV pixels."""
    Xc = points @ cam.pose.R.T + cam.pose.t
    return (Xc[:, :2] / Xc[:, 2:]) * [cam.intrinsics.fx, cam.intrinsics.fy] + [cam.intrinsics.cx, cam.intrinsics.cy]


@pytest.mark.parametrize("fmt", list(DLT_FORMATS))
def test_dlt_export_reprojects_like_the_rig(tmp_path, fmt):
    """The issue's acceptance: the export read back reprojects like the rig to 1e-9 px, without
    distortion (the DLT alone) and with it (the profile's undistortion, then the DLT)."""
    dlt_name, profile_name, origin = DLT_FORMATS[fmt]
    rig = make_rig(seed=21, n_cams=4)
    report = run_export(write_rig(tmp_path, rig), fmt)
    dlt_file, profile_file = tmp_path / dlt_name, tmp_path / profile_name
    warnings = report.pop("warnings")
    assert report == {"path": str(dlt_file), "files": [str(dlt_file), str(profile_file)], "format": fmt,
                      "n_cameras": 4, "pixel_origin": origin}
    assert len(warnings) == (4 if fmt == "argus" else 0), warnings  # Argus: fx != fy with distortion
    coefs = read_dlt_coefficients(dlt_file, 4)
    profile = read_profile_rows(profile_file)
    assert [r["cam"] for r in profile] == [1, 2, 3, 4]
    points = random_points_mm(seed=22)
    for c, cam in enumerate(rig.cameras):
        assert (profile[c]["width"], profile[c]["height"]) == (cam.width, cam.height)
        expected = to_tool_pixels(undistorted_projection(points, cam), origin, cam.height)
        err_px = np.abs(dlt_project(coefs[:, c], points) - expected).max()
        assert err_px < PROJ_TOL_PX, f"{fmt} camera {cam.name}: DLT reprojection differs by {err_px:.3g} px"
        observed = to_tool_pixels(project(points, cam)[0], origin, cam.height)  # distorted, as digitised
        err_px = np.abs(undistort_with_profile(observed, profile[c]) - dlt_project(coefs[:, c], points)).max()
        assert err_px < PROJ_TOL_PX, f"{fmt} camera {cam.name}: undistorted + DLT differs by {err_px:.3g} px"


@pytest.mark.parametrize("fmt", list(DLT_FORMATS))
@pytest.mark.parametrize("origin", ["top-left", "bottom-left"])
def test_profile_reads_back_exactly_with_wandcals_importer(tmp_path, fmt, origin):
    """wandcal.formats.easywand reads the exported profile back to the rig's intrinsics bit for
    bit (AR is chosen so that f * AR is fy again; the principal point's +1 and H - cy are exact
    for these values), in either pixel origin; and the DLT file loads as numpy / pandas users
    load it (np.loadtxt with delimiter ',': 11 x n_cams)."""
    from wandcal.formats.easywand import profile_intrinsics, read_camera_profile

    rig = make_rig(seed=23, n_cams=5)
    report = export_rig(rig, fmt, tmp_path / "out.csv", pixel_origin=origin)
    assert report["pixel_origin"] == origin and report["files"][1] == str(profile_path(tmp_path / "out.csv", fmt))
    profile = read_camera_profile(report["files"][1])
    assert len(profile) == 5
    for cam, row in zip(rig.cameras, profile.cameras):
        back = profile_intrinsics(row, origin)
        assert (row.width, row.height) == (cam.width, cam.height)
        assert (back.fx, back.fy, back.cx, back.cy) == (cam.intrinsics.fx, cam.intrinsics.fy, cam.intrinsics.cx,
                                                        cam.intrinsics.cy), cam.name
        assert np.array_equal(back.dist, cam.intrinsics.dist), cam.name
    assert np.loadtxt(report["path"], delimiter=",").shape == (11, 5)


def wand_sample_points(rng, n: int, length_mm: float, spread: float) -> np.ndarray:
    """(n, 2, 3) ends of a 2-marker wand waved in make_rig's volume: random centres and
    directions, lengths ``length_mm * (1 + spread * N(0, 1))``."""
    centres = rng.uniform(-500, 500, (n, 3))
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = 0.5 * length_mm * (1 + spread * rng.standard_normal(n))[:, None] * d
    return np.stack([centres - half, centres + half], axis=1)


def wand_score_pct(ends) -> float:
    lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    return float(100 * lengths.std() / lengths.mean())


@pytest.mark.parametrize("fmt", list(DLT_FORMATS))
def test_dlt_reconstruction_scores_the_wand_like_the_rig(tmp_path, fmt):
    """The issue's acceptance: a rig exported as DLT coefficients and scored by DLTdv's
    reconstruction (the profile's undistortion, then DLTdv's linear least squares over every
    camera) gives the rig's own wand score (wandcal.Rig.triangulate of the distorted pixels).

    Noise-free pixels of a wand whose true length varies by 0.5 % (so that the score is not ~0,
    0.54 %): both reconstructions return the true ends (to 4e-12 mm) and the scores agree to
    <= 1e-14 relative (bound 1e-9). With 0.3 px of pixel noise the two linear methods weight the
    cameras differently (DLTdv's unnormalised rows in tool pixels, wandcal's unit rows in
    normalised coordinates), so the scores differ by the method, not the export: measured
    1.9e-3 relative here (seed 25; 1.4e-3 and 1.3e-2 on two other seeds), bound 0.05.
    """
    dlt_name, profile_name, origin = DLT_FORMATS[fmt]
    rig = make_rig(seed=24, n_cams=4)
    run_export(write_rig(tmp_path, rig), fmt)
    coefs = read_dlt_coefficients(tmp_path / dlt_name, 4)
    profile = read_profile_rows(tmp_path / profile_name)
    full = wandcal.Rig.from_rig(rig)
    rng = np.random.default_rng(25)
    ends = wand_sample_points(rng, 200, 500.0, 0.005)
    flat = ends.reshape(-1, 3)
    uv = full.project(flat)  # (n_cams, 400, 2), distorted OpenCV pixels
    assert np.isfinite(uv).all()
    for noise_px, bound in ((0.0, 1e-9), (0.3, 0.05)):
        seen = uv + noise_px * rng.standard_normal(uv.shape)
        by_rig = full.triangulate(seen).reshape(-1, 2, 3)
        tool = np.stack([undistort_with_profile(to_tool_pixels(seen[c], origin, cam.height), profile[c])
                         for c, cam in enumerate(rig.cameras)])
        by_dlt = dlt_reconstruct(coefs, tool).reshape(-1, 2, 3)
        score_rig, score_dlt = wand_score_pct(by_rig), wand_score_pct(by_dlt)
        rel = abs(score_dlt - score_rig) / score_rig
        assert 0.3 < score_rig < 0.9, f"rig's wand score {score_rig:.4f} %"
        assert rel < bound, (f"{fmt}, {noise_px} px noise: DLT wand score {score_dlt:.9f} % vs the rig's "
                             f"{score_rig:.9f} % ({rel:.2g} relative)")
        if noise_px == 0.0:
            assert np.abs(by_dlt - ends).max() < 1e-6, "noise-free DLT reconstruction off the true ends (mm)"


def test_cli_exports_dlt_next_to_rig_json(tmp_path, capsys):
    rig_path = write_rig(tmp_path, make_rig(seed=26, n_cams=3))
    assert main(["export", str(rig_path), "--format", "dlt"]) == 0
    assert str(tmp_path / "dltCoefs.csv") in capsys.readouterr().out
    assert (tmp_path / "dltCoefs.csv").read_text() == dlt_csv(make_rig(seed=26, n_cams=3))
    assert (tmp_path / "dltCoefs_profile.txt").read_text() == camera_profile_text(make_rig(seed=26, n_cams=3))
    out = tmp_path / "trial-dlt-coefficients.csv"
    assert main(["export", str(rig_path), "--format", "argus", "-o", str(out)]) == 0
    assert out.exists() and (tmp_path / "trial-clicker-profile.txt").exists()


@pytest.mark.parametrize("fmt,name,profile", [("dlt", "dltCoefs.csv", "dltCoefs_profile.txt"),
                                              ("dlt", "wanding_dltCoefs.csv", "wanding_profile.txt"),
                                              ("easywand", "wanding_dltCoefs.csv", "wanding_profile.txt"),
                                              ("easywand", "cal.csv", "cal_profile.txt"),
                                              ("easywand", "_dltCoefs.csv", "_dltCoefs_profile.txt"),
                                              ("argus", "trial-dlt-coefficients.csv", "trial-clicker-profile.txt"),
                                              ("argus", "cal.csv", "cal-clicker-profile.txt")])
def test_profile_path_beside_the_coefficients(tmp_path, fmt, name, profile):
    assert profile_path(tmp_path / name, fmt) == tmp_path / profile
    assert DEFAULT_FILENAMES[fmt] == DLT_FORMATS[fmt][0]


def test_world_origin_in_a_focal_plane_is_refused(tmp_path, capsys):
    """A rig in its reference camera's frame (t = 0: the world origin at that camera's centre)
    has no DLT with L12 = 1 for that camera: exit 2, naming the camera and the fix, nothing written."""
    rig = make_rig(seed=27, n_cams=3)
    cam0 = rig.cameras[0].pose
    rig = rig.transformed(cam0.inverse(), "camera:cam0")
    assert np.abs(rig.cameras[0].pose.t).max() < 1e-9
    rig_path = write_rig(tmp_path, rig)
    for fmt in DLT_FORMATS:
        assert main(["export", str(rig_path), "--format", fmt]) == 2
        err = capsys.readouterr().err
        assert "camera 'cam0'" in err and "focal plane" in err and "--origin" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.json"]


@pytest.mark.parametrize("fmt", ["easywand", "argus", "pose2sim", "mcsc"])
def test_fisheye_camera_is_refused(tmp_path, capsys, fmt):
    """rig.json's fisheye model (dist = k1..k4) is not what these tools undistort with (a Bouguet
    profile, Pose2Sim's pinhole): exit 2 naming the camera and model, nothing written (anipose,
    opencv and dlt: tests/pipeline/test_fisheye_files.py)."""
    d = rig_to_dict(make_rig(seed=28, n_cams=2), WAND)
    d["cameras"][1]["model"] = "fisheye"
    d["cameras"][1]["dist"] = [0.01, -0.002, 0.0, 0.0]
    rig_path = tmp_path / "rig.json"
    rig_path.write_text(json.dumps(d))
    assert main(["export", str(rig_path), "--format", fmt]) == 2
    err = capsys.readouterr().err
    assert f"{rig_path}: cameras[1] ('cam1'): model 'fisheye' cannot be written as {fmt}" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.json"]
    d["cameras"][1]["model"] = "pinhole"
    d["cameras"][1]["dist"] = [0.0] * 5
    rig_path.write_text(json.dumps(d))
    assert main(["export", str(rig_path), "--format", fmt]) == 0


def test_argus_warns_where_its_undistortion_drops_the_aspect_ratio(tmp_path, caplog):
    """Argus undistorts with fx on both axes: fx != fy with distortion -> a warning per camera;
    square pixels, or no distortion, none (the DLT itself holds the aspect ratio)."""
    rig = make_rig(seed=29, n_cams=2)
    with caplog.at_level(logging.WARNING, logger="wandcal.formats.export"):
        report = run_export(write_rig(tmp_path, rig), "argus")
    assert len(report["warnings"]) == 2 and "fx on both axes" in report["warnings"][0]
    assert "Argus undistorts" in caplog.text
    assert all(argus_aspect_px(c) > 1e-3 for c in rig.cameras)
    square = Rig(tuple(Camera(c.name, c.width, c.height, Intrinsics(c.intrinsics.fx, c.intrinsics.fx, c.intrinsics.cx,
                                                                        c.intrinsics.cy, c.intrinsics.dist), c.pose)
                       for c in rig.cameras), "origin")
    assert export_rig(square, "argus", tmp_path / "sq.csv")["warnings"] == []
    assert run_export(write_rig(tmp_path, rig), "easywand")["warnings"] == []


def test_pixel_origin_is_checked(tmp_path):
    rig = make_rig(seed=30, n_cams=2)
    with pytest.raises(ValueError, match="pixel_origin must be one of top-left, bottom-left, got 'bottom'"):
        export_rig(rig, "dlt", tmp_path / "d.csv", pixel_origin="bottom")
    with pytest.raises(ValueError, match="pixel_origin is for the dlt, easywand, argus formats, not anipose"):
        export_rig(rig, "anipose", tmp_path / "a.toml", pixel_origin="top-left")
    assert not list(tmp_path.iterdir())


def test_profile_beside_may_not_replace_the_input(tmp_path):
    rig_path = tmp_path / "x_profile.txt"
    write_json_atomic(rig_path, rig_to_dict(make_rig(seed=31, n_cams=2), WAND))
    with pytest.raises(ValueError, match="refusing to overwrite the input rig.json"):
        run_export(rig_path, "dlt", tmp_path / "x.csv")


# ------------------------------------------------------------------------ real data: easyWand's rig

def _rq(M):
    """M (3, 3) = K R with K upper triangular, positive diagonal, and R orthogonal."""
    import scipy.linalg

    K, R = scipy.linalg.rq(M)
    S = np.diag(np.sign(np.diag(K)))
    return K @ S, S @ R


@pytest.mark.skipif(not WINDTUNNEL.is_dir(), reason="../shared/realdata is not present")
def test_windtunnel_rig_from_the_authors_dlt_exports_back_to_it(tmp_path):
    """A rig made from easyWand's own result on windtunnel1 (its DLT coefficients decomposed into
    K [R | t]: world in metres -> mm, mirrored z -> -z since the authors' frame is left-handed in
    these pixels, skew dropped; distortion from their profile), exported as easywand.

    Measured: the exported DLT reprojects the authors' reconstructed wand ends like the authors'
    own coefficients to <= 1.9e-7 px (the dropped skew, <= 4e-7 of f; bound 1e-5 px) and like
    the rig to <= 1e-12 px (bound 1e-9); the profile reads back to the rig's intrinsics exactly.
    The wand score of the authors' 30 wand frames reconstructed from our two files the way DLTdv
    does (undistort with the profile, linear least squares) is 0.56478 %; with the authors' DLT
    after the same undistortion 0.56478 % (1.9e-9 relative, bound 1e-7); with the authors' DLT
    and their own profile 0.5541 % (1.9 % lower, bound 3 %): wandcal's camera has one K, so our
    profile undistorts with the DLT's focal length and principal point (1709-1739 px), theirs
    with the profile's (1682-1780 px, principal point ~2 px away). The README's 0.591 % is
    easyWand's reprojection-minimising reconstruction, not this linear one.
    """
    from wandcal.formats.easywand import TOOL, profile_intrinsics, read_camera_profile

    authors = np.loadtxt(WINDTUNNEL / "dltCoefs.csv", delimiter=",")
    authors_profile = read_camera_profile(WINDTUNNEL / "camera_profile.txt")
    n_cams = authors.shape[1]
    world_from_authors = np.diag([1000.0, 1000.0, -1000.0])  # metres -> mm, z mirrored
    to_opencv = np.array([[1.0, 0, -1], [0, 1, -1], [0, 0, 1]])  # DLTdv 8: u = X - 1, v = Y - 1
    cams = []
    for c in range(n_cams):
        P = to_opencv @ np.append(authors[:, c], 1.0).reshape(3, 4)
        P[:, :3] = P[:, :3] @ np.linalg.inv(world_from_authors)
        K, R = _rq(P[:, :3])
        t = np.linalg.solve(K, P[:, 3])
        if np.linalg.det(R) < 0:
            R, t = -R, -t
        K = K / K[2, 2]
        assert abs(K[0, 1]) < 1e-6 * K[0, 0], f"camera {c + 1}: skew {K[0, 1]:.3g} px"
        row = authors_profile.cameras[c]
        dist = profile_intrinsics(row, "top-left").dist
        cams.append(Camera(f"cam{c + 1}", row.width, row.height, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist),
                           Pose(R, t)))
    rig = Rig(tuple(cams), "origin")
    report = run_export(write_rig(tmp_path, rig), "easywand")
    ours = read_dlt_coefficients(tmp_path / "easywand_dltCoefs.csv", n_cams)
    assert ours.shape == authors.shape, "the authors' dltCoefs.csv and ours: 11 rows x one column per camera"
    profile_rows = read_profile_rows(tmp_path / "easywand_profile.txt")
    back = read_camera_profile(report["files"][1])
    for cam, row in zip(rig.cameras, back.cameras):
        intr = profile_intrinsics(row, "top-left")
        assert (intr.fx, intr.fy, intr.cx, intr.cy) == (cam.intrinsics.fx, cam.intrinsics.fy, cam.intrinsics.cx,
                                                        cam.intrinsics.cy)
        assert np.array_equal(intr.dist, cam.intrinsics.dist)

    wand = TOOL.read_wand_points(WINDTUNNEL / "wandpts.csv", n_cams=n_cams).xy  # (rows, 2, cams, 2) file pixels
    seen = np.isfinite(wand[..., 0])
    both = (seen.sum(axis=2) >= 2).all(axis=1)
    xy = wand[both]  # (30, 2, cams, 2)
    assert len(xy) == 30
    raw = np.moveaxis(xy, 2, 0).reshape(n_cams, -1, 2)
    authors_rows = [{"f": r.f_px, "cx": r.cx, "cy": r.cy, "AR": r.aspect,
                     **dict(zip(("k1", "k2", "t1", "t2", "k3"), r.dist))} for r in authors_profile.cameras]

    def undistort_all(rows):
        out = np.full(raw.shape, np.nan)
        for c in range(n_cams):
            ok = np.isfinite(raw[c, :, 0])
            out[c, ok] = undistort_with_profile(raw[c, ok], rows[c])
        return out

    ends_authors_m = dlt_reconstruct(authors, undistort_all(authors_rows))
    ends_ours_mm = dlt_reconstruct(ours, undistort_all(profile_rows))
    ends_mixed_m = dlt_reconstruct(authors, undistort_all(profile_rows))  # their DLT, our undistortion
    in_mm = ends_authors_m @ world_from_authors.T
    for c, cam in enumerate(rig.cameras):
        err_authors = np.abs(dlt_project(ours[:, c], in_mm) - dlt_project(authors[:, c], ends_authors_m)).max()
        assert err_authors < 1e-5, f"camera {c + 1}: our DLT vs the authors' {err_authors:.3g} px"
        err_rig = np.abs(dlt_project(ours[:, c], in_mm) - to_tool_pixels(undistorted_projection(in_mm, cam),
                                                                          "top-left", cam.height)).max()
        assert err_rig < PROJ_TOL_PX, f"camera {c + 1}: our DLT vs the rig {err_rig:.3g} px"
    score_authors = wand_score_pct(ends_authors_m.reshape(-1, 2, 3))
    score_ours = wand_score_pct(ends_ours_mm.reshape(-1, 2, 3))
    score_mixed = wand_score_pct(ends_mixed_m.reshape(-1, 2, 3))
    assert abs(score_ours - score_mixed) < 1e-7 * score_mixed, \
        f"wand score from our files {score_ours:.9f} %, the authors' DLT after our undistortion {score_mixed:.9f} %"
    assert 0.5 < score_authors < 0.7 and abs(score_ours - score_authors) < 0.03 * score_authors, \
        f"wand score from our files {score_ours:.4f} %, from the authors' {score_authors:.4f} %"
