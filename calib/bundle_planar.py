"""The bundle adjustment's projection and Jacobian in planar layout, and per-observation Gram blocks.

Every per-marker quantity is an array ``(m, n)`` over the ``m`` markers of ``n`` observations
(one plane per coordinate or Jacobian entry), so every elementwise operation runs over one
contiguous array: the blocked layout ``(n, m, 2, k)`` of
:func:`wandcal.calib.bundle_problem.jacobian_blocks` touches a whole cache line for each
strided entry it writes or reads (:func:`wandcal.calib.bundle_solver.linearize` is timed by
``wandcal bench scale``).

The Jacobian of an observation's ``2m`` rows is a stack ``J`` (n_cols, 2, m, n): column
``c``, then u and v, then marker, then observation. :func:`planar_projection` fills the
columns the camera model gives (d(u, v)/dX_world, d/d delta, the intrinsics);
:func:`gram_upper` forms ``sum_rows h J_a J_b`` per observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.bundle_lens import distortion

N_GEOM = 6  # planar columns d/dX_world (3) then d/d delta (3), before the intrinsics
N_DIR = 2  # the wand's direction-update columns, after N_GEOM in wand_planar's layout


def planar_projection(problem, t, k: np.ndarray, X: np.ndarray, radius_mm: float, n_intr: int | None,
                      spare: int = 0, rotations: bool = True):
    """Pixels of world points ``X`` (3, m, n) in cameras ``k`` (n,) at the shared terms ``t``; ``X``
    may be given as ``(c, d, o)``, the points ``c + o d`` of lines (``c, d`` (3, n), ``o`` (m, 1)).

    Returns ``u, v`` (m, n) each and, unless ``n_intr`` is None (no Jacobian), ``J`` (6 + spare +
    n_intr, 2, m, n): columns 0-2 d(u, v)/dX_world (the derivative by the camera centre is its
    negative), 3-5 d(u, v)/d delta (the camera's rotation update), ``spare`` columns left for the
    caller (uninitialised), then d(u, v)/d intrinsic slot ``6 + i`` for ``i < n_intr`` (``f, cx,
    cy, k1, ...``; zero for a slot a camera's model does not have); without ``rotations`` columns
    3-5 are left uninitialised (no camera is free). ``radius_mm`` > 0: the points
    are the centres of spheres of that radius, whose image centres are predicted
    (:func:`wandcal.calib.bundle_problem._project`).
    """
    st = problem.state
    with_jacobian = n_intr is not None
    R = t.R.reshape(-1, 9).T[:, k]  # (9, n): R[3 i + j] = R_ij of each observation's camera
    C = t.slots[:, 3:6].T[:, k]  # (3, n)
    intr = t.slots[:, 6:].T[:, k]  # (8, n)
    if isinstance(X, tuple):  # X = c + o d: rotate c - C and d once per observation
        c, d, o = X
        Y = [c[j] - C[j] for j in range(3)]
        Xc = [(R[3 * i] * Y[0] + R[3 * i + 1] * Y[1] + R[3 * i + 2] * Y[2])
              + o * (R[3 * i] * d[0] + R[3 * i + 1] * d[1] + R[3 * i + 2] * d[2]) for i in range(3)]
    else:
        Y = [X[j] - C[j] for j in range(3)]
        Xc = [R[3 * i] * Y[0] + R[3 * i + 1] * Y[1] + R[3 * i + 2] * Y[2] for i in range(3)]
    z = np.maximum(Xc[2], 1e-6)
    fish = st.fisheye_mask[k]
    if radius_mm > 0.0:  # the sphere image's centre (_project's docstring)
        rho2 = np.where(fish, 0.0, radius_mm ** 2)  # no offset behind a fisheye lens
        z2 = z * z
        den = np.maximum(z2 - rho2, 1e-6 * z2)
        iz = z / den  # d xn / d X
        dz = -(z2 + rho2) / (z * den)  # (d xn / d Z) / xn
    else:
        iz = 1.0 / z
        dz = -iz
    xn, yn = Xc[0] * iz, Xc[1] * iz
    f, cx, cy = intr[0], intr[1], intr[2]
    ax, ay = st.aspect[:, 0][k], st.aspect[:, 1][k]
    fx, fy = ax * f, ay * f
    n_dist = max(0, n_intr - 3) if with_jacobian else 0
    xd, yd, D, dist_d = distortion(xn, yn, intr[3:], fish, with_jacobian, n_dist)
    u = fx * xd + cx
    v = fy * yd + cy
    if not with_jacobian:
        return u, v, None
    m, n = xn.shape
    J = np.empty((N_GEOM + spare + n_intr, 2, m, n))
    # d(u, v) / d(x, y): diag(fx, fy) times the distortion's Jacobian; then d(u, v) / d Xc (dx/dXc =
    # (iz, 0, x dz), dy/dXc = (0, iz, y dz))
    # (without distortion, D = (1, None, 1): the cross terms are structural zeros, left out of
    # every sum below, which gives the same values as adding them)
    a00, a11 = fx * D[0], fy * D[2]
    if D[1] is None:
        A = [(a00 * iz, None, (a00 * xn) * dz), (None, a11 * iz, (a11 * yn) * dz)]
    else:
        a01, a10 = fx * D[1], fy * D[1]
        A = [(a00 * iz, a01 * iz, (a00 * xn + a01 * yn) * dz), (a10 * iz, a11 * iz, (a10 * xn + a11 * yn) * dz)]
    Jl = t.Jl.reshape(-1, 9).T[:, k] if rotations else None
    for r, Ar in enumerate(A):
        for c in range(3):  # d / d X_world = A R
            _sum_of_products(((Ar[j], R[3 * j + c]) for j in range(3)), J[c, r])
        if not rotations:
            continue
        # Xc = exp([delta]) R0 (X - C): dXc/d delta = -[Xc]x J_l(delta); a row a of A gives
        # -a^T [Xc]x = (Xc x a)^T
        M = tuple(_cross_term(Xc[i], Ar[j], Xc[j], Ar[i]) for i, j in ((1, 2), (2, 0), (0, 1)))
        for c in range(3):
            o = J[3 + c, r]
            np.multiply(M[0], Jl[c], out=o)
            o += M[1] * Jl[3 + c]
            o += M[2] * Jl[6 + c]
    i0 = N_GEOM + spare
    if n_intr >= 1:
        np.multiply(ax, xd, out=J[i0, 0])
        np.multiply(ay, yd, out=J[i0, 1])
    if n_intr >= 2:
        J[i0 + 1, 0], J[i0 + 1, 1] = 1.0, 0.0
    if n_intr >= 3:
        J[i0 + 2, 0], J[i0 + 2, 1] = 0.0, 1.0
    for i, (du, dv) in enumerate(dist_d):
        np.multiply(fx, du, out=J[i0 + 3 + i, 0])
        np.multiply(fy, dv, out=J[i0 + 3 + i, 1])
    return u, v, J


def _sum_of_products(terms, out: np.ndarray) -> None:
    """``out = sum a b`` over the pairs ``(a, b)`` of ``terms`` in order, a None ``a`` a zero term."""
    first = True
    for a, b in terms:
        if a is None:
            continue
        if first:
            np.multiply(a, b, out=out)
            first = False
        else:
            out += a * b
    if first:
        out[...] = 0.0


def _cross_term(x1: np.ndarray, a2, x2: np.ndarray, a1):
    """``x1 a2 - x2 a1``, a None ``a`` a zero (the same values: ``p - 0 = p``, ``0 - q = -q``)."""
    if a1 is None:
        return x1 * a2
    if a2 is None:
        return -(x2 * a1)
    return x1 * a2 - x2 * a1


def gram_upper(hJ: np.ndarray, J: np.ndarray, pairs) -> np.ndarray:
    """``sum_r hJ[a, r] J[b, r]`` (len(pairs), n) for the column pairs ``(a, b)`` of the row-weighted
    Jacobian ``hJ`` and ``J`` (n_cols, rows, n): per observation, summed over its rows (one
    ``einsum`` a pair: faster than a product and a reduction)."""
    out = np.empty((len(pairs), J.shape[-1]))
    for i, (a, b) in enumerate(pairs):
        np.einsum("rn,rn->n", hJ[a], J[b], out=out[i])
    return out


WAND_COLS = (0, 1, 2, *range(N_GEOM, N_GEOM + N_DIR))  # :func:`wandcal.calib.bundle_problem.wand_planar`'s wand columns (centre, direction)


@dataclass(frozen=True, eq=False)
class GramPlan:
    """Which products of :func:`wandcal.calib.bundle_problem.wand_planar`'s columns make the
    normal equations' blocks, for the free camera ``slots`` (of 14).

    pairs : the column pairs ``(a, b)``, ``a <= b``, whose per-observation products
    (:func:`gram_upper`) are formed, each once. v_index (25,): the 5 x 5 wand block's entries
    (row-major) as positions in ``pairs``; b_index, b_sign (n_act * 5,): the coupling's (slot,
    wand column), with their signs (a camera centre's column is minus d/dX_world); u_index,
    u_sign (n_tri,): the camera block's upper triangle (row-major) and u_full (n_act^2,) each full
    block entry's position in that triangle. grad_pairs : ``(a, 0)`` for the 5 wand columns, then
    each slot's column (the gradient's products with the weighted errors); cam_sign : the slots'
    signs. n_intr : intrinsic columns computed.
    """

    n_act: int
    n_intr: int
    pairs: tuple
    v_index: np.ndarray
    b_index: np.ndarray
    b_sign: np.ndarray
    u_index: np.ndarray
    u_sign: np.ndarray
    u_full: np.ndarray
    grad_pairs: tuple
    cam_sign: np.ndarray


def _triangle(n: int) -> tuple[list, np.ndarray]:
    """Upper-triangle pairs ``(i, j)``, ``i <= j``, of an n x n block (row-major) and the position
    in that list of each full block entry (row-major)."""
    tri = [(i, j) for i in range(n) for j in range(i, n)]
    where = {pr: t for t, pr in enumerate(tri)}
    return tri, np.array([where[(min(i, j), max(i, j))] for i in range(n) for j in range(n)], dtype=np.int64)


def gram_plan(slots: np.ndarray, width: int) -> GramPlan:
    """The :class:`GramPlan` of the free camera ``slots`` (increasing), the Jacobian computed over
    the first ``width`` slots (no camera slot: the wand blocks alone)."""
    n_intr = max(0, width - N_GEOM)
    cols = [3 + p if p < 3 else (p - 3 if p < 6 else N_GEOM + N_DIR + p - 6) for p in slots]
    sign = np.array([-1.0 if 3 <= p < 6 else 1.0 for p in slots])
    pairs, where = [], {}

    def index(a, b):
        key = (min(a, b), max(a, b))
        if key not in where:
            where[key] = len(pairs)
            pairs.append(key)
        return where[key]

    v_index = np.array([index(a, b) for a in WAND_COLS for b in WAND_COLS], dtype=np.int64)
    b_index = np.array([index(c, b) for c in cols for b in WAND_COLS], dtype=np.int64)
    u_tri, u_full = _triangle(len(cols))
    u_index = np.array([index(cols[i], cols[j]) for i, j in u_tri], dtype=np.int64)
    u_sign = np.array([sign[i] * sign[j] for i, j in u_tri])
    grad_pairs = tuple((c, 0) for c in (*WAND_COLS, *cols))
    return GramPlan(len(cols), n_intr, tuple(pairs), v_index, b_index, np.repeat(sign, len(WAND_COLS)), u_index,
                    u_sign, u_full, grad_pairs, sign)
