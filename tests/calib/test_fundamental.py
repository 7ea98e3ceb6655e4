"""wandcal.calib.fundamental: 8-point F, epipoles, Sampson distance and grouped RANSAC on synthetic
pairs; the batched fit and Sampson distance against the single-set calls.

Convention (METHOD.md): ``x_j^T F x_i = 0``, ``F e_i = 0``, ``F^T e_j = 0``.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from wandcal.calib.errors import CalibrationError
from wandcal.calib.fundamental import (
    LIFTED_ENTRIES,
    epipolar_rows,
    epipoles,
    fit_epipolar_batch,
    fundamental_8point,
    fundamental_ransac,
    hartley_normalization,
    homogeneous,
    lift_points,
    normalize_points,
    sampson_distance,
    sampson_distance_batch,
)
from wandcal.calib.rotations import cross_matrix, matrix_from_rotvec
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import stereo_paper


def _random_pair(rng):
    """K_i, K_j (px, principal points near 1024 x 768 centres), j_from_i (R, t in mm)."""
    K = []
    for _ in range(2):
        f = rng.uniform(500, 1500)
        K.append(np.array([[f, 0.0, rng.uniform(480, 540)], [0.0, f, rng.uniform(350, 410)], [0.0, 0.0, 1.0]]))
    R = matrix_from_rotvec(rng.normal(size=3) * 0.4)
    t = rng.normal(size=3)
    t = t / np.linalg.norm(t) * rng.uniform(300, 1500)
    return K[0], K[1], R, t


def _true_F(K_i, K_j, R, t):
    F = np.linalg.inv(K_j).T @ cross_matrix(t) @ R @ np.linalg.inv(K_i)
    return F / np.linalg.norm(F)


def _points_in_front(rng, R, t, n):
    """World = camera i: n points 1-3 m deep in camera i and in front of camera j."""
    out = []
    while len(out) < n:
        m = 4 * n
        X = np.column_stack([rng.uniform(-800, 800, m), rng.uniform(-600, 600, m), rng.uniform(1000, 3000, m)])
        out.extend(X[(X @ R.T + t)[:, 2] > 100])
    return np.array(out[:n])


def _pix(K, R, t, X):
    h = (X @ R.T + t) @ K.T
    return h[:, :2] / h[:, 2:]


def _pair_points(rng, n):
    K_i, K_j, R, t = _random_pair(rng)
    X = _points_in_front(rng, R, t, n)
    return K_i, K_j, R, t, X, _pix(K_i, np.eye(3), np.zeros(3), X), _pix(K_j, R, t, X)


def _h(x):
    return np.column_stack([x, np.ones(len(x))])


# --- 8-point, noise-free -----------------------------------------------------------------------


@pytest.mark.parametrize("n_points", [9, 12, 30, 500])
def test_8point_noise_free_is_the_true_F(n_points):
    """Noise-free: the epipolar residual is 0 to 1e-9 relative, F is rank 2, unit norm, and
    equals the true ``K_j^-T [t]x R K_i^-1`` up to scale to 1e-9 (entry-wise, |F| = 1).
    Measured over these 20 pairs per size: residual <= 4e-17 relative, |F - F_true| <= 3e-14."""
    rng = np.random.default_rng(50 + n_points)
    for trial in range(20):
        K_i, K_j, R, t, _, x_i, x_j = _pair_points(rng, n_points)
        F = fundamental_8point(x_i, x_j)
        r = np.abs(np.sum(_h(x_j) * (_h(x_i) @ F.T), axis=1))
        rel = r / (np.linalg.norm(_h(x_j), axis=1) * np.linalg.norm(_h(x_i) @ F.T, axis=1).max())
        assert rel.max() < 1e-9, f"trial {trial}: epipolar residual {rel.max():.2e} (relative)"
        s = np.linalg.svd(F, compute_uv=False)
        assert s[2] < 1e-12 * s[0], f"trial {trial}: F not rank 2, singular values {s}"
        assert abs(np.linalg.norm(F) - 1.0) < 1e-12
        assert F.flat[np.argmax(np.abs(F))] > 0, "sign convention: largest-magnitude entry positive"
        F_true = _true_F(K_i, K_j, R, t)
        F_true *= np.sign(np.sum(F_true * F))
        err = np.abs(F - F_true).max()
        assert err < 1e-9, f"trial {trial}, {n_points} points: |F - F_true| = {err:.2e} (unit-norm F)"


def test_8point_with_exactly_eight_exact_points_is_the_true_F():
    """Eight generic noise-free correspondences determine F uniquely (the 1-D null space of the
    8 x 9 system): the result must be the true F to 1e-9, as for 9 or more points."""
    rng = np.random.default_rng(57)
    for trial in range(5):
        K_i, K_j, R, t, _, x_i, x_j = _pair_points(rng, 8)
        F = fundamental_8point(x_i, x_j)
        F_true = _true_F(K_i, K_j, R, t)
        F_true *= np.sign(np.sum(F_true * F))
        err = np.abs(F - F_true).max()
        assert err < 1e-9, f"trial {trial}, 8 points: |F - F_true| = {err:.2e} (unit-norm F)"


def test_epipoles_are_the_other_camera_centres():
    """``F e_i = 0``, ``F^T e_j = 0`` to 1e-12 (|F| = 1, |e| = 1) and e_i, e_j are the images of
    the other camera's centre (camera j's centre -R^T t in image i, camera i's centre t in image j)
    up to scale, to 1e-9."""
    rng = np.random.default_rng(58)
    for trial in range(20):
        K_i, K_j, R, t, _, x_i, x_j = _pair_points(rng, 50)
        F = fundamental_8point(x_i, x_j)
        e_i, e_j = epipoles(F)
        assert np.abs(F @ e_i).max() < 1e-12 and np.abs(F.T @ e_j).max() < 1e-12
        assert abs(np.linalg.norm(e_i) - 1) < 1e-12 and abs(np.linalg.norm(e_j) - 1) < 1e-12
        for got, true in ((e_i, K_i @ (-R.T @ t)), (e_j, K_j @ t)):
            true = true / np.linalg.norm(true)
            true *= np.sign(true @ got)
            assert np.abs(got - true).max() < 1e-9, f"trial {trial}: epipole {got} vs {true}"


def test_hartley_normalization_centres_and_scales():
    rng = np.random.default_rng(59)
    x = rng.uniform(0, 1000, (100, 2))
    T = hartley_normalization(x)
    y = x @ T[:2, :2].T + T[:2, 2]
    np.testing.assert_allclose(y.mean(axis=0), 0.0, atol=1e-12)
    assert abs(np.linalg.norm(y, axis=1).mean() - np.sqrt(2.0)) < 1e-12


# --- 8-point, too little or degenerate data ----------------------------------------------------


def test_8point_needs_eight_points():
    rng = np.random.default_rng(60)
    *_, x_i, x_j = _pair_points(rng, 7)
    with pytest.raises(CalibrationError, match="at least 8 correspondences, got 7"):
        fundamental_8point(x_i, x_j)


def test_8point_rejects_points_on_one_line():
    """All 3-D points on one line (as a wand held in one place would give): the images are
    collinear and related by a 1-D homography, which leaves F 6-fold undetermined."""
    rng = np.random.default_rng(61)
    K_i, K_j, R, t = _random_pair(rng)
    X = np.array([0.0, 0.0, 2000.0]) + np.linspace(-300, 300, 40)[:, None] * np.array([0.6, 0.3, 0.74])
    with pytest.raises(CalibrationError, match="degenerate"):
        fundamental_8point(_pix(K_i, np.eye(3), np.zeros(3), X), _pix(K_j, R, t, X))


def test_8point_rejects_identical_points():
    x_i = np.tile([[500.0, 400.0]], (20, 1))
    x_j = np.tile([[300.0, 200.0]], (20, 1))
    with pytest.raises(CalibrationError, match="degenerate"):
        fundamental_8point(x_i, x_j)


def test_8point_rejects_coplanar_points():
    """A planar scene (a homography between the views) leaves a 3-D family of F."""
    rng = np.random.default_rng(62)
    K_i, K_j, R, t = _random_pair(rng)
    X = np.column_stack([rng.uniform(-500, 500, 60), rng.uniform(-400, 400, 60), np.zeros(60)])
    X = X @ matrix_from_rotvec([0.3, 0.2, 0.0]).T + [0.0, 0.0, 2000.0]
    with pytest.raises(CalibrationError, match="degenerate"):
        fundamental_8point(_pix(K_i, np.eye(3), np.zeros(3), X), _pix(K_j, R, t, X))


def test_8point_rejects_bad_shapes_with_value_error():
    with pytest.raises(ValueError, match=r"x_i and x_j must be arrays of the same shape"):
        fundamental_8point(np.zeros((10, 2)), np.zeros((9, 2)))
    with pytest.raises(ValueError, match=r"x_i must be an array of shape \(n, 2\), got shape \(10, 3\)"):
        fundamental_8point(np.zeros((10, 3)), np.zeros((10, 3)))


# --- Sampson distance --------------------------------------------------------------------------


def _geometric_distance_px(F, x_i, x_j):
    """Brute force: min over the pencil of epipolar lines ``l_i`` through e_i (with ``l_j`` the
    corresponding line ``F q``) of ``sqrt(d(x_i, l_i)^2 + d(x_j, l_j)^2)`` -- the smallest total
    displacement that makes the pair exactly consistent (H&Z sec. 12.5)."""
    e_i, _ = epipoles(F)
    xi, xj = np.append(x_i, 1.0), np.append(x_j, 1.0)

    def cost(theta):
        theta = np.atleast_1d(theta)
        q = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
        l_i, l_j = np.cross(e_i, q), q @ F.T
        c = (l_i @ xi) ** 2 / (l_i[:, 0] ** 2 + l_i[:, 1] ** 2) + (l_j @ xj) ** 2 / (l_j[:, 0] ** 2 + l_j[:, 1] ** 2)
        return c if c.size > 1 else float(c[0])

    grid = np.linspace(0.0, np.pi, 20001)
    k = int(np.argmin(cost(grid)))
    res = minimize_scalar(cost, bounds=(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]),
                          method="bounded", options={"xatol": 1e-13})
    return float(np.sqrt(min(res.fun, cost(grid[k]))))


def test_sampson_distance_is_zero_on_exact_correspondences():
    """Exact correspondences and the true F: Sampson distance < 1e-9 px (measured 2.7e-13 px)."""
    rng = np.random.default_rng(63)
    K_i, K_j, R, t, _, x_i, x_j = _pair_points(rng, 200)
    d = sampson_distance(_true_F(K_i, K_j, R, t), x_i, x_j)
    assert d.shape == (200,) and d.max() < 1e-9, f"max Sampson distance {d.max():.2e} px"


def test_sampson_distance_matches_the_geometric_distance():
    """Points displaced by 0.1-10 px from exact correspondences: Sampson distance equals the
    brute-force geometric distance to 0.1 % relative.

    Sampson is the first-order approximation; its relative error grows with the displacement
    over the scale on which the epipolar pencil curves (distances to the epipoles, hundreds of px
    here). Measured over these 60 cases: worst relative difference 2.7e-4 (geometric distances
    0.01-8 px); 1e-3 leaves ~4x.
    """
    rng = np.random.default_rng(64)
    for trial in range(6):
        K_i, K_j, R, t, _, x_i, x_j = _pair_points(rng, 10)
        F = _true_F(K_i, K_j, R, t)
        for k in range(10):
            d = rng.normal(size=4)
            d *= 10.0 ** rng.uniform(-1, 1) / np.linalg.norm(d)
            a, b = x_i[k] + d[:2], x_j[k] + d[2:]
            s = sampson_distance(F, a[None], b[None])[0]
            g = _geometric_distance_px(F, a, b)
            assert abs(s - g) < 1e-3 * g, f"trial {trial}: Sampson {s:.6f} px vs geometric {g:.6f} px"


# --- RANSAC with wand groups -------------------------------------------------------------------


def _corrupt(rng, F, c_i, c_j, frac, min_visible_px):
    """Corrupt ``frac`` of the wand samples in camera j: half swap A and C, half move one marker
    20-100 px across its true epipolar line. Only samples whose corruption moves some point
    >= ``min_visible_px`` (true-F Sampson distance) off epipolar consistency are used: an error
    along the epipolar line is invisible to any F-based test."""
    n = c_i.shape[0]
    c_j = c_j.copy()
    bad = []
    for s in rng.permutation(n):
        if len(bad) >= int(round(frac * n)):
            break
        trial = c_j[s].copy()
        if len(bad) % 2 == 0:
            trial[[0, 2]] = trial[[2, 0]]
        else:
            m = rng.integers(3)
            line = F @ np.append(c_i[s, m], 1.0)
            normal = line[:2] / np.hypot(line[0], line[1])
            trial[m] += rng.choice([-1, 1]) * rng.uniform(20, 100) * normal
        if sampson_distance(F, c_i[s], trial).max() >= min_visible_px:
            c_j[s] = trial
            bad.append(s)
    return c_j, np.array(sorted(bad))


@pytest.mark.parametrize("seed", range(8))
def test_ransac_flags_every_outlier_group_and_no_clean_one(seed):
    """Stereo rig of sec. 4.1, 300 wand samples, sigma = 0.25 px, 20 % corrupted samples.

    Seeds 1, 3 and 6 are regression cases: their first 4-sample hypothesis (holding a corrupted
    sample) has no whole inlier group, which made the iteration count log(1 - 0.999) / log(1)
    and raised OverflowError in fundamental_ransac before the w**4 > 1e-12 guard.

    With threshold 2 px a clean point fails only at ~8 sigma of its Sampson distance (measured
    RMS 0.24-0.26 px, worst clean point 0.83 px against the true F), so no clean sample may be
    flagged; every corrupted sample has a point >= 6 px (3x the threshold; measured >= 6.3 px)
    from the true geometry, so every one must be. The refitted F must fit the clean samples
    at the noise level (RMS < 0.5 px; measured 0.24-0.26 px).
    """
    scene = stereo_paper()
    session = generate_observations(scene, 300, 0.25, np.random.default_rng(seed))
    obs = session.obs
    sh = obs.shared(0, 1)
    c_i, c_j = obs.uv[0][sh], obs.uv[1][sh]
    cam0, cam1 = scene.rig.cameras
    F_true = _true_F(cam0.intrinsics.K, cam1.intrinsics.K, cam1.pose.R, cam1.pose.t)
    rng = np.random.default_rng(1000 + seed)
    c_j_bad, bad = _corrupt(rng, F_true, c_i, c_j, 0.2, 6.0)
    n = len(sh)
    assert len(bad) == int(round(0.2 * n))
    groups = np.repeat(np.arange(n), 3)
    res = fundamental_ransac(c_i.reshape(-1, 2), c_j_bad.reshape(-1, 2), np.random.default_rng(seed),
                             threshold_px=2.0, groups=groups)
    inl = res.inliers.reshape(n, 3)
    assert np.all(inl.all(axis=1) | ~inl.any(axis=1)), "a group must be accepted or rejected whole"
    flagged = np.flatnonzero(~inl.all(axis=1))
    missed = np.setdiff1d(bad, flagged)
    wrongly = np.setdiff1d(flagged, bad)
    assert missed.size == 0, f"{missed.size} of {bad.size} corrupted samples kept: {missed[:10]}"
    assert wrongly.size == 0, f"{wrongly.size} clean samples rejected: {wrongly[:10]}"
    d = sampson_distance(res.F, c_i.reshape(-1, 2), c_j.reshape(-1, 2)).reshape(n, 3)
    clean = np.setdiff1d(np.arange(n), bad)
    assert np.sqrt(np.mean(d[clean] ** 2)) < 0.5, "refitted F does not fit the clean samples (px)"
    assert res.threshold_px == 2.0 and 1 <= res.n_iterations <= 2000


def test_ransac_is_reproducible_with_a_seed():
    scene = stereo_paper()
    obs = generate_observations(scene, 100, 0.5, np.random.default_rng(7)).obs
    sh = obs.shared(0, 1)
    x_i, x_j = obs.uv[0][sh].reshape(-1, 2), obs.uv[1][sh].reshape(-1, 2)
    a = fundamental_ransac(x_i, x_j, np.random.default_rng(3), groups=np.repeat(np.arange(len(sh)), 3))
    b = fundamental_ransac(x_i, x_j, np.random.default_rng(3), groups=np.repeat(np.arange(len(sh)), 3))
    np.testing.assert_array_equal(a.F, b.F)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_too_few_points_or_groups():
    rng = np.random.default_rng(65)
    *_, x_i, x_j = _pair_points(rng, 9)
    with pytest.raises(CalibrationError, match="at least 8 correspondences"):
        fundamental_ransac(x_i[:7], x_j[:7], rng)
    with pytest.raises(CalibrationError, match="at least 4 groups"):
        fundamental_ransac(x_i, x_j, rng, groups=np.repeat(np.arange(3), 3))
    with pytest.raises(ValueError, match=r"groups must be an array of shape \(9\), got shape \(8,\)"):
        fundamental_ransac(x_i, x_j, rng, groups=np.arange(8))


# --- the batched fit and Sampson distance ------------------------------------------------------


def _noisy_pair(seed, n, noise_px=0.3, outliers=0.1):
    """Seeded pair of n correspondences (px), Gaussian noise, ``outliers`` of them moved up to 60 px."""
    rng = np.random.default_rng(seed)
    K_i, K_j, R, t = _random_pair(rng)
    X = _points_in_front(rng, R, t, n)
    x_i = _pix(K_i, np.eye(3), np.zeros(3), X) + rng.normal(0, noise_px, (n, 2))
    x_j = _pix(K_j, R, t, X) + rng.normal(0, noise_px, (n, 2))
    bad = rng.random(n) < outliers
    x_j[bad] += rng.uniform(-60, 60, (bad.sum(), 2))
    return x_i, x_j


def _normalised_sets(seeds, n):
    """(K, n, 3) x 2 homogeneous Hartley-normalised points of K seeded pairs, their (K,) scales."""
    a, b, s_i, s_j = [], [], [], []
    for seed in seeds:
        x_i, x_j = _noisy_pair(seed, n)
        T_i, T_j = hartley_normalization(x_i), hartley_normalization(x_j)
        a.append(homogeneous(normalize_points(x_i, T_i)))
        b.append(homogeneous(normalize_points(x_j, T_j)))
        s_i.append(T_i[0, 0])
        s_j.append(T_j[0, 0])
    return np.array(a), np.array(b), np.array(s_i), np.array(s_j)


def _same_up_to_sign(A, B):
    return np.abs(A - np.sign(np.sum(A * B, axis=(-2, -1)))[..., None, None] * B).max()


def test_outputs_unchanged_by_the_shared_fit():
    """fundamental_8point (8, 9, 30, 150 points), fundamental_ransac (grouped and not) and
    sampson_distance on a seeded noisy pair with 10 % outliers give what they gave before the
    batched fit and Sampson distance were shared (recorded at commit c460aa1, in
    ``data/fundamental_before_shared_fit.json``). F and the RANSAC inliers and iterations are
    bit-identical (the same rows, the same SVD, the same rank-2 product); sampson_distance is
    within 3e-16 relative (measured 2.7e-16 on 13 of 150 pairs: the batched denominator adds the
    image-i gradient's terms first), asserted to 1e-12."""
    want = json.loads((Path(__file__).parent / "data" / "fundamental_before_shared_fit.json").read_text())
    x_i, x_j = _noisy_pair(7, 150)
    for n in (8, 9, 30, 150):
        np.testing.assert_array_equal(fundamental_8point(x_i[:n], x_j[:n]), want[f"fundamental_8point n={n}"])
    np.testing.assert_allclose(sampson_distance(want["fundamental_8point n=150"], x_i, x_j), want["sampson_distance"],
                               rtol=1e-12, atol=0)
    for key, rng, kwargs in (("groups", 5, dict(threshold_px=2.0, groups=np.repeat(np.arange(50), 3))),
                             ("points", 6, dict(threshold_px=1.5))):
        res = fundamental_ransac(x_i, x_j, np.random.default_rng(rng), **kwargs)
        np.testing.assert_array_equal(res.F, want[f"fundamental_ransac {key}"]["F"])
        assert np.flatnonzero(res.inliers).tolist() == want[f"fundamental_ransac {key}"]["inliers"]
        assert res.n_iterations == want[f"fundamental_ransac {key}"]["n_iterations"]


def test_batched_fit_is_each_sets_own_fit():
    """Six seeded noisy pairs (60 points, 0.3 px, 10 % outliers) fitted in one batch give each
    pair's own fit (a batch of one), and that fit, denormalised, is fundamental_8point's F up to
    sign, both to 1e-12 (measured: identical); the fits are rank 2 (third singular value
    measured <= 8e-17 of the norm, bound 1e-12)."""
    a, b, _, _ = _normalised_sets(range(20, 26), 60)
    batch = fit_epipolar_batch(epipolar_rows(a, b))
    assert batch.G.shape == (6, 3, 3) and batch.singular_values.shape == (6, 9)
    for k, seed in enumerate(range(20, 26)):
        one = fit_epipolar_batch(epipolar_rows(a[k:k + 1], b[k:k + 1]))
        assert _same_up_to_sign(batch.G[k], one.G[0]) < 1e-12
        x_i, x_j = _noisy_pair(seed, 60)
        T_i, T_j = hartley_normalization(x_i), hartley_normalization(x_j)
        F = T_j.T @ one.G[0] @ T_i
        assert _same_up_to_sign(F / np.linalg.norm(F), fundamental_8point(x_i, x_j)) < 1e-12
        assert np.linalg.svd(batch.G[k], compute_uv=False)[2] < 1e-12 * np.linalg.norm(batch.G[k])


def test_weight_zero_leaves_a_row_out_and_the_ridge_pulls_the_lifted_entries():
    """Weights 0/1 give the fit of the rows weighted 1 alone, to 1e-12 (measured 1.1e-15); a ridge
    of 1e-3 on the lifted rows of an undistorted pair shrinks the seven lifted entries to under a
    fifth (measured: their norm from 0.19 to 0.011)."""
    a, b, _, _ = _normalised_sets([40], 80)
    keep = np.random.default_rng(2).random(80) < 0.6
    both = fit_epipolar_batch(epipolar_rows(a, b), keep[None].astype(float))
    alone = fit_epipolar_batch(epipolar_rows(a[:, keep], b[:, keep]))
    assert _same_up_to_sign(both.G, alone.G) < 1e-12
    rows = epipolar_rows(lift_points(a[..., :2]), lift_points(b[..., :2]))
    free = np.linalg.norm(fit_epipolar_batch(rows).G.reshape(1, 16)[:, LIFTED_ENTRIES])
    held = np.linalg.norm(fit_epipolar_batch(rows, ridge=1e-3).G.reshape(1, 16)[:, LIFTED_ENTRIES])
    assert held < 0.2 * free, (held, free)


def test_batched_sampson_distance_is_the_single_pair_distance():
    """sampson_distance_batch of four seeded pairs (100 points, normalised, their scales) equals
    sampson_distance of each pair in pixels under the denormalised F to 1e-9 relative (measured
    1.1e-11, the rounding of a pixel-frame F whose entries span 7 decades: the distance does not
    depend on the similarity the points were moved by); on lifted points with ``m = 3`` only the
    first three coordinates count (bit-identical)."""
    seeds = range(50, 54)
    a, b, s_i, s_j = _normalised_sets(seeds, 100)
    G = fit_epipolar_batch(epipolar_rows(a, b)).G
    d = np.stack([sampson_distance_batch(G[k:k + 1], a[k:k + 1], b[k:k + 1], s_i[k], s_j[k])[0] for k in range(4)])
    for k, seed in enumerate(seeds):
        x_i, x_j = _noisy_pair(seed, 100)
        T_i, T_j = hartley_normalization(x_i), hartley_normalization(x_j)
        np.testing.assert_allclose(d[k], sampson_distance(T_j.T @ G[k] @ T_i, x_i, x_j), rtol=1e-9)
    la, lb = lift_points(a[..., :2]), lift_points(b[..., :2])
    np.testing.assert_array_equal(sampson_distance_batch(G[:1], la[:1], lb[:1], s_i[0], s_j[0]), d[:1])


def test_lifted_sampson_distance_matches_a_numerical_gradient():
    """The lifted (4 x 4) Sampson distance is ``|r| / |grad r|`` with the gradient of ``r =
    lift(b)^T G lift(a)`` over the four pixel coordinates: against central differences (step
    1e-6) on a random rank-2 G, to 1e-6 relative (measured 7e-11)."""
    rng = np.random.default_rng(3)
    G = rng.normal(size=(4, 4))
    U, s, Vt = np.linalg.svd(G)
    G = (U[:, :2] * s[:2]) @ Vt[:2]
    x_a, x_b = rng.uniform(-1, 1, (20, 2)), rng.uniform(-1, 1, (20, 2))
    d = sampson_distance_batch(G[None], lift_points(x_a)[None], lift_points(x_b)[None])[0]

    def r(pa, pb):
        return np.sum(lift_points(pb) * (lift_points(pa) @ G.T), axis=-1)

    h, grad = 1e-6, []
    for which in range(4):
        e = np.zeros((20, 4))
        e[:, which] = h
        grad.append((r(x_a + e[:, :2], x_b + e[:, 2:]) - r(x_a - e[:, :2], x_b - e[:, 2:])) / (2 * h))
    np.testing.assert_allclose(d, np.abs(r(x_a, x_b)) / np.linalg.norm(grad, axis=0), rtol=1e-6)


def test_batched_functions_reject_bad_arguments():
    rows = np.zeros((2, 10, 9))
    with pytest.raises(ValueError, match=r"rows must be an array of shape \(K, n, 9\) or \(K, n, 16\)"):
        fit_epipolar_batch(np.zeros((2, 10, 8)))
    with pytest.raises(ValueError, match=r"weight must be an array of shape \(2, 10\)"):
        fit_epipolar_batch(rows, np.ones(10))
    with pytest.raises(ValueError, match="weight must be >= 0"):
        fit_epipolar_batch(rows, -np.ones((2, 10)))
    with pytest.raises(ValueError, match=r"ridge must be 0 for rows of 3 x 3 matrices .*, got 0\.001"):
        fit_epipolar_batch(rows, ridge=1e-3)
    with pytest.raises(ValueError, match=r"G must be an array of shape \(K, 3, 3\) or \(K, 4, 4\)"):
        sampson_distance_batch(np.zeros((1, 2, 2)), np.zeros((1, 5, 3)), np.zeros((1, 5, 3)))
    with pytest.raises(ValueError, match=r"a and b must be arrays of the same shape \(K, n, >= 4\)"):
        sampson_distance_batch(np.zeros((1, 4, 4)), np.zeros((1, 5, 3)), np.zeros((1, 5, 3)))
    with pytest.raises(ValueError, match=r"scale_a must be a positive number, got 0"):
        sampson_distance_batch(np.zeros((1, 3, 3)), np.zeros((1, 5, 3)), np.zeros((1, 5, 3)), 0, 1)
