"""Covariance of the camera parameters at a bundle-adjustment optimum.

The covariance is ``s^2 (J^T J)^-1`` restricted to the camera parameters, computed as the
inverse of the Schur complement of the wand-pose block, which is block diagonal (5 x 5 per
sample): ``S = U - sum_s B_s V_s^-1 B_s^T`` with ``U = J_c^T J_c``, ``B_s = J_c^T J_s``,
``V_s = J_s^T J_s`` (:func:`wandcal.calib.bundle_solver.reduced_system`). ``s^2`` is the residual
variance; under a robust loss it is Huber's M-estimator factor
``sum psi(r)^2 / (m - n) / mean(psi'(r))^2``, which is the usual ``sum r^2 / (m - n)`` for the
linear loss. The prior rows count as information. Background points are eliminated like the
wand samples (3 x 3 blocks), so their uncertainty enters the cameras'.

References
----------
.. [1] Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment - a modern synthesis", 2000,
   sec. 6 (Schur complement), sec. 10 (covariance).
.. [2] Huber, "Robust Statistics", 1981, sec. 7.6 (covariance of M-estimators of regression).
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.linalg

from wandcal.calib.bundle_problem import BundleProblem
from wandcal.calib.bundle_solver import linearize, loss_rho, reduced_system

log = logging.getLogger(__name__)


def residual_variance(name: str, r: np.ndarray, f_scale: float, n_params: int) -> float:
    """Variance factor ``s^2`` of the M-estimator from residuals ``r`` (px) (see module doc).

    Returns NaN when there are no more residuals than parameters.
    """
    r = np.asarray(r, dtype=np.float64).ravel()
    dof = r.size - n_params
    if dof <= 0:
        return float("nan")
    z = (r / f_scale) ** 2
    _, d1, d2 = loss_rho(name, z)
    psi = d1 * r
    dpsi = d1 + 2.0 * z * d2
    return float(np.sum(psi**2) / dof / np.mean(dpsi) ** 2)


def reduced_normal(problem: BundleProblem, ne, gradient: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """``(S, g)``: the camera columns' Schur-reduced normal matrix of the linearisation ``ne``
    (the wand and point blocks regularised by 1e-12 of their trace) and, with ``gradient``, the
    reduced gradient ``g_c - W V^-1 g_w`` (the camera gradient once the wand poses and points
    follow, to first order; else None)."""
    V = ne.V + 1e-12 * np.trace(ne.V, axis1=1, axis2=2)[:, None, None] * np.eye(ne.V.shape[1])
    Vp = ne.Vp + 1e-12 * np.trace(ne.Vp, axis1=1, axis2=2)[:, None, None] * np.eye(3)
    if not gradient:
        return reduced_system(problem, ne, V, ne.U, Vp=Vp)[0], None
    S, proj, _, _ = reduced_system(problem, ne, V, ne.U, rhs_w=ne.g_w, Vp=Vp, rhs_p=ne.g_p)
    return S, ne.g_c - proj


def reduced_inverse(problem: BundleProblem, ne) -> tuple[np.ndarray, bool]:
    """``(S^-1, singular)``: the inverse of the camera columns' Schur-reduced normal matrix of the
    linearisation ``ne`` (:func:`reduced_normal`), by Cholesky, or pseudo-inverted where ``S`` is
    singular (``singular`` True)."""
    S, _ = reduced_normal(problem, ne)
    try:
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), np.eye(S.shape[0])), False
    except np.linalg.LinAlgError:
        return np.linalg.pinv(S, hermitian=True), True


def camera_covariance(problem: BundleProblem, x: np.ndarray, s2: float) -> np.ndarray:
    """Covariance (n_cam_params, n_cam_params) of the camera columns of ``x``.

    ``s2`` scales ``(J^T J)^-1`` (see :func:`residual_variance`). A singular reduced system (a
    parameter the data do not determine) is pseudo-inverted with a warning: the standard
    deviations of the undetermined directions are then meaningless.
    """
    if problem.n_cam_params == 0:
        return np.zeros((0, 0))
    C, singular = reduced_inverse(problem, linearize(problem, x, unit_weights=True))
    if singular:
        log.warning("bundle covariance: the camera parameters are not all determined by the data "
                    "(singular normal matrix); their standard deviations are unreliable")
    return s2 * C
