"""The resection's pose residuals and their analytic Jacobian (calib/resection.py)."""

import numpy as np
import pytest

from wandcal.calib.resection import pose_jacobian, pose_residuals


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
