"""2-marker wand sessions and background points rendered by ``wandcal render``: ground truth, the ends'
sizes in the frames, the scene TOML's ``[wand]`` and ``[background]`` tables."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from wandcal.calib.camera import Wand
from wandcal.calib.projection import in_image, project
from wandcal.cli import main
from wandcal.formats.json_io import read_cameras_json, read_rig_json
from wandcal.formats.points_csv import read_point_rows
from wandcal.render_cmd import run_render
from wandcal.renders.background import BackgroundConfig
from wandcal.renders.optics import valid_field_radius
from wandcal.renders.presets import TWO_MARKER_WAND_MM, render_scene_by_name, render_scene_from_toml
from wandcal.renders.render import plan_session, render_frame, static_layer


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """ci-small-2m (unsynchronised cameras, distractors), 16 frames, seed 3, with 40 background points."""
    rs = dataclasses.replace(render_scene_by_name("ci-small-2m"), background=BackgroundConfig(n_points=40))
    out = tmp_path_factory.mktemp("render2m") / "s"
    run_render(rs, out, seed=3, n_frames=16, progress=False)
    return out, rs


def test_two_marker_truth_is_the_projection_of_the_rendered_ends(rendered):
    """observations.csv holds A and C only, each row the projection through rig.json of that camera
    frame's wand in camera_frames.csv (to 1e-9 px: repr floats, only the projection's rounding
    remains); |AC| = L in every frame to 1e-9 mm; rig.json's wand is {"length_mm": L}."""
    out, rs = rendered
    gt = out / "ground_truth"
    rig, wand = read_rig_json(gt / "rig.json")
    assert wand.n_markers == 2 and wand.ac_mm == TWO_MARKER_WAND_MM
    assert json.loads((gt / "rig.json").read_text())["wand"] == {"length_mm": TWO_MARKER_WAND_MM}
    frames = {}
    for r in _rows(gt / "camera_frames.csv"):
        assert "B_x_mm" not in r
        a = np.array([float(r[f"A_{k}_mm"]) for k in "xyz"])
        c = np.array([float(r[f"C_{k}_mm"]) for k in "xyz"])
        assert abs(np.linalg.norm(c - a) - TWO_MARKER_WAND_MM) < 1e-9
        frames[r["camera"], int(r["frame"])] = {"A": a, "C": c}
    cams = {cam.name: cam for cam in rig.cameras}
    rows = _rows(gt / "observations.csv")
    assert {r["marker"] for r in rows} == {"A", "C"} and "time_s" in rows[0]  # unsynchronised: time_s column
    worst = 0.0
    for r in rows:
        uv, _ = project(frames[r["camera"], int(r["frame"])][r["marker"]], cams[r["camera"]])
        worst = max(worst, float(np.max(np.abs(uv - [float(r["u"]), float(r["v"])]))))
    assert len(rows) > 16 * 4 and worst < 1e-9, (len(rows), worst)
    config = json.loads((gt / "render_config.json").read_text())
    assert config["wand"] == {"length_mm": TWO_MARKER_WAND_MM, "end_diameters_mm": [20.0, 20.0]}
    assert config["background"]["n_points"] == 40
    faults = json.loads((gt / "faults.json").read_text())
    for cam in faults["cameras"].values():
        assert set(cam["markers"]) == {"A", "C"} and all(o["marker"] in "AC" for o in cam["occlusions"])
        assert cam["clock"]["start_offset_frames"] != 0 or cam["clock"]["clock_rate_ppm"] != 0


def test_background_points_are_exact_projections_where_seen(rendered):
    """points.csv through read_point_rows, points_xyz.csv and rig.json: every row is the projection
    of its point to 1e-9 px; every point is seen by >= 2 cameras; every camera that does not list a
    point has it behind, outside the image or beyond the lens's valid field."""
    out, _ = rendered
    gt = out / "ground_truth"
    rig, _ = read_rig_json(gt / "rig.json")
    xyz = np.array([[float(r[k]) for k in ("x_mm", "y_mm", "z_mm")] for r in _rows(gt / "points_xyz.csv")])
    assert xyz.shape == (40, 3)
    pts = read_point_rows(gt / "points.csv", read_cameras_json(gt / "cameras.json"))
    ids = np.asarray(pts.point_ids, dtype=float)
    listed = np.zeros((len(rig.cameras), 40), dtype=bool)
    worst = 0.0
    for c, p, uv in zip(pts.cam, pts.point, pts.uv):
        k = int(ids[p])
        listed[c, k] = True
        proj, _ = project(xyz[k], rig.cameras[c])
        worst = max(worst, float(np.max(np.abs(proj - uv))))
    assert worst < 1e-9, worst
    assert np.all(listed.sum(axis=0) >= 2)
    for c, cam in enumerate(rig.cameras):
        uv, depth = project(xyz, cam)
        xc = cam.pose.apply(xyz)
        r_norm = np.hypot(xc[:, 0], xc[:, 1]) / np.where(depth > 0, depth, 1.0)
        visible = (depth > 0) & in_image(uv, cam.width, cam.height) & (r_norm < valid_field_radius(cam))
        np.testing.assert_array_equal(visible, listed[c], err_msg=cam.name)


def test_background_points_are_not_in_the_frames(rendered, tmp_path):
    """The frames do not depend on the background points: the same session without them gives the
    same PNG bytes (the points are drawn last from the generator, after everything else)."""
    out, rs = rendered
    other = tmp_path / "nobg"
    run_render(dataclasses.replace(rs, background=BackgroundConfig()), other, seed=3, n_frames=16, progress=False)
    for cam in rs.cameras:
        for png in sorted((out / cam.name).glob("*.png"))[:4]:
            assert png.read_bytes() == (other / cam.name / png.name).read_bytes(), png
    assert not (other / "ground_truth" / "points.csv").exists()


def _flux(cp, f, m, image, static, psf_sigma):
    """Sum of the frame's signal above its static layer in a disk about the blob (DN)."""
    u, v = cp.blob_uv[f, m]
    r = cp.radius_px[f, m] + 4.0 * psf_sigma + 2.0
    yy, xx = np.mgrid[0:image.shape[0], 0:image.shape[1]]
    disk = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
    return float(np.sum(image[disk] - static[disk]))


def test_end_diameters_are_drawn_at_their_sizes():
    """Ends of 14 and 26 mm: each end's light in the frame (noise-free, no distortion) is its
    brightness times the area of its sphere image, pi / sqrt(det Q) px^2, to 2 % (measured -0.2 %
    to +0.8 % over 32 views: the 8-bit rounding of a few hundred pixels and the sub-pixel edge ramp
    remain); and C's light over A's is about (26 / 14)^2 = 3.45 times their brightness ratio and
    distance ratio squared (measured 2.5-3.7, median 3.0): drawn at one size, it would be near 1."""
    text = 'preset = "ci-small-2m"\n[wand]\nlength_mm = 200.0\nend_diameters_mm = [14.0, 26.0]\n' \
           '[imaging]\nmarker_dn = 100.0\n'
    rs = render_scene_from_toml(text, "ends.toml").noise_free().without_faults()
    assert rs.end_diameters_mm == (14.0, 26.0)
    np.testing.assert_array_equal(rs.wand_diameters_mm, [14.0, 26.0])
    plan = plan_session(rs, 8, np.random.default_rng(4))
    n, worst, ratios = 0, 0.0, []
    for k, cp in enumerate(plan.cameras):
        static = static_layer(plan, k)
        for f in np.flatnonzero(cp.observed[:, 0] & cp.observed[:, 2]):
            image = render_frame(plan, k, int(f), static).astype(np.float64)
            assert image.max() < 255  # no saturation: the light is all there
            got = []
            for m in (0, 2):
                expected = cp.level_dn[f, m] * np.pi / np.sqrt(np.linalg.det(cp.shape[f, m]))
                got.append(_flux(cp, f, m, image, static, rs.imaging.psf_sigma_px))
                worst = max(worst, abs(got[-1] / expected - 1.0))
            ratios.append(got[1] / got[0])
            n += 1
    assert n >= 10 and worst < 0.02, (n, worst)
    assert 2.0 < np.median(ratios) < 5.0, np.median(ratios)  # the larger end is C, every time
    assert min(ratios) > 1.5


def test_two_marker_frames_draw_two_wand_blobs_with_motion_blur():
    """With motion blur (the stress imaging) a 2-marker wand's B is never drawn nor observed, and
    the ends are drawn as streaks: a frame holds their light and no more."""
    stress = render_scene_by_name("stress")
    rs = dataclasses.replace(render_scene_by_name("ci-small-2m"), imaging=stress.imaging).without_faults()
    plan = plan_session(rs, 6, np.random.default_rng(1))
    for cp in plan.cameras:
        assert not cp.drawn[:, 1].any() and not cp.observed[:, 1].any() and np.all(np.isnan(cp.uv[:, 1]))
        assert cp.blur is not None and np.all(np.isnan(cp.blur.blob_uv[:, 1]))
    obs = plan.observations()
    assert np.all(np.isnan(obs.uv[:, :, 1])) and np.isfinite(obs.uv[:, :, ::2]).sum() > 20


@pytest.mark.parametrize("table, message", [
    ("ab_mm = 70.0\nbc_mm = 140.0\nlength_mm = 200.0",
     r"s\.toml: wand must give either ab_mm and bc_mm \(a 3-marker wand\) or length_mm \(a 2-marker wand\), not both"),
    ("length_mm = 0.0", r"s\.toml: wand\.length_mm must be a positive number, got 0\.0"),
    ("length_mm = -5", r"s\.toml: wand\.length_mm must be a positive number, got -5"),
    ("length_mm = 200.0\nend_diameters_mm = [14.0]",
     r"s\.toml: wand\.end_diameters_mm must be two positive numbers \[A, C\] \(mm\), got \[14\.0\]"),
    ("length_mm = 200.0\nend_diameters_mm = 14.0",
     r"s\.toml: wand\.end_diameters_mm must be two positive numbers \[A, C\] \(mm\), got 14\.0"),
    ("length_mm = 200.0\nend_diameters_mm = [14.0, -2.0]",
     r"s\.toml: wand\.end_diameters_mm\[1\] must be a positive number, got -2\.0"),
    ("length_mm = 200.0\nend_diameters_mm = [14.0, \"big\"]", r"s\.toml: wand\.end_diameters_mm\[1\] must be"),
    ("ab_mm = 70.0\nbc_mm = 140.0\nend_diameters_mm = [14.0, 20.0]",
     r"s\.toml: wand\.end_diameters_mm is for a 2-marker wand \(wand\.length_mm\)"),
    ("ab_mm = 70.0", r"s\.toml: missing key wand\.bc_mm"),
    ("", r"s\.toml: missing key wand\.length_mm \(a 2-marker wand\) or wand\.ab_mm and wand\.bc_mm"),
    ("lenght_mm = 200.0", r"s\.toml: wand\.lenght_mm: unknown key \(allowed: ab_mm, bc_mm, length_mm, end_diameters_mm, "
                            r"kind, diameter_mm\)"),
])
def test_bad_wand_table_names_the_key(table, message):
    with pytest.raises(ValueError, match=message):
        render_scene_from_toml(f'preset = "ci-small"\n[wand]\n{table}\n', "s.toml")


@pytest.mark.parametrize("table, message", [
    ("n_points = -1", r"s\.toml: background\.n_points must be"),
    ("n_points = 10\nspread = 0.5", r"s\.toml: background\.spread must be a number >= 1"),
    ("n_points = 10\nfloor_fraction = 2", r"s\.toml: background\.floor_fraction must be a probability"),
    ("points = 10", r"s\.toml: background\.points: unknown key \(allowed: n_points, floor_fraction, spread\)"),
])
def test_bad_background_table_names_the_key(table, message):
    with pytest.raises(ValueError, match=message):
        render_scene_from_toml(f'preset = "ci-small"\n[background]\n{table}\n', "s.toml")


def test_wand_table_overrides_the_preset():
    """A 3-marker [wand] over a 2-marker preset gives a 3-marker wand and no end sizes; a 2-marker
    one over a 3-marker preset a 2-marker wand at the preset's marker size."""
    rs = render_scene_from_toml('preset = "ci-small-2m"\n[wand]\nab_mm = 60.0\nbc_mm = 120.0\n', "s.toml")
    assert repr(rs.scene.wand) == "Wand(60.0, 120.0)" and rs.end_diameters_mm is None
    rs = render_scene_from_toml('preset = "studio12"\n[wand]\nlength_mm = 250\n', "s.toml")
    assert rs.scene.wand.n_markers == 2 and rs.scene.wand.ac_mm == 250.0
    np.testing.assert_array_equal(rs.wand_diameters_mm, [14.0, 14.0])
    with pytest.raises(ValueError, match="end_diameters_mm is for a 2-marker wand"):
        dataclasses.replace(render_scene_by_name("ci-small"), end_diameters_mm=(10.0, 20.0))
    assert repr(render_scene_by_name("studio12-2m").scene.wand) == repr(Wand.two_marker(TWO_MARKER_WAND_MM))


def test_cli_refuses_a_bad_wand_table_with_exit_2(tmp_path, capsys):
    scene = tmp_path / "bad.toml"
    scene.write_text('preset = "ci-small"\n[wand]\nlength_mm = 200.0\nab_mm = 70.0\nbc_mm = 140.0\n')
    assert main(["render", str(scene), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: wand must give either ab_mm and bc_mm" in err and "\n" not in err.strip()
    assert not (tmp_path / "out").exists()
