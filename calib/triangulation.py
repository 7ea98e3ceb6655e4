"""Linear (DLT) triangulation over two or more views (Hartley & Zisserman sec. 12.2)."""

from __future__ import annotations

import math

import numpy as np

from wandcal.calib.checks import check_array


def triangulate_dlt(projections, points_2d) -> np.ndarray:
    """Triangulate points seen in several views by the homogeneous DLT.

    Parameters
    ----------
    projections : (k, 3, 4) array_like
        Projection matrices mapping world homogeneous points to the coordinates of ``points_2d``
        (``K [R | t]`` for pixels, ``[R | t]`` for normalised coordinates).
    points_2d : (k, n, 2) array_like
        Image points per view; NaN marks a view that does not see the point.

    Returns
    -------
    (n, 3) float64
        World points; NaN where fewer than two views see the point.

    Notes
    -----
    Each view contributes rows ``u P3 - P1`` and ``v P3 - P2``; the rows are normalised to unit
    length so that views with large coordinates do not dominate. Exact for noise-free data.

    The world is first conditioned (H&Z sec. 4.4.4): translated to the centroid of the camera
    centres and scaled by their spread. Without it, millimetre translations make the fourth
    column of every ``P`` hundreds of times larger than the others and the solution degrades by
    orders of magnitude under pixel noise. The homogeneous solution is computed by inverse
    iteration (see the code), several times faster than a batched SVD; a point whose rays are
    parallel (at infinity) gets NaN.
    """
    P = check_array(projections, (-1, 3, 4), "projections")
    x = check_array(points_2d, (P.shape[0], -1, 2), "points_2d", finite=False)
    k, n, _ = x.shape
    H = _conditioning(P)
    P = P @ H
    seen = np.all(np.isfinite(x), axis=2)  # (k, n)
    xs = np.where(seen[..., None], x, 0.0)
    # rows (n, 2k, 4), point-major: each point's rows are one contiguous block, so that M4 = A^T A
    # below is one batched matrix product (view-major rows summed over the views were slower and
    # took several copies of this array)
    A = np.empty((n, k, 2, 4))
    for v in range(k):
        for r in range(2):
            np.subtract(xs[v, :, r, None] * P[v, 2], P[v, r], out=A[:, v, r])
    A = A.reshape(n, 2 * k, 4)
    A /= np.maximum(np.sqrt(np.einsum("nri,nri->nr", A, A)), 1e-300)[..., None]
    A *= np.repeat(seen.T, 2, axis=1)[..., None]
    # Homogeneous DLT: X = smallest eigenvector of M4 = A^T A (homogeneous_points)
    M4 = np.matmul(A.transpose(0, 2, 1), A)
    return homogeneous_points(np.ascontiguousarray(M4.transpose(1, 2, 0)), seen.sum(axis=0) >= 2, H)[1].T


def homogeneous_points(M: np.ndarray, seen: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(v, X)`` of the DLT's normal matrices ``M`` (4, 4, n), entries first (changed in place):
    ``v`` (4, n) the unit homogeneous points in the conditioned frame of ``H``
    (:func:`_conditioning`; :func:`_smallest_eigenvector`), ``X`` (3, n) the world points, NaN
    where not ``seen`` (n,) (fewer than two views) or the rays are parallel."""
    all_seen = bool(seen.all())
    if not all_seen:
        M[:, :, ~seen] = np.eye(4)[:, :, None]
    v, ok = _smallest_eigenvector(M)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (v[:3] / v[3]) * H[0, 0] + H[:3, 3, None]
    if not (all_seen and ok.all()):
        X[:, ~(ok & seen)] = np.nan
    return v, X


def adjugate4_symmetric(m: np.ndarray) -> np.ndarray:
    """Adjugate (``det(M) M^-1``, defined for singular ``M`` too) of symmetric 4x4 matrices
    stored entries first: ``m`` (4, 4, n) -> (4, 4, n), symmetric.

    Laplace expansion over the 2x2 minors of rows 0-1 and of rows 2-3 (11 of the 12 minors, then
    each cofactor of the upper triangle a 3-term sum of them); only the upper triangle of ``m`` is read. With the points
    last every operation is one pass over n contiguous values.
    """
    a00, a01, a02, a03 = m[0]
    a11, a12, a13 = m[1, 1], m[1, 2], m[1, 3]
    a22, a23, a33 = m[2, 2], m[2, 3], m[3, 3]
    s0, s1, s2 = a00 * a11 - a01 * a01, a00 * a12 - a01 * a02, a00 * a13 - a01 * a03
    s3, s4, s5 = a01 * a12 - a11 * a02, a01 * a13 - a11 * a03, a02 * a13 - a12 * a03
    c5, c4, c3 = a22 * a33 - a23 * a23, a12 * a33 - a13 * a23, a12 * a23 - a13 * a22
    c2, c1 = a02 * a33 - a03 * a23, a02 * a23 - a03 * a22  # (c0 = a02 a13 - a03 a12 enters only the lower triangle)
    out = np.empty(m.shape)
    out[0, 0] = a11 * c5 - a12 * c4 + a13 * c3
    out[0, 1] = out[1, 0] = a02 * c4 - a01 * c5 - a03 * c3
    out[0, 2] = out[2, 0] = a13 * s5 - a23 * s4 + a33 * s3
    out[0, 3] = out[3, 0] = a22 * s4 - a12 * s5 - a23 * s3
    out[1, 1] = a00 * c5 - a02 * c2 + a03 * c1
    out[1, 2] = out[2, 1] = a23 * s2 - a03 * s5 - a33 * s1
    out[1, 3] = out[3, 1] = a02 * s5 - a22 * s2 + a23 * s1
    out[2, 2] = a03 * s4 - a13 * s2 + a33 * s0
    out[2, 3] = out[3, 2] = a12 * s2 - a02 * s4 - a23 * s0
    out[3, 3] = a02 * s3 - a12 * s1 + a22 * s0
    return out


def _smallest_eigenvector(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(v, ok)`` of symmetric positive semi-definite ``M`` (4, 4, n), entries first: ``v`` (4, n)
    the unit eigenvector of the smallest eigenvalue, by three steps of inverse iteration from
    the adjugate's last column (each a product with the adjugate, no division: the singular
    ``M`` of exact data is fine; as lambda_min / lambda_2 is tiny this reaches the SVD's answer
    to ~1e-12); ``ok`` False where the top-left 3x3 block is singular (rays parallel: the point
    at infinity)."""
    adj = adjugate4_symmetric(M)
    tr = (M[0, 0] + M[1, 1] + M[2, 2]) / 3.0
    ok = adj[3, 3] > 1e-12 * tr**3  # the (3, 3) cofactor is det of the top-left 3x3 block
    v = adj[3].copy()
    for _ in range(3):
        v = np.einsum("ijn,jn->in", adj, v)
        v /= np.maximum(np.sqrt(np.einsum("in,in->n", v, v)), 1e-300)
    return v, ok


def _conditioning(P: np.ndarray) -> np.ndarray:
    """``H`` (4, 4) with ``X_world = s X' + m``: m, s the centroid and spread of the centres."""
    M, p4 = P[:, :, :3], P[:, :, 3]
    C = -np.linalg.solve(M, p4[..., None])[..., 0]
    k = C.shape[0]
    m = np.add.reduce(C, axis=0) / k  # C.mean(axis=0), without np.mean's call overhead (the same sums)
    s = math.sqrt(float(np.add.reduce(np.add.reduce((C - m) ** 2, axis=1)) / k))
    if not np.isfinite(s) or s <= 0:
        s = 1.0
    H = np.eye(4)
    H[:3, :3] *= s
    H[:3, 3] = m
    return H


def triangulate_two_view(P_i, P_j, x_i, x_j) -> np.ndarray:
    """Two-view convenience wrapper: ``x_i``, ``x_j`` (n, 2) -> (n, 3)."""
    return triangulate_dlt(np.stack([P_i, P_j]), np.stack([np.asarray(x_i, float), np.asarray(x_j, float)]))
