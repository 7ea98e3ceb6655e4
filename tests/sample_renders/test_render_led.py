"""Single-LED sessions rendered by ``wandcal render`` (issue 20): the presets ``ci-small-led`` and
``studio12-led``, their ground truth (marker A only), the LED's blob in the frames, and the scene
TOML's ``[wand] kind = "led"``."""

import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from wandcal.calib.camera import Wand
from wandcal.calib.projection import project
from wandcal.cli import main
from wandcal.formats.json_io import read_rig_json
from wandcal.render_cmd import format_render_summary, frame_file_name, run_render
from wandcal.renders.presets import LED_DIAMETER_MM, render_scene_by_name, render_scene_from_toml
from wandcal.renders.render import plan_session, render_frame, static_layer

N_FRAMES = 40
SEED = 3


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """ci-small-led (unsynchronised cameras, distractors), 40 frames, seed 3."""
    out = tmp_path_factory.mktemp("renderled") / "s"
    report = run_render("ci-small-led", out, seed=SEED, n_frames=N_FRAMES, progress=False)
    return out, render_scene_by_name("ci-small-led"), report


def test_led_presets_are_the_wand_rigs_with_one_led():
    """Same cameras, faults and origin as the wand presets; a single 10 mm LED; unsynchronised
    cameras as the 2-marker presets."""
    for name, base, two in (("ci-small-led", "ci-small", "ci-small-2m"), ("studio12-led", "studio12", "studio12-2m")):
        rs, b, t = (render_scene_by_name(n) for n in (name, base, two))
        assert rs.name == name and rs.scene.wand.is_led and repr(rs.scene.wand) == "Wand.led()"
        np.testing.assert_array_equal(rs.wand_diameters_mm, [LED_DIAMETER_MM])
        assert rs.scene.rig.names == b.scene.rig.names
        for c, cb in zip(rs.cameras, b.cameras):
            np.testing.assert_array_equal(c.pose.R, cb.pose.R)
            np.testing.assert_array_equal(c.intrinsics.K, cb.intrinsics.K)
        assert rs.faults == b.faults and rs.origin == b.origin and rs.imaging == b.imaging
        assert rs.marker_diameter_mm == b.marker_diameter_mm  # the origin triangle's balls
        assert rs.sync == t.sync and not rs.sync.synchronised
        np.testing.assert_allclose(rs.scene.box_center_mm, b.scene.box_center_mm)
    assert np.all(render_scene_by_name("ci-small-led").scene.box_max_mm
                  > render_scene_by_name("ci-small").scene.box_max_mm)


def test_led_truth_is_the_projection_of_the_rendered_led(rendered):
    """observations.csv holds A rows only, each the projection through rig.json of that camera
    frame's LED in camera_frames.csv (to 1e-9 px: repr floats, only the projection's rounding
    remains); rig.json has no wand and reads back as Wand.led(); camera_frames.csv, trajectory.csv
    and faults.json name A only; the summary says single LED."""
    out, rs, report = rendered
    gt = out / "ground_truth"
    rig, wand = read_rig_json(gt / "rig.json")
    assert wand.is_led and "wand" not in json.loads((gt / "rig.json").read_text())
    assert json.loads((gt / "cameras.json").read_text()) == {c.name: {"width": c.width, "height": c.height}
                                                             for c in rs.cameras}
    frames = {}
    for r in _rows(gt / "camera_frames.csv"):
        assert "B_x_mm" not in r and "C_x_mm" not in r
        frames[r["camera"], int(r["frame"])] = np.array([float(r[f"A_{k}_mm"]) for k in "xyz"])
    assert list(_rows(gt / "trajectory.csv")[0]) == ["frame", "time_s", "A_x_mm", "A_y_mm", "A_z_mm"]
    cams = {cam.name: cam for cam in rig.cameras}
    rows = _rows(gt / "observations.csv")
    assert {r["marker"] for r in rows} == {"A"} and "time_s" in rows[0]  # unsynchronised: time_s column
    worst = 0.0
    for r in rows:
        uv, _ = project(frames[r["camera"], int(r["frame"])], cams[r["camera"]])
        worst = max(worst, float(np.max(np.abs(uv - [float(r["u"]), float(r["v"])]))))
    assert len(rows) > N_FRAMES * 2 and worst < 1e-9, (len(rows), worst)
    assert len(rows) == report["n_observations"]
    config = json.loads((gt / "render_config.json").read_text())
    assert config["wand"] == {"kind": "led", "diameter_mm": LED_DIAMETER_MM} and config["complete"]
    faults = json.loads((gt / "faults.json").read_text())
    assert not faults["synchronised"]
    for cam in faults["cameras"].values():
        assert set(cam["markers"]) == {"A"} and all(o["marker"] == "A" for o in cam["occlusions"])
    assert report["object"] == "led" and report["object_words"] == "single LED (10 mm)"
    assert "ci-small-led: 4 cameras x 40 frames, seed 3, single LED (10 mm)," in format_render_summary(report)


def test_led_blob_is_at_its_ground_truth_position(rendered):
    """The LED's blob in the written frames: the centroid of the light above the static layer (in a
    disk of the blob's radius + 3 PSF sigma + 1.5 px about the ground truth), wherever the truth
    has the LED (visible, clear of other blobs), lies at the ground-truth pixel. Noisy PNGs: median
    0.03 px, largest 0.12 px over 116 views (seed 3, 40 frames), so bounds 0.05 and 0.2 px; the
    same frames without noise: median 0.008 px, largest 0.057 px (8-bit rounding and the sphere's
    perspective offset, ~0.003 px for 10 mm at 2 m, 30 deg off axis), bound 0.08 px. B and C are never drawn."""
    out, rs, _ = rendered
    plan = plan_session(rs, N_FRAMES, np.random.default_rng(SEED))
    quiet = plan_session(rs.noise_free(), N_FRAMES, np.random.default_rng(SEED))
    errors, quiet_errors = [], []
    for k, cp in enumerate(plan.cameras):
        assert not cp.drawn[:, 1:].any() and np.all(np.isnan(cp.uv[:, 1:]))
        static = static_layer(plan, k).astype(np.float64)
        yy, xx = np.mgrid[0:cp.camera.height, 0:cp.camera.width]
        for f in np.flatnonzero(cp.observed[:, 0]).tolist():
            png = out / cp.camera.name / frame_file_name(f, N_FRAMES)
            u, v = cp.uv[f, 0]
            r = cp.radius_px[f, 0] + 3.0 * rs.imaging.psf_sigma_px + 1.5
            disk = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
            for image, sink, clip in ((cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), errors, True),
                                      (render_frame(quiet, k, f), quiet_errors, False)):
                w = (image.astype(np.float64) - static) * disk
                w = np.clip(w, 0.0, None) if clip else w
                c = np.array([np.sum(w * xx), np.sum(w * yy)]) / np.sum(w)
                sink.append(float(np.linalg.norm(c - cp.uv[f, 0])))
    errors, quiet_errors = np.array(errors), np.array(quiet_errors)
    assert errors.size >= 100, errors.size
    assert np.median(errors) < 0.05 and errors.max() < 0.2, (np.median(errors), errors.max())
    assert quiet_errors.max() < 0.08, quiet_errors.max()


def test_led_session_has_distractors_and_unsynchronised_cameras(rendered):
    """Every camera has static distractors (random blobs and the other cameras' rings), drawn in its
    frames (the frame is bright at each distractor's centre), and its own clock offset or rate."""
    out, _, _ = rendered
    faults = json.loads((out / "ground_truth" / "faults.json").read_text())
    clocks = set()
    for name, cam in faults["cameras"].items():
        assert len(cam["distractors"]) >= 2, name
        first = sorted((out / name).glob("*.png"))[0]
        image = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE)
        for d in cam["distractors"]:
            if "inner_radius_px" in d:
                continue  # a ring is dark at its centre
            assert image[int(round(d["v"])), int(round(d["u"]))] > 40, (name, d)
        clocks.add((cam["clock"]["start_offset_frames"], cam["clock"]["clock_rate_ppm"]))
    assert len(clocks) == len(faults["cameras"])


def test_led_path_covers_the_images():
    """One point has to fill the volume: over 300 frames the convex hull of each camera's ground-truth
    LED pixels covers at least 30 % of its image (measured 36-66 %, seeds 0-3; the wand presets'
    motion and cube gave 11-22 % for the LED at the wand's centre)."""
    rs = render_scene_by_name("ci-small-led")
    for seed in (0, 1):
        plan = plan_session(rs, 300, np.random.default_rng(seed))
        for cp in plan.cameras:
            uv = cp.uv[cp.observed[:, 0], 0]
            share = ConvexHull(uv).volume / (cp.camera.width * cp.camera.height)
            assert share > 0.30, (seed, cp.camera.name, share)


def test_led_render_is_deterministic(tmp_path):
    """The same seed gives byte-identical files (frames, origin capture, ground truth); another seed
    other frames."""
    runs = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        run_render("ci-small-led", tmp_path / name, seed=seed, n_frames=6, progress=False)
        root = tmp_path / name
        runs.append({str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()})
    assert runs[0] == runs[1] and len(runs[0]) > 4 * 6
    assert runs[0]["ground_truth/observations.csv"] != runs[2]["ground_truth/observations.csv"]


def test_led_toml():
    """``[wand] kind = "led"`` over a wand preset gives a single LED of 10 mm, ``diameter_mm`` another
    size; a wand over the LED preset drops the LED's size; ``led_diameter_mm`` needs a LED."""
    rs = render_scene_from_toml('preset = "ci-small"\n[wand]\nkind = "led"\n', "s.toml")
    assert rs.scene.wand.is_led and rs.led_diameter_mm == LED_DIAMETER_MM and rs.marker_diameter_mm == 20.0
    rs = render_scene_from_toml('preset = "studio12"\n[wand]\nkind = "led"\ndiameter_mm = 6\n', "s.toml")
    np.testing.assert_array_equal(rs.wand_diameters_mm, [6.0])
    rs = render_scene_from_toml('preset = "ci-small-led"\nmarker_diameter_mm = 12\n', "s.toml")
    assert rs.scene.wand.is_led and rs.led_diameter_mm == LED_DIAMETER_MM and rs.marker_diameter_mm == 12.0
    rs = render_scene_from_toml('preset = "ci-small-led"\n[wand]\nab_mm = 60.0\nbc_mm = 120.0\n', "s.toml")
    assert repr(rs.scene.wand) == "Wand(60.0, 120.0)" and rs.led_diameter_mm is None
    with pytest.raises(ValueError, match=r"led_diameter_mm is for a single LED, got 8\.0"):
        dataclasses.replace(render_scene_by_name("ci-small"), led_diameter_mm=8.0)
    led = dataclasses.replace(render_scene_by_name("ci-small-led"), led_diameter_mm=None)
    np.testing.assert_array_equal(led.wand_diameters_mm, [20.0])  # default: marker_diameter_mm
    assert repr(Wand.led()) == repr(render_scene_by_name("studio12-led").scene.wand)


@pytest.mark.parametrize("table, message", [
    ('kind = "led"\nlength_mm = 200.0',
     r's\.toml: wand must give either kind = "led" \(a single LED\) or the wand\'s length_mm, not both'),
    ('kind = "led"\nab_mm = 70.0\nbc_mm = 140.0',
     r"s\.toml: wand must give either kind = \"led\" \(a single LED\) or the wand's ab_mm, bc_mm, not both"),
    ('kind = "led"\nend_diameters_mm = [14.0, 20.0]', r"or the wand's end_diameters_mm, not both"),
    ('kind = "wand"', r's\.toml: wand\.kind must be "led" \(a single LED; a wand is given by ab_mm and bc_mm or '
                      r'length_mm\), got \'wand\''),
    ("kind = 1", r"s\.toml: wand\.kind must be \"led\""),
    ('kind = "led"\ndiameter_mm = 0', r"s\.toml: wand\.diameter_mm must be a positive number, got 0"),
    ('kind = "led"\ndiameter_mm = "big"', r"s\.toml: wand\.diameter_mm must be a positive number"),
    ("length_mm = 200.0\ndiameter_mm = 10.0", r's\.toml: wand\.diameter_mm is for a single LED \(wand\.kind = "led"\)'),
    ("", r's\.toml: missing key wand\.length_mm \(a 2-marker wand\) or wand\.ab_mm and wand\.bc_mm \(a 3-marker '
         r'wand\) or wand\.kind = "led" \(a single LED\)'),
])
def test_bad_led_table_names_the_key(table, message):
    with pytest.raises(ValueError, match=message):
        render_scene_from_toml(f'preset = "ci-small"\n[wand]\n{table}\n', "s.toml")


def test_cli_renders_the_led_preset_and_refuses_a_contradiction(tmp_path, capsys):
    """``wandcal render ci-small-led`` prints the single LED; a [wand] with kind = "led" and a length
    exits 2 with one line naming the file, and writes nothing."""
    assert main(["render", "ci-small-led", "-o", str(tmp_path / "ok"), "--frames", "2", "--seed", "1"]) == 0
    assert "single LED (10 mm)" in capsys.readouterr().out
    scene = tmp_path / "bad.toml"
    scene.write_text('preset = "ci-small-2m"\n[wand]\nkind = "led"\nlength_mm = 200.0\n')
    assert main(["render", str(scene), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: wand must give either kind = \"led\"" in err and "\n" not in err.strip()
    assert not Path(tmp_path / "out").exists()


def test_led_with_motion_blur_draws_one_streak():
    """With motion blur (the stress imaging) only the LED's slot A has sub-exposures and is drawn or
    observed; B and C stay empty; a noise-free frame holds the LED's light at its ground truth (the
    streak's centroid is the mid-exposure projection but for the path's bend within the 8 ms
    exposure: largest 0.066-0.114 px over 6 frames of seeds 1-4, so bound 0.2 px)."""
    stress = render_scene_by_name("stress")
    rs = dataclasses.replace(render_scene_by_name("ci-small-led"), imaging=stress.imaging).without_faults().noise_free()
    plan = plan_session(rs, 6, np.random.default_rng(1))
    worst, n = 0.0, 0
    for k, cp in enumerate(plan.cameras):
        assert not cp.drawn[:, 1:].any() and not cp.observed[:, 1:].any() and np.all(np.isnan(cp.uv[:, 1:]))
        assert cp.blur is not None and np.all(np.isnan(cp.blur.blob_uv[:, 1:]))
        static = static_layer(plan, k).astype(np.float64)
        yy, xx = np.mgrid[0:cp.camera.height, 0:cp.camera.width]
        for f in np.flatnonzero(cp.observed[:, 0]).tolist():
            w = render_frame(plan, k, f).astype(np.float64) - static
            u, v = cp.uv[f, 0]
            w *= (xx - u) ** 2 + (yy - v) ** 2 <= (cp.extent_px[f, 0] + 3.0 * rs.imaging.psf_sigma_px + 1.5) ** 2
            c = np.array([np.sum(w * xx), np.sum(w * yy)]) / np.sum(w)
            worst, n = max(worst, float(np.linalg.norm(c - cp.uv[f, 0]))), n + 1
    assert n >= 12 and worst < 0.2, (n, worst)
