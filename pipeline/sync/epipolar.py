"""How well candidate pairings of two cameras' markers fit one epipolar geometry.

The scoring behind the start-offset search (:mod:`wandcal.sync.offsets`) and the clock refinement
(:mod:`wandcal.sync.clock`): K candidate sets of marker pairs, each fitted robustly with its own
fundamental matrix (then, optionally, the distortion-aware lifted ``G``), give every pair's Sampson
distance (:func:`epipolar_distances`) or each set's count of consistent pairs
(:func:`epipolar_inlier_counts`); a 2-marker wand's ends are paired under both labellings
(:func:`end_distances`, :func:`fit_end_labels`).

References
----------
Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 11.1-11.2 (normalised 8-point),
11.4.3 (Sampson distance). Fitzgibbon, "Simultaneous linear estimation of multiple view geometry
and lens distortion", CVPR 2001 (division model). Robust fit: least squares followed by trimmed
refits (the "concentration steps" of Rousseeuw & Van Driessen, "Computing LTS regression for large
data sets", 2006).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.fundamental import (COORDINATE_PRODUCTS, fit_products, hartley_normalization, lift_points,
                                       normalize_points, sampson_squared_planes, symmetric_products)
from wandcal.sync.threads import thread_map

__all__ = ["CHUNK_PAIRS", "LABEL_ROUNDS", "LIFT_RIDGE", "MIN_PAIRS", "TRIM_FRACTION", "end_distances",
           "epipolar_distances", "epipolar_inlier_counts", "fit_end_labels", "lift_normalized", "lifted_inlier_counts",
           "lifted_products", "point_normalizer"]


MIN_PAIRS = 16
"""Marker pairs needed to fit the 16 entries of the lifted epipolar matrix."""
TRIM_FRACTION = 0.5
"""Fraction of each candidate's pairs (the closest to the least-squares fit) that the first refit keeps."""
LIFT_RIDGE = 1e-3
"""Ridge on the lifted entries of ``G`` (relative to the mean diagonal of the normal matrix). With
little distortion the 16 entries have near-null directions away from the plain ``F``, and the
fitted ``G`` then keeps none of the true offset's pairs once made rank 2 (paper6, cam2-cam1: 0 of
565); 1e-3 keeps 562 there and still fits studio12's distortion (all 1649 pairs of cam0-cam10)."""

CHUNK_PAIRS = 20000
"""Pairs of the candidate sets that :func:`lifted_inlier_counts` fits at once: its temporaries then
stay in the caches (chosen by timing the coarse scan's 201 sets of 600 pairs in chunks of 5,000 to
40,000 pairs and all at once: 20,000 and 40,000 were the fastest). The chunks are also what
several threads share out (``threads``): their bounds depend on the sets' sizes alone."""


def epipolar_inlier_counts(x_i, x_j, valid, threshold_px: float, lifted: bool = True, T_i=None,
                           T_j=None, threads: int = 1) -> np.ndarray:
    """Consistent pairs of each candidate correspondence set under its own robustly fitted geometry.

    The geometry is a fundamental matrix ``x_j^T F x_i = 0``, then (``lifted``) the epipolar
    constraint of two cameras with one-parameter division-model radial distortion,
    ``lift(x_j)^T G lift(x_i) = 0`` with ``lift(x) = (x, y, 1, x^2 + y^2)`` and ``G`` a rank-2
    (4, 4) matrix fitted linearly (16 unknowns) on the pairs that ``F`` kept. A plain ``F``
    leaves residuals of several pixels on distorted lenses (``studio12``: k1 down to -0.23),
    enough for an offset one frame wrong to fit better than the true one; ``G`` fits the true
    offset's pairs to the detection noise.

    Parameters
    ----------
    x_i, x_j : (K, n, 2) array_like
        K candidate sets of n pixel pairs (any values where not ``valid``).
    valid : (K, n) bool
        Which pairs exist.
    threshold_px : float
        Sampson distance (px) of an inlier.
    lifted : bool
        Refit with the distortion-aware ``G`` after ``F`` (default True).
    T_i, T_j : (3, 3), optional
        Normalising similarities of the two images (:func:`wandcal.calib.fundamental.hartley_normalization`
        of all their points); default: from the valid points given.
    threads : int
        Threads that fit the chunks of sets (:func:`lifted_inlier_counts`); default 1.

    Returns
    -------
    (K,) int
        Inliers of each set after a least-squares ``F``, a refit on the closest half and a refit
        on the pairs within 4 times the threshold (counted under that ``F``); with ``lifted``, a
        refit of ``F`` on the pairs within the threshold and ``G`` fitted on those it keeps
        (counted under ``G``). 0 for a set with fewer than :data:`MIN_PAIRS` pairs.

    References
    ----------
    Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and lens distortion",
    CVPR 2001 (the division model, whose undistorted point is linear in ``lift(x)``); Hartley &
    Zisserman sec. 11.2 (normalisation), 11.4.3 (Sampson distance).
    """
    qa, qb, valid, T_i, T_j = _lifted_planes(x_i, x_j, valid, T_i, T_j, lifted)
    return lifted_inlier_counts(qa, qb, valid, threshold_px, lifted, T_i[0, 0], T_j[0, 0], threads)


def epipolar_distances(x_i, x_j, valid, threshold_px: float, lifted: bool = True, T_i=None,
                       T_j=None, fit=None) -> np.ndarray:
    """Sampson distances (px) of every pair under its set's robustly fitted epipolar geometry.

    The fit of :func:`epipolar_inlier_counts` (same arguments), whose inliers are the pairs
    under ``threshold_px``; here every valid pair's distance is returned, e.g. for the median
    distance as a measure of how well a set of correspondences fits one geometry. ``fit`` (K, n)
    bool, optional: the pairs the geometry is fitted to (default every valid pair); the other
    valid pairs are only measured under it.

    Returns
    -------
    (K, n) float
        Distances (px); ``inf`` where not ``valid`` and for every pair of a set with fewer than
        :data:`MIN_PAIRS` valid pairs to fit.
    """
    qa, qb, valid, T_i, T_j = _lifted_planes(x_i, x_j, valid, T_i, T_j, lifted)
    d2, n_valid = _robust_fit(qa, qb, valid, threshold_px, lifted, T_i[0, 0], T_j[0, 0], fit)
    return np.where((n_valid >= MIN_PAIRS)[:, None], np.sqrt(d2), np.inf)


def _lifted_planes(x_i, x_j, valid, T_i, T_j, lifted) -> tuple:
    """``(qa, qb, valid, T_i, T_j)``: pixel pairs (K, n, 2) checked, normalised (by ``T``, from the
    valid points where None), lifted and multiplied out, planes first (:func:`lifted_products`:
    (10, K, n), the first 6 without ``lifted``); pairs not valid at 0."""
    x_i, x_j = np.asarray(x_i, np.float64), np.asarray(x_j, np.float64)
    valid = np.asarray(valid, bool)
    if valid.ndim != 2:
        raise ValueError(f"valid must be an array of shape (K, n), got shape {valid.shape}")
    K, n = valid.shape
    if x_i.shape != (K, n, 2) or x_j.shape != (K, n, 2):
        raise ValueError(f"x_i and x_j must be arrays of shape (K, n, 2) = ({K}, {n}, 2), got shapes {x_i.shape} "
                         f"and {x_j.shape}")
    x_i = np.where(valid[..., None], x_i, 0.0)
    x_j = np.where(valid[..., None], x_j, 0.0)
    T_i = point_normalizer(x_i[valid]) if T_i is None else np.asarray(T_i, np.float64)
    T_j = point_normalizer(x_j[valid]) if T_j is None else np.asarray(T_j, np.float64)
    return lifted_products(x_i, T_i, lifted), lifted_products(x_j, T_j, lifted), valid, T_i, T_j


def lift_normalized(uv, T) -> np.ndarray:
    """(..., 4) :func:`wandcal.calib.fundamental.lift_points` of (..., 2) pixel points moved by the
    similarity ``T`` (:func:`point_normalizer`); a point with a non-finite coordinate is taken as
    ``(0, 0)`` first, as :func:`epipolar_inlier_counts` does with pairs that are not valid (they
    weigh 0 in every fit)."""
    x = np.asarray(uv, np.float64)
    x = np.where(np.all(np.isfinite(x), axis=-1, keepdims=True), x, 0.0)
    return lift_points(normalize_points(x, T))


def lifted_products(uv, T, lifted: bool = True) -> np.ndarray:
    """(10, ...) :func:`wandcal.calib.fundamental.symmetric_products` of the :func:`lift_normalized`
    points of (..., 2) pixels ``uv``, planes first (the first 6, those of the homogeneous points,
    without ``lifted``): what :func:`lifted_inlier_counts` fits, the points' coordinates among them
    (:data:`wandcal.calib.fundamental.COORDINATE_PRODUCTS`). Multiplying each camera's points out
    once serves every candidate pairing of them (a gather of the products, the same numbers)."""
    x = lift_normalized(uv, T)
    return symmetric_products(np.moveaxis(x, -1, 0), 4 if lifted else 3)


def lifted_inlier_counts(qa, qb, valid, threshold_px: float, lifted: bool, scale_i: float,
                         scale_j: float, threads: int = 1) -> np.ndarray:
    """:func:`epipolar_inlier_counts` of pairs already normalised, lifted and multiplied out.

    Parameters
    ----------
    qa : (t, K, n) array_like
        :func:`lifted_products` of image i's points, planes first (e.g. a gather of one camera's
        products; without ``lifted`` the first 6 suffice, t >= 6, else t = 10); finite, any values
        where not ``valid``.
    qb : (t, K, n) or (t, 1, n) array_like
        Those of image j (K = 1: the same points in every set, e.g. the other camera's).
    valid : (K, n) bool
    threshold_px, lifted : as :func:`epipolar_inlier_counts`
    scale_i, scale_j : float
        ``T[0, 0]`` of the normalising similarities (units per pixel), for distances in pixels.
    threads : int
        Threads that fit the chunks (>= 1, at most one per chunk; default 1: in the caller's
        thread). Each chunk is fitted as it would be alone and the counts are joined in order,
        so the result is the same for any number (:func:`wandcal.sync.threads.thread_map`).

    Returns
    -------
    (K,) int
        What :func:`epipolar_inlier_counts` counts (which normalises, lifts and calls this), to
        rounding where ``qb`` is given once (the sets' normal matrices then come from one stacked
        product, :func:`wandcal.calib.fundamental.fit_epipolar_products`), so that a count could
        differ only for a pair within rounding of the threshold (none did in the sync, LED and
        two-marker tests, bench scale's rings and the demo). The sets are
        fitted in chunks of about :data:`CHUNK_PAIRS` pairs so that the temporaries stay in the
        caches (each set is fitted alone: chunks change no number).
    """
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    valid = np.asarray(valid, bool)
    K, n = valid.shape
    need = 10 if lifted else 6
    if qa.shape[0] < need or qb.shape[0] < need:
        raise ValueError(f"qa and qb must hold {need} products (lifted_products) for lifted={lifted}, got "
                         f"{qa.shape[0]} and {qb.shape[0]}")
    step = max(1, CHUNK_PAIRS // max(n, 1))

    def count(s):
        b = qb if qb.shape[1] == 1 else qb[:, s:s + step]
        d2, n_valid = _robust_fit(qa[:, s:s + step], b, valid[s:s + step], threshold_px, lifted, scale_i, scale_j)
        return np.where(n_valid >= MIN_PAIRS, (d2 < threshold_px**2).sum(axis=1), 0)

    counts = thread_map(count, range(0, K, step), threads)
    return np.concatenate(counts) if counts else np.zeros(0, np.int64)


def _robust_fit(qa, qb, valid, threshold_px, lifted, scale_i, scale_j, fit=None, fit_cols=None) -> tuple:
    """``(d2, n_valid)``: (K, n) squared Sampson distances (px^2; inf where not ``valid``) under the
    final fit of :func:`epipolar_inlier_counts` and (K,) pairs fitted, of the :func:`lifted_products`
    ``qa`` (t, K, n) and ``qb`` (t, K or 1, n) of normalised points; ``fit`` (K, n) bool, optional:
    the pairs the geometry is fitted to (default every valid one), the others only measured under
    it (:func:`epipolar_distances`); ``fit_cols``, optional: only the first ``fit_cols`` pairs of
    each set are fitted (their weights summed over all pairs, 0 beyond them: the same sums as the
    ``fit`` mask of them), the others only measured, and the fits before the last measure only those.

    The normal matrices come from the points' symmetric products
    (:func:`wandcal.calib.fundamental.fit_epipolar_products`, no rows formed) and the distances
    on the coordinate planes among them, compared squared
    (:func:`wandcal.calib.fundamental.sampson_squared_planes`): the fits of the rows and the
    distances of :func:`wandcal.calib.fundamental.sampson_distance_batch`, equal to rounding."""
    K, n = valid.shape
    c = n if fit_cols is None else fit_cols
    fit = valid[:, :c] if fit is None else valid[:, :c] & np.asarray(fit, bool)[:, :c]
    n_valid = fit.sum(axis=1)
    A, B = qa[COORDINATE_PRODUCTS], qb[COORDINATE_PRODUCTS]  # (x, y, 1, r^2) planes at a fixed stride
    padded = np.zeros((K, n), bool)  # a weight of the first c pairs over all of them: the sums of every pair

    def distances2(weight, m, final=False):
        """The fitted pairs' squared distances under the fit to ``weight``; every pair's (inf where not
        ``valid``) when ``final``."""
        t = m * (m + 1) // 2
        if c < n:
            padded[:, :c] = weight
            weight = padded
        G = fit_products(qa[:t], qb[:t], weight, LIFT_RIDGE if m == 4 else 0.0).G
        if not final:
            return sampson_squared_planes(G, A[:, :, :c], B[:, :, :c], scale_i, scale_j)
        r = sampson_squared_planes(G, A, B, scale_i, scale_j)
        r[~valid] = np.inf
        return r

    def refit(weight, factor, m):
        new = fit & (distances2(weight, m) < (factor * threshold_px)**2)
        return np.where((new.sum(axis=1) >= MIN_PAIRS)[:, None], new, weight)

    d2 = distances2(fit, 3)
    kth = np.maximum(np.ceil(TRIM_FRACTION * n_valid).astype(int) - 1, 0)
    weight = refit(fit & (d2 <= _kth_smallest(np.where(fit, d2, np.inf), kth)[:, None]), 4.0, 3)
    m = 3
    if lifted:
        weight, m = refit(weight, 1.0, 3), 4
    return distances2(weight, m, final=True), n_valid


def _kth_smallest(d: np.ndarray, kth: np.ndarray) -> np.ndarray:
    """(K,) the ``kth[k]``-th smallest (from 0) of each row of (K, n) ``d`` (no NaN): one partition at
    one index, the rows padded with ``-inf`` (``max(kth) - kth[k]`` of them) and ``inf``."""
    K, n = d.shape
    if K == 0:
        return np.zeros(0)
    top = int(kth.max())
    extra = top - int(kth.min())
    padded = np.empty((K, n + extra))
    padded[:, :n] = d
    padded[:, n:] = np.where(np.arange(extra) < (top - kth)[:, None], -np.inf, np.inf)
    return np.partition(padded, top, axis=1)[:, top]


def end_distances(a, b, threshold_px: float, labels=None, T_i=None, T_j=None) -> tuple:
    """Sampson distances (px) of a 2-marker wand's ends under both labellings, whatever the labels.

    Parameters
    ----------
    a, b : (K, n, 3, 2) array_like
        K candidate sets of n paired frames of two cameras (ends in slots 0 and 2; a frame
        counts where all four ends are finite).
    threshold_px : float
        As :func:`epipolar_inlier_counts`.
    labels : (K, n) bool, optional
        The labelling to fit the geometry to: True where b's ends are swapped against a's. Default:
        none known, the geometry is fitted to the ends' midpoints (label-free; under perspective
        a midpoint's image is off the image midpoint by ``|ac| log(z_C / z_A) / 4``, a few px at
        most for wands short against their distance, which the trimmed refit absorbs).
    T_i, T_j : (3, 3), optional
        Normalising similarities (default: from the points given).

    Returns
    -------
    same, swapped : (K, n) float
        Per frame the larger Sampson distance of its two end pairs as labelled and with b's ends
        swapped, under the robust plain-F fit (:func:`epipolar_distances`, ``lifted`` False); inf
        where the frame does not count or its set has too few frames.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    T_i = point_normalizer(a[..., [0, 2], :]) if T_i is None else T_i
    T_j = point_normalizer(b[..., [0, 2], :]) if T_j is None else T_j
    return _end_fit(_end_planes(a, b, T_i, T_j), threshold_px, labels)


def _end_planes(a, b, T_i, T_j) -> tuple:
    """What :func:`end_distances` fits whatever the labels, of (K, n, 3, 2) ``a`` and ``b``:
    ``(x_i, x_j, q_i, q_j, ok, T_i, T_j)``, the ends (slots 0 and 2) of each camera (2, K, n, 2),
    0 in the frames that do not count (``ok`` (K, n) False), and their :func:`lifted_products`
    (6, 2, K, n): each labelling's pairs are a selection of them (the same numbers)."""
    ok = np.all(np.isfinite(a[..., [0, 2], :]), axis=(-2, -1)) & np.all(np.isfinite(b[..., [0, 2], :]),
                                                                       axis=(-2, -1))
    x_i = np.where(ok[..., None], np.stack([a[..., 0, :], a[..., 2, :]]), 0.0)
    x_j = np.where(ok[..., None], np.stack([b[..., 0, :], b[..., 2, :]]), 0.0)
    T_i, T_j = np.asarray(T_i, np.float64), np.asarray(T_j, np.float64)
    return x_i, x_j, lifted_products(x_i, T_i, False), lifted_products(x_j, T_j, False), ok, T_i, T_j


def _end_fit(planes: tuple, threshold_px: float, labels) -> tuple:
    """:func:`end_distances` of its :func:`_end_planes`: the geometry fitted to the ends' midpoints
    (``labels`` None) or to the ends as labelled, every labelling's distances measured under it."""
    x_i, x_j, q_i, q_j, ok, T_i, T_j = planes
    K, n = ok.shape
    if labels is None:
        fit_i = lifted_products(0.5 * (x_i[0] + x_i[1]), T_i, False)
        fit_j = lifted_products(0.5 * (x_j[0] + x_j[1]), T_j, False)
    else:
        sw = np.asarray(labels, bool)
        fit_i = np.concatenate([q_i[:, 0], q_i[:, 1]], axis=-1)
        fit_j = np.concatenate([np.where(sw, q_j[:, 1], q_j[:, 0]), np.where(sw, q_j[:, 0], q_j[:, 1])], axis=-1)
    m = fit_i.shape[-1]
    qa = np.concatenate([fit_i, q_i[:, 0], q_i[:, 1], q_i[:, 0], q_i[:, 1]], axis=-1)
    qb = np.concatenate([fit_j, q_j[:, 0], q_j[:, 1], q_j[:, 1], q_j[:, 0]], axis=-1)
    valid = np.concatenate([ok] * (m // n + 4), axis=1)
    d2, n_fit = _robust_fit(qa, qb, valid, threshold_px, False, T_i[0, 0], T_j[0, 0], fit_cols=m)
    d = np.where((n_fit >= MIN_PAIRS)[:, None], np.sqrt(d2), np.inf)[:, m:].reshape(K, 4, n)
    return np.maximum(d[:, 0], d[:, 1]), np.maximum(d[:, 2], d[:, 3])


LABEL_ROUNDS = 8
"""Refits of :func:`fit_end_labels` at most. From the midpoints' geometry the labelling settles
in 5-6 refits on ci-small (3 % of the frames then differ from the truth, as many as under the
geometry of the true labels: the wand along an epipolar line, distortion)."""


def fit_end_labels(a, b, threshold_px: float, T_i=None, T_j=None, rounds: int = LABEL_ROUNDS,
                   threads: int = 1) -> tuple:
    """:func:`end_distances` of a 2-marker wand's paired frames, refitted until the labelling
    they choose (swapped where ``swapped < same``) stops changing, ``rounds`` refits at most; the
    first fit is the midpoints'. Returns the last ``(same, swapped)``.

    The K sets are refitted in chunks of about :data:`CHUNK_PAIRS` pairs (:func:`end_distances`
    fits and measures at most ``6 n`` pairs a set), on ``threads`` threads, each chunk until its
    own labelling settles: a set is fitted alone, and one whose labelling no longer changes is
    refitted to the same numbers, so its result is the same whichever sets it is refitted with
    and however often (``T_i``, ``T_j``, when not given, are the whole batch's, as before). The
    temporaries of a chunk stay in the caches, and the chunks that settle stop early. A chunk's
    ends are normalised, lifted and multiplied out once (:func:`_end_planes`): each refit takes
    its labelling's selection of them (the same numbers as :func:`end_distances` of the chunk)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    T_i = point_normalizer(a[..., [0, 2], :]) if T_i is None else T_i
    T_j = point_normalizer(b[..., [0, 2], :]) if T_j is None else T_j
    K, n = a.shape[:2]
    step = max(1, CHUNK_PAIRS // max(6 * n, 1))

    def fit(s):
        planes = _end_planes(a[s:s + step], b[s:s + step], T_i, T_j)
        same, swapped = _end_fit(planes, threshold_px, None)
        for _ in range(rounds):
            labels = swapped < same
            same, swapped = _end_fit(planes, threshold_px, labels)
            if np.array_equal(swapped < same, labels):
                break
        return same, swapped

    parts = thread_map(fit, range(0, max(K, 1), step), threads)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def point_normalizer(uv) -> np.ndarray:
    """:func:`wandcal.calib.fundamental.hartley_normalization` of the finite points of (..., 2) ``uv``."""
    pts = np.asarray(uv, np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return hartley_normalization(pts) if pts.shape[0] else np.eye(3)
