"""calib.bundle_auto's cheaper path to the rounds: their start from the choice's cameras with every
sample posed afresh, and the refits the Wald prediction leaves out (seeded synthetic rigs; measured
values in each docstring)."""

import dataclasses

import numpy as np

import wandcal.calib.bundle as bundle_module
import wandcal.calib.bundle_auto as bundle_auto
from wandcal.bench.bundle import perturbed_rig
from wandcal.bench.lens import wide_radial_scene
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_auto import posed_afresh
from wandcal.calib.camera import Camera, Intrinsics, Rig
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.renders.observations import generate_observations


def test_posed_afresh_poses_every_sample_under_the_chosen_cameras():
    """Noise-free views through the wide radial rig's lenses (k1 -0.22 ... -0.29): under the true
    cameras every sample two cameras see whole is posed at its true wand pose, whatever pose the
    chosen state held (measured: 1.4e-11 mm, 2.8e-14 in direction, 119 of 120 samples; bounds
    1e-6, far above the undistortion's rounding and far below any wrong pose), and a sample one
    camera sees keeps its pose in the start; the chosen state's cameras are kept as they are."""
    scene = wide_radial_scene()
    sess = generate_observations(scene, 120, 0.0, np.random.default_rng(1))
    uv = sess.obs.uv.copy()
    uv[1:, 0] = np.nan  # sample 0: cam0's view only
    obs = WandObservations(sess.obs.camera_names, sess.obs.frames, uv)
    a, c = sess.markers_mm[:, 0], sess.markers_mm[:, 2]
    true_centers, true_dirs = 0.5 * (a + c), (c - a) / np.linalg.norm(c - a, axis=1, keepdims=True)
    n = obs.n_samples
    junk = np.tile([100.0, -50.0, 2000.0], (n, 1)), np.tile([1.0, 0.0, 0.0], (n, 1))
    chosen = bundle_module._initial_state(scene.rig, *junk)
    start_c, start_d = np.full((n, 3), 7.0), np.tile([0.0, 1.0, 0.0], (n, 1))
    start = bundle_module._initial_state(scene.rig, start_c, start_d)
    out = posed_afresh(scene.rig, obs, scene.wand, BundleConfig(), chosen, start)
    posed = obs.seen().sum(axis=0) >= 2
    assert not posed[0] and posed.sum() > 100
    assert np.abs(out.centers[posed] - true_centers[posed]).max() < 1e-6
    assert np.abs(out.directions[posed] - true_dirs[posed]).max() < 1e-6
    assert np.array_equal(out.centers[~posed], start_c[~posed])
    assert np.array_equal(out.directions[~posed], start_d[~posed])
    for name in ("R", "C", "intrinsics"):
        assert np.array_equal(getattr(out, name), getattr(chosen, name))


def _radial_session():
    """The wide radial rig, 600 samples at sigma 0.5 px, from its truth perturbed (focal 1 %,
    0.3 deg, 5 mm) without distortion and with the principal points at the image centres."""
    scene = wide_radial_scene()
    sess = generate_observations(scene, 600, 0.5, np.random.default_rng(4))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    rough = perturbed_rig(truth, np.random.default_rng(5), focal_sd=0.01, rot_sd_deg=0.3, pos_sd_mm=5.0)
    start = Rig(tuple(Camera(c.name, c.width, c.height, Intrinsics(c.intrinsics.fx, c.intrinsics.fy,
                                                                   0.5 * (c.width - 1), 0.5 * (c.height - 1)),
                             c.pose) for c in rough.cameras), rough.world_frame)
    return scene, sess, start


def test_auto_rounds_from_the_choice_reach_the_true_models_minimum():
    """On the wide radial rig auto chooses ``full``; its rounds, started from the choice's cameras
    with every sample posed afresh, end where ``--intrinsics full``'s rounds from the start end
    (measured: 2.6e-7 % focal, 5.2e-7 deg, 3.3e-5 mm; bounds 1e-5 %, 1e-5 deg, 1e-3 mm, the
    rounds' stopping level, far below the 0.05 % / 0.1 deg / 3 mm the rig is off the truth)."""
    scene, sess, start = _radial_session()
    auto = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    full = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="full"))
    assert auto.model == "full" and not auto.rejected and not full.rejected
    e = compare_rigs(auto.rig, full.rig)
    assert max(x.focal_pct for x in e) < 1e-5
    assert max(x.rotation_deg for x in e) < 1e-5
    assert max(x.position_mm for x in e) < 1e-3


def test_a_refit_the_wald_prediction_leaves_out_would_not_change_the_choice(monkeypatch, caplog):
    """On the wide radial rig ``f+pp+k2``'s training cost is within REFIT_WALD_TOL of the Wald
    prediction from ``full``'s fit (measured 1715.58 vs 1714.60): it is not fitted again from
    ``full``'s solution; fitting it again (REFIT_WALD_TOL -inf) gives the same held-out sigmas
    (measured: equal to the last digit; bound 1e-4 relative) and the same choice."""
    scene, sess, start = _radial_session()
    with caplog.at_level("INFO", logger="wandcal.calib.bundle_auto"):
        res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert "f+pp+k2 not fitted again from full's solution" in caplog.text
    monkeypatch.setattr(bundle_auto, "REFIT_WALD_TOL", -np.inf)
    every = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert res.model == every.model == "full"
    assert set(res.model_scores) == set(every.model_scores) == {"f+pp+k2", "full"}
    for m, s in res.model_scores.items():
        assert abs(s / every.model_scores[m] - 1.0) < 1e-4, (m, s, every.model_scores[m])


def _ray_directions(fit):
    """(n_obs, m, 2) unit image directions of each marker's ray off its camera's axis, and its
    angle off axis (rad), from ``fit``'s cameras and wand poses."""
    p, st = fit.problem, fit.state
    s = p.sample_index[p.obs_sample]
    X = st.centers[s][:, None, :] + p.offsets_mm[None, :, None] * st.directions[s][:, None, :]
    Xc = np.einsum("nij,nmj->nmi", st.R[p.obs_cam], X - st.C[p.obs_cam][:, None, :])
    xy = Xc[..., :2] / Xc[..., 2:3]
    r = np.linalg.norm(xy, axis=-1)
    return xy / r[..., None], np.arctan(r)


def test_radial_gain_sees_radial_patterns_only_and_leaves_the_radial_rig_pinhole(monkeypatch, caplog):
    """``radial_gain`` of ``f+pp+k2``'s training fit on the wide radial rig: under RADIAL_HINT on
    every camera (measured 0.03-0.29 %), so the all-fisheye fit is not made and every camera stays
    a pinhole, as when it is made (RADIAL_HINT 0: that fit worse on every camera). On the same
    fit's geometry, residuals that are a radial function of the ray angle (0.5 theta + 0.3 theta^3
    px) are taken up whole (gain 1 within 1e-7: measured 1.5e-8 below, the gain being the square
    root of a difference that rounding sets near 1e-16 of itself), the same pattern turned 90
    degrees not at all (measured 0, bound 1e-6), and the two together as the radial one's share
    (gain ``1 - sqrt(1/2)`` to 1e-9, measured 1e-16)."""
    import wandcal.calib.bundle_family as bundle_family

    fits = []
    real = bundle_module.radial_gain
    monkeypatch.setattr(bundle_module, "radial_gain", lambda fit: fits.append(fit) or real(fit))
    scene, sess, start = _radial_session()
    with caplog.at_level("INFO", logger="wandcal.calib.bundle_family"):
        res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert "no camera's radial gain reaches" in caplog.text
    gain = real(fits[0])
    assert np.all(gain < bundle_family.RADIAL_HINT), gain
    assert all(v["model"] == "pinhole" and "radial_gain" in v and "fisheye_px" not in v
               for v in res.lens_families.values()), res.lens_families
    monkeypatch.setattr(bundle_family, "RADIAL_HINT", 0.0)
    probed = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    assert all(v["model"] == "pinhole" and v["fisheye_px"] > v["pinhole_px"] for v in probed.lens_families.values())
    assert probed.model == res.model == "full"

    fit = fits[0]
    u, theta = _ray_directions(fit)
    pattern = (0.5 * theta + 0.3 * theta**3)[..., None] * u
    turned = np.stack([-pattern[..., 1], pattern[..., 0]], axis=-1)
    for errors, lo, hi in ((pattern, 1.0 - 1e-7, 1.0 + 1e-9), (turned, 0.0, 1e-6),
                           (pattern + turned, 1 - np.sqrt(0.5) - 1e-9, 1 - np.sqrt(0.5) + 1e-9)):
        wide = dataclasses.replace(fit, errors=errors, sigma_px=10.0)  # no 4-sigma cut
        g = real(wide)
        assert np.all((lo <= g) & (g <= hi)), (g, lo, hi)
