"""Focal lengths from a fundamental matrix (principal points known, square pixels).

``F`` must be expressed in principal-point-centred pixel coordinates (``K~ = diag(f, f, 1)``,
METHOD.md step 1), with ``x_j^T F x_i = 0``.

References
----------
Hartley, "Estimation of relative camera positions for uncalibrated cameras", ECCV 1992/1993 —
the factorisation as corrected in METHOD.md (the paper's eq. for F_e is misprinted).
Bougnoux, "From projective to Euclidean space under any practical situation", ICCV 1998.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_array
from wandcal.calib.fundamental import epipoles
from wandcal.calib.rotations import cross_matrix


def epipole_rotation(e) -> np.ndarray:
    """``T(e)`` rotating the image about the origin so that ``T e = (e^_1, 0, e^_3)``.

    ``T = [[c, s, 0], [-s, c, 0], [0, 0, 1]]`` with ``(c, s) = (e1, e2) / sqrt(e1^2 + e2^2)``
    (METHOD.md step 3; the paper prints a reflection, which gives the same focal lengths).
    """
    e = np.asarray(e, dtype=np.float64)
    r = np.hypot(e[0], e[1])
    if r == 0:
        return np.eye(3)
    c, s = e[0] / r, e[1] / r
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class FocalEstimate:
    """Squared focal lengths from F and how far the pair is from the degenerate configuration.

    f2_i, f2_j : squared focal lengths (px^2); may be negative or huge near degeneracy.
    axis_gap_px : distance (px, image j) between principal point j and the epipolar line of
        principal point i. Zero exactly when the two optical axes are coplanar (they meet or are
        parallel), where the formula is 0/0.
    """

    f2_i: float
    f2_j: float
    axis_gap_px: float

    @property
    def f_i(self) -> float:
        return float(np.sqrt(self.f2_i)) if self.f2_i > 0 else float("nan")

    @property
    def f_j(self) -> float:
        return float(np.sqrt(self.f2_j)) if self.f2_j > 0 else float("nan")


def axis_gap_px(F) -> float:
    """Distance (px) of principal point j from the epipolar line ``F p_i`` (p = (0, 0, 1))."""
    F = check_array(F, (3, 3), "F")
    l = F[:, 2]
    return float(abs(l[2]) / max(np.hypot(l[0], l[1]), 1e-300))


def focal_hartley(F) -> FocalEstimate:
    """Hartley's focal lengths with the corrected factorisation of METHOD.md.

    ``F_e = T_j^{-T} F T_i^{-1} = diag(e^_j3, 1, -e^_j1) [[a,b,a],[c,d,c],[a,b,a]] diag(e^_i3, 1, -e^_i1)``;
    a, b, c, d are read by least squares over all nine entries (never dividing by e^_3, which is
    zero for an epipole at infinity), then

        f_i^2 = -a c e^_i1^2 / (a c e^_i3^2 + b d),   f_j^2 = -a b e^_j1^2 / (a b e^_j3^2 + c d).
    """
    F = check_array(F, (3, 3), "F")
    e_i, e_j = epipoles(F)
    T_i, T_j = epipole_rotation(e_i), epipole_rotation(e_j)
    ei, ej = T_i @ e_i, T_j @ e_j
    Fe = T_j @ F @ T_i.T  # T^{-T} = T for a rotation; T_i^{-1} = T_i^T
    i1, i3, j1, j3 = ei[0], ei[2], ej[0], ej[2]
    ga = np.array([j3 * i3, -j3 * i1, -j1 * i3, j1 * i1])
    fa = np.array([Fe[0, 0], Fe[0, 2], Fe[2, 0], Fe[2, 2]])
    gb, fb = np.array([j3, -j1]), np.array([Fe[0, 1], Fe[2, 1]])
    gc, fc = np.array([i3, -i1]), np.array([Fe[1, 0], Fe[1, 2]])
    a = ga @ fa / (ga @ ga)
    b = gb @ fb / (gb @ gb)
    c = gc @ fc / (gc @ gc)
    d = Fe[1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        f2_i = -a * c * i1**2 / (a * c * i3**2 + b * d)
        f2_j = -a * b * j1**2 / (a * b * j3**2 + c * d)
    return FocalEstimate(float(f2_i), float(f2_j), axis_gap_px(F))


def focal_bougnoux(F) -> tuple[float, float]:
    """Squared focal lengths ``(f_i^2, f_j^2)`` by Bougnoux's closed form (independent check)."""
    F = check_array(F, (3, 3), "F")
    e_i, e_j = epipoles(F)
    p = np.array([0.0, 0.0, 1.0])
    I2 = np.diag([1.0, 1.0, 0.0])

    def one(G, e_other):
        ex = cross_matrix(e_other)
        num = p @ ex @ I2 @ G @ np.outer(p, p) @ G.T @ p
        den = p @ ex @ I2 @ G @ I2 @ G.T @ p
        return float(-num / den)

    return one(F, e_j), one(F.T, e_i)


def focal_given_other(F, f_known: float, known: str, f_range: tuple, n_grid: int = 48) -> tuple[float, float]:
    """The focal of one camera of a pair given the other's: the one that makes
    ``E = K_j^T F K_i`` most nearly essential (its two non-zero singular values equal).

    Where Hartley's formula is degenerate (optical axes coplanar, as in rings aimed at one
    point) the two focals trade against each other along a curve, but with one of them fixed the
    ratio ``s2 / s1`` of ``E``'s singular values still peaks sharply at the other's (measured on
    aimed 24-camera rings, sigma 0.5 px: 0.999 at the true focal, 0.90-0.97 at 10 % off).

    Parameters
    ----------
    F : (3, 3)
        Fundamental matrix in principal-point-centred pixels, ``x_j^T F x_i = 0``.
    f_known : float
        The known camera's focal (px).
    known : ``"i"`` or ``"j"``
        Which camera ``f_known`` belongs to.
    f_range : (f_min, f_max)
        Where the other focal is searched (px): a log-spaced grid of ``n_grid`` values, then
        a bounded scalar search about the best of them.

    Returns
    -------
    (f, ratio) : the other camera's focal (px) and the singular-value ratio there (1 = exactly
        essential).
    """
    from scipy.optimize import minimize_scalar

    F = check_array(F, (3, 3), "F")
    if known not in ("i", "j"):
        raise ValueError(f"known must be 'i' or 'j', got {known!r} ({type(known).__name__})")
    lo, hi = np.log(float(f_range[0])), np.log(float(f_range[1]))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi) or not np.isfinite(np.log(f_known)):
        raise ValueError(f"f_range must be 0 < f_min < f_max and f_known > 0, got {f_range!r} and {f_known!r}")
    K = np.diag([f_known, f_known, 1.0])

    def loss(log_f: float) -> float:
        Ko = np.diag([np.exp(log_f), np.exp(log_f), 1.0])
        E = Ko @ F @ K if known == "i" else K @ F @ Ko
        s = np.linalg.svd(E, compute_uv=False)
        return -s[1] / s[0] if s[0] > 0 else 0.0

    grid = np.linspace(lo, hi, n_grid)
    k = int(np.argmin([loss(g) for g in grid]))
    step = grid[1] - grid[0]
    res = minimize_scalar(loss, bounds=(max(lo, grid[k] - step), min(hi, grid[k] + step)), method="bounded",
                          options={"xatol": 1e-6})
    best = res.x if res.fun <= loss(grid[k]) else grid[k]
    return float(np.exp(best)), float(-loss(best))
