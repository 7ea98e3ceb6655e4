"""Sparse Levenberg-Marquardt for the bundle adjustment, with the Schur complement.

The normal matrix of the weighted Gauss-Newton model has the block form
``[[U, W], [W^T, V]]``: ``U`` over the camera parameters is block diagonal per camera (each
residual involves one camera), ``V`` over the wand poses is block diagonal with one 5 x 5 block
per sample. Eliminating the wand poses leaves the reduced camera system
``S dc = -g_c + W V^-1 g_w`` with ``S = U - W V^-1 W^T`` (dense, n_cam_params square); the wand
steps follow sample by sample, ``dw_s = V_s^-1 (-g_w_s - W_s^T dc)``. Background points
(:mod:`wandcal.calib.points`) are eliminated alike: each residual involves one camera and one
point, so their block of ``V`` is 3 x 3 per point, subtracted from ``S`` beside the samples'. ``W V^-1 W^T`` is
accumulated in chunks of samples as ``A A^T`` with ``A = W L^-T`` (``V_s = L_s L_s^T``), so the
memory stays at one chunk plus the per-observation blocks.

A robust loss enters the gradient with the weight ``rho'(z)`` of each residual (``z = (r /
f_scale)^2``: the gradient is then the robust cost's) and the model's curvature with
``rho' + 2 z rho''`` (the loss's own second derivative, Triggs et al. sec. 4.3) where the
residual is in the loss's near-quadratic zone, the plain IRLS weight ``rho'`` beyond it
(:func:`_weights`); steps are accepted on the robust cost itself. Damping is Marquardt's
(``lambda diag``) with Nielsen's update of ``lambda``.

Why not :func:`scipy.optimize.least_squares`: with a sparse Jacobian its only trust-region
solver is LSMR, which converges slowly on the ill-conditioned camera/wand coupling (on the
six-camera paper rig it has not converged after 200 evaluations); this solver converges in 10-30
iterations with exact steps. ``BundleConfig(solver="scipy")`` keeps that route.

References
----------
.. [1] Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment - a modern synthesis", 2000,
   sec. 4.2 (IRLS for robust costs), sec. 6.1 (Schur complement / reduced camera system).
.. [2] Hartley & Zisserman, algorithm A6.4 (sparse Levenberg-Marquardt).
.. [3] Nielsen, "Damping parameter in Marquardt's method", IMM-REP-1999-05 (the lambda update).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from wandcal.calib.bundle_planar import WAND_COLS, gram_plan, gram_upper
from wandcal.calib.bundle_problem import (N_WAND, BundleProblem, obs_chunks, point_errors, point_jacobian_blocks,
                                  prior_residuals, reprojection_errors, shared_terms, wand_planar)
from wandcal.calib.checks import check_choice
from wandcal.calib.levmar import LAMBDA0, LAMBDA_MAX, damping_shrink

_CHUNK_ENTRIES = 4_000_000  # entries of one dense chunk of A (32 MB)
# Observations of one chunk of :func:`linearize`: its planar arrays (rows x chunk, 48 kB a plane
# at 6 rows) stay in cache; measured on the 24-camera x 5000 ring, 8000 was faster than 20,000.
LINEARIZE_CHUNK = 8000
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


def loss_rho(name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rho(z)``, ``rho'(z)``, ``rho''(z)`` of scipy's loss ``name`` at ``z = (r / f_scale)^2``.

    The cost of a residual ``r`` is ``0.5 f_scale^2 rho((r / f_scale)^2)``, as in
    :func:`scipy.optimize.least_squares`.
    """
    check_choice(name, "loss", LOSSES)
    z = np.asarray(z, dtype=np.float64)
    if name == "linear":
        return z, np.ones_like(z), np.zeros_like(z)
    if name == "soft_l1":  # square roots and divisions: a power is several times slower
        t = 1.0 + z
        st = np.sqrt(t)
        d1 = 1.0 / st
        return 2.0 * (st - 1.0), d1, -0.5 * d1 / t
    if name == "huber":
        big = z > 1.0
        sz = np.sqrt(np.where(big, z, 1.0))
        return (np.where(big, 2.0 * sz - 1.0, z), np.where(big, 1.0 / sz, 1.0),
                np.where(big, -0.5 / sz**3, 0.0))
    if name == "cauchy":
        t = 1.0 + z
        return np.log1p(z), 1.0 / t, -1.0 / t**2
    t = 1.0 + z * z  # "arctan", the last of LOSSES
    return np.arctan(z), 1.0 / t, -2.0 * z / t**2


def loss_value(name: str, z: np.ndarray) -> np.ndarray:
    """``rho(z)`` alone (:func:`loss_rho`'s first value, computed alike), for the costs: half the
    passes of the three values on soft_l1."""
    check_choice(name, "loss", LOSSES)
    z = np.asarray(z, dtype=np.float64)
    if name == "linear":
        return z
    if name == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if name == "huber":
        big = z > 1.0
        return np.where(big, 2.0 * np.sqrt(np.where(big, z, 1.0)) - 1.0, z)
    if name == "cauchy":
        return np.log1p(z)
    return np.arctan(z)


def robust_cost(name: str, r: np.ndarray, f_scale: float) -> float:
    """``0.5 sum f_scale^2 rho((r / f_scale)^2)`` (least_squares' ``cost``)."""
    return float(0.5 * f_scale**2 * _loss_sum(name, np.asarray(r, dtype=np.float64), f_scale))


@dataclass(frozen=True, eq=False)
class NormalEquations:
    """Weighted Gauss-Newton model at ``x``: blocks of ``J^T Omega J``, the gradient, the cost.

    slots : (n_act,) the camera slots (of 14) free in some camera; cols : (n_obs, n_act) their
    columns per observation, ``n_c`` where fixed (a zero row appended to camera vectors).
    U : (n_c, n_c) camera block, prior included. V : (n_s, 5, 5) wand blocks. B : (n_obs, n_act,
    5) per-observation coupling ``Jc^T Omega Jw``. g_c : (n_c,), g_w : (n_s, 5) gradient
    ``J^T Omega r``. starts : (n_s,) first observation of each sample (observations are sorted
    by sample). err : (n_obs, 2m) reprojection errors (m markers per view). prior : prior rows.
    weights : (n_obs, 2m). Vp : (n_p, 3, 3), g_p : (n_p, 3), Bp : (n_point_obs, n_act, 3), pcols :
    (n_point_obs, n_act), pstarts : (n_p,), perr, pweights : (n_point_obs, 2): the same for the
    background points (empty without).
    """

    slots: np.ndarray
    cols: np.ndarray
    U: np.ndarray
    V: np.ndarray
    B: np.ndarray
    g_c: np.ndarray
    g_w: np.ndarray
    starts: np.ndarray
    err: np.ndarray
    prior: np.ndarray
    weights: np.ndarray
    Vp: np.ndarray
    g_p: np.ndarray
    Bp: np.ndarray
    pcols: np.ndarray
    pstarts: np.ndarray
    perr: np.ndarray
    pweights: np.ndarray


_COST_CHUNK = 1 << 16  # residuals per pass of _loss_sum: its temporaries stay in cache


def _loss_sum(loss: str, r: np.ndarray, f_scale: float) -> float:
    """``sum rho((r / f_scale)^2)`` over ``r``, a cache-sized run of residuals at a time."""
    r = np.ravel(r)
    total = 0.0
    for i in range(0, r.size, _COST_CHUNK):
        z = r[i:i + _COST_CHUNK] / f_scale
        z *= z
        total += float(loss_value(loss, z).sum())
    return total


def _cost(err: np.ndarray, prior: np.ndarray, loss: str, f_scale: float, perr: np.ndarray | None = None) -> float:
    rho = _loss_sum(loss, err, f_scale)
    if perr is not None and perr.size:  # the background points' errors, under the same loss
        rho += _loss_sum(loss, perr, f_scale)
    return float(0.5 * f_scale**2 * rho + 0.5 * np.sum(prior**2))


def _starts(owner: np.ndarray) -> np.ndarray:
    """First index of each run of equal values of ``owner`` (sorted observations)."""
    if owner.size == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])


def _sample_starts(problem: BundleProblem) -> np.ndarray:
    return _starts(problem.obs_sample)


HESSIAN_FLOOR = 0.5
"""The curvature weight of a residual is at least this fraction of its IRLS weight ``rho'``
(Huber's, Cauchy's and arctan's second-order weights reach 0 or below)."""
EXACT_ZONE = 1.0
"""The second-order curvature weight where ``z = (r / f_scale)^2`` is at most this (the loss's
near-quadratic zone), ``rho'`` beyond. Measured on the 24-camera x 5000 ring (sigma 0.5 px,
soft_l1): the final polish took 3 linearisations instead of 4, the model choice's fits 3
instead of 4. With the second-order weight everywhere, the first joint solve from the start rig
(residuals of 2 px, z up to 16) crept on in 15-37 steps instead of 5 (steps too long for the
far residuals), and on an 8-camera wide-lens ring the held-out re-fits of the model choice ran
into their 30-step limit, 0.2-0.3 % short of their minima (scores that decide between models)."""


def curvature_weights(loss: str, e: np.ndarray, f_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The gradient and curvature weights :func:`linearize` gives residuals ``e`` (px) under the
    loss (:func:`_weights` at :data:`EXACT_ZONE`)."""
    return _weights(loss, np.asarray(e, dtype=np.float64), f_scale, False, EXACT_ZONE)


def _weights(loss: str, e: np.ndarray, f_scale: float, unit: bool, zone: float) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and curvature weights (both ``e``'s shape) of residuals ``e`` (px): ``rho'(z)``,
    and ``max(rho' + 2 z rho'', HESSIAN_FLOOR rho')`` where ``z <= zone``, ``rho'`` elsewhere
    (``z = (e / f_scale)^2``; both 1 with ``unit`` or the linear loss).

    For a scalar residual the robust cost's Gauss-Newton curvature is ``rho' + 2 z rho''``
    (soft_l1: ``(1 + z)^-1.5``, against IRLS's ``(1 + z)^-0.5``, 20 % less at 0.5 px): the IRLS
    weight alone overstates it, and the steps fall short by that much each iteration (a linear
    convergence); the second-order weight makes the last steps nearly quadratic.
    """
    if unit or loss == "linear":
        w = np.ones_like(e)
        return w, w
    z = (e / f_scale) ** 2
    _, d1, d2 = loss_rho(loss, z)
    return d1, np.where(z <= zone, np.maximum(d1 + 2.0 * z * d2, HESSIAN_FLOOR * d1), d1)


def linearize(problem: BundleProblem, x: np.ndarray, loss: str = "linear", f_scale: float = 1.0,
              unit_weights: bool = False, exact_zone: float = EXACT_ZONE,
              reuse: NormalEquations | None = None) -> NormalEquations:
    """Assemble :class:`NormalEquations` at ``x``, chunk by chunk (bounded memory).

    ``reuse``: an earlier linearisation of ``problem`` whose per-observation arrays (``B``,
    ``err``, ``weights``) are overwritten with the new values (it must not be used afterwards):
    a fresh ``B`` of hundreds of MB (960,000 views) costs tens of thousands of page faults.

    The gradient's weights are the IRLS weights ``rho'((r / f_scale)^2)`` of the loss, the
    blocks' the curvature weights of :func:`_weights` (second order up to ``z = exact_zone``),
    or 1 with ``unit_weights`` (for the covariance).
    """
    n_c = problem.n_cam_params
    n_s = problem.sample_index.size
    n_cams = problem.cam_cols.shape[0]
    slots = np.flatnonzero((problem.cam_cols >= 0).any(axis=0))
    # the Jacobian blocks are computed over the first ``width`` slots only; usually those are
    # exactly the free ones (a prefix: delta, C, then the model's intrinsics)
    width = int(slots[-1]) + 1 if slots.size else 0
    prefix = slots.size == width
    cam_cols = problem.cam_cols[:, slots]
    cols = np.where(cam_cols >= 0, cam_cols, n_c)[problem.obs_cam]
    n_act = slots.size
    starts = _sample_starts(problem)
    n_rows = 2 * problem.markers_per_view
    if reuse is not None and reuse.B.shape == (problem.n_obs, n_act, N_WAND) and reuse.err.shape == (problem.n_obs,
                                                                                                     n_rows):
        err, weights, B = reuse.err, reuse.weights, reuse.B
    else:
        err, weights = np.empty((problem.n_obs, n_rows)), np.empty((problem.n_obs, n_rows))
        B = np.empty((problem.n_obs, n_act, N_WAND))
    V = np.zeros((n_s, N_WAND, N_WAND))
    g_w = np.zeros((n_s, N_WAND))
    Ucam = np.zeros((n_cams, n_act, n_act))
    gcam = np.zeros((n_cams, n_act))
    terms = shared_terms(problem, x)

    def add_cameras(k, Jc, WJc, we):
        """Sum the camera blocks ``Jc^T W Jc`` and gradients ``Jc^T W e`` of rows of cameras ``k``."""
        order = np.argsort(k, kind="stable")
        ks = k[order]
        bounds = np.r_[np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]), ks.size]
        # each camera's rows stacked: one (n_act x rows) @ (rows x n_act) product per camera
        Js = Jc[order].reshape(-1, Jc.shape[2])
        WJs = WJc[order].reshape(-1, Jc.shape[2])
        wes = we[order].ravel()
        r = Jc.shape[1]
        for a, b in zip(bounds[:-1], bounds[1:]):
            cam = ks[a]
            Ucam[cam] += WJs[r * a:r * b].T @ Js[r * a:r * b]
            gcam[cam] += Js[r * a:r * b].T @ wes[r * a:r * b]

    plan = gram_plan(slots, width) if n_c else gram_plan(slots[:0], 0)
    n_w = len(WAND_COLS)
    unit_h = (unit_weights or loss == "linear") and problem.marker_mask is None  # every curvature weight 1
    for lo, hi in obs_chunks(problem, LINEARIZE_CHUNK):
        n = hi - lo
        u, v, J = wand_planar(problem, terms, lo, hi, plan.n_intr)
        E = np.stack([u - problem.uv[lo:hi, :, 0].T, v - problem.uv[lo:hi, :, 1].T])  # (2, m, n)
        if problem.marker_mask is not None:
            E[:, ~problem.marker_mask[lo:hi].T] = 0.0
        w, h = _weights(loss, E, f_scale, unit_weights, exact_zone)
        if problem.marker_mask is not None:  # a masked marker's rows count for nothing
            h = h * problem.marker_mask[lo:hi].T
        e_out, w_out = err[lo:hi].reshape(n, -1, 2), weights[lo:hi].reshape(n, -1, 2)
        for a in range(2):  # a column at a time: faster than assigning the transposed planes
            for j in range(E.shape[1]):
                e_out[:, j, a], w_out[:, j, a] = E[a, j], w[a, j]
        J = J.reshape(J.shape[0], n_rows, n)
        hJ = J if unit_h else J * h.reshape(1, n_rows, n)
        G = gram_upper(hJ, J, plan.pairs)  # (n_pairs, n)
        ge = gram_upper(J, (w * E).reshape(1, n_rows, n), plan.grad_pairs)
        # wand blocks: the chunk holds whole samples, in order
        s_lo, s_hi = problem.obs_sample[lo], problem.obs_sample[hi - 1] + 1
        st = starts[s_lo:s_hi] - lo
        V[s_lo:s_hi] = np.add.reduceat(G[plan.v_index], st, axis=1).T.reshape(-1, n_w, n_w)
        g_w[s_lo:s_hi] = np.add.reduceat(ge[:n_w], st, axis=1).T
        if n_c == 0:
            continue
        # (a ufunc writing the transposed product: assigning a transposed array was slower)
        np.multiply(G[plan.b_index].T, plan.b_sign, out=B[lo:hi].reshape(n, -1))
        k = problem.obs_cam[lo:hi]  # camera blocks and gradients, summed per camera
        tri = np.empty((plan.u_index.size, n_cams))
        for i, (j, sgn) in enumerate(zip(plan.u_index, plan.u_sign)):
            tri[i] = np.bincount(k, weights=G[j], minlength=n_cams) * sgn
        Ucam += tri.T[:, plan.u_full].reshape(n_cams, n_act, n_act)
        for i in range(n_act):
            gcam[:, i] += np.bincount(k, weights=ge[n_w + i], minlength=n_cams) * plan.cam_sign[i]
    if problem.markers_per_view == 1:  # a single point: its direction update moves nothing (zero
        V[:, 3:, 3:] += np.eye(N_WAND - 3)  # Jacobian); a unit prior holds it at 0, each block invertible
    n_p, n_po = problem.point_index.size, problem.n_point_obs
    pstarts = _starts(problem.pobs_point)
    Vp, g_p = np.zeros((n_p, 3, 3)), np.zeros((n_p, 3))
    Bp = np.empty((n_po, n_act, 3))
    pcols = np.where(cam_cols >= 0, cam_cols, n_c)[problem.pobs_cam]
    perr, pw = np.zeros((0, 2)), np.ones((0, 2))
    if n_po:  # background points: every observation at once (a few thousand at most)
        perr, Jpc, Jp = point_jacobian_blocks(problem, x, terms, width=max(width, 6))
        pw, ph = _weights(loss, perr, f_scale, unit_weights, exact_zone)
        JpT = Jp.transpose(0, 2, 1)
        Vp = np.add.reduceat(np.matmul(JpT, Jp * ph[..., None]), pstarts, axis=0)
        g_p = np.add.reduceat(np.matmul(JpT, (pw * perr)[..., None])[..., 0], pstarts, axis=0)
        if n_c:
            if not prefix:
                Jpc = Jpc[:, :, slots]
            WJpc = Jpc * ph[..., None]
            Bp = np.matmul(WJpc.transpose(0, 2, 1), Jp)
            add_cameras(problem.pobs_cam, Jpc, WJpc, pw * perr)
    U = np.zeros((n_c + 1, n_c + 1))
    g_c = np.zeros(n_c + 1)
    for kk in range(n_cams):
        c = np.where(cam_cols[kk] >= 0, cam_cols[kk], n_c)
        U[np.ix_(c, c)] += Ucam[kk]
        g_c[c] += gcam[kk]
    U, g_c = U[:n_c, :n_c], g_c[:n_c]
    prior = prior_residuals(problem, x)
    if problem.n_prior_rows and n_c:
        pc, pw = problem.prior_cols, problem.prior_row_weight  # one row per (camera, slot): no repeats
        U[pc, pc] += pw**2
        g_c[pc] += pw * prior
    return NormalEquations(slots, cols, U, V, B, g_c, g_w, starts, err, prior, weights, Vp, g_p, Bp, pcols, pstarts,
                           perr, pw)


def _eliminate(S: np.ndarray, proj: np.ndarray | None, B: np.ndarray, Linv: np.ndarray, owner: np.ndarray,
               bounds: np.ndarray, cam: np.ndarray, table: np.ndarray, y: np.ndarray | None) -> None:
    """``S -= W V^-1 W^T`` and ``proj += W V^-1 rhs`` (in place) over blocks of size ``b``.

    ``B`` (n_rows, n_act, b): each observation's coupling; ``Linv`` (n_blocks, b, b) the blocks'
    ``L^-1``; ``owner`` (n_rows,) the block of each observation (sorted); ``bounds`` (n_blocks
    + 1,) each block's first observation, then ``n_rows``; ``cam`` (n_rows,) each observation's
    camera; ``table`` (n_cams, n_act) each camera's column of each active slot (``n_c`` where
    fixed); ``y`` (n_blocks, b) ``L^-1 rhs`` or None.

    Each observation's ``B_o L_s^-T`` (n_act x b) goes whole into a dense ``A`` laid out
    (free column) x (block, b), one row per free camera column (a fixed slot's row goes to a
    spare last row, dropped): one block copy per observation, or one copy per camera where every
    camera sees every block of the chunk (the bench rings), no element-wise scatter (numpy
    forms ``A @ A.T`` by BLAS ``syrk``: one triangle). Chunks of blocks keep ``A`` within
    ``_CHUNK_ENTRIES``; one buffer serves every chunk.
    """
    size = Linv.shape[1]
    n_b = Linv.shape[0]
    n_cams, n_act = table.shape
    n_c = S.shape[0]
    chunk = max(1, _CHUNK_ENTRIES // (size * (n_c + 1)))
    buf = np.empty((n_c + 1) * min(chunk, n_b) * size)
    # the chunks' per-observation temporaries in buffers of the largest chunk (fresh arrays of
    # tens of MB a chunk cost page faults)
    most = int(np.max(bounds[np.minimum(np.arange(chunk, n_b + chunk, chunk), n_b)]
                      - bounds[np.arange(0, n_b, chunk)]))
    Lo_buf, Wt_buf = np.empty((most, size, size)), np.empty((most,) + B.shape[1:2] + (size,))
    G = 0.0
    for s0 in range(0, n_b, chunk):
        s1 = min(n_b, s0 + chunk)
        o0, o1 = bounds[s0], bounds[s1]
        Lo = np.take(Linv, owner[o0:o1], axis=0, out=Lo_buf[:o1 - o0])
        Wt = np.matmul(B[o0:o1], Lo.transpose(0, 2, 1), out=Wt_buf[:o1 - o0])  # B_o L_s^-T
        M = buf[:(n_c + 1) * (s1 - s0) * size].reshape(n_c + 1, s1 - s0, size)
        if o1 - o0 == (s1 - s0) * n_cams:  # every camera sees every block: a camera's rows at once
            W4 = Wt.reshape(s1 - s0, n_cams, n_act, size)  # (sorted by block, then camera)
            for k in range(n_cams):  # (a fixed slot's row, n_c, is the spare row)
                M[table[k]] = W4[:, k].transpose(1, 0, 2)
        else:
            M.fill(0.0)
            M[table[cam[o0:o1]], (owner[o0:o1] - s0)[:, None], :] = Wt
        A = M[:n_c].reshape(n_c, (s1 - s0) * size)
        G = G + A @ A.T
        if y is not None:
            proj += A @ y[s0:s1].ravel()
    S -= G


def reduced_system(problem: BundleProblem, ne: NormalEquations, V: np.ndarray, U: np.ndarray,
                   rhs_w: np.ndarray | None = None, Vp: np.ndarray | None = None, rhs_p: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Schur complement ``S = U - W V^-1 W^T`` and, with ``rhs_w`` (n_s, 5), ``W V^-1 rhs_w``.

    ``V`` (n_s, 5, 5) and ``U`` are the (possibly damped) blocks to use; ``Vp`` (n_p, 3, 3) the
    background points' (default ``ne.Vp``) and ``rhs_p`` (n_p, 3) their right-hand side (with
    ``rhs_w``). Also returns the per-sample ``L^-1`` (n_s, 5, 5) with ``V_s = L L^T`` and the
    per-point ``L^-1`` (n_p, 3, 3). Raises ``np.linalg.LinAlgError`` if a block is not positive
    definite.
    """
    n_c = problem.n_cam_params
    Vp = ne.Vp if Vp is None else Vp
    Linv = np.linalg.inv(np.linalg.cholesky(V)) if V.shape[0] else np.zeros((0, 5, 5))
    Lpinv = np.linalg.inv(np.linalg.cholesky(Vp)) if Vp.shape[0] else np.zeros((0, 3, 3))
    S = U.copy()
    proj = np.zeros(n_c) if rhs_w is not None else None
    if n_c == 0 or (V.shape[0] == 0 and Vp.shape[0] == 0):
        return S, proj, Linv, Lpinv
    table = np.where(problem.cam_cols[:, ne.slots] >= 0, problem.cam_cols[:, ne.slots], n_c)
    if V.shape[0]:
        y = np.matmul(Linv, rhs_w[..., None])[..., 0] if rhs_w is not None else None
        _eliminate(S, proj, ne.B, Linv, problem.obs_sample, np.r_[ne.starts, problem.n_obs], problem.obs_cam, table,
                   y)
    if Vp.shape[0]:
        yp = np.matmul(Lpinv, rhs_p[..., None])[..., 0] if rhs_w is not None else None
        _eliminate(S, proj, ne.Bp, Lpinv, problem.pobs_point, np.r_[ne.pstarts, problem.n_point_obs],
                   problem.pobs_cam, table, yp)
    return 0.5 * (S + S.T), proj, Linv, Lpinv


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of :func:`levenberg_marquardt`, in the manner of scipy's ``OptimizeResult``.

    x : solution. cost : robust cost there. costs : cost after every iteration (the first is the
    initial cost). n_iterations : linearisations. nfev : cost evaluations.
    status : 1 relative cost decrease below ``ftol`` (wand-only: every sample converged),
    2 step below ``xtol``, 3 no decrease possible (rounding floor), 0 ``max_iterations``
    reached. success : status > 0. errors, point_errors : the reprojection errors at ``x``
    (:func:`reprojection_errors`, :func:`point_errors`), as the solver last evaluated them, or
    None where it did not keep them.
    """

    x: np.ndarray
    cost: float
    costs: tuple
    n_iterations: int
    nfev: int
    status: int
    message: str
    errors: np.ndarray | None = None
    point_errors: np.ndarray | None = None

    @property
    def success(self) -> bool:
        return self.status > 0


def _sample_costs(err: np.ndarray, starts: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    rho = loss_value(loss, (err / f_scale) ** 2)
    return np.add.reduceat(0.5 * f_scale**2 * rho.sum(axis=1), starts)


def samples_subproblem(problem: BundleProblem, idx: np.ndarray) -> BundleProblem:
    """``problem`` (cameras fixed, no background points, no prior rows) restricted to its samples
    ``idx`` (positions in ``sample_index``, increasing), observations and all; its ``x`` is the
    samples' five columns each, in that order."""
    take = np.zeros(problem.sample_index.size, dtype=bool)
    take[idx] = True
    rows = take[problem.obs_sample]
    return replace(problem, sample_index=problem.sample_index[idx], e1=problem.e1[idx], e2=problem.e2[idx],
                   obs_cam=problem.obs_cam[rows], obs_sample=(np.cumsum(take) - 1)[problem.obs_sample[rows]],
                   uv=problem.uv[rows], n_params=problem.wand_col0 + N_WAND * idx.size,
                   marker_mask=None if problem.marker_mask is None else problem.marker_mask[rows])


def _lm_wand_only(problem: BundleProblem, x0: np.ndarray, loss: str, f_scale: float, ftol: float, xtol: float,
                  max_iterations: int) -> SolveResult:
    """Levenberg-Marquardt with the cameras fixed: every sample is its own 5-parameter problem,
    with its own damping and its own acceptance (one shared damping would let the worst sample
    hold back all the others). Each iteration linearises and evaluates only the samples still
    active (:func:`samples_subproblem`): each sample's arithmetic is what it would be among all
    of them, and converged samples (most of them after two or three steps) cost nothing more."""
    x = np.array(x0, dtype=np.float64)
    n_s = problem.sample_index.size
    lam, nu = np.full(n_s, LAMBDA0), np.full(n_s, 2.0)
    active = np.ones(n_s, dtype=bool)
    ne = linearize(problem, x, loss, f_scale)
    per = _sample_costs(ne.err, ne.starts, loss, f_scale)
    costs = [float(per.sum())]
    nfev, n_iter = 1, 1
    eye = np.eye(N_WAND)
    c0 = problem.wand_col0
    wx = x[c0:].reshape(-1, N_WAND)  # a view: updates x
    subsets = problem.n_point_obs == 0 and problem.point_index.size == 0 and problem.n_prior_rows == 0
    idx, sub = np.arange(n_s), problem  # ne is the linearisation of sub, the samples idx, at x
    while active.any() and n_iter <= max_iterations:
        dV = np.maximum(np.diagonal(ne.V, axis1=1, axis2=2), 1e-12)
        lam_i = lam[idx]
        dw = np.linalg.solve(ne.V + lam_i[:, None, None] * dV[:, :, None] * eye, -ne.g_w[..., None])[..., 0]
        act = active[idx]
        dw[~act] = 0.0
        pred = -np.sum(ne.g_w * dw, axis=1) - 0.5 * np.einsum("sa,sab,sb->s", dw, ne.V, dw)
        xs = np.concatenate([x[:c0], wx[idx].ravel()])
        xs[c0:] += dw.ravel()
        err_new = reprojection_errors(sub, xs).reshape(-1, 2 * sub.markers_per_view)
        per_new = _sample_costs(err_new, ne.starts, loss, f_scale)
        nfev += 1
        per_i = per[idx]
        ok = act & np.isfinite(per_new) & (per_new < per_i) & (pred > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = np.where(ok, (per_i - per_new) / pred, 0.0)
        step = np.linalg.norm(dw, axis=1)
        done = ok & (((per_i - per_new) <= ftol * per_new)
                     | (step <= xtol * (xtol + np.linalg.norm(wx[idx], axis=1))))
        wx[idx[ok]] = xs[c0:].reshape(-1, N_WAND)[ok]
        per[idx] = np.where(ok, per_new, per_i)
        lam[idx] = np.where(ok, lam_i * damping_shrink(gain),
                            lam_i * np.where(act, nu[idx], 1.0))
        nu[idx] = np.where(ok, 2.0, np.where(act, 2.0 * nu[idx], nu[idx]))
        active[idx] &= ~done & (lam[idx] <= LAMBDA_MAX)
        if active.any():
            if subsets:
                idx = np.flatnonzero(active)
                sub = samples_subproblem(problem, idx)
                ne = linearize(sub, np.concatenate([x[:c0], wx[idx].ravel()]), loss, f_scale)
            else:
                ne = linearize(problem, x, loss, f_scale)
        costs.append(float(per.sum()))
        n_iter += 1
    status = 0 if active.any() else 1
    message = "maximum number of iterations reached" if status == 0 else "every sample converged"
    return SolveResult(x, float(per.sum()), tuple(costs), n_iter, nfev, status, message)


def levenberg_marquardt(problem: BundleProblem, x0: np.ndarray, loss: str = "linear", f_scale: float = 1.0,
                        ftol: float = 1e-10, xtol: float = 1e-10, max_iterations: int = 100) -> SolveResult:
    """Minimise the robust reprojection cost of ``problem`` from ``x0``.

    The cost is ``0.5 f_scale^2 sum rho((r / f_scale)^2)`` over the reprojection residuals (wand
    markers and background points) plus ``0.5 sum p^2`` over the prior rows (the prior is
    Gaussian, not robust). With no camera
    parameter free, every sample is solved on its own (``_lm_wand_only``).
    """
    n_c = problem.n_cam_params
    if n_c == 0:
        return _lm_wand_only(problem, x0, loss, f_scale, ftol, xtol, max_iterations)
    x = np.array(x0, dtype=np.float64)
    lam, nu = LAMBDA0, 2.0
    ne = linearize(problem, x, loss, f_scale)
    cost = _cost(ne.err, ne.prior, loss, f_scale, ne.perr)
    costs = [cost]
    err_x, perr_x = ne.err.reshape(problem.n_obs, problem.markers_per_view, 2), ne.perr
    nfev, n_iter, status = 1, 1, 0
    message = "maximum number of iterations reached"
    fresh = True
    eye = np.eye(N_WAND)
    while n_iter <= max_iterations:
        if fresh:
            dU = np.maximum(np.diag(ne.U), 1e-12 * max(1.0, np.abs(np.diag(ne.U)).max(initial=0.0)))
            dV = np.maximum(np.diagonal(ne.V, axis1=1, axis2=2), 1e-12)
            dVp = np.maximum(np.diagonal(ne.Vp, axis1=1, axis2=2), 1e-12)
            fresh = False
        try:
            S, proj, Linv, Lpinv = reduced_system(problem, ne, ne.V + lam * dV[:, :, None] * eye,
                                                  ne.U + np.diag(lam * dU), rhs_w=ne.g_w,
                                                  Vp=ne.Vp + lam * dVp[:, :, None] * np.eye(3), rhs_p=ne.g_p)
            dc = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), ne.g_c - proj)
        except np.linalg.LinAlgError:
            lam, nu = lam * nu, nu * 2.0
            if lam > LAMBDA_MAX:
                status, message = 3, "normal equations not positive definite"
                break
            continue
        dco = np.r_[dc, 0.0][ne.cols]  # (n_obs, n_act)
        wt_dc = np.add.reduceat(np.matmul(ne.B.transpose(0, 2, 1), dco[..., None])[..., 0], ne.starts, axis=0)
        # dw = V*^-1 (-g_w - W^T dc), with V*^-1 = L^-T L^-1
        dw = np.matmul(Linv.transpose(0, 2, 1), np.matmul(Linv, (-ne.g_w - wt_dc)[..., None]))[..., 0]
        # predicted decrease of the reweighted quadratic model: -(g.d + d^T H d / 2)
        quad = dc @ ne.U @ dc + 2.0 * np.sum(wt_dc * dw) + np.einsum("sa,sab,sb->", dw, ne.V, dw)
        pred = -(ne.g_c @ dc + np.sum(ne.g_w * dw)) - 0.5 * quad
        dp = np.zeros((0, 3))
        if problem.n_point_obs:  # the background points' steps, as the samples'
            pt_dc = np.add.reduceat(np.matmul(ne.Bp.transpose(0, 2, 1), np.r_[dc, 0.0][ne.pcols][..., None])[..., 0],
                                    ne.pstarts, axis=0)
            dp = np.matmul(Lpinv.transpose(0, 2, 1), np.matmul(Lpinv, (-ne.g_p - pt_dc)[..., None]))[..., 0]
            pred -= np.sum(ne.g_p * dp) + 0.5 * (2.0 * np.sum(pt_dc * dp) + np.einsum("sa,sab,sb->", dp, ne.Vp, dp))
        dx = np.concatenate([dc, dw.ravel(), dp.ravel()])
        x_new = x + dx
        err_new, perr_new = reprojection_errors(problem, x_new), point_errors(problem, x_new)
        cost_new = _cost(err_new, prior_residuals(problem, x_new), loss, f_scale, perr_new)
        nfev += 1
        gain = (cost - cost_new) / pred if pred > 0 else -1.0
        if np.isfinite(cost_new) and cost_new < cost and gain > 0:
            decrease = cost - cost_new
            x, cost, err_x, perr_x = x_new, cost_new, err_new, perr_new
            costs.append(cost)
            n_iter += 1
            lam *= float(damping_shrink(gain))
            nu = 2.0
            if decrease <= ftol * cost_new or cost_new == 0.0:
                status, message = 1, "relative cost decrease below ftol"
                break
            if np.linalg.norm(dx) <= xtol * (xtol + np.linalg.norm(x)):
                status, message = 2, "step below xtol"
                break
            ne = linearize(problem, x, loss, f_scale, reuse=ne)  # into the old blocks' memory
            fresh = True
        else:
            lam, nu = lam * nu, nu * 2.0
            if lam > LAMBDA_MAX:
                status, message = 3, "no further decrease possible"
                break
    return SolveResult(x, cost, tuple(costs), n_iter, nfev, status, message, err_x, perr_x)
