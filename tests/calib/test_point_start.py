"""A single LED's calibration: calib.point_start's start and the bundle adjustment of a point.

Synthetic rings of 5-6 cameras around a cube of random LED positions (seeded), projected through
the true rig: the start is compared with the truth up to the similarity it cannot know (the
reference camera's frame, then the best scale: calib.scale.scale_to), and the bundle adjustment
with the adjustment of the same observations started from the truth (the oracle).
"""

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust, scale_hold
from wandcal.calib.camera import Camera, CameraSpec, Intrinsics, Rig, Wand
from wandcal.calib.errors import CalibrationError
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.calib.point_start import NOMINAL_SPREAD, PointStartConfig, calibrate_points
from wandcal.calib.projection import project
from wandcal.calib.scale import scale_to, scaled_rig
from wandcal.renders.scenes import look_at_pose


def _ring(n_cams, seed, aimed_jitter_mm=300.0, distortion=False):
    rng = np.random.default_rng(seed)
    cams = []
    for k in range(n_cams):
        a = 2 * np.pi * k / n_cams + rng.uniform(-0.2, 0.2)
        center = np.array([3000 * np.cos(a), 3000 * np.sin(a), rng.uniform(800, 1800)])
        target = rng.normal(0, aimed_jitter_mm, 3) + [0, 0, 1000.0]
        f = 640 / np.tan(np.radians(rng.uniform(50, 90)) / 2)
        dist = np.array([rng.uniform(-0.2, 0.05), rng.uniform(0, 0.1), 0, 0, 0]) if distortion else np.zeros(5)
        pp = (639.5 + rng.normal(0, 5), 399.5 + rng.normal(0, 5)) if distortion else (639.5, 399.5)
        cams.append(Camera(f"cam{k}", 1280, 800, Intrinsics(f, f, *pp, dist), look_at_pose(center, target)))
    return Rig(tuple(cams), "camera:cam0")


def _led(rig, n=600, seed=1, sigma=0.0, outliers=0.0):
    """Observations of n random LED positions; each view dropped with probability 0.15."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-900, 900, (n, 3)) + [0, 0, 1000.0]
    uv = np.full((len(rig.cameras), n, 3, 2), np.nan)
    for k, cam in enumerate(rig.cameras):
        p, depth = project(X, cam)
        ok = (depth > 0) & np.all((p >= 0) & (p <= [cam.width - 1, cam.height - 1]), axis=1)
        ok &= rng.uniform(size=n) > 0.15
        p = p + rng.normal(0, sigma, p.shape) if sigma else p
        if outliers:
            bad = rng.uniform(size=n) < outliers
            p[bad] = rng.uniform([0, 0], [cam.width, cam.height], (int(bad.sum()), 2))
        uv[k, ok, 0] = p[ok]
    obs = WandObservations(rig.names, np.arange(n), uv, ("A",))
    return obs, [CameraSpec(c.name, c.width, c.height) for c in rig.cameras]


def _errors(est, truth):
    """Worst (focal %, rotation deg, centre mm) of ``est`` against ``truth`` in est's reference
    frame at the best scale."""
    t = rig_in_camera_frame(truth, est.world_frame.split(":", 1)[1])
    e = compare_rigs(scaled_rig(est, scale_to(est, t)), t)
    return max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)


@pytest.mark.parametrize("seed, first_pair", [(1, "hartley/hartley"), (0, "fov-search/fov-search")])
def test_noise_free_start_and_bundle_reach_the_truth(seed, first_pair):
    rig = _ring(5, seed)
    obs, specs = _led(rig, seed=seed + 10)
    start = calibrate_points(obs, specs)
    assert sorted(start.rig.names) == sorted(rig.names) and not start.graph.left_out
    assert start.pairs[0].focal_source == first_pair
    f, rot, pos = _errors(start.rig, rig)
    if first_pair == "hartley/hartley":  # exact F, exact focals, exact resections: measured 4e-12 %, 2e-10 mm
        assert f < 1e-7 and rot < 1e-7 and pos < 1e-6
    else:  # the first pair's focals from the field-of-view grid: a start (measured 3.6 %, 1.7 deg, 135 mm)
        assert f < 10.0 and rot < 5.0 and pos < 400.0
    centers = np.stack([c.pose.center for c in start.rig.cameras])
    spread = np.sqrt(np.mean(np.sum((centers - centers.mean(0)) ** 2, axis=1)))
    assert abs(spread - NOMINAL_SPREAD) < 1e-6 * NOMINAL_SPREAD  # the start's arbitrary unit
    fit = bundle_adjust(obs, start.rig, Wand.led(), BundleConfig(intrinsics="f"))
    f, rot, pos = _errors(fit.rig, rig)
    # noise-free and the true model: the optimum is the truth (measured <1e-7 relative)
    assert f < 1e-5 and rot < 1e-5 and pos < 1e-3
    assert fit.reproj_rms_px < 1e-6


def test_aimed_ring_every_pair_degenerate_is_started_by_the_fov_search():
    """Cameras aimed at one point: every pair's optical axes meet, Hartley's focals are 0/0."""
    rig = _ring(6, 0, aimed_jitter_mm=0.0)
    obs, specs = _led(rig, seed=10, sigma=0.5)
    start = calibrate_points(obs, specs)
    assert start.pairs[0].focal_source == "fov-search/fov-search"
    assert sorted(start.rig.names) == sorted(rig.names)
    f, rot, pos = _errors(start.rig, rig)
    assert f < 30.0  # measured 12-19 %: a start, the bundle adjustment takes it from there
    fit = bundle_adjust(obs, start.rig, Wand.led(), BundleConfig(intrinsics="f"))
    oracle = bundle_adjust(obs, rig_in_camera_frame(rig, start.reference), Wand.led(), BundleConfig(intrinsics="f"))
    a, b = _errors(fit.rig, rig), _errors(oracle.rig, rig)
    # the same minimum as from the truth (measured equal to 1e-6 mm)
    assert np.allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_ring_with_distortion_and_outliers_reaches_the_oracle(seed):
    rig = _ring(6, seed, distortion=True)
    obs, specs = _led(rig, n=500, seed=seed + 10, sigma=0.5, outliers=0.02)
    start = calibrate_points(obs, specs)
    fit = bundle_adjust(obs, start.rig, Wand.led(), BundleConfig())
    # the lenses need pp and k1, k2 (k1 to -0.2): auto takes them (held-out sigma ~1.0 -> 0.6 px)
    assert fit.model in ("f+pp+k2", "full")
    assert 0.45 < fit.sigma_px < 0.7  # 0.5 px noise; measured 0.606-0.619
    assert 20 <= len(fit.rejected) <= 120  # ~50 random views (2 %) made; measured 38 and 53 flagged
    oracle = bundle_adjust(obs, rig_in_camera_frame(rig, start.reference), Wand.led(),
                           BundleConfig(intrinsics=fit.model))
    a, b = _errors(fit.rig, rig), _errors(oracle.rig, rig)
    assert np.allclose(a, b, rtol=1e-3, atol=1e-4)  # the same minimum (measured identical to 1e-6)
    # measured 16.0-17.8 mm, 0.26-0.30 deg, 0.18-0.24 % (500 samples at 0.5 px, errors in the
    # reference camera's frame at the best scale): the oracle's, so the floor of these data
    assert 8.0 < a[2] < 35.0 and 0.1 < a[1] < 0.6 and 0.05 < a[0] < 0.5


def test_bundle_holds_the_scale_coordinate():
    rig = _ring(5, 3)
    obs, specs = _led(rig, seed=4, sigma=0.3)
    start = calibrate_points(obs, specs)
    ref = list(start.rig.names).index(start.reference)
    cam, axis = scale_hold(start.rig, ref)
    fit = bundle_adjust(obs, start.rig, Wand.led(), BundleConfig(intrinsics="f"))
    before = start.rig.cameras[cam].pose.center[axis]
    after = fit.rig[start.rig.names[cam]].pose.center[axis]
    assert abs(after - before) < 1e-9 * abs(before)
    assert fit.uncertainties[start.rig.names[cam]]["position_mm"] > 0  # its other two coordinates are free


def test_known_intrinsics_are_held_in_the_start():
    rig = _ring(5, 2)
    obs, specs = _led(rig, seed=5, sigma=0.2)
    known = {"cam1": rig["cam1"].intrinsics, "cam3": rig["cam3"].intrinsics}
    start = calibrate_points(obs, specs, known=known)
    for n in known:
        assert start.rig[n].intrinsics.fx == known[n].fx


def test_bad_input():
    rig = _ring(4, 0)
    obs, specs = _led(rig, n=100)
    wand_obs = WandObservations(obs.camera_names, obs.frames, np.repeat(obs.uv[:, :, :1], 3, axis=2))
    with pytest.raises(ValueError, match="single point"):
        calibrate_points(wand_obs, specs)
    with pytest.raises(ValueError, match="image size"):
        calibrate_points(obs, specs[:2])
    with pytest.raises(ValueError, match="reference"):
        calibrate_points(obs, specs, reference="camX")
    empty = WandObservations(obs.camera_names, obs.frames[:5], obs.uv[:, :5], ("A",))
    with pytest.raises(CalibrationError, match="wave the LED"):
        calibrate_points(empty, specs)
    with pytest.raises(ValueError, match="min_shared"):
        PointStartConfig(min_shared=2)


def test_credible_but_wrong_hartley_focals_fall_back_to_the_search(monkeypatch):
    """A pair near the degenerate configuration can give Hartley focals in the plausible range
    but far off (studio12-led: the first pair's placed no third camera): when they place fewer
    cameras than the pairs connect, the field-of-view grid decides, the Hartley start one of its
    hypotheses. Here every Hartley focal is made 3x too long (still a plausible field of view),
    and views are set aside beyond 3 px while placing (as studio12-led's did before the default
    became 10 px: at 10 px even these focals place every camera, the resections refining them)."""
    import wandcal.calib.point_start as ps
    from wandcal.calib.focal import FocalEstimate, focal_hartley

    def wrong(F):
        h = focal_hartley(F)
        return FocalEstimate(h.f2_i * 3.0**2, h.f2_j * 3.0**2, h.axis_gap_px)

    monkeypatch.setattr(ps, "focal_hartley", wrong)
    rig = _ring(6, 1)
    obs, specs = _led(rig, seed=11, sigma=0.3)
    start = calibrate_points(obs, specs, config=PointStartConfig(place_threshold_px=3.0))
    assert sorted(start.rig.names) == sorted(rig.names) and not start.graph.left_out
    assert "fov-search" in start.pairs[0].focal_source
    fit = bundle_adjust(obs, start.rig, Wand.led(), BundleConfig(intrinsics="f"))
    oracle = bundle_adjust(obs, rig_in_camera_frame(rig, start.reference), Wand.led(), BundleConfig(intrinsics="f"))
    assert np.allclose(_errors(fit.rig, rig), _errors(oracle.rig, rig), rtol=1e-3, atol=1e-4)
