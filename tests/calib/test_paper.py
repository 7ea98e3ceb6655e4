"""The paper's multi-camera method end to end on its own simulations (Fu, Quan, Cai, sec. 4).

Reference numbers (``wandcal bench paper --seeds 6``, this machine, 2026-12-13): six-camera rig,
sigma = 0.5 px, 400 poses, worst camera over seeds 0-5: focal 0.39-2.26 %, rotation
0.58-1.55 deg, Table 4 distance error 7.6-21.3 mm, camera-centre error 14-33 mm. The paper
prints 0.46 %, 0.48 deg (largest Euler-angle error) and 6.7 mm; METHOD.md explains why a faithful
cost (6) lands at 1-2 %, 1-1.5 deg and 10-20 mm.
"""

import numpy as np
import pytest

from wandcal.calib.errors import CalibrationError
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import PaperConfig, calibrate_paper
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed, six_paper, stereo_paper


def _specs(scene):
    return [c.spec for c in scene.rig.cameras]


def _errors(scene, sess, **kw):
    res = calibrate_paper(sess.obs, _specs(scene), scene.wand, **kw)
    return res, compare_rigs(res.rig, rig_in_camera_frame(scene.rig, res.reference))


@pytest.mark.parametrize("make_scene,n_poses", [(stereo_paper, 500), (six_paper, 400)])
def test_noise_free_observations_return_the_exact_rig(make_scene, n_poses):
    """sigma = 0: focal, rotation and position relative errors <= 1e-6 (measured ~1e-12)."""
    scene = make_scene()
    sess = generate_observations(scene, n_poses, 0.0, np.random.default_rng(3))
    res, errs = _errors(scene, sess)
    truth = rig_in_camera_frame(scene.rig, res.reference)
    for cam in res.rig.cameras:
        t = truth[cam.name]
        assert abs(cam.intrinsics.f_px / t.intrinsics.f_px - 1) < 1e-6, cam.name
        assert np.abs(cam.pose.R - t.pose.R).max() < 1e-6, cam.name
        assert np.linalg.norm(cam.pose.t - t.pose.t) <= 1e-6 * max(np.linalg.norm(t.pose.t), 1.0), cam.name


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_six_camera_rig_matches_the_papers_graph_and_bands(seed):
    """Table 1 rig, sigma = 0.5 px, 400 poses: the paper's view graph, and the worst camera
    within 2.5 % focal, 1.6 deg rotation, 25 mm Table-4 distance and 40 mm centre error (the
    measured ranges in the module docstring plus a margin); lower bounds show the noise acts."""
    scene = six_paper()
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
    res = calibrate_paper(sess.obs, _specs(scene), scene.wand, reference="cam0")
    edges = {(a, b) for a, b, _ in res.graph.edges}
    assert ("cam0", "cam3") not in edges
    assert res.graph.paths["cam3"] == ("cam3", "cam4", "cam0")
    assert res.graph.paths["cam5"] == ("cam5", "cam4", "cam0")
    errs = compare_rigs(res.rig.transformed(scene.rig["cam0"].pose, "reference"), scene.rig)
    worst_f = max(e.focal_pct for e in errs)
    worst_r = max(e.rotation_deg for e in errs)
    worst_d = max(abs(e.distance_mm) for e in errs)
    worst_c = max(e.position_mm for e in errs)
    assert 0.05 < worst_f < 2.5, f"worst focal error {worst_f:.3f} %"
    assert 0.05 < worst_r < 1.6, f"worst rotation error {worst_r:.3f} deg"
    assert 1.0 < worst_d < 25.0, f"worst Table-4 distance error {worst_d:.2f} mm"
    assert 2.0 < worst_c < 40.0, f"worst camera-centre error {worst_c:.2f} mm"


@pytest.mark.parametrize("seed", [0, 1])
def test_ring_aimed_at_one_point_calibrates_through_the_fov_search(seed):
    """Four cameras aimed at one point, 1.5 m away (every pair exactly degenerate for Hartley):
    every pair goes through the field-of-view search, and the worst camera stays within the
    six-camera bands (measured on ring6, seeds 0-2: 0.41-0.56 %, 0.34-0.51 deg, 19-27 mm)."""
    scene = ring_aimed(n_cams=4, radius_mm=1500.0, height_mm=750.0)
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
    res, errs = _errors(scene, sess)
    assert {p.focal_source for p in res.pairs} == {"fov-search"}
    assert all(p.axis_gap_px < 1.0 for p in res.pairs)
    worst_f = max(e.focal_pct for e in errs)
    worst_r = max(e.rotation_deg for e in errs)
    worst_c = max(e.position_mm for e in errs)
    assert 0.01 < worst_f < 2.5, f"worst focal error {worst_f:.3f} %"
    assert 0.01 < worst_r < 1.6, f"worst rotation error {worst_r:.3f} deg"
    assert 1.0 < worst_c < 40.0, f"worst camera-centre error {worst_c:.2f} mm"


def _blank(obs: WandObservations, keep: dict) -> WandObservations:
    """Observations where camera ``c`` sees only the samples in ``keep[c]`` (a slice)."""
    uv = np.full_like(obs.uv, np.nan)
    for name, sl in keep.items():
        k = obs.index(name)
        uv[k, sl] = obs.uv[k, sl]
    return WandObservations(obs.camera_names, obs.frames, uv)


@pytest.fixture(scope="module")
def ring4():
    scene = ring_aimed(n_cams=4, radius_mm=1500.0, height_mm=750.0)
    return scene, generate_observations(scene, 120, 0.2, np.random.default_rng(11))


def test_disconnected_graph_calibrates_the_largest_group_and_names_the_rest(ring4):
    scene, sess = ring4
    obs = _blank(sess.obs, {"cam0": slice(0, 60), "cam1": slice(0, 60), "cam2": slice(0, 60),
                            "cam3": slice(60, 120)})
    res = calibrate_paper(obs, _specs(scene), scene.wand)
    assert res.rig.names == ["cam0", "cam1", "cam2"]
    (name, why), = res.graph.left_out
    assert name == "cam3" and "shares at most 0 wand samples" in why


def test_two_groups_name_the_group_left_out(ring4):
    scene, sess = ring4
    obs = _blank(sess.obs, {"cam0": slice(0, 50), "cam1": slice(0, 50), "cam2": slice(50, 120),
                            "cam3": slice(50, 120)})
    res = calibrate_paper(obs, _specs(scene), scene.wand)
    assert res.rig.names == ["cam2", "cam3"]  # 70 shared samples beat 50
    assert res.reference == "cam2"
    reasons = dict(res.graph.left_out)
    assert set(reasons) == {"cam0", "cam1"}
    assert "its group (cam0, cam1)" in reasons["cam0"] and "cam2" in reasons["cam0"]


def test_camera_that_never_sees_the_wand_is_named(ring4):
    scene, sess = ring4
    obs = _blank(sess.obs, {"cam0": slice(0, 120), "cam1": slice(0, 120), "cam2": slice(0, 120),
                            "cam3": slice(0, 0)})
    res = calibrate_paper(obs, _specs(scene), scene.wand)
    assert dict(res.graph.left_out) == {"cam3": "sees all three markers A, B, C in no frame"}


def test_no_pair_with_enough_shared_samples_raises_calibration_error(ring4):
    scene, sess = ring4
    obs = _blank(sess.obs, {"cam0": slice(0, 7), "cam1": slice(0, 7), "cam2": slice(7, 14),
                            "cam3": slice(14, 120)})
    with pytest.raises(CalibrationError, match="no pair of cameras shares 8 or more wand samples: wave the wand"):
        calibrate_paper(obs, _specs(scene), scene.wand)


def test_isolated_reference_raises_calibration_error(ring4):
    scene, sess = ring4
    obs = _blank(sess.obs, {"cam0": slice(0, 3), "cam1": slice(0, 120), "cam2": slice(0, 120),
                            "cam3": slice(0, 120)})
    with pytest.raises(CalibrationError, match="reference camera cam0 shares fewer than 8"):
        calibrate_paper(obs, _specs(scene), scene.wand, reference="cam0")


def test_bad_arguments_raise_value_error(ring4):
    scene, sess = ring4
    with pytest.raises(ValueError, match="no image size .* cam3"):
        calibrate_paper(sess.obs, _specs(scene)[:3], scene.wand)
    with pytest.raises(ValueError, match="reference camera 'camX'"):
        calibrate_paper(sess.obs, _specs(scene), scene.wand, reference="camX")
    with pytest.raises(ValueError, match="min_shared"):
        PaperConfig(min_shared=2)
    with pytest.raises(ValueError, match="rho1"):
        PaperConfig(rho1=0.0)


def test_max_pair_samples_uses_a_subset_and_keeps_the_bands(ring4):
    """A start for the bundle adjustment from at most 40 of each pair's 120 samples (the focal
    starts scored on 13 of them, the best one refined on the 40, to 1e-8): n_shared still counts
    them all, at most 40 are used, and the rig stays within the paper bands (0.2 px noise;
    measured worst 0.31 %, 0.17 deg, 13.5 mm, as when every start was scored on the 40 and
    refined to 1e-14)."""
    scene, sess = ring4
    res = calibrate_paper(sess.obs, _specs(scene), scene.wand, config=PaperConfig(max_pair_samples=40))
    assert all(p.n_shared == 120 and p.n_inliers <= 40 for p in res.pairs)
    errs = compare_rigs(res.rig, rig_in_camera_frame(scene.rig, res.reference))
    assert max(e.focal_pct for e in errs) < 2.5 and max(e.rotation_deg for e in errs) < 1.6
    assert max(e.position_mm for e in errs) < 40.0
    with pytest.raises(ValueError, match="max_pair_samples"):
        PaperConfig(max_pair_samples=5)


def test_scoring_the_focal_starts_on_a_subset_finds_the_same_minimum():
    """The bundle start's shortcuts (calibrate_pair(score_samples=200, n_refine=1,
    refine_tol=1e-8), what max_pair_samples turns on): two degenerate pairs of an aimed ring (600
    shared samples, sigma 0.5 px) land in the minimum that scoring on all samples and refining
    the best two to 1e-14 finds. Measured: focal 1.2e-5 px, translation 5e-5 mm, cost (6) 7e-14
    relative apart; bounds 0.01 px, 0.01 mm, 1e-9."""
    from wandcal.calib.pairwise import calibrate_pair

    scene = ring_aimed(n_cams=6, radius_mm=1500.0, height_mm=750.0)
    o = generate_observations(scene, 1500, 0.5, np.random.default_rng(3)).obs
    specs = _specs(scene)
    for a, b in [(0, 1), (1, 3)]:
        idx = o.shared(a, b)[:600]
        args = (o.uv[a, idx], o.uv[b, idx], specs[a], specs[b], scene.wand)
        full = calibrate_pair(*args, rng=np.random.default_rng(0))
        fast = calibrate_pair(*args, rng=np.random.default_rng(0), score_samples=200, n_refine=1, refine_tol=1e-8)
        assert full.focal_source == fast.focal_source == "fov-search"
        assert abs(full.f_i - fast.f_i) < 0.01 and abs(full.f_j - fast.f_j) < 0.01, (a, b)
        assert np.abs(full.j_from_i.t - fast.j_from_i.t).max() < 0.01, (a, b)
        assert abs(fast.cost / full.cost - 1.0) < 1e-9, (a, b)
    with pytest.raises(ValueError, match="score_samples"):
        calibrate_pair(*args, score_samples=2)
    with pytest.raises(ValueError, match="n_refine"):
        calibrate_pair(*args, n_refine=-1)
    with pytest.raises(ValueError, match="refine_tol"):
        calibrate_pair(*args, refine_tol=0.0)


def test_a_pair_that_cannot_be_calibrated_leaves_the_graph(ring4, monkeypatch):
    """A pair whose calibration fails (studio12, seed 11: cam3-cam11, 132 exact shared samples,
    no focal start converged) is dropped and its cameras reached through other pairs; a camera
    whose every pair fails is left out with the pairs' reasons — the rest still calibrate."""
    import wandcal.calib.paper as paper

    scene, sess = ring4
    real = paper.calibrate_pair

    def failing(uv_i, uv_j, spec_i, spec_j, *args, **kwargs):
        if "cam3" in (spec_i.name, spec_j.name) or {spec_i.name, spec_j.name} == {"cam0", "cam1"}:
            raise CalibrationError(f"cameras {spec_i.name}, {spec_j.name}: no focal length start led to a valid pair")
        return real(uv_i, uv_j, spec_i, spec_j, *args, **kwargs)

    monkeypatch.setattr(paper, "calibrate_pair", failing)
    res, errs = _errors(scene, sess)
    assert res.rig.names == ["cam0", "cam1", "cam2"]  # cam1 reached through cam2
    assert all((p.cam_i, p.cam_j) != ("cam0", "cam1") for p in res.pairs)
    (name, why), = res.graph.left_out
    assert name == "cam3" and "could not be calibrated" in why and "cam0-cam3" in why
    # 120 poses at 0.2 px: the paper's method alone, loose bands (measured < 0.3 %, < 0.3 deg).
    assert max(e.focal_pct for e in errs) < 2.0 and max(e.rotation_deg for e in errs) < 2.0


def test_a_bundle_start_takes_fewer_pairs_and_focals_from_earlier_pairs():
    """The bundle start (max_pair_samples) on a 6-camera aimed ring (every pair degenerate, 400
    samples, sigma 0.5 px): each camera nominates at most START_PAIRS_PER_CAMERA pairs, so it
    calibrates fewer pairs than the paper (measured 9 vs 14 of 15), and a pair that
    has a camera with a focal from earlier pairs starts from it ("other-pairs", measured 8 of 9);
    the paper's own run never does. The start rig within the noisy-ring bands of this module
    (measured worst 0.77 %, 0.38 deg, 26 mm; the paper's 0.61 %, 0.38 deg, 26 mm)."""
    from wandcal.calib.paper import START_PAIRS_PER_CAMERA

    scene = ring_aimed(n_cams=6, radius_mm=1500.0, height_mm=750.0)
    o = generate_observations(scene, 400, 0.5, np.random.default_rng(0)).obs
    full = calibrate_paper(o, _specs(scene), scene.wand)
    start = calibrate_paper(o, _specs(scene), scene.wand, config=PaperConfig(max_pair_samples=600))
    assert len(start.pairs) < len(full.pairs)
    path_edges = {tuple(sorted(p[k:k + 2])) for p in start.graph.paths.values() for k in range(len(p) - 1)}
    for cam in (c.name for c in scene.rig.cameras):
        extra = [p for p in start.pairs if cam in (p.cam_i, p.cam_j) and (p.cam_i, p.cam_j) not in path_edges]
        assert len(extra) <= 2 * START_PAIRS_PER_CAMERA  # its own nominations and at most as many of others'
    sources = [p.focal_source for p in start.pairs]
    assert "other-pairs" in sources and "fov-search" in sources
    assert all(p.focal_source == "fov-search" for p in full.pairs)
    errs = compare_rigs(start.rig, rig_in_camera_frame(scene.rig, start.reference))
    assert 0.02 < max(e.focal_pct for e in errs) < 2.5 and 0.02 < max(e.rotation_deg for e in errs) < 1.6
    assert 1.0 < max(e.position_mm for e in errs) < 80.0
