"""A small dense Levenberg-Marquardt: MINPACK's ``lmder`` (More 1978), the method of scipy's
``least_squares(method="lm", x_scale="jac")``, for problems of a few parameters whose residuals
and Jacobian share work.

The iteration is lmder's: the scaling ``D`` the running maximum of the Jacobian's column norms,
the trust region ``|D p| <= delta`` (``delta`` from ``factor |D x0|``), its Levenberg-Marquardt
parameter found as lmpar finds it (Newton steps on ``|D p(par)| - delta`` within bounds, to 10 %
of ``delta``), the same step-bound updates and the same ``ftol``, ``xtol`` and ``gtol`` tests. Its
linear algebra differs: a QR of the Jacobian without pivoting and the singular value
decomposition of ``R D^-1`` (n x n) stand for lmder's pivoted QR and lmpar's Givens
eliminations, so that every trial ``par`` costs a few operations on n-vectors. The steps are the
same in exact arithmetic; in floating point the iterates agree with MINPACK's to rounding, and
so do its evaluations, except where a test decides on rounding: at tolerances near it (1e-14),
how many polishing steps the rounding floor of the cost takes (tests/calib/test_levmar.py).

What the general solver adds and this does not need: its set-up per call, an evaluation of the
Jacobian at the end (for its result's gradient), and a callback into Python per evaluation
from compiled code. The caller's ``evaluate`` returns what the Jacobian at the same point may
reuse (``aux``), and the result carries the ``aux`` of its ``x``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy.linalg import lapack

__all__ = ["LMResult", "levenberg_marquardt"]

_DWARF = np.finfo(np.float64).tiny
_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True, eq=False)
class LMResult:
    """``x`` the solution, ``fun`` its residuals and ``aux`` what ``evaluate`` returned with them;
    ``sum_sq`` ``fun . fun``; ``nfev``, ``njev`` the evaluations of each; ``info`` lmder's: 1 the
    ``ftol`` test, 2 ``xtol``, 3 both, 4 ``gtol``, 5 ``max_nfev`` reached, 6-8 a tolerance below
    rounding (``ftol``, ``xtol``, ``gtol``) can no longer be met."""

    x: np.ndarray
    fun: np.ndarray
    aux: Any
    sum_sq: float
    nfev: int
    njev: int
    info: int


def levenberg_marquardt(evaluate: Callable, jacobian: Callable, x0, *, ftol: float = 1e-8, xtol: float = 1e-8,
                        gtol: float = 1e-8, max_nfev: int = 1000, factor: float = 100.0) -> LMResult:
    """Minimise ``|r(x)|^2`` from ``x0`` (module docstring).

    Parameters
    ----------
    evaluate : ``x -> (r, aux)``, the residuals (m,) at ``x`` (n,), m >= n, and anything the
        Jacobian there may reuse.
    jacobian : ``(x, aux) -> J`` (m, n), at a point ``evaluate`` was last called with and
        accepted at (its ``aux``).
    ftol, xtol, gtol, max_nfev, factor : lmder's (scipy's ``ftol``, ``xtol``, ``gtol``,
        ``max_nfev``; ``factor`` the initial step bound's, scipy's 100).

    Raises
    ------
    ValueError
        If the residuals at ``x0`` are not all finite.
    """
    x = np.array(x0, dtype=np.float64)
    n = x.size
    r, aux = evaluate(x)
    if not np.all(np.isfinite(r)):
        raise ValueError("the residuals are not finite at x0")  # as scipy's least_squares
    nfev, njev, it, info = 1, 0, 1, 0
    fnorm = _norm(r)
    par, delta, xnorm, diag = 0.0, 0.0, 0.0, None
    while info == 0:
        J = jacobian(x, aux)
        njev += 1
        acnorm = np.sqrt(np.einsum("ij,ij->j", J, J))
        if it == 1:
            diag = np.where(acnorm == 0.0, 1.0, acnorm)
            xnorm = _norm(diag * x)
            delta = factor * xnorm if xnorm != 0.0 else factor
        Jr = np.empty((r.size, n + 1), order="F")  # [J | r]: its R is J's R beside Q^T r
        Jr[:, :n], Jr[:, n] = J, r
        Ra = lapack.dgeqrf(Jr, overwrite_a=1)[0]  # np.linalg.qr's Householder QR, without its set-up
        Rm, qtf = np.triu(Ra[:n, :n]), Ra[:n, n].copy()
        gnorm = 0.0
        if fnorm != 0.0:  # max |J^T r|_j / (|J_j| |r|)
            gnorm = float(np.max(np.abs(Rm.T @ (qtf / fnorm)) / np.where(acnorm == 0.0, np.inf, acnorm)))
        if gnorm <= gtol:
            info = 4
            break
        diag = np.maximum(diag, acnorm)
        svd = None
        gauss_newton, singular = lapack.dtrtrs(Rm, qtf)  # R^-1 Q^T r by back substitution
        gn_norm = math.inf if singular else _norm(diag * gauss_newton)  # singular: lmpar's rank-deficient step
        while True:
            if gn_norm - delta <= 0.1 * delta:  # lmpar's par 0: the Gauss-Newton step within 10 % of delta
                par, step = 0.0, -gauss_newton
            else:
                if svd is None:
                    U, sv, Vt = np.linalg.svd(Rm / diag)  # R D^-1 = U S V^T
                    svd = (sv, U.T @ qtf, Vt)
                sv, b, Vt = svd
                par, w = _lm_parameter(sv, b, delta, par)
                step = -(Vt.T @ w) / diag  # p = -D^-1 V w, (J^T J + par D^2) p = -J^T r
            x_new = x + step
            pnorm = _norm(diag * step)
            if it == 1:
                delta = min(delta, pnorm)
            r_new, aux_new = evaluate(x_new)
            nfev += 1
            fnorm1 = _norm(r_new)
            actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
            temp1 = _norm(Rm @ step) / fnorm
            temp2 = math.sqrt(par) * pnorm / fnorm
            prered = temp1 * temp1 + temp2 * temp2 / 0.5
            dirder = -(temp1 * temp1 + temp2 * temp2)
            ratio = actred / prered if prered != 0.0 else 0.0
            if ratio <= 0.25:
                temp = 0.5 if actred >= 0.0 else 0.5 * dirder / (dirder + 0.5 * actred)
                if 0.1 * fnorm1 >= fnorm or temp < 0.1:
                    temp = 0.1
                delta = temp * min(delta, pnorm / 0.1)
                par /= temp
            elif par == 0.0 or ratio >= 0.75:
                delta = pnorm / 0.5
                par *= 0.5
            if ratio >= 1e-4:  # the step is taken
                x, r, aux, fnorm = x_new, r_new, aux_new, fnorm1
                xnorm = _norm(diag * x)
                it += 1
            f_conv = abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0
            x_conv = delta <= xtol * xnorm
            info = 3 if f_conv and x_conv else 1 if f_conv else 2 if x_conv else 0
            if info == 0:  # lmder's order: a later test's code wins
                info = 5 if nfev >= max_nfev else 0
                if abs(actred) <= _EPS and prered <= _EPS and 0.5 * ratio <= 1.0:
                    info = 6
                if delta <= _EPS * xnorm:
                    info = 7
                if gnorm <= _EPS:
                    info = 8
            if info != 0 or ratio >= 1e-4:
                break
    return LMResult(x, r, aux, float(r @ r), nfev, njev, info)


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def _lm_parameter(sv: np.ndarray, b: np.ndarray, delta: float, par: float) -> tuple[float, np.ndarray]:
    """lmpar's ``(par, w)``: ``w = V^T D x`` of the step ``x = (J^T J + par D^2)^-1 J^T r`` in the
    right singular vectors of ``R D^-1 = U S V^T`` (``sv`` S, ``b = U^T Q^T r``: ``w = S b / (S^2
    + par)``), ``par`` 0 where the Gauss-Newton step lies within 10 % of ``delta``, else within
    10 % of ``|w| = delta`` (at most 10 Newton steps between lmpar's bounds)."""
    full = bool(sv[-1] > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(sv > 0.0, b / sv, 0.0)  # the Gauss-Newton step (rank-deficient: its minimum-norm part)
    dxnorm = _norm(w)
    fp = dxnorm - delta
    if fp <= 0.1 * delta:
        return 0.0, w
    parl = 0.0
    if full:
        q = w / dxnorm
        temp = _norm(q / sv)
        parl = fp / delta / temp / temp
    gnorm = _norm(sv * b)  # |D^-1 J^T r|
    paru = gnorm / delta
    if paru == 0.0:
        paru = _DWARF / min(delta, 0.1)
    par = min(max(par, parl), paru)
    if par == 0.0:
        par = gnorm / dxnorm
    s2 = sv * sv
    for k in range(1, 11):
        if par == 0.0:
            par = max(_DWARF, 0.001 * paru)
        w = sv * b / (s2 + par)
        dxnorm = _norm(w)
        temp, fp = fp, dxnorm - delta
        if abs(fp) <= 0.1 * delta or (parl == 0.0 and fp <= temp and temp < 0.0) or k == 10:
            break
        q = w / dxnorm
        temp = math.sqrt(float(q @ (q / (s2 + par))))
        parc = fp / delta / temp / temp
        if fp > 0.0:
            parl = max(parl, par)
        elif fp < 0.0:
            paru = min(paru, par)
        par = max(parl, par + parc)
    return par, w
