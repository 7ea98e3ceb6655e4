"""Rounds of the bundle adjustment: solves, depth-flip re-seeding, rejection.

The machinery behind :func:`wandcal.calib.bundle.bundle_adjust` (see its module docstring for the
pipeline). Every function takes a :class:`Setup` (the observations in rig order, the wand,
the reference camera, the configuration) and returns new values; nothing is mutated. The
``"auto"`` model rule is :func:`wandcal.calib.bundle_auto.choose_model`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares

from wandcal.calib.bundle_problem import (MODELS, N_WAND, BundleProblem, BundleState, build_problem,
                                  counted_errors, jacobian, jacobian_blocks, jacobian_sparsity, pack, point_errors,
                                  rebased, reprojection_errors, residuals, state_from_x)
from wandcal.calib.bundle_solver import levenberg_marquardt, loss_value, robust_cost, samples_subproblem
from wandcal.calib.camera import Wand
from wandcal.calib.errors import CalibrationError
from wandcal.calib.observations import MARKERS
from wandcal.calib.points import BackgroundPoints
from wandcal.calib.priors import IntrinsicsPrior

if TYPE_CHECKING:
    from wandcal.calib.bundle import BundleConfig

log = logging.getLogger(__name__)

MAD_TO_SIGMA = 1.4826  # sigma of a Gaussian = 1.4826 * median |r|
# Wand-only solves (cameras fixed) stop here: by then all but a few ill-conditioned samples
# (nearly parallel rays) have converged to 1e-10, and those are within 1e-4 of their optimum.
WAND_ONLY_ITERATIONS = 30
# Relative cost decrease that ends a solve whose only use is a decision (model scores, which
# observations to reject): the decisions do not change below it.
LOOSE_FTOL = 1e-6
# A round whose flips touched at most this fraction of its samples, or whose repairs and
# rejections this fraction of its views (e.g. 1 view of 960,000 rejected by chance on the
# 48-camera ring), is followed by a solve
# to the full tolerance at once: so little moves that the next decisions are nearly always
# "nothing", and that solve is then the last (no separate polish). Measured on the 48 x 20,000
# ring from the paper's start: rounds of 4 + 1 + 1 joint steps became 4 + 2, the same minimum.
SMALL_CHANGE = 1e-3


@dataclass(frozen=True, eq=False)
class Setup:
    """What every solve shares: observations in rig order, the wand, the reference, the config.

    uv : (n_cams, n_samples, 3, 2) the observations (with the repaired A/C swaps once
    :func:`flag_outliers` has found any). marker_mask : (n_cams, n_samples, 3) bool, the markers
    that count (False: one marker of a view diagnosed off, the view's other markers staying; and
    B throughout for a 2-marker wand, which has none). intrinsics_prior : the known-intrinsics
    prior of every solve that frees the cameras (None: none). points : the background points in
    rig camera order (None: none), in every solve that frees the cameras; point_keep : (their
    n_observations,) bool, the observations in use (each point with none or at least two).
    scale_hold : ``(camera, axis)`` whose centre coordinate every solve holds (a single LED: the
    scale, :func:`wandcal.calib.bundle_problem.build_problem`), or None (the wand sets it).
    """

    names: tuple
    frames: np.ndarray
    uv: np.ndarray
    wand: Wand
    reference: int
    image_centers: np.ndarray
    widths: np.ndarray
    intrinsics0: np.ndarray
    config: BundleConfig
    marker_mask: np.ndarray
    intrinsics_prior: IntrinsicsPrior | None = None
    points: BackgroundPoints | None = None
    point_keep: np.ndarray | None = None
    scale_hold: tuple | None = None


@dataclass(frozen=True, eq=False)
class Fit:
    state: BundleState
    problem: BundleProblem
    x: np.ndarray
    errors: np.ndarray  # (n_obs, m, 2) px, the wand's m markers
    sigma_px: float
    costs: tuple
    summary: dict
    converged: bool
    point_errors: np.ndarray  # (n_point_obs, 2) px, the background points' (problem.pobs_* order)


def robust_sigma(err: np.ndarray) -> float:
    """``1.4826 median |r|`` over all coordinates (px)."""
    r = np.abs(np.asarray(err).ravel())
    return float(MAD_TO_SIGMA * np.median(r)) if r.size else float("nan")


def noise_sigma(err: np.ndarray, n_params: int) -> float:
    """Pixel-noise sigma from the residuals of a fit with ``n_params`` parameters.

    ``sum r^2 / (m - n)`` over the coordinates within 4 sigma (three passes, started from the
    MAD): the degrees-of-freedom correction is exact for the mean square, not for the median
    (a two-view wand sample keeps 7 of its 12 degrees of freedom, unevenly spread over the
    coordinates, so the MAD alone reads ~15 % low), and the 4-sigma cut drops outliers while
    biasing a Gaussian's variance by only 0.3 %.
    """
    r = np.asarray(err, dtype=np.float64).ravel()
    m = r.size
    if m == 0:
        return float("nan")
    keep = max(m - n_params, 1) / m
    s = robust_sigma(r) / np.sqrt(keep)
    for _ in range(3):
        inl = np.abs(r) <= 4.0 * s
        if s == 0 or not inl.any():
            break
        s = float(np.sqrt(np.sum(r[inl] ** 2) / (inl.sum() * keep)))
    return float(s)


def reject_threshold(cfg: BundleConfig, sigma_px: float, n_markers: int) -> float:
    """Marker error (px) above which an observation is flagged: ``max(k sigma, reject_floor_px)``.

    A Gaussian marker error of ``sigma`` per coordinate has a norm beyond ``k sigma`` with
    probability ``exp(-k^2 / 2)`` (Rayleigh), so over ``n_markers`` good markers
    ``n_markers exp(-k^2 / 2)`` are flagged on average; ``k`` is the smallest value that keeps this
    at ``config.reject_false_flags``, ``sqrt(2 ln(n_markers / reject_false_flags))``, and never
    below ``config.reject_k_sigma`` (5 sigma up to 134,000 markers at the default 0.5; 5.58
    sigma at 48 cameras x 20,000 samples, 2.9 million markers).
    """
    k = cfg.reject_k_sigma
    if n_markers > cfg.reject_false_flags:
        k = max(k, float(np.sqrt(2.0 * np.log(n_markers / cfg.reject_false_flags))))
    return max(k * sigma_px, cfg.reject_floor_px)


def prior_weight(setup: Setup, sigma_px: float) -> float:
    frac = setup.config.pp_prior_sigma_frac
    if frac == 0:
        return 0.0
    return float(sigma_px / (frac * np.median(setup.widths)))


def solve_scipy(problem: BundleProblem, x0: np.ndarray, cfg: BundleConfig, ftol: float):
    """:func:`scipy.optimize.least_squares` (trf, LSMR, ``x_scale="jac"``) on ``problem``.

    Its loss applies to the prior rows too (they stay in its quadratic zone). Returns the
    result, the cost after each Jacobian evaluation (one per accepted step with the analytic
    Jacobian; only the final cost with finite differences) and the initial cost.
    """
    costs = []

    def fun(x):
        return residuals(problem, x)

    kwargs = {}
    if cfg.jacobian == "analytic":
        def jac(x):
            costs.append(robust_cost(cfg.loss, residuals(problem, x), cfg.loss_scale_px))
            return jacobian(problem, x)
    else:
        jac = cfg.jacobian
        kwargs["jac_sparsity"] = jacobian_sparsity(problem)
    initial_cost = robust_cost(cfg.loss, fun(x0), cfg.loss_scale_px)
    res = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", loss=cfg.loss, f_scale=cfg.loss_scale_px,
                        tr_solver="lsmr", ftol=ftol, xtol=cfg.xtol, gtol=cfg.gtol, max_nfev=cfg.max_nfev,
                        **kwargs)
    if cfg.jacobian != "analytic":
        costs.append(float(res.cost))
    return res, costs, initial_cost


def setup_problem(setup: Setup, state: BundleState, model: str, keep: np.ndarray, sigma_px: float,
                  fix_cameras: bool = False) -> BundleProblem:
    """The problem :func:`solve` solves: the observations ``keep`` of ``setup`` at ``state``, the
    cameras' ``model`` free (none with ``fix_cameras``), the priors weighted for ``sigma_px``."""
    return build_problem(state, model, setup.reference, keep, setup.uv, setup.wand,
                         fix_cameras=fix_cameras, image_centers=setup.image_centers,
                         prior_weight=prior_weight(setup, sigma_px), marker_mask=setup.marker_mask,
                         marker_radius_mm=0.5 * setup.config.marker_diameter_mm,
                         intrinsics_prior=setup.intrinsics_prior, prior_noise_px=sigma_px,
                         points=setup.points, point_keep=setup.point_keep, scale_hold=setup.scale_hold)


def solve(setup: Setup, state: BundleState, model: str, keep: np.ndarray, sigma_px: float, *,
           fix_cameras: bool = False, ftol: float | None = None, max_iterations: int | None = None) -> Fit:
    """One least-squares solve of the observations ``keep`` from ``state``."""
    cfg = setup.config
    problem = setup_problem(setup, state, model, keep, sigma_px, fix_cameras)
    x0 = pack(problem)
    if cfg.solver == "schur" or fix_cameras:
        n_max = min(cfg.max_iterations, WAND_ONLY_ITERATIONS) if fix_cameras else cfg.max_iterations
        if max_iterations is not None:
            n_max = min(n_max, max_iterations)
        res = levenberg_marquardt(problem, x0, cfg.loss, cfg.loss_scale_px, cfg.ftol if ftol is None else ftol,
                                  cfg.xtol, n_max)
        costs, initial_cost, n_it = list(res.costs), res.costs[0], res.n_iterations
    else:
        res, costs, initial_cost = solve_scipy(problem, x0, cfg, cfg.ftol if ftol is None else ftol)
        n_it = int(res.nfev)
    new_state = state_from_x(problem, res.x)
    # re-base at the solution (updates zero) for the error and covariance evaluations; the
    # solver's own errors at its solution are those of the re-based state (to rounding)
    problem = rebased(problem, new_state)
    x = pack(problem)
    kept = getattr(res, "errors", None)
    err = reprojection_errors(problem, x) if kept is None else kept
    perr = point_errors(problem, x) if kept is None else res.point_errors
    counted = counted_errors(problem, err)
    # one pixel-noise model for the wand markers and the background points
    sigma = noise_sigma(np.concatenate([counted, perr]) if perr.size else counted, problem.n_params)
    summary = dict(model=model, initial_cost=float(initial_cost), cost=float(res.cost), n_iterations=int(n_it),
                   n_observations=problem.n_obs, sigma_px=float(sigma), status=int(res.status))
    if setup.points is not None and not fix_cameras:
        summary["n_point_observations"] = problem.n_point_obs
    log.debug("bundle solve %s (%s): cost %.6g -> %.6g in %d evaluations, sigma %.3f px, status %d", model,
              "wand only" if fix_cameras else "all", initial_cost, res.cost, n_it, summary["sigma_px"], res.status)
    return Fit(new_state, problem, x, err, summary["sigma_px"], tuple(costs), summary, res.status > 0, perr)


# What a badly fitted sample's diagnosis may find, in the order it is preferred (the first keeps
# the most data): nothing wrong once refitted, one view's A and C labels exchanged (repaired),
# one marker of one view off (that marker is masked, the view's other two stay), one view off.
CAUSES = ("refit", "swapped", "marker", "observation")


def depth_flip(directions: np.ndarray, centers: np.ndarray, keep: np.ndarray, camera_centers: np.ndarray) -> np.ndarray:
    """Depth-flipped wand directions (n, 3) of ``n`` samples (see :func:`reseed_flipped`).

    ``d`` is reflected in the plane normal to the viewing ray ``v``, ``d' = d - 2 (d . v) v``,
    ``v`` the unit vector from the mean centre of the cameras that see the sample (``keep``
    (n_cams, n) bool; ``camera_centers`` (n_cams, 3) mm) to its wand centre ``centers`` (n, 3).
    """
    eyes = (keep.T.astype(np.float64) @ camera_centers) / keep.sum(axis=0)[:, None]
    v = centers - eyes
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    d = directions - 2.0 * np.sum(directions * v, axis=1, keepdims=True) * v
    return d / np.linalg.norm(d, axis=1, keepdims=True)


FIT_QUIET_STEPS = 3
"""Steps in a row without a gain that end one sample's fit in :func:`fit_wand_masked`."""
FIT_QUIET_GAIN = 1e-12
"""Relative cost decrease below which a step of :func:`fit_wand_masked` counts as no gain.
Measured on a 24-camera ring x 1000 samples with 20 corrupted views (one marker 15 px off, or A
and C exchanged): the diagnoses and the rig were the same as with all 30 steps for every
hypothesis, in well under half the fits' time."""


def fit_wand_masked(setup: Setup, state: BundleState, keep: np.ndarray, uv: np.ndarray, marker_mask: np.ndarray,
                    centers: np.ndarray, directions: np.ndarray,
                    n_iterations: int = WAND_ONLY_ITERATIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares wand poses of independent samples, cameras fixed, some markers left out.

    Parameters
    ----------
    setup : Setup
    state : BundleState
        Cameras (held fixed); its samples are not used.
    keep : (n_cams, n_h) bool
        Views of each of the ``n_h`` samples (each needs at least one).
    uv : (n_cams, n_h, 3, 2) float
        Their A, B, C pixels.
    marker_mask : (n_cams, n_h, 3) bool
        Markers that count (False: left out of the fit and of the errors).
    centers, directions : (n_h, 3)
        Starting A->C midpoints (mm) and unit directions.

    Returns
    -------
    cost : (n_h,) sum of squared errors (px^2) over the counted markers.
    worst : (n_h,) largest counted marker error (px).
    centers, directions : (n_h, 3) the fitted poses.

    Notes
    -----
    Up to ``n_iterations`` Levenberg-Marquardt steps with one 5x5 system per sample, each kept
    only where it lowers that sample's cost (plain least squares: each sample is one hypothesis
    about which data are sound, so what remains should be noise). A sample whose cost has not
    fallen by more than :data:`FIT_QUIET_GAIN` (relative) in :data:`FIT_QUIET_STEPS` steps in a
    row is done: the steps after that only linearise the samples still moving.
    """
    st = BundleState(state.R, state.C, state.intrinsics, state.aspect, centers, directions, fisheye=state.fisheye)
    p = build_problem(st, MODELS[0], setup.reference, keep, uv, setup.wand, fix_cameras=True,
                      marker_mask=marker_mask, marker_radius_mm=0.5 * setup.config.marker_diameter_mm)
    n_h = p.sample_index.size

    def starts_of(q):
        return np.flatnonzero(np.r_[True, q.obs_sample[1:] != q.obs_sample[:-1]])

    def cost_of(q, x, starts):  # masked markers have zero errors and zero derivatives
        err = reprojection_errors(q, x).reshape(-1, 2 * q.markers_per_view)
        return np.add.reduceat(np.sum(err**2, axis=1), starts)

    starts = starts_of(p)
    x = pack(p)  # the samples' five columns each (no camera is free)
    xw = x.reshape(-1, N_WAND)
    cost = cost_of(p, x, starts)
    lam = np.full(n_h, 1e-3)
    quiet = np.zeros(n_h, dtype=np.int64)
    for _ in range(n_iterations):
        idx = np.flatnonzero(quiet < FIT_QUIET_STEPS)  # the hypotheses still moving
        if idx.size == 0:
            break
        sub = p if idx.size == n_h else samples_subproblem(p, idx)
        st_s = starts if idx.size == n_h else starts_of(sub)
        xs = xw[idx].ravel()
        err, _, Jw = jacobian_blocks(sub, xs)
        H = np.add.reduceat(np.einsum("nri,nrj->nij", Jw, Jw), st_s, axis=0)
        g = np.add.reduceat(np.einsum("nri,nr->ni", Jw, err), st_s, axis=0)
        diag = np.einsum("nii->ni", H)
        A = H + (lam[idx, None] * diag + 1e-12 * (1.0 + diag))[:, :, None] * np.eye(N_WAND)
        step = -np.linalg.solve(A, g[:, :, None])[:, :, 0]
        x_new = xs + step.ravel()
        new = cost_of(sub, x_new, st_s)
        old = cost[idx]
        ok = new < old
        xw[idx[ok]] = x_new.reshape(-1, N_WAND)[ok]
        cost[idx] = np.where(ok, new, old)
        lam[idx] = np.where(ok, lam[idx] * 0.3, lam[idx] * 10.0)
        still = np.where(ok, old - new, 0.0) <= FIT_QUIET_GAIN * cost[idx]
        quiet[idx] = np.where(still, quiet[idx] + 1, 0)
    fitted = state_from_x(p, x)
    e = np.linalg.norm(reprojection_errors(p, x), axis=2)
    worst = np.maximum.reduceat(e.max(axis=1), starts)
    return cost, worst, fitted.centers[p.sample_index], fitted.directions[p.sample_index]


def diagnose_samples(setup: Setup, uv: np.ndarray, state: BundleState, keep: np.ndarray, samples: np.ndarray,
                     threshold_px: float) -> list:
    """Find what is wrong with each badly fitted sample by refitting it under each hypothesis.

    For every sample of ``samples`` (its kept views ``V``) the wand pose is refitted with the
    cameras fixed (:func:`fit_wand_masked`, from the current pose, its reverse and both depth
    flips: a corrupted view may have pulled the sample into a wrong basin) under each
    hypothesis: nothing wrong (``"refit"``); view ``k``'s A and C exchanged (``"swapped"``: an
    A/C swap is a correct image of the wand with its ends' labels exchanged, so the swapped
    ordering fits as well as a clean view); marker ``i`` of view ``k`` off (``"marker"``: that
    marker left out, for each marker ``setup.marker_mask`` still counts; 3-marker wands only: a
    2-marker view with one end off has no two markers left, so it is a view off); view ``k`` off
    (``"observation"``: left out; only with ``|V| >= 3``, as one view alone always fits).
    Markers already masked stay out of every hypothesis. A hypothesis holds when every marker
    it keeps is within ``threshold_px``. The first cause of :data:`CAUSES` that holds for exactly one camera
    (or ``"refit"``) is the diagnosis; the lowest cost decides among its hypotheses of that
    camera. Two cameras with the same cause would be ambiguous (a two-view sample with one bad
    view can fit either way when the ends are near each other in the image): no diagnosis. One
    case is not: a 2-marker wand's two-view sample whose ends are exchanged in one view, where
    exchanging either view gives the same wand (its ends look alike, so which one is A is a
    convention); the second view (rig order) is repaired.

    Returns one ``(sample, cause, camera, marker, center, direction)`` per diagnosed sample
    (``camera`` -1 for ``"refit"``, ``marker`` -1 unless ``"marker"``; ``center``,
    ``direction`` the pose under the diagnosis).
    """
    markers = setup.marker_mask
    hyps = []  # (sample, cause, camera, marker)
    for s in samples:
        views = np.flatnonzero(keep[:, s])
        hyps.append((s, "refit", -1, -1))
        for k in views:
            if setup.wand.n_markers >= 2:  # a single point has no ends to exchange
                hyps.append((s, "swapped", k, -1))
            if setup.wand.n_markers == 3:
                hyps += [(s, "marker", k, i) for i in np.flatnonzero(markers[k, s])]
            if views.size >= 3:
                hyps.append((s, "observation", k, -1))
    n_h = len(hyps)
    if n_h == 0:
        return []
    hs = np.array([h[0] for h in hyps])
    h_keep = keep[:, hs].copy()
    h_uv = uv[:, hs].copy()
    h_mask = markers[:, hs].copy()
    for j, (_, cause, k, i) in enumerate(hyps):
        if cause == "swapped":
            h_uv[k, j] = h_uv[k, j, ::-1]
            h_mask[k, j] = h_mask[k, j, ::-1]
        elif cause == "marker":
            h_mask[k, j, i] = False
        elif cause == "observation":
            h_keep[k, j] = False
    c0, d0 = state.centers[hs], state.directions[hs]
    starts = [(c0, d0), (c0, -d0), (c0, depth_flip(d0, c0, h_keep, state.C)),
              (c0, depth_flip(-d0, c0, h_keep, state.C))]
    n_s = len(starts)
    cost, worst, cen, dirs = fit_wand_masked(
        setup, state, np.tile(h_keep, (1, n_s)), np.tile(h_uv, (1, n_s, 1, 1)), np.tile(h_mask, (1, n_s, 1)),
        np.concatenate([c for c, _ in starts]), np.concatenate([d for _, d in starts]))
    best = np.argmin(cost.reshape(n_s, n_h), axis=0)
    pick = best * n_h + np.arange(n_h)
    cost, worst, cen, dirs = cost[pick], worst[pick], cen[pick], dirs[pick]
    holds = worst <= threshold_px
    out = []
    for s in samples:
        idx = np.flatnonzero(hs == s)
        for cause in CAUSES:
            cand = [j for j in idx if hyps[j][1] == cause and holds[j]]
            if not cand:
                continue
            cams = {hyps[j][2] for j in cand}
            if cause == "swapped" and setup.wand.n_markers == 2 and len(cams) == 2 and keep[:, s].sum() == 2:
                cand = [j for j in cand if hyps[j][2] == max(cams)]  # either exchange gives the same wand
            elif len(cams) > 1:
                break  # two cameras explain it equally: ambiguous
            j = min(cand, key=lambda j: cost[j])
            out.append((s, cause, hyps[j][2], hyps[j][3], cen[j], dirs[j]))
            break
    return out


def flag_outliers(setup: Setup, fit: Fit, keep: np.ndarray, round_no: int) -> tuple:
    """New rejections and repairs after a solve.

    Observations whose worst counted marker error exceeds :func:`reject_threshold` mark their
    samples as badly fitted; :func:`diagnose_samples` looks for the cause in each. A sample that
    fits once refitted keeps all its views; an A/C-swapped view is repaired (its A and C
    exchanged in ``uv``) and kept, listed as ``"swapped"`` (on a 2-marker wand's two-view sample
    with ``or_camera``, the other view, whose exchange would have given the same wand); a view with one marker off
    (``"marker"``, the marker named) loses that marker alone (masked in ``marker_mask``; the
    view goes only if fewer than two of its markers are left); a view off as a whole
    (``"observation"``) is dropped alone. Samples without a diagnosis lose their views over the
    threshold. Where a sample is left with fewer than two views, the rest go too (``"sample"``).
    The diagnosed samples start the next solve from their refitted poses.

    Returns ``(keep, records, uv, marker_mask, state)``: the updated views, one record per
    rejected or repaired view, ``setup.uv`` with the repairs applied, ``setup.marker_mask``
    with the masked markers, and the state with the diagnosed samples' poses.
    """
    p, cfg, names, frames = fit.problem, setup.config, setup.names, setup.frames
    uv, markers, st = setup.uv, setup.marker_mask, fit.state
    worst = np.linalg.norm(fit.errors, axis=2).max(axis=1)  # (n_obs,) px; 0 for masked markers
    thr = reject_threshold(cfg, fit.sigma_px, p.n_markers + p.n_point_obs)
    bad = worst > thr
    if not bad.any():
        return keep, [], uv, markers, st
    keep, uv, markers = keep.copy(), uv.copy(), markers.copy()
    worst_view = np.zeros(keep.shape)
    worst_view[p.obs_cam, p.sample_index[p.obs_sample]] = worst
    bad_samples = p.sample_index[np.unique(p.obs_sample[bad])]
    records = []

    def record(k, s, reason, **extra):
        records.append(dict(camera=names[k], frame=int(frames[s]), residual_px=float(worst_view[k, s]),
                            reason=reason, threshold_px=float(thr), round=round_no, **extra))

    centers, directions = st.centers.copy(), st.directions.copy()
    diagnosed = {}
    for s, cause, k, i, c, d in diagnose_samples(setup, uv, st, keep, bad_samples, thr):
        diagnosed[s] = cause
        centers[s], directions[s] = c, d
        if cause == "swapped":
            uv[k, s] = uv[k, s, ::-1]
            markers[k, s] = markers[k, s, ::-1]
            views = np.flatnonzero(keep[:, s])
            if setup.wand.n_markers == 2 and views.size == 2:  # the other view's exchange: the same wand
                record(k, s, "swapped", or_camera=names[int(views[views != k][0])])
            else:
                record(k, s, "swapped")
        elif cause == "marker":
            markers[k, s, i] = False
            keep[k, s] = markers[k, s].sum() >= 2
            record(k, s, "marker", marker=MARKERS[i])
        elif cause == "observation":
            keep[k, s] = False
            record(k, s, "observation")
    for s in bad_samples:
        if s in diagnosed:
            continue
        for k in np.flatnonzero(keep[:, s] & (worst_view[:, s] > thr)):
            keep[k, s] = False
            record(k, s, "observation")
    for s in bad_samples:
        if 0 < keep[:, s].sum() < 2:
            for k in np.flatnonzero(keep[:, s]):
                keep[k, s] = False
                record(k, s, "sample")
    n_causes = {c: sum(1 for v in diagnosed.values() if v == c) for c in CAUSES}
    log.info("bundle round %d: %d badly fitted samples; diagnosed %s; %d without a diagnosis", round_no,
             bad_samples.size, ", ".join(f"{n} {c}" for c, n in n_causes.items() if n),
             bad_samples.size - len(diagnosed))
    return keep, records, uv, markers, replace(st, centers=centers, directions=directions)


def flag_point_outliers(setup: Setup, fit: Fit, round_no: int) -> tuple:
    """New rejections of background-point observations after a solve.

    The threshold is the wand's (:func:`reject_threshold` over the wand markers and the point
    observations together). Of each point's observations over it, the worst alone is rejected
    (``"observation"``) in this round: one bad view pulls its point, so the point's other views
    may be over the threshold only through it, and the next round judges them again. A point
    left with fewer than two views loses the rest (``"point"``). Records: ``camera``, ``point``
    (its id), ``residual_px``, ``reason``, ``threshold_px``, ``round``. Returns
    ``(point_keep, records)``.
    """
    p, pts = fit.problem, setup.points
    if p.n_point_obs == 0:
        return setup.point_keep, []
    thr = reject_threshold(setup.config, fit.sigma_px, p.n_markers + p.n_point_obs)
    err = np.linalg.norm(fit.point_errors, axis=1)
    bad = np.flatnonzero(err > thr)
    if bad.size == 0:
        return setup.point_keep, []
    keep = setup.point_keep.copy()
    residual = np.zeros(pts.n_observations)
    residual[p.pobs_index] = err
    records = []

    def record(i, reason):
        records.append(dict(camera=setup.names[int(pts.cam[i])], point=pts.point_ids[int(pts.point[i])],
                            residual_px=float(residual[i]), reason=reason, threshold_px=float(thr), round=round_no))

    worst = {}
    for j in bad:  # the worst flagged view of each point
        q = int(p.pobs_point[j])
        if q not in worst or err[j] > err[worst[q]]:
            worst[q] = j
    for j in sorted(worst.values()):
        i = int(p.pobs_index[j])
        keep[i] = False
        record(i, "observation")
    views = pts.views_per_point(keep)
    for i in np.flatnonzero(keep & (views[pts.point] < 2)):
        keep[i] = False
        record(i, "point")
    log.info("bundle round %d: rejected %d background-point observations (threshold %.2f px)", round_no,
             len(records), thr)
    return keep, records


def reseed_flipped(setup: Setup, fit: Fit, keep: np.ndarray, model: str, tried: np.ndarray) -> tuple:
    """Try the depth-flipped pose for every badly fitted sample; keep it where it fits better.

    A wand seen by nearly parallel rays (two cameras with a short baseline) has two poses that
    project almost alike: tilted towards or away from the cameras. Triangulation may start in
    the wrong one, and a solve then stops there with errors of a few px. The other is the
    direction reflected in the plane normal to the viewing ray (:func:`depth_flip`). The
    samples (not yet ``tried``) whose worst marker error exceeds the rejection threshold get a
    wand-only solve from there, cameras fixed, and the flipped pose replaces the old one if
    its robust cost is lower by more than 20 %. Returns ``(state, n_adopted, tried)``.
    """
    cfg, p, st = setup.config, fit.problem, fit.state
    thr = reject_threshold(cfg, fit.sigma_px, p.n_markers + p.n_point_obs)
    worst = np.linalg.norm(fit.errors, axis=2).max(axis=1)
    bad_local = np.unique(p.obs_sample[worst > thr])
    bad = p.sample_index[bad_local]
    fresh = ~tried[bad]
    bad, bad_local = bad[fresh], bad_local[fresh]
    tried = tried.copy()
    tried[bad] = True
    if bad.size == 0:
        return st, 0, tried
    sub = np.zeros_like(keep)
    sub[:, bad] = keep[:, bad]
    dirs = st.directions.copy()
    dirs[bad] = depth_flip(st.directions[bad], st.centers[bad], sub[:, bad], st.C)
    flipped = solve(setup, replace(st, directions=dirs), model, sub,
                     fit.sigma_px, fix_cameras=True)

    def per_sample_cost(err, obs_sample, n):
        c = cfg.loss_scale_px
        rho = loss_value(cfg.loss, (err.reshape(err.shape[0], -1) / c) ** 2)
        return np.bincount(obs_sample, weights=0.5 * c**2 * rho.sum(axis=1), minlength=n)

    old_cost = per_sample_cost(fit.errors, p.obs_sample, p.sample_index.size)[bad_local]
    fp = flipped.problem  # its samples are ``bad`` in increasing order, as is ``bad`` itself
    new_cost = per_sample_cost(flipped.errors, fp.obs_sample, fp.sample_index.size)
    # a real flip out of a wrong basin cuts the cost several-fold; the 20 % margin keeps the
    # re-fit's small gain over a loosely converged joint solve from counting as one
    better = new_cost < 0.8 * old_cost
    centers, dirs = st.centers.copy(), st.directions.copy()
    take = bad[better]
    centers[take], dirs[take] = flipped.state.centers[take], flipped.state.directions[take]
    if take.size:
        log.info("bundle: %d of %d badly fitted samples moved to their depth-flipped pose", take.size, bad.size)
    return replace(st, centers=centers, directions=dirs), int(take.size), tried


def check_coverage(keep: np.ndarray, names, cfg: BundleConfig, what: str) -> None:
    n = keep.sum(axis=1)
    weak = [f"{names[k]} ({n[k]})" for k in range(len(names)) if n[k] < cfg.min_samples_per_camera]
    if weak:
        raise CalibrationError(
            f"{what}: cameras {', '.join(weak)} see fewer than {cfg.min_samples_per_camera} wand samples that "
            "another camera also sees: wave the wand where they overlap the other cameras")


@dataclass(frozen=True, eq=False)
class Rounds:
    fit: Fit
    state: BundleState
    sigma_px: float
    keep: np.ndarray
    rejected: list
    rounds: list
    costs: list
    converged: bool
    uv: np.ndarray  # the observations with the repaired (A/C-swapped) views exchanged back
    marker_mask: np.ndarray  # (n_cams, n_samples, 3) the markers that count
    point_keep: np.ndarray | None  # the background-point observations kept
    rejected_points: list  # flag_point_outliers' records


def run_rounds(setup: Setup, state: BundleState, model: str, keep: np.ndarray, sigma: float) -> Rounds:
    """Solve, re-seed depth-flipped samples, reject, re-solve, until nothing changes; then polish.

    Rounds that only prepare a decision (flip, reject, re-weight the pp prior) stop at
    ``LOOSE_FTOL``; the last one, after which nothing changed, converges to ``config.ftol``. After
    a round that changed at most ``SMALL_CHANGE`` of its samples (flips) or views the next solve converges to
    ``config.ftol`` at once, and if nothing changes after it, it is the last.
    Views repaired by :func:`flag_outliers` are solved with their repaired pixels from then on
    (``Rounds.uv``), markers it masks stay out (``Rounds.marker_mask``); ``setup`` itself is
    not changed.
    """
    config = setup.config
    rounds, costs, rejected, rejected_points = [], [], [], []
    converged = True
    tried = np.zeros(keep.shape[1], dtype=bool)
    round_no, polish, tight = 0, False, False
    while True:
        round_no += 1
        last = polish or round_no >= config.max_rounds
        tight = tight or last  # this solve converges to config.ftol
        fit = None  # the previous round's problem and errors go before this solve (~150 MB at 960,000 views)
        fit = solve(setup, state, model, keep, sigma, ftol=config.ftol if tight else max(config.ftol, LOOSE_FTOL))
        # the priors' weights came from the previous noise estimate: re-solve if it was stale
        stale = (fit.problem.n_prior_rows > 0
                 and not 0.5 <= sigma / max(fit.sigma_px, 1e-12 * config.loss_scale_px) <= 2.0)
        state, sigma = fit.state, fit.sigma_px
        costs.extend(fit.costs)
        converged &= fit.converged
        summary = dict(fit.summary, round=round_no, n_rejected=0, n_flipped=0)
        if setup.points is not None:
            summary["n_rejected_points"] = 0
        rounds.append(summary)
        if last:
            break
        state, n_flipped, tried = reseed_flipped(setup, fit, keep, model, tried)
        summary["n_flipped"] = n_flipped
        if n_flipped:
            tight = n_flipped <= SMALL_CHANGE * fit.problem.sample_index.size
            continue  # re-solve with the new poses before judging the samples
        if config.reject:
            keep, new, uv, markers, state = flag_outliers(setup, fit, keep, round_no)
            point_keep, new_points = flag_point_outliers(setup, fit, round_no)
            setup = replace(setup, uv=uv, marker_mask=markers, point_keep=point_keep)
            keep &= (keep.sum(axis=0) >= 2)[None, :]
            summary["n_rejected"] = len(new)
            if setup.points is not None:
                summary["n_rejected_points"] = len(new_points)
            rejected.extend(new)
            rejected_points.extend(new_points)
            if new:
                log.info("bundle round %d: rejected or repaired %d observations (threshold %.2f px)", round_no,
                         len(new), new[0]["threshold_px"])
                check_coverage(keep, setup.names, config, f"bundle adjustment after rejection round {round_no}")
            if new or new_points:
                tight = len(new) + len(new_points) <= SMALL_CHANGE * (fit.problem.n_obs + fit.problem.n_point_obs)
                continue
        if tight and not stale:
            break  # converged to config.ftol, and nothing changed after it
        polish = not stale
    return Rounds(fit, state, sigma, keep, rejected, rounds, costs, converged, setup.uv, setup.marker_mask,
                  setup.point_keep, rejected_points)
