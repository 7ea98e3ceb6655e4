"""A small dense Levenberg-Marquardt, for problems of a few parameters whose residuals and
Jacobian share work (cost (6): :func:`wandcal.calib.pairwise.refine_cost6`).

Each iteration solves ``(J^T J + lambda D^2) p = -J^T r`` by Cholesky, ``D^2`` the running
maximum of the diagonal of ``J^T J`` (Marquardt's scaling: parameters in pixels, radians and
millimetres converge alike, as least_squares' ``x_scale="jac"``). A step is taken where the cost
``|r|^2 / 2`` decreases; lambda then shrinks by the gain ratio (actual over predicted decrease)
as Nielsen's rule has it, which :func:`wandcal.calib.bundle_solver.levenberg_marquardt` uses too,
and grows by a doubling factor after each rejected step. The caller's ``evaluate`` returns what
the Jacobian at the same point may reuse (``aux``); a Jacobian is computed only where a step was
taken, and the result carries the ``aux`` of its ``x``.

References
----------
Marquardt, "An algorithm for least-squares estimation of nonlinear parameters", SIAM J. Appl.
Math. 11 (1963) (the scaled damping). Nielsen, "Damping parameter in Marquardt's method", IMM
report, DTU, 1999 (the update of lambda).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["LMResult", "damping_shrink", "levenberg_marquardt"]

LAMBDA0 = 1e-7
"""The first damping, relative to the scaled diagonal ``D^2``, of this solver and of the bundle
adjustment's (:func:`wandcal.calib.bundle_solver.levenberg_marquardt`, whose wand-only form
damps each sample from it). Small, so that the first step is nearly Gauss-Newton's, as MINPACK's
``lmder`` takes it (its trust region starts ``100 |D x0|`` wide); a far start costs a few refused
steps (lambda grows 2, 4, 8, ... fold). Measured:

- the bundle adjustment on the paper's six-camera rig: its final polish took 20 iterations from
  1e-3 and 5-9 from 1e-7 (a large lambda creeps along the ill-conditioned directions, such as the
  depth of a wand seen by two nearly parallel rays, at most 3x less damped a step: Nielsen);
- cost (6) of the first pair of ``wandcal bench scale``'s 6-camera ring (degenerate for Hartley:
  its focal estimate 345 px where the lenses have about 800), refined from Hartley's focal and
  the ten fields of view of the pair's search: from 1e-3, Hartley's start damped its first step
  into a basin nearly 8,000 times above the minimum, which ``least_squares(method="lm")`` did
  not; from 1e-4 down to 1e-9 every start that ``least_squares`` brings to the minimum reaches
  it (10 of the 11: from the widest field of view both end in the far basin), in about as many
  evaluations in all (tests/calib/test_levmar.py)."""
LAMBDA_MAX = 1e16
"""Damping at which no step can decrease the cost any more (info 6; the bundle solver's too)."""


def damping_shrink(gain):
    """Nielsen's factor for the damping after a step taken with gain ratio ``gain`` (the actual
    over the predicted decrease of the cost; a float or an array of them): ``max(1/3, 1 - (2 gain
    - 1)^3)``, 1/3 for a step the quadratic model predicted well, near 1 for a poor one. After a
    step refused, both solvers multiply lambda by a factor that doubles with each refusal."""
    return np.maximum(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)


@dataclass(frozen=True, eq=False)
class LMResult:
    """``x`` the solution, ``fun`` its residuals and ``aux`` what ``evaluate`` returned with them;
    ``sum_sq`` ``fun . fun``; ``nfev``, ``njev`` the evaluations of each; ``info``: 1 the
    relative decrease of the cost below ``ftol``, 2 the scaled step below ``xtol``, 4 the scaled
    gradient below ``gtol``, 5 ``max_nfev`` reached, 6 no step decreases the cost (the damping
    reached :data:`LAMBDA_MAX`), 7 the Jacobian at ``x`` is not finite (no step can be taken
    from there: ``x`` is the last point that lowered the cost)."""

    x: np.ndarray
    fun: np.ndarray
    aux: Any
    sum_sq: float
    nfev: int
    njev: int
    info: int


def levenberg_marquardt(evaluate: Callable, jacobian: Callable, x0, *, ftol: float = 1e-8, xtol: float = 1e-8,
                        gtol: float = 1e-8, max_nfev: int = 1000) -> LMResult:
    """Minimise ``|r(x)|^2`` from ``x0`` (module docstring).

    Parameters
    ----------
    evaluate : ``x -> (r, aux)``, the residuals (m,) at ``x`` (n,), m >= n, and anything the
        Jacobian there may reuse.
    jacobian : ``(x, aux) -> J`` (m, n), at a point ``evaluate`` returned ``aux`` for.
    ftol : float
        A step that lowers the cost by at most ``ftol`` times the cost ends the solve.
    xtol : float
        A step ``p`` with ``|D p| <= xtol (xtol + |D x|)`` ends it (taken or not: the damping has
        made the steps smaller than the tolerance).
    gtol : float
        The solve ends where every ``|J_j . r| / (|J_j| |r|) <= gtol`` (the cosine between the
        residuals and each Jacobian column).
    max_nfev : int
        Evaluations of the residuals at most (x0's included).

    Raises
    ------
    ValueError
        If the residuals at ``x0`` are not all finite.
    """
    x = np.array(x0, dtype=np.float64)
    r, aux = evaluate(x)
    if not np.all(np.isfinite(r)):
        raise ValueError("the residuals are not finite at x0")
    nfev, njev, info = 1, 0, 0
    sum_sq = float(r @ r)
    lam, nu, d2 = LAMBDA0, 2.0, None
    while info == 0:
        J = jacobian(x, aux)
        njev += 1
        if not np.all(np.isfinite(J)):
            info = 7
            break
        A, g = J.T @ J, J.T @ r
        col = np.diagonal(A).copy()
        d2 = np.where(col > 0.0, col, 1.0) if d2 is None else np.maximum(d2, col)
        with np.errstate(divide="ignore", invalid="ignore"):
            cosine = np.abs(g) / np.sqrt(col * sum_sq)
        if sum_sq == 0.0 or np.max(np.where(col > 0.0, cosine, 0.0), initial=0.0) <= gtol:
            info = 4
            break
        xnorm = math.sqrt(float(d2 @ (x * x)))
        while True:
            try:
                L = np.linalg.cholesky(A + np.diag(lam * d2))
            except np.linalg.LinAlgError:
                L = None
            if L is not None:
                p = -np.linalg.solve(L.T, np.linalg.solve(L, g))
                r_new, aux_new = evaluate(x + p)
                nfev += 1
                new_sq = float(r_new @ r_new)
                predicted = -(g @ p) - 0.5 * float(p @ A @ p)  # of |r|^2 / 2
                actual = 0.5 * (sum_sq - new_sq)
                pnorm = math.sqrt(float(d2 @ (p * p)))
                if np.isfinite(new_sq) and actual > 0.0 and predicted > 0.0:
                    x, r, aux = x + p, r_new, aux_new
                    lam *= damping_shrink(actual / predicted)
                    nu = 2.0
                    converged = actual <= ftol * 0.5 * sum_sq
                    sum_sq = new_sq
                    if converged:
                        info = 1
                    elif pnorm <= xtol * (xtol + xnorm):
                        info = 2
                    elif nfev >= max_nfev:
                        info = 5
                    break  # a new Jacobian at the new x, unless converged
                if pnorm <= xtol * (xtol + xnorm):
                    info = 2
                    break
            lam, nu = lam * nu, 2.0 * nu
            if lam > LAMBDA_MAX:
                info = 6
            elif nfev >= max_nfev:
                info = 5
            if info:
                break
    return LMResult(x, r, aux, sum_sq, nfev, njev, info)
