"""Render presets match their descriptions; scene TOML files load, and bad ones name key and value."""

import numpy as np
import pytest

from wandcal.calib.projection import in_image, project
from wandcal.render_cmd import load_render_scene
from wandcal.renders.presets import PRESETS, render_scene_by_name, render_scene_from_toml
from wandcal.renders.scenes import six_paper

GOOD = """
name = "two-cams"
n_frames = 50
fps = 100
marker_diameter_mm = 12.5

[wand]
ab_mm = 50
bc_mm = 100

[volume]
min_mm = [-400, -400, 600]
max_mm = [400, 400, 1400]

[[cameras]]
name = "left"
width = 800
height = 600
focal_px = 700
dist = [-0.1, 0.01, 0, 0, 0]
position_mm = [2500, -800, 1800]
look_at_mm = [0, 0, 1000]

[[cameras]]
name = "right"
width = 800
height = 600
fx_px = 710
fy_px = 705
cx_px = 410.5
cy_px = 290
R = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
t_mm = [0, 0, 3000]

[imaging]
psf_sigma_px = 0.9
gain = 2

[faults]
spurious_rate = 0.2
distractor_radius_px = [2, 3]
"""


def test_presets_match_their_descriptions():
    """ci-small: 4 cameras 640x480, ~300 frames; paper6: six_paper's cameras (Table 1) at
    1024x768 with the paper's box; studio12: 12 cameras 1280x1024, focal 700-1600 px, principal
    points off centre, radial distortion, around a 4 x 4 m floor."""
    ci = render_scene_by_name("ci-small")
    assert len(ci.cameras) == 4 and {(c.width, c.height) for c in ci.cameras} == {(640, 480)}
    assert ci.n_frames == 300
    p6, ref = render_scene_by_name("paper6"), six_paper()
    assert len(p6.cameras) == 6 and p6.scene.rig.world_frame == "origin"
    for c, r in zip(p6.cameras, ref.rig.cameras):
        assert (c.width, c.height) == (1024, 768) and c.intrinsics.fx == 800.0
        np.testing.assert_array_equal(c.pose.R, r.pose.R)
        np.testing.assert_array_equal(c.pose.t, r.pose.t)
    np.testing.assert_array_equal(p6.scene.box_min_mm, ref.box_min_mm)
    st = render_scene_by_name("studio12")
    assert len(st.cameras) == 12
    f = np.array([c.intrinsics.fx for c in st.cameras])
    assert f.min() == pytest.approx(700.0) and f.max() == pytest.approx(1600.0)
    for c in st.cameras:
        assert (c.width, c.height) == (1280, 1024)
        off = np.hypot(c.intrinsics.cx - 639.5, c.intrinsics.cy - 511.5)
        assert 0.5 < off < 40.0, f"{c.name}: principal point {off:.1f} px off centre"
        assert c.intrinsics.dist[0] < -0.05
        centre = c.pose.center
        assert 2800.0 < np.hypot(centre[0], centre[1]) < 4000.0 and 2000.0 < centre[2] < 3000.0
    assert np.all(st.scene.box_max_mm[:2] - st.scene.box_min_mm[:2] <= 4000.0)
    assert render_scene_by_name("stress").faults.spurious_rate > ci.faults.spurious_rate


def test_ci_small_volume_is_seen_by_every_camera():
    """The ci-small box is the largest cube about the aim point that all four cameras see whole:
    a 5 x 5 x 5 grid over it projects inside every image."""
    rs = render_scene_by_name("ci-small")
    axes = [np.linspace(a, b, 5) for a, b in zip(rs.scene.box_min_mm, rs.scene.box_max_mm)]
    grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)
    for cam in rs.cameras:
        uv, depth = project(grid, cam)
        assert np.all(depth > 0) and np.all(in_image(uv, cam.width, cam.height)), cam.name


def test_unknown_preset_lists_the_presets():
    with pytest.raises(ValueError, match="unknown render preset 'paper7'.*ci-small, paper6, studio12, stress, "
                                         "ci-small-2m, studio12-2m, ci-small-led, studio12-led, wide"):
        render_scene_by_name("paper7")
    assert set(PRESETS) == {"ci-small", "paper6", "studio12", "stress", "ci-small-2m", "studio12-2m", "ci-small-led",
                            "studio12-led", "wide"}


def test_good_toml_builds_the_described_scene():
    """Every kind of key is honoured: look-at and R/t poses, focal_px and fx/fy, distortion,
    capture settings and config overrides (unset config fields keep their defaults)."""
    rs = render_scene_from_toml(GOOD, "two.toml")
    assert rs.name == "two-cams" and rs.n_frames == 50 and rs.fps == 100.0 and rs.marker_diameter_mm == 12.5
    assert (rs.scene.wand.ab_mm, rs.scene.wand.bc_mm) == (50.0, 100.0)
    left, right = rs.cameras
    assert (left.intrinsics.fx, left.intrinsics.cx, left.intrinsics.cy) == (700.0, 399.5, 299.5)
    assert left.intrinsics.dist[0] == -0.1
    np.testing.assert_allclose(left.pose.center, [2500, -800, 1800], atol=1e-9)
    axis = left.pose.R[2]
    np.testing.assert_allclose(axis, -np.array([2500, -800, 800]) / np.linalg.norm([2500, -800, 800]), atol=1e-12)
    assert (right.intrinsics.fx, right.intrinsics.fy, right.intrinsics.cx) == (710.0, 705.0, 410.5)
    np.testing.assert_array_equal(right.pose.t, [0, 0, 3000])
    assert rs.imaging.psf_sigma_px == 0.9 and rs.imaging.gain == 2.0 and rs.imaging.background_dn == 6.0
    assert rs.faults.spurious_rate == 0.2 and rs.faults.distractor_radius_px == (2.0, 3.0)


def test_preset_with_overrides():
    rs = render_scene_from_toml('preset = "ci-small"\nn_frames = 40\n[faults]\ndropped_rate = 0.5\n', "o.toml")
    base = render_scene_by_name("ci-small")
    assert rs.name == "ci-small" and rs.n_frames == 40 and rs.fps == base.fps
    assert rs.faults.dropped_rate == 0.5 and rs.faults.n_distractors == base.faults.n_distractors
    assert [c.name for c in rs.cameras] == [c.name for c in base.cameras]


@pytest.mark.parametrize("text, message", [
    ('preset = "ci-small"\nfsp = 30', r"s\.toml: fsp: unknown key \(allowed: preset, name"),
    ('preset = "ci-small"\nfps = -5', r"s\.toml: fps must be a positive number, got -5 \(int\)"),
    ('preset = "ci-small"\nfps = true', r"s\.toml: fps must be a positive number, got True \(bool\)"),
    ('preset = "ci-small"\nfps = "30"', r"s\.toml: fps must be a positive number, got '30' \(str\)"),
    ('preset = "ci-small"\nfps = nan', r"s\.toml: fps must be a positive number, got nan \(float\)"),
    ('preset = "ci-small"\nn_frames = 2.5', r"s\.toml: n_frames must be an integer >= 1, got 2\.5 \(float\)"),
    ('preset = "ci-smal"', r"s\.toml: preset must be one of ci-small, paper6, studio12, stress, ci-small-2m, "
                           r"studio12-2m, ci-small-led, studio12-led, wide, got 'ci-smal'"),
    ('preset = "ci-small"\n[imaging]\npsf_sigma = 1', r"s\.toml: imaging\.psf_sigma: unknown key"),
    ('preset = "ci-small"\n[imaging]\npsf_sigma_px = -1',
     r"s\.toml: imaging\.psf_sigma_px must be a number >= 0, got -1 \(int\)"),
    ('preset = "ci-small"\n[imaging]\nvignetting = 1.5',
     r"s\.toml: imaging\.vignetting must be a number in \[0, 1\), got 1\.5 \(float\)"),
    ('preset = "ci-small"\n[faults]\ndropped_rate = "often"',
     r"s\.toml: faults\.dropped_rate must be a probability in \[0, 1\], got 'often' \(str\)"),
    ('preset = "ci-small"\n[faults]\nspurious_radius_px = [4, 1]',
     r"s\.toml: faults\.spurious_radius_px must be two numbers \[low, high\] with 0 < low <= high, got \[4, 1\]"),
    ('preset = "ci-small"\n[faults]\ncamera_rings = 1',
     r"s\.toml: faults\.camera_rings must be True or False, got 1 \(int\)"),
    ('preset = "ci-small"\n[motion]\nwave_mm = -3', r"s\.toml: motion\.wave_mm must be a number >= 0, got -3 \(int\)"),
    ('preset = "ci-small"\nimaging = 3', r"s\.toml: imaging must be a table, got 3 \(int\)"),
    ('preset = "ci-small"\n[wand]\nab_mm = 0\nbc_mm = 140', r"s\.toml: wand\.ab_mm must be a positive number, got 0"),
    ('preset = "ci-small"\n[volume]\nmin_mm = [0, 0, 0]\nmax_mm = [1, 1, 0]',
     r"s\.toml: volume\.max_mm must be above volume\.min_mm = \[0, 0, 0\] on every axis, got \[1, 1, 0\]"),
    ('preset = "ci-small"\n[volume]\nmin_mm = [0, 0]\nmax_mm = [1, 1, 1]',
     r"s\.toml: volume\.min_mm must be an array of shape \(3\), got shape \(2,\)"),
    ('preset = "ci-small"\n[volume]\nmin_mm = [0, 0, true]\nmax_mm = [1, 1, 1]',
     r"s\.toml: volume\.min_mm must be an array of numbers of shape \(3\), got \[0, 0, True\] \(list\)"),
    ("n_frames = 5", r"s\.toml: missing key cameras"),
    ('preset = "ci-small"\nworld_frame = "camera:cam9"',
     r"s\.toml: world_frame must be \"origin\" or \"camera:<name>\" with a camera of the rig \(cam0, cam1, cam2, "
     r"cam3\), got 'camera:cam9' \(str\)"),
    ("n_frames = [", r"s\.toml: invalid TOML"),
])
def test_bad_toml_names_the_key_and_the_value(text, message):
    """One wrong key or value at a time; the ValueError names the source, the key and the value."""
    with pytest.raises(ValueError, match=message):
        render_scene_from_toml(text, "s.toml")


def _with_camera(**changes):
    cam = {"name": '"c0"', "width": "640", "height": "480", "focal_px": "600", "position_mm": "[2000, 0, 1000]",
           "look_at_mm": "[0, 0, 1000]"}
    cam.update(changes)
    body = "\n".join(f"{k} = {v}" for k, v in cam.items() if v is not None)
    return f"[volume]\nmin_mm = [-100, -100, 900]\nmax_mm = [100, 100, 1100]\n[[cameras]]\n{body}\n"


@pytest.mark.parametrize("changes, message", [
    ({"focal_px": "-5"}, r"cameras\[0\]\.focal_px must be a positive number, got -5 \(int\)"),
    ({"width": "640.5"}, r"cameras\[0\]\.width must be an integer >= 1, got 640\.5 \(float\)"),
    ({"width": "true"}, r"cameras\[0\]\.width must be an integer >= 1, got True \(bool\)"),
    ({"height": None}, r"missing key cameras\[0\]\.height"),
    ({"lens": '"wide"'}, r"cameras\[0\]\.lens: unknown key"),
    ({"dist": "[0.1, 0]"}, r"cameras\[0\]\.dist must be an array of shape \(5\), got shape \(2,\)"),
    ({"name": '""'}, r"cameras\[0\]\.name must be a non-empty string, got '' \(str\)"),
    ({"name": '"../cam"'}, r"cameras\[0\]\.name must be a folder name: .*, got '\.\./cam' \(str\)"),
    ({"name": '"ground_truth"'}, r"cameras\[0\]\.name must be a folder name: .*, got 'ground_truth' \(str\)"),
    ({"fx_px": "600"}, r"cameras\[0\] must give either focal_px or fx_px and fy_px, not both"),
    ({"look_at_mm": "[2000, 0, 1000]"},
     r"cameras\[0\]\.look_at_mm must be different from cameras\[0\]\.position_mm, got \[2000, 0, 1000\]"),
    ({"up": "[1, 0, 0]"}, r"cameras\[0\]\.up must be a direction not parallel to cameras\[0\]\.look_at_mm - "
                          r"cameras\[0\]\.position_mm, got \[1\.0, 0\.0, 0\.0\]"),
    ({"position_mm": None, "look_at_mm": None, "R": "[[1, 0, 0], [0, 1, 0], [0, 0, 2]]", "t_mm": "[0, 0, 1]"},
     r"cameras\[0\]\.R must be a rotation matrix \(\|R\^T R - I\| <= 1e-06, det > 0\), got one with "
     r"\|R\^T R - I\| = 3\.00e\+00, det = 2\.000"),
    ({"position_mm": None, "look_at_mm": None, "R": "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"},
     r"missing key cameras\[0\]\.t_mm"),
])
def test_bad_camera_names_the_key_and_the_value(changes, message):
    with pytest.raises(ValueError, match=r"cam\.toml: " + message):
        render_scene_from_toml(_with_camera(**changes), "cam.toml")


def test_duplicate_camera_names_are_refused():
    text = _with_camera() + "[[cameras]]\n" + _with_camera().split("[[cameras]]\n")[1]
    with pytest.raises(ValueError, match=r"dup\.toml: cameras\[1\]\.name must be unique \(cameras\[0\] has it too\), "
                                         r"got 'c0' \(str\)"):
        render_scene_from_toml(text, "dup.toml")


def test_load_render_scene_reads_files_and_presets(tmp_path):
    """A .toml path is read (its stem names an unnamed scene); a missing file or unknown name is a
    ValueError naming it."""
    path = tmp_path / "myrig.toml"
    path.write_text(_with_camera())
    assert load_render_scene(path).name == "myrig"
    assert load_render_scene("ci-small").name == "ci-small"
    with pytest.raises(ValueError, match="nope.toml: scene file not found"):
        load_render_scene(tmp_path / "nope.toml")
    with pytest.raises(ValueError, match="unknown render preset 'bogus'"):
        load_render_scene("bogus")
