"""The resection's pose residuals, their analytic Jacobian and the robust pose fit (calib/resection.py)."""

import numpy as np
import pytest

from wandcal.calib.resection import pose_jacobian, pose_residuals, robust_pose_fit


@pytest.mark.parametrize("free_focal", [False, True])
def test_pose_jacobian_matches_central_differences(free_focal):
    rng = np.random.default_rng(3)
    X = rng.uniform(-400, 400, (40, 3)) + [0, 0, 2500]
    p = np.r_[0.3, -0.2, 0.5, 40.0, -25.0, 300.0] if not free_focal else np.r_[0.3, -0.2, 0.5, 40.0, -25.0, 300.0,
                                                                             np.log(900.0)]
    f = None if free_focal else 900.0
    xc = pose_residuals(p, X, np.zeros((40, 2)), f).reshape(-1, 2) + rng.normal(0, 0.5, (40, 2))
    J = pose_jacobian(p, X, xc, f)
    num = np.empty_like(J)
    for k in range(p.size):
        h = 1e-6 * max(1.0, abs(p[k]))
        e = np.zeros(p.size)
        e[k] = h
        num[:, k] = (pose_residuals(p + e, X, xc, f) - pose_residuals(p - e, X, xc, f)) / (2 * h)
    # central differences of residuals of ~300 px magnitude: truncation ~h^2, rounding ~1e-16 * 300 / h ~ 3e-8
    scale = np.abs(num).max(axis=0)
    assert np.max(np.abs(J - num) / scale) < 1e-7


def test_pose_residuals_vanish_at_the_true_pose():
    rng = np.random.default_rng(4)
    X = rng.uniform(-400, 400, (30, 3)) + [0, 0, 2500]
    p = np.r_[0.1, 0.2, -0.3, 10.0, 5.0, 100.0]
    xc = pose_residuals(p, X, np.zeros((30, 2)), 1200.0).reshape(-1, 2)
    assert np.max(np.abs(pose_residuals(p, X, xc, 1200.0))) < 1e-9
    assert np.max(np.abs(pose_residuals(np.r_[p, np.log(1200.0)], X, xc, None))) < 1e-9


def _scene(rng, n=600, sigma=0.5, outliers=0.05):
    X = rng.uniform(-800, 800, (n, 3)) + [0, 0, 3000]
    p = np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 100, 3), np.log(800.0)]
    xc = pose_residuals(p, X, np.zeros((n, 2)), None).reshape(-1, 2)
    xc = xc + rng.normal(0, sigma, (n, 2))
    bad = rng.random(n) < outliers
    xc[bad] += rng.normal(0, 6.0, (bad.sum(), 2))
    return X, xc, p


def test_robust_pose_fit_is_exact_without_noise():
    """From a start 0.02 rad / 20 mm / 3 % off, noise-free pixels: the true pose and focal to
    1e-9 relative (rotation rad and log focal as they are, translation of the 3 m depth;
    measured 9e-12 rad, 1.0e-7 mm = 3.4e-11 of the depth, 3.7e-11)."""
    rng = np.random.default_rng(8)
    X, xc, p = _scene(rng, sigma=0.0, outliers=0.0)
    p0 = p + np.r_[rng.normal(0, 0.02, 3), rng.normal(0, 20, 3), 0.03]
    scale = np.r_[1.0, 1.0, 1.0, 3000.0, 3000.0, 3000.0, 1.0]
    got = robust_pose_fit(p0, X, xc, None, 10.0 / 3.0)
    assert np.abs((got - p) / scale).max() < 1e-9
    got6 = robust_pose_fit(p0[:6], X, xc, 800.0, 10.0 / 3.0)
    assert np.abs((got6 - p[:6]) / scale[:6]).max() < 1e-9


@pytest.mark.parametrize("seed", range(3))
def test_robust_pose_fit_reaches_scipys_soft_l1_minimum(seed):
    """0.5 px noise and 5 % outliers (6 px): the soft-L1 minimum scipy's least_squares finds
    (loss="soft_l1", the resection's former solver), to 1e-9 relative in cost (measured at most
    3e-12 over seeds 0-5) and 1e-3 in every parameter (rad, mm, log focal; measured at most
    3.7e-5: both stop at ftol 1e-8)."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(20 + seed)
    X, xc, p = _scene(rng)
    p0 = p + np.r_[rng.normal(0, 0.02, 3), rng.normal(0, 20, 3), 0.03]
    scale = 10.0 / 3.0
    want = least_squares(pose_residuals, p0, jac=pose_jacobian, loss="soft_l1", f_scale=scale, x_scale="jac",
                         args=(X, xc, None)).x
    got = robust_pose_fit(p0, X, xc, None, scale)

    def cost(q):
        return np.sum(np.sqrt(1 + (pose_residuals(q, X, xc, None) / scale) ** 2) - 1)

    assert abs(cost(got) / cost(want) - 1) < 1e-9
    assert np.abs(got - want).max() < 1e-3


def test_robust_pose_fit_names_a_bad_argument():
    rng = np.random.default_rng(9)
    X, xc, p = _scene(rng, n=50)
    for args, match in (((p[:6], X, xc, None, 1.0), "p0"), ((p, X, xc[:10], None, 1.0), "xc"),
                        ((p, X, xc, None, 0.0), "scale_px"), ((p[:6], X, xc, -5.0, 1.0), "f")):
        with pytest.raises(ValueError, match=match):
            robust_pose_fit(*args)
