"""The sparse Levenberg-Marquardt's pieces against dense oracles: the curvature weights against
the robust cost's second derivative, the reduced camera system against the dense Schur
complement of ``J^T W J``."""

from dataclasses import replace

import numpy as np
import pytest

from wandcal.calib.bundle_problem import N_WAND, build_problem, jacobian, pack, residuals
from wandcal.calib.bundle_solver import (HESSIAN_FLOOR, LOSSES, _weights, curvature_weights, linearize, loss_rho,
                                         loss_value, reduced_system)
from wandcal.renders.scenes import ring_aimed

from .conftest import true_state_problem


@pytest.mark.parametrize("loss", LOSSES)
def test_curvature_weights_are_the_robust_costs_second_derivative(loss):
    """Per scalar residual ``r`` the cost is ``0.5 f^2 rho((r / f)^2)``: its first derivative over
    ``r`` is ``rho' r`` (the gradient weight) and its second ``rho' + 2 z rho''`` (the curvature
    weight inside the zone, where that is above the floor). Central differences (step 1e-4 px)
    agree to 1e-6 (measured 2e-9: their truncation error); outside the zone the weight is
    ``rho'``, and never below ``HESSIAN_FLOOR rho'``."""
    f = 1.3
    r = np.linspace(-4.0, 4.0, 41)

    def cost(v):
        return 0.5 * f**2 * loss_rho(loss, (v / f) ** 2)[0]

    h = 1e-4
    first = (cost(r + h) - cost(r - h)) / (2 * h)
    second = (cost(r + h) - 2 * cost(r) + cost(r - h)) / h**2
    w, c = _weights(loss, r, f, False, np.inf)
    assert np.allclose(w * r, first, atol=1e-6, rtol=1e-6)
    above = second > HESSIAN_FLOOR * w + 1e-3  # off the floor (and off Huber's kink at |r| = f)
    assert np.allclose(c[above], second[above], atol=1e-6, rtol=1e-6)
    assert np.all(c >= HESSIAN_FLOOR * w - 1e-15)
    z = (r / f) ** 2
    w1, c1 = _weights(loss, r, f, False, 1.0)
    assert np.array_equal(w1, w) and np.array_equal(c1[z > 1.0], w[z > 1.0]) and np.array_equal(c1[z <= 1], c[z <= 1])
    assert all(np.all(a == 1.0) for a in _weights(loss, r, f, True, 1.0))


def _sparse_ring_problem(model: str, seed: int, drop: float = 0.25):
    """Four distorted cameras, 20 samples, a fraction ``drop`` of the views dropped (each sample
    keeps two or more), the state perturbed: cameras that do not share every sample."""
    sess, p0 = true_state_problem(ring_aimed(4, 1500.0, 750.0, pp_offset_px=[10.0, -5.0],
                                             dist=[0.1, -0.05, 0.001, -0.002, 0.01]))
    rng = np.random.default_rng(seed)
    keep = sess.obs.seen() & (rng.random(sess.obs.seen().shape) >= drop)
    keep[:, keep.sum(axis=0) < 2] = sess.obs.seen()[:, keep.sum(axis=0) < 2]
    p = build_problem(p0.state, model, 1, keep, sess.obs.uv, sess.scene.wand,
                      image_centers=np.tile([511.5, 383.5], (4, 1)), prior_weight=0.01)
    return p, pack(p) + rng.normal(0.0, 1e-3, p.n_params)


@pytest.mark.parametrize("model, drop", [("f", 0.25), ("full", 0.25), ("f", 0.0), ("full", 0.0)])
def test_reduced_system_is_the_dense_schur_complement(model, drop):
    """With unit weights the reduced camera system is ``H_cc - H_cw H_ww^-1 H_wc`` of the dense
    ``H = J^T J`` (prior rows included in ``U``), and its right-hand side ``W V^-1 g_w`` is
    ``H_cw H_ww^-1 g_w``: equal to 1e-9 of the largest entry (measured 1e-14, rounding), on a rig
    whose cameras do not all see every sample (the reference camera's pose fixed), and on one
    where they do (the elimination's per-camera copies)."""
    p, x = _sparse_ring_problem(model, 3, drop)
    assert (p.n_obs == 4 * p.sample_index.size) == (drop == 0.0)
    ne = linearize(p, x, unit_weights=True)
    S, proj, _, _ = reduced_system(p, ne, ne.V, ne.U, rhs_w=ne.g_w, Vp=ne.Vp, rhs_p=ne.g_p)
    J = jacobian(p, x).toarray()
    H = J.T @ J
    n_c = p.n_cam_params
    Hcc, Hcw, Hww = H[:n_c, :n_c], H[:n_c, n_c:], H[n_c:, n_c:]
    dense = Hcc - Hcw @ np.linalg.solve(Hww, Hcw.T)
    assert np.abs(S - dense).max() < 1e-9 * np.abs(dense).max()
    dense_proj = Hcw @ np.linalg.solve(Hww, ne.g_w.ravel())
    assert np.abs(proj - dense_proj).max() < 1e-9 * np.abs(dense_proj).max()


def test_loss_value_is_loss_rhos_first_value_exactly():
    z = np.concatenate([[0.0, 1.0], np.random.default_rng(0).exponential(3.0, 1000)])
    for name in LOSSES:
        np.testing.assert_array_equal(loss_value(name, z), loss_rho(name, z)[0], err_msg=name)


@pytest.mark.parametrize("model", ["f", "f+pp+k2", "full"])
def test_robust_masked_linearisation_is_the_dense_normal_equations(model):
    """linearize's blocks (its per-view products of the planar Jacobian's columns, the camera
    centre's column signed) against the dense ``J^T W J`` and ``J^T w e`` of the CSR Jacobian
    and residuals, soft_l1 weights (scale 0.3 px, so some residuals are past the loss's zone),
    two markers masked, spheres of 7 mm: the wand blocks ``V``, the couplings ``B`` (each view's,
    scattered to its columns), the camera block ``U`` and the gradient to 1e-9 of the largest
    entry (measured 1e-15, rounding); the errors and weights themselves exactly."""
    p, x = _sparse_ring_problem(model, 5)
    mask = np.ones((p.n_obs, p.markers_per_view), dtype=bool)
    mask[[2, 7], [1, 2]] = False
    p = replace(p, marker_mask=mask, marker_radius_mm=3.5)
    ne = linearize(p, x, "soft_l1", 0.3)
    r = residuals(p, x)
    n_w = 2 * p.markers_per_view * p.n_obs
    w, h = curvature_weights("soft_l1", r[:n_w], 0.3)  # the weights linearize gives (its zone)
    np.testing.assert_array_equal(ne.err.ravel(), r[:n_w])
    np.testing.assert_array_equal(ne.weights.ravel(), w)
    hw = np.concatenate([h * np.repeat(mask.ravel(), 2), np.ones(r.size - n_w)])  # prior rows unweighted
    gw = np.concatenate([w, np.ones(r.size - n_w)])
    J = jacobian(p, x).toarray()
    H, g = J.T @ (hw[:, None] * J), J.T @ (gw * r)
    n_c = p.n_cam_params

    def close(a, b):
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), np.abs(a - b).max() / np.abs(b).max()

    close(ne.U, H[:n_c, :n_c])
    close(ne.g_c, g[:n_c])
    Vd = np.stack([H[n_c + N_WAND * s:n_c + N_WAND * (s + 1), n_c + N_WAND * s:n_c + N_WAND * (s + 1)]
                   for s in range(p.sample_index.size)])
    close(ne.V, Vd)
    close(ne.g_w.ravel(), g[n_c:])
    W = np.zeros((n_c + 1, H.shape[0] - n_c))
    for o in range(p.n_obs):
        s = p.obs_sample[o]
        W[ne.cols[o], N_WAND * s:N_WAND * (s + 1)] += ne.B[o]
    close(W[:n_c], H[:n_c, n_c:])
