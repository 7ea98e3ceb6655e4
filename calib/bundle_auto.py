"""The ``"auto"`` intrinsics rule of the bundle adjustment: the model the held-out samples support.

:func:`choose_model` fits the nested models of :data:`wandcal.calib.bundle_problem.MODELS` on
training samples (with the background points and the known-intrinsics prior, when given, in
every fit) and scores each by the noise of held-out wand samples re-fitted with its cameras
fixed (:mod:`wandcal.calib.bundle_rounds` for the solves).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from wandcal.calib.bundle_problem import MODELS, N_INTRINSICS, BundleState
from wandcal.calib.bundle_rounds import LOOSE_FTOL, Setup, check_coverage, solve
from wandcal.calib.bundle_uncertainty import camera_covariance
from wandcal.calib.errors import CalibrationError

__all__ = ["choose_model"]

log = logging.getLogger(__name__)


LED_MAX_SPREAD_GROWTH = 10.0
"""A single LED: a richer model is taken only if its worst camera rotation sigma (training fit's
covariance) is at most this many times the current choice's. With no length in the data a
principal point or distortion the LED's path does not pin down trades off with the poses.
Measured: on ci-small-led (4 cameras, 300 frames, true model ``f``) freeing pp raised that sigma
49-fold (0.011 -> 0.56 deg) while the held-out sigma fell 8 % (the unsynchronised clocks' drift,
which the richer model absorbs), and the rig came out 56-100 mm off instead of 2.2 mm; on a
6-camera ring whose lenses need it (k1 to -0.2, pp 5 px off, 0.5 px noise) ``f+pp+k2`` raised
it 5.6-fold (0.052 -> 0.29 deg) and the held-out sigma fell 40 % (1.00 -> 0.60 px)."""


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


def choose_model(setup: Setup, state: BundleState, keep: np.ndarray, sigma_px: float):
    """The ``"auto"`` rule: the intrinsics model the held-out samples support.

    Samples (a random ``auto_max_samples`` of them at most) are split, ``holdout_fraction``
    held out (seeded by ``config.seed``). The models ``f``, ``f+pp``, ``f+pp+k2``, ``full`` are
    fitted in turn on the training samples, each from the previous one's solution; for each,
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
    again.

    If the training samples leave a camera with fewer than ``min_samples_per_camera``, the
    choice is ``"f"`` (with a warning). Returns ``(model, scores, state, sigma_px)``: the state
    has the chosen model's cameras, the training samples' poses from its fit and the held-out
    samples' from its re-fit; ``sigma_px`` is its training noise estimate.
    """
    cfg = setup.config
    margin = cfg.auto_margin
    rng = np.random.default_rng(cfg.seed)
    held = rng.random(keep.shape[1]) < cfg.holdout_fraction
    used = np.flatnonzero(keep.any(axis=0))
    if used.size > cfg.auto_max_samples:
        keep = keep.copy()
        keep[:, rng.permutation(used)[cfg.auto_max_samples:]] = False
    train, test = keep & ~held, keep & held
    test &= test.sum(axis=0) >= 2
    try:
        check_coverage(train, setup.names, cfg, "auto model choice (training samples)")
    except CalibrationError as exc:
        log.warning("auto intrinsics: %s; using model %s", exc, MODELS[0])
        return MODELS[0], {}, state, sigma_px
    loose = max(cfg.ftol, LOOSE_FTOL)

    def reset(st: BundleState, model: str) -> BundleState:
        """``st`` with the intrinsics ``model`` does not free put back to the initial rig's."""
        intr = st.intrinsics.copy()
        n = N_INTRINSICS[model]
        intr[:, n:] = setup.intrinsics0[:, n:]
        return replace(st, intrinsics=intr)

    spread = {}  # a single LED: each model's worst camera rotation sigma (deg) at its training fit

    def fit_and_score(st: BundleState, model: str, sigma: float):
        fit = solve(setup, reset(st, model), model, train, sigma, ftol=loose)
        if setup.wand.is_led:
            spread[model] = rotation_spread_deg(fit)
        ho = solve(setup, fit.state, model, test, fit.sigma_px, fix_cameras=True, ftol=loose)
        c, d = fit.state.centers.copy(), fit.state.directions.copy()
        idx = ho.problem.sample_index
        c[idx], d[idx] = ho.state.centers[idx], ho.state.directions[idx]
        fs = fit.state
        log.info("auto intrinsics: %s training sigma %.4f px, held-out sigma %.4f px", model, fit.sigma_px,
                 ho.sigma_px)
        return ho.sigma_px, replace(fs, centers=c, directions=d), fit.sigma_px

    def walk(scores: dict) -> str:
        best = MODELS[0]
        for model in MODELS[1:]:
            if scores[model] < (1.0 - margin) * scores[best] and (
                    not spread or spread[model] <= LED_MAX_SPREAD_GROWTH * spread[best]):
                best = model
        return best

    scores, states, sigmas = {}, {}, {}
    st, sigma = state, sigma_px
    for model in MODELS:
        scores[model], states[model], sigmas[model] = fit_and_score(st, model, sigma)
        st, sigma = states[model], sigmas[model]
    best = walk(scores)
    # a simpler model's fit may have stopped in a worse minimum than the richer ones (a far
    # start): fit the simpler models again from the chosen one's solution, keep the better score
    for model in MODELS[:MODELS.index(best)]:
        score, st2, sig2 = fit_and_score(states[best], model, sigmas[best])
        if score < scores[model]:
            scores[model], states[model], sigmas[model] = score, st2, sig2
    best = walk(scores)
    log.info("auto intrinsics: chose %s (held-out sigma %s)", best,
             ", ".join(f"{m} {s:.4f}" for m, s in scores.items()))
    if spread:
        log.info("auto intrinsics (single LED): worst camera rotation sigma %s",
                 ", ".join(f"{m} {s:.4f} deg" for m, s in spread.items()))
    return best, scores, states[best], sigmas[best]
