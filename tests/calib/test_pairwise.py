"""wandcal.calib.pairwise.calibrate_pair on the paper's stereo rig and on an exactly degenerate aimed pair.

Ground truth comes from sample_renders: ``j_from_i = pose_i^-1 then pose_j``. Errors: focal
``max(|f/f_true - 1|)`` over the two cameras, rotation angle of ``R_true^T R`` in degrees,
translation ``|t - t_true|`` in mm.
"""

import numpy as np
import pytest

from wandcal.calib.camera import CameraSpec, Wand
from wandcal.calib.errors import CalibrationError
from wandcal.calib.camera import image_center_px
from wandcal.calib.pairwise import calibrate_pair, focal_from_fov
from wandcal.calib.rotations import rotation_angle_deg
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed, stereo_paper


def _calibrate(scene, n_poses, sigma_px, seed, i=0, j=1):
    """Calibrate cameras i, j of ``scene`` from a seeded session; return (result, errors)."""
    session = generate_observations(scene, n_poses, sigma_px, np.random.default_rng(seed))
    obs = session.obs
    shared = obs.shared(i, j)
    cam_i, cam_j = scene.rig.cameras[i], scene.rig.cameras[j]
    res = calibrate_pair(obs.uv[i][shared], obs.uv[j][shared], cam_i.spec, cam_j.spec, scene.wand,
                         rng=np.random.default_rng(seed))
    truth = cam_i.pose.inverse().then(cam_j.pose)
    err = dict(
        focal=max(abs(res.f_i / cam_i.intrinsics.f_px - 1.0), abs(res.f_j / cam_j.intrinsics.f_px - 1.0)),
        rot_deg=rotation_angle_deg(truth.R, res.j_from_i.R),
        R_max=float(np.abs(res.j_from_i.R - truth.R).max()),
        t_mm=float(np.linalg.norm(res.j_from_i.t - truth.t)),
        t_true_mm=float(np.linalg.norm(truth.t)),
        n_shared=len(shared),
    )
    return res, err


def _gap_min_px(spec):
    """calibrate_pair's default degeneracy threshold: 2 % of image j's diagonal."""
    return 0.02 * np.hypot(spec.width, spec.height)


def test_helpers():
    spec = CameraSpec("c", 1024, 768)
    np.testing.assert_array_equal(image_center_px(spec.width, spec.height), [511.5, 383.5])
    assert focal_from_fov(1024, 90.0) == pytest.approx(512.0, rel=1e-12)
    assert focal_from_fov(1024, 2 * np.degrees(np.arctan(512 / 800))) == pytest.approx(800.0, rel=1e-12)


def test_noise_free_stereo_is_exact():
    """The rig of sec. 4.1, 500 exact wand poses: f, R, t to 1e-6 relative (measured: f and R
    to ~6e-16, t to 3e-13 mm of 927 mm; cost 9e-20). Its axes pass 47 mm apart (axis gap 46 px,
    above the 25.6 px threshold), so Hartley's focal is the start."""
    res, err = _calibrate(stereo_paper(), 500, 0.0, seed=0)
    assert res.focal_source == "hartley"
    assert res.hartley.axis_gap_px > _gap_min_px(stereo_paper().rig.cameras[1].spec)
    assert err["focal"] < 1e-6, f"focal error {100 * err['focal']:.2e} %"
    assert err["R_max"] < 1e-6, f"rotation entries off by {err['R_max']:.2e}"
    assert err["t_mm"] < 1e-6 * err["t_true_mm"], f"translation off by {err['t_mm']:.2e} mm"
    assert len(res.inlier_samples) == 500 and err["n_shared"] == 500
    assert 0.0 <= res.cost < 1e-12, f"cost (6) at the optimum {res.cost:.2e}"


@pytest.mark.parametrize("seed", range(5))
def test_noisy_stereo_bands(seed):
    """Sec. 4.1 setting: 500 poses, sigma = 1 px, one seed per case.

    Measured (seeds 0-4): focal error 0.20-0.60 % (the paper reports ~0.5 % at 1 px),
    rotation 0.13-0.40 deg, translation 4.1-5.7 mm (of 927 mm), 2-6 samples dropped by RANSAC.
    Bands, two-sided: focal 0.02-1.2 %, rotation 0.02-1.0 deg, translation 0.5-12 mm: ~2x above
    the worst seed, and an order of magnitude under the best so that a noise-free or
    noise-ignoring path cannot pass.
    """
    res, err = _calibrate(stereo_paper(), 500, 1.0, seed)
    assert res.focal_source == "hartley"
    assert 2e-4 < err["focal"] < 1.2e-2, f"focal error {100 * err['focal']:.3f} % outside 0.02-1.2 %"
    assert 0.02 < err["rot_deg"] < 1.0, f"rotation error {err['rot_deg']:.3f} deg outside 0.02-1.0 deg"
    assert 0.5 < err["t_mm"] < 12.0, f"translation error {err['t_mm']:.2f} mm outside 0.5-12 mm"
    assert len(res.inlier_samples) >= 490, f"RANSAC kept only {len(res.inlier_samples)} of 500 samples"


def test_degenerate_ring_pair_noise_free_is_exact():
    """Two cameras aimed at one point (optical axes meet exactly), 200 exact poses: the axis
    gap is ~0 (measured 2e-14 px), Hartley's focal is unusable, the field-of-view search must
    still land on the truth to 1e-6 relative (measured: f, R ~6e-16, t 4e-12 mm of 6000 mm)."""
    scene = ring_aimed(n_cams=2)
    res, err = _calibrate(scene, 200, 0.0, seed=0)
    assert res.hartley.axis_gap_px < 1e-6
    assert res.focal_source == "fov-search"
    assert err["focal"] < 1e-6, f"focal error {100 * err['focal']:.2e} %"
    assert err["R_max"] < 1e-6, f"rotation entries off by {err['R_max']:.2e}"
    assert err["t_mm"] < 1e-6 * err["t_true_mm"], (
        f"translation off by {err['t_mm']:.2e} mm of {err['t_true_mm']:.0f} mm")


@pytest.mark.parametrize("seed", range(3))
def test_degenerate_ring_pair_noisy_bands(seed):
    """ring_aimed(n_cams=2): cameras 6 m apart facing each other across the aim point, 300
    poses, sigma = 0.5 px. Measured over seeds 0-9: axis gap 0.002-0.09 px (threshold 25.6 px),
    always "fov-search"; focal error 0.14-1.32 %, rotation 0.19-0.64 deg, translation 13-59 mm,
    i.e. 0.2-1.0 % of the 6000 mm baseline: the wand-length scale inherits the focal error.
    (The brief's "20 mm" does not hold at this baseline: 6 of the 10 seeds exceed it.)
    Bands, two-sided: focal 0.02-2.5 %, rotation 0.02-1.5 deg, translation 1 mm - 2 % of the
    baseline (120 mm).
    """
    scene = ring_aimed(n_cams=2)
    res, err = _calibrate(scene, 300, 0.5, seed)
    assert res.hartley.axis_gap_px < 1.0, f"axis gap {res.hartley.axis_gap_px:.3g} px for meeting axes"
    assert res.focal_source == "fov-search"
    assert 2e-4 < err["focal"] < 2.5e-2, f"focal error {100 * err['focal']:.3f} % outside 0.02-2.5 %"
    assert 0.02 < err["rot_deg"] < 1.5, f"rotation error {err['rot_deg']:.3f} deg outside 0.02-1.5 deg"
    assert 1.0 < err["t_mm"] < 0.02 * err["t_true_mm"], (
        f"translation error {err['t_mm']:.1f} mm outside 1 mm - 2 % of {err['t_true_mm']:.0f} mm")


def test_ransac_overflow_on_a_clean_degenerate_session():
    """ring_aimed(n_cams=2), 150 poses, sigma = 0.5 px, no outliers, seed 25: a valid session
    that calibrate_pair must calibrate, as it does seeds 0-24 and 26-89 of the same setting.
    Regression: the first 4-sample RANSAC hypothesis has no whole inlier sample at 3 px (w = 0),
    which raised OverflowError in fundamental_ransac before its w**4 > 1e-12 guard."""
    res, err = _calibrate(ring_aimed(n_cams=2), 150, 0.5, seed=25)
    assert err["focal"] < 2.5e-2


def test_degenerate_pair_is_labelled_fov_search():
    """The docstring's contract: a degenerate pair (axis gap below the threshold) reports
    "fov-search". ring_aimed(n_cams=2), 500 poses, sigma = 0.5 px, seed 4 is the case where
    Hartley's meaningless f (382 px, axis gap 0.09 px) fell in the field-of-view range and its
    start won by ~1e-10 relative cost among 11 starts that all reached the same minimum, so the
    label came out "hartley" (before the two-stage start scoring). The label is still the
    winning start's, so this can recur whenever Hartley's start wins on a degenerate pair."""
    res, err = _calibrate(ring_aimed(n_cams=2), 500, 0.5, seed=4)
    assert res.hartley.axis_gap_px < _gap_min_px(ring_aimed(n_cams=2).rig.cameras[1].spec)
    assert err["focal"] < 2.5e-2
    assert res.focal_source == "fov-search", f"degenerate pair labelled {res.focal_source!r}"


def _ring_pair(n_poses, sigma_px, seed):
    scene = ring_aimed(n_cams=2)
    obs = generate_observations(scene, n_poses, sigma_px, np.random.default_rng(seed)).obs
    shared = obs.shared(0, 1)
    cam_i, cam_j = scene.rig.cameras
    return scene, obs.uv[0][shared], obs.uv[1][shared], cam_i, cam_j


@pytest.mark.parametrize("seed,hint", [(0, (1.1, 0.9)), (1, (1.1, 0.9)), (2, (1.1, 0.9)), (0, (1.05, None)),
                                       (1, (None, 0.95))])
def test_a_focal_hint_replaces_the_search_and_reaches_its_minimum(seed, hint):
    """A degenerate pair (ring_aimed, 300 poses, sigma 0.5 px) started from focals 5-10 % off the
    truth (``focal_hint``, what a start's earlier pairs give; one of them None: that camera's
    focal from :func:`wandcal.calib.focal.focal_given_other`) ends in the minimum the
    field-of-view search finds: focals and pose the same to 1e-6 relative (both refinements stop
    at tolerance 1e-14 in one basin; measured 2.5e-10 - 1.2e-8), labelled "other-pairs"."""
    scene, uv_i, uv_j, cam_i, cam_j = _ring_pair(300, 0.5, seed)
    searched = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(seed))
    hint = tuple(None if k is None else k * c.intrinsics.f_px for k, c in zip(hint, (cam_i, cam_j)))
    hinted = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(seed),
                            focal_hint=hint)
    assert searched.focal_source == "fov-search" and hinted.focal_source == "other-pairs"
    assert hinted.f_i == pytest.approx(searched.f_i, rel=1e-6) and hinted.f_j == pytest.approx(searched.f_j, rel=1e-6)
    np.testing.assert_allclose(hinted.j_from_i.R, searched.j_from_i.R, atol=1e-6)
    np.testing.assert_allclose(hinted.j_from_i.t, searched.j_from_i.t, rtol=0, atol=1e-6 * np.linalg.norm(searched.j_from_i.t))


def test_a_focal_hint_that_does_not_fit_the_wand_falls_back_to_the_search():
    """A hint 30 times too short (a field of view far wider than the lens's) starts cost (6)
    where it falls to the trivial solution or misfits the wand: the pair is then
    searched as without a hint ("fov-search") and lands where the search alone does (1e-6)."""
    scene, uv_i, uv_j, cam_i, cam_j = _ring_pair(300, 0.5, 0)
    searched = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(0))
    bad = (cam_i.intrinsics.f_px / 30.0, cam_j.intrinsics.f_px / 30.0)
    res = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(0), focal_hint=bad)
    assert res.focal_source == "fov-search"
    assert res.f_i == pytest.approx(searched.f_i, rel=1e-6) and res.f_j == pytest.approx(searched.f_j, rel=1e-6)


def test_a_focal_hint_outside_the_field_of_view_range_is_not_used():
    """Hints beyond the range's focal lengths (30-120 deg: a long lens's pairs, or a pair that ran
    off along its focal) count as missing: with both out the pair is searched as without a hint
    ("fov-search", the search's own minimum to 1e-6); with one out, the other's hint and the
    essential-matrix focal start it ("other-pairs")."""
    scene, uv_i, uv_j, cam_i, cam_j = _ring_pair(300, 0.5, 0)
    searched = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(0))
    out = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(0),
                         focal_hint=(2.0e6, 1.0))
    assert out.focal_source == "fov-search"
    assert out.f_i == pytest.approx(searched.f_i, rel=1e-6) and out.f_j == pytest.approx(searched.f_j, rel=1e-6)
    one = calibrate_pair(uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand, rng=np.random.default_rng(0),
                         focal_hint=(2.0e6, cam_j.intrinsics.f_px))
    assert one.focal_source == "other-pairs"
    assert one.f_i == pytest.approx(searched.f_i, rel=1e-6) and one.f_j == pytest.approx(searched.f_j, rel=1e-6)


def test_a_focal_hint_leaves_a_hartley_pair_alone():
    """Where Hartley's focal is usable (the paper's stereo rig) the hint is not used: the result
    is the same object-for-object as without it (a hint only replaces the field-of-view search)."""
    scene = stereo_paper()
    obs = generate_observations(scene, 200, 0.5, np.random.default_rng(0)).obs
    shared = obs.shared(0, 1)
    cam_i, cam_j = scene.rig.cameras
    args = (obs.uv[0][shared], obs.uv[1][shared], cam_i.spec, cam_j.spec, scene.wand)
    plain = calibrate_pair(*args, rng=np.random.default_rng(0))
    hinted = calibrate_pair(*args, rng=np.random.default_rng(0), focal_hint=(500.0, 3000.0))
    assert plain.focal_source == hinted.focal_source == "hartley"
    assert (plain.f_i, plain.f_j, plain.cost) == (hinted.f_i, hinted.f_j, hinted.cost)


def test_bad_input():
    spec = CameraSpec("c0", 1024, 768)
    wand = Wand(70.0, 140.0)
    with pytest.raises(ValueError, match=r"uv_i and uv_j must both be arrays of shape \(n, 3, 2\), got shapes"):
        calibrate_pair(np.zeros((10, 3, 2)), np.zeros((9, 3, 2)), spec, spec, wand)
    with pytest.raises(CalibrationError, match="share 2 wand samples, need at least 3"):
        calibrate_pair(np.zeros((2, 3, 2)), np.zeros((2, 3, 2)), spec, spec, wand)


@pytest.mark.parametrize("seed", range(2))
def test_fewer_agreeing_starts_and_a_looser_final_refinement_reach_the_same_minimum(seed, monkeypatch):
    """The resection start's settings (n_agree=2, final_tol=1e-5) against the defaults (3, the
    scoring's 1e-14), both scoring on 60 samples and refining the best start, on a degenerate ring pair (300 poses, sigma 0.5 px): one short refinement fewer
    (measured 2 + 1 against 3 + 1) and the same pair to 1e-4 relative in focal, 1e-3 deg and
    0.05 mm of the 6 m baseline (measured on seeds 0-5: at most 5.4e-6 relative, 1.9e-4 deg,
    0.024 mm; the looser final tolerance stops a converging refinement a step early)."""
    import wandcal.calib.pairwise as pairwise

    scene, uv_i, uv_j, cam_i, cam_j = _ring_pair(300, 0.5, seed)
    calls = []
    real = pairwise.refine_cost6
    monkeypatch.setattr(pairwise, "refine_cost6", lambda *a, **k: calls.append(k.get("max_nfev")) or real(*a, **k))
    args = (uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand)
    ref = calibrate_pair(*args, rng=np.random.default_rng(0), score_samples=60, n_refine=1)
    n_ref, calls[:] = len(calls), []
    fast = calibrate_pair(*args, rng=np.random.default_rng(0), score_samples=60, n_refine=1, n_agree=2,
                          final_tol=1e-5)
    assert ref.focal_source == fast.focal_source == "fov-search"
    assert len(calls) == n_ref - 1 and calls.count(None) == 1  # one full refinement, one short one fewer
    assert abs(fast.f_i / ref.f_i - 1) < 1e-4 and abs(fast.f_j / ref.f_j - 1) < 1e-4
    assert rotation_angle_deg(fast.j_from_i.R, ref.j_from_i.R) < 1e-3
    assert np.linalg.norm(fast.j_from_i.t - ref.j_from_i.t) < 0.05


@pytest.mark.parametrize("seed", range(2))
def test_no_full_refinement_returns_the_best_scored_start(seed, monkeypatch):
    """n_refine=0 (the resection start of a 2-camera rig): every refinement on the 60 scored
    samples, none on all 300; the result is the start the full refinement would have begun
    from, its cost that of the 60 samples scaled by 300 / 60 (to 1e-12: the same numbers), and
    as near the truth as a 60-sample pair is (measured on seeds 0-1: the worse focal 2.2 % and
    0.7 % off, bound 5 %; after the full refinement 1.1 % and 0.14 %, bound 2 %)."""
    import wandcal.calib.pairwise as pairwise

    scene, uv_i, uv_j, cam_i, cam_j = _ring_pair(300, 0.5, seed)
    calls = []
    real = pairwise.refine_cost6

    def spy(*a, **k):
        r = real(*a, **k)
        calls.append((a[4].shape[0], k.get("max_nfev"), r))
        return r

    monkeypatch.setattr(pairwise, "refine_cost6", spy)
    args = (uv_i, uv_j, cam_i.spec, cam_j.spec, scene.wand)
    quick = calibrate_pair(*args, rng=np.random.default_rng(0), score_samples=60, n_refine=0, n_agree=2)
    assert calls and all(n == 60 and nfev == 60 for n, nfev, _ in calls)
    best = min((r for _, _, r in calls), key=lambda r: r[3])
    assert (quick.f_i, quick.f_j) == best[:2]
    assert quick.cost == pytest.approx(best[3] * 300 / 60, rel=1e-12)
    calls.clear()
    full = calibrate_pair(*args, rng=np.random.default_rng(0), score_samples=60, n_refine=1, n_agree=2)
    assert [n for n, _, _ in calls].count(300) == 1
    for res, bound in ((quick, 0.05), (full, 0.02)):
        assert abs(res.f_i / cam_i.intrinsics.f_px - 1) < bound and abs(res.f_j / cam_j.intrinsics.f_px - 1) < bound


def degenerate_ring_pair():
    """The first pair of ``wandcal bench scale``'s 6-camera ring (every optical axis through one
    point: degenerate for Hartley's formula): ``(uv_i, uv_j, spec_i, spec_j, wand, f_true)``, the
    pixels (n, 3, 2) of the samples both see."""
    from wandcal.bench.peers import ring_session

    scene, sess = ring_session(6, 400)
    cams = scene.rig.cameras[:2]
    both = np.flatnonzero(sess.obs.seen()[0] & sess.obs.seen()[1])
    return sess.obs.uv[0, both], sess.obs.uv[1, both], cams[0].spec, cams[1].spec, scene.wand, cams[0].intrinsics.f_px


def _first_pair_scorings(monkeypatch, c_i, c_j, spec_i, spec_j, wand):
    """calibrate_pair as the resection start calls it for its first pair (scored on 60 samples,
    two starts agreeing, one full refinement): ``(result, the focal starts its short
    refinements started from)``."""
    from wandcal.calib import pairwise
    from wandcal.calib.resection_start import FIRST_AGREE, FIRST_FINAL_TOL, FIRST_SCORE_SAMPLES, START_REFINE_TOL

    starts, real = [], pairwise.refine_cost6

    def spy(f_i, f_j, *args, **kwargs):
        if kwargs.get("max_nfev") == 60:  # a short refinement, scoring a start
            starts.append((f_i, f_j))
        return real(f_i, f_j, *args, **kwargs)

    monkeypatch.setattr(pairwise, "refine_cost6", spy)
    res = calibrate_pair(c_i, c_j, spec_i, spec_j, wand, rng=np.random.default_rng(0),
                         score_samples=FIRST_SCORE_SAMPLES, n_refine=1, n_agree=FIRST_AGREE,
                         final_tol=FIRST_FINAL_TOL, refine_tol=START_REFINE_TOL)
    return res, starts


def test_a_degenerate_pairs_grid_middle_comes_before_its_hartley_focal(monkeypatch):
    """On the degenerate ring pair Hartley's focal is plausible (in the field-of-view range) but
    far off (345 px for lenses of ~800): the grid's middle two fields of view (70, 80 deg) are
    scored first, agree, and Hartley's is not scored; the pair is calibrated (focal within 2 %)."""
    from wandcal.calib.pairwise import DEGENERATE_HARTLEY_AFTER

    c_i, c_j, spec_i, spec_j, wand, f_true = degenerate_ring_pair()
    res, starts = _first_pair_scorings(monkeypatch, c_i, c_j, spec_i, spec_j, wand)
    assert res.focal_source == "fov-search" and res.hartley.axis_gap_px < 1.0
    assert 300 < res.hartley.f_i < 400 and f_true > 700
    grid = [(focal_from_fov(spec_i.width, d), focal_from_fov(spec_j.width, d)) for d in (70.0, 80.0)]
    assert DEGENERATE_HARTLEY_AFTER == 2 and np.allclose(sorted(starts), sorted(grid))
    assert abs(res.f_i / f_true - 1.0) < 0.02


def test_an_unscored_hartley_focal_is_tried_when_no_start_fits_the_wand(monkeypatch):
    """Where the starts scored do not fit the wand (wand_misfit forced above MAX_WAND_MISFIT), the
    extended search takes up a degenerate pair's Hartley focal that the agreement of the grid's
    middle two left unscored (and the narrow fields of view), and only those."""
    from wandcal.calib import pairwise

    c_i, c_j, spec_i, spec_j, wand, _ = degenerate_ring_pair()
    monkeypatch.setattr(pairwise, "wand_misfit", lambda *a: 1.0)
    searched, real = [], pairwise._best_start
    monkeypatch.setattr(pairwise, "_best_start", lambda starts, **k: searched.append(list(starts)) or real(starts, **k))
    res, scored = _first_pair_scorings(monkeypatch, c_i, c_j, spec_i, spec_j, wand)
    hartley = (res.hartley.f_i, res.hartley.f_j)
    assert len(searched) == 2 and hartley in searched[0] and hartley not in scored[:2]
    narrow = [(focal_from_fov(spec_i.width, 30.0 / k), focal_from_fov(spec_j.width, 30.0 / k))
              for k in pairwise.NARROW_FOV_FACTORS]
    assert searched[1] == [hartley] + narrow
