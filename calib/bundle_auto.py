"""The ``"auto"`` intrinsics rule of the bundle adjustment: the model the held-out samples support.

:func:`choose_model` fits the nested models of :data:`wandcal.calib.bundle_problem.MODELS` on
training samples (with the background points and the known-intrinsics prior, when given, in
every fit) and scores each by the noise of held-out wand samples re-fitted with its cameras
fixed (:mod:`wandcal.calib.bundle_rounds` for the solves). ``f`` is fitted first; where the score
test at its minimum (:mod:`wandcal.calib.bundle_score`) leaves no richer model able to clear the
walk's bar, ``f`` is the choice and nothing else is fitted (:data:`SCORE_K`). Models a Wald test
from ``f+pp+k2``'s fit puts far behind are not fitted (:data:`WALD_SKIP_RATIO`). Where the chosen lenses need
distortion, the rounds start from the chosen cameras with every sample posed afresh under them
(:func:`posed_afresh`).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from wandcal.calib.bundle_init import initial_wand_poses
from wandcal.calib.bundle_problem import MODELS, N_INTRINSICS, BundleState
from wandcal.calib.bundle_rounds import Setup, check_coverage, solve
from wandcal.calib.bundle_score import score_test
from wandcal.calib.bundle_solver import linearize
from wandcal.calib.bundle_uncertainty import camera_covariance, reduced_inverse
from wandcal.calib.errors import CalibrationError

__all__ = ["camera_rms", "choice_posed_every_sample", "choose_again", "choose_model", "holdout_split", "posed_afresh"]

log = logging.getLogger(__name__)


AUTO_Z = 4.0
"""A richer model whose held-out sigma is less than ``auto_margin`` better is still taken when
the improvement is consistent: its per-sample held-out squared errors beat the simpler model's
with a paired z of at least this (:func:`paired_improvement_z`). At 0.5 px noise a lens's small
terms (tangential, k3 on a 110 deg field) lower the held-out sigma by well under the 2 % margin
(measured 0.3 % on an 8-camera wide rig: 0.5048 -> 0.5033 px) while moving the cameras by
several mm (10.6 -> 7.9 mm); an over-fitted model's held-out errors are no better on average."""

AUTO_MIN_GAIN = 0.001
"""The least relative held-out improvement the paired test may accept (0.1 %)."""

CHOICE_FTOL = 1e-3
"""The model choice's fits (training and held-out) stop once a step lowers the cost by at most
this fraction. Their scores are compared at 0.1 % of the held-out sigma at the finest
(:data:`AUTO_MIN_GAIN`, 0.2 % of its cost); a fit stopped there is nearer its minimum than that
by the convergence rate (each step's decrease was 1e-3 of the one before on the 24-camera x
5000 ring: 1.2e-4 -> 1.3e-7 relative). Measured against the former 1e-6: on that ring a richer
model's training fit takes one step from the simpler one's solution (was two), the scores move
by at most 2e-5 of themselves; on the demo and ci-small seed 5 by at most 1.1e-4 (``full``'s)
and 1.2e-5, the same choices; the rounds converge from the chosen fit to full tolerance anyway
(the rigs move by at most 2.6e-7 and 1e-6 mm)."""

CHOICE_TRAIN_PER_CAMERA = 75
CHOICE_TRAIN_MIN = 600
"""The model choice's training fits use at most ``max(CHOICE_TRAIN_MIN, CHOICE_TRAIN_PER_CAMERA x
n_cams)`` samples (a seeded random subset, drawn apart from the held-out split, so a smaller
session's choice is as before; the
held-out samples are not thinned, the paired test keeps its power). Each training fit's time is
about proportional to its samples; a model's held-out sigma grows with its training noise by
about ``n_params / n_obs`` (8 cameras x 8 intrinsics over 600 samples' ~9000 residuals: under
1 %, the same for the compared models). Measured on ``wandcal bench lens``'s rigs (8 cameras,
1500 samples, 1200 training -> 600): the same choices on every seed and the held-out sigmas
within 0.4 % of the full training set's (radial seed 0: f+pp+k2 0.5053 -> 0.5055, full 0.4953
-> 0.4971 px). The floor keeps a two-camera rig's fits at 600 samples: at 150 (MoCapRasp,
2564 samples) it still chose f+pp, its richer models' held-out sigma 0.8 % worse (0.2452 ->
0.2474 px) from their noisier training fits."""

WALD_SKIP_RATIO = 3.0
"""``f`` and ``f+pp`` are not fitted when the Wald prediction from ``f+pp+k2``'s training fit
(:func:`wald_costs`) puts their training sigma at least this many times its own: such a model is
far behind (beyond :data:`REFIT_RATIO`), so the walk could neither choose nor refit it. The
prediction is exact for a linear model; against the fitted training RMS on the distorted ring of
tests/calib/test_bundle.py it was 2.4 % low for f+pp (1.891x vs 1.937x), 0.9 % for f. Against
the held-out sigma ratio the walk compares it over-predicts, the more the larger the effect
(measured, f+pp predicted / held-out: that ring 1.84-2.04x / 1.66-1.81x on seeds 0-4, the wide
radial rig 11.0-16.0x / 9.9-10.2x, the wide fisheye rig 6.5-6.8x / 2.5-2.6x; ideal lenses, the
12-camera ring, 1.000x / 0.999-1.000x): a model within REFIT_RATIO (1.25x) would need 2.4-fold
over-prediction, seen only at effects of 2.5x and more."""

EARLY_FTOL = 1e-2
"""``f+pp+k2``'s training fit, the choice's first, stops first where a step lowers its cost by at
most this fraction; where the lens family does not settle the choice there (the early stop on a
fisheye rig, :func:`wandcal.calib.bundle_family.clearly_fisheye`) it goes on to
:data:`CHOICE_FTOL` (not where its last step already gained no more than that: the fit is the
same). A pinhole fit of fisheye lenses converges slowly: measured on ``wandcal bench lens``'s
wide rig (140-170 deg, seeds 0-4) 9-13 steps to here instead of 13-17, the all-fisheye fit's
held-out RMS 0.107-0.178 of its own (0.105-0.177 at CHOICE_FTOL); the wide radial rig 7-9 steps
instead of 7-10, :func:`wandcal.calib.bundle_family.radial_gain` the same to 4 digits."""

REFIT_RATIO = 1.25
"""A simpler model is fitted again from the chosen model's solution (a better minimum might
change the choice) only if its held-out sigma is within this factor of the chosen one's; one 25 %
worse is a model that cannot fit (e.g. no distortion on a wide lens), and a refit from a far
richer solution is the choice's slowest fit on the wide rig (``wandcal bench lens`` times it)."""

REFIT_WALD_TOL = 0.01
"""A simpler model is fitted again from the chosen model's solution (:data:`REFIT_RATIO`) only
where its own training fit stopped more than this fraction above the training cost the Wald
prediction from the chosen model's fit puts it at (:func:`wald_costs`, linearised there): a fit
in a worse minimum than the one beside the chosen model's solution is the case the refit is
for. Measured on ``wandcal bench lens``'s wide radial rig (sigma 0.5 px, seeds 0-4),
``f+pp+k2``'s cost over the prediction from ``full``'s fit: 0.9999-1.0028, and the refits the
rule skips gave the same held-out sigma to 4 digits; a model fitted from the chosen model's own
solution is not fitted again (the same solve)."""

SCORE_K = 4.0
"""The score test at ``f``'s training fit (:func:`wandcal.calib.bundle_score.score_test`) lets
pure noise's statistic reach its chi-square mean plus this many standard deviations
(``p + SCORE_K sqrt(2 p)``) beyond the bar a richer model must clear to be chosen
(:data:`AUTO_MIN_GAIN` of the held-out sigma: a training sum of squares lower by ``2
AUTO_MIN_GAIN`` of itself, :meth:`wandcal.calib.bundle_score.ScoreTest.limit`); the test is made
for each model over all cameras and for each camera's own extra intrinsics (one camera's effect
is not diluted among the others' noise; its limit still adds the whole training set's bar, as the
walk compares held-out sigmas over every camera). One statistic of pure noise lies beyond ``p + 4
sqrt(2 p)`` with probability at most e^-5 = 0.7 % (p = 2; less for larger p), the bar on top makes
it rarer (adding 4.5 at 2 x 400 samples, 500 at 24 x 5000), and a failed test costs only time
(the walk as without the test; ``f``'s score then comes from the test's fit, made from the
start, not from ``f+pp``'s solution: the same minimum to the fits' tolerance, f's held-out sigma
within 2e-5 of itself where measured). Measured, ideal lenses at sigma 0.5 px: on a 6-camera ring
(300 samples, seeds 0-7) each model's (chi2 - p) / sqrt(2 p) -1.2 ... 1.6, the worst camera's up
to 4.0, every chi2 at most 0.56 of its limit; on ``wandcal bench scale``'s
rings at most 0.53 (2 x 400) and 0.24 (24 x 5000). Lenses that need more fail it far: one
camera of 12 with its pp 10 px off, that camera's f+pp chi2 155 (limit 52.6, and the walk still
chose ``f``); k1 = -0.05 on 12 cameras 555 (limit 130; chose f+pp+k2); the MoCapRasp pair 338
(limit 24; chose f+pp); bench lens's wide rigs 15,000-39,000 (limits 71-146, at
:data:`SCORE_FIT_STEPS`). Where the held-out samples are few the test is the steadier judge: on
``wandcal bench e2e``'s ci-small frames run (ideal lenses, 60 samples, 0.009 px noise) the walk
alone took f+pp+k2 for a 3.8 % lower held-out sigma (0.00832 px against f's 0.00865; ``full``
0.00867) and the worst camera came out 3.3 mm off; the test's f+pp+k2 chi2 was 10.5 of 16
degrees of freedom (no training gain at all), ``f`` chosen, 0.84 mm. The test's
predicted training-cost decrease was 0.975-1.0 of the richer fits' real one
(tests/calib/test_bundle_auto_score.py)."""

SCORE_FTOL = 0.1
SCORE_FIT_STEPS = 4
"""``f``'s training fit for the score test stops first where a step lowers its cost by at most
:data:`SCORE_FTOL`, or after this many steps. The test linearised there allows for ``f``'s own
remaining gradient (:class:`wandcal.calib.bundle_score.ScoreTest`) and predicts the decrease
left to ``f`` (``own_decrease``); where that is at most :data:`CHOICE_FTOL` of the cost, the fit
counts as converged to it (the test its own last step: measured on the 24 x 5000 ring, 2 steps
instead of 3, the cost 2e-5 above the converged fit's, the statistics the same to 0.01, f's
held-out sigma the same to 6 digits; 2 x 400: to 3e-5). Where not, and the test passes, the fit
goes on to :data:`CHOICE_FTOL` and is tested again; where it fails, the choice goes on as
without the test, ``f``'s fit unused. Measured:
``f``'s fit converged in 2-3 steps on ``wandcal bench scale``'s rings and the demo; on ``wandcal
bench lens``'s wide rigs (a pinhole fit of wide lenses) it takes 12-14 steps, and the test at 4
fails there 110-270-fold, so the test costs those rigs 4 steps and one linearisation (``wandcal
bench lens`` times them; the 4 steps are reused as f's fit's start)."""

LED_MAX_SPREAD_GROWTH = 10.0
"""A single LED: a richer model is taken only if its worst camera rotation sigma (training fit's
covariance) is at most this many times the current choice's. With no length in the data a
principal point or distortion the LED's path does not pin down trades off with the poses.
Measured: on ci-small-led (4 cameras, 300 frames, true model ``f``) freeing pp raised that sigma
49-fold (0.011 -> 0.56 deg) while the held-out sigma fell 8 % (the unsynchronised clocks' drift,
which the richer model absorbs), and the rig came out 56-100 mm off instead of 2.2 mm; on a
6-camera ring whose lenses need it (k1 to -0.2, pp 5 px off, 0.5 px noise) ``f+pp+k2`` raised
it 5.6-fold (0.052 -> 0.29 deg) and the held-out sigma fell 40 % (1.00 -> 0.60 px)."""


CHOOSE_AGAIN_FRACTION = 0.001
"""The choice is made again without the rejected views (outliers pull a richer model's training
fit more) only if the rounds rejected more than this fraction of the views. The rejection
threshold lets about ``reject_false_flags`` (0.5) good markers through per round, so clean data
lose a view or two by chance, and re-choosing after them doubled the choice's time (the 6-camera
x 400 ring: 1 view of 2400 rejected) for a choice they cannot move."""


def holdout_split(cfg, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(train, test)`` (n_cams, n_samples) bool: the ``"auto"`` rule's seeded split of ``keep``
    (``cfg.holdout_fraction`` of the samples held out, at most ``cfg.auto_max_samples`` samples in
    all; a held-out sample kept only with two views or more), the training samples then thinned
    to :data:`CHOICE_TRAIN_PER_CAMERA` per camera, at least :data:`CHOICE_TRAIN_MIN` (a random
    subset, seeded)."""
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(keep.shape[1]) < cfg.holdout_fraction
    used = np.flatnonzero(keep.any(axis=0))
    if used.size > cfg.auto_max_samples:
        keep = keep.copy()
        keep[:, rng.permutation(used)[cfg.auto_max_samples:]] = False
    train, test = keep & ~held, keep & held
    test &= test.sum(axis=0) >= 2
    n_train = max(CHOICE_TRAIN_MIN, CHOICE_TRAIN_PER_CAMERA * keep.shape[0])
    trained = np.flatnonzero(train.any(axis=0))
    if trained.size > n_train:
        train[:, np.random.default_rng(cfg.seed + 1).permutation(trained)[n_train:]] = False
    return train, test


def choice_posed_every_sample(cfg, keep: np.ndarray) -> bool:
    """Whether the choice's training and held-out samples (:func:`holdout_split`) are every sample
    of ``keep``: then its chosen state poses each of them under the chosen model's cameras."""
    train, test = holdout_split(cfg, keep)
    return bool(np.array_equal((train | test).any(axis=0), keep.any(axis=0)))


def _last_gain(fit) -> float:
    """The relative cost decrease of ``fit``'s last step (0 when it took none)."""
    c = fit.costs
    return float((c[-2] - c[-1]) / c[-1]) if len(c) > 1 and c[-1] > 0 else 0.0


def camera_rms(ho) -> np.ndarray:
    """(n_cams,) RMS held-out marker error (px) per camera of the held-out fit ``ho``, markers
    beyond 4 sigma left out; NaN for a camera without held-out views."""
    d2 = np.sum(ho.errors**2, axis=-1)  # (n_obs, m)
    ok = d2 <= (4.0 * ho.sigma_px) ** 2
    n = ho.problem.state.R.shape[0]
    cams = np.repeat(ho.problem.obs_cam, d2.shape[1])
    num = np.bincount(cams, weights=np.where(ok, d2, 0.0).ravel(), minlength=n)
    den = np.bincount(cams, weights=ok.ravel().astype(float), minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(num / den)


def posed_afresh(rig, obs, wand, config, chosen: BundleState, start: BundleState) -> BundleState:
    """The rounds' start after the choice: ``chosen``'s cameras (``rig``, the same cameras as a
    :class:`~wandcal.calib.camera.Rig`) with every sample's wand pose taken afresh from the
    candidates under them (:func:`wandcal.calib.bundle_init.initial_wand_poses`); a sample none of
    them poses keeps its pose in ``start``.

    Measured on ``wandcal bench lens``'s wide radial rig (8 cameras, sigma 0.5 px, 1500 samples,
    seeds 0-4): the rounds reached the minimum the start's own rounds reach (the rig within 2e-5
    mm and 1e-6 % focal) in 5 + 4-6 LM steps, instead of 10-23 + 2-6 steps from the start
    (``wandcal bench lens`` times both). The training and held-out
    samples' fitted poses alone are no start: the rest, re-fitted from the start's poses with the
    cameras fixed, kept poses in wrong basins (the first solve stopped at cost 6500 where the
    start's reaches 4910) and the rounds then took 101 + 5-53 steps; so did those
    samples' poses kept and only the rest posed afresh on seeds 0 and 2 (101 and 94 + 91 steps).
    Used where the chosen lenses need distortion (the start has none): on ``wandcal bench
    scale``'s rings of ideal lenses (model ``f``) the rounds from the start took as many steps,
    and the candidates were time added."""
    centers, directions = initial_wand_poses(rig, obs, wand, config.loss, config.loss_scale_px)
    lost = ~np.all(np.isfinite(centers), axis=1)
    centers[lost], directions[lost] = start.centers[lost], start.directions[lost]
    return replace(chosen, centers=centers, directions=directions)


def choose_again(n_rejected: int, n_views: int) -> bool:
    """Whether ``n_rejected`` rejected or repaired views of ``n_views`` call for the model choice
    to be made again: more than :data:`CHOOSE_AGAIN_FRACTION` of them."""
    return n_rejected > CHOOSE_AGAIN_FRACTION * n_views


def paired_improvement_z(simple, rich) -> float:
    """How consistently ``rich`` fits the held-out views better than ``simple``: each given as
    ``(squared errors (n_obs, m), their samples (n_obs,), held-out sigma)`` over the same views in
    the same order. Per held-out sample the sum of ``simple - rich`` squared errors over its views
    (a sample's views share its re-fitted pose, so the sample is the independent unit), views
    beyond 4 sigma of either model left out (outliers); the z of their mean, ``mean / (std /
    sqrt(n))``. 0 when there are fewer than 10 samples, or the two do not share their views."""
    sq_s, samples, sig_s = simple
    sq_r, samples_r, sig_r = rich
    if sq_s.shape != sq_r.shape or not np.array_equal(samples, samples_r):
        return 0.0
    ok = np.all((sq_s <= (4 * sig_s) ** 2) & (sq_r <= (4 * sig_r) ** 2), axis=1)
    if not ok.any():
        return 0.0
    d = np.sum(sq_s - sq_r, axis=1)[ok]
    _, first = np.unique(samples[ok], return_index=True)
    per = np.add.reduceat(d, np.sort(first))
    if per.size < 10:
        return 0.0
    sd = float(per.std(ddof=1))
    return float(per.mean() / (sd / np.sqrt(per.size))) if sd > 0 else (float("inf") if per.mean() > 0 else 0.0)


def wald_costs(setup: Setup, fit, models) -> dict:
    """The training cost (``0.5 sum r^2``) each of the nested ``models`` would reach from the
    richer model's training ``fit``, linearised there (Wald): ``fit``'s cost plus ``0.5 d^T
    (C_kk)^-1 d``, ``d`` the intrinsics the model holds minus their initial values and ``C`` the
    inverse of the Schur-reduced normal matrix of ``fit``'s camera columns."""
    p = fit.problem
    ne = linearize(p, fit.x)
    C = reduced_inverse(p, ne)[0] if len(models) else None
    cost = 0.5 * float(np.sum(np.nan_to_num(ne.err) ** 2) + np.sum(ne.perr**2) + np.sum(ne.prior**2))
    rich = N_INTRINSICS[fit.summary["model"]]
    out = {}
    for model in models:
        n = N_INTRINSICS[model]
        cols = p.cam_cols[:, 6 + n:6 + rich]
        ok = cols >= 0
        d = (fit.state.intrinsics[:, n:rich] - setup.intrinsics0[:, n:rich])[ok]
        k = cols[ok]
        out[model] = cost + 0.5 * float(d @ np.linalg.solve(C[np.ix_(k, k)], d))
    out[fit.summary["model"]] = cost
    return out


def rotation_spread_deg(fit) -> float:
    """The worst camera's rotation standard deviation (deg, root of the rotation block's trace)
    from ``fit``'s camera covariance at its own noise estimate."""
    cov = camera_covariance(fit.problem, fit.x, fit.sigma_px**2)
    worst = 0.0
    for k in range(fit.problem.cam_cols.shape[0]):
        c = fit.problem.cam_cols[k, :3]
        if np.all(c >= 0):
            worst = max(worst, float(np.sqrt(max(np.trace(cov[np.ix_(c, c)]), 0.0))))
    return float(np.degrees(worst))


def choose_model(setup: Setup, state: BundleState, keep: np.ndarray, sigma_px: float, after_mid=None):
    """The ``"auto"`` rule: the intrinsics model the held-out samples support.

    First (not for a single LED) ``f``'s training fit from ``state`` and the score test at its
    minimum (:func:`wandcal.calib.bundle_score.score_test`, :data:`SCORE_K`): where every richer
    model's and every camera's statistic is within its limit, ``f`` is chosen with only its
    held-out re-fit; otherwise the walk below, ``f``'s score from that fit.

    Samples (a random ``auto_max_samples`` of them at most) are split, ``holdout_fraction``
    held out (seeded by ``config.seed``), the training samples thinned to
    :data:`CHOICE_TRAIN_PER_CAMERA` per camera (at least :data:`CHOICE_TRAIN_MIN`). The models
    ``f``, ``f+pp``, ``f+pp+k2``, ``full`` are fitted on the training samples: ``f+pp+k2`` from
    ``state``, then ``f+pp`` and
    ``f`` each from the next richer one's solution (``f``: the score test's fit from ``state``
    where that fit was kept) unless the Wald prediction from ``f+pp+k2``'s
    fit puts it :data:`WALD_SKIP_RATIO` behind (then it is not fitted and has no score: the walk
    starts from the simplest fitted model), then ``full`` from ``f+pp+k2``'s (a single LED:
    ``f`` to ``full`` in turn, each from the previous one's solution, all fitted); for each,
    the held-out samples' wand poses are re-fitted with the cameras fixed and their noise sigma
    (``noise_sigma``: within 4 sigma, so outliers do not count) is its score. Walking the list,
    a model replaces the best so far if its score is below ``(1 - auto_margin)`` times the
    best's (for a single LED, and then only if it does not spread the worst camera's rotation
    sigma more than :data:`LED_MAX_SPREAD_GROWTH`-fold). With ideal cameras every extra parameter raised the held-out sigma (by 0.2-1.3 % on
    the paper's six-camera rig); principal points up to 20 px off and k1 = +-0.1 lowered it by
    10 % (pp) and 40 % (k1, k2) on an aimed ring. Every model holds the intrinsics it does
    not free at the initial rig's values. As a simpler model's fit may have stopped in a worse
    minimum than a richer one's (from a far start), the models simpler than the chosen one are
    fitted again from its solution, each keeping its better score, and the rule is applied
    again; not those fitted from that solution already, nor those whose training cost lies
    within :data:`REFIT_WALD_TOL` of the Wald prediction from the chosen model's fit (already in
    the minimum beside it).

    ``after_mid(fit, heldout) -> bool``: called with ``f+pp+k2``'s training fit, stopped at
    :data:`EARLY_FTOL`, and ``heldout() -> (state, sigma_px, rms)`` (its held-out re-fit: the
    state with the held-out samples' poses, the noise, the held-out RMS per camera,
    :func:`camera_rms`) where the Wald
    prediction puts ``f+pp`` :data:`WALD_SKIP_RATIO` behind it (the lenses need distortion); True
    stops the choice there with ``f+pp+k2`` (the lens family decides the rest:
    :func:`wandcal.calib.bundle_family.clearly_fisheye`), ``full`` and the simpler models unfitted.

    If the training samples leave a camera with fewer than ``min_samples_per_camera``, the
    choice is ``"f"`` (with a warning). Returns ``(model, scores, state, sigma_px, rms, tests)``: the
    state has the chosen model's cameras, the training samples' poses from its fit and the
    held-out samples' from its re-fit; ``sigma_px`` is its training noise estimate, ``rms`` its
    held-out RMS per camera (:func:`camera_rms`; None when nothing was fitted); ``tests`` the
    score test's :meth:`~wandcal.calib.bundle_score.ScoreTest.summary` (empty where not made).
    """
    cfg = setup.config
    margin = cfg.auto_margin
    train, test = holdout_split(cfg, keep)
    try:
        check_coverage(train, setup.names, cfg, "auto model choice (training samples)")
    except CalibrationError as exc:
        log.warning("auto intrinsics: %s; using model %s", exc, MODELS[0])
        return MODELS[0], {}, state, sigma_px, None, {}
    loose = max(cfg.ftol, CHOICE_FTOL)

    def reset(st: BundleState, model: str) -> BundleState:
        """``st`` with the intrinsics ``model`` does not free put back to the initial rig's."""
        intr = st.intrinsics.copy()
        n = N_INTRINSICS[model]
        intr[:, n:] = setup.intrinsics0[:, n:]
        return replace(st, intrinsics=intr)

    spread = {}  # a single LED: each model's worst camera rotation sigma (deg) at its training fit

    def fit_and_score(st: BundleState, model: str, sigma: float):
        """The training fit of ``model`` from ``st`` and its held-out re-fit (:func:`score_fit`)."""
        return score_fit(solve(setup, reset(st, model), model, train, sigma, ftol=loose), model)

    def score_fit(fit, model: str):
        """The held-out re-fit of ``model``'s training ``fit``: ``(held-out sigma, the state with the
        held-out samples' poses, the training sigma, fit)``, its errors and RMS kept for the walk."""
        if setup.wand.is_led:
            spread[model] = rotation_spread_deg(fit)
        ho = solve(setup, fit.state, model, test, fit.sigma_px, fix_cameras=True, ftol=loose)
        sq = np.sum(ho.errors**2, axis=-1)  # (n_obs, m) px^2, the held-out views in one order for every model
        heldout[model] = (sq, ho.problem.obs_sample, ho.sigma_px)
        rms[model], fits[model] = camera_rms(ho), fit
        c, d = fit.state.centers.copy(), fit.state.directions.copy()
        idx = ho.problem.sample_index
        c[idx], d[idx] = ho.state.centers[idx], ho.state.directions[idx]
        fs = fit.state
        log.info("auto intrinsics: %s training sigma %.4f px, held-out sigma %.4f px", model, fit.sigma_px,
                 ho.sigma_px)
        return ho.sigma_px, replace(fs, centers=c, directions=d), fit.sigma_px, fit

    heldout = {}  # model -> (held-out squared errors, their samples, held-out sigma)
    rms, fits = {}, {}  # model -> its held-out RMS per camera; its training fit
    origin = {}  # model -> the model from whose solution its fit started (None: from ``state``)
    cost = {}  # model -> its training fit's cost, as wald_costs counts it
    skipped = {}  # model -> its Wald-predicted training sigma over f+pp+k2's: not fitted

    def better(model: str, best: str) -> bool:
        """``model`` fits the held-out samples better than ``best``: by ``auto_margin`` in sigma,
        or consistently (:func:`paired_improvement_z` at least :data:`AUTO_Z`) by at least
        :data:`AUTO_MIN_GAIN`; for a single LED also without spreading the rotations."""
        gain = scores[model] < (1.0 - margin) * scores[best]
        if not gain and scores[model] < (1.0 - AUTO_MIN_GAIN) * scores[best]:
            gain = paired_improvement_z(heldout[best], heldout[model]) >= AUTO_Z
        return gain and (not spread or spread[model] <= LED_MAX_SPREAD_GROWTH * spread[best])

    def walk(scores: dict) -> str:
        fitted = [m for m in MODELS if m in scores]
        best = fitted[0]
        for model in fitted[1:]:
            if better(model, best):
                best = model
        return best

    scores, states, sigmas = {}, {}, {}
    tests = {}  # the score test's statistics at f's training fit (not for a single LED)
    if setup.wand.is_led:  # each model from the previous one's solution
        st, sigma = state, sigma_px
        for k, model in enumerate(MODELS):
            scores[model], states[model], sigmas[model], _ = fit_and_score(st, model, sigma)
            origin[model] = MODELS[k - 1] if k else None
            st, sigma = states[model], sigmas[model]
    else:
        # f first, from the start, and the score test at its minimum: where no richer model could
        # lower the held-out sigma enough to be chosen, f is the choice and nothing else is fitted
        simple = MODELS[0]
        fit_simple = solve(setup, reset(state, simple), simple, train, sigma_px, ftol=max(loose, SCORE_FTOL),
                           max_iterations=SCORE_FIT_STEPS)
        gate = score_test(setup, fit_simple, train)
        # as near f's minimum as CHOICE_FTOL asks: the decrease a further step would make, predicted
        if not gate.own_decrease <= loose * fit_simple.summary["cost"]:
            if gate.passes(SCORE_K, AUTO_MIN_GAIN):  # on to there, and tested again
                fit_simple = solve(setup, fit_simple.state, simple, train, fit_simple.sigma_px, ftol=loose)
                gate = score_test(setup, fit_simple, train)
            else:
                fit_simple = None  # the flow without the test: f, if fitted, from f+pp's solution
        tests = gate.summary(setup.names, SCORE_K, AUTO_MIN_GAIN) if not gate.singular else {}
        log.info("auto intrinsics: score test at %s's training fit: %s", simple,
                 ", ".join(f"{m} chi2 {v['chi2']:.1f} (limit {v['limit']:.1f}; {v['camera']} {v['camera_chi2']:.1f}, "
                           f"limit {v['camera_limit']:.1f})" for m, v in tests.items()) or "singular")
        if fit_simple is not None and gate.passes(SCORE_K, AUTO_MIN_GAIN):
            scores[simple], states[simple], sigmas[simple], _ = score_fit(fit_simple, simple)
            log.info("auto intrinsics: chose %s (held-out sigma %.4f px): the score test leaves every richer model "
                     "below the bar, none fitted", simple, scores[simple])
            return simple, dict(scores), states[simple], sigmas[simple], rms[simple], tests
        # else f+pp+k2 first, from the start (measured: fewer steps than f's own fit on strongly
        # distorted lenses, as many on ideal ones); the simpler models only where the Wald
        # prediction from its fit does not put them far behind, each from the next richer one's
        # solution; full from f+pp+k2's
        mid = MODELS[2]
        origin[mid] = None
        # stopped first at EARLY_FTOL, continued to CHOICE_FTOL unless the lens family settles it
        fit_mid = solve(setup, reset(state, mid), mid, train, sigma_px, ftol=max(cfg.ftol, EARLY_FTOL))
        wald = wald_costs(setup, fit_mid, MODELS[:2])
        cost[mid] = wald[mid]
        predicted = {m: float(np.sqrt(wald[m] / wald[mid])) if wald[mid] > 0 else 1.0 for m in MODELS[:2]}
        log.info("auto intrinsics: Wald-predicted training sigma over %s's: %s (not fitted at %.1fx or more)", mid,
                 ", ".join(f"{m} {r:.3f}x" for m, r in predicted.items()), WALD_SKIP_RATIO)

        def heldout_mid():
            scores[mid], states[mid], sigmas[mid], _ = score_fit(fit_mid, mid)
            return states[mid], sigmas[mid], rms[mid]

        if (after_mid is not None and predicted[MODELS[1]] >= WALD_SKIP_RATIO
                and after_mid(fit_mid, heldout_mid)):
            log.info("auto intrinsics: %s's fit settles the lens family; %s and the simpler models not fitted",
                     mid, MODELS[3])
            if mid not in scores:
                heldout_mid()
            return mid, dict(scores), states[mid], sigmas[mid], rms[mid], tests
        if _last_gain(fit_mid) > loose:  # not where CHOICE_FTOL stops it: on to there
            scores[mid], states[mid], sigmas[mid], fit_mid = fit_and_score(fit_mid.state, mid, fit_mid.sigma_px)
            cost[mid] = wald_costs(setup, fit_mid, [])[mid]
        elif mid not in scores:
            heldout_mid()
        st, sigma = states[mid], sigmas[mid]
        last = mid
        for model in reversed(MODELS[:2]):
            if predicted[model] >= WALD_SKIP_RATIO:
                skipped[model] = predicted[model]
                continue
            if model == simple and fit_simple is not None:  # the score test's fit, from the start
                scores[model], states[model], sigmas[model], _ = score_fit(fit_simple, model)
                origin[model] = None
                continue
            scores[model], states[model], sigmas[model], _ = fit_and_score(st, model, sigma)
            origin[model], last = last, model
            st, sigma = states[model], sigmas[model]
        model = MODELS[3]
        scores[model], states[model], sigmas[model], _ = fit_and_score(states[mid], model, sigmas[mid])
        origin[model] = mid
        scores = {m: scores[m] for m in MODELS if m in scores}
    best = walk(scores)
    # a simpler model's fit may have stopped in a worse minimum than the richer ones (a far
    # start): fit the simpler models again from the chosen one's solution, keep the better score
    predicted_from_best = None
    for model in MODELS[:MODELS.index(best)]:
        # not fitted, far behind (a better minimum would not close the gap), or fitted from the
        # chosen model's solution already (the refit would repeat it)
        if model not in scores or scores[model] > REFIT_RATIO * scores[best] or origin[model] == best:
            continue
        if predicted_from_best is None:
            predicted_from_best = wald_costs(setup, fits[best], [m for m in MODELS[:MODELS.index(best)] if m in fits])
        if model not in cost:
            cost[model] = wald_costs(setup, fits[model], [])[model]
        if cost[model] <= (1.0 + REFIT_WALD_TOL) * predicted_from_best[model]:
            log.info("auto intrinsics: %s not fitted again from %s's solution (its cost %.6g, %.6g predicted there)",
                     model, best, cost[model], predicted_from_best[model])
            continue
        kept = heldout[model], rms[model], fits[model]
        score, st2, sig2, _ = fit_and_score(states[best], model, sigmas[best])
        if score < scores[model]:
            scores[model], states[model], sigmas[model] = score, st2, sig2
        else:
            heldout[model], rms[model], fits[model] = kept
    best = walk(scores)
    log.info("auto intrinsics: chose %s (held-out sigma %s%s)", best,
             ", ".join(f"{m} {s:.4f}" for m, s in scores.items()),
             "".join(f"; {m} not fitted, predicted {r:.1f}x {MODELS[2]}'s training sigma" for m, r in skipped.items()))
    if spread:
        log.info("auto intrinsics (single LED): worst camera rotation sigma %s",
                 ", ".join(f"{m} {s:.4f} deg" for m, s in spread.items()))
    return best, scores, states[best], sigmas[best], rms[best], tests
