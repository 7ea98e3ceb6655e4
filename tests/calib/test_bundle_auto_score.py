"""The ``"auto"`` choice's score test at ``f``'s training fit (wandcal.calib.bundle_score)."""

import dataclasses

import numpy as np
import pytest

from wandcal.bench.bundle import perturbed_rig
from wandcal.calib import bundle_auto
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_auto import holdout_split
from wandcal.calib.bundle_problem import counted_errors
from wandcal.calib.bundle_rounds import solve
from wandcal.calib.bundle_score import noise_factor, score_test
from wandcal.calib.evaluate import rig_in_camera_frame
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed
from tests.calib.test_bundle_auto_wald import _captured_choice


def _ring(n_cams, n_samples, seed, pp=None, dist=None):
    """An aimed ring (1.5 m out, 0.75 m up), sigma 0.5 px, and a start near the truth (pp at the
    image centre, no distortion)."""
    scene = ring_aimed(n_cams, 1500.0, 750.0, pp_offset_px=pp, dist=dist)
    sess = generate_observations(scene, n_samples, 0.5, np.random.default_rng(seed))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(100 + seed), focal_sd=0.01, rot_sd_deg=0.3, pos_sd_mm=5.0)
    return scene, sess.obs, start


def _within(tests) -> bool:
    return all(t["chi2"] <= t["limit"] and t["camera_chi2"] <= t["camera_limit"] for t in tests.values())


def test_the_noise_factor_is_the_variance_for_the_linear_loss():
    r = np.random.default_rng(0).normal(0.0, 0.5, 10000)
    assert noise_factor("linear", r, 1.0, 100) == pytest.approx(np.sum(r**2) / 9900, rel=1e-12)


@pytest.mark.parametrize("loss,sigma", [("soft_l1", 0.5), ("soft_l1", 1.0), ("soft_l1", 1.5), ("huber", 1.0),
                                        ("cauchy", 1.0), ("arctan", 1.0)])
def test_the_noise_factor_makes_the_statistic_chi_square_under_a_robust_loss(loss, sigma):
    """The statistic as the score test forms it -- the score ``g = J^T (w r)`` (gradient weights),
    the normal matrix ``J^T diag(h) J`` (curvature weights, as the linearisation builds it), ``T
    = g^T S^-1 g / a`` -- on Gaussian residuals (loss scale 1 px) and random columns: the mean of T
    over 400 seeded draws is its degrees of freedom p = 8 to 10 % (measured 0.95-0.97 p; the
    mean's own spread is sqrt(2 p / 400) / p = 2.5 %). A noise factor from the exact curvature
    instead (``rho' + 2 z rho''`` everywhere, which the linearisation clips to ``rho'`` beyond ``z =
    1``) put it at 0.95 p (soft_l1 at 0.5 px), 0.79 p (soft_l1 at 1 px), 0.68 p (1.5 px), 0.72 p
    (huber), 0.64 p (cauchy), 0.46 p (arctan): a test looser than its limits say."""
    from wandcal.calib.bundle_solver import curvature_weights

    rng = np.random.default_rng(7)
    p, n = 8, 1500
    stats = []
    for _ in range(400):
        J = rng.normal(size=(n, p))
        r = rng.normal(0.0, sigma, n)
        w, h = curvature_weights(loss, r, 1.0)
        g = J.T @ (w * r)
        S = J.T @ (h[:, None] * J)
        stats.append(g @ np.linalg.solve(S, g) / noise_factor(loss, r, 1.0, 0))
    assert 0.9 * p < np.mean(stats) < 1.1 * p


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ideal_lenses_pass_the_score_test_and_only_f_is_fitted(seed):
    """Six ideal cameras, 300 samples, sigma 0.5 px: the extra intrinsics are pure noise, so
    each model's statistic is chi-square (measured over seeds 0-7: (chi2 - dof) / sqrt(2 dof)
    -1.15 ... 1.63, the worst camera's up to 4.02 for f+pp, every chi2 at most 0.56 of its
    limit). Bounds: -2.5 ... 3 (a two-sided band on a chi-square's z), 0.75 of the limit."""
    scene, obs, start = _ring(6, 300, seed)
    res = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert res.model == "f" and set(res.model_scores) == {"f"}, (res.model_scores, res.model_tests)
    assert set(res.model_tests) == {"f+pp", "f+pp+k2", "full"} and _within(res.model_tests)
    for model, t in res.model_tests.items():
        z = (t["chi2"] - t["dof"]) / np.sqrt(2.0 * t["dof"])
        assert -2.5 <= z <= 3.0 and t["chi2"] <= 0.75 * t["limit"], (model, t)


def test_a_principal_point_off_in_one_camera_fails_the_test(monkeypatch):
    """Twelve ideal cameras, cam6's principal point 10 px off, 400 samples: that camera's f+pp
    statistic is far beyond its limit (measured 154.5, limit 52.6; the whole model's 185.6 of
    94.3), so every model is fitted and the walk decides: f, as it chose before the test (held-out
    f 0.4974, f+pp 0.4969 px: 0.1 %, not consistent enough), and as with no test at all (f then
    fitted from f+pp's solution: its held-out sigma 1.8e-5 of itself away; bound 1e-4)."""
    scene, obs, start = _ring(12, 400, 0, pp=[[0.0, 0.0]] * 6 + [[10.0, 0.0]] + [[0.0, 0.0]] * 5)
    res = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    t = res.model_tests["f+pp"]
    assert t["camera"] == "cam6" and t["camera_chi2"] > 2.0 * t["camera_limit"], res.model_tests
    assert set(res.model_scores) == {"f", "f+pp", "f+pp+k2", "full"} and res.model == "f", res.model_scores
    # no test at all (a singular one: f fitted from f+pp's solution, as before the test): the same choice
    from wandcal.calib.bundle_score import ScoreTest

    monkeypatch.setattr(bundle_auto, "score_test", lambda *a: ScoreTest({}, {}, 0, True))
    off = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert off.model == res.model and set(off.model_scores) == set(res.model_scores)
    for model, score in res.model_scores.items():  # f's fit from the start instead: measured 1.8e-5 relative
        assert abs(off.model_scores[model] / score - 1.0) < 1e-4, (model, score, off.model_scores[model])


def test_radial_distortion_fails_the_test():
    """Twelve cameras with k1 = -0.05, 400 samples: f+pp+k2's statistic is beyond its limit
    (measured 555, limit 130), so the models are fitted, and the walk chooses f+pp+k2, as before
    the test (held-out f 0.5017, f+pp+k2 0.4969 px)."""
    dist = np.zeros((12, 5))
    dist[:, 0] = -0.05
    scene, obs, start = _ring(12, 400, 0, dist=dist)
    res = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    t = res.model_tests["f+pp+k2"]
    assert t["chi2"] > 2.0 * t["limit"], res.model_tests
    assert res.model == "f+pp+k2" and set(res.model_scores) == {"f", "f+pp", "f+pp+k2", "full"}, res.model_scores


def test_the_predicted_decrease_is_the_richer_fits(monkeypatch):
    """The score test's training-cost decrease ``0.5 a T`` against the real decrease of each richer
    model's fit from f's minimum (both solved to 1e-10; the cost of f's state counted in the richer
    model's problem, its pp prior included). Exact for a linear model; measured on the 12-camera
    ring with cam6's pp 10 px off, 400 samples: predicted / actual 0.995 (f+pp), 0.992, 0.986
    (full); on ideal lenses 0.975-0.980, with k1 -0.05 0.978-0.995. Bound 0.95-1.02."""
    scene, obs, start = _ring(12, 400, 0, pp=[[0.0, 0.0]] * 6 + [[10.0, 0.0]] + [[0.0, 0.0]] * 5)
    _, (setup, state, keep, sigma) = _captured_choice(monkeypatch, obs, start, scene.wand)
    train, _ = holdout_split(setup.config, keep)
    f_fit = solve(setup, state, "f", train, sigma, ftol=1e-10)
    test = score_test(setup, f_fit, train)
    a = noise_factor(setup.config.loss, counted_errors(f_fit.problem, f_fit.errors), setup.config.loss_scale_px,
                     f_fit.problem.n_params)
    for model in ("f+pp", "f+pp+k2", "full"):
        fitted = solve(setup, f_fit.state, model, train, f_fit.sigma_px, ftol=1e-10)
        at_f = solve(setup, f_fit.state, model, train, f_fit.sigma_px, max_iterations=0)
        actual = at_f.summary["initial_cost"] - fitted.summary["cost"]
        predicted = 0.5 * a * test.stats[model][0]
        assert 0.95 * actual <= predicted <= 1.02 * actual, (model, predicted, actual)


def test_passes_and_summary_of_a_score_test():
    """A singular linearisation (a camera whose extra intrinsics the data cannot determine) is no
    test: ``passes`` is False (the models are fitted, as before the test); otherwise every model's
    and every camera's statistic must be within its limit, and the summary names the camera
    nearest its limit."""
    from wandcal.calib.bundle_score import ScoreTest

    t = ScoreTest({}, {}, 1000, True)
    assert not t.passes(bundle_auto.SCORE_K, bundle_auto.AUTO_MIN_GAIN)
    ok = ScoreTest({"f+pp": (3.0, 4)}, {"f+pp": np.array([[1.0, 2], [2.0, 2]])}, 1000, False)
    assert ok.passes(4.0, 0.001)
    # one camera beyond p + 4 sqrt(2p) + 2 min_gain n_dof = 2 + 8 + 2 = 12
    far = dataclasses.replace(ok, cameras={"f+pp": np.array([[1.0, 2], [12.5, 2]])})
    assert not far.passes(4.0, 0.001) and far.summary(("a", "b"), 4.0, 0.001)["f+pp"]["camera"] == "b"


@pytest.mark.parametrize("distorted", [False, True])
def test_background_points_count_in_the_score_test(distorted):
    """Four cameras, 200 samples and 300 background points (both at sigma 0.5 px), the points in
    f's fit and in the test's linearisation: ideal lenses pass (measured chi2 13.4 / 20.6 / 33.5 of
    limits 32.0 / 46.7 / 66.0), so only f is fitted; test_bundle_points' lenses (pp 10 px off,
    k1 0.1, -0.05) fail far (f+pp+k2 1847, limit 46.6), and the walk chooses f+pp+k2 as it did
    before the test (held-out f 0.555, f+pp+k2 0.503 px)."""
    from .test_bundle_points import _points, _scene

    scene = _scene() if distorted else ring_aimed(4, 1500.0, 750.0, focal_px=[800.0, 900.0, 1000.0, 850.0])
    rng = np.random.default_rng(0)
    sess = generate_observations(scene, 200, 0.5, rng)
    pts, _ = _points(scene, 300, 0.5, rng)
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(100), focal_sd=0.01, rot_sd_deg=0.3, pos_sd_mm=5.0)
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"), points=pts)
    if distorted:
        assert res.model_tests["f+pp+k2"]["chi2"] > 10 * res.model_tests["f+pp+k2"]["limit"], res.model_tests
        assert res.model == "f+pp+k2" and len(res.model_scores) == 4, res.model_scores
    else:
        assert res.model == "f" and set(res.model_scores) == {"f"} and _within(res.model_tests), res.model_tests
