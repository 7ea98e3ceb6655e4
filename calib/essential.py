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

    Two triangulations for the four candidates: ``(R, -t)`` images the points ``-X`` of ``(R,
    t)`` alike, and the DLT's arithmetic is symmetric under that sign (its conditioned frame's
    fourth coordinate changes sign throughout), so its points are exactly ``-X``, in front of
    both cameras where those of ``(R, t)`` are behind both.
    """
    y_i = check_array(y_i, (-1, 2), "y_i")
    y_j = check_array(y_j, (-1, 2), "y_j")
    P_i = np.hstack([np.eye(3), np.zeros((3, 1))])
    y = np.stack([y_i, y_j])
    best, best_n = None, -1
    cands = essential_candidates(E)
    for R, t in cands[::2]:  # (R, t); its twin (R, -t) follows it in the candidates' order
        X = triangulate_dlt(np.stack([P_i, np.hstack([R, t[:, None]])]), y)
        z_i = X[:, 2]
        z_j = X @ R[2] + t[2]
        for sign in (1.0, -1.0):
            n_front = int(np.sum((sign * z_i > 0) & (sign * z_j > 0)))
            if n_front > best_n:
                best, best_n = (R, sign * t, sign * X), n_front
    if best_n <= y_i.shape[0] // 2:
        raise CalibrationError(f"no decomposition of E puts most points in front of both cameras "
                               f"({best_n} of {y_i.shape[0]}): the pair's correspondences are inconsistent")
    return best[0], best[1], best_n, best[2]


def wand_scale(j_from_i: Pose, y_i, y_j, ac_mm: float) -> float:
    """``lambda = mean(L / |A~C~|)`` over samples (METHOD.md step 5).

    ``y_i``, ``y_j`` are (n, m, 2) normalised coordinates of the wand's markers per sample, A
    first and C last (A, B, C, or a 2-marker wand's A, C); the reconstruction with ``j_from_i``
    (any translation length) is scaled so the wand has length L.
    """
    y_i = np.asarray(y_i, dtype=np.float64)
    y_j = np.asarray(y_j, dtype=np.float64)
    n, m = y_i.shape[:2]
    P_i = np.hstack([np.eye(3), np.zeros((3, 1))])
    X = triangulate_dlt(np.stack([P_i, j_from_i.P]), np.stack([y_i.reshape(-1, 2), y_j.reshape(-1, 2)]))
    return scale_from_points(X.reshape(n, m, 3), ac_mm)


def scale_from_points(X: np.ndarray, ac_mm: float) -> float:
    """:func:`wand_scale` of the triangulated markers ``X`` (n, m, 3; A first, C last)."""
    ac = np.linalg.norm(X[:, -1] - X[:, 0], axis=1)
    ok = np.isfinite(ac) & (ac > 0)
    if not ok.any():
        raise CalibrationError("cannot scale the pair: no wand sample triangulates")
    return float(np.mean(ac_mm / ac[ok]))
