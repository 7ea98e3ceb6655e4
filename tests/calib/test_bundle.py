"""wandcal.calib.bundle.bundle_adjust on the paper's simulations and on an aimed ring with distortion.

Errors are measured against the ground truth re-expressed in the reference camera's frame
(``rig_in_camera_frame(scene.rig, "cam0")``), camera by camera with ``compare_rigs``: focal
``100 |f / f_true - 1|`` (%), rotation angle of ``R^T R_true`` (deg), camera-centre distance (mm).
The "oracle" is the same bundle adjustment started from the ground truth: the floor the data
allow. Numbers quoted were measured on this machine (2 cores) on 2026-12-13.

Reference (six-camera rig, sigma = 0.5 px, 400 poses, default config, seeds 0-7): worst camera
0.054-0.135 % focal, 0.032-0.050 deg, 0.68-1.43 mm, every time within 1.02x of the oracle;
the paper's method on the same data 0.39-2.9 %, 0.58-1.55 deg, 14-33 mm. One default bundle
adjustment (auto model choice included) takes 0.3-0.9 s there (up to 2 s on a shared machine).
"""

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_problem import (build_problem, counted_errors, jacobian, jacobian_sparsity, pack,
                                  reprojection_errors, residuals)
from wandcal.calib.bundle_rounds import reject_threshold
from wandcal.calib.errors import CalibrationError
from wandcal.calib.evaluate import rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import calibrate_paper
from wandcal.calib.rejections import without_rejected
from wandcal.calib.rotations import rotvec_from_matrix
from wandcal.bench.bundle import (corrupt_observations, distorted_ring, distorted_ring3, honesty_z, perturbed_rig,
                                   rejection_scores, rms_errors, worst_errors)
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import Scene, ring_aimed, six_paper, stereo_paper

from .conftest import jacobian_column_error, true_state_problem


def _distorted_ring() -> Scene:
    """The bench's distorted ring (wandcal.bench.bundle) with focal lengths 700-1000 px."""
    return distorted_ring((700.0, 1000.0))


@pytest.fixture(scope="module")
def paper6():
    """Six-camera rig, sigma = 0.5 px, 400 poses, seed 0: the session, the paper's rig, the
    default bundle adjustment from it, and the oracle."""
    scene = six_paper()
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(0))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    paper = calibrate_paper(sess.obs, [c.spec for c in scene.rig.cameras], scene.wand, reference="cam0")
    ba = bundle_adjust(sess.obs, paper.rig, scene.wand)
    oracle = bundle_adjust(sess.obs, truth, scene.wand)
    return dict(scene=scene, sess=sess, truth=truth, paper=paper, ba=ba, oracle=oracle)


def test_config_is_validated():
    assert BundleConfig().intrinsics == "auto"
    for kwargs, word in [(dict(intrinsics="f+k1"), "intrinsics"), (dict(loss="l2"), "loss"),
                         (dict(loss_scale_px=0), "loss_scale_px"), (dict(max_rounds=0), "max_rounds"),
                         (dict(reject="yes"), "reject"), (dict(pp_prior_sigma_frac=-1), "pp_prior_sigma_frac"),
                         (dict(holdout_fraction=1.0), "holdout_fraction"), (dict(solver="ceres"), "solver"),
                         (dict(jacobian="cs"), "jacobian"), (dict(max_iterations=2.5), "max_iterations")]:
        with pytest.raises(ValueError, match=word):
            BundleConfig(**kwargs)


def _true_state_problem(marker_mask=None, marker_radius_mm=0.0):
    """Four distorted aimed cameras (every distortion term nonzero), 20 samples, the true state,
    model "full" with a pp prior."""
    return true_state_problem(_jacobian_ring(), marker_mask=marker_mask, marker_radius_mm=marker_radius_mm)


def _jacobian_ring():
    return ring_aimed(4, 1500.0, 750.0, pp_offset_px=[10.0, -5.0], dist=[0.1, -0.05, 0.001, -0.002, 0.01])


@pytest.mark.parametrize("marker_radius_mm", [0.0, 40.0])
def test_analytic_jacobian_matches_central_differences(marker_radius_mm):
    """Ring with every distortion term nonzero, model "full", state off the optimum, markers as
    points and as spheres (40 mm: a large radius, so that its terms show): the analytic
    Jacobian matches central differences (step 1e-6 relative) to 1e-5 of each column's largest
    entry (measured 1.8e-7, the differences' own truncation error); the finite-difference
    sparsity pattern covers every nonzero."""
    _, problem = _true_state_problem(marker_radius_mm=marker_radius_mm)
    x = pack(problem) + np.random.default_rng(1).normal(0.0, 1e-2, problem.n_params)
    rel, J, Jn = jacobian_column_error(problem, x)
    assert rel < 1e-5, f"Jacobian column error {rel:.2e} (relative)"
    pattern = jacobian_sparsity(problem).toarray() > 0
    assert np.all(pattern[np.abs(Jn) > 1e-9]), "a nonzero derivative lies outside the sparsity pattern"


def test_masked_markers_leave_residuals_and_jacobian():
    """A marker the problem's marker_mask leaves out: its two residuals and Jacobian rows are
    exactly zero whatever its pixels, every other row is the unmasked problem's, and the counted
    errors are the other markers'."""
    sess, full = _true_state_problem()
    mask = np.ones(sess.obs.uv.shape[:3], dtype=bool)
    mask[1, 3, 0] = mask[2, 7, 1] = mask[0, 12, 2] = False
    _, masked = _true_state_problem(mask)
    assert masked.marker_mask is not None and masked.n_markers == 3 * full.n_obs - 3 and full.marker_mask is None
    x = pack(full) + np.random.default_rng(1).normal(0.0, 1e-3, full.n_params)
    rows = np.repeat(masked.marker_mask.ravel(), 2)  # reprojection rows that count
    n_rep = 6 * full.n_obs
    r0, r1 = residuals(full, x), residuals(masked, x)
    J0, J1 = jacobian(full, x).toarray(), jacobian(masked, x).toarray()
    assert np.array_equal(r1[:n_rep][rows], r0[:n_rep][rows]) and np.all(r1[:n_rep][~rows] == 0.0)
    assert np.array_equal(r1[n_rep:], r0[n_rep:])
    assert np.array_equal(J1[:n_rep][rows], J0[:n_rep][rows]) and np.all(J1[:n_rep][~rows] == 0.0)
    err = reprojection_errors(masked, x)
    assert counted_errors(masked, err).shape == (masked.n_markers, 2)
    moved = np.array(sess.obs.uv)
    moved[~mask] = 1e4  # the masked markers' pixels do not enter
    moved_problem = build_problem(masked.state, "full", 0, sess.obs.seen(), moved, sess.scene.wand,
                                  image_centers=np.tile([511.5, 383.5], (4, 1)), prior_weight=0.01, marker_mask=mask)
    assert np.array_equal(residuals(moved_problem, x), r1)


def test_rejection_threshold_grows_with_the_number_of_markers():
    """k = max(5, sqrt(2 ln(n / 0.5))): 5 sigma up to n = 0.5 exp(12.5) = 134,000 markers (the
    paper's rigs: 2,400 views, 7,200 markers), 5.58 sigma at 48 cameras x 20,000 samples (2.88
    million markers), where 5 sigma flags n exp(-12.5) = 10.8 good markers per round on average;
    the floor reject_floor_px still applies. Gaussian marker errors (sigma 1 px per coordinate,
    20 draws of 2.88 million) put 0.5 over the scaled threshold per draw on average (Poisson:
    the mean of 20 is within 0-1.6 with probability > 0.999), 10.8 over 5 sigma."""
    cfg = BundleConfig()
    assert reject_threshold(cfg, 1.0, 7_200) == 5.0
    assert reject_threshold(cfg, 1.0, 134_000) == 5.0
    n = 48 * 20_000 * 3
    k = reject_threshold(cfg, 1.0, n)
    assert abs(k - np.sqrt(2.0 * np.log(n / 0.5))) < 1e-12 and 5.57 < k < 5.59
    assert abs(n * np.exp(-0.5 * k * k) - 0.5) < 1e-9
    assert reject_threshold(cfg, 0.1, n) == cfg.reject_floor_px  # 0.56 px < the 2 px floor
    assert reject_threshold(BundleConfig(reject_false_flags=5.0), 1.0, n) < k
    rng = np.random.default_rng(0)
    over_k = over_5 = 0
    for _ in range(20):
        e2 = rng.chisquare(2, n)  # squared norm of a 2-D standard Gaussian
        over_k += int(np.sum(e2 > k * k))
        over_5 += int(np.sum(e2 > 25.0))
    assert over_k / 20 <= 1.6, f"{over_k / 20:.2f} good markers over {k:.2f} sigma per round"
    assert 8 < over_5 / 20 < 14, over_5 / 20
    with pytest.raises(ValueError, match="reject_false_flags"):
        BundleConfig(reject_false_flags=0.0)


def test_noise_free_round_trip_is_exact():
    """sigma = 0 from a perturbed start (3 % focal, 1 deg, 20 mm; pp at the centre, no
    distortion): the truth comes back to <= 1e-6 relative (focal, R entries, centre / its norm,
    pp / f, distortion coefficients). Measured: paper6 (model f) 1.5e-12, after one sample that
    started in the wrong depth basin was moved by the depth-flip re-seeding; the distorted ring
    with every pp and distortion term free (model full) 1.4e-9, reached only after the pp
    prior's weight has followed the noise estimate to ~0 (with a fixed weight the prior biased
    pp by 0.03 px)."""
    ring = _distorted_ring()
    for scene, model in [(six_paper(), "f"), (ring, "full")]:
        sess = generate_observations(scene, 200, 0.0, np.random.default_rng(3))
        truth = rig_in_camera_frame(scene.rig, "cam0")
        res = bundle_adjust(sess.obs, perturbed_rig(truth, np.random.default_rng(4)), scene.wand,
                            BundleConfig(intrinsics=model))
        assert res.model == model and not res.rejected and res.success
        for cam in res.rig.cameras:
            t = truth[cam.name]
            errs = [abs(cam.intrinsics.f_px / t.intrinsics.f_px - 1.0), np.abs(cam.pose.R - t.pose.R).max(),
                    np.linalg.norm(cam.pose.center - t.pose.center) / max(1.0, np.linalg.norm(t.pose.center)),
                    abs(cam.intrinsics.cx - t.intrinsics.cx) / t.intrinsics.fx,
                    abs(cam.intrinsics.cy - t.intrinsics.cy) / t.intrinsics.fy,
                    np.abs(cam.intrinsics.dist - t.intrinsics.dist).max()]
            assert max(errs) < 1e-6, f"{scene.name} {cam.name}: relative errors {np.array(errs)}"


def _sphere_image_session(scene, radius_mm: float, seed: int):
    """Noise-free observations of ``scene`` whose markers are spheres of ``radius_mm``: each
    marker at the centre of its sphere's image, as the renderer draws it
    (:func:`wandcal.renders.optics.sphere_images`), instead of the image of its centre."""
    from wandcal.renders.optics import sphere_images

    sess = generate_observations(scene, 200, 0.0, np.random.default_rng(seed))
    uv = np.array(sess.obs.uv)
    for k, cam in enumerate(scene.rig.cameras):
        name_k = sess.obs.index(cam.name)
        Xc = sess.markers_mm @ cam.pose.R.T + cam.pose.t
        seen = np.isfinite(uv[name_k, ..., 0])
        uv[name_k][seen] = sphere_images(cam, Xc[seen], radius_mm).center_px
    return sess, WandObservations(sess.obs.camera_names, sess.obs.frames, uv)


def test_sphere_images_round_trip():
    """Markers drawn as the renderer's sphere images (20 mm diameter), no noise, from a perturbed
    start: with ``marker_diameter_mm`` the truth comes back to <= 1e-9 relative (measured: camera
    centres 3e-13-2e-12 of their distance on paper6, 2e-11-5e-11 on the distorted ring; focal
    <= 1.4e-11); as points the camera centres are 8e-5-5.8e-4 of their distance off and the
    focal lengths 4e-5-3.6e-4 short (paper6's cameras stand 0.5-0.8 m from the wand)."""
    for scene, model in [(six_paper(), "f"), (_distorted_ring(), "full")]:
        truth = rig_in_camera_frame(scene.rig, "cam0")
        sess, obs = _sphere_image_session(scene, 10.0, 3)
        start = perturbed_rig(truth, np.random.default_rng(4))
        res = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics=model, marker_diameter_mm=20.0))
        points = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics=model))
        for cam, as_points in zip(res.rig.cameras, points.rig.cameras):
            t = truth[cam.name]
            if cam.name == "cam0":  # the reference, at the origin
                continue
            c = np.linalg.norm(t.pose.center)
            err = np.linalg.norm(cam.pose.center - t.pose.center) / c
            err_points = np.linalg.norm(as_points.pose.center - t.pose.center) / c
            assert err < 1e-9, f"{scene.name} {cam.name}: centre {err:.1e} of its distance off"
            assert 5e-5 < err_points < 1e-3, f"{scene.name} {cam.name}: as points {err_points:.1e}"
            assert abs(cam.intrinsics.f_px / t.intrinsics.f_px - 1.0) < 1e-9


def test_paper6_reaches_the_data_floor(paper6):
    """Six-camera rig, sigma = 0.5 px, 400 poses, started from calibrate_paper, default config.

    Measured (seed 0): worst camera 0.096 %, 0.037 deg, 0.89 mm, the oracle's to 1e-4; paper
    1.03 %, 0.84 deg, 32.9 mm. Bounds: the issue's 0.15 %, 0.07 deg, 2 mm (the worst of seeds
    0-7 was 0.135 %, 0.050 deg, 1.43 mm), within 1.25x of the oracle, >= 3x better than the
    paper on rotation and position (measured >= 14x over seeds 0-7). Auto picks "f": the
    cameras are ideal, and the score test at f's training fit leaves every richer model within
    its limit (seed 0: chi2 17.4 / 32.9 / 51.7 for f+pp / f+pp+k2 / full, limits 39.3 / 59.4 /
    86.3; the worst camera 16.0 of 29.6), so none is fitted (fitted, before the test, every
    richer model raised the held-out sigma: 0.4910 px for f, 0.4921-0.4976 px for the others;
    the rig is the same)."""
    ba, oracle, truth = paper6["ba"], paper6["oracle"], paper6["truth"]
    w, wo, wp = worst_errors(ba.rig, truth), worst_errors(oracle.rig, truth), worst_errors(paper6["paper"].rig, truth)
    assert ba.model == "f" and oracle.model == "f", (ba.model_scores, oracle.model_scores)
    assert set(ba.model_scores) == {"f"} and set(ba.model_tests) == {"f+pp", "f+pp+k2", "full"}, ba.model_tests
    assert all(t["chi2"] <= t["limit"] and t["camera_chi2"] <= t["camera_limit"] for t in ba.model_tests.values())
    assert w[0] < 0.15, f"worst focal error {w[0]:.3f} %"
    assert w[1] < 0.07, f"worst rotation error {w[1]:.3f} deg"
    assert w[2] < 2.0, f"worst position error {w[2]:.2f} mm"
    assert np.all(w <= 1.25 * wo), f"bundle {w} vs oracle {wo} (focal %, deg, mm)"
    assert np.all(w[1:] * 3.0 <= wp[1:]), f"bundle {w} vs paper {wp} (focal %, deg, mm)"
    assert ba.rig.world_frame == "camera:cam0" and ba.success


def test_result_contents(paper6):
    """Reference pose untouched, |AC| = 210 mm for every used sample, NaN elsewhere, the cost
    never rises within a round, one uncertainty entry per camera with zeros where fixed."""
    ba, sess, paper = paper6["ba"], paper6["sess"], paper6["paper"]
    ref, ref0 = ba.rig["cam0"].pose, paper.rig["cam0"].pose
    assert np.array_equal(ref.R, ref0.R) and np.array_equal(ref.t, ref0.t)
    used = np.all(np.isfinite(ba.wand_points), axis=(1, 2))
    assert ba.wand_points.shape == (sess.obs.n_samples, 3, 3) and used.sum() == ba.n_samples_used
    ac = np.linalg.norm(ba.wand_points[used, 2] - ba.wand_points[used, 0], axis=1)
    ab = np.linalg.norm(ba.wand_points[used, 1] - ba.wand_points[used, 0], axis=1)
    assert np.allclose(ac, 210.0, atol=1e-9) and np.allclose(ab, 70.0, atol=1e-9)
    start = 0
    for r in ba.rounds:
        n = r["n_iterations"]
        c = np.array(ba.costs[start:start + n])
        assert np.all(np.diff(c) <= 1e-9 * c[0]), f"cost rose within round {r['round']}"
        start += n
    assert start == len(ba.costs)
    assert set(ba.uncertainties) == set(ba.rig.names)
    u0, u1 = ba.uncertainties["cam0"], ba.uncertainties["cam1"]
    assert u0["position_mm"] == 0.0 and u0["rotation_deg"] == 0.0 and u0["f_px"] > 0
    assert u1["cx_px"] == 0.0 and u1["k1"] == 0.0  # model f holds them
    assert 0 < u1["rotation_deg"] < 0.1 and 0 < u1["position_mm"] < 3 and 0 < u1["f_px"] < 2
    assert 0.4 < ba.sigma_px < 0.6, f"noise estimate {ba.sigma_px:.3f} px for sigma = 0.5 px"


def test_distorted_ring_chooses_pp_and_radial_distortion():
    """Distorted ring (module constants), sigma = 0.5 px, 400 poses, started with pp at the
    centre and no distortion (3 % focal, 1 deg, 20 mm off). Auto must free pp and k1, k2:
    measured held-out sigma f 0.920, f+pp 0.825, f+pp+k2 0.497, full 0.498 px -> "f+pp+k2",
    seeds 0-4 alike. Errors equal the oracle's (model f+pp+k2 from the truth) to 1e-3
    (measured worst 0.10 %, 0.10 deg, 2.1 mm; seeds 0-4 up to 0.18 %, 0.13 deg, 5.4 mm);
    bound 1.25x. With pp held at the centre (model f) the poses are off by degrees and tens of
    mm (measured 3.2 deg, 100 mm; bounds 1 deg, 20 mm)."""
    scene = _distorted_ring()
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(0))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(50))
    res = bundle_adjust(sess.obs, start, scene.wand)
    assert res.model in ("f+pp+k2", "full"), res.model_scores
    oracle = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics="f+pp+k2"))
    w, wo = worst_errors(res.rig, truth), worst_errors(oracle.rig, truth)
    assert np.all(w <= 1.25 * wo), f"bundle {w} vs oracle {wo} (focal %, deg, mm)"
    for cam in res.rig.cameras:
        t = truth[cam.name]
        assert abs(cam.intrinsics.cx - t.intrinsics.cx) < 4 and abs(cam.intrinsics.cy - t.intrinsics.cy) < 4, cam.name
        assert abs(cam.intrinsics.dist[0] - t.intrinsics.dist[0]) < 0.02, cam.name
    naive = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="f"))
    wn = worst_errors(naive.rig, truth)
    assert wn[1] > 1.0 and wn[2] > 20.0, f"model f errors {wn} (focal %, deg, mm)"


@pytest.mark.parametrize("seed", [0, 1])
def test_corrupted_samples_are_found_and_do_not_matter(paper6, seed):
    """10 % of the samples corrupted in one camera (A/C swapped or a marker moved 20-100 px),
    six-camera rig, sigma = 0.5 px, started from calibrate_paper on the corrupted data.

    Every badly fitted sample is diagnosed by refitting its wand pose (cameras fixed) under each
    explanation: A/C-swapped views are repaired and kept, a view with one marker off keeps its
    other two markers (that marker alone is masked), a view off as a whole is dropped alone.
    Measured over seeds 0-11 (with whole-view dropping for a moved marker, in brackets): every
    corrupted view listed (recall 1.0), each with the right cause ("swapped", or "marker" with
    the moved marker); view-level precision 1.0 on every seed but 4 (0.976: one good view also
    flagged, where the paper's start was 15 %, 13 deg, 490 mm off) [0.75-0.87: the good view of a
    two-camera sample whose other view lost a marker went with it]. The RMS over cameras of the
    focal, rotation and position errors against the clean run, worst of the three, seeds 0-11:
    1.02, 1.00, 0.99, 1.06, 1.13, 1.01, 1.21, 1.14, 1.01, 0.98, 1.02, 1.02 [1.07, 1.04, 1.08, 1.11,
    1.07, 1.02, 1.27, 1.24, 1.14, 1.01, 1.06, 1.15]. Each is, within 3 % (to 1e-3 on 8 of the 12
    seeds), the fit of the clean data with exactly the moved markers masked, the floor: on seed 6
    that floor is itself 1.21 (focal RMS 0.038 -> 0.046 %: 24 of 7,200 markers lost). Against a
    run with the corrupted views removed whole: 0.68-1.08. Bounds: recall 1, right cause for
    >= 95 %, view, cause and sample precision >= 0.95, 0.8-1.2x clean (the issue's acceptance;
    seeds 0 and 1 here), <= 1.15x the whole-view removal."""
    scene, truth = paper6["scene"], paper6["truth"]
    if seed == 0:
        sess, clean = paper6["sess"], paper6["ba"]
    else:
        sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
        clean = bundle_adjust(sess.obs, calibrate_paper(sess.obs, [c.spec for c in scene.rig.cameras], scene.wand,
                                                        reference="cam0").rig, scene.wand)
    obs, bad, ideal_obs = corrupt_observations(sess.obs, np.random.default_rng(100 + seed))
    specs = [c.spec for c in scene.rig.cameras]
    start = calibrate_paper(obs, specs, scene.wand, reference="cam0").rig
    res = bundle_adjust(obs, start, scene.wand)
    ideal = bundle_adjust(ideal_obs, start, scene.wand)
    sc = rejection_scores(res.rejected, bad)
    listed = {(r["camera"], r["frame"]) for r in res.rejected}
    assert sc["recall"] == 1.0, f"corrupted views not listed: {sorted(bad.keys() - listed)}"
    assert sc["right_cause"] >= 0.95, f"{100 * sc['right_cause']:.0f} % of corrupted views with the right cause"
    assert sc["cause_precision"] >= 0.95 and sc["sample_precision"] >= 0.95, sc
    assert sc["precision"] >= 0.95, sc
    for r in res.rejected:
        assert {"camera", "frame", "residual_px", "reason", "threshold_px", "round"} <= r.keys(), r
        assert r["reason"] in ("swapped", "marker", "observation", "sample"), r
        assert (r["reason"] == "marker") == (r.get("marker") in ("A", "B", "C")), r
    ratio_clean = rms_errors(res.rig, truth) / rms_errors(clean.rig, truth)
    ratio_ideal = rms_errors(res.rig, truth) / rms_errors(ideal.rig, truth)
    assert np.all((0.8 <= ratio_clean) & (ratio_clean <= 1.2)), \
        f"corrupted / clean RMS errors {ratio_clean} (focal, rotation, position)"
    assert np.all(ratio_ideal <= 1.15), f"corrupted / ideal-removal RMS errors {ratio_ideal}"


def test_a_view_with_one_marker_moved_keeps_its_other_two(paper6):
    """Six-camera rig, seed 0, sigma = 0.5 px, model f from the truth: one marker (A, B, C in
    turn) moved 40-95 px in 12 views, six of them in samples that only two cameras see (a
    whole-view rejection would lose those samples). Every moved marker is listed as "marker"
    with its name and nothing else is; every view and sample stays in the solve, and every
    camera lands on the clean fit within a small fraction of its own standard deviation
    (measured at most 0.05 sigma focal, 0.06 sigma position, 0.06 sigma rotation; bound 0.2
    sigma); without_rejected blanks exactly the moved markers."""
    sess, truth, scene = paper6["sess"], paper6["truth"], paper6["scene"]
    seen = sess.obs.seen()
    n_views = seen.sum(axis=0)
    uv = np.array(sess.obs.uv)
    moved = {}
    for j, s in enumerate(np.r_[np.flatnonzero(n_views == 2)[:6], np.flatnonzero(n_views >= 3)[:6]]):
        k = np.flatnonzero(seen[:, s])[j % int(n_views[s])]
        uv[k, s, j % 3] += (40.0 + 5.0 * j) * np.array([np.cos(0.7 * j), np.sin(0.7 * j)])
        moved[(sess.obs.camera_names[k], int(sess.obs.frames[s]))] = "ABC"[j % 3]
    obs = WandObservations(sess.obs.camera_names, sess.obs.frames, uv)
    cfg = BundleConfig(intrinsics="f")
    clean = bundle_adjust(sess.obs, truth, scene.wand, cfg)
    res = bundle_adjust(obs, truth, scene.wand, cfg)
    assert {(r["camera"], r["frame"]): r["marker"] for r in res.rejected if r["reason"] == "marker"} == moved
    assert len(res.rejected) == len(moved), res.rejected
    assert res.n_observations == clean.n_observations and res.n_samples_used == clean.n_samples_used
    for cam in res.rig.cameras:
        c, u = clean.rig[cam.name], clean.uncertainties[cam.name]
        assert abs(cam.intrinsics.f_px - c.intrinsics.f_px) < 0.2 * u["f_px"], cam.name
        if u["position_mm"] > 0:
            assert np.linalg.norm(cam.pose.center - c.pose.center) < 0.2 * u["position_mm"], cam.name
            angle = np.degrees(np.linalg.norm(rotvec_from_matrix(cam.pose.R @ c.pose.R.T)))
            assert angle < 0.2 * u["rotation_deg"], cam.name
    used = without_rejected(obs, res.rejected)
    blank = ~np.isfinite(used.uv[..., 0]) & np.isfinite(obs.uv[..., 0])
    assert blank.sum() == len(moved)
    for (cam, frame), marker in moved.items():
        assert blank[obs.index(cam), list(obs.frames).index(frame), "ABC".index(marker)]


@pytest.mark.parametrize("scene_name,model", [("stereo", "f"), ("ring3", "f+pp+k2")])
def test_uncertainties_are_honest(scene_name, model):
    """20 seeds, 100 poses, sigma = 0.5 px, started from the truth, soft_l1 loss: the true error
    of every free parameter (f, cx, cy, k1, k2, rotation about each camera axis, centre along
    each world axis) divided by its standard deviation. Gaussian errors with honest sigmas put
    95.4 % within 2 sigma and give RMS z = 1. Measured: stereo (model f, 160 values) 93.8 %
    within 2 sigma, RMS z 1.04; three-camera distorted ring (f+pp+k2, 540 values) 94.8 %, 1.02.
    Bounds: >= 90 % within 2 sigma, RMS z in [0.8, 1.25] (sigmas too small fail the first,
    too large the second)."""
    scene = stereo_paper() if scene_name == "stereo" else distorted_ring3()
    z = honesty_z(scene, model, 20)
    within, rms = float(np.mean(z < 2.0)), float(np.sqrt(np.mean(z**2)))
    assert within >= 0.90, f"{scene_name}: {100 * within:.1f} % of {z.size} errors within 2 sigma"
    assert 0.8 <= rms <= 1.25, f"{scene_name}: RMS of error / sigma = {rms:.2f}"


@pytest.mark.parametrize("jac", ["analytic", "2-point"])
def test_scipy_least_squares_route_agrees(jac):
    """The least_squares route (trf, LSMR, x_scale="jac"; analytic Jacobian or finite differences
    over jac_sparsity) lands where the Schur-complement solver does. Stereo rig, 100 poses,
    sigma = 0.5 px, model f+pp: measured |df| 0.004 px, |dpp| 0.012 px, |dt| 0.008 mm (it stops
    at max_nfev = 200 a little short of the optimum); the parameters' own sigmas are ~0.5 px and
    ~0.5 mm. Bounds 0.05 px, 0.05 mm."""
    scene = stereo_paper()
    sess = generate_observations(scene, 100, 0.5, np.random.default_rng(0))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    a = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics="f+pp"))
    b = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics="f+pp", solver="scipy", jacobian=jac))
    for name in ("cam0", "cam1"):
        ia, ib = a.rig[name].intrinsics, b.rig[name].intrinsics
        assert abs(ia.f_px - ib.f_px) < 0.05 and abs(ia.cx - ib.cx) < 0.05 and abs(ia.cy - ib.cy) < 0.05, name
    assert np.linalg.norm(a.rig["cam1"].pose.t - b.rig["cam1"].pose.t) < 0.05


def test_bad_input_and_weak_data():
    scene = stereo_paper()
    sess = generate_observations(scene, 60, 0.5, np.random.default_rng(0))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    with pytest.raises(ValueError, match="cam1"):
        bundle_adjust(sess.obs.subset(["cam0"]), truth, scene.wand)
    with pytest.raises(ValueError, match="reference"):
        bundle_adjust(sess.obs, truth, scene.wand, reference="cam9")
    with pytest.raises(ValueError, match="config"):
        bundle_adjust(sess.obs, truth, scene.wand, config={"intrinsics": "f"})
    uv = np.array(sess.obs.uv)
    uv[1, 3:] = np.nan  # cam1 keeps 3 samples
    with pytest.raises(CalibrationError, match="cam1"):
        bundle_adjust(WandObservations(sess.obs.camera_names, sess.obs.frames, uv), truth, scene.wand,
                      BundleConfig(intrinsics="f"))


def test_a_camera_whose_focal_the_solve_drove_negative_is_named_not_a_value_error():
    """A camera too weakly seen can have its focal driven to zero or below by the solve (seen on
    a rendered 12-camera session whose cam4 saw the wand in 12 of 300 frames): that is data too
    weak to calibrate, a CalibrationError naming the camera and its views, never the
    ValueError of an invalid Intrinsics (which the command line would report as bad input)."""
    import dataclasses

    from wandcal.calib.bundle import _initial_state, _rig_from_state

    rig = stereo_paper().rig
    state = _initial_state(rig, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))
    assert _rig_from_state(rig, state, 0).cameras[1].intrinsics.fx == rig.cameras[1].intrinsics.fx
    for bad in (-1415.0, 0.0, np.nan):
        intr = state.intrinsics.copy()
        intr[1, 0] = bad
        with pytest.raises(CalibrationError, match=r"lost camera\(s\) cam1 \(focal .* px, 12 wand views\)"):
            _rig_from_state(rig, dataclasses.replace(state, intrinsics=intr), 0, n_views=np.array([300, 12]))
