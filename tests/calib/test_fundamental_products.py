"""wandcal.calib.fundamental.fit_epipolar_products (the offset search's fit from the points'
symmetric products, by the normal equations) against fit_epipolar_batch (the SVD of the rows)."""

import numpy as np
import pytest

from wandcal.calib.fundamental import (COORDINATE_PRODUCTS, NORMAL_CHUNK_ENTRIES, PRODUCT_PAIRS, epipolar_rows,
                                       fit_epipolar_batch, fit_epipolar_products, lift_points, sampson_distance_batch,
                                       sampson_squared_planes, symmetric_products)
from tests.calib.test_fundamental import _normalised_sets, _same_up_to_sign


def _planes(x):
    """(K, n, k) points -> (k, K, n) coordinate planes (planes first)."""
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def test_products_give_the_rows_least_squares_fit():
    """Homogeneous points (6 products) and lifted ones (10, ridge 1e-3), weights 0/1 and in [0, 1],
    on four noisy seeded pairs of 300 points and on three of 3000 lifted points (summed in two
    chunks of NORMAL_CHUNK_ENTRIES / 100 pairs): the same G as the SVD of the weighted rows to 1e-9
    and the same singular values to 1e-12 of the largest. The normal equations square the rows'
    condition (s_0 / s_14 up to 1.9e3 on the lifted sets, s_0 / s_7 <= 36 on the plain ones), so
    their solution carries rounding of about 1e-16 times its square (3.6e-10 here): measured
    1.4e-11 (G, the lifted 3000-point sets; 2.3e-14 plain) and 6.4e-14 (singular values)."""
    rng = np.random.default_rng(5)
    for seeds, n in ((range(50, 54), 300), (range(60, 63), 3000)):
        a, b, _, _ = _normalised_sets(seeds, n)
        la, lb = lift_points(a[..., :2]), lift_points(b[..., :2])
        for m, ridge in ((3, 0.0), (4, 1e-3)):
            if n > NORMAL_CHUNK_ENTRIES // (m * (m + 1) // 2) ** 2:
                assert m == 4  # the lifted products of the long sets are summed in two chunks
            for weight in ((rng.random(a.shape[:2]) < 0.7).astype(float), rng.uniform(0, 1, a.shape[:2])):
                rows = fit_epipolar_batch(epipolar_rows(la[..., :m], lb[..., :m]), weight, ridge=ridge)
                prod = fit_epipolar_products(symmetric_products(_planes(la), m), symmetric_products(_planes(lb), m),
                                             weight, ridge=ridge)
                assert _same_up_to_sign(rows.G, prod.G) < 1e-9
                top = rows.singular_values[:, 0].max()
                assert np.abs(rows.singular_values - prod.singular_values).max() < 1e-12 * top
    # one set of camera j's points for every set (the offset search's case): short sets take the
    # stacked product, long ones the chunked sums; both the least squares of the SVD fit of the
    # rows (measured: G to 2.9e-13 short and 6.4e-13 long lifted, 2.2e-14 plain)
    for seeds, n in ((range(70, 74), 300), (range(60, 63), 3000)):
        a, b, _, _ = _normalised_sets(seeds, n)
        la, lb = lift_points(a[..., :2]), lift_points(b[..., :2])
        lb1 = np.ascontiguousarray(np.broadcast_to(lb[:1], lb.shape))
        w = rng.uniform(0, 1, la.shape[:2])
        for m, ridge in ((3, 0.0), (4, 1e-3)):
            one = fit_epipolar_products(symmetric_products(_planes(la), m), symmetric_products(_planes(lb[:1]), m), w,
                                        ridge=ridge)
            rows = fit_epipolar_batch(epipolar_rows(la[..., :m], lb1[..., :m]), w, ridge=ridge)
            assert _same_up_to_sign(rows.G, one.G) < 1e-9
    assert 300 <= NORMAL_CHUNK_ENTRIES // 100 < 3000  # the two branches, for the lifted sets


def test_products_are_the_pairs_of_coordinates_homogeneous_first():
    """symmetric_products: the products of PRODUCT_PAIRS, planes first, the homogeneous point's six
    first (a lifted point's first six products are its homogeneous point's, bit for bit), and
    COORDINATE_PRODUCTS the lifted point's four coordinates themselves, bit for bit (its third is 1)."""
    x = _planes(lift_points(np.random.default_rng(3).normal(size=(2, 7, 2))))
    q4, q3 = symmetric_products(x, 4), symmetric_products(x, 3)
    assert q4.shape == (10, 2, 7) and q3.shape == (6, 2, 7)
    np.testing.assert_array_equal(q4[:6], q3)
    for k, (p, r) in enumerate(PRODUCT_PAIRS):
        np.testing.assert_array_equal(q4[k], x[p] * x[r])
    np.testing.assert_array_equal(q4[COORDINATE_PRODUCTS], x)
    np.testing.assert_array_equal(q3[COORDINATE_PRODUCTS], x[:3])


def test_products_reject_bad_shapes_and_a_ridge_on_homogeneous_points():
    q6, q10 = np.ones((6, 2, 20)), np.ones((10, 2, 20))
    with pytest.raises(ValueError, match="shape"):
        fit_epipolar_products(np.ones((9, 2, 20)), np.ones((9, 2, 20)), np.ones((2, 20)))
    with pytest.raises(ValueError, match="shape"):
        fit_epipolar_products(q6, q10, np.ones((2, 20)))
    with pytest.raises(ValueError, match="shape"):
        fit_epipolar_products(q6, q6, np.ones((2, 19)))
    with pytest.raises(ValueError, match="shape"):
        fit_epipolar_products(q6, np.ones((6, 3, 20)), np.ones((2, 20)))
    with pytest.raises(ValueError, match="shape"):
        fit_epipolar_products(q6, np.ones((6, 2, 21)), np.ones((2, 20)))
    with pytest.raises(ValueError, match="ridge must be 0"):
        fit_epipolar_products(q6, q6, np.ones((2, 20)), ridge=1e-3)
    with pytest.raises(ValueError, match="weight must be >= 0"):
        fit_epipolar_products(q6, q6, -np.ones((2, 20)))
    with pytest.raises(ValueError, match="weight must be"):
        fit_epipolar_products(q6, q6, np.full((2, 20), np.nan))


def test_points_given_once_give_each_sets_distances():
    """sampson_squared_planes with image j's points given once (K = 1: all sets' G^T b one matrix
    product) equals the same points given per set, bit for bit (measured: equal), and both are
    sampson_distance_batch squared to 1e-12 relative (measured 4e-16), plain and lifted, on five
    seeded sets of 40 lifted points."""
    rng = np.random.default_rng(11)
    a, b = lift_points(rng.normal(size=(5, 40, 2))), lift_points(rng.normal(size=(1, 40, 2)))
    b5 = np.ascontiguousarray(np.broadcast_to(b, a.shape))
    for m in (3, 4):
        G = rng.normal(size=(5, m, m))
        once = sampson_squared_planes(G, _planes(a), _planes(b), 0.3, 0.7)
        each = sampson_squared_planes(G, _planes(a), _planes(b5), 0.3, 0.7)
        np.testing.assert_array_equal(once, each)
        np.testing.assert_allclose(once, sampson_distance_batch(G, a, b5, 0.3, 0.7) ** 2, rtol=1e-12)
