"""Global bundle adjustment of a wand-calibrated rig: all cameras and wand poses at once.

The paper (Fu, Quan, Cai) refines each camera pair alone and chains the pairs over the view
graph, so errors grow along each path. Here every camera's pose and intrinsics and every wand
sample's pose (5 dof: A->C midpoint and direction, with ``|AB|`` and ``|BC|`` fixed, which also
fixes the scale) are refined together by minimising the reprojection error in pixels of every
observed marker, started from the paper's rig (:func:`calib.paper.calibrate_paper`). The
reference camera's pose is held fixed: it is the world gauge.

Pipeline of :func:`bundle_adjust`:

1. Wand poses from the initial rig (:mod:`calib.bundle_init`: the best of the DLT
   triangulation and each camera's own 1-D-object pose), then refined with the cameras fixed.
2. Intrinsics model (``config.intrinsics``): ``"f"`` (one focal, the rest as in the initial
   rig: the paper's model), ``"f+pp"``, ``"f+pp+k2"`` (radial k1, k2), ``"full"`` (+ p1, p2,
   k3), or ``"auto"``: fit them in that order on 80 % of the samples, each from the previous
   one's solution, re-fit the held-out samples' wand poses with the cameras fixed, and keep a
   more complex model only if its held-out noise sigma is lower than the best simpler one's by
   more than ``auto_margin`` (2 %) (``_choose_model``). If the rounds below reject anything,
   the choice is made again without the rejected views (outliers pull richer models more), and
   a changed choice restarts the rounds from all the data.
3. Rounds (``_rounds``): solve (robust loss); samples still badly fitted get their
   depth-flipped pose tried (``_reseed_flipped``); observations whose worst marker error
   exceeds ``max(reject_k_sigma * sigma, reject_floor_px)`` are flagged, with ``sigma`` the
   robust noise estimate (``_noise_sigma``); a flagged observation is dropped alone if its
   sample keeps two good cameras, else the whole sample is dropped; re-solve until nothing
   changes (at most ``max_rounds``), then polish to full tolerance. Rejected observations are
   not re-admitted.
4. Standard deviations of every camera's parameters from the Jacobian at the optimum
   (:mod:`calib.bundle_uncertainty`).

The solver is :func:`calib.bundle_solver.levenberg_marquardt` (sparse LM with the Schur
complement), or :func:`scipy.optimize.least_squares` (``solver="scipy"``).

References
----------
.. [1] Fu, Quan, Cai, "Multi-camera calibration based on a freely moving one-dimensional
   object" (its cost (6) is the pairwise refinement this replaces).
.. [2] Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment - a modern synthesis", 2000.
.. [3] Hartley & Zisserman, sec. 18.1 (bundle adjustment) and A6.3 (sparse LM).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from calib.bundle_problem import (INTRINSIC_NAMES, MODELS, N_INTRINSICS, BundleProblem, BundleState, build_problem,
                                  jacobian, jacobian_sparsity, pack, reprojection_errors, residuals,
                                  state_from_x)
from calib.bundle_init import initial_wand_poses
from calib.bundle_solver import LOSSES, levenberg_marquardt, robust_cost
from calib.bundle_uncertainty import camera_covariance, residual_variance
from calib.camera import Camera, Intrinsics, Rig, Wand
from calib.checks import check_positive
from calib.errors import CalibrationError
from calib.observations import WandObservations

log = logging.getLogger(__name__)

MAD_TO_SIGMA = 1.4826  # sigma of a Gaussian = 1.4826 * median |r|
JACOBIANS = ("analytic", "2-point", "3-point")
SOLVERS = ("schur", "scipy")
# Wand-only solves (cameras fixed) stop here: by then all but a few ill-conditioned samples
# (nearly parallel rays) have converged to 1e-10, and those are within 1e-4 of their optimum.
WAND_ONLY_ITERATIONS = 30
# Relative cost decrease that ends a solve whose only use is a decision (model scores, which
# observations to reject): the decisions do not change below it.
LOOSE_FTOL = 1e-6


@dataclass(frozen=True)
class BundleConfig:
    """Settings of :func:`bundle_adjust` (units in the names; defaults suit 0.1-2 px noise).

    intrinsics : ``"auto"`` or one of ``"f"``, ``"f+pp"``, ``"f+pp+k2"``, ``"full"``.
    loss, loss_scale_px : robust loss of :func:`scipy.optimize.least_squares` and its scale
        (``f_scale``) in pixels, applied to every residual coordinate.
    reject : run rejection rounds. max_rounds : solves at most (>= 1).
    reject_k_sigma, reject_floor_px : an observation is flagged when its worst marker error
        exceeds ``max(reject_k_sigma * sigma, reject_floor_px)``; ``sigma`` is the solve's robust
        noise estimate (``_noise_sigma``). At 5 sigma a Gaussian marker error is flagged with
        probability ``exp(-12.5) = 4e-6``.
    pp_prior_sigma_frac : principal-point prior sigma as a fraction of the image width (0 = no
        prior); applies to models that free pp. The prior row is ``(cx - cx0) sigma / sigma_pp``
        with ``sigma`` the current pixel-noise estimate, a Gaussian prior of ``sigma_pp`` px.
    holdout_fraction, auto_margin : ``"auto"``: share of samples held out, and the relative
        held-out improvement a more complex model must bring.
    solver : ``"schur"`` (:func:`calib.bundle_solver.levenberg_marquardt`: exact sparse steps by
        the Schur complement) or ``"scipy"`` (:func:`scipy.optimize.least_squares`, ``trf``,
        ``x_scale="jac"``, LSMR steps: slower to converge, kept as a cross-check).
    jacobian : ``"scipy"`` only: ``"analytic"``, or finite differences ``"2-point"``/``"3-point"``
        over the sparsity pattern (``jac_sparsity``).
    ftol, xtol : relative cost decrease and relative step size that end a solve.
    gtol, max_nfev : ``"scipy"`` only: least_squares' gradient tolerance and evaluation limit.
    max_iterations : ``"schur"`` only: accepted steps per solve at most.
    min_samples_per_camera : a camera must keep this many observed samples.
    seed : seeds the held-out split.
    """

    intrinsics: str = "auto"
    loss: str = "soft_l1"
    loss_scale_px: float = 1.0
    reject: bool = True
    max_rounds: int = 5
    reject_k_sigma: float = 5.0
    reject_floor_px: float = 2.0
    pp_prior_sigma_frac: float = 0.05
    holdout_fraction: float = 0.2
    auto_margin: float = 0.02
    solver: str = "schur"
    jacobian: str = "analytic"
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    max_nfev: int = 200
    max_iterations: int = 100
    min_samples_per_camera: int = 5
    seed: int = 0

    def __post_init__(self):
        if self.intrinsics != "auto" and self.intrinsics not in MODELS:
            raise ValueError(f"intrinsics must be 'auto' or one of {', '.join(MODELS)}, got {self.intrinsics!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if self.jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {', '.join(JACOBIANS)}, got {self.jacobian!r}")
        for name in ("loss_scale_px", "reject_k_sigma", "ftol", "xtol", "gtol"):
            check_positive(getattr(self, name), name)
        if not isinstance(self.reject, bool):
            raise ValueError(f"reject must be True or False, got {self.reject!r}")
        for name, lo in (("max_rounds", 1), ("max_nfev", 1), ("max_iterations", 1), ("min_samples_per_camera", 2), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        for name in ("reject_floor_px", "pp_prior_sigma_frac", "auto_margin"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.holdout_fraction < 1:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction!r}")


@dataclass(frozen=True, eq=False)
class BundleResult:
    """Result of :func:`bundle_adjust`.

    rig : the refined rig, in the initial rig's world frame, the reference camera's pose kept.
    model : the intrinsics model used (``"auto"`` resolved).
    rejected : one dict per dropped observation, in order: ``camera``, ``frame``,
        ``residual_px`` (its worst marker error when dropped; NaN for ``"no initial pose"``),
        ``reason`` (``"observation"``: this camera's view alone; ``"sample"``: the sample kept
        fewer than two good cameras, so all its views went; ``"no initial pose"``: the initial
        rig could not triangulate it), ``threshold_px`` and ``round``.
    uncertainties : ``{camera: {...}}`` standard deviations: ``f_px``, ``cx_px``, ``cy_px``,
        ``k1`` .. ``k3`` (0 where the model holds the parameter fixed), ``rotation_deg``
        (``sqrt(trace)`` of the rotation covariance, the RMS rotation error),
        ``rotation_axes_deg`` (about the camera's x, y, z: ``R_true = exp([e]x) R``),
        ``position_mm`` (``sqrt(trace)`` of the camera-centre covariance) and
        ``position_axes_mm`` (world x, y, z); all 0 for the reference camera's pose.
    costs : robust cost (least_squares' ``cost``) after every iteration of the final rounds
        (the analytic Jacobian's evaluations), or one per round with finite differences.
    rounds : one dict per round: ``model``, ``initial_cost``, ``cost``, ``n_iterations``,
        ``n_observations``, ``sigma_px``, ``n_rejected``, ``n_flipped`` (samples moved to their
        depth-flipped pose, see ``_reseed_flipped``), ``status``.
    model_scores : ``{model: held-out sigma px}`` when ``"auto"`` chose (else empty).
    n_samples_used : samples in the final solve. n_observations : camera views in it.
    wand_points : (n_samples, 3, 3) A, B, C (mm, world) per sample of ``obs``, NaN if unused.
    sigma_px : pixel-noise estimate of the final solve (``_noise_sigma``: the residuals' mean
        square within 4 sigma, corrected for the parameters fitted). reproj_rms_px : RMS marker
        error (px).
    success : every solve ended by a tolerance (not by ``max_nfev``). message : a summary.
    """

    rig: Rig
    model: str
    rejected: tuple
    uncertainties: dict
    costs: tuple
    rounds: tuple
    model_scores: dict
    n_samples_used: int
    n_observations: int
    wand_points: np.ndarray
    sigma_px: float
    reproj_rms_px: float
    success: bool
    message: str = field(default="")


@dataclass(frozen=True, eq=False)
class _Setup:
    """What every solve shares: observations in rig order, the wand, the reference, the config."""

    names: tuple
    frames: np.ndarray
    uv: np.ndarray
    wand: Wand
    reference: int
    image_centers: np.ndarray
    widths: np.ndarray
    intrinsics0: np.ndarray
    config: BundleConfig


@dataclass(frozen=True, eq=False)
class _Fit:
    state: BundleState
    problem: BundleProblem
    x: np.ndarray
    errors: np.ndarray  # (n_obs, 3, 2) px
    sigma_px: float
    costs: tuple
    summary: dict
    converged: bool


def _robust_sigma(err: np.ndarray) -> float:
    """``1.4826 median |r|`` over all coordinates (px)."""
    r = np.abs(np.asarray(err).ravel())
    return float(MAD_TO_SIGMA * np.median(r)) if r.size else float("nan")


def _noise_sigma(err: np.ndarray, n_params: int) -> float:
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
    s = _robust_sigma(r) / np.sqrt(keep)
    for _ in range(3):
        inl = np.abs(r) <= 4.0 * s
        if s == 0 or not inl.any():
            break
        s = float(np.sqrt(np.sum(r[inl] ** 2) / (inl.sum() * keep)))
    return float(s)


def _prior_weight(setup: _Setup, sigma_px: float) -> float:
    frac = setup.config.pp_prior_sigma_frac
    if frac == 0:
        return 0.0
    return float(sigma_px / (frac * np.median(setup.widths)))


def _solve_scipy(problem: BundleProblem, x0: np.ndarray, cfg: BundleConfig, ftol: float):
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


def _solve(setup: _Setup, state: BundleState, model: str, keep: np.ndarray, sigma_px: float, *,
           fix_cameras: bool = False, ftol: float | None = None) -> _Fit:
    """One least-squares solve of the observations ``keep`` from ``state``."""
    cfg = setup.config
    problem = build_problem(state, model, setup.reference, keep, setup.uv, setup.wand.ab_mm, setup.wand.bc_mm,
                            fix_cameras=fix_cameras, image_centers=setup.image_centers,
                            prior_weight=_prior_weight(setup, sigma_px))
    x0 = pack(problem)
    if cfg.solver == "schur" or fix_cameras:
        n_max = min(cfg.max_iterations, WAND_ONLY_ITERATIONS) if fix_cameras else cfg.max_iterations
        res = levenberg_marquardt(problem, x0, cfg.loss, cfg.loss_scale_px, cfg.ftol if ftol is None else ftol,
                                  cfg.xtol, n_max)
        costs, initial_cost, n_it = list(res.costs), res.costs[0], res.n_iterations
    else:
        res, costs, initial_cost = _solve_scipy(problem, x0, cfg, cfg.ftol if ftol is None else ftol)
        n_it = int(res.nfev)
    new_state = state_from_x(problem, res.x)
    # re-base at the solution (updates zero) for the error and covariance evaluations
    problem = build_problem(new_state, model, setup.reference, keep, setup.uv, setup.wand.ab_mm, setup.wand.bc_mm,
                            fix_cameras=fix_cameras, image_centers=setup.image_centers,
                            prior_weight=problem.prior_weight)
    x = pack(problem)
    err = reprojection_errors(problem, x)
    sigma = _noise_sigma(err, problem.n_params)
    summary = dict(model=model, initial_cost=float(initial_cost), cost=float(res.cost), n_iterations=int(n_it),
                   n_observations=problem.n_obs, sigma_px=float(sigma), status=int(res.status))
    log.debug("bundle solve %s (%s): cost %.6g -> %.6g in %d evaluations, sigma %.3f px, status %d", model,
              "wand only" if fix_cameras else "all", initial_cost, res.cost, n_it, summary["sigma_px"], res.status)
    return _Fit(new_state, problem, x, err, summary["sigma_px"], tuple(costs), summary, res.status > 0)


def _flag(setup: _Setup, fit: _Fit, keep: np.ndarray, round_no: int) -> tuple[np.ndarray, list]:
    """New rejections after a solve: the updated ``keep`` and the records."""
    p, cfg, names, frames = fit.problem, setup.config, setup.names, setup.frames
    worst = np.linalg.norm(fit.errors, axis=2).max(axis=1)  # (n_obs,) px
    thr = max(cfg.reject_k_sigma * fit.sigma_px, cfg.reject_floor_px)
    bad = worst > thr
    if not bad.any():
        return keep, []
    keep = keep.copy()
    records = []
    n_views = np.bincount(p.obs_sample, minlength=p.sample_index.size)
    n_bad = np.bincount(p.obs_sample, weights=bad, minlength=p.sample_index.size)
    whole = (n_views - n_bad) < 2
    for o in np.flatnonzero(bad | whole[p.obs_sample]):
        s_local = p.obs_sample[o]
        s, k = p.sample_index[s_local], p.obs_cam[o]
        keep[k, s] = False
        records.append(dict(camera=names[k], frame=int(frames[s]), residual_px=float(worst[o]),
                            reason="sample" if whole[s_local] else "observation", threshold_px=float(thr),
                            round=round_no))
    return keep, records


def _reseed_flipped(setup: _Setup, fit: _Fit, keep: np.ndarray, model: str, tried: np.ndarray) -> tuple:
    """Try the depth-flipped pose for every badly fitted sample; keep it where it fits better.

    A wand seen by nearly parallel rays (two cameras with a short baseline) has two poses that
    project almost alike: tilted towards or away from the cameras. Triangulation may start in
    the wrong one, and a solve then stops there with errors of a few px. The other is the
    direction reflected in the plane normal to the viewing ray, ``d' = d - 2 (d . v) v``
    (``v`` from the mean centre of the cameras that see the sample to the wand centre). The
    samples (not yet ``tried``) whose worst marker error exceeds the rejection threshold get a
    wand-only solve from there, cameras fixed, and the flipped pose replaces the old one if
    its robust cost is lower. Returns ``(state, n_adopted, tried)``.
    """
    cfg, p, st = setup.config, fit.problem, fit.state
    thr = max(cfg.reject_k_sigma * fit.sigma_px, cfg.reject_floor_px)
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
    eye_mean = (sub[:, bad].T.astype(float) @ st.C) / sub[:, bad].sum(axis=0)[:, None]
    v = st.centers[bad] - eye_mean
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    d = st.directions[bad]
    d_flip = d - 2.0 * np.sum(d * v, axis=1, keepdims=True) * v
    dirs = st.directions.copy()
    dirs[bad] = d_flip / np.linalg.norm(d_flip, axis=1, keepdims=True)
    flipped = _solve(setup, BundleState(st.R, st.C, st.intrinsics, st.aspect, st.centers, dirs), model, sub,
                     fit.sigma_px, fix_cameras=True)

    def per_sample_cost(err, obs_sample, n):
        c = np.array([robust_cost(cfg.loss, e, cfg.loss_scale_px) for e in err.reshape(err.shape[0], -1)])
        return np.bincount(obs_sample, weights=c, minlength=n)

    old_cost = per_sample_cost(fit.errors, p.obs_sample, p.sample_index.size)[bad_local]
    fp = flipped.problem  # its samples are ``bad`` in increasing order, as is ``bad`` itself
    new_cost = per_sample_cost(flipped.errors, fp.obs_sample, fp.sample_index.size)
    better = new_cost < old_cost
    centers, dirs = st.centers.copy(), st.directions.copy()
    take = bad[better]
    centers[take], dirs[take] = flipped.state.centers[take], flipped.state.directions[take]
    if take.size:
        log.info("bundle: %d of %d badly fitted samples moved to their depth-flipped pose", take.size, bad.size)
    return BundleState(st.R, st.C, st.intrinsics, st.aspect, centers, dirs), int(take.size), tried


def _check_coverage(keep: np.ndarray, names, cfg: BundleConfig, what: str) -> None:
    n = keep.sum(axis=1)
    weak = [f"{names[k]} ({n[k]})" for k in range(len(names)) if n[k] < cfg.min_samples_per_camera]
    if weak:
        raise CalibrationError(
            f"{what}: cameras {', '.join(weak)} see fewer than {cfg.min_samples_per_camera} wand samples that "
            "another camera also sees: wave the wand where they overlap the other cameras")


def _choose_model(setup: _Setup, state: BundleState, keep: np.ndarray, sigma_px: float):
    """The ``"auto"`` rule: the intrinsics model the held-out samples support.

    Samples are split (``holdout_fraction`` held out, seeded by ``config.seed``). The models
    ``f``, ``f+pp``, ``f+pp+k2``, ``full`` are fitted in turn on the training samples, each from
    the previous one's solution; for each, the held-out samples' wand poses are re-fitted with
    the cameras fixed and their noise sigma (``_noise_sigma``: within 4 sigma, so outliers do
    not count) is its score. Walking the list, a model replaces the best so far if its score
    is below ``(1 - auto_margin)`` times the best's. With ideal cameras every extra parameter
    raised the held-out sigma (by 0.3-1.5 % on the paper's six-camera rig); a principal point
    20 px off or k1 = 0.1 lowered it by 10-40 % on an aimed ring. The model ``"f"`` holds pp
    and distortion at the initial rig's values.

    Returns ``(model, scores, state, sigma_px)``: the state has the chosen model's cameras,
    the training samples' poses from its fit and the held-out samples' from its re-fit;
    ``sigma_px`` is its training noise estimate.
    """
    cfg = setup.config
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(keep.shape[1]) < cfg.holdout_fraction
    train, test = keep & ~held, keep & held
    test &= test.sum(axis=0) >= 2
    _check_coverage(train, setup.names, cfg, "auto model choice (training samples)")
    scores, states, sigmas = {}, {}, {}
    intr = state.intrinsics.copy()
    intr[:, 1:] = setup.intrinsics0[:, 1:]  # "f" holds pp and distortion at the initial rig's
    st = BundleState(state.R, state.C, intr, state.aspect, state.centers, state.directions)
    for model in MODELS:
        fit = _solve(setup, st, model, train, sigma_px, ftol=max(cfg.ftol, LOOSE_FTOL))
        st = fit.state
        sigma_px = fit.sigma_px
        ho = _solve(setup, st, model, test, sigma_px, fix_cameras=True, ftol=max(cfg.ftol, LOOSE_FTOL))
        scores[model] = ho.sigma_px
        sigmas[model] = fit.sigma_px
        c = st.centers.copy()
        d = st.directions.copy()
        idx = ho.problem.sample_index
        c[idx], d[idx] = ho.state.centers[idx], ho.state.directions[idx]
        states[model] = BundleState(st.R, st.C, st.intrinsics, st.aspect, c, d)
        log.info("auto intrinsics: %s training sigma %.4f px, held-out sigma %.4f px", model, fit.sigma_px, ho.sigma_px)
    best = MODELS[0]
    for model in MODELS[1:]:
        if scores[model] < (1.0 - cfg.auto_margin) * scores[best]:
            best = model
    log.info("auto intrinsics: chose %s (held-out sigma %s)", best,
             ", ".join(f"{m} {s:.4f}" for m, s in scores.items()))
    return best, scores, states[best], sigmas[best]

@dataclass(frozen=True, eq=False)
class _Rounds:
    fit: _Fit
    state: BundleState
    sigma_px: float
    keep: np.ndarray
    rejected: list
    rounds: list
    costs: list
    converged: bool


def _rounds(setup: _Setup, state: BundleState, model: str, keep: np.ndarray, sigma: float) -> _Rounds:
    """Solve, re-seed depth-flipped samples, reject, re-solve, until nothing changes; then polish.

    Rounds that only prepare a decision (flip, reject, re-weight the pp prior) stop at
    ``LOOSE_FTOL``; the last one, after which nothing changed, converges to ``config.ftol``.
    """
    config = setup.config
    rounds, costs, rejected = [], [], []
    converged = True
    tried = np.zeros(keep.shape[1], dtype=bool)
    round_no, polish = 0, False
    while True:
        round_no += 1
        last = polish or round_no >= config.max_rounds
        fit = _solve(setup, state, model, keep, sigma, ftol=config.ftol if last else max(config.ftol, LOOSE_FTOL))
        # the pp prior's weight came from the previous noise estimate: re-solve if it was stale
        stale = (fit.problem.prior_cams.size > 0
                 and not 0.5 <= sigma / max(fit.sigma_px, 1e-12 * config.loss_scale_px) <= 2.0)
        state, sigma = fit.state, fit.sigma_px
        costs.extend(fit.costs)
        converged &= fit.converged
        summary = dict(fit.summary, round=round_no, n_rejected=0, n_flipped=0)
        rounds.append(summary)
        if last:
            break
        state, n_flipped, tried = _reseed_flipped(setup, fit, keep, model, tried)
        summary["n_flipped"] = n_flipped
        if n_flipped:
            continue  # re-solve with the new poses before judging the samples
        if config.reject:
            keep, new = _flag(setup, fit, keep, round_no)
            keep &= (keep.sum(axis=0) >= 2)[None, :]
            summary["n_rejected"] = len(new)
            rejected.extend(new)
            if new:
                log.info("bundle round %d: rejected %d observations (threshold %.2f px)", round_no, len(new),
                         new[0]["threshold_px"])
                _check_coverage(keep, setup.names, config, f"bundle adjustment after rejection round {round_no}")
                continue
        polish = not stale
    return _Rounds(fit, state, sigma, keep, rejected, rounds, costs, converged)


def _intrinsics_of(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """``(n_cams, 8)`` ``f, cx, cy, k1, k2, p1, p2, k3`` (f = mean focal) and ``(n_cams, 2)`` aspect."""
    cams = rig.cameras
    f = np.array([c.intrinsics.f_px for c in cams])
    intr = np.stack([[c.intrinsics.f_px, c.intrinsics.cx, c.intrinsics.cy, *c.intrinsics.dist] for c in cams])
    return intr, np.stack([[c.intrinsics.fx, c.intrinsics.fy] for c in cams]) / f[:, None]


def _initial_state(initial: Rig, centers: np.ndarray, directions: np.ndarray) -> BundleState:
    """State from the initial rig's cameras and starting wand poses (n_samples, 3) each."""
    R = np.stack([c.pose.R for c in initial.cameras])
    C = np.stack([c.pose.center for c in initial.cameras])
    intr, aspect = _intrinsics_of(initial)
    return BundleState(R, C, intr, aspect, centers, directions)


def _uncertainties(setup: _Setup, fit: _Fit, model: str, s2: float) -> dict:
    """Per-camera standard deviations from the camera covariance (see :class:`BundleResult`)."""
    cov = camera_covariance(fit.problem, fit.x, s2)
    cols = fit.problem.cam_cols
    out = {}
    for k, name in enumerate(setup.names):
        def sd(slot):
            c = cols[k, slot]
            return float(np.sqrt(max(cov[c, c], 0.0))) if c >= 0 else 0.0

        def block(slots):
            c = cols[k, slots]
            if np.any(c < 0):
                return np.zeros(3), 0.0
            b = cov[np.ix_(c, c)]
            return np.sqrt(np.clip(np.diag(b), 0.0, None)), float(np.sqrt(max(np.trace(b), 0.0)))

        rot_axes, rot = block([0, 1, 2])
        pos_axes, pos = block([3, 4, 5])
        d = dict(f_px=sd(6) * float(np.mean(fit.state.aspect[k])), cx_px=sd(7), cy_px=sd(8))
        for i, pname in enumerate(INTRINSIC_NAMES[3:]):
            d[pname] = sd(9 + i)
        d.update(rotation_deg=float(np.degrees(rot)), rotation_axes_deg=tuple(np.degrees(rot_axes).tolist()),
                 position_mm=pos, position_axes_mm=tuple(pos_axes.tolist()))
        out[name] = d
    return out


def _rig_from_state(initial: Rig, state: BundleState, reference: int) -> Rig:
    cams = []
    for k, cam in enumerate(initial.cameras):
        f, cx, cy = state.intrinsics[k, :3]
        intr = Intrinsics(f * state.aspect[k, 0], f * state.aspect[k, 1], cx, cy, state.intrinsics[k, 3:])
        if k == reference:
            pose = cam.pose
        else:
            pose = type(cam.pose)(state.R[k], -state.R[k] @ state.C[k])
        cams.append(Camera(cam.name, cam.width, cam.height, intr, pose))
    return Rig(tuple(cams), initial.world_frame)


def _resolve_reference(initial: Rig, reference: str | None) -> int:
    names = initial.names
    if reference is not None:
        if reference not in names:
            raise ValueError(f"reference camera {reference!r} is not in the initial rig (cameras: {', '.join(names)})")
        return names.index(reference)
    frame = initial.world_frame
    if isinstance(frame, str) and frame.startswith("camera:") and frame[len("camera:"):] in names:
        return names.index(frame[len("camera:"):])
    return 0


def bundle_adjust(obs: WandObservations, initial: Rig, wand: Wand, config: BundleConfig | None = None,
                  reference: str | None = None) -> BundleResult:
    """Refine every camera and every wand pose together by minimising the reprojection error.

    Parameters
    ----------
    obs : WandObservations
        Ordered A, B, C pixels ``(n_cams, n_samples, 3, 2)``, NaN where unseen. Only views with
        all three markers count; cameras of ``obs`` not in ``initial`` are ignored.
    initial : Rig
        Starting rig (e.g. :func:`calib.paper.calibrate_paper`'s ``.rig``); its world frame is
        the result's. Parameters the model does not free keep its values.
    wand : Wand
        ``|AB|`` and ``|BC|`` (mm), held fixed: they set the scale.
    config : BundleConfig, optional
    reference : str, optional
        Camera whose pose stays fixed (the world gauge). Default: the camera named by
        ``initial.world_frame`` (``"camera:<name>"``), else the rig's first camera.

    Returns
    -------
    BundleResult

    Raises
    ------
    ValueError
        Bad argument types, a rig camera missing from ``obs``, an unknown reference.
    CalibrationError
        A camera sees fewer than ``min_samples_per_camera`` usable samples (at the start or
        after rejection).

    Notes
    -----
    See the module docstring for the pipeline. Cost: one residual-and-Jacobian evaluation is
    linear in the number of observations; least_squares' LSMR trust-region steps scale with it
    too. The Jacobian is sparse (cameras x samples block structure) and never dense.
    """
    config = config or BundleConfig()
    if not isinstance(obs, WandObservations):
        raise ValueError(f"obs must be WandObservations, got {type(obs).__name__}")
    if not isinstance(initial, Rig) or not initial.cameras:
        raise ValueError(f"initial must be a Rig with cameras, got {initial!r}")
    if not isinstance(wand, Wand):
        raise ValueError(f"wand must be a Wand, got {type(wand).__name__}")
    if not isinstance(config, BundleConfig):
        raise ValueError(f"config must be a BundleConfig, got {type(config).__name__}")
    names = tuple(initial.names)
    missing = [n for n in names if n not in obs.camera_names]
    if missing:
        raise ValueError(f"initial rig cameras {', '.join(missing)} have no observations "
                         f"(observed cameras: {', '.join(obs.camera_names)})")
    extra = [n for n in obs.camera_names if n not in names]
    if extra:
        log.info("bundle: cameras %s are not in the initial rig and are ignored", ", ".join(extra))
    ref = _resolve_reference(initial, reference)
    order = [obs.index(n) for n in names]
    uv = np.asarray(obs.uv[order], dtype=np.float64)
    setup = _Setup(names, obs.frames, uv, wand, ref,
                   np.array([[(c.width - 1) / 2.0, (c.height - 1) / 2.0] for c in initial.cameras]),
                   np.array([c.width for c in initial.cameras], dtype=np.float64),
                   _intrinsics_of(initial)[0], config)

    seen = np.all(np.isfinite(uv), axis=(2, 3))
    two = seen.sum(axis=0) >= 2
    centers, directions = initial_wand_poses(initial, obs, wand, config.loss, config.loss_scale_px)
    posed = np.all(np.isfinite(centers), axis=1)
    state = _initial_state(initial, centers, directions)
    rejected = []
    for s in np.flatnonzero(two & ~posed):
        for k in np.flatnonzero(seen[:, s]):
            rejected.append(dict(camera=names[k], frame=int(obs.frames[s]), residual_px=float("nan"),
                                 reason="no initial pose", threshold_px=float("nan"), round=0))
    keep = seen & (two & posed)[None, :]
    _check_coverage(keep, names, config, "bundle adjustment")

    sigma = config.loss_scale_px
    # wand poses alone first (cameras fixed at the initial rig): cheap, block diagonal, and it
    # moves every sample to its best pose before the cameras are freed
    pre = _solve(setup, state, MODELS[0], keep, sigma, fix_cameras=True, ftol=max(config.ftol, LOOSE_FTOL))
    state = pre.state
    scores = {}
    if config.intrinsics == "auto":
        model, scores, state, sigma = _choose_model(setup, state, keep, sigma)
    else:
        model = config.intrinsics
    result = _rounds(setup, state, model, keep, sigma)
    if config.intrinsics == "auto" and result.rejected:
        # outliers pull every model's training fit, and richer intrinsics absorb part of the
        # pull: choose again without them, and if the choice changes, redo the rounds (and
        # the rejections) with the new model from all the data
        model2, scores, state2, sigma2 = _choose_model(setup, result.state, result.keep, result.sigma_px)
        if model2 != model:
            log.info("auto intrinsics: without the rejected views the choice is %s, not %s: rounds again",
                     model2, model)
            model = model2
            result = _rounds(setup, state2, model, keep, sigma2)
    fit, state, sigma = result.fit, result.state, result.sigma_px
    rejected.extend(result.rejected)
    rounds, costs, converged = result.rounds, result.costs, result.converged

    p = fit.problem
    r_obs = fit.errors.ravel()
    s2 = residual_variance(config.loss, r_obs, config.loss_scale_px, p.n_params)
    unc = _uncertainties(setup, fit, model, s2)
    pts = np.full((obs.n_samples, 3, 3), np.nan)
    d = state.directions[p.sample_index]
    a = state.centers[p.sample_index] - 0.5 * wand.ac_mm * d
    pts[p.sample_index] = np.stack([a, a + wand.ab_mm * d, a + wand.ac_mm * d], axis=1)
    rms = float(np.sqrt(np.mean(np.sum(fit.errors**2, axis=2)))) if p.n_obs else float("nan")
    msg = (f"model {model}, {len(rounds)} round(s), {p.sample_index.size} samples, {p.n_obs} views, "
           f"{len(rejected)} rejected, sigma {sigma:.3f} px, RMS {rms:.3f} px")
    if not converged:
        msg += "; a solve stopped at its iteration limit before converging"
    log.info("bundle: %s", msg)
    return BundleResult(rig=_rig_from_state(initial, state, ref), model=model, rejected=tuple(rejected),
                        uncertainties=unc, costs=tuple(costs), rounds=tuple(rounds), model_scores=dict(scores),
                        n_samples_used=int(p.sample_index.size), n_observations=p.n_obs, wand_points=pts,
                        sigma_px=float(sigma), reproj_rms_px=rms, success=bool(converged), message=msg)
