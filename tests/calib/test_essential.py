"""wandcal.calib.essential: E from F, the four (R, t) of E, cheirality, and the wand-length scale."""

import numpy as np
import pytest

from wandcal.calib.camera import Pose, Wand
from wandcal.calib.errors import CalibrationError
from wandcal.calib.essential import (decompose_essential, decompose_essential_points, essential_candidates,
                                     essential_from_fundamental, scale_from_points)
from wandcal.calib.triangulation import triangulate_dlt
from wandcal.calib.rotations import cross_matrix, matrix_from_rotvec

WAND = Wand(70.0, 140.0)


def _random_pair(rng):
    """j_from_i with a rotation up to ~1 rad and a 300-1500 mm baseline."""
    R = matrix_from_rotvec(rng.normal(size=3) * 0.5)
    t = rng.normal(size=3)
    return R, t / np.linalg.norm(t) * rng.uniform(300, 1500)


def _wand_samples(rng, R, t, n):
    """(n, 3, 3) wand markers (camera-i frame, mm) in front of both cameras."""
    out = []
    while len(out) < n:
        c = np.array([rng.uniform(-600, 600), rng.uniform(-500, 500), rng.uniform(1200, 3000)])
        d = rng.normal(size=3)
        M = WAND.markers(c, d)
        if np.all(M[:, 2] > 100) and np.all((M @ R.T + t)[:, 2] > 100):
            out.append(M)
    return np.array(out)


def _normalised(X):
    return X[..., :2] / X[..., 2:]


def _unit_E(R, t):
    E = cross_matrix(t) @ R
    return E / np.linalg.norm(E)


def test_essential_from_fundamental_satisfies_the_normalised_constraint():
    """E = K_j^T F K_i: ``y_j^T E y_i = 0`` to 1e-12 (|E| = 1, |y| ~ 1) for exact points."""
    rng = np.random.default_rng(80)
    R, t = _random_pair(rng)
    K_i = np.array([[900.0, 0, 510], [0, 900.0, 380], [0, 0, 1]])
    K_j = np.array([[650.0, 0, 520], [0, 650.0, 390], [0, 0, 1]])
    F = np.linalg.inv(K_j).T @ cross_matrix(t) @ R @ np.linalg.inv(K_i)
    E = essential_from_fundamental(F, K_i, K_j)
    E /= np.linalg.norm(E)
    np.testing.assert_allclose(E * np.sign(np.sum(E * _unit_E(R, t))), _unit_E(R, t), atol=1e-12)
    X = _wand_samples(rng, R, t, 50).reshape(-1, 3)
    y_i, y_j = _normalised(X), _normalised(X @ R.T + t)
    r = np.sum(np.column_stack([y_j, np.ones(len(X))]) * (np.column_stack([y_i, np.ones(len(X))]) @ E.T), axis=1)
    assert np.abs(r).max() < 1e-12, f"epipolar residual {np.abs(r).max():.2e}"


def test_four_candidates_all_factor_E():
    """Every candidate has R a rotation (det +1 to 1e-12), |t| = 1, and ``[t]x R`` equal to E up
    to scale and sign to 1e-12; the true (R, t/|t|) is among them to 1e-12; the two rotations
    differ by a half turn about t (the 'twisted pair', H&Z result 9.19)."""
    rng = np.random.default_rng(81)
    for trial in range(100):
        R, t = _random_pair(rng)
        E = _unit_E(R, t) * rng.uniform(0.1, 10.0) * rng.choice([-1, 1])
        cands = essential_candidates(E)
        assert len(cands) == 4
        E_unit = E / np.linalg.norm(E)
        for Rc, tc in cands:
            np.testing.assert_allclose(Rc.T @ Rc, np.eye(3), atol=1e-12)
            assert abs(np.linalg.det(Rc) - 1.0) < 1e-12
            assert abs(np.linalg.norm(tc) - 1.0) < 1e-12
            Ec = _unit_E(Rc, tc)
            assert min(np.abs(Ec - E_unit).max(), np.abs(Ec + E_unit).max()) < 1e-12, f"trial {trial}: [t]x R != E"
        t_unit = t / np.linalg.norm(t)
        hits = [np.abs(Rc - R).max() < 1e-12 and np.abs(tc - t_unit).max() < 1e-12 for Rc, tc in cands]
        assert sum(hits) == 1, f"trial {trial}: the true pose is matched by {sum(hits)} candidates"
        (R_a, _), (R_b, _) = cands[0], cands[2]
        half = R_a @ R_b.T
        assert abs(np.trace(half) + 1.0) < 1e-9, "the two rotations must differ by a half turn"
        np.testing.assert_allclose(np.abs(half @ t_unit), np.abs(t_unit), atol=1e-9)


def test_decompose_essential_picks_the_true_pose_noise_free():
    """Random pairs, 40 exact wand samples each: the chosen pose is the true (R, t/|t|) to 1e-9
    (measured <= 6e-16) and every point is in front of both cameras."""
    rng = np.random.default_rng(82)
    for trial in range(50):
        R, t = _random_pair(rng)
        X = _wand_samples(rng, R, t, 40).reshape(-1, 3)
        y_i, y_j = _normalised(X), _normalised(X @ R.T + t)
        pose, n_front = decompose_essential(_unit_E(R, t) * rng.choice([-1, 1]), y_i, y_j)
        assert isinstance(pose, Pose)
        assert n_front == len(X), f"trial {trial}: only {n_front} of {len(X)} points in front"
        assert np.abs(pose.R - R).max() < 1e-9, f"trial {trial}: wrong rotation"
        t_unit = t / np.linalg.norm(t)
        assert np.abs(pose.t - t_unit).max() < 1e-9, f"trial {trial}: t {pose.t} vs {t_unit}"


def test_decompose_essential_points_match_four_triangulations():
    """decompose_essential_points ranks the candidates by closed-form depths and triangulates
    only the best: noisy points (1e-3 and 3e-2 in normalised coordinates, 1 and 25 px at f 800),
    against triangulating every candidate: the same pose (the first of the highest DLT count),
    its count and its points bit for bit, both kinds of candidate (a twin or not) chosen; its
    scale is wand_scale's bit for bit."""
    rng = np.random.default_rng(86)
    P_i = np.hstack([np.eye(3), np.zeros((3, 1))])
    n_twin = 0
    for trial in range(40):
        R, t = _random_pair(rng)
        M = _wand_samples(rng, R, t, 30)
        noise = 1e-3 if trial % 2 else 3e-2
        y_i = _normalised(M) + rng.normal(scale=noise, size=M.shape[:2] + (2,))
        y_j = _normalised(M @ R.T + t) + rng.normal(scale=noise, size=M.shape[:2] + (2,))
        E = _unit_E(R, t) * rng.choice([-1, 1])
        R_c, t_c, n_front, X = decompose_essential_points(E, y_i.reshape(-1, 2), y_j.reshape(-1, 2))
        pose = Pose(R_c, t_c)
        counts = []
        for Rc, tc in essential_candidates(E):
            Xc = triangulate_dlt(np.stack([P_i, np.hstack([Rc, tc[:, None]])]), np.stack([y_i.reshape(-1, 2),
                                                                                       y_j.reshape(-1, 2)]))
            counts.append((int(np.sum((Xc[:, 2] > 0) & (Xc @ Rc[2] + tc[2] > 0))), Rc, tc, Xc))
        best = max(range(4), key=lambda k: (counts[k][0], -k))  # the first of the most
        n_twin += best % 2
        assert n_front == counts[best][0], f"trial {trial}"
        assert np.array_equal(pose.R, counts[best][1]) and np.array_equal(pose.t, counts[best][2]), f"trial {trial}"
        assert np.array_equal(X, counts[best][3]), f"trial {trial}: the points differ"
        assert decompose_essential(E, y_i.reshape(-1, 2), y_j.reshape(-1, 2))[1] == n_front
        assert scale_from_points(X.reshape(M.shape), WAND.ac_mm) == wand_scale(pose, y_i, y_j, WAND.ac_mm)
    assert 5 <= n_twin <= 35, f"{n_twin} of 40 chose a twin (E's SVD signs): both kinds must be tested"


def test_decompose_essential_points_low_parallax_as_four_triangulations(monkeypatch):
    """Baselines of 1e-3 to 1e-2 of the depth, 4-60 points, 1e-4 to 3e-2 normalised noise, E
    sometimes perturbed, some trials with half the points 100 times farther: where the
    closed-form ranking's choice has no majority of DLT points in front, every candidate is
    triangulated as before. The outcome of each trial (refused, or the pose and its count) is
    that of four triangulations (the first of the most, a majority needed); some trials take
    that fallback (measured: 20 of 1000) and some are refused (24)."""
    import wandcal.calib.essential as essential

    calls = []
    counted = essential._in_front_count
    monkeypatch.setattr(essential, "_in_front_count", lambda *a: calls.append(1) or counted(*a))
    rng = np.random.default_rng(123)
    P_i = np.hstack([np.eye(3), np.zeros((3, 1))])
    fallbacks = refused = 0
    for trial in range(1000):
        R = matrix_from_rotvec(rng.normal(0, 0.3, 3))
        t = rng.normal(size=3)
        t *= 10 ** rng.uniform(-3, -2) / np.linalg.norm(t)
        n = int(rng.integers(4, 60))
        X = rng.uniform(-0.5, 0.5, (n, 3)) + [0, 0, 1.0]
        if trial % 5 == 0:  # half the points far away
            X[: n // 2, 2] *= 100
        noise = 10 ** rng.uniform(-4, -1.5)
        y_i = X[:, :2] / X[:, 2:] + rng.normal(0, noise, (n, 2))
        Xj = X @ R.T + t
        y_j = Xj[:, :2] / Xj[:, 2:] + rng.normal(0, noise, (n, 2))
        E = cross_matrix(t / np.linalg.norm(t)) @ R * rng.choice([-1, 1])
        E = E + rng.normal(0, noise, (3, 3)) * (trial % 3 == 0)
        counts = []
        for Rc, tc in essential_candidates(E):
            Xc = triangulate_dlt(np.stack([P_i, np.hstack([Rc, tc[:, None]])]), np.stack([y_i, y_j]))
            counts.append((int(np.sum((Xc[:, 2] > 0) & (Xc @ Rc[2] + tc[2] > 0))), Rc, tc))
        best = max(range(4), key=lambda k: (counts[k][0], -k))
        calls.clear()
        if counts[best][0] <= n // 2:
            with pytest.raises(CalibrationError, match="no decomposition of E"):
                decompose_essential_points(E, y_i, y_j)
            refused += 1
            continue
        R_c, t_c, n_front, _ = decompose_essential_points(E, y_i, y_j)
        fallbacks += len(calls) > 1
        assert n_front == counts[best][0], f"trial {trial}"
        assert np.array_equal(R_c, counts[best][1]) and np.array_equal(t_c, counts[best][2]), f"trial {trial}"
    assert fallbacks >= 5 and refused >= 5, (fallbacks, refused)


def test_decompose_essential_rejects_inconsistent_points():
    """Half the correspondences from (R, t), half from (R, -t): both satisfy the same E up to
    sign, but each candidate puts at most half the points in front of both cameras, so no
    decomposition wins a majority and the pair must be refused."""
    rng = np.random.default_rng(83)
    R, t = _random_pair(rng)
    X_a = _wand_samples(rng, R, t, 20).reshape(-1, 3)
    X_b = _wand_samples(rng, R, -t, 20).reshape(-1, 3)
    y_i = np.vstack([_normalised(X_a), _normalised(X_b)])
    y_j = np.vstack([_normalised(X_a @ R.T + t), _normalised(X_b @ R.T - t)])
    with pytest.raises(CalibrationError, match=r"no decomposition of E puts most points in front .*\(60 of 120\)"):
        decompose_essential(_unit_E(R, t), y_i, y_j)


def wand_scale(pose, y_i, y_j, ac_mm):
    """scale_from_points of the markers (n, m, 2 normalised) triangulated with ``pose``."""
    n, m = y_i.shape[:2]
    X = triangulate_dlt(np.stack([np.eye(3, 4), pose.P]), np.stack([y_i.reshape(-1, 2), y_j.reshape(-1, 2)]))
    return scale_from_points(X.reshape(n, m, 3), ac_mm)


def test_wand_scale_recovers_the_baseline_length():
    """Noise-free: with the unit-baseline pose, lambda = |t_true| to 1e-9 relative (measured
    <= 1.1e-13); with the baseline pre-scaled by s, lambda = |t_true| / s."""
    rng = np.random.default_rng(84)
    for trial in range(30):
        R, t = _random_pair(rng)
        M = _wand_samples(rng, R, t, 30)
        y_i, y_j = _normalised(M), _normalised(M @ R.T + t)
        t_len = np.linalg.norm(t)
        lam = wand_scale(Pose(R, t / t_len), y_i, y_j, WAND.ac_mm)
        assert abs(lam / t_len - 1.0) < 1e-9, f"trial {trial}: lambda {lam:.9f} mm vs |t| {t_len:.9f} mm"
        s = rng.uniform(0.01, 100.0)
        lam_s = wand_scale(Pose(R, s * t / t_len), y_i, y_j, WAND.ac_mm)
        assert abs(lam_s * s / t_len - 1.0) < 1e-9


def test_wand_scale_ignores_missing_samples_and_fails_without_any():
    rng = np.random.default_rng(85)
    R, t = _random_pair(rng)
    M = _wand_samples(rng, R, t, 10)
    y_i, y_j = _normalised(M), _normalised(M @ R.T + t)
    y_i[:4] = np.nan
    pose = Pose(R, t / np.linalg.norm(t))
    assert abs(wand_scale(pose, y_i, y_j, WAND.ac_mm) / np.linalg.norm(t) - 1.0) < 1e-9
    with pytest.raises(CalibrationError, match="no wand sample triangulates"):
        wand_scale(pose, np.full_like(y_i, np.nan), y_j, WAND.ac_mm)
