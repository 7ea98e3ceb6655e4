"""calib.bundle_planar's shortcuts against the general formulas: a zero distortion held fixed is the
identity map, and the projection's structural zeros give the same Jacobian as the full sums."""

import numpy as np

from wandcal.calib.bundle_lens import distortion
from wandcal.calib.bundle_problem import build_problem, jacobian_blocks, pack
from wandcal.renders.scenes import ring_aimed

from .conftest import true_state_problem


def test_zero_distortion_is_the_identity_exactly():
    """With all five pinhole terms zero and none differentiated, distortion returns the point
    itself and D = (1, None, 1): the polynomial path (forced by differentiating the terms) gives
    the same values bit for bit (0 for the cross term)."""
    rng = np.random.default_rng(0)
    xn, yn = rng.normal(0.0, 0.5, (3, 50)), rng.normal(0.0, 0.5, (3, 50))
    dist = np.zeros((5, 50))
    fish = np.zeros(50, dtype=bool)
    xd, yd, D, dd = distortion(xn, yn, dist, fish, True, 0)
    xp, yp, Dp, _ = distortion(xn, yn, dist, fish, True, 2)
    assert D[1] is None and dd == []
    assert np.array_equal(xd, xp) and np.array_equal(yd, yp)
    assert np.array_equal(np.broadcast_to(D[0], xn.shape), Dp[0]) and np.array_equal(Dp[1], np.zeros_like(xn))
    assert np.array_equal(np.broadcast_to(D[2], xn.shape), Dp[2])


def test_structural_zeros_give_the_full_jacobian():
    """On a rig without distortion, model "f" (the zero-distortion shortcut) and model "full" (the
    polynomial path, its distortion columns differentiated) give the same errors and the same
    Jacobian columns over the wand and the first seven camera slots, exactly; with 7 mm spheres
    too. The state is perturbed off the truth (rotation updates nonzero)."""
    sess, p0 = true_state_problem(ring_aimed(4, 1500.0, 750.0))
    for radius in (0.0, 3.5):
        ps = [build_problem(p0.state, model, 1, sess.obs.seen(), sess.obs.uv, sess.scene.wand,
                            marker_radius_mm=radius) for model in ("f", "full")]
        xs = [pack(p) for p in ps]
        for p, x in zip(ps, xs):  # the same perturbation of every camera's pose and every sample
            cols = p.cam_cols[:, :6]
            x[cols[cols >= 0]] += np.random.default_rng(1).normal(0.0, 1e-3, int((cols >= 0).sum()))
            x[p.wand_col0:] += np.random.default_rng(2).normal(0.0, 1e-3, x.size - p.wand_col0)
        (e0, c0, w0), (e1, c1, w1) = (jacobian_blocks(p, x) for p, x in zip(ps, xs))
        assert np.array_equal(e0, e1) and np.array_equal(w0, w1)
        assert np.array_equal(c0[..., :7], c1[..., :7])
        assert np.any(c1[..., 9:] != 0.0)  # the full model's distortion columns are there
