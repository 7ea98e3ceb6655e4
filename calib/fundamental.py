"""Fundamental matrix: normalised 8-point algorithm, RANSAC, epipoles, Sampson distance.

Convention (METHOD.md): ``x_j^T F x_i = 0``, ``F e_i = 0``, ``F^T e_j = 0``.

One linear least squares and one Sampson distance, batched over ``K`` correspondence sets, on
homogeneous points ``(x, y, 1)`` (a fundamental matrix, 3 x 3) or points lifted to ``(x, y, 1,
x^2 + y^2)`` (:func:`lift_points`: the epipolar constraint of two cameras with one-parameter
division-model distortion, a 4 x 4 matrix; Fitzgibbon 2001), rank 2 enforced. The least squares
is solved two ways: by the SVD of the weighted rows of :func:`epipolar_rows`
(:func:`fit_epipolar_batch`, accurate to their rounding; :func:`fundamental_8point`'s), and by
its normal equations formed from the points' symmetric products (:func:`fit_epipolar_products`,
for :mod:`wandcal.sync.offsets`, which scores hundreds of candidate sets at once; tested against
the SVD). Every Sampson distance is :func:`sampson_squared_planes`' (coordinate planes, squared);
:func:`sampson_distance_batch` and :func:`sampson_distance` are its square root for points
given point by point.

References
----------
Hartley, "In defense of the eight-point algorithm", PAMI 1997.
Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 11.2 (normalised 8-point), 11.4.3
(Sampson distance), 4.7 (RANSAC).
Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and lens distortion", CVPR
2001 (the division model, whose undistorted point is linear in the lifted point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_array, check_number, check_positive
from wandcal.calib.errors import CalibrationError

LIFTED_ENTRIES = np.array([4 * p + q for p in range(4) for q in range(4) if p == 3 or q == 3])
"""Entries of a (4, 4) lifted matrix (row-major) that a plain fundamental matrix does not have."""


def _check_pairs(x_i, x_j) -> tuple[np.ndarray, np.ndarray]:
    x_i = check_array(x_i, (-1, 2), "x_i")
    x_j = check_array(x_j, (-1, 2), "x_j")
    if x_i.shape != x_j.shape:
        raise ValueError(f"x_i and x_j must be arrays of the same shape, got shapes {x_i.shape} and {x_j.shape}")
    return x_i, x_j


def hartley_normalization(x: np.ndarray) -> np.ndarray:
    """Similarity ``T`` (3, 3) moving the centroid of (n, 2) points to 0, mean distance sqrt(2)."""
    c = x.mean(axis=0)
    d = np.sqrt(np.sum((x - c) ** 2, axis=1)).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def normalize_points(x: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(..., 2) points ``x`` moved by the similarity ``T`` (3, 3), e.g. :func:`hartley_normalization`'s."""
    return x @ T[:2, :2].T + T[:2, 2]


def homogeneous(x: np.ndarray) -> np.ndarray:
    """(..., 3) homogeneous points ``(x, y, 1)`` of (..., 2) points."""
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


def lift_points(x: np.ndarray) -> np.ndarray:
    """(..., 4) lifted points ``(x, y, 1, x^2 + y^2)`` of (..., 2) points.

    Under the division model ``x_u = x / (1 + k r^2)`` (``r`` from the centre of distortion) the
    undistorted homogeneous point ``(x, y, 1 + k r^2)`` is linear in the lifted point, so the
    epipolar constraint of two such cameras is ``lift(x_j)^T G lift(x_i) = 0`` with a rank-2
    (4, 4) ``G`` (Fitzgibbon 2001, eq. 7).
    """
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,)), np.sum(x * x, axis=-1, keepdims=True)], axis=-1)


def epipolar_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, n, m*m) rows ``kron(b, a)`` of the linear system ``b^T G a = 0`` (G row-major).

    Parameters
    ----------
    a, b : (K, n, m) float64
        Homogeneous (``m = 3``) or lifted (``m = 4``) points of images i and j.
    """
    m = a.shape[-1]
    return (b[..., :, None] * a[..., None, :]).reshape(*a.shape[:-1], m * m)


@dataclass(frozen=True, eq=False)
class EpipolarFit:
    """Result of :func:`fit_epipolar_batch`.

    G : (K, m, m) float64
        Rank-2 matrices, ``b^T G a = 0`` for the points the rows were made of (unit Frobenius norm
        before the rank-2 projection; sign arbitrary).
    singular_values : (K, m*m) float64
        Of each set's weighted rows (ridge included), largest first: a null space of dimension
        more than 1 (a degenerate set) shows as ``singular_values[:, -2]`` near 0.
    """

    G: np.ndarray
    singular_values: np.ndarray


def fit_epipolar_batch(rows, weight=None, *, ridge: float = 0.0) -> EpipolarFit:
    """Weighted linear least-squares epipolar matrices of K correspondence sets, rank 2 enforced.

    Each set's ``g`` (the matrix, row-major) minimises ``sum_n w_n (rows_n . g)^2`` with
    ``|g| = 1`` (H&Z sec. 11.1-11.2); it is then projected to rank 2 by zeroing all but the two
    largest singular values (H&Z sec. 11.1.1).

    Parameters
    ----------
    rows : (K, n, m*m) array_like
        :func:`epipolar_rows` of normalised points, ``m`` 3 or 4.
    weight : (K, n) array_like, optional
        Weight (>= 0) of each row; 0 leaves a row out. Default: all 1.
    ridge : float
        With ``m = 4``, pulls the lifted entries (:data:`LIFTED_ENTRIES`) towards 0 by adding
        ``ridge`` times the mean diagonal of the normal matrix ``rows^T W rows`` to their diagonal
        (>= 0, default 0).
    Notes
    -----
    The last right singular vector of the weighted rows, accurate to their rounding; its singular
    values tell a degenerate set (:func:`fundamental_8point`'s test of 1e-10) apart. The offset
    search (:mod:`wandcal.sync.offsets`) solves the normal equations of the same least squares,
    formed from the points' products (:func:`fit_epipolar_products`: one small matrix product per
    set instead of an SVD of its rows, the condition number squared; tested against this).

    Returns
    -------
    EpipolarFit

    Raises
    ------
    ValueError
        ``rows`` not (K, n, 9) or (K, n, 16), ``weight`` not (K, n) finite and >= 0, or a bad
        ``ridge``.
    """
    rows = check_array(rows, (-1, -1, -1), "rows", finite=False)
    K, n, mm = rows.shape
    if mm not in (9, 16):
        raise ValueError(f"rows must be an array of shape (K, n, 9) or (K, n, 16), got shape {rows.shape}")
    m = {9: 3, 16: 4}[mm]
    if weight is not None:
        weight = _check_weight(weight, K, n)
    ridge = check_number(ridge, "ridge", ge=0)
    if ridge and m != 4:
        raise ValueError(f"ridge must be 0 for rows of 3 x 3 matrices (it pulls the entries of lifted 4 x 4 ones), "
                         f"got {ridge:g}")
    return _fit_epipolar(rows, weight, ridge)


NORMAL_CHUNK_ENTRIES = 2**18
"""Pairs times unknowns squared of one matrix product of :func:`fit_epipolar_products`. OpenBLAS (the
wheels' BLAS) runs a product of more multiply-adds than this on several threads; on a loaded
machine those threads wait for each other, where products of this size each run on one."""


def _check_weight(weight, K: int, n: int) -> np.ndarray:
    """(K, n) float64 pair weights, finite and >= 0 (0/1 masks given as bool too), or a ValueError."""
    weight = check_array(np.asarray(weight, dtype=np.float64), (K, n), "weight")
    if np.any(weight < 0):
        raise ValueError(f"weight must be >= 0, got {np.count_nonzero(weight < 0)} negative entries")
    return weight


def _fit_epipolar(rows: np.ndarray, weight, ridge: float) -> EpipolarFit:
    """:func:`fit_epipolar_batch` on checked arguments."""
    K, _, mm = rows.shape
    m = {9: 3, 16: 4}[mm]
    A = rows if weight is None else rows * np.sqrt(weight)[..., None]
    if ridge:
        lam = ridge * np.sum(A * A, axis=(1, 2)) / mm
        extra = np.zeros((K, LIFTED_ENTRIES.size, mm))
        extra[:, np.arange(LIFTED_ENTRIES.size), LIFTED_ENTRIES] = np.sqrt(lam)[:, None]
        A = np.concatenate([A, extra], axis=1)
    if A.shape[1] < mm:  # keep mm right singular vectors: with fewer rows the null vector is not returned
        A = np.concatenate([A, np.zeros((K, mm - A.shape[1], mm))], axis=1)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    return _rank2(Vt[:, -1], s, m)


def _solve_normal(M: np.ndarray, ridge: float, m: int) -> EpipolarFit:
    """:func:`fit_epipolar_batch`'s least squares from its (K, m*m, m*m) normal matrices ``M``
    (changed in place by the ridge): the eigenvector of the smallest eigenvalue, the singular
    values the square roots of the eigenvalues."""
    if ridge:
        M[:, LIFTED_ENTRIES, LIFTED_ENTRIES] += ridge * np.trace(M, axis1=1, axis2=2)[:, None] / (m * m)
    w, V = np.linalg.eigh(M)
    return _rank2(V[:, :, 0], np.sqrt(np.maximum(w[:, ::-1], 0.0)), m)


def _rank2(g: np.ndarray, s: np.ndarray, m: int) -> EpipolarFit:
    """:class:`EpipolarFit` of (K, m*m) unit vectors ``g`` projected to rank 2, singular values ``s``."""
    U, sg, Vt = np.linalg.svd(g.reshape(-1, m, m))
    sg[:, 2:] = 0.0
    return EpipolarFit((U * sg[:, None, :]) @ Vt, s)


PRODUCT_PAIRS = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2), (2, 3), (0, 3), (1, 3), (3, 3))
"""Coordinate pairs ``(p, r)``, ``p <= r``, of :func:`symmetric_products`: the six of a homogeneous
point first, so that a lifted point's first six products are its homogeneous point's; products 3
to 3 + m (``(p, 2)``) are the point's own coordinates where its third one is 1 (a homogeneous or
lifted point: :data:`COORDINATE_PRODUCTS`)."""

COORDINATE_PRODUCTS = slice(3, 7)
"""The products ``x_p x_2`` (p = 0..3) of :func:`symmetric_products`: of a point whose third
coordinate is 1, its coordinates themselves (bit for bit), planes at a fixed stride."""


def _product_index(m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(IA, IB)`` (m*m, m*m): entry ``[(p, q), (r, u)]`` of the normal matrix of :func:`epipolar_rows`
    (row ``(p, q)`` = ``b_p a_q``) is ``C[IA, IB]`` of the products' cross sums ``C[alpha, beta] = sum w
    b_alpha a_beta`` (:func:`fit_epipolar_products`), ``alpha`` the product ``b_p b_r``, ``beta``
    ``a_q a_u``."""
    pair = {}
    for k, (p, r) in enumerate(PRODUCT_PAIRS[:m * (m + 1) // 2]):
        pair[p, r] = pair[r, p] = k
    rows = [(p, q) for p in range(m) for q in range(m)]
    IA = np.array([[pair[p, r] for (r, _) in rows] for (p, _) in rows])
    IB = np.array([[pair[q, u] for (_, u) in rows] for (_, q) in rows])
    return IA, IB


_PRODUCT_INDEX = {m: _product_index(m) for m in (3, 4)}


def symmetric_products(x: np.ndarray, m: int) -> np.ndarray:
    """(m(m+1)/2, ...) products ``x_p x_r`` (:data:`PRODUCT_PAIRS`) of the first ``m`` (3 or 4)
    coordinates of (k, ...) points given coordinate by coordinate (planes first): what
    :func:`fit_epipolar_products` takes."""
    return np.stack([x[p] * x[r] for p, r in PRODUCT_PAIRS[:m * (m + 1) // 2]])


def fit_epipolar_products(qa, qb, weight, *, ridge: float = 0.0) -> EpipolarFit:
    """:func:`fit_epipolar_batch`'s least squares of ``epipolar_rows(a, b)`` by its normal
    equations, formed from the points' :func:`symmetric_products` instead of the rows.

    The normal matrix ``sum w kron(b, a) kron(b, a)^T`` has the entries ``sum w (b_p b_r)(a_q a_u)``:
    the cross sums of the two points' symmetric products (6 for homogeneous points, 10 lifted)
    hold all of them, so one (6 x n) by (n x 6) product per set replaces the (9 x n) by (n x 9) one
    of the rows (16 x 16: 10 x 10), and no rows are formed; summed over products of at most
    :data:`NORMAL_CHUNK_ENTRIES` / ``t**2`` pairs (single-threaded BLAS calls). The normal
    equations square the rows' condition number: equal to :func:`fit_epipolar_batch` to that
    rounding (tested), not bit for bit. The offset search's fits call :func:`fit_products`, this
    without the argument checks (the same arithmetic).

    Parameters
    ----------
    qa, qb : (t, K, n) array_like
        :func:`symmetric_products` of the normalised points of images i and j (planes first), ``t``
        6 or 10 (``m`` 3 or 4); ``qb`` may have K = 1, broadcast over the K sets.
    weight : (K, n) array_like
        Weight (>= 0) of each pair.
    ridge : float
        As :func:`fit_epipolar_batch` (lifted points only).

    Returns
    -------
    EpipolarFit
    """
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    if qa.ndim != 3 or qa.shape[0] not in (6, 10) or qb.ndim != 3 or qb.shape[0] != qa.shape[0] \
            or qb.shape[2] != qa.shape[2] or qb.shape[1] not in (1, qa.shape[1]):
        raise ValueError(f"qa and qb must be arrays of shape (6 or 10, K, n) (qb's K may be 1), got shapes {qa.shape} "
                         f"and {qb.shape}")
    t, K, n = qa.shape
    weight = _check_weight(weight, K, n)
    ridge = check_number(ridge, "ridge", ge=0)
    if ridge and t != 10:
        raise ValueError(f"ridge must be 0 for products of homogeneous points, got {ridge:g}")
    return fit_products(qa, qb, weight, ridge)


def fit_products(qa: np.ndarray, qb: np.ndarray, weight: np.ndarray, ridge: float) -> EpipolarFit:
    """:func:`fit_epipolar_products` on arguments known good (float64 products, weights (K, n) float64
    or bool, 0/1), e.g. :mod:`wandcal.sync.epipolar`'s, without their checks."""
    t, K, n = qa.shape
    m = {6: 3, 10: 4}[t]
    step = max(1, NORMAL_CHUNK_ENTRIES // (t * t))
    if K and qb.shape[1] == 1 and n <= step:  # one set of image j's points: sets stacked into one product
        wa = np.multiply(qa.transpose(1, 0, 2), weight[:, None, :], out=np.empty((K, t, n))).reshape(K * t, n)
        per = max(1, NORMAL_CHUNK_ENTRIES // (t * t * max(n, 1)))  # sets per product
        C = np.concatenate([wa[s * t:(s + per) * t] @ qb[:, 0].T for s in range(0, K, per)]).reshape(K, t, t)
        C = C.transpose(0, 2, 1)  # [k, beta, alpha] -> [k, alpha, beta]
    else:
        C = np.zeros((K, t, t))
        A, B = qa.transpose(1, 0, 2), qb.transpose(1, 0, 2)
        for s in range(0, max(n, 1), step):
            C += np.matmul(B[:, :, s:s + step] * weight[:, None, s:s + step], A[:, :, s:s + step].transpose(0, 2, 1))
    IA, IB = _PRODUCT_INDEX[m]
    return _solve_normal(C[:, IA, IB], ridge, m)


def sampson_distance_batch(G, a, b, scale_a: float = 1.0, scale_b: float = 1.0) -> np.ndarray:
    """(K, n) Sampson distances of K sets of n point pairs, each set under its own matrix.

    The first-order geometric error ``|b^T G a| / |grad|`` (H&Z eq. 11.9, square-rooted), the
    gradient taken with respect to the pixel coordinates of both points. ``m = 3``: ``G`` a
    fundamental matrix on ``(x, y, 1)``; ``m = 4``: the lifted constraint on ``(x, y, 1, x^2 +
    y^2)``, whose gradient has the extra terms ``2 x``, ``2 y`` of the last coordinate.

    Parameters
    ----------
    G : (K, m, m) array_like
        ``b^T G a = 0``; ``m`` 3 or 4.
    a, b : (K, n, k) array_like
        Homogeneous (:func:`homogeneous`) or lifted (:func:`lift_points`) points of images i and
        j, ``k >= m``: the first ``m`` coordinates are used (lifted points serve both models).
    scale_a, scale_b : float
        Units of the points per pixel of each image (> 0): the ``T[0, 0]`` of the normalising
        similarity the points were moved by, 1 for pixels. The distance is in pixels.

    Returns
    -------
    (K, n) float64
        NaN where a point is NaN.
    """
    G = check_array(G, (-1, -1, -1), "G", finite=False)
    K, m = G.shape[0], G.shape[-1]
    if G.shape[1:] not in ((3, 3), (4, 4)):
        raise ValueError(f"G must be an array of shape (K, 3, 3) or (K, 4, 4), got shape {G.shape}")
    a = check_array(a, (K, -1, -1), "a", finite=False)
    b = check_array(b, (K, -1, -1), "b", finite=False)
    if a.shape != b.shape or a.shape[-1] < m:
        raise ValueError(f"a and b must be arrays of the same shape (K, n, >= {m}), got shapes {a.shape} and {b.shape}")
    return _sampson(G, a, b, check_positive(scale_a, "scale_a"), check_positive(scale_b, "scale_b"))


def _sampson(G: np.ndarray, a: np.ndarray, b: np.ndarray, scale_a: float, scale_b: float) -> np.ndarray:
    """:func:`sampson_distance_batch` on checked arguments: the square root of
    :func:`sampson_squared_planes` of the points' coordinate planes."""
    return np.sqrt(sampson_squared_planes(G, a.transpose(2, 0, 1), b.transpose(2, 0, 1), scale_a, scale_b))


def sampson_squared_planes(G: np.ndarray, A: np.ndarray, B: np.ndarray, scale_a: float = 1.0,
                           scale_b: float = 1.0) -> np.ndarray:
    """(K, n) squared :func:`sampson_distance_batch` (px^2) of points given coordinate by coordinate.

    Parameters
    ----------
    G : (K, m, m) float64
        ``b^T G a = 0``; ``m`` 3 or 4.
    A : (k, K, n) float64
        Image i's points, coordinate planes first (``k >= m``: the first ``m`` are used; planes
        at a fixed stride, e.g. a transposed view or :data:`COORDINATE_PRODUCTS` of
        :func:`symmetric_products`); each set's ``(m, n)`` block one matrix product.
    B : (k, K, n) or (k, 1, n) float64
        Image j's (K = 1: the same points for every set, all sets' ``G^T b`` one matrix product).
    scale_a, scale_b : float
        As :func:`sampson_distance_batch`.

    Notes
    -----
    The offset search's distances (:mod:`wandcal.sync.epipolar`): the same formula as
    :func:`sampson_distance_batch`, equal to its square to rounding, laid out for its many sets
    (each set's ``G a`` one product of (m, m) by (m, n), every other step on contiguous planes) and
    squared for comparison with squared thresholds (no square root); every Sampson distance of
    this module is its square root. Unchecked arguments (the callers check them).
    """
    K, m = G.shape[0], G.shape[-1]
    n = A.shape[-1]
    rows = [0, 1, 3][:m - 1]  # G^T b's rows 0, 1 (and 3): the gradient in a's pixels
    Ga = np.matmul(G, A[:m].transpose(1, 0, 2))  # (K, m, n): G a
    Gt = G.transpose(0, 2, 1)[:, rows]
    if B.shape[1] == 1:
        Gtb = (Gt.reshape(-1, m) @ B[:m, 0]).reshape(K, m - 1, n)
    else:
        Gtb = np.matmul(Gt, B[:m].transpose(1, 0, 2))
    r = np.einsum("ckn,kcn->kn", B[:m], Ga)  # b^T G a, summed over c in order
    if m == 4:
        Gtb = np.stack([Gtb[:, 0] + 2.0 * A[0] * Gtb[:, 2], Gtb[:, 1] + 2.0 * A[1] * Gtb[:, 2]], axis=1)
        Ga = np.stack([Ga[:, 0] + 2.0 * B[0] * Ga[:, 3], Ga[:, 1] + 2.0 * B[1] * Ga[:, 3]], axis=1)
    den = np.einsum("kcn,kcn->kn", Gtb[:, :2], Gtb[:, :2])  # the gradient's squares in a's pixels ...
    den *= scale_a**2
    db = np.einsum("kcn,kcn->kn", Ga[:, :2], Ga[:, :2])  # ... and in b's
    db *= scale_b**2
    den += db
    r *= r
    r /= np.maximum(den, 1e-300, out=den)
    return r


def fundamental_8point(x_i, x_j) -> np.ndarray:
    """Normalised 8-point fundamental matrix, rank 2 enforced, ``|F| = 1``.

    Parameters
    ----------
    x_i, x_j : (n, 2) array_like
        Corresponding points in images i and j (any consistent pixel frame), n >= 8.

    Returns
    -------
    (3, 3) float64
        ``F`` with ``x_j^T F x_i = 0``, Frobenius norm 1, sign fixed so the largest-magnitude
        entry is positive.

    Raises
    ------
    CalibrationError
        Fewer than 8 correspondences, or a degenerate configuration (points on a line, or all
        correspondences fitted by a 2-parameter family of F).
    """
    x_i, x_j = _check_pairs(x_i, x_j)
    n = x_i.shape[0]
    if n < 8:
        raise CalibrationError(f"the 8-point algorithm needs at least 8 correspondences, got {n}: "
                               "record more frames where both cameras see the wand")
    T_i, T_j = hartley_normalization(x_i), hartley_normalization(x_j)
    a, b = homogeneous(normalize_points(x_i, T_i)), homogeneous(normalize_points(x_j, T_j))
    fit = _fit_epipolar(epipolar_rows(a[None], b[None]), None, 0.0)
    s = fit.singular_values[0]
    if s[7] < 1e-10 * s[0]:
        raise CalibrationError(
            f"the correspondences are degenerate for the 8-point algorithm (singular values "
            f"{s[7]:.2e} vs {s[0]:.2e}): move the wand through more of the shared view, not along one line or plane")
    F = fit.G[0]
    F = T_j.T @ F @ T_i
    return _normalize_sign(F)


def _normalize_sign(F: np.ndarray) -> np.ndarray:
    F = F / np.linalg.norm(F)
    k = np.argmax(np.abs(F))
    return F * np.sign(F.flat[k])


def epipoles(F) -> tuple[np.ndarray, np.ndarray]:
    """``(e_i, e_j)`` homogeneous unit vectors with ``F e_i = 0`` and ``F^T e_j = 0``."""
    F = check_array(F, (3, 3), "F")
    U, _, Vt = np.linalg.svd(F)
    return Vt[-1], U[:, -1]


def sampson_distance(F, x_i, x_j) -> np.ndarray:
    """First-order geometric error (px) of each correspondence, H&Z eq. 11.9, square-rooted.

    Parameters
    ----------
    F : (3, 3) array_like
        ``x_j^T F x_i = 0`` in the pixel frame of the points.
    x_i, x_j : (n, 2) array_like
        Corresponding points (px).

    Returns
    -------
    (n,) float64
        :func:`sampson_distance_batch` of the one set.
    """
    F = check_array(F, (3, 3), "F")
    x_i, x_j = _check_pairs(x_i, x_j)
    return _sampson(F[None], homogeneous(x_i)[None], homogeneous(x_j)[None], 1.0, 1.0)[0]


@dataclass(frozen=True, eq=False)
class FundamentalResult:
    """A robustly estimated F: the matrix, the inlier mask, and the threshold used (px)."""

    F: np.ndarray
    inliers: np.ndarray
    threshold_px: float
    n_iterations: int


def fundamental_ransac(x_i, x_j, rng: np.random.Generator, threshold_px: float = 2.0,
                       confidence: float = 0.999, max_iterations: int = 2000,
                       groups=None, n_groups_per_set: int = 4) -> FundamentalResult:
    """RANSAC over minimal sets, then iterated least-squares refits on the inliers (H&Z alg. 11.4).

    Parameters
    ----------
    x_i, x_j : (n, 2) array_like
        Correspondences (pixels).
    rng : numpy.random.Generator
        Source of the random subsets (seed it for reproducibility).
    threshold_px : float
        Sampson distance below which a correspondence is an inlier.
    groups : (n,) int array_like, optional
        Points that stand or fall together (the three markers of one wand sample). A minimal
        set is then ``n_groups_per_set`` whole groups, and a group is an inlier only if all its
        points are.

    Returns
    -------
    FundamentalResult
        ``F`` refitted on the final inliers; the refit and the inlier test are repeated until
        the inlier set stops changing (at most 10 times).

    Raises
    ------
    CalibrationError
        Too few correspondences or fewer than 8 inliers.
    """
    x_i, x_j = _check_pairs(x_i, x_j)
    n = x_i.shape[0]
    if n < 8:
        raise CalibrationError(f"RANSAC needs at least 8 correspondences, got {n}")
    if groups is None:
        labels = np.arange(n)
        per_set = 8
    else:
        labels = np.unique(np.asarray(groups), return_inverse=True)[1].ravel()
        if labels.shape != (n,):
            raise ValueError(f"groups must be an array of shape ({n}), got shape {np.shape(groups)}")
        per_set = n_groups_per_set
    n_lab = int(labels.max()) + 1
    if n_lab < per_set:
        raise CalibrationError(f"RANSAC needs at least {per_set} groups of points, got {n_lab}")

    h_i, h_j = homogeneous(x_i)[None], homogeneous(x_j)[None]

    def inliers_of(F):
        ok = _sampson(F[None], h_i, h_j, 1.0, 1.0)[0] < threshold_px  # sampson_distance
        bad = np.zeros(n_lab, dtype=bool)
        np.logical_or.at(bad, labels, ~ok)
        return ~bad[labels]

    best = None
    n_needed, it = max_iterations, 0
    while it < min(n_needed, max_iterations):
        it += 1
        chosen = rng.choice(n_lab, per_set, replace=False)
        idx = np.flatnonzero(np.isin(labels, chosen))
        if idx.size < 8:
            continue
        try:
            F = fundamental_8point(x_i[idx], x_j[idx])
        except CalibrationError:
            continue
        inl = inliers_of(F)
        if best is None or inl.sum() > best.sum():
            best = inl
            w = len(np.unique(labels[inl])) / n_lab
            if w >= 1.0:
                break
            p_clean = w**per_set  # chance that a minimal set is all inliers
            if p_clean > 1e-12:
                n_needed = int(np.ceil(np.log(1 - confidence) / np.log1p(-min(p_clean, 1 - 1e-16))))
    if best is None or best.sum() < 8:
        raise CalibrationError(f"RANSAC found no fundamental matrix with 8 or more inliers among {n} points "
                               f"at {threshold_px} px: check the marker ordering and synchronisation")
    inl = best
    for _ in range(10):
        F = fundamental_8point(x_i[inl], x_j[inl])
        new = inliers_of(F)
        if new.sum() < 8 or np.array_equal(new, inl):
            break
        inl = new
    return FundamentalResult(F, inl, float(threshold_px), it)
