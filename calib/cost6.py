"""The paper's cost (6) of one camera pair (Fu, Quan, Cai, sec. 3.1; METHOD.md step 6): its
residuals over the wand samples both cameras see, triangulated by the two-view DLT, and their
Jacobian, exact through the triangulation (:func:`cost6_jacobian`).

:func:`wandcal.calib.pairwise.refine_cost6` minimises it. Everything here works on (4, N) and (3,
N) arrays, the points last: at a pair's few hundred points each array operation costs about as
much as its set-up, so the evaluation is written in as few of them as it can be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Wand
from wandcal.calib.rotations import cross_matrix, exp_and_left_jacobian
from wandcal.calib.triangulation import _conditioning, homogeneous_points

__all__ = ["cost6_jacobian", "cost6_residuals"]


def cost6_residuals(x: np.ndarray, c_i: np.ndarray, c_j: np.ndarray, wand: Wand,
                    rho1: float, rho2: float) -> np.ndarray:
    """Residual vector of the paper's cost (6); ``sum(r**2)`` is the cost.

    Parameters
    ----------
    x : (8,)
        ``(f_i, f_j, rvec (3), t (3))`` with ``X_j = R(rvec) X_i + t`` in mm.
    c_i, c_j : (n, m, 2)
        Principal-point-centred pixel coordinates of the wand's markers in each camera: A, B, C
        (m = 3) or, for a 2-marker wand, A and C (m = 2).

    Notes
    -----
    Per sample: ``g1 = |AB| - L1``, ``g2 = |BC| - L2``, ``g3 = |AC| - L`` (weight rho1) and the
    collinearity ``g4 = |AC| - |AB| - |BC|`` (weight rho2); per point the algebraic epipolar
    residual ``g5 = x_j^T K_j^-T [t]x R K_i^-1 x_i`` (weight rho2). METHOD.md step 6. A 2-marker
    wand has ``g3`` and ``g5`` only (module docstring).
    """
    return _cost6(x, c_i, c_j, wand, rho1, rho2)[0]


@dataclass(frozen=True, eq=False)
class _PairDLT:
    """Cost (6)'s parameters ``x`` and its points, triangulated by the homogeneous DLT
    (:func:`wandcal.calib.triangulation.triangulate_dlt`'s, two views) in the pair's conditioned
    frame, points last, with what :func:`cost6_jacobian` differentiates.

    ``f_i, f_j, R, t``: of ``x`` (``X_j = R X_i + t``), ``Jl`` the left Jacobian of ``R``; ``n,
    m``: samples and markers a sample; ``y`` (4, N): the rows' coordinates (view i: u, v; view j:
    u, v), ``y = c / f``, 0 where not finite; ``seen`` (N,): where all four are finite; ``s,
    mid``: the conditioning ``X = s X' + mid`` (triangulate_dlt's: the centres 0 and ``-R^T t``,
    so ``s = |t| / 2``, ``mid = -R^T t / 2``), ``P3, Pr`` (4, 4): each row's third and own row of
    the conditioned cameras ``[s I | mid]`` and ``[s R | t / 2]``; ``a`` (4, 4, N): the unit rows
    ``y_k P3_k - Pr_k``, ``inv`` (4, N) their inverse lengths before normalising; ``M`` (4, 4, N)
    the sums of their outer products (identity where not seen), ``v`` (4, N) the unit
    homogeneous conditioned points (the smallest eigenvectors of ``M``); ``points`` (N, 3) in
    camera i's frame, NaN where a view is missing or the rays are parallel (a view of the (3, N)
    ``points.T``).
    """

    f_i: float
    f_j: float
    R: np.ndarray
    Jl: np.ndarray
    t: np.ndarray
    n: int
    m: int
    y: np.ndarray
    seen: np.ndarray
    s: float
    mid: np.ndarray
    P3: np.ndarray
    Pr: np.ndarray
    a: np.ndarray
    inv: np.ndarray
    M: np.ndarray
    v: np.ndarray
    points: np.ndarray


def _pair_pixels(c_i, c_j) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(c, seen, all_seen)`` of a pair's centred pixels (n, m, 2) each: ``c`` (4, N) the rows'
    pixels (view i: u, v; view j: u, v), 0 where not all four are finite; ``seen`` (N,) where
    they are. What :func:`_pair_dlt` needs of them at every ``x``."""
    c = np.concatenate([c_i.reshape(-1, 2).T, c_j.reshape(-1, 2).T])
    seen = np.all(np.isfinite(c), axis=0)
    all_seen = bool(seen.all())
    return (c if all_seen else np.where(seen, c, 0.0)), seen, all_seen


def _pair_dlt(x, c_i, c_j, pixels: tuple | None = None) -> _PairDLT:
    """:class:`_PairDLT` of the pair's parameters ``x`` (f_i, f_j, rvec, t) and its centred
    pixels (n, m, 2); ``pixels``: their :func:`_pair_pixels`, if at hand."""
    f_i, f_j = float(x[0]), float(x[1])
    n, m = c_i.shape[:2]
    c, seen, all_seen = _pair_pixels(c_i, c_j) if pixels is None else pixels
    R, Jl = exp_and_left_jacobian(np.asarray(x[2:5], dtype=np.float64))
    t = np.array(x[5:8], dtype=np.float64)
    y = c / np.array([[f_i], [f_i], [f_j], [f_j]])
    H = _conditioning(np.stack([np.eye(3, 4), np.hstack([R, t[:, None]])]))  # triangulate_dlt's
    s, mid = float(H[0, 0]), H[:3, 3]  # |t| / 2 and -R^T t / 2: the centres 0 and -R^T t
    P3 = np.zeros((4, 4))  # each row's third row of its conditioned camera, [s I | mid] or [s R | t / 2]
    P3[:2, 2], P3[:2, 3] = s, mid[2]
    P3[2:, :3], P3[2:, 3] = s * R[2], 0.5 * t[2]
    Pr = np.zeros((4, 4))  # each row's own row
    Pr[0, 0], Pr[1, 1], Pr[:2, 3] = s, s, mid[:2]
    Pr[2:, :3], Pr[2:, 3] = s * R[:2], 0.5 * t[:2]
    a = y[:, None, :] * P3[:, :, None] - Pr[:, :, None]  # (4 rows, 4, N)
    inv = 1.0 / np.maximum(np.sqrt(np.einsum("rcn,rcn->rn", a, a)), 1e-300)
    a *= inv[:, None, :]
    if not all_seen:
        a *= seen
    M = np.einsum("rcn,rdn->cdn", a, a)
    v, X = homogeneous_points(M, seen, H)
    return _PairDLT(f_i, f_j, R, Jl, t, n, m, y, seen, s, mid, P3, Pr, a, inv, M, v, X.T)


def _cost6(x, c_i, c_j, wand: Wand, rho1: float, rho2: float,
           pixels: tuple | None = None) -> tuple[np.ndarray, _PairDLT]:
    """:func:`cost6_residuals` and the :class:`_PairDLT` they were measured on (``pixels``:
    :func:`_pair_pixels` of ``c_i, c_j``, if at hand)."""
    g = _pair_dlt(x, c_i, c_j, pixels)
    n, m = g.n, g.m
    X = g.points.T.reshape(3, n, m)
    s1, s2 = math.sqrt(rho1), math.sqrt(rho2)
    out = np.empty((4 * n if m == 3 else n) + n * m)
    if m == 2:
        d = X[:, :, 1] - X[:, :, 0]
        out[:n] = s1 * (np.sqrt(np.einsum("cn,cn->n", d, d)) - wand.ac_mm)
    else:
        d = X[:, :, [1, 2, 2]] - X[:, :, [0, 1, 0]]  # AB, BC, AC (3, n, 3)
        lengths = np.sqrt(np.einsum("cnk,cnk->kn", d, d))  # |AB|, |BC|, |AC| (3, n)
        out[:3 * n] = (s1 * (lengths - np.array([[wand.ab_mm], [wand.bc_mm], [wand.ac_mm]]))).ravel()
        out[3 * n:4 * n] = s2 * (lengths[2] - lengths[0] - lengths[1])
    out[-n * m:] = s2 * _epipolar(g)
    return out, g


def _epipolar(g: _PairDLT) -> np.ndarray:
    """(N,) the algebraic epipolar residuals ``g5 = h_j^T [t]x R h_i`` (h = (y, 1)); NaN where a
    view is missing."""
    E = cross_matrix(g.t) @ g.R
    Ehi = E[:, :2] @ g.y[:2] + E[:, 2:]
    g5 = g.y[2] * Ehi[0] + g.y[3] * Ehi[1] + Ehi[2]
    if not g.seen.all():
        g5[~g.seen] = np.nan
    return g5


def cost6_jacobian(x: np.ndarray, c_i: np.ndarray, c_j: np.ndarray, wand: Wand,
                   rho1: float, rho2: float, *, dlt: _PairDLT | None = None) -> np.ndarray:
    """Jacobian (rows of :func:`cost6_residuals`, 8 columns of ``x``) of cost (6)'s residuals.

    ``dlt``: the triangulation at ``x`` (:class:`_PairDLT`, the second value of ``_cost6``), if
    at hand (else computed).

    Notes
    -----
    The exact derivative of the residuals as computed, the DLT triangulation included
    (:func:`_pair_dlt`, :func:`wandcal.calib.triangulation.triangulate_dlt`'s to rounding): in its
    conditioned frame (centres 0 and ``-R^T t``, so ``X = s X' + mid`` with ``s = |t| / 2``, ``mid =
    -R^T t / 2``) the cameras are ``[s I | mid]`` and ``[s R | t / 2]``; each point's four rows ``a
    = u P_3 - P_1`` are normalised, ``M`` is the sum of their outer products and ``X' = v_123 /
    v_4`` of its smallest eigenvector ``v`` (eigenvalue ``lambda``). Rows 0-2 of ``(M - lambda I) v
    = 0`` read ``(C - lambda I) X' = -m`` (``C`` the top-left 3 x 3 block, ``m`` the rest of the
    fourth column), so ``dX' = -(C - lambda I)^-1 ((dM) v - (v . (dM) v) v)_123 / v_4`` (``d lambda
    = v . (dM) v``, first-order perturbation; ``det(C - lambda I)`` is ``v_4^2`` times the product
    of the other eigenvalues' gaps, so this loses a factor ``v_4^2``, ~0.01-0.25 in the conditioned
    frame, of the precision the 4 x 4 pseudo-inverse ``(M - lambda I)^+`` would keep: measured 9e-13
    relative against it). Rotations: ``dR = [J_l(rvec) d rvec]x R``. The points are the last axis
    throughout and the rows' derivatives are only ever needed along a vector, so they are contracted
    with it before they are formed (``along``): no array has more than 64 entries per point. Checked
    against central differences of :func:`cost6_residuals` (tests/calib/test_pairwise_jacobian.py).
    """
    g = _pair_dlt(x, c_i, c_j) if dlt is None else dlt
    f_i, f_j, R, t, n, m, y, s = g.f_i, g.f_j, g.R, g.t, g.n, g.m, g.y, g.s
    a, inv, v, P3 = g.a, g.inv, g.v, g.P3
    N = y.shape[1]
    Jl = g.Jl
    omega, dt = np.zeros((8, 3)), np.zeros((8, 3))  # per column q of x: dR = [omega_q]x R, dt_q
    omega[2:5], dt[5:8] = Jl.T, np.eye(3)
    ds = dt @ t / (4.0 * s)
    tx = cross_matrix(t)
    dmid = 0.5 * (omega @ tx - dt) @ R  # R^T (omega x t - dt) / 2 (omega x t = omega @ [t]x by rows)
    dRs = np.zeros((8, 3, 3))  # [omega_q]x R = sum_l omega_ql [e_l]x R, nonzero for rvec's columns only
    zero = np.zeros(3)
    eR = np.array([[zero, -R[2], R[1]], [R[2], zero, -R[0]], [-R[1], R[0], zero]])  # [e_l]x R (l, 3, 3)
    dRs[2:5] = np.einsum("lq,lik->qik", Jl, eR)
    # the rows' derivatives: dP3 (8, 4, 4) and dPr (8, 4, 4) of P3 and Pr, row by row, in one array
    dP = np.zeros((16, 4, 4))
    dP3, dPr = dP[:8], dP[8:]
    dP3[:, :2, 2], dP3[:, :2, 3] = ds[:, None], dmid[:, 2:3]
    dP3[:, 2:, :3] = (ds[:, None] * R[2] + s * dRs[:, 2])[:, None, :]
    dP3[:, 2:, 3] = 0.5 * dt[:, 2:3]
    dPr[:, 0, 0], dPr[:, 1, 1] = ds, ds
    dPr[:, :2, 3] = dmid[:, :2]
    dPr[:, 2:, :3] = ds[:, None, None] * R[:2] + s * dRs[:, :2]
    dPr[:, 2:, 3] = 0.5 * dt[:, :2]
    dy_i, dy_j = -y[:2] / f_i, -y[2:] / f_j  # d y / d f_i of view i's rows, d y / d f_j of view j's
    dP_k = np.ascontiguousarray(dP.transpose(1, 0, 2))  # (4, 16, 4): row k's derivatives, one matrix a row

    def along(u):  # (8, 4, N): da_k . u_k for per-row vectors u (4, 4, N), or da_k . u for one u (4, N)
        d = (np.matmul(dP_k, u).transpose(1, 0, 2) if u.ndim == 3
             else (dP.reshape(64, 4) @ u).reshape(16, 4, N))  # (16, 4, N): dP3_k . u, dPr_k . u
        out = y * d[:8] - d[8:]
        p3 = np.einsum("kc,kcn->kn", P3, u) if u.ndim == 3 else P3 @ u
        out[0, :2] += dy_i * p3[:2]
        out[1, 2:] += dy_j * p3[2:]
        return out

    av = np.einsum("kcn,cn->kn", a, v)  # (4, N)
    da_v, da_a = along(v), along(a)  # the unnormalised rows' derivatives along v and along a_hat
    w = av * inv
    dav = (da_v - av * da_a) * inv  # d(a_hat) = (da - a_hat (a_hat . da)) / |a|, so d(a_hat) . v
    gk = dav - da_a * w
    # (dM) v = sum_k d(a_hat_k) (a_hat_k . v) + a_hat_k (d(a_hat_k) . v): da_k w_k + a_hat_k g_k
    dMv = (dP3.transpose(0, 2, 1).reshape(32, 4) @ (y * w) - dPr.transpose(0, 2, 1).reshape(32, 4) @ w).reshape(8, 4, N)
    dMv[0] += P3[:2].T @ (dy_i * w[:2])
    dMv[1] += P3[2:].T @ (dy_j * w[2:])
    dMv += np.einsum("kcn,qkn->qcn", a, gk)
    # X' = v_123 / v_4 solves rows 0-2 of (M - lambda I) v = 0: (C - lambda I) X' = -m (C = M_123,123, m =
    # M_123,4), so dX' = -(C - lambda I)^-1 ((dM) v - (v . (dM) v) v)_123 / v_4 (d lambda = v . (dM) v)
    lam = np.einsum("kn,kn->n", av, av)
    M = g.M
    c00, c11, c22 = M[0, 0] - lam, M[1, 1] - lam, M[2, 2] - lam
    c01, c02, c12 = M[0, 1], M[0, 2], M[1, 2]
    adj = np.empty((3, 3, N))  # the adjugate of C - lambda I (symmetric)
    adj[0, 0], adj[1, 1], adj[2, 2] = c11 * c22 - c12 * c12, c00 * c22 - c02 * c02, c00 * c11 - c01 * c01
    adj[0, 1] = adj[1, 0] = c02 * c12 - c01 * c22
    adj[0, 2] = adj[2, 0] = c01 * c12 - c02 * c11
    adj[1, 2] = adj[2, 1] = c01 * c02 - c00 * c12
    det = c00 * adj[0, 0] + c01 * adj[0, 1] + c02 * adj[0, 2]
    rhs = dMv[:, :3] - np.einsum("cn,qcn->qn", v, dMv)[:, None, :] * v[:3]
    Xc = v[:3] / v[3]
    dX = (np.einsum("cdn,qdn->qcn", adj, rhs) * (-s / (det * v[3]))  # (8, 3, N)
          + ds[:, None, None] * Xc[None] + dmid[:, :, None])
    dX = dX.reshape(8, 3, n, m)
    X = g.points.T.reshape(3, n, m)
    ends = ([1, 2, 2], [0, 1, 0]) if m == 3 else ([1], [0])  # AB, BC, AC (or a 2-marker wand's AC)
    d = X[:, :, ends[0]] - X[:, :, ends[1]]  # (3, n, lengths)
    with np.errstate(invalid="ignore", divide="ignore"):  # two markers at one point: NaN rows (levmar stops)
        u = d / np.sqrt(np.einsum("cnk,cnk->nk", d, d))  # unit vectors along the wand's segments
    dlen = np.einsum("cnk,qcnk->qkn", u, dX[..., ends[0]] - dX[..., ends[1]])  # d|X_q - X_p| (8, lengths, n)

    E = tx @ R
    Ehi = E[:, :2] @ y[:2] + E[:, 2:]  # E h_i (3, N), h = (y, 1)
    Ethj = E[:2].T @ y[2:] + E[2:].T  # E^T h_j
    s1, s2 = math.sqrt(rho1), math.sqrt(rho2)
    rows = 4 * n if m == 3 else n
    out = np.empty((rows + N, 8))  # rows of the residuals, transposed below
    J = out.T  # (8, rows + N)
    g5 = J[:, rows:]  # g5 = hj^T [t]x R hi
    g5[0] = -np.einsum("cn,cn->n", Ethj[:2], y[:2]) / f_i
    g5[1] = -np.einsum("cn,cn->n", Ehi[:2], y[2:]) / f_j
    Rhi = R[:, :2] @ y[:2] + R[:, 2:]
    # along rvec: ((R hi) x (hj x t))^T J_l = (hj (R hi . t) - t (R hi . hj))^T J_l; along t: (R hi) x hj
    Rhi_hj = np.einsum("cn,cn->n", Rhi[:2], y[2:]) + Rhi[2]
    Jhj = Jl[:2].T @ y[2:] + Jl[2:].T  # J_l^T hj (3, N)
    g5[2:5] = Jhj * (t @ Rhi) - (t @ Jl)[:, None] * Rhi_hj
    g5[5] = Rhi[1] - Rhi[2] * y[3]
    g5[6] = Rhi[2] * y[2] - Rhi[0]
    g5[7] = Rhi[0] * y[3] - Rhi[1] * y[2]
    g5 *= s2
    if m == 2:
        J[:, :n] = s1 * dlen[:, 0]
        return out
    J[:, :3 * n] = s1 * dlen.reshape(8, 3 * n)
    J[:, 3 * n:4 * n] = s2 * (dlen[:, 2] - dlen[:, 0] - dlen[:, 1])
    return out
