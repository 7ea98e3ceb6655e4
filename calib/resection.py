"""Cameras placed from 2-D/3-D correspondences: triangulation from the cameras placed so far,
a focal length from a DLT resection, and a pose (and focal) by perspective-n-point.

The pieces of an incremental reconstruction, shared by the single LED's start
(:mod:`wandcal.calib.point_start`) and the wand's resection start
(:mod:`wandcal.calib.resection_start`). Pixels are about the principal point (``xc``); the
cameras are ideal pinholes of one focal each (a known camera's pixels undistorted first).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from wandcal.calib.camera import Pose
from wandcal.calib.checks import check_array, check_positive
from wandcal.calib.rotations import cross_matrix, exp_and_left_jacobian, matrix_from_rotvec
from wandcal.calib.triangulation import triangulate_dlt

__all__ = ["dlt_focal", "resect_camera", "robust_pose_fit", "triangulate_placed"]


def _view_errors(R: np.ndarray, t: np.ndarray, f: float, X: np.ndarray, xc: np.ndarray) -> tuple:
    """``(depth, error px)`` (n,) of points ``X`` (n, 3) in a camera ``X_cam = R X + t`` of focal
    ``f`` against its centred pixels ``xc`` (n, 2); the error is NaN or inf behind the camera."""
    Xc = X @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        return Xc[:, 2], np.linalg.norm(f * Xc[:, :2] / Xc[:, 2:] - xc, axis=1)


def triangulate_placed(poses: dict, focal: dict, c: np.ndarray, index: dict, usable: np.ndarray,
                       threshold_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (n_samples, 3) from every placed camera's usable views; views reprojecting farther
    than ``threshold_px`` (or behind their camera) are set aside and the points triangulated
    again. Returns the points (NaN where fewer than two views) and the views used (n_cams, n)."""
    names = list(poses)
    P = np.stack([np.hstack([poses[n].R, poses[n].t[:, None]]) for n in names])
    use = np.stack([usable[index[n]] for n in names])
    for _ in range(3):
        xy = np.stack([np.where(use[k, :, None], c[index[n]] / focal[n], np.nan) for k, n in enumerate(names)])
        X = triangulate_dlt(P, xy)
        ok = np.isfinite(X).all(axis=1)
        bad = np.zeros_like(use)
        for k, n in enumerate(names):
            depth, err = _view_errors(poses[n].R, poses[n].t, focal[n], X[ok], c[index[n], ok])
            b = np.zeros(X.shape[0], dtype=bool)
            b[ok] = use[k, ok] & ~((depth > 0) & (err <= threshold_px))
            bad[k] = b
        if not bad.any():
            break
        use &= ~bad
    views = np.zeros((len(index), c.shape[1]), dtype=bool)
    for k, n in enumerate(names):
        views[index[n]] = use[k]
    X[use.sum(axis=0) < 2] = np.nan
    return X, views


def dlt_focal(X: np.ndarray, xc: np.ndarray, rng: np.random.Generator, threshold_px: float,
               n_sets: int = 200) -> float:
    """A camera's focal from 2-D/3-D correspondences alone: RANSAC over 6-point DLT resections
    (H&Z sec. 7.1; points ``X`` (n, 3) in general position, pixels ``xc`` (n, 2) about the
    principal point), the best refitted on its inliers and RQ-decomposed; the mean of
    ``K[0, 0]`` and ``K[1, 1]``. NaN when it fails (too few points, a degenerate fit).

    ``n_sets``: the RANSAC's 6-point sets; 0 fits every point first (no RANSAC: for points with
    few outliers, which the refits within ``threshold_px`` then drop)."""
    n = X.shape[0]
    if n < 6:
        return float("nan")
    m = X.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((X - m) ** 2, axis=1)))) or 1.0
    Xh = np.hstack([(X - m) / scale, np.ones((n, 1))])  # conditioned world (H&Z 4.4.4)
    sx = float(np.sqrt(np.mean(np.sum(xc**2, axis=1)))) or 1.0
    x = xc / sx

    def rows(idx):
        Z = np.zeros(idx.shape + (4,))
        A = Xh[idx]
        u, v = x[idx, 0:1], x[idx, 1:2]
        r1 = np.concatenate([A, Z, -u * A], axis=-1)
        r2 = np.concatenate([Z, A, -v * A], axis=-1)
        return np.concatenate([r1, r2], axis=-2)

    Xt = np.ascontiguousarray(Xh.T)

    def errors(P):  # (k, 3, 4) -> (k, n) px
        q = P @ Xt  # (k, 3, n): one matrix product per hypothesis
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.hypot(q[:, 0] / q[:, 2] - x[:, 0], q[:, 1] / q[:, 2] - x[:, 1]) * sx
        return np.where(np.isfinite(e), e, np.inf)

    if n_sets:
        sets = np.stack([rng.choice(n, 6, replace=False) for _ in range(n_sets)])
        P = np.linalg.svd(rows(sets))[2][:, -1].reshape(-1, 3, 4)
        inl = errors(P) < threshold_px
        best = inl[int(np.argmax(inl.sum(axis=1)))]
        if best.sum() < 6:
            return float("nan")
    else:
        best = np.ones(n, dtype=bool)
    for _ in range(3):
        P = np.linalg.svd(rows(np.flatnonzero(best)), full_matrices=False)[2][-1].reshape(1, 3, 4)
        best = errors(P)[0] < threshold_px
        if best.sum() < 6:
            return float("nan")
    K, _ = scipy.linalg.rq(P[0, :, :3])
    K = K / K[2, 2]
    f = 0.5 * (abs(K[0, 0]) + abs(K[1, 1])) * sx
    return float(f) if np.isfinite(f) and f > 0 else float("nan")


def pose_residuals(p: np.ndarray, X: np.ndarray, xc: np.ndarray, f: float | None) -> np.ndarray:
    """(2n,) reprojection residuals (px) of points ``X`` (n, 3) against centred pixels ``xc`` (n,
    2) of a camera of pose ``p[:6]`` (rotation vector, translation: ``X_cam = R X + t``) and
    focal ``f``, or ``exp(p[6])`` where ``f`` is None."""
    ff = np.exp(p[6]) if f is None else f
    Xc = X @ matrix_from_rotvec(p[:3]).T + p[3:6]
    return (ff * Xc[:, :2] / Xc[:, 2:] - xc).ravel()


def pose_jacobian(p: np.ndarray, X: np.ndarray, xc: np.ndarray, f: float | None) -> np.ndarray:
    """(2n, p.size) Jacobian of :func:`pose_residuals`: with ``u = ff (x, y) / z`` of ``Xc = R X +
    t``, ``d Xc = -[R X]x J_l d rvec + d t`` (``J_l`` the left Jacobian of ``R = exp([rvec]x)``)
    and ``d u / d log ff = u``."""
    ff = np.exp(p[6]) if f is None else f
    R, Jl = (a[0] for a in exp_and_left_jacobian(np.asarray(p[None, :3], np.float64)))
    Y = X @ R.T
    Xc = Y + p[3:6]
    iz = 1.0 / Xc[:, 2]
    dXc = np.zeros((len(Xc), 3, 6))  # d Xc / d (rvec, t)
    dXc[:, :, :3] = -cross_matrix(Y) @ Jl
    dXc[:, :, 3:] = np.eye(3)
    J = np.empty((len(Xc), 2, p.size))
    for k in range(2):  # d (ff Xc_k / z) = ff (d Xc_k - Xc_k / z d z) / z
        J[:, k, :6] = (ff * iz)[:, None] * (dXc[:, k] - (Xc[:, k] * iz)[:, None] * dXc[:, 2])
    if f is None:
        J[:, :, 6] = ff * Xc[:, :2] * iz[:, None]
    return J.reshape(-1, p.size)


POSE_FTOL = 1e-8
"""Relative decrease of the robust cost under which :func:`robust_pose_fit` stops (scipy's
``least_squares`` default ``ftol``)."""


def robust_pose_fit(p0: np.ndarray, X: np.ndarray, xc: np.ndarray, f: float | None, scale_px: float,
                    max_iterations: int = 100) -> np.ndarray:
    """The parameters ``p`` of :func:`pose_residuals` (6, or 7 with the focal's log where ``f`` is
    None) minimising the soft-L1 cost ``sum scale^2 (sqrt(1 + (r / scale)^2) - 1)`` over every
    residual ``r`` (scipy's ``loss="soft_l1"``, ``f_scale=scale_px``), from ``p0``.

    Levenberg-Marquardt on the iteratively re-weighted normal equations ``J^T W J`` (``W`` the
    loss's ``rho' = 1 / sqrt(1 + (r / scale)^2)`` per residual: the robust cost's gradient is
    ``J^T W r``), damped on the diagonal; a step is taken where it lowers the cost. Stops once a
    step lowers it by at most :data:`POSE_FTOL` of itself (or no step can): a 6- or 7-parameter
    problem needs none of a general solver's set-up, whose cost was most of a resection's. Not
    :func:`wandcal.calib.levmar.levenberg_marquardt` on the loss's square-root residuals: that
    reaches the same minimum in 7-11 evaluations where these re-weighted steps take 6 (measured
    on ten seeded 300-point poses, with and without 5 % outliers).
    """
    p = check_array(p0, (6,) if f is not None else (7,), "p0")
    X = check_array(X, (-1, 3), "X")
    xc = check_array(xc, (X.shape[0], 2), "xc")
    scale_px = check_positive(scale_px, "scale_px")
    if f is not None:
        f = check_positive(f, "f")

    def cost(r):
        return float(scale_px**2 * np.sum(np.sqrt(1.0 + (r / scale_px) ** 2) - 1.0))

    r = pose_residuals(p, X, xc, f)
    c, lam = cost(r), 1e-3
    for _ in range(max_iterations):
        J = pose_jacobian(p, X, xc, f)
        w = 1.0 / np.sqrt(1.0 + (r / scale_px) ** 2)
        A = (J * w[:, None]).T @ J
        g = J.T @ (w * r)
        d = np.maximum(np.diag(A), 1e-12 * max(1.0, float(np.abs(np.diag(A)).max())))
        while lam <= 1e12:
            try:
                step = -np.linalg.solve(A + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            r_new = pose_residuals(p + step, X, xc, f)
            c_new = cost(r_new)
            if np.isfinite(c_new) and c_new < c:
                break
            lam *= 10.0
        else:
            return p  # no step lowers the cost: a minimum to rounding
        p, r, decrease, c = p + step, r_new, c - c_new, c_new
        lam = max(lam / 10.0, 1e-12)
        if decrease <= POSE_FTOL * c:
            break
    return p


def resect_camera(X: np.ndarray, xc: np.ndarray, focals, threshold_px: float, refine_focal: bool):
    """``(pose, focal, n_inliers, inliers)`` of a camera from points ``X`` (n, 3) and its centred
    pixels ``xc`` (n, 2): PnP RANSAC at each focal of ``focals``, the one with most inliers (then
    the least error) refined, its focal too when ``refine_focal``. None if none works."""
    import cv2

    best = None
    obj = np.ascontiguousarray(X, dtype=np.float64)
    img = np.ascontiguousarray(xc, dtype=np.float64)
    for f in focals:
        K = np.array([[f, 0.0, 0.0], [0.0, f, 0.0], [0.0, 0.0, 1.0]])
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, None, reprojectionError=threshold_px,
                                                     iterationsCount=100, confidence=0.999,
                                                     flags=cv2.SOLVEPNP_EPNP)
        except cv2.error:
            continue
        if not ok or inl is None or len(inl) < 6:
            continue
        inl = np.sort(inl.ravel())
        depth, err = _view_errors(matrix_from_rotvec(rvec.ravel()), tvec.ravel(), f, obj[inl], img[inl])
        if np.any(depth <= 0):
            continue
        err = float(np.median(err))
        key = (len(inl), -err)
        if best is None or key > best[0]:
            best = (key, f, rvec.ravel(), tvec.ravel(), inl)
    if best is None:
        return None
    _, f, rvec, tvec, inl = best

    X_in, x_in = obj[inl], img[inl]
    p0 = np.concatenate([rvec, tvec, [np.log(f)] if refine_focal else []])
    p = robust_pose_fit(p0, X_in, x_in, None if refine_focal else f, threshold_px / 3.0)
    p = p if np.all(np.isfinite(p)) else p0
    f_out = float(np.exp(p[6])) if refine_focal else float(f)
    R = matrix_from_rotvec(p[:3])
    depth, err = _view_errors(R, p[3:6], f_out, obj, img)
    inliers = (depth > 0) & (err <= threshold_px)
    return Pose(R, p[3:6]), f_out, int(inliers.sum()), inliers
