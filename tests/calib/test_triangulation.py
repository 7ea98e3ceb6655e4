"""wandcal.calib.triangulation.triangulate_dlt on synthetic rigs with known points (H&Z sec. 12.2)."""

import numpy as np
import pytest

from wandcal.calib.camera import Intrinsics
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.calib.triangulation import adjugate4_symmetric, triangulate_dlt, triangulate_two_view
from wandcal.renders.scenes import look_at_pose


def _rig(rng, n_views, center_mm, distance_mm=1000.0):
    """(k, 3, 4) pixel projection matrices of cameras ~``distance_mm`` from ``center_mm``,
    above the horizon, aimed near it, focal lengths 600-1200 px."""
    P = []
    for _ in range(n_views):
        d = rng.normal(size=3)
        d[2] = 0.5 * abs(d[2])
        d /= np.linalg.norm(d)
        c = center_mm + d * distance_mm * rng.uniform(0.8, 1.2)
        pose = look_at_pose(c, center_mm + rng.normal(0.0, 30.0, 3), up=np.array([0.0, 0.0, 1.0]))
        P.append(Intrinsics.from_focal(rng.uniform(600, 1200), 1024, 768).K @ pose.P)
    return np.stack(P)


def _project(P, X):
    h = np.column_stack([X, np.ones(len(X))]) @ P.transpose(0, 2, 1)  # (k, n, 3)
    return h[..., :2] / h[..., 2:]


def _predicted_mean_sq_mm2(P, X, sigma_px):
    """First-order (Cramer-Rao) mean squared 3-D error of the ML triangulation, mm^2 per point:
    ``sigma^2 trace((J^T J)^-1)`` with J the (2k, 3) Jacobian of the pixels w.r.t. X."""
    Xh = np.column_stack([X, np.ones(len(X))])
    JtJ = np.zeros((len(X), 3, 3))
    for Pk in P:
        w = Xh @ Pk[2]
        for row in (0, 1):
            u = (Xh @ Pk[row]) / w
            J = (Pk[row, :3][None] - u[:, None] * Pk[2, :3][None]) / w[:, None]
            JtJ += J[:, :, None] * J[:, None, :]
    return sigma_px**2 * np.trace(np.linalg.inv(JtJ), axis1=1, axis2=2)


@pytest.mark.parametrize("n_views", [2, 3, 4, 5, 6])
def test_noise_free_points_are_recovered_exactly(n_views):
    """Noise-free pixels: every point back to 1e-9 mm at ~1 m range, with the world origin
    3.9 m away from the rig so that |t| is ~4000 mm. Measured 6e-13 to 4.4e-12 mm (2..6 views).
    Without the world conditioning (probe) the same draws give up to 5e-8 mm, so this bound
    also notices its loss.
    """
    rng = np.random.default_rng(40 + n_views)
    center = np.array([3000.0, -2000.0, 1500.0])
    P = _rig(rng, n_views, center)
    X = center + rng.uniform(-200, 200, (300, 3))
    got = triangulate_dlt(P, _project(P, X))
    err = np.linalg.norm(got - X, axis=1).max()
    assert err < 1e-9, f"{n_views} views: worst 3-D error {err:.2e} mm"


def test_missing_views_are_ignored_and_fewer_than_two_give_nan():
    """NaN marks a view that misses the point: points seen by >= 2 views stay exact (1e-9 mm;
    measured 6.8e-13 mm), points seen by 0 or 1 view come back NaN, whatever the other views'
    NaN pattern."""
    rng = np.random.default_rng(47)
    center = np.array([0.0, 0.0, 0.0])
    P = _rig(rng, 5, center)
    X = center + rng.uniform(-200, 200, (400, 3))
    uv = _project(P, X)
    n_seen = rng.integers(0, 6, size=400)
    for p in range(400):
        hidden = rng.permutation(5)[: 5 - n_seen[p]]
        uv[hidden, p] = np.nan
    # one coordinate NaN is enough to drop the view
    uv[0, n_seen == 5, 0] = np.nan
    n_seen[n_seen == 5] = 4
    got = triangulate_dlt(P, uv)
    ok = n_seen >= 2
    assert np.all(np.isnan(got[~ok])), "points seen by fewer than two views must be NaN"
    assert np.all(np.isfinite(got[ok]))
    err = np.linalg.norm(got[ok] - X[ok], axis=1).max()
    assert err < 1e-9, f"worst 3-D error with missing views {err:.2e} mm"


def test_two_view_wrapper_matches_dlt():
    rng = np.random.default_rng(48)
    P = _rig(rng, 2, np.zeros(3))
    X = rng.uniform(-200, 200, (50, 3))
    uv = _project(P, X)
    np.testing.assert_array_equal(triangulate_two_view(P[0], P[1], uv[0], uv[1]), triangulate_dlt(P, uv))


def test_normalised_coordinates_with_unit_translation():
    """The essential-matrix use: ``[I | 0]``, ``[R | t]`` with |t| = 1 and normalised
    coordinates; points ~3 units deep come back to 1e-10 (measured ~1e-15)."""
    rng = np.random.default_rng(49)
    R, t = matrix_from_rotvec([0.1, -0.4, 0.2]), np.array([0.8, 0.1, -0.2])
    t /= np.linalg.norm(t)
    Pn = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, t[:, None]])])
    X = rng.uniform(-0.7, 0.7, (50, 3)) + [0.0, 0.0, 3.0]
    got = triangulate_dlt(Pn, _project(Pn, X))
    assert np.abs(got - X).max() < 1e-10, f"worst error {np.abs(got - X).max():.2e} (units of |t|)"


def test_bad_shapes_are_rejected():
    P = np.zeros((2, 3, 4))
    with pytest.raises(ValueError, match=r"points_2d must be an array of shape \(2, n, 2\), got shape \(3, 5, 2\)"):
        triangulate_dlt(P, np.zeros((3, 5, 2)))
    with pytest.raises(ValueError, match=r"projections must be an array of shape \(n, 3, 4\)"):
        triangulate_dlt(np.zeros((2, 4, 4)), np.zeros((2, 5, 2)))


@pytest.mark.parametrize("seed", range(6))
def test_noisy_error_band_guards_world_conditioning(seed):
    """0.5 px noise, six views ~1 m from the points, mm translations of ~1000 mm (the world
    origin at the points' centre for even seeds, 3.9 m away for odd ones), 2000 points.

    Band on the RMS 3-D error relative to the first-order Cramer-Rao prediction of the optimal
    (ML) triangulation: 0.9 < ratio < 1.35.
    Measured (seeds 0-5): ratio 1.03-1.19, RMS 0.48-0.58 mm. With the world conditioning of
    triangulate_dlt replaced by the identity (a probe, not part of the suite) the same draws give
    ratios 1.47-2.93 and RMS 0.74-1.35 mm, so 1.35 fails if the conditioning is lost; below 0.9
    the DLT would beat the optimum, i.e. the noise did not reach it. The absolute band
    0.2-1.0 mm states the same measurement in mm, loose by ~2x each way.
    """
    rng = np.random.default_rng(100 + seed)
    center = np.zeros(3) if seed % 2 == 0 else np.array([3000.0, -2000.0, 1000.0])
    P = _rig(rng, 6, center)
    X = center + rng.uniform(-150, 150, (2000, 3))
    uv = _project(P, X) + rng.normal(0.0, 0.5, (6, 2000, 2))
    got = triangulate_dlt(P, uv)
    rms = float(np.sqrt(np.mean(np.sum((got - X) ** 2, axis=1))))
    pred = float(np.sqrt(np.mean(_predicted_mean_sq_mm2(P, X, 0.5))))
    ratio = rms / pred
    assert 0.9 < ratio < 1.35, f"RMS 3-D error {rms:.3f} mm is {ratio:.3f} x the ML prediction {pred:.3f} mm"
    assert 0.2 < rms < 1.0, f"RMS 3-D error {rms:.3f} mm outside 0.2-1.0 mm"


def test_symmetric_adjugate_is_det_times_inverse_and_exists_for_singular_matrices():
    """adjugate4_symmetric (entries first) against det(M) M^-1 of random symmetric matrices:
    within 1e-13 of the largest entry (measured 5.6e-16); a rank-3 PSD matrix (a noise-free
    DLT's M = A^T A) has the adjugate (product of the other eigenvalues) v v^T of its null vector
    v (measured 2e-16), which the inverse iteration of triangulate_dlt relies on; a sign or
    index slip in any one cofactor fails both."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(500, 4, 4))
    S = A + A.transpose(0, 2, 1)
    want = np.linalg.det(S)[:, None, None] * np.linalg.inv(S)
    got = adjugate4_symmetric(np.ascontiguousarray(S.transpose(1, 2, 0))).transpose(2, 0, 1)
    assert np.abs(got - want).max() < 1e-13 * np.abs(want).max()
    B = rng.normal(size=(200, 3, 4))
    M = B.transpose(0, 2, 1) @ B  # rank 3
    w, V = np.linalg.eigh(M)
    null = V[:, :, 0]
    want = np.prod(w[:, 1:], axis=1)[:, None, None] * null[:, :, None] * null[:, None, :]
    got = adjugate4_symmetric(np.ascontiguousarray(M.transpose(1, 2, 0))).transpose(2, 0, 1)
    assert np.abs(got - want).max() < 1e-12 * np.abs(want).max()
