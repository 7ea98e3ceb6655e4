"""``wandcal import mcsc`` and ``wandcal export --format mcsc``: MultiCamSelfCal's files.

The synthetic round trips start from a rig's exact OpenCV pixels, write a MultiCamSelfCal folder
with the test's own writer (points.dat rows x, y, 1 per camera, NaN where unseen; IdMat.dat;
Res.dat; camera_order.txt; ``.rad`` files in readradfile.m's layout), import it and compare with
the truth. The pixel convention is the one wandcal.formats.mcsc documents: OpenCV pixels
unchanged (flydra/braid), so the writer writes ``uv`` as it is. The real strawlab set
(../shared/realdata, skipped when absent) checks the counts its README gives.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import Camera, Intrinsics, Rig, Wand
from wandcal.calib.projection import in_image, project
from wandcal.cli import main
from wandcal.formats import mcsc
from wandcal.formats.atomic import write_json_atomic
from wandcal.formats.intrinsics import match_intrinsics, read_intrinsics
from wandcal.formats.json_io import read_cameras_json, read_rig_json, rig_to_dict
from wandcal.stages.imports import run_import

from .conftest import make_rig

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata" / "mcsc_strawlab_4cam"
NAMES = ("basler_a", "basler_b", "basler_c", "basler_d")


# ------------------------------------------------------------------------------------------ helpers

def _truth(seed=0, n_cams=4, n_frames=60):
    """A rig with distortion and the LED's true (distorted) OpenCV pixels, (n_cams, n_frames, 2),
    NaN outside the image or behind the camera."""
    rng = np.random.default_rng(seed)
    rig = make_rig(rng, n_cams, distortion=True)
    X = rng.uniform(-500.0, 500.0, (n_frames, 3))
    uv = []
    for cam in rig.cameras:
        p, depth = project(X, cam)
        uv.append(np.where((in_image(p, cam.width, cam.height) & (depth > 0))[:, None], p, np.nan))
    uv = np.stack(uv)
    uv[0, :4] = np.nan  # frames the first camera missed
    return rig, X, uv


def _write_matrix(path, M, fmt=repr):
    path.write_text("".join(" ".join("NaN" if np.isnan(x) else fmt(float(x)) for x in row) + "\n" for row in M))


def _write_folder(folder, rig, uv, ids=None, names=NAMES, rad_basename="cam", cfg=True):
    """A MultiCamSelfCal input folder of OpenCV pixels ``uv`` (n_cams, n_frames, 2)."""
    folder.mkdir(parents=True, exist_ok=True)
    n_cams, n_frames, _ = uv.shape
    W = np.full((3 * n_cams, n_frames), np.nan)
    seen = np.all(np.isfinite(uv), axis=-1)
    for c in range(n_cams):
        W[3 * c:3 * c + 2] = uv[c].T
        W[3 * c + 2] = np.where(seen[c], 1.0, np.nan)
    _write_matrix(folder / "points.dat", W)
    _write_matrix(folder / "IdMat.dat", seen.astype(float) if ids is None else ids, fmt=lambda x: str(int(x)))
    _write_matrix(folder / "Res.dat", [[cam.width, cam.height] for cam in rig.cameras], fmt=lambda x: str(int(x)))
    if names is not None:
        (folder / "camera_order.txt").write_text("".join(f"{n}\n" for n in names[:n_cams]))
    if rad_basename is not None:
        for k, cam in enumerate(rig.cameras, start=1):
            K, d = cam.intrinsics.K, cam.intrinsics.dist
            lines = [f"K{i + 1}{j + 1} = {float(K[i, j])!r};" for i in range(3) for j in range(3)] + [""]
            lines += [f"kc{i + 1} = {float(d[i])!r};" for i in range(4)]
            (folder / f"{rad_basename}{k}.rad").write_text("\n".join(lines) + "\n")
    if cfg:
        (folder / "multicamselfcal.cfg").write_text(f"[Files]\nBasename: {rad_basename}\nImage-Extension: jpg\n")
    return folder


def _observations(folder):
    with open(folder / "observations.csv", newline="") as f:
        return {(r["camera"], int(r["frame"]), r["marker"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}


def _write_rig(folder, rig) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "rig.json"
    write_json_atomic(path, rig_to_dict(rig, Wand.led()))
    return path


# ---------------------------------------------------------------------------------------- import

def test_pixel_convention_is_opencv():
    """The documented decision (formats/mcsc.py): flydra/braid pass OpenCV pixels through, shift 0."""
    assert mcsc.MCSC_PIXEL_SHIFT_PX == 0.0
    assert np.array_equal(mcsc.pixel_map(), np.eye(3))


def test_import_round_trip_with_masks_and_rad_files(tmp_path):
    """Observations equal the truth to 1e-9 px (repr-written numbers read back exactly: 0 px
    measured) where IdMat.dat says seen AND points.dat is finite; the views where the two
    disagree, and braid's -1 placeholders, are left out and counted; .rad -> intrinsics.json."""
    rig, _, uv = _truth()
    seen = np.all(np.isfinite(uv), axis=-1).astype(float)
    ids = seen.copy()
    ids[0, :4] = 1.0                      # IdMat says seen, points.dat NaN: 4 views
    cam1_frames = np.flatnonzero(seen[1])[:3]
    ids[1, cam1_frames] = 0.0             # points.dat finite, IdMat says unseen: 3 views
    folder = _write_folder(tmp_path / "mcsc", rig, uv, ids=ids)
    W = np.loadtxt(folder / "points.dat")
    gone = np.flatnonzero(seen[2] == 0)[:2]
    if gone.size:  # braid's placeholder for an unseen view: -1 in all three rows, IdMat 0
        W[6:9, gone] = -1.0
    _write_matrix(folder / "points.dat", W)
    result = run_import("mcsc", folder, tmp_path / "work")

    used = np.all(np.isfinite(uv), axis=-1) & (ids == 1)
    found = _observations(tmp_path / "work")
    expected = {(f"cam{c + 1}", f, "A"): uv[c, f] for c, f in zip(*np.nonzero(used))}
    assert set(found) == set(expected)
    error = max(float(np.max(np.abs(np.subtract(found[k], v)))) for k, v in expected.items())
    assert error < 1e-9, f"{error:.3g} px"
    assert result.n_views == tuple(int(n) for n in used.sum(axis=1))
    assert result.n_markers == 1 and result.n_rows == uv.shape[1]
    assert result.n_wand_frames == int(np.sum(used.sum(axis=0) >= 2))
    assert any(n.startswith("4 views seen in IdMat.dat but NaN") for n in result.notes), result.notes
    n_given = 3 + gone.size
    assert any(n.startswith(f"{n_given} views with coordinates in points.dat but unseen") for n in result.notes)

    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert cameras == {f"cam{c + 1}": {"width": 1024, "height": 768, "frame_offset": 0, "mcsc_name": NAMES[c]}
                       for c in range(4)}
    intrinsics = json.loads((tmp_path / "work" / "intrinsics.json").read_text())
    for c, cam in enumerate(rig.cameras):
        entry = intrinsics[f"cam{c + 1}"]
        assert entry["model"] == "pinhole"
        assert np.array_equal(entry["K"], cam.intrinsics.K)
        assert np.array_equal(entry["dist"], cam.intrinsics.dist)  # conftest's k3 is 0: all five held
    known = read_intrinsics(tmp_path / "work" / "intrinsics.json")  # what calibrate reads
    assert list(match_intrinsics(known, read_cameras_json(tmp_path / "work" / "cameras.json"))) == list(cameras)


def test_rad_basename_without_cfg_and_no_rad_files(tmp_path):
    """One .rad basename needs no multicamselfcal.cfg; without .rad files no intrinsics.json (and
    an earlier import's is removed)."""
    rig, _, uv = _truth(seed=1, n_cams=3)
    _write_folder(tmp_path / "a", rig, uv, rad_basename="basename", cfg=False)
    assert run_import("mcsc", tmp_path / "a", tmp_path / "work").has_intrinsics
    _write_folder(tmp_path / "b", rig, uv, rad_basename=None, names=None, cfg=False)
    result = run_import("mcsc", tmp_path / "b", tmp_path / "work")
    assert not result.has_intrinsics and not (tmp_path / "work" / "intrinsics.json").exists()
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert "mcsc_name" not in cameras["cam1"]


def test_camera_without_points_is_kept_with_a_warning(tmp_path, caplog):
    """cam1..camN stay points.dat's order (camera_order.txt and flydra refer to it): the empty
    camera is kept in cameras.json and named in a warning."""
    rig, _, uv = _truth(seed=2)
    uv[2] = np.nan
    _write_folder(tmp_path / "mcsc", rig, uv)
    assert main(["import", "mcsc", str(tmp_path / "mcsc"), "-o", str(tmp_path / "work")]) == 0
    assert "camera cam3 has no points" in caplog.text
    assert "cam3" in json.loads((tmp_path / "work" / "cameras.json").read_text())


def _corrupt_points_rows(folder):
    lines = (folder / "points.dat").read_text().splitlines()
    (folder / "points.dat").write_text("\n".join(lines[:-1]) + "\n")


def _replace_line(name, index, new):
    def corrupt(folder):
        lines = (folder / name).read_text().splitlines()
        lines[index] = new(lines[index])
        (folder / name).write_text("\n".join(lines) + "\n")
    return corrupt


def _first_seen_w(folder):  # the third row of camera 2 where it sees the LED: 2 instead of 1
    W = np.loadtxt(folder / "points.dat")
    f = int(np.flatnonzero(np.isfinite(W[3]))[0])
    W[5, f] = 2.0
    _write_matrix(folder / "points.dat", W)


def _outside(folder):
    W = np.loadtxt(folder / "points.dat")
    f = int(np.flatnonzero(np.isfinite(W[0]))[0])
    W[0, f] = 2000.0
    _write_matrix(folder / "points.dat", W)


BAD = {
    "points rows not 3 per camera": (_corrupt_points_rows, "points.dat", "not a multiple of 3"),
    "points rows 3 x other cameras": (lambda d: (d / "points.dat").write_text(
        (d / "points.dat").read_text() + "\n".join(
            (d / "points.dat").read_text().splitlines()[:3]) + "\n"), "points.dat", "expected 3 per camera"),
    "third row not 1": (_first_seen_w, "points.dat", "third row must be 1"),
    "IdMat ragged": (_replace_line("IdMat.dat", 0, lambda s: s + " 1"), "IdMat.dat", "ragged"),
    "IdMat fewer frames": (lambda d: _write_matrix(d / "IdMat.dat", np.loadtxt(d / "IdMat.dat")[:, :-1],
                                                   fmt=lambda x: str(int(x))), "IdMat.dat", "expected 4 x 60"),
    "IdMat not 0/1": (_replace_line("IdMat.dat", 1, lambda s: "2" + s[1:]), "IdMat.dat", "must be 0 or 1"),
    "camera_order other count": (lambda d: (d / "camera_order.txt").write_text("a\nb\nc\n"), "camera_order.txt",
                                 "Res.dat has 4 cameras"),
    "camera_order name twice": (lambda d: (d / "camera_order.txt").write_text("a\nb\na\nc\n"), "camera_order.txt",
                                "twice"),
    "non-numeric token": (_replace_line("points.dat", 4, lambda s: "abc " + s.split(" ", 1)[1]), "points.dat",
                          "line 5, value 1: not a number: 'abc'"),
    "ragged points": (_replace_line("points.dat", 2, lambda s: s.rsplit(" ", 1)[0]), "points.dat", "ragged"),
    "empty Res.dat": (lambda d: (d / "Res.dat").write_text("\n"), "Res.dat", "empty"),
    "Res.dat 3 values": (lambda d: (d / "Res.dat").write_text("1024 768 3\n" * 4), "Res.dat", "expected 2"),
    "Res.dat not whole": (_replace_line("Res.dat", 0, lambda s: "1024.5 768"), "Res.dat", "whole number"),
    "missing points.dat": (lambda d: (d / "points.dat").unlink(), "points.dat", "file not found"),
    "empty IdMat.dat": (lambda d: (d / "IdMat.dat").write_text(""), "IdMat.dat", "empty"),
    "point outside the image": (_outside, "points.dat", "outside its 1024x768 image"),
    "rad skew": (_replace_line("cam1.rad", 1, lambda s: "K12 = 3.0;"), "cam1.rad", "no skew"),
    "rad missing kc4": (_replace_line("cam2.rad", 13, lambda s: ""), "cam2.rad", "missing kc4"),
    "rad garbage": (_replace_line("cam2.rad", 0, lambda s: "K11 := 3"), "cam2.rad", "line 1"),
    "rad number 5 of 4": (lambda d: (d / "cam5.rad").write_text((d / "cam1.rad").read_text()), "cam5.rad",
                          "not among points.dat's 4 cameras"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exits_2_naming_the_file(tmp_path, capsys, case):
    corrupt, filename, fragment = BAD[case]
    rig, _, uv = _truth()
    folder = _write_folder(tmp_path / "mcsc", rig, uv)
    corrupt(folder)
    assert main(["import", "mcsc", str(folder), "-o", str(tmp_path / "work")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert filename in err and fragment in err, err
    assert not (tmp_path / "work").exists()  # nothing written


def test_bad_folder_and_options(tmp_path, capsys):
    assert main(["import", "mcsc", str(tmp_path / "nowhere"), "-o", str(tmp_path / "work")]) == 2
    assert "nowhere: folder not found" in capsys.readouterr().err
    rig, _, uv = _truth()
    folder = _write_folder(tmp_path / "mcsc", rig, uv)
    assert main(["import", "mcsc", str(folder / "points.dat"), "-o", str(tmp_path / "work")]) == 2
    assert "points.dat: not a folder" in capsys.readouterr().err
    assert main(["import", "mcsc", str(folder), "-o", str(tmp_path / "work"), "--image-size", "1024,768"]) == 2
    assert "--image-size is not taken by the mcsc import" in capsys.readouterr().err
    assert not (tmp_path / "work").exists()


# ---------------------------------------------------------------------------------------- export

def _loose_rig(seed=3):
    """conftest's rig (k3 = 0) with camera 2 given a k3 (the .rad file cannot hold it)."""
    rig = make_rig(np.random.default_rng(seed), 4, distortion=True)
    cams = list(rig.cameras)
    c = cams[1]
    cams[1] = Camera(c.name, c.width, c.height, Intrinsics(c.intrinsics.fx, c.intrinsics.fy, c.intrinsics.cx,
                     c.intrinsics.cy, np.r_[c.intrinsics.dist[:4], 0.02]), c.pose)
    return Rig(tuple(cams), rig.world_frame)


def test_export_round_trip(tmp_path, caplog):
    """P from camera<k>.Pmat.cal is K [R | t] to 1e-9 relative (repr numbers: 0 measured);
    points projected through it land on the rig's undistorted projections to 1e-9 px (float
    rounding of P X, ~1e-12 px measured); the .rad files read back as K and k1, k2, p1, p2; the
    k3 the .rad cannot hold is warned about."""
    rig = _loose_rig()
    rig_path = _write_rig(tmp_path / "out", rig)
    assert main(["export", str(rig_path), "--format", "mcsc"]) == 0
    folder = tmp_path / "out" / "mcsc"
    assert f"camera {rig.cameras[1].name!r}: MultiCamSelfCal's .rad holds k1, k2, p1, p2 only, dropped k3 = 0.02" \
        in caplog.text
    X = np.random.default_rng(5).uniform(-500.0, 500.0, (50, 3))
    for k, cam in enumerate(rig.cameras, start=1):
        P = np.loadtxt(folder / f"camera{k}.Pmat.cal")
        KRt = cam.intrinsics.K @ cam.pose.P
        assert P.shape == (3, 4)
        assert np.max(np.abs(P - KRt)) <= 1e-9 * np.max(np.abs(KRt))
        h = np.c_[X, np.ones(len(X))] @ P.T
        undistorted = Camera(cam.name, cam.width, cam.height, Intrinsics(cam.intrinsics.fx, cam.intrinsics.fy,
                             cam.intrinsics.cx, cam.intrinsics.cy), cam.pose)
        uv, _ = project(X, undistorted)
        assert np.max(np.abs(h[:, :2] / h[:, 2:] - uv)) < 1e-9
        intr, warnings = mcsc.read_rad_file(folder / f"basename{k}.rad")
        assert warnings == [] and np.array_equal(intr.K, cam.intrinsics.K)
        assert np.array_equal(intr.dist, np.r_[cam.intrinsics.dist[:4], 0.0])
    assert (folder / "Res.dat").read_text() == "".join(f"{c.width} {c.height}\n" for c in rig.cameras)
    assert (folder / "camera_order.txt").read_text().split() == rig.names


def test_rad_file_follows_readradfile_fixed_columns(tmp_path):
    """MCSC's readradfile.m reads each value from the 7th character on, nine K lines row by row,
    one line skipped, four kc lines: the export keeps that layout."""
    rig = _loose_rig()
    mcsc.export_mcsc(rig, tmp_path / "mcsc")
    cam = rig.cameras[0]
    lines = (tmp_path / "mcsc" / "basename1.rad").read_text().splitlines()
    K = np.array([float(lines[i][6:].rstrip(";")) for i in range(9)]).reshape(3, 3)
    kc = [float(lines[10 + i][6:].rstrip(";")) for i in range(4)]
    assert np.array_equal(K, cam.intrinsics.K) and lines[9] == ""
    assert np.array_equal(kc, cam.intrinsics.dist[:4])


def test_export_removes_an_earlier_bigger_rigs_files(tmp_path):
    rig = _loose_rig()
    mcsc.export_mcsc(rig, tmp_path / "mcsc")
    small = Rig(rig.cameras[:3], rig.world_frame)
    report = mcsc.export_mcsc(small, tmp_path / "mcsc")
    assert not (tmp_path / "mcsc" / "camera4.Pmat.cal").exists()
    assert not (tmp_path / "mcsc" / "basename4.rad").exists()
    assert sum("removed" in w for w in report["warnings"]) == 2
    assert len((tmp_path / "mcsc" / "camera_order.txt").read_text().split()) == 3


def test_export_refuses_bad_targets_and_names(tmp_path, capsys):
    rig = _loose_rig()
    rig_path = _write_rig(tmp_path / "out", rig)
    (tmp_path / "afile").write_text("x")
    assert main(["export", str(rig_path), "--format", "mcsc", "-o", str(tmp_path / "afile")]) == 2
    assert "afile: is a file" in capsys.readouterr().err
    c = rig.cameras[0]
    spaced = Rig((Camera(" lead", c.width, c.height, c.intrinsics, c.pose),) + rig.cameras[1:], rig.world_frame)
    with pytest.raises(ValueError, match="camera_order.txt holds one name a line"):
        mcsc.export_mcsc(spaced, tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_export_then_import_keeps_the_rigs_intrinsics(tmp_path):
    """The exported folder plus a points.dat is an importable MCSC folder: intrinsics.json holds
    the rig's K and k1, k2, p1, p2 exactly, cameras.json its sizes and names."""
    rig, _, uv = _truth(seed=4)
    mcsc.export_mcsc(rig, tmp_path / "mcsc")
    _write_folder(tmp_path / "pts", rig, uv, names=None, rad_basename=None, cfg=False)
    for name in ("points.dat", "IdMat.dat"):
        (tmp_path / "mcsc" / name).write_text((tmp_path / "pts" / name).read_text())
    run_import("mcsc", tmp_path / "mcsc", tmp_path / "work")
    intrinsics = json.loads((tmp_path / "work" / "intrinsics.json").read_text())
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    for k, cam in enumerate(rig.cameras, start=1):
        assert np.array_equal(intrinsics[f"cam{k}"]["K"], cam.intrinsics.K)
        assert cameras[f"cam{k}"]["mcsc_name"] == cam.name


def test_export_writes_back_the_imported_camera_ids(tmp_path):
    """camera_order.txt gets the names the MCSC import kept (cameras.json's mcsc_name, found
    through report.json's inputs beside rig.json), else the rig's own names."""
    rig, _, uv = _truth(seed=6)
    _write_folder(tmp_path / "mcsc", rig, uv)
    run_import("mcsc", tmp_path / "mcsc", tmp_path / "work")
    renamed = Rig(tuple(Camera(f"cam{k}", c.width, c.height, c.intrinsics, c.pose)
                        for k, c in enumerate(rig.cameras, start=1)), "origin")
    rig_path = _write_rig(tmp_path / "out", renamed)
    report = mcsc.export_mcsc(renamed, tmp_path / "a", source=rig_path)
    assert report["camera_order_source"] == "rig"  # no report.json yet
    (tmp_path / "out" / "report.json").write_text(json.dumps(
        {"inputs": {"cameras": str(tmp_path / "work" / "cameras.json")}}))
    report = mcsc.export_mcsc(renamed, tmp_path / "b", source=rig_path)
    assert report["camera_order_source"] == "mcsc import"
    assert (tmp_path / "b" / "camera_order.txt").read_text().split() == list(NAMES)
    report = mcsc.export_mcsc(renamed, tmp_path / "c", names=["w", "x", "y", "z"])
    assert (tmp_path / "c" / "camera_order.txt").read_text().split() == ["w", "x", "y", "z"]


def test_led_rig_json_exports(tmp_path):
    """A LED rig.json (no wand key) reads and exports."""
    rig = _loose_rig()
    rig_path = _write_rig(tmp_path / "out", rig)
    assert "wand" not in json.loads(rig_path.read_text())
    assert read_rig_json(rig_path)[1].is_led
    assert main(["export", str(rig_path), "--format", "mcsc", "-o", str(tmp_path / "flydra")]) == 0
    assert (tmp_path / "flydra" / "camera4.Pmat.cal").is_file()


# -------------------------------------------------------------------------------------- real data

@pytest.mark.skipif(not (REAL / "points.dat").exists(), reason="../shared/realdata is not present")
def test_real_strawlab_set(tmp_path, capsys):
    """MultiCamSelfCal's own 4-camera test data: its README's counts (943 / 1122 / 1049 / 800 views,
    539 frames in all four, 1125 frames) from IdMat.dat and finite points.dat, which agree."""
    assert main(["import", "mcsc", str(REAL), "-o", str(tmp_path / "work")]) == 0
    out = capsys.readouterr().out
    assert "views per camera: cam1 943, cam2 1122, cam3 1049, cam4 800" in out
    assert "539 frames with the LED in all 4 cameras" in out
    assert "IdMat.dat and points.dat agree on every view" in out
    assert "led: 1125 frames" in out and "--object led" in out
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert [(c["width"], c["height"]) for c in cameras.values()] == [(752, 480)] * 4
    assert cameras["cam1"]["mcsc_name"] == "sericomyia-mobile.local_0"
    rows = list(csv.DictReader(open(tmp_path / "work" / "observations.csv", newline="")))
    assert len(rows) == 943 + 1122 + 1049 + 800 and {r["marker"] for r in rows} == {"A"}


@pytest.mark.skipif(not (REAL / "points.dat").exists(), reason="../shared/realdata is not present")
def test_real_strawlab_set_calibrates_below_multicamselfcals_error(tmp_path, capsys):
    """Issue 20's comparison: MultiCamSelfCal reports, after its bundle adjustment, a mean 2-D
    reprojection error of 0.62 px (std 0.61) over its inliers (362-523 per camera, from every
    second frame: its cfg's Use-Nth-Frame 2). wandcal keeps 3883 of the 3914 views (31 rejected
    over its 5-sigma threshold) and reprojects them with a mean 0.41 px (report.json: 0.406, RMS
    0.575, points triangulated linearly; 0.398 re-triangulated by least squares). Model chosen by
    held-out error."""
    work, out = tmp_path / "work", tmp_path / "out"
    assert main(["import", "mcsc", str(REAL), "-o", str(work)]) == 0
    assert main(["calibrate", str(work), "-o", str(out), "--object", "led"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["object"] == "led" and report["scale"]["source"] == "none"
    assert report["reproj_mean_px"] < 0.62 and 0.25 < report["reproj_mean_px"]  # measured 0.406
    n_views = sum(c["n_frames"] for c in report["cameras"].values())
    assert n_views >= 3800  # of 3914; MultiCamSelfCal kept 362-523 a camera
    assert all(c["n_frames"] >= 523 for c in report["cameras"].values())
