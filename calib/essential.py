"""Essential matrix: from F and intrinsics, decomposition with cheirality, wand scale.

References
----------
Hartley & Zisserman, sec. 9.6 (result 9.19: the four solutions), sec. 9.6.3 (which one).
Fu, Quan, Cai, sec. 3.1 steps 4-5 (METHOD.md).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.camera import Pose
from wandcal.calib.checks import check_array
from wandcal.calib.errors import CalibrationError
from wandcal.calib.triangulation import triangulate_dlt

_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def essential_from_fundamental(F, K_i, K_j) -> np.ndarray:
    """``E = K_j^T F K_i`` (so that ``y_j^T E y_i = 0`` for normalised coordinates)."""
    return check_array(K_j, (3, 3), "K_j").T @ check_array(F, (3, 3), "F") @ check_array(K_i, (3, 3), "K_i")


def essential_candidates(E) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four ``(R, t)`` with ``E ~ [t]x R``, ``|t| = 1``; U and V taken with det = +1."""
    E = check_array(E, (3, 3), "E")
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    t = U[:, 2]
    out = []
    for W in (_W, _W.T):
        R = U @ W @ Vt
        out.append((R, t))
        out.append((R, -t))
    return out


def decompose_essential(E, y_i, y_j) -> tuple[Pose, int]:
    """Choose the ``(R, t)`` of E that puts most points in front of both cameras.

    Parameters
    ----------
    E : (3, 3)
        Essential matrix, ``y_j^T E y_i = 0``.
    y_i, y_j : (n, 2)
        Normalised image coordinates of corresponding points.

    Returns
    -------
    pose : Pose
        ``j_from_i`` with unit-length translation (``X_j = R X_i + t``).
    n_front : int
        Number of points in front of both cameras for that solution.

    Raises
    ------
    CalibrationError
        If no candidate puts a majority of points in front of both cameras.
    """
    R, t, n_front, _ = decompose_essential_points(E, y_i, y_j)
    return Pose(R, t), n_front


def decompose_essential_points(E, y_i, y_j) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """:func:`decompose_essential`'s choice as ``(R, t, n_front, X)``: its pose's rotation and unit
    translation, the count, and the points (n, 3, camera i's frame) triangulated with that pose
    (:func:`wandcal.calib.triangulation.triangulate_dlt`).

    The candidates are ranked by the signs of each point's two depths along its rays, ``(z_i,
    z_j)`` minimising ``|z_j h_j - z_i R h_i - t|`` (``h = (y, 1)``; closed form, a 2 x 2 system a
    point), and only the best is triangulated, its count (``n_front``) that of the DLT's points:
    both put a point in front of both cameras alike except where it lies near a camera's plane
    or at infinity (parallel rays), so the ranking differs only where no candidate has a clear
    majority; there (the best's count not a majority) all four are triangulated and the first of
    the most is taken, as the DLT counts alone would. ``(R, -t)`` negates the depths of ``(R, t)``:
    two rotations to rank.
    """
    y_i = check_array(y_i, (-1, 2), "y_i")
    y_j = check_array(y_j, (-1, 2), "y_j")
    n = y_i.shape[0]
    cands = essential_candidates(E)
    Rs, t = np.stack([cands[0][0], cands[2][0]]), cands[0][1]  # the two rotations; t, then -t, for each
    h_i = np.vstack([y_i.T, np.ones(n)])
    h_j = np.vstack([y_j.T, np.ones(n)])
    a = Rs @ h_i  # (2, 3, n): R h_i
    aa, ab = np.einsum("kcn,kcn->kn", a, a), np.einsum("kcn,cn->kn", a, h_j)
    bb, at, bt = np.einsum("cn,cn->n", h_j, h_j), t @ a, t @ h_j
    z_i, z_j = ab * bt - bb * at, aa * bt - ab * at  # the depths times aa bb - ab^2 >= 0, for +t
    ahead = np.stack([(z_i > 0) & (z_j > 0), (z_i < 0) & (z_j < 0)], axis=1).sum(axis=2)  # (R_k, +-t)
    R, t = cands[int(np.argmax(ahead.ravel()))]  # the first of the most, in the candidates' order
    R, t, n_front, X = _in_front_count(R, t, y_i, y_j)
    if n_front <= n // 2:  # no clear majority (low parallax, noise): all four triangulated, the first of the most
        R, t, n_front, X = max((_in_front_count(Rc, tc, y_i, y_j) for Rc, tc in cands), key=lambda c: c[2])
    if n_front <= n // 2:
        raise CalibrationError(f"no decomposition of E puts most points in front of both cameras "
                               f"({n_front} of {n}): the pair's correspondences are inconsistent")
    return R, t, n_front, X


def _in_front_count(R, t, y_i, y_j) -> tuple:
    """``(R, t, n_front, X)``: the points triangulated with ``(R, t)`` and how many lie in front of
    both cameras."""
    X = triangulate_dlt(np.stack([np.eye(3, 4), np.hstack([R, t[:, None]])]), np.stack([y_i, y_j]))
    return R, t, int(np.sum((X[:, 2] > 0) & (X @ R[2] + t[2] > 0))), X


def scale_from_points(X: np.ndarray, ac_mm: float) -> float:
    """``lambda = mean(L / |A~C~|)`` over samples (METHOD.md step 5): the scale that gives the
    wand its length ``L`` (``ac_mm``) in a reconstruction ``X`` (n, m, 3) of its markers per
    sample, A first and C last (A, B, C, or a 2-marker wand's A, C), triangulated with the pair's
    pose of any translation length (:func:`decompose_essential_points` returns them); samples
    not triangulated (NaN) are left out."""
    ac = np.linalg.norm(X[:, -1] - X[:, 0], axis=1)
    ok = np.isfinite(ac) & (ac > 0)
    if not ok.any():
        raise CalibrationError("cannot scale the pair: no wand sample triangulates")
    return float(np.mean(ac_mm / ac[ok]))
