"""The start of ``--intrinsics fisheye`` (calib.fisheye_start): equidistant guesses, the views kept,
the start chosen, and the bundle adjustment from it.

Measured values are in each test's docstring; the bounds sit above them by the margin stated.
"""

import dataclasses

import numpy as np
import pytest

from wandcal.bench.bundle import fisheye_ring
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.fisheye_start import calibrate_fisheye_start, equidistant_guess
from wandcal.calib.lens_models import views_within
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import PaperConfig
from wandcal.calib.projection import normalize_pixels
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed


def _worst(rig, truth):
    e = compare_rigs(rig_in_camera_frame(rig, "cam0"), rig_in_camera_frame(truth, "cam0"))
    return max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)


@pytest.mark.parametrize("hfov", [60.0, 150.0, 170.0])
def test_equidistant_guess_puts_the_side_edges_at_half_the_field(hfov):
    """The side edges (half the width from the image centre) undistort to rays ``hfov / 2`` off the
    axis (exact but for rounding: measured 2e-16 rad; bounded at 1e-12)."""
    intr = equidistant_guess(1280, 800, hfov)
    assert intr.is_fisheye and not np.any(intr.dist) and intr.fx == intr.fy
    assert np.allclose([intr.cx, intr.cy], [639.5, 399.5], rtol=0, atol=1e-12)
    uv = np.array([[intr.cx + 640.0, intr.cy], [intr.cx, intr.cy - 640.0], [intr.cx - 640.0, intr.cy]])
    theta = np.arctan(np.linalg.norm(normalize_pixels(uv, intr), axis=1))
    assert np.abs(theta - np.radians(hfov / 2)).max() < 1e-12


def test_views_within_drops_each_view_with_a_marker_past_the_angle():
    """A view stays only if every marker it shows lies within ``max_deg`` of the axis (for the
    equidistant guess ``theta = |uv - c| / f``; markers 0.01 px either side of 50 deg); a view with
    one marker beyond goes whole; a marker not shown (B of a 2-marker layout) does not count. A
    pixel past the model's inverse (here beyond 90 deg) counts as beyond."""
    intr = equidistant_guess(640, 480, 120.0)  # f = 320 / (pi / 3)
    c = np.array([intr.cx, intr.cy])
    r = np.radians(50.0) * intr.fx  # 50 deg off axis
    inside, beyond = c + [0.0, r - 0.01], c + [r + 0.01, 0.0]
    uv = np.full((1, 3, 3, 2), np.nan)
    uv[0, 0] = [c, inside, c]
    uv[0, 1] = [c, beyond, c]
    uv[0, 2, 0], uv[0, 2, 2] = inside, c
    out = views_within(WandObservations(("cam0",), np.arange(3), uv), {"cam0": intr}, 50.0)
    assert np.array_equal(np.isfinite(out.uv[0, :, :, 0]), [[True] * 3, [False] * 3, [True, False, True]])
    assert np.array_equal(out.uv[0, 0], uv[0, 0])
    past = uv.copy()
    past[0, 0, 1] = c + [np.radians(95.0) * intr.fx, 0.0]  # no ray: the equidistant inverse stops at 90 deg
    out = views_within(WandObservations(("cam0",), np.arange(3), past), {"cam0": intr}, 89.0)
    assert np.array_equal(np.isfinite(out.uv[0, :, 0, 0]), [False, True, True])


def _wide_ring(focal_px=(300.0, 310.0, 290.0, 305.0)):
    """The fisheye ring of calib/test_bundle_fisheye (118-120 deg at the side edges), the wand in a
    2 m cube: seen up to 55-68 deg off axis."""
    return dataclasses.replace(fisheye_ring(focal_px=focal_px), box_min_mm=np.full(3, -1000.0),
                               box_max_mm=np.full(3, 1000.0))


def test_fisheye_start_on_fisheye_lenses_starts_the_bundle_in_the_right_basin():
    """Four fisheye cameras, noise-free: the guesses are searched from the middle (150 deg, 15 px
    reprojection RMS, then 120: 22 px) towards the wider (180: 5.0 px, 210: 6.7 px), each placing
    all four cameras; the chosen one (180 deg: these 290-310 px lenses are 190-200 deg equidistant
    fields; measured start 12 % / 2.8 deg / 348 mm off) gives fisheye cameras, and the fisheye bundle adjustment from it reaches the
    truth (measured 2e-10 % / 2e-10 deg / 5e-9 mm; bounded at 1e-6 of each)."""
    scene = _wide_ring()
    obs = generate_observations(scene, 300, 0.0, np.random.default_rng(3)).obs
    specs = [c.spec for c in scene.rig.cameras]
    start = calibrate_fisheye_start(obs, specs, scene.wand, "cam0", PaperConfig(max_pair_samples=600))
    assert [t.label for t in start.trials] == [f"equidistant {h} deg" for h in (150, 120, 180, 210)]
    assert all(t.n_cameras == 4 for t in start.trials) and start.chosen == "equidistant 180 deg"
    assert list(start.paper.rig.names) == ["cam0", "cam1", "cam2", "cam3"]
    assert all(c.intrinsics.is_fisheye and not np.any(c.intrinsics.dist) for c in start.paper.rig.cameras)
    res = bundle_adjust(obs, start.paper.rig, scene.wand, BundleConfig(intrinsics="fisheye"), reference="cam0")
    assert max(_worst(res.rig, scene.rig)) < 1e-6


def test_fisheye_start_on_pinhole_lenses_keeps_the_pinhole_start():
    """Four narrow pinhole cameras (800-950 px on 1024 x 768: 57-65 deg) with radial distortion, sigma
    0.2 px: the guesses are better towards the narrow end (reprojection RMS 150 deg 134 px, 120 deg
    25 px, 90 deg 9.1 px, 60 deg 3.1 px: the wider ones not tried), the best is narrow, so the
    paper's pinhole start on the central views is scored too (2.5 px) and chosen: the start
    ``--intrinsics fisheye`` had before, and the fisheye bundle adjustment from it is the one from
    that start, to 1e-9 relative (measured identical: worst camera 0.17 % / 0.043 deg / 2.9 mm off
    the truth)."""
    from wandcal.calib.lens_models import central_views
    from wandcal.calib.paper import calibrate_paper

    scene = ring_aimed(4, 1500.0, 750.0, focal_px=[800.0, 850.0, 900.0, 950.0], pp_offset_px=[6.0, -4.0],
                       dist=[0.05, -0.01, 0.0, 0.0, 0.0])
    obs = generate_observations(scene, 300, 0.2, np.random.default_rng(5)).obs
    specs = [c.spec for c in scene.rig.cameras]
    config = PaperConfig(max_pair_samples=600)
    start = calibrate_fisheye_start(obs, specs, scene.wand, "cam0", config)
    assert [t.label for t in start.trials] == [f"equidistant {h} deg" for h in (150, 120, 90, 60)] + ["pinhole"]
    assert start.chosen == "pinhole"
    fit = BundleConfig(intrinsics="fisheye")
    res = bundle_adjust(obs, start.paper.rig, scene.wand, fit, reference="cam0")
    before = calibrate_paper(central_views(obs, specs), specs, scene.wand, "cam0", config).rig
    own = bundle_adjust(obs, before, scene.wand, fit, reference="cam0")
    got, want = np.array(_worst(res.rig, scene.rig)), np.array(_worst(own.rig, scene.rig))
    assert np.all(np.abs(got - want) <= 1e-9 * want) and np.all(got < [0.5, 0.2, 6.0])


def test_fisheye_start_keeps_known_cameras_and_refuses_when_no_pair_calibrates():
    """A known camera keeps its intrinsics in the start rig (the others guessed); observations that no
    pair shares give the paper's CalibrationError."""
    from wandcal.calib.errors import CalibrationError

    scene = _wide_ring()
    obs = generate_observations(scene, 200, 0.0, np.random.default_rng(4)).obs
    specs = [c.spec for c in scene.rig.cameras]
    known = {"cam1": scene.rig["cam1"].intrinsics}
    start = calibrate_fisheye_start(obs, specs, scene.wand, "cam0", PaperConfig(max_pair_samples=600), (180.0,),
                                    known=known)
    assert start.paper.rig["cam1"].intrinsics is known["cam1"]
    assert start.paper.rig["cam2"].intrinsics.f_px == pytest.approx(0.5 * 1024 / np.radians(90.0), rel=1e-12)
    lonely = np.full_like(obs.uv, np.nan)
    lonely[0] = obs.uv[0]
    with pytest.raises(CalibrationError):
        calibrate_fisheye_start(WandObservations(obs.camera_names, obs.frames, lonely), specs, scene.wand, "cam0",
                                PaperConfig())
