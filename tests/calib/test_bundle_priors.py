"""Known intrinsics in the bundle adjustment: the IntrinsicsPrior rows, the "fixed" model.

Scenes: four aimed cameras on a ring with principal points off the centre and radial
distortion (``_scene``), observed by ``generate_observations``; the start is the truth's
intrinsics (as a known-intrinsics start gives them) with every pose but the reference's
perturbed. Errors are against the truth in the reference camera's frame. Numbers quoted were
measured on this machine (2 cores) on 2026-12-24.
"""

import dataclasses

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_problem import BundleState, build_problem, pack, residuals
from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig
from wandcal.calib.evaluate import rig_in_camera_frame
from wandcal.calib.priors import IntrinsicsPrior, default_prior_sigmas
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed

from .conftest import jacobian_column_error


def _scene():
    return ring_aimed(4, 1500.0, 750.0, focal_px=[800.0, 900.0, 1000.0, 850.0], pp_offset_px=[10.0, -5.0],
                      dist=[0.1, -0.05, 0.0, 0.0, 0.0])


def _poses_perturbed(rig: Rig, rng, rot_deg: float = 1.0, pos_mm: float = 20.0) -> Rig:
    """``rig`` with every camera's pose but the first's perturbed, intrinsics untouched."""
    cams = [rig.cameras[0]]
    for c in rig.cameras[1:]:
        R = matrix_from_rotvec(rng.normal(0.0, np.radians(rot_deg), 3)) @ c.pose.R
        cams.append(Camera(c.name, c.width, c.height, c.intrinsics,
                           Pose(R, -R @ (c.pose.center + rng.normal(0.0, pos_mm, 3)))))
    return Rig(tuple(cams), rig.world_frame)


def _intrinsic_vector(cam: Camera) -> np.ndarray:
    i = cam.intrinsics
    return np.array([i.fx, i.fy, i.cx, i.cy, *i.dist])


def test_prior_is_validated():
    v = np.tile([800.0, 320.0, 240.0, 0.0, 0.0, 0.0, 0.0, 0.0], (2, 1))
    s = np.tile(default_prior_sigmas(800.0, 640, 480), (2, 1))
    p = IntrinsicsPrior(v, s, ("a", "b"))
    assert p.n_cams == 2 and p.has_pp.all() and not p.values.flags.writeable
    bad = [(dict(values=v[:, :7]), "values"), (dict(sigmas=s[:1]), "sigmas"),
           (dict(sigmas=np.where(np.eye(2, 8, dtype=bool), 0.0, s)), "> 0"),
           (dict(sigmas=np.where(np.eye(2, 8, dtype=bool), np.nan, s)), "> 0"),
           (dict(values=np.where(np.eye(2, 8, dtype=bool), -1.0, v)), "positive focal"),
           (dict(sigmas=np.where(np.eye(2, 8, k=1, dtype=bool), np.inf, s)), "cx and cy"),
           (dict(camera_names=("a",)), "camera_names")]
    for change, word in bad:
        kwargs = dict(values=v, sigmas=s, camera_names=("a", "b"), **{})
        kwargs.update(change)
        with pytest.raises(ValueError, match=word):
            IntrinsicsPrior(**kwargs)
    # defaults: 2 % focal, 1 % of the width for pp, 0.05 radial, 0.002 tangential
    assert np.allclose(s[0], [16.0, 6.4, 6.4, 0.05, 0.05, 0.002, 0.002, 0.05])


def test_from_cameras_takes_the_cameras_and_the_overrides():
    rig = _scene().rig
    p = IntrinsicsPrior.from_cameras(rig.cameras, {"k3": np.inf, "pp": 2.0}, {"cam1": {"f": 1.5}})
    assert p.camera_names == tuple(rig.names)
    for k, cam in enumerate(rig.cameras):
        assert p.values[k, 0] == cam.intrinsics.f_px and np.array_equal(p.values[k, 3:], cam.intrinsics.dist)
        assert p.sigmas[k, 1] == p.sigmas[k, 2] == 2.0 and p.sigmas[k, 7] == np.inf
    assert p.sigmas[1, 0] == 1.5 and p.sigmas[0, 0] == pytest.approx(0.02 * 800.0)
    # k4 is a fisheye term: no slot of a pinhole camera, so nothing changes
    assert np.array_equal(IntrinsicsPrior.from_cameras(rig.cameras, {"k4": 1.0}).sigmas,
                          IntrinsicsPrior.from_cameras(rig.cameras).sigmas)
    for kwargs, word in [(dict(sigmas={"k5": 1.0}), "slot"), (dict(sigmas={"f": 0.0}), "> 0"),
                         (dict(sigmas_by_camera={"camX": {"f": 1.0}}), "camX")]:
        with pytest.raises(ValueError, match=word):
            IntrinsicsPrior.from_cameras(rig.cameras, **kwargs)
    summary = p.summary()
    assert set(summary) == set(rig.names) and "k3" not in summary["cam0"] and summary["cam1"]["f"]["sigma"] == 1.5


def _problem(model: str, prior: IntrinsicsPrior, noise_px: float = 0.7):
    scene = _scene()
    sess = generate_observations(scene, 20, 0.5, np.random.default_rng(0))
    cams = scene.rig.cameras
    m = sess.markers_mm
    d = (m[:, 2] - m[:, 0]) / np.linalg.norm(m[:, 2] - m[:, 0], axis=1, keepdims=True)
    intr = np.stack([[c.intrinsics.f_px, c.intrinsics.cx, c.intrinsics.cy, *c.intrinsics.dist] for c in cams])
    state = BundleState(np.stack([c.pose.R for c in cams]), np.stack([c.pose.center for c in cams]), intr,
                        np.ones((4, 2)), 0.5 * (m[:, 0] + m[:, 2]), d)
    return build_problem(state, model, 0, sess.obs.seen(), sess.obs.uv, scene.wand,
                         image_centers=np.tile([511.5, 383.5], (4, 1)), prior_weight=0.01,
                         intrinsics_prior=prior, prior_noise_px=noise_px)


def test_prior_rows_and_their_jacobian():
    """Model "full"; cameras 0, 1 with a prior on every slot (off the state's values), camera 2 with
    a focal-only prior, camera 3 none. Rows: the image-centre pp prior for cameras 2 and 3 only
    (their known-intrinsics prior has no pp), then one row per finite-sigma slot, each
    ``(x - value) noise / sigma``. The analytic Jacobian matches central differences to 1e-5 of
    each column's largest entry (the existing Jacobian test's bound; measured 7e-7)."""
    rng = np.random.default_rng(5)
    values = np.tile([850.0, 520.0, 380.0, 0.08, -0.04, 1e-3, -1e-3, 0.01], (4, 1)) + rng.normal(0, 1e-3, (4, 8))
    sigmas = np.tile([10.0, 5.0, 5.0, 0.05, 0.05, 0.002, 0.002, 0.05], (4, 1))
    sigmas[2, 1:] = np.inf
    sigmas[3] = np.inf
    prior = IntrinsicsPrior(values, sigmas)
    problem = _problem("full", prior)
    n_rep = 2 * problem.markers_per_view * problem.n_obs
    assert list(problem.prior_cams) == [2, 3]
    assert problem.n_prior_rows == 4 + 8 + 8 + 1 and problem.n_residuals == n_rep + 21
    x = pack(problem) + rng.normal(0.0, 1e-2, problem.n_params)
    r = residuals(problem, x)[n_rep + 4:]
    cols = problem.cam_cols
    want = [(x[cols[k, 6 + i]] - values[k, i]) * 0.7 / sigmas[k, i] for k in range(3) for i in range(8)
            if np.isfinite(sigmas[k, i])]
    assert np.allclose(r, want, rtol=1e-12, atol=0)
    rel, J, Jn = jacobian_column_error(problem, x)
    assert rel < 1e-5, f"Jacobian column error {rel:.2e} (relative)"
    # a model that frees only f keeps one row per camera with a focal sigma, no pp rows
    problem_f = _problem("f", prior)
    assert problem_f.prior_cams.size == 0 and list(problem_f.prior_row_slot) == [6, 6, 6]
    # "fixed" frees no intrinsic: no prior rows at all, only poses (the reference has none)
    problem_fixed = _problem("fixed", prior)
    assert problem_fixed.n_prior_rows == 0 and problem_fixed.n_cam_params == 18


def test_fixed_refines_the_poses_alone():
    """Noise-free, intrinsics at the truth (pp off the centre, k1, k2), poses perturbed (1 deg,
    20 mm): model "fixed" keeps every intrinsic bit-identical and the poses come back to 1e-9
    relative (measured 2.4e-11)."""
    scene = _scene()
    sess = generate_observations(scene, 100, 0.0, np.random.default_rng(1))
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = _poses_perturbed(truth, np.random.default_rng(2))
    res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="fixed"))
    assert res.model == "fixed" and res.success and not res.rejected and res.model_scores == {}
    for cam, cam0 in zip(res.rig.cameras, start.cameras):
        assert np.array_equal(_intrinsic_vector(cam), _intrinsic_vector(cam0)), cam.name
        t = truth[cam.name]
        err = max(np.abs(cam.pose.R - t.pose.R).max(),
                  np.linalg.norm(cam.pose.center - t.pose.center) / max(1.0, np.linalg.norm(t.pose.center)))
        assert err < 1e-9, f"{cam.name}: pose {err:.1e} relative"
        u = res.uncertainties[cam.name]
        assert u["f_px"] == u["cx_px"] == u["k1"] == 0.0
    assert res.uncertainties["cam1"]["position_mm"] > 0


def _fit(sess, start, scene, prior, model="f+pp+k2"):
    cfg = BundleConfig(intrinsics=model, pp_prior_sigma_frac=0.0)
    return bundle_adjust(sess.obs, start, scene.wand, cfg, intrinsics_prior=prior)


def test_tiny_and_huge_sigmas_are_fixed_and_free():
    """sigma 0.5 px, 60 samples, model f+pp+k2, no image-centre pp prior (so that only the known
    prior differs), the start's intrinsics 1 % / 3 px / 0.01 (k1) off the truth and the prior at
    the start. ``d(a, b)``: largest difference over the cameras of f, cx, cy (px), 100 k1, 10 k2,
    plus the largest camera-centre difference (mm). Free vs fixed: D = d(free, fixed) measured
    36-58 over seeds 0-2 (bound 5-500: the data move the intrinsics and the poses). A prior of
    1e-6 x the default sigmas gives d(prior, fixed) <= 1e-6 D (measured <= 1.4e-9 D, the solve's
    tolerance: its pull is 1e12 times the data's); 1e6 x gives d(prior, free) <= 1e-6 D
    (measured <= 8.6e-9 D)."""
    scene = _scene()
    truth = rig_in_camera_frame(scene.rig, "cam0")
    for seed in range(3):
        rng = np.random.default_rng(10 + seed)
        sess = generate_observations(scene, 60, 0.5, rng)
        cams = []
        for c in _poses_perturbed(truth, rng).cameras:
            i = c.intrinsics
            f = 1.0 + rng.choice([-0.01, 0.01])
            dist = i.dist + np.array([rng.choice([-0.01, 0.01]), 0.0, 0.0, 0.0, 0.0])
            cams.append(dataclasses.replace(c, intrinsics=dataclasses.replace(
                i, fx=i.fx * f, fy=i.fy * f, cx=i.cx + 3.0, cy=i.cy - 3.0, dist=dist)))
        start = Rig(tuple(cams), truth.world_frame)
        base = IntrinsicsPrior.from_cameras(start.cameras)
        free = _fit(sess, start, scene, None)
        fixed = _fit(sess, start, scene, None, "fixed")
        tiny = _fit(sess, start, scene, IntrinsicsPrior(base.values, base.sigmas * 1e-6))
        huge = _fit(sess, start, scene, IntrinsicsPrior(base.values, base.sigmas * 1e6))

        def d(a, b):
            out = 0.0
            for ca, cb in zip(a.rig.cameras, b.rig.cameras):
                ia, ib = ca.intrinsics, cb.intrinsics
                out = max(out, abs(ia.f_px - ib.f_px), abs(ia.cx - ib.cx), abs(ia.cy - ib.cy),
                          100 * abs(ia.dist[0] - ib.dist[0]), 10 * abs(ia.dist[1] - ib.dist[1]))
            return out + max(np.linalg.norm(ca.pose.center - cb.pose.center)
                             for ca, cb in zip(a.rig.cameras, b.rig.cameras))

        D = d(free, fixed)
        assert 5.0 < D < 500.0, f"seed {seed}: free vs fixed {D:.3g}"
        assert d(tiny, fixed) <= 1e-6 * D, f"seed {seed}: tiny prior vs fixed {d(tiny, fixed):.3g} (D {D:.3g})"
        assert d(huge, free) <= 1e-6 * D, f"seed {seed}: huge prior vs free {d(huge, free):.3g} (D {D:.3g})"
        assert set(tiny.intrinsics_prior) == set(truth.names)
        assert tiny.intrinsics_prior["cam1"]["k1"]["free"] and not tiny.intrinsics_prior["cam1"]["p1"]["free"]
        assert free.intrinsics_prior == {}


def test_a_prior_at_the_truth_helps_few_samples():
    """30 wand samples, sigma 0.5 px, model f+pp+k2, start at the true intrinsics, poses 1 deg /
    20 mm off; the prior at the truth against no known prior (the image-centre pp prior only).
    RMS focal error over the cameras, pooled over seeds 100-111: measured 0.473 % without; with
    the default sigmas (2 % focal, 1 % width pp, 0.05 k1/k2) 0.396 % (ratio 0.84; seeds
    200-211: 0.76), with the focal sigma tightened to 0.5 % 0.165 % (ratio 0.35; 0.31). The
    default focal sigma is 4x the data's focal error here, so most of its help comes through the
    pp and distortion slots. Bounds: ratio 0.6-0.95 (default) and 0.2-0.5 (0.5 % focal): the prior
    helps, and the 30 samples still count. The auto choice runs with the prior too: the
    intrinsics f holds are the prior's (the truth), and the score test at f's training fit (the
    prior in its linearisation) leaves every richer model within its limit (seed 111: chi2 6.4 /
    8.6 / 9.4 of limits 24.8 / 39.5 / 58.8; seeds 100-111 at most 18.6 for full), so only f is
    fitted; fitting every model chose f as well on those seeds (the rigs within 1e-7 % focal)."""
    scene = _scene()
    truth = rig_in_camera_frame(scene.rig, "cam0")
    default = IntrinsicsPrior.from_cameras(truth.cameras)
    sig = default.sigmas.copy()
    sig[:, 0] = 0.005 * default.values[:, 0]
    priors = {"none": None, "default": default, "f 0.5 %": IntrinsicsPrior(default.values, sig)}
    errs = {k: [] for k in priors}
    for seed in range(100, 112):
        rng = np.random.default_rng(seed)
        sess = generate_observations(scene, 30, 0.5, rng)
        start = _poses_perturbed(truth, rng)
        for name, prior in priors.items():
            res = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="f+pp+k2"), intrinsics_prior=prior)
            errs[name] += [100 * (c.intrinsics.f_px / truth[c.name].intrinsics.f_px - 1) for c in res.rig.cameras]
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
    text = ", ".join(f"{k} {v:.3f} %" for k, v in rms.items())
    assert 0.6 < rms["default"] / rms["none"] < 0.95, f"RMS focal error: {text}"
    assert 0.2 < rms["f 0.5 %"] / rms["none"] < 0.5, f"RMS focal error: {text}"
    res = bundle_adjust(sess.obs, start, scene.wand, intrinsics_prior=default)
    assert res.model == "f" and set(res.model_scores) == {"f"}, (res.model_scores, res.model_tests)
    assert set(res.model_tests) == {"f+pp", "f+pp+k2", "full"}
    assert all(t["chi2"] <= t["limit"] and t["camera_chi2"] <= t["camera_limit"] for t in res.model_tests.values())


def test_a_prior_for_other_cameras_is_refused():
    scene = _scene()
    sess = generate_observations(scene, 30, 0.5, np.random.default_rng(0))
    prior = IntrinsicsPrior.from_cameras(scene.rig.cameras[:3])
    with pytest.raises(ValueError, match="one row per initial rig camera"):
        bundle_adjust(sess.obs, scene.rig, scene.wand, intrinsics_prior=prior)
    renamed = IntrinsicsPrior(IntrinsicsPrior.from_cameras(scene.rig.cameras).values,
                              IntrinsicsPrior.from_cameras(scene.rig.cameras).sigmas, ("a", "b", "c", "d"))
    with pytest.raises(ValueError, match="one row per initial rig camera"):
        bundle_adjust(sess.obs, scene.rig, scene.wand, intrinsics_prior=renamed)
    with pytest.raises(ValueError, match="intrinsics_prior"):
        bundle_adjust(sess.obs, scene.rig, scene.wand, intrinsics_prior="cam.txt")


def test_from_cameras_of_a_fisheye_camera_uses_its_own_slots():
    rig = _scene().rig
    fish = Intrinsics(800.0, 800.0, 320.0, 240.0, [0.04, -0.01, 0.002, -0.0005], "fisheye")
    cams = (Camera(rig.cameras[0].name, rig.cameras[0].width, rig.cameras[0].height, fish, rig.cameras[0].pose),
            *rig.cameras[1:])
    p = IntrinsicsPrior.from_cameras(cams, {"k4": 0.01, "p1": 0.5})
    assert p.models == ("fisheye",) + ("pinhole",) * (len(cams) - 1)
    assert np.array_equal(p.values[0], [800.0, 320.0, 240.0, 0.04, -0.01, 0.002, -0.0005, 0.0])
    # k1..k3 radial defaults, k4 overridden, the unused eighth slot without a prior; p1 is not a fisheye term
    assert np.array_equal(p.sigmas[0, 3:], [0.05, 0.05, 0.05, 0.01, np.inf])
    assert p.sigmas[1, 5] == 0.5 and p.sigmas[1, 6] == 0.002
    assert set(p.summary()["cam0"]) == {"f", "cx", "cy", "k1", "k2", "k3", "k4"}
