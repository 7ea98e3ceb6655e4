"""The ``"auto"`` choice's score test: whether a richer intrinsics model could fit better than ``f``.

At the training fit of ``f`` (a minimum) the problem is linearised with every intrinsic of
``full`` free (the priors and background points included, as the fits have them). Where the
richer model ``M`` frees intrinsics ``e`` beyond ``f``'s columns ``f``, its Gauss-Newton training
cost decrease beyond ``f``'s own is ``dC = 0.5 h_e^T (S_ee|f)^-1 h_e``, with ``S`` the
Schur-reduced normal matrix of the camera columns (the wand poses and points eliminated),
``S_ee|f = S_ee - S_ef S_ff^-1 S_fe`` and ``h_e = g_e - S_ef S_ff^-1 g_f`` (``g`` the reduced
gradient; ``g_f`` ~ 0 at ``f``'s minimum, where ``h_e = g_e`` and ``dC = 0.5 g_e^T [S_M^-1]_ee
g_e``, the Lagrange-multiplier form). Exact for a linear model. The statistic ``T = 2 dC / a``,
``a`` the loss's noise factor (``sigma^2`` for the linear loss, :func:`noise_factor`), is
chi-square with ``p = len(e)`` degrees of freedom where the extra intrinsics are truly zero.

References
----------
.. [1] Rao, "Large sample tests of statistical hypotheses concerning several parameters", 1948
   (the score test).
.. [2] Boos, "On generalized score tests", The American Statistician 46, 1992 (M-estimators).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from wandcal.calib.bundle_problem import MODELS, N_INTRINSICS, counted_errors, pack
from wandcal.calib.bundle_rounds import setup_problem
from wandcal.calib.bundle_solver import curvature_weights, linearize
from wandcal.calib.bundle_uncertainty import reduced_normal

__all__ = ["ScoreTest", "noise_factor", "score_test"]


@dataclass(frozen=True)
class ScoreTest:
    """The score test of each model richer than ``f`` at ``f``'s training fit.

    stats : ``{model: (T, p)}`` over every camera's extra intrinsics together; cameras :
    ``{model: (n_cams, 2)}`` each camera's own ``(T, p)`` (only its extra intrinsics freed, the
    others held; ``p`` 0 where the camera frees none); n_dof : the residuals less the parameters
    of ``f``'s fit; singular : the linearisation left an extra intrinsic undetermined (no test);
    own_decrease : the Gauss-Newton decrease left to ``f``'s own fit there, ``0.5 g_f^T S_ff^-1
    g_f`` (0 at its minimum; NaN where singular).
    """

    stats: dict
    cameras: dict
    n_dof: int
    singular: bool
    own_decrease: float = float("nan")

    def limit(self, p: int, k_sigma: float, min_gain: float) -> float:
        """The largest ``T`` of ``p`` extra parameters for which the richer model cannot lower
        the held-out variance by ``2 min_gain``: ``p + k_sigma sqrt(2 p)`` (pure noise, the chi-square's
        mean and ``k_sigma`` of its standard deviations) plus ``2 min_gain n_dof`` (a real effect
        that lowers the training sum of squares by that fraction of it)."""
        return p + k_sigma * np.sqrt(2.0 * p) + 2.0 * min_gain * self.n_dof

    def passes(self, k_sigma: float, min_gain: float) -> bool:
        """Every model's and every camera's ``T`` within its :meth:`limit`: no richer model can win."""
        if self.singular:
            return False
        every = list(self.stats.values()) + [tuple(r) for c in self.cameras.values() for r in c if r[1] > 0]
        return all(t <= self.limit(int(p), k_sigma, min_gain) for t, p in every)

    def summary(self, names, k_sigma: float, min_gain: float) -> dict:
        """``{model: {"chi2", "dof", "limit", "camera", "camera_chi2", "camera_dof", "camera_limit"}}``
        (``camera``: the one nearest its limit), JSON-ready."""
        out = {}
        for model, (t, p) in self.stats.items():
            cams = self.cameras[model]
            lim = np.array([self.limit(int(q), k_sigma, min_gain) for q in cams[:, 1]])
            k = int(np.argmax(np.where(cams[:, 1] > 0, cams[:, 0] - lim, -np.inf)))
            out[model] = dict(chi2=float(t), dof=int(p), limit=float(self.limit(int(p), k_sigma, min_gain)),
                              camera=names[k], camera_chi2=float(cams[k, 0]), camera_dof=int(cams[k, 1]),
                              camera_limit=float(lim[k]))
        return out


def noise_factor(loss: str, r: np.ndarray, f_scale: float, n_params: int) -> float:
    """``a = E[psi^2] / E[h]`` of the loss over the residuals ``r`` of a fit with ``n_params``
    parameters (``sum psi^2 / (m - n)`` over ``mean h``): the score ``g = J^T psi`` (``psi`` the
    gradient weights times the residuals) has covariance ``E[psi^2] J^T J`` and the normal matrix
    the linearisation builds is ``J^T diag(h) J ~ E[h] J^T J`` (``h`` its curvature weights,
    :func:`wandcal.calib.bundle_solver.curvature_weights`), so ``g^T S^-1 g / a`` is chi-square;
    ``sigma^2`` (``sum r^2 / (m - n)``) for the linear loss."""
    r = np.asarray(r, dtype=np.float64).ravel()
    dof = max(r.size - n_params, 1)
    w, h = curvature_weights(loss, r, f_scale)
    return float(np.sum((w * r) ** 2) / dof / np.mean(h))


def score_test(setup, fit, keep: np.ndarray) -> ScoreTest:
    """:class:`ScoreTest` at ``fit``, the training fit of ``f`` on the samples ``keep``, linearised
    with ``full``'s intrinsics free (the fits' loss, priors weighted for ``fit``'s noise)."""
    cfg = setup.config
    problem = setup_problem(setup, fit.state, MODELS[-1], keep, fit.sigma_px)
    ne = linearize(problem, pack(problem), cfg.loss, cfg.loss_scale_px)
    S, g = reduced_normal(problem, ne, gradient=True)
    r = counted_errors(fit.problem, fit.errors)
    r = np.concatenate([r, fit.point_errors]) if fit.point_errors.size else r
    a = noise_factor(cfg.loss, r, cfg.loss_scale_px, fit.problem.n_params)
    n_dof = int(r.size - fit.problem.n_params)
    cols = problem.cam_cols
    n_f = 6 + N_INTRINSICS[MODELS[0]]
    own = cols[:, :n_f][cols[:, :n_f] >= 0]
    extra = cols[:, n_f:]  # (n_cams, 7): the extra intrinsics' columns, -1 where held
    ex = extra[extra >= 0]
    where = np.full(S.shape[0], -1)
    where[ex] = np.arange(ex.size)
    try:
        L = scipy.linalg.cho_factor(S[np.ix_(own, own)])
        X = scipy.linalg.cho_solve(L, S[np.ix_(own, ex)])
        T = S[np.ix_(ex, ex)] - S[np.ix_(ex, own)] @ X  # S_ee|f
        h = g[ex] - X.T @ g[own]
        own_decrease = 0.5 * float(g[own] @ scipy.linalg.cho_solve(L, g[own]))

        def stat(sel: np.ndarray) -> float:
            i = where[sel]
            if i.size == 0:
                return 0.0
            return float(h[i] @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(T[np.ix_(i, i)]), h[i]) / a)

        stats, cameras = {}, {}
        for model in MODELS[1:]:
            n = N_INTRINSICS[model] - N_INTRINSICS[MODELS[0]]
            sub = extra[:, :n]
            stats[model] = (stat(sub[sub >= 0]), int(np.sum(sub >= 0)))
            cameras[model] = np.array([(stat(row[row >= 0]), int(np.sum(row >= 0))) for row in sub])
    except (np.linalg.LinAlgError, ValueError):
        return ScoreTest({}, {}, n_dof, True)
    return ScoreTest(stats, cameras, n_dof, False, own_decrease)
