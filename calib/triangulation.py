"""Linear (DLT) triangulation over two or more views (Hartley & Zisserman sec. 12.2)."""

from __future__ import annotations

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
    # Homogeneous DLT: X = smallest eigenvector of M4 = A^T A, by three steps of inverse
    # iteration from e4, each a product with the adjugate (adj M = det(M) M^-1: no division, so
    # the singular M4 of exact data is fine). As lambda_min / lambda_2 is tiny, this reaches the
    # SVD's answer to ~1e-12 at about half its cost.
    M4 = np.matmul(A.transpose(0, 2, 1), A)
    few = seen.sum(axis=0) < 2
    M4[few] = np.eye(4)
    adj = _adjugate4(M4)
    M3 = M4[:, :3, :3]
    tr = np.trace(M3, axis1=1, axis2=2) / 3.0
    det3 = adj[:, 3, 3]  # the (3, 3) cofactor is det of the top-left 3x3 block
    ok = (det3 > 1e-12 * tr**3) & ~few  # rays not parallel
    v = adj[:, :, 3].copy()
    for _ in range(3):
        v = np.matmul(adj, v[:, :, None])[:, :, 0]
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = v[:, :3] / v[:, 3:4]
    X[~ok] = np.nan
    X = X * H[0, 0] + H[:3, 3]
    X[seen.sum(axis=0) < 2] = np.nan
    return X


def _adjugate4(M: np.ndarray) -> np.ndarray:
    """Adjugate of a batch of 4x4 matrices (n, 4, 4) by explicit cofactors.

    The entries are read from an (4, 4, n) copy, so each minor's nine entries are contiguous
    rows, not gathered copies (faster for the few hundred to few thousand points of a pair).
    """
    Mt = np.ascontiguousarray(M.transpose(1, 2, 0))
    adj = np.empty((4, 4, M.shape[0]))
    idx = [[0, 1, 2, 3][:k] + [0, 1, 2, 3][k + 1:] for k in range(4)]
    for i in range(4):
        r = idx[i]
        for j in range(4):
            m = [[Mt[r[a], c] for c in idx[j]] for a in range(3)]
            det = (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                   - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                   + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
            adj[j, i] = (-1) ** (i + j) * det
    return np.ascontiguousarray(adj.transpose(2, 0, 1))  # the layout the callers' einsum was written for


def _conditioning(P: np.ndarray) -> np.ndarray:
    """``H`` (4, 4) with ``X_world = s X' + m``: m, s the centroid and spread of the centres."""
    M, p4 = P[:, :, :3], P[:, :, 3]
    C = -np.linalg.solve(M, p4[..., None])[..., 0]
    m = C.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((C - m) ** 2, axis=1))))
    if not np.isfinite(s) or s <= 0:
        s = 1.0
    H = np.eye(4)
    H[:3, :3] *= s
    H[:3, 3] = m
    return H


def triangulate_two_view(P_i, P_j, x_i, x_j) -> np.ndarray:
    """Two-view convenience wrapper: ``x_i``, ``x_j`` (n, 2) -> (n, 3)."""
    return triangulate_dlt(np.stack([P_i, P_j]), np.stack([np.asarray(x_i, float), np.asarray(x_j, float)]))
