"""The bundle adjustment of OpenCV's fisheye model: residuals, Jacobian, the fit, the start.

Measured values are in each test's docstring; the bounds sit above them by the margin stated.
"""

import dataclasses

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_problem import pack, reprojection_errors
from wandcal.calib.camera import Camera, Intrinsics, Rig
from wandcal.calib.evaluate import rig_in_camera_frame
from wandcal.calib.lens_models import fisheye_like
from wandcal.calib.projection import normalize_pixels, project_points
from wandcal.bench.bundle import fisheye_ring, perturbed_rig
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed

from .conftest import jacobian_column_error, relative_rig_errors, true_state_problem



def _worst_errors(rig, truth):
    from wandcal.calib.evaluate import compare_rigs

    e = compare_rigs(rig_in_camera_frame(rig, "cam0"), truth)
    return max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)


@pytest.mark.parametrize("radius_mm", [0.0, 40.0])
def test_jacobian_of_a_mixed_rig_matches_central_differences(radius_mm):
    """Two fisheye and two pinhole cameras, model "full" (a fisheye camera's unused eighth slot
    held), off the optimum, markers as points and as 40 mm spheres: the analytic Jacobian matches
    central differences to 1e-5 of each column's largest entry (measured 1.5e-7 and 1.4e-7, the
    differences' truncation error), and a fisheye camera has no eighth intrinsic column."""
    _, problem = true_state_problem(fisheye_ring(which=(0, 2)), marker_radius_mm=radius_mm)
    assert np.all(problem.cam_cols[[0, 2], 13] == -1) and np.all(problem.cam_cols[[1, 3], 13] >= 0)
    x = pack(problem) + np.random.default_rng(1).normal(0.0, 1e-2, problem.n_params)
    rel, _, _ = jacobian_column_error(problem, x)
    assert rel < 1e-5, f"Jacobian column error {rel:.2e} (relative)"


def test_residuals_are_opencv_fisheye_projections():
    """At the true state the residuals are the observations' noise: the problem's prediction is
    calib.projection's fisheye projection (exact to 1e-9 px; measured 1.1e-13)."""
    scene = fisheye_ring()
    sess, problem = true_state_problem(scene)
    predicted = problem.uv + reprojection_errors(problem, pack(problem)).reshape(problem.uv.shape)
    noise_free = generate_observations(scene, 20, 0.0, np.random.default_rng(0))
    exact = noise_free.obs.uv[problem.obs_cam, problem.sample_index[problem.obs_sample]]
    assert np.abs(predicted - exact).max() < 1e-9


def test_noise_free_fisheye_round_trip_is_exact():
    """sigma = 0, 300 samples, a pinhole start (3 % focal, 1 deg, 20 mm, pp at the centre, no
    distortion) converted by fisheye_like, ``intrinsics="fisheye"``: every camera's focal, pose,
    pp and k1..k4 come back to <= 1e-6 relative (measured 9.0e-9, where the solves stop: their
    tolerance, as the pinhole round trip's 1.4e-9)."""
    scene = fisheye_ring()
    sess = generate_observations(scene, 300, 0.0, np.random.default_rng(3))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    res = bundle_adjust(sess.obs, perturbed_rig(truth, np.random.default_rng(4)), scene.wand,
                        BundleConfig(intrinsics="fisheye"))
    assert res.model == "fisheye" and res.success and not res.rejected
    assert all(c.intrinsics.is_fisheye for c in res.rig.cameras)
    assert relative_rig_errors(res.rig, truth) < 1e-6
    assert set(res.uncertainties["cam1"]) >= {"k1", "k2", "k3", "k4"} and "p1" not in res.uncertainties["cam1"]


def test_a_mixed_rig_keeps_each_cameras_model():
    """Known fisheye intrinsics on two cameras (the initial rig's), pinholes elsewhere, model
    "full", sigma 0 from the truth with the poses perturbed: each camera comes back in its own
    model to <= 1e-6 relative (measured 1.1e-8)."""
    scene = fisheye_ring(which=(1, 3))
    sess = generate_observations(scene, 300, 0.0, np.random.default_rng(5))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(6), focal_sd=0.0)
    start = Rig(tuple(Camera(c.name, c.width, c.height, t.intrinsics, c.pose) for c, t in zip(start.cameras, truth.cameras)),
                start.world_frame)
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="full"))
    assert [c.intrinsics.model for c in res.rig.cameras] == ["pinhole", "fisheye", "pinhole", "fisheye"]
    assert relative_rig_errors(res.rig, truth) < 1e-6


@pytest.mark.parametrize("f_px, dist", [(800.0, [0.0] * 5), (420.0, [0.0] * 5), (600.0, [-0.1, 0.02, 0.0, 0.0, 0.0])])
def test_fisheye_like_follows_the_pinhole_over_the_image(f_px, dist):
    """The fisheye camera nearest a pinhole one (1024 x 768) projects every ray the pinhole's
    image shows within 0.1 px of it (measured: f 800 undistorted, 39 deg at the corner, 0.0005 px;
    f 420 undistorted, 57 deg, 0.045 px; f 600 with k1 -0.1, k2 0.02, 50 deg, 0.062 px): a start as
    good as the pinhole's (a start is undistorted). Not bounded here: a strongly distorted pinhole
    (k1 -0.25, k2 0.08 at 57-63 deg) is followed to only 2-6 px at the corners, its tan-power terms
    beyond what four odd powers of theta follow. A fisheye camera is returned as it is."""
    cam = Camera("c", 1024, 768, Intrinsics(f_px, f_px, 515.0, 380.0, dist), perturbed_rig(
        ring_aimed(2).rig, np.random.default_rng(0)).cameras[0].pose)
    fish = fisheye_like(cam)
    assert fish.intrinsics.is_fisheye and fish.intrinsics.fx == f_px and fisheye_like(fish) is fish
    u, v = np.meshgrid(np.linspace(-0.5, 1023.5, 41), np.linspace(-0.5, 767.5, 31))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    xy = normalize_pixels(uv, cam.intrinsics)
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    pose = cam.pose
    X = (rays - pose.t) @ pose.R  # points on those rays, in the world
    back, _ = project_points(X, fish.intrinsics, pose)
    assert np.abs(back - uv).max() < 0.1


def test_central_views_keeps_the_views_near_the_image_centre():
    """A view stays only if every marker it shows lies within ``radius`` x half the smaller side
    of the centre; a view with a marker beyond goes whole (its other markers too)."""
    from wandcal.calib.camera import CameraSpec
    from wandcal.calib.lens_models import central_views
    from wandcal.calib.observations import WandObservations

    c = np.array([(640 - 1) / 2, (480 - 1) / 2])
    inside, edge = c + [0.0, 143.0], c + [145.0, 0.0]  # 0.6 x 240 = 144 px
    uv = np.full((1, 3, 3, 2), np.nan)
    uv[0, 0] = [c, inside, c]  # every marker inside: kept
    uv[0, 1] = [c, edge, c]  # one marker beyond: the view goes
    uv[0, 2, 0], uv[0, 2, 2] = inside, c  # B not shown (2-marker layout): kept
    out = central_views(WandObservations(("cam0",), np.arange(3), uv), [CameraSpec("cam0", 640, 480)], 0.6)
    assert np.array_equal(np.isfinite(out.uv[0, :, :, 0]), [[True] * 3, [False] * 3, [True, False, True]])
    assert np.array_equal(out.uv[0, 0], uv[0, 0])


WIDE_FOCAL_PX = (300.0, 310.0, 290.0, 305.0)
"""The ring's focal lengths for the lens-family tests: 118-120 deg at the image's side edges, the
wand (in a 2 m cube) seen up to 55-68 deg off axis (90th percentile 41-43 deg), where a pinhole
model's k1, k2, k3 no longer follow a fisheye lens (held-out RMS 0.41-0.46 px vs 0.36-0.40 px at
sigma 0.3 px)."""


@pytest.mark.parametrize("which", [(0, 1, 2, 3), (0, 2)])
def test_auto_gives_the_fisheye_lenses_the_fisheye_model(which):
    """``auto`` on the ring (:data:`WIDE_FOCAL_PX`) with the fisheye lenses of ``which`` (the others
    radial-tangential), 400 samples at sigma 0.3 px, from a pinhole start (the truth's poses
    perturbed, pp at the centre, no distortion): every camera gets its own lens family (measured,
    held-out RMS pinhole / fisheye px: all fisheye 0.446 / 0.384 ... 0.462 / 0.396; on (0, 2) the
    pinhole lenses 0.413 / 0.405 and 0.401 / 0.393 in the all-fisheye fit, better wand poses, but
    0.394 and 0.386 in the mixed fit), the report's per-camera held-out RMS says why, and the rig
    is as good as with the true lens families (worst camera within 1.25x of each error)."""
    scene = fisheye_ring(which, focal_px=WIDE_FOCAL_PX)
    scene = dataclasses.replace(scene, box_min_mm=np.full(3, -1000.0), box_max_mm=np.full(3, 1000.0))
    sess = generate_observations(scene, 400, 0.3, np.random.default_rng(11))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(12), focal_sd=0.01, rot_sd_deg=0.3, pos_sd_mm=5.0)
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    models = [c.intrinsics.model for c in res.rig.cameras]
    assert models == ["fisheye" if k in which else "pinhole" for k in range(4)], (models, res.lens_families)
    assert res.model == ("fisheye" if len(which) == 4 else "full")
    assert "full" in res.model_scores  # fisheye here only 0.86 of the pinhole's RMS: no early stop (EARLY_RATIO)
    for k, name in enumerate(truth.names):
        fam = res.lens_families[name]
        assert fam["model"] == models[k] and ("mixed_px" in fam) == (len(which) < 4), fam
        if k in which:
            assert fam["fisheye_px"] < 0.95 * fam["pinhole_px"], fam
        else:
            assert fam["fisheye_px"] >= 0.98 * fam.get("mixed_px", fam["pinhole_px"]), fam
    # the true families, known: every camera's own model from the start
    known = Rig(tuple(Camera(c.name, c.width, c.height, Intrinsics(c.intrinsics.fx, c.intrinsics.fy, c.intrinsics.cx,
                                                                   c.intrinsics.cy, None, t.intrinsics.model), c.pose)
                      for c, t in zip(start.cameras, truth.cameras)), start.world_frame)
    ref = bundle_adjust(sess.obs, known, scene.wand, BundleConfig(intrinsics="full"))
    e_auto, e_true = np.array(_worst_errors(res.rig, truth)), np.array(_worst_errors(ref.rig, truth))
    assert np.all(e_auto <= 1.25 * e_true), (e_auto, e_true)


def test_fisheye_distortion_derivatives_from_the_axis_to_85_degrees():
    """calib.bundle_lens's fisheye derivatives by the point and by k1..k4 against central
    differences (step 1e-7) at 0 to 85 deg off axis, the series branch near the axis (r < 1e-4)
    included: within 1e-7 (measured 2.4e-9, the differences' own error); the values equal
    calib.projection's fisheye projection to 1e-12."""
    from wandcal.calib.bundle_lens import distortion
    from wandcal.calib.projection import distort_normalized

    rng = np.random.default_rng(0)
    theta = np.radians(np.concatenate([[1e-7, 1e-6, 3e-5], np.linspace(0.01, 85.0, 47)]))
    phi = rng.uniform(0.0, 2.0 * np.pi, theta.size)
    r = np.tan(theta)
    xn, yn = (r * np.cos(phi))[None, :], (r * np.sin(phi))[None, :]  # planar layout: one column a point
    dist = np.tile([0.05, -0.01, 0.002, -0.0005, 0.0], (theta.size, 1)).T
    fish = np.ones(theta.size, dtype=bool)
    xd, yd, D, dd = distortion(xn, yn, dist, fish, True, 4)
    ref = distort_normalized(np.stack([xn[0], yn[0]], axis=1), dist[:4, 0], "fisheye")
    assert np.abs(np.stack([xd[0], yd[0]], axis=1) - ref).max() < 1e-12
    h = 1e-7
    for i, (dx, dy) in enumerate([(h, 0.0), (0.0, h)]):
        xp, yp, _, _ = distortion(xn + dx, yn + dy, dist, fish, False, 0)
        xm, ym, _, _ = distortion(xn - dx, yn - dy, dist, fish, False, 0)
        assert np.abs((xp - xm) / (2 * h) - D[i]).max() < 1e-7
        assert np.abs((yp - ym) / (2 * h) - D[i + 1]).max() < 1e-7
    for j in range(4):
        up, down = dist.copy(), dist.copy()
        up[j] += h
        down[j] -= h
        xp, yp, _, _ = distortion(xn, yn, up, fish, False, 0)
        xm, ym, _, _ = distortion(xn, yn, down, fish, False, 0)
        assert np.abs((xp - xm) / (2 * h) - dd[j][0]).max() < 1e-7
        assert np.abs((yp - ym) / (2 * h) - dd[j][1]).max() < 1e-7


def test_the_fisheye_start_places_a_camera_that_sees_the_wand_only_off_centre(tmp_path):
    """The start of ``--intrinsics fisheye`` (stages.start ``fisheye``): cam3 sees the wand only
    off centre (39 views of 300, none within 0.6 of half the image's smaller side: the earlier
    central-views start left it out); the equidistant start places all four cameras, fisheye."""
    from wandcal.calib.lens_models import central_views
    from wandcal.calib.observations import WandObservations
    from wandcal.calib.paper import PaperConfig
    from wandcal.stages.cache import StageCache
    from wandcal.stages.start import run_start

    scene = dataclasses.replace(fisheye_ring(focal_px=WIDE_FOCAL_PX), box_min_mm=np.full(3, -1000.0),
                                box_max_mm=np.full(3, 1000.0))
    obs = generate_observations(scene, 300, 0.0, np.random.default_rng(3)).obs
    specs = [c.spec for c in scene.rig.cameras]
    uv = np.array(obs.uv)
    central = np.isfinite(central_views(obs, specs).uv[..., 0]).all(axis=-1)
    uv[3][central[3]] = np.nan  # cam3: only its views off centre
    obs = WandObservations(obs.camera_names, obs.frames, uv)
    assert not np.isfinite(central_views(obs, specs).uv[3]).any() and np.isfinite(uv[3]).all(axis=(1, 2)).sum() >= 30
    start = run_start(obs, specs, scene.wand, "cam0", "bundle", PaperConfig(), StageCache(tmp_path, enabled=False),
                      fisheye=True)
    assert list(start.paper.rig.names) == ["cam0", "cam1", "cam2", "cam3"] and not start.paper.graph.left_out
    assert all(cam.intrinsics.is_fisheye for cam in start.paper.rig.cameras)


def test_the_lens_family_needs_a_gain_above_the_solvers_floor():
    """bundle_family._better: a fisheye RMS 5 % or more below the pinhole's wins only where the
    gain also exceeds FAMILY_FLOOR_PX (1e-3 px): noise-free fits' 2.3e-6 vs 1e-9 px is no
    evidence; 0.30 vs 0.28 px is; NaN never wins."""
    from wandcal.calib.bundle_family import FAMILY_FLOOR_PX, _better

    floor = FAMILY_FLOOR_PX
    rms_p = np.array([2.3e-6, 0.30, 0.30, np.nan, 0.02, 0.02])
    rms_f = np.array([1.0e-9, 0.28, 0.29, 0.1, 0.02 - 1.5 * floor, 0.02 - 0.9 * floor])  # last: 4.5 % and under the floor
    np.testing.assert_array_equal(_better(rms_f, rms_p, 0.05), [False, True, False, False, True, False])
    np.testing.assert_array_equal(_better(rms_f, rms_p, 0.04), [False, True, False, False, True, False])


def test_auto_stops_after_f_pp_k2_on_a_clearly_fisheye_rig():
    """The wide preset's rig (8 fisheye lenses, 140-170 deg), 600 samples at sigma 0.5 px, from a
    pinhole start (the truth's poses and focals perturbed, pp at the centre, no distortion):
    ``f+pp+k2``'s fit leaves every camera's held-out RMS under the fisheye fit below EARLY_RATIO
    of its own (measured 0.11-0.18 on bench lens's seeds), so the choice stops there (model_scores
    holds f+pp+k2 alone: full, f+pp and f unfitted) and every camera is fisheye; the rig is
    within 1.25x of ``--intrinsics fisheye``'s from the same start (measured 1.000x)."""
    from wandcal.renders.preset_wide import wide

    scene = wide().scene
    sess = generate_observations(scene, 600, 0.5, np.random.default_rng(3))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    moved = perturbed_rig(truth, np.random.default_rng(4), focal_sd=0.02, rot_sd_deg=0.3, pos_sd_mm=10.0)
    start = Rig(tuple(Camera(c.name, c.width, c.height, Intrinsics.from_focal(c.intrinsics.f_px, c.width, c.height),
                             c.pose) for c in moved.cameras), moved.world_frame)
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert set(res.model_scores) == {"f+pp+k2"}, res.model_scores
    assert all(c.intrinsics.model == "fisheye" for c in res.rig.cameras)
    ref = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="fisheye"))
    e_auto, e_true = np.array(_worst_errors(res.rig, truth)), np.array(_worst_errors(ref.rig, truth))
    assert np.all(e_auto <= 1.25 * e_true), (e_auto, e_true)
