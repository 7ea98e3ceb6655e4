"""Starting wand poses: which samples score the single-camera candidates, and that the cheaper
scoring starts as well as scoring every candidate everywhere."""

import numpy as np
import pytest

from wandcal.calib import bundle_init
from wandcal.calib.bundle_init import _candidate_costs, _needs_single_camera_candidates, initial_wand_poses
from wandcal.calib.observations import WandObservations
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed


def test_few_views_and_undefined_triangulations_always_score_every_candidate():
    n_views = np.array([2, 6, 7, 7, 7, 7, 7, 12])
    worst = np.array([50.0, 50.0, 1.0, 1.1, 0.9, 2.9, 3.5, np.inf])
    # the median over the 7+ view samples with a finite error (1.0, 1.1, 0.9, 2.9, 3.5) is 1.1:
    # the limit 3.3 px flags 3.5 px, not 2.9
    got = _needs_single_camera_candidates(n_views, worst)
    assert got.tolist() == [True, True, False, False, False, False, True, True]
    assert _needs_single_camera_candidates(np.array([8, 9]), np.array([np.nan, np.inf])).all()


@pytest.fixture(scope="module")
def corrupted_ring():
    """12 cameras that all see each of 300 samples (sigma 0.5 px, seed 12); sample 0 has one view
    with A and C exchanged, sample 1 one view shifted by 40 px."""
    scene = ring_aimed(n_cams=12, radius_mm=1500.0, height_mm=750.0)
    sess = generate_observations(scene, 300, 0.5, np.random.default_rng(12))
    uv = sess.obs.uv.copy()
    seen = sess.obs.seen()
    k0, k1 = np.flatnonzero(seen[:, 0])[1], np.flatnonzero(seen[:, 1])[2]
    uv[k0, 0] = uv[k0, 0, ::-1]
    uv[k1, 1] += 40.0
    return scene, sess, WandObservations(sess.obs.camera_names, sess.obs.frames, uv, sess.obs.marker_names)


def test_many_view_start_is_the_full_scorings(corrupted_ring, monkeypatch):
    scene, sess, obs = corrupted_ring
    seen = obs.seen()
    assert seen.sum(axis=0).min() == 12  # every sample beyond ALL_CANDIDATES_VIEWS
    two = seen.sum(axis=0) >= 2
    # only the two corrupted samples' triangulations fit badly (measured: their largest marker
    # errors 87 and 50 px, the clean samples' at most 2.2 px, median 1.4): they, and only they,
    # score the single-camera candidates, and get the full scoring's pose exactly
    tri_c, tri_d = bundle_init._triangulated_pose(scene.rig, obs)
    _, tri_worst = _candidate_costs(scene.rig, obs.uv, seen, two, [tri_c], [tri_d], scene.wand, "soft_l1", 1.0)
    assert np.flatnonzero(_needs_single_camera_candidates(seen.sum(axis=0), tri_worst[0])).tolist() == [0, 1]
    centers, directions = initial_wand_poses(scene.rig, obs, scene.wand)
    monkeypatch.setattr(bundle_init, "ALL_CANDIDATES_VIEWS", 1000)  # every candidate of every sample scored
    full_c, full_d = initial_wand_poses(scene.rig, obs, scene.wand)
    cost, _ = _candidate_costs(scene.rig, obs.uv, seen, two, [centers], [directions], scene.wand, "soft_l1", 1.0)
    full_cost, _ = _candidate_costs(scene.rig, obs.uv, seen, two, [full_c], [full_d], scene.wand, "soft_l1", 1.0)
    np.testing.assert_array_equal(centers[:2], full_c[:2])
    np.testing.assert_array_equal(directions[:2], full_d[:2])
    # elsewhere the triangulation of 12 views is the start; measured: the full scoring picks it
    # too (cost ratio 1.0), 1.3 mm and 0.44 degrees from the truth at worst (sigma 0.5 px)
    ratio = cost[0, 2:] / full_cost[0, 2:]
    assert 1.0 - 1e-12 <= ratio.min() and ratio.max() <= 1.05
    m = sess.markers_mm[2:]
    true_c = 0.5 * (m[:, 0] + m[:, 2])
    true_d = (m[:, 2] - m[:, 0]) / np.linalg.norm(m[:, 2] - m[:, 0], axis=1, keepdims=True)
    assert np.linalg.norm(centers[2:] - true_c, axis=1).max() < 3.0
    assert np.degrees(np.arccos(np.clip(np.sum(directions[2:] * true_d, axis=1), -1.0, 1.0))).max() < 1.0
