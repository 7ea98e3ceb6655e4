"""calib.bundle_auto's cheaper choice: the thinned training set and the Wald test that leaves far
behind models unfitted (seeded synthetic rigs; measured values in each docstring)."""

import dataclasses

import numpy as np

import wandcal.calib.bundle as bundle_module
import wandcal.calib.bundle_auto as bundle_auto
from wandcal.bench.bundle import distorted_ring, perturbed_rig
from wandcal.bench.lens import wide_radial_scene
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_auto import (CHOICE_FTOL, CHOICE_TRAIN_MIN, CHOICE_TRAIN_PER_CAMERA, MODELS,
                                       holdout_split, solve, wald_costs)
from wandcal.calib.evaluate import rig_in_camera_frame
from wandcal.renders.observations import generate_observations


def test_training_samples_are_thinned_per_camera_and_the_held_out_ones_kept():
    """With more training samples than the cap (CHOICE_TRAIN_PER_CAMERA per camera, at least
    CHOICE_TRAIN_MIN) the training set is a subset of the unthinned one of exactly that size; the
    held-out set is the same; below it nothing changes."""
    cfg = BundleConfig()
    rng = np.random.default_rng(3)
    n_cams = 12
    cap = max(CHOICE_TRAIN_MIN, CHOICE_TRAIN_PER_CAMERA * n_cams)
    for n_samples, thinned in ((3000, True), (cap, False)):
        keep = rng.random((n_cams, n_samples)) < 0.8
        keep[:, keep.sum(axis=0) < 2] = False
        train, test = holdout_split(cfg, keep)
        held = np.random.default_rng(cfg.seed).random(n_samples) < cfg.holdout_fraction
        full_train, full_test = keep & ~held, keep & held
        full_test &= full_test.sum(axis=0) >= 2
        assert np.array_equal(test, full_test)
        assert not np.any(train & ~full_train) and not np.any(train & test)
        n = int(train.any(axis=0).sum())
        assert n == (cap if thinned else int(full_train.any(axis=0).sum()))


def _captured_choice(monkeypatch, obs, start, wand):
    """``bundle_adjust`` with ``"auto"``, keeping the arguments of its first ``choose_model`` call."""
    seen = []
    real = bundle_module.choose_model

    def spy(setup, state, keep, sigma, **kw):
        seen.append((setup, state, keep, sigma))
        return real(setup, state, keep, sigma, **kw)

    monkeypatch.setattr(bundle_module, "choose_model", spy)
    res = bundle_adjust(obs, start, wand, BundleConfig(intrinsics="auto"))
    return res, seen[0]


def test_wald_prediction_follows_the_simpler_models_fits(monkeypatch):
    """On the distorted ring (focal 700-1000 px, 400 samples, sigma 0.5 px) the Wald costs from
    f+pp+k2's training fit, as a ratio of training RMS, against the real f+pp and f fits from that
    solution (seed 0, measured: f+pp predicted 1.891x, fitted 1.937x; f 2.307x, 2.329x: 2.4 % and
    0.9 % low); bound +-10 %. Both are under WALD_SKIP_RATIO, so fitted and scored."""
    scene = distorted_ring((700.0, 1000.0))
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(0))
    start = perturbed_rig(rig_in_camera_frame(scene.rig, "cam0"), np.random.default_rng(50))
    res, (setup, state, keep, sigma) = _captured_choice(monkeypatch, sess.obs, start, scene.wand)
    assert set(res.model_scores) == set(MODELS)
    train, _ = holdout_split(setup.config, keep)
    rich = solve(setup, state, "f+pp+k2", train, sigma, ftol=CHOICE_FTOL)
    wald = wald_costs(setup, rich, MODELS[:2])
    cost_rich = 0.5 * float(np.nansum(rich.errors**2))
    st = rich.state
    for model in ("f+pp", "f"):
        n = bundle_auto.N_INTRINSICS[model]
        intr = st.intrinsics.copy()
        intr[:, n:] = setup.intrinsics0[:, n:]
        fit = solve(setup, dataclasses.replace(st, intrinsics=intr), model, train, sigma, ftol=CHOICE_FTOL)
        predicted = np.sqrt(wald[model] / wald["f+pp+k2"])
        fitted = np.sqrt(0.5 * float(np.nansum(fit.errors**2)) / cost_rich)
        assert 0.9 * fitted <= predicted <= 1.1 * fitted, (model, predicted, fitted)
        assert predicted < bundle_auto.WALD_SKIP_RATIO
        st = fit.state


def test_far_behind_models_are_not_fitted_and_the_choice_is_the_same(monkeypatch):
    """The wide radial rig (99-116 deg, k1 -0.22 ... -0.29, tangential to 1e-3), 400 samples at
    sigma 0.5 px, from a start without distortion: f and f+pp are predicted far behind (measured
    f+pp 24.9x f+pp+k2's training sigma, f 33.8x) and not fitted; the choice (f+pp+k2) and the
    rig are those of the exhaustive walk (WALD_SKIP_RATIO infinite: held-out sigma f 13.52,
    f+pp 5.42, f+pp+k2 0.503, full 0.496 px)."""
    scene = wide_radial_scene()
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(4))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = perturbed_rig(truth, np.random.default_rng(5), focal_sd=0.01, rot_sd_deg=0.3, pos_sd_mm=5.0)
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert set(res.model_scores) == {"f+pp+k2", "full"}, res.model_scores
    monkeypatch.setattr(bundle_auto, "WALD_SKIP_RATIO", np.inf)
    every = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert set(every.model_scores) == set(MODELS)
    assert every.model_scores["f+pp"] > 1.25 * every.model_scores["f+pp+k2"], every.model_scores
    assert res.model == every.model and res.model in ("f+pp+k2", "full")
    for c, d in zip(res.rig.cameras, every.rig.cameras):
        assert np.allclose(c.intrinsics.slots, d.intrinsics.slots, rtol=1e-9, atol=1e-9)
        assert np.allclose(c.pose.center, d.pose.center, atol=1e-6)
