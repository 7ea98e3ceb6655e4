import numpy as np
import pytest

from detectors.wand import order_wand_triplet


@pytest.mark.parametrize("seed", range(5))
def test_order_recovers_a_b_c_from_any_permutation(seed):
    rng = np.random.default_rng(seed)
    a, d = rng.uniform(100, 500, 2), rng.normal(size=2)
    d /= np.linalg.norm(d)
    pts = np.stack([a, a + 35.0 * d, a + 100.0 * d])  # B at 0.35 of AC
    for perm in [(0, 1, 2), (2, 1, 0), (1, 0, 2), (2, 0, 1)]:
        assert np.allclose(order_wand_triplet(pts[list(perm)], 0.35), pts)
    assert np.allclose(order_wand_triplet(pts, 0.65), pts[::-1])  # B nearer C: A is the far end


def test_order_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        order_wand_triplet(np.zeros((2, 2)), 0.3)
    with pytest.raises(ValueError, match="not 0.5"):
        order_wand_triplet(np.eye(3)[:, :2], 0.5)
