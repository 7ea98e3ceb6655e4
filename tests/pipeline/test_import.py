"""``wandcal import easywand|dltdv|argus``: DLTdv-layout point files and camera profiles to a work folder.

Synthetic round trips start from a rig's exact OpenCV pixels, write them the way each tool
stores them (the test's own formulas: DLTdv 8 ``X = u + 1, Y = v + 1``; DLTdv 7 / Argus
``X = u + 1, Y = H - v``), import, and compare with the truth. The real easyWand project
(../shared/realdata, skipped when absent) checks the convention against the authors' own DLT
coefficients.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import Intrinsics
from wandcal.calib.projection import normalize_pixels, undistort_normalized
from wandcal.cli import build_parser, main
from wandcal.formats.dltdv import from_opencv_pixels, read_point_table, to_opencv_pixels
from wandcal.formats.easywand import read_camera_profile
from wandcal.stages.imports import IMPORT_KINDS, ImportConfig, run_import

from .conftest import make_rig, observe, wand_points

REALDATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "realdata"
WINDTUNNEL = REALDATA / "easywand_windtunnel1"
PEPPYHARE = REALDATA / "easywand_peppyhare"


# ------------------------------------------------------------------------------------------ helpers

def _truth(seed=0, n_cams=3, n_rows=40, n_points=2):
    """A rig and the true OpenCV pixels (n_cams, n_rows, n_points, 2) of a wand's markers."""
    rng = np.random.default_rng(seed)
    rig = make_rig(rng, n_cams)
    markers = wand_points(rng, n_rows)
    uv = observe(rig, markers, np.arange(n_rows)).uv  # (n_cams, n_rows, 3, 2), NaN outside the image
    uv = uv[:, :, [0, 2]] if n_points == 2 else uv.copy()
    uv[0, :3] = np.nan  # rows the first camera did not digitise
    return rig, uv


def _file_pixels(uv, origin, height):
    """How a tool stores OpenCV pixels: MATLAB's 1-based pixels, y down (top-left) or up (bottom-left)."""
    x = uv[..., 0] + 1.0
    y = uv[..., 1] + 1.0 if origin == "top-left" else height - uv[..., 1]
    return np.stack([x, y], axis=-1)


def _write_dltdv(path, xy, header=True, names=None):
    """Write (n_cams, n_rows, n_points, 2) file pixels in DLTdv's point-major column layout."""
    n_cams, n_rows, n_points, _ = xy.shape
    names = names or [f"pt{p + 1}_" for p in range(n_points)]
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        if header:
            writer.writerow([f"{names[p]}cam{c + 1}_{a}" for p in range(n_points) for c in range(n_cams)
                             for a in "XY"])
        for r in range(n_rows):
            writer.writerow(["NaN" if np.isnan(x) else repr(float(x)) for p in range(n_points)
                             for c in range(n_cams) for x in xy[c, r, p]])
    return path


def _observations(folder):
    with open(folder / "observations.csv", newline="") as f:
        return {(r["camera"], int(r["frame"]), r["marker"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}


def _points(path):
    with open(path, newline="") as f:
        return {(r["camera"], int(r["point"])): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}


def _max_error(found: dict, truth: np.ndarray, markers) -> float:
    """Largest |found - truth| (px) over every finite truth entry; asserts nothing else was written."""
    expected = {(f"cam{c + 1}", r, m): truth[c, r, p] for c in range(truth.shape[0]) for r in range(truth.shape[1])
                for p, m in enumerate(markers) if np.all(np.isfinite(truth[c, r, p]))}
    assert set(found) == set(expected)
    return max(float(np.max(np.abs(np.subtract(found[k], expected[k])))) for k in expected)


def _profile_text(rows):
    return "\n".join(" ".join(repr(float(x)) if isinstance(x, float) else str(x) for x in row) for row in rows) + "\n"


# ---------------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("kind", [k for k in IMPORT_KINDS if k != "mcsc"])  # mcsc's folder: test_mcsc.py
@pytest.mark.parametrize("origin", ["top-left", "bottom-left"])
@pytest.mark.parametrize("header", [True, False])
def test_wand_points_round_trip_to_opencv_pixels(tmp_path, kind, origin, header):
    """Every convention reproduces the true OpenCV pixels to 1e-9 px (float rounding of X = u + 1:
    ~1e-13 px measured); pt1 -> A, pt2 -> C, frame = the row's 0-based index, NaN skipped."""
    rig, uv = _truth()
    H = rig.cameras[0].height
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, origin, H), header=header)
    result = run_import(kind, wand, tmp_path / "work", ImportConfig(image_size=(rig.cameras[0].width, H),
                                                                      pixel_origin=origin))
    error = _max_error(_observations(tmp_path / "work"), uv, "AC")
    assert error < 1e-9, f"{error:.3g} px"
    assert result.pixel_origin == origin and result.n_markers == 2 and result.n_rows == 40
    assert result.camera_names == ("cam1", "cam2", "cam3")
    seen = np.all(np.isfinite(uv), axis=(2, 3)).sum(axis=0) >= 2
    assert result.n_wand_frames == int(seen.sum())
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert cameras == {f"cam{c}": {"width": 1024, "height": 768, "frame_offset": 0} for c in (1, 2, 3)}


def test_default_pixel_origins():
    """top-left (DLTdv 8) for easywand and dltdv, bottom-left for argus (its lower-left origin)."""
    from wandcal.stages.imports import TOOLS

    assert {k: t.default_pixel_origin for k, t in TOOLS.items()} == {
        "easywand": "top-left", "dltdv": "top-left", "argus": "bottom-left"}
    choices = next(a for a in build_parser()._subparsers._group_actions[0].choices["import"]._actions
                   if a.dest == "kind").choices
    assert tuple(choices) == IMPORT_KINDS


def test_three_point_file_gives_markers_a_b_c(tmp_path):
    rig, uv = _truth(seed=1, n_points=3)
    wand = _write_dltdv(tmp_path / "xypts.csv", _file_pixels(uv, "top-left", 768))
    result = run_import("dltdv", wand, tmp_path / "work", ImportConfig(image_size=(1024, 768)))
    assert result.n_markers == 3
    assert _max_error(_observations(tmp_path / "work"), uv, "ABC") < 1e-9


def test_pixel_conversion_is_inverted_exactly():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-0.5, 700.0, (50, 2))
    for origin in ("top-left", "bottom-left"):
        back = to_opencv_pixels(from_opencv_pixels(uv, origin, 768.0), origin, 768.0)
        assert np.max(np.abs(back - uv)) < 1e-12
    # the centre of the top-left pixel: (1, 1) in DLTdv 8, (1, H) in DLTdv 7; of the bottom-left one (1, 1) there
    assert to_opencv_pixels([1.0, 1.0], "top-left").tolist() == [0.0, 0.0]
    assert to_opencv_pixels([1.0, 768.0], "bottom-left", 768).tolist() == [0.0, 0.0]
    assert to_opencv_pixels([1.0, 1.0], "bottom-left", 768).tolist() == [0.0, 767.0]


def test_background_and_axis_points(tmp_path):
    """Background (easyWand header cam1_X,...) and axis points (Argus: two tracks per row) -> points.csv
    and axis.csv, point = row index (row * tracks + track), one row per camera that sees it, to 1e-9 px."""
    rig, uv = _truth(seed=2)
    rng = np.random.default_rng(5)
    static = observe(rig, rng.uniform(-400, 400, (25, 3, 3)), np.arange(25)).uv[:, :, 0].copy()  # (n_cams, 25, 2)
    static[1, 4] = np.nan
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "bottom-left", 768))
    bkgd = _write_dltdv(tmp_path / "bkgdpts.csv", _file_pixels(static[:, :, None], "bottom-left", 768), names=[""])
    axis_uv = static[:, :6].reshape(3, 3, 2, 2)  # 3 rows of 2 tracks: points 0..5 in row-major order
    axis = _write_dltdv(tmp_path / "axis-xypts.csv", _file_pixels(axis_uv, "bottom-left", 768),
                        names=["origin_", "Track 2_"])
    result = run_import("argus", wand, tmp_path / "work", ImportConfig(background=bkgd, axis=axis,
                                                                       image_size=(1024, 768)))
    assert result.pixel_origin == "bottom-left"
    for path, truth in ((tmp_path / "work" / "points.csv", static), (tmp_path / "work" / "axis.csv", static[:, :6])):
        found = _points(path)
        expected = {(f"cam{c + 1}", p): truth[c, p] for c in range(3) for p in range(truth.shape[1])
                    if np.all(np.isfinite(truth[c, p]))}
        assert set(found) == set(expected)
        assert max(np.max(np.abs(np.subtract(found[k], expected[k]))) for k in expected) < 1e-9
    assert result.n_background_points == int(np.any(np.isfinite(static[..., 0]), axis=0).sum())
    assert (tmp_path / "work" / "points.csv").read_text().splitlines()[0] == "camera,point,u,v"


@pytest.mark.parametrize("origin", ["top-left", "bottom-left"])
def test_profile_intrinsics_exact(tmp_path, origin):
    """K, dist and the principal point converted exactly (1e-12), fy = f * AR; and the imported
    intrinsics undistort every pixel as the tool's own model does in the file's convention
    (normalised y changes sign with a bottom-left origin, so t1 does: p1 = -t1)."""
    W, H = 1024, 768
    truth = [Intrinsics(1100.0, 1100.0 * 1.02, 515.25, 380.5, np.array([-0.12, 0.05, 3e-3, -2e-3, 0.01])),
             Intrinsics(950.0, 950.0 * 0.98, 500.0, 390.75, np.zeros(5))]
    rows = []
    for k, t in enumerate(truth):
        cx, cy = t.cx + 1.0, (t.cy + 1.0 if origin == "top-left" else H - t.cy)
        k1, k2, p1, p2, k3 = t.dist
        t1 = p1 if origin == "top-left" else -p1
        row = [k + 1, t.fx, W, H, cx, cy, t.fy / t.fx]
        rows.append(row + [k1, k2, t1, p2, k3] if k == 0 else row)  # the second row without distortion
    (tmp_path / "prof.txt").write_text(_profile_text(rows))
    rng = np.random.default_rng(4)
    uv = rng.uniform(0, 700, (2, 30, 2, 2))
    wand = _write_dltdv(tmp_path / "wand.csv", _file_pixels(uv, origin, H), header=False)
    run_import("easywand", wand, tmp_path / "work", ImportConfig(profile=tmp_path / "prof.txt", pixel_origin=origin))
    intr = json.loads((tmp_path / "work" / "intrinsics.json").read_text())
    assert list(intr) == ["cam1", "cam2"]
    for (name, entry), t, row in zip(intr.items(), truth, rows):
        assert entry["model"] == "pinhole"
        np.testing.assert_allclose(entry["K"], t.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(entry["dist"], t.dist, rtol=0, atol=1e-15)
        # the file's own model: normalise with (f, f*AR, cx, cy) of the profile, undistort with (k1 k2 t1 t2 k3)
        xy_file = _file_pixels(uv[0, :, 0], origin, H)
        dist_file = np.array(row[7:12] if len(row) == 12 else np.zeros(5), float)
        norm_file = undistort_normalized(np.stack([(xy_file[:, 0] - row[4]) / row[1],
                                                   (xy_file[:, 1] - row[5]) / (row[1] * row[6])], -1), dist_file)
        imported = Intrinsics.from_K(np.array(entry["K"]), np.array(entry["dist"]))
        norm = normalize_pixels(uv[0, :, 0], imported)
        sign = 1.0 if origin == "top-left" else -1.0
        np.testing.assert_allclose(norm, norm_file * [1.0, sign], rtol=0, atol=1e-12)
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert cameras == {"cam1": {"width": W, "height": H, "frame_offset": 0},
                       "cam2": {"width": W, "height": H, "frame_offset": 0}}


def test_profile_reader_accepts_comments_commas_and_order(tmp_path):
    (tmp_path / "p.txt").write_text("# cam f w h cx cy AR\n2, 900, 640, 480, 320, 240, 1\n\n"
                                    "1 800 640 480 319.5 239.5 1\n")
    profile = read_camera_profile(tmp_path / "p.txt")
    assert [c.number for c in profile.cameras] == [1, 2] and profile.cameras[0].f_px == 800.0
    assert profile.cameras[1].dist == (0.0,) * 5 and profile.cameras[1].line == 2


def test_argus_track_headers_and_empty_cells(tmp_path):
    (tmp_path / "w.csv").write_text("Track 1_cam_1_x,Track 1_cam_1_y,Track 1_cam_2_x,Track 1_cam_2_y,"
                                    "Track 2_cam_1_x,Track 2_cam_1_y,Track 2_cam_2_x,Track 2_cam_2_y\n"
                                    "10,20,30,40,50,60,70,80\n,,1,2,NaN,nan,3,4\n")
    table = read_point_table(tmp_path / "w.csv", n_points=(2, 3))
    assert table.point_names == ("Track 1", "Track 2") and table.n_cams == 2 and table.has_header
    assert np.isnan(table.xy[1, 0, 0]).all() and table.xy[1, 1, 1].tolist() == [3.0, 4.0]
    assert table.lines.tolist() == [2, 3]


def test_summary_and_next_command(tmp_path, capsys):
    rig, uv = _truth()
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "top-left", 768))
    assert main(["import", "easywand", str(wand), "-o", str(tmp_path / "work"), "--image-size", "1024,768"]) == 0
    out = capsys.readouterr().out
    assert "3 cameras" in out and "frames with both ends in 2+ cameras" in out
    assert f"wandcal calibrate {tmp_path / 'work'} -o OUT --wand L" in out


def test_stale_work_files_of_an_earlier_import_are_removed(tmp_path, caplog):
    rig, uv = _truth()
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "top-left", 768))
    bkgd = _write_dltdv(tmp_path / "bkgd.csv", _file_pixels(uv[:, :, :1], "top-left", 768), names=[""])
    work = tmp_path / "work"
    run_import("dltdv", wand, work, ImportConfig(background=bkgd, image_size=(1024, 768)))
    assert (work / "points.csv").is_file()
    result = run_import("dltdv", wand, work, ImportConfig(image_size=(1024, 768)))
    assert not (work / "points.csv").exists()
    assert any("points.csv: removed" in w for w in result.warnings)


# ---------------------------------------------------------------------------------- bad input

def _good_files(tmp_path):
    """A valid 3-camera wand file, background file and profile (top-left)."""
    rig, uv = _truth()
    _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "top-left", 768))
    _write_dltdv(tmp_path / "bkgd.csv", _file_pixels(uv[:, :, :1], "top-left", 768), names=[""])
    (tmp_path / "prof.txt").write_text(_profile_text([[c + 1, 1000.0, 1024, 768, 512.5, 384.5, 1.0]
                                                      for c in range(3)]))


def _replace_line(path, line_no, text):
    lines = path.read_text().splitlines()
    lines[line_no - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _replace_cell(path, line_no, column, text):
    lines = path.read_text().splitlines()
    cells = lines[line_no - 1].split(",")
    cells[column - 1] = text
    lines[line_no - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def _add_columns(path, n):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(line + ",5" * n if line else line for line in lines) + "\n")


def _drop_columns(path, keep):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(",".join(line.split(",")[:keep]) for line in lines) + "\n")


# name: (how to break the good files, extra CLI arguments, what the message must contain)
BAD_INPUT = {
    "wand-columns": (lambda d: _drop_columns(d / "wandpts.csv", 10), ["--image-size", "1024,768"],
                     ["wandpts.csv", "10 columns"]),
    "wand-columns-vs-profile": (lambda d: (_replace_line(d / "wandpts.csv", 1, ""),
                                           _add_columns(d / "wandpts.csv", 4)), ["--profile", "{d}/prof.txt"],
                                ["wandpts.csv", "16 columns", "12 (2 points x 2 x 3 cameras) or 18", "prof.txt"]),
    "header-not-dltdv": (lambda d: _replace_cell(d / "wandpts.csv", 1, 1, "frame"), ["--image-size", "1024,768"],
                         ["wandpts.csv", "line 1, column 1", "'frame'", "not a DLTdv column name"]),
    "header-order": (lambda d: _replace_cell(d / "wandpts.csv", 1, 3, "pt1_cam3_X"), ["--image-size", "1024,768"],
                     ["wandpts.csv", "column 3", "expected pt1_cam2_X"]),
    "non-numeric": (lambda d: _replace_cell(d / "wandpts.csv", 6, 2, "12.5px"), ["--image-size", "1024,768"],
                    ["wandpts.csv", "line 6, column 2 (pt1_cam1_Y)", "not a number", "'12.5px'"]),
    "infinite": (lambda d: _replace_cell(d / "wandpts.csv", 7, 5, "Inf"), ["--image-size", "1024,768"],
                 ["wandpts.csv", "line 7, column 5", "not a number"]),
    "short-row": (lambda d: _drop_columns(d / "wandpts.csv", 12) or _replace_line(
        d / "wandpts.csv", 9, "1,2,3"), ["--image-size", "1024,768"], ["wandpts.csv", "line 9", "expected 12 fields"]),
    "background-cameras": (lambda d: _drop_columns(d / "bkgd.csv", 4), ["--image-size", "1024,768", "--background",
                                                                         "{d}/bkgd.csv"],
                           ["bkgd.csv", "2 camera(s)", "has 3"]),
    "background-headerless-cameras": (lambda d: (_replace_line(d / "bkgd.csv", 1, ""),
                                                 _drop_columns(d / "bkgd.csv", 4)),
                                      ["--image-size", "1024,768", "--background", "{d}/bkgd.csv"],
                                      ["bkgd.csv", "4 columns", "not a multiple of 2 x 3 cameras"]),
    "profile-cameras": (lambda d: _replace_line(d / "prof.txt", 3, ""), ["--profile", "{d}/prof.txt"],
                        ["wandpts.csv", "3 camera(s)", "prof.txt", "has 2"]),
    "profile-size": (lambda d: (d / "prof.txt").write_text(_profile_text([[c + 1, 1000.0, 640, 480, 320.5, 240.5, 1.0]
                                                                          for c in range(3)])),
                     ["--profile", "{d}/prof.txt"], ["wandpts.csv", "outside its 640x480 image", "prof.txt"]),
    "profile-values": (lambda d: _replace_line(d / "prof.txt", 2, "2 1000 1024 768 512.5 384.5 1 0 0"),
                       ["--profile", "{d}/prof.txt"], ["prof.txt", "line 2", "got 9"]),
    "profile-omnidirectional": (lambda d: _replace_line(d / "prof.txt", 2, " ".join(["1"] * 14)),
                                ["--profile", "{d}/prof.txt"], ["prof.txt", "line 2", "omnidirectional"]),
    "profile-not-a-number": (lambda d: _replace_line(d / "prof.txt", 1, "1 f 1024 768 512.5 384.5 1"),
                             ["--profile", "{d}/prof.txt"], ["prof.txt", "line 1", "(f)", "'f'"]),
    "profile-numbers": (lambda d: _replace_line(d / "prof.txt", 3, "5 1000 1024 768 512.5 384.5 1"),
                        ["--profile", "{d}/prof.txt"], ["prof.txt", "camera numbers must be 1..3"]),
    "profile-vs-image-size": (lambda d: None, ["--profile", "{d}/prof.txt", "--image-size", "1024,700"],
                              ["--image-size", "prof.txt"]),
    "bottom-left-no-height": (lambda d: None, ["--pixel-origin", "bottom-left"], ["--pixel-origin bottom-left",
                                                                                  "height"]),
    "argus-no-height": (lambda d: None, [], ["--pixel-origin bottom-left", "height"]),
    "no-size": (lambda d: None, ["--pixel-origin", "top-left"], ["cameras.json", "--profile", "--image-size"]),
    "image-size-format": (lambda d: None, ["--image-size", "1024x768"], ["--image-size", "'1024x768'"]),
    "wrong-origin": (lambda d: None, ["--pixel-origin", "bottom-left", "--image-size", "1024,700"],
                     ["wandpts.csv", "outside", "--pixel-origin"]),
    "missing-file": (lambda d: (d / "wandpts.csv").unlink(), ["--image-size", "1024,768"],
                     ["wandpts.csv", "not found"]),
    "sparse-tsv": (lambda d: (d / "wandpts.csv").rename(d / "wandpts.tsv"), ["--image-size", "1024,768"],
                   ["wandpts.tsv", "sparse"]),
    "empty": (lambda d: (d / "wandpts.csv").write_text("\n"), ["--image-size", "1024,768"], ["wandpts.csv", "empty"]),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_exits_2_naming_the_file_and_writes_nothing(tmp_path, capsys, case):
    breaker, extra, expected = BAD_INPUT[case]
    _good_files(tmp_path)
    breaker(tmp_path)
    wand = tmp_path / ("wandpts.tsv" if case == "sparse-tsv" else "wandpts.csv")
    kind = "argus" if case == "argus-no-height" else "easywand"
    work = tmp_path / "work"
    code = main(["import", kind, str(wand), "-o", str(work)] + [a.format(d=tmp_path) for a in extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("wandcal: error: "), err
    for part in expected:
        assert part in err, f"{part!r} not in {err!r}"
    assert not work.exists()


def test_header_with_four_points_is_refused(tmp_path, capsys):
    header = ",".join(f"pt{p}_cam{c}_{a}" for p in (1, 2, 3, 4) for c in (1, 2) for a in "XY")
    (tmp_path / "w.csv").write_text(header + "\n" + ",".join(["5"] * 16) + "\n")
    assert main(["import", "dltdv", str(tmp_path / "w.csv"), "-o", str(tmp_path / "work"), "--image-size",
                 "100,100"]) == 2
    err = capsys.readouterr().err
    assert "4 point(s) x 2 camera(s)" in err and "w.csv" in err


def test_failed_import_leaves_an_earlier_work_folder_unchanged(tmp_path, capsys):
    _good_files(tmp_path)
    work = tmp_path / "work"
    args = ["import", "easywand", str(tmp_path / "wandpts.csv"), "-o", str(work), "--background",
            str(tmp_path / "bkgd.csv"), "--profile", str(tmp_path / "prof.txt")]
    assert main(args) == 0
    before = {p.name: p.read_bytes() for p in work.iterdir()}
    _replace_cell(tmp_path / "bkgd.csv", 4, 3, "oops")
    assert main(args) == 2
    assert "bkgd.csv: line 4, column 3 (cam2_X)" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in work.iterdir()} == before


# ---------------------------------------------------------------------------------- real data

def _dlt_project(L, P):
    den = L[8] * P[..., 0] + L[9] * P[..., 1] + L[10] * P[..., 2] + 1.0
    return np.stack([(L[0] * P[..., 0] + L[1] * P[..., 1] + L[2] * P[..., 2] + L[3]) / den,
                     (L[4] * P[..., 0] + L[5] * P[..., 1] + L[6] * P[..., 2] + L[7]) / den], axis=-1)


def _dlt_triangulate(coefs, obs):
    """The point minimising the DLT reprojection error over ``obs`` [(camera index, (X, Y))]."""
    from scipy.optimize import least_squares

    A, b = [], []
    for c, (x, y) in obs:
        L = coefs[:, c]
        A += [[L[0] - x * L[8], L[1] - x * L[9], L[2] - x * L[10]],
              [L[4] - y * L[8], L[5] - y * L[9], L[6] - y * L[10]]]
        b += [x - L[3], y - L[7]]
    start = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]
    fit = least_squares(lambda P: np.concatenate([_dlt_project(coefs[:, c], P) - xy for c, xy in obs]), start)
    return fit.x


def _dlt_residuals(work, shift_px=1.0):
    """Undistort the imported pixels with the imported intrinsics, express them in the file's own
    convention (u + shift, v + shift: DLTdv 8's 1-based pixels when shift = 1), triangulate each
    wand end and background point with the authors' DLT coefficients and return per camera the
    residuals (n, 2) px and the wand lengths of the frames with both ends in 2+ cameras."""
    coefs = np.loadtxt(WINDTUNNEL / "dltCoefs.csv", delimiter=",")
    intr = json.loads((work / "intrinsics.json").read_text())
    names = list(intr)
    K = {n: Intrinsics.from_K(np.array(intr[n]["K"]), np.array(intr[n]["dist"])) for n in names}

    def undistorted(cam, uv):
        xy = normalize_pixels(np.array(uv), K[cam])
        return np.array([xy[0] * K[cam].fx + K[cam].cx, xy[1] * K[cam].fy + K[cam].cy]) + shift_px

    groups = {}
    for (cam, frame, marker), uv in _observations(work).items():
        groups.setdefault(("wand", frame, marker), []).append((names.index(cam), undistorted(cam, uv)))
    for (cam, point), uv in _points(work / "points.csv").items():
        groups.setdefault(("bkgd", point, ""), []).append((names.index(cam), undistorted(cam, uv)))
    residuals = {c: [] for c in range(len(names))}
    ends = {}
    for key, obs in groups.items():
        if len(obs) < 2:
            continue
        P = _dlt_triangulate(coefs, obs)
        ends[key] = P
        for c, xy in obs:
            residuals[c].append(_dlt_project(coefs[:, c], P) - xy)
    lengths = [np.linalg.norm(ends[("wand", f, "A")] - ends[("wand", f, "C")]) for (kind, f, m) in ends
               if kind == "wand" and m == "A" and ("wand", f, "C") in ends]
    return {c: np.array(r) for c, r in residuals.items()}, np.array(lengths)


def _import_windtunnel(work, origin="top-left"):
    return run_import("easywand", WINDTUNNEL / "wandpts.csv", work, ImportConfig(
        background=WINDTUNNEL / "bkgdpts.csv", axis=WINDTUNNEL / "axispts.csv",
        profile=WINDTUNNEL / "camera_profile.txt", pixel_origin=origin))


@pytest.mark.skipif(not WINDTUNNEL.is_dir(), reason="../shared/realdata is not present")
def test_windtunnel_import_reproduces_the_authors_dlt(tmp_path):
    """The convention checked against the authors' own DLT coefficients (README there).

    Measured: reprojection RMS 1.97 / 2.05 / 1.64 / 2.01 px per coordinate over the 30 wand frames
    and 418 background points seen twice (medians of |r| 0.87 / 0.78 / 0.61 / 0.70 px; the
    README's easyWand DLT residuals, 1.40-1.78 px, are computed its own way); the untrimmed wand
    score 0.581 % (the README: 0.591 %). Read as bottom-left, the same files give 144-315 px
    (next test). The pixels, the profile's principal point and the DLT share one convention to a
    fraction of a pixel: the median |r| over all cameras is 0.73 px as imported and mapped back
    (u + 1), 1.01 px and 0.88 px shifted by -1 and +1 px. Bounds: RMS 1-2.5 px, medians < 1 px,
    wand score 0.55-0.63 %, shifts at least 0.1 px worse.

    Handedness: with the points in front of every camera (w > 0), each camera's 3x3 DLT block has
    a negative determinant: the authors' world frame is a mirror image of a right-handed frame
    seen through these y-down pixels. The imported pixels are not mirrored (the rig calibrated
    from them is a proper OpenCV rig); comparing 3-D coordinates with easyWand's needs that
    reflection.
    """
    result = _import_windtunnel(tmp_path / "work")
    assert result.n_cameras == 4 and result.n_rows == 102 and result.n_wand_frames == 30
    assert result.n_background_points == 419 and result.n_axis_points == 2
    cameras = json.loads((tmp_path / "work" / "cameras.json").read_text())
    assert all(c == {"width": 2560, "height": 1600, "frame_offset": 0} for c in cameras.values())
    residuals, lengths = _dlt_residuals(tmp_path / "work")
    rms = [float(np.sqrt(np.mean(r ** 2))) for r in residuals.values()]
    median = [float(np.median(np.abs(r))) for r in residuals.values()]
    assert all(1.0 < x < 2.5 for x in rms), f"RMS per coordinate {np.round(rms, 3)} px"
    assert all(x < 1.0 for x in median), f"median |residual| {np.round(median, 3)} px"
    score = 100 * lengths.std() / lengths.mean()
    assert len(lengths) == 30 and 0.55 < score < 0.63, f"wand score {score:.3f} % over {len(lengths)} frames"
    all_median = float(np.median(np.abs(np.concatenate(list(residuals.values())))))
    for shift in (0.0, 2.0):
        shifted, _ = _dlt_residuals(tmp_path / "work", shift_px=shift)
        shifted_median = float(np.median(np.abs(np.concatenate(list(shifted.values())))))
        assert shifted_median > all_median + 0.1, f"median {shifted_median:.3f} px shifted, {all_median:.3f} px not"
    coefs = np.loadtxt(WINDTUNNEL / "dltCoefs.csv", delimiter=",")
    assert all(np.linalg.det(coefs[[0, 1, 2, 4, 5, 6, 8, 9, 10], c].reshape(3, 3)) < 0 for c in range(4))


@pytest.mark.skipif(not WINDTUNNEL.is_dir(), reason="../shared/realdata is not present")
def test_windtunnel_wrong_origin_is_hundreds_of_pixels_off(tmp_path):
    _import_windtunnel(tmp_path / "work", origin="bottom-left")
    residuals, _ = _dlt_residuals(tmp_path / "work")
    rms = [float(np.sqrt(np.mean(r ** 2))) for r in residuals.values()]
    assert min(rms) > 100.0, f"RMS per coordinate {np.round(rms, 1)} px"


@pytest.mark.skipif(not PEPPYHARE.is_dir(), reason="../shared/realdata is not present")
@pytest.mark.parametrize("origin", ["top-left", "bottom-left"])
def test_peppyhare_imports(tmp_path, origin, capsys):
    """No header, 12 columns: the profile's 3 cameras make it 2 points x 3 cameras (no warning)."""
    work = tmp_path / "work"
    assert main(["import", "easywand", str(PEPPYHARE / "wandpts.csv"), "-o", str(work), "--background",
                 str(PEPPYHARE / "bkgdPts.csv"), "--profile", str(PEPPYHARE / "prof.txt"), "--pixel-origin",
                 origin]) == 0
    assert "3 cameras" in capsys.readouterr().out
    obs = _observations(work)
    assert {k[0] for k in obs} == {"cam1", "cam2", "cam3"} and {k[2] for k in obs} == {"A", "C"}
    assert len({k[1] for k in obs}) == 50 and len({k[1] for k in _points(work / "points.csv")}) == 10
    intr = json.loads((work / "intrinsics.json").read_text())
    assert intr["cam3"]["K"][0][0] == 4000.0 and intr["cam1"]["K"][0][2] == 1167.0
    assert intr["cam1"]["K"][1][2] == (863.0 if origin == "top-left" else 1728 - 864.0)


def test_an_import_is_calibrated_without_an_offset_search(tmp_path, capsys, caplog):
    """The rows of a point file are one clock: the import says so (cameras.json frame_offset 0),
    so calibrate takes the offsets as given (no search, no 'too few shared frames' warnings) and
    says so; a frame_offset given for some cameras only, or not an integer, is exit 2."""
    rig, uv = _truth(n_rows=60)
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "top-left", rig.cameras[0].height))
    size = f"{rig.cameras[0].width},{rig.cameras[0].height}"
    assert main(["import", "dltdv", str(wand), "-o", str(tmp_path / "work"), "--image-size", size]) == 0
    with caplog.at_level("WARNING"):
        rc = main(["calibrate", str(tmp_path / "work"), "-o", str(tmp_path / "out"), "--wand", "210"])
    out = capsys.readouterr().out
    assert rc == 0 and "start offset" not in caplog.text, caplog.text
    assert "start offsets given, not searched: cam1 +0, cam2 +0, cam3 +0" in out, out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert {c["status"] for c in report["sync"]["cameras"].values()} == {"given"}
    path = tmp_path / "work" / "cameras.json"
    cameras = json.loads(path.read_text())
    for bad, words in ((lambda c: c["cam2"].pop("frame_offset"), "frame_offset is given for cam1, cam3 but not for "
                        "cam2"), (lambda c: c["cam2"].update(frame_offset=0.5), "camera 'cam2': frame_offset must be "
                                  "an integer number of frames, got 0.5")):
        edited = json.loads(json.dumps(cameras))
        bad(edited)
        path.write_text(json.dumps(edited))
        rc = main(["calibrate", str(tmp_path / "work"), "-o", str(tmp_path / "out2"), "--wand", "210"])
        assert rc == 2 and words in capsys.readouterr().err
        assert not (tmp_path / "out2" / "rig.json").exists()


@pytest.mark.parametrize("n_axis", [2, 3])
def test_axis_points_set_the_world_frame(tmp_path, capsys, n_axis):
    """``import --axis`` then ``calibrate``: the rig is expressed in the axis points' frame
    (world frame "origin"): triangulated with rig.json, the first axis point is at the origin,
    the second on +Z (two points) or +X (three), the third in the XY plane, to the calibration's
    accuracy on noise-free points (measured: ~1e-6 mm); report.json axis says how."""
    import wandcal
    from wandcal.calib.projection import project

    rng = np.random.default_rng(5)
    rig = make_rig(rng, 3, paper_model=True)  # square pixels, centred: the model "f" fits it exactly
    uv = observe(rig, wand_points(rng, 80), np.arange(80)).uv[:, :, [0, 2]]
    H = rig.cameras[0].height
    wand = _write_dltdv(tmp_path / "wandpts.csv", _file_pixels(uv, "top-left", H))
    targets = rng.uniform(-300, 300, (n_axis, 3))
    axis_uv = np.stack([project(targets, cam)[0] for cam in rig.cameras])[:, None]  # (n_cams, 1 row, k, 2)
    axis = _write_dltdv(tmp_path / "axispts.csv", _file_pixels(axis_uv, "top-left", H),
                        names=[f"pt{p + 1}_" for p in range(n_axis)])
    size = f"{rig.cameras[0].width},{H}"
    assert main(["import", "dltdv", str(wand), "-o", str(tmp_path / "w"), "--image-size", size, "--axis",
                 str(axis)]) == 0
    assert main(["calibrate", str(tmp_path / "w"), "-o", str(tmp_path / "o"), "--wand", "210"]) == 0
    out = capsys.readouterr().out
    assert f"world frame: the {n_axis} axis point(s) of" in out, out
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["world_frame"] == "origin" and report["axis"]["n_points"] == n_axis
    got = wandcal.Rig.load(tmp_path / "o" / "rig.json")
    assert got.world_frame == "origin"
    local = got.triangulate(np.stack([project(targets, c)[0] for c in rig.cameras]))  # cam1.. = the file's order
    np.testing.assert_allclose(local[0], 0.0, atol=1e-4)
    if n_axis == 2:
        np.testing.assert_allclose(local[1, :2], 0.0, atol=1e-4)
        assert local[1, 2] > 0
    else:
        np.testing.assert_allclose(local[1, 1:], 0.0, atol=1e-4)
        assert local[1, 0] > 0 and abs(local[2, 2]) < 1e-4 and local[2, 1] > 0
    np.testing.assert_allclose(np.linalg.norm(local[1] - local[0]), np.linalg.norm(targets[1] - targets[0]),
                               rtol=1e-6)


@pytest.mark.skipif(not WINDTUNNEL.is_dir(), reason="../shared/realdata is not present")
def test_windtunnel_axis_points_give_easywands_vertical(tmp_path, capsys):
    """easyWand's world for this project (its DLT, triangulated) has the second axis point at
    (0, 0, 306) mm; ours, from our own calibration: on +Z at 304.4 mm (measured), the scale of
    two calibrations agreeing to 0.5 %."""
    _import_windtunnel(tmp_path / "w")
    assert main(["calibrate", str(tmp_path / "w"), "-o", str(tmp_path / "o"), "--wand", "289.6"]) == 0
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    first, second = (report["axis"]["points"][k]["position_mm"] for k in ("0", "1"))
    np.testing.assert_allclose(first, 0.0, atol=1e-9)
    np.testing.assert_allclose(second[:2], 0.0, atol=1e-9)
    assert 300.0 < second[2] < 310.0
    assert "world frame: the 2 axis point(s)" in capsys.readouterr().out
