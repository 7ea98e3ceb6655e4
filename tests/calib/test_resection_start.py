"""The bundle adjustment's start by resection (calib.resection_start): one pair by the paper's
method, every other camera resected on the wand markers it triangulates.

Synthetic rigs (the paper's six cameras, rings aimed at one point) from
wandcal.renders.observations, seeded: the start against the truth, and the bundle adjustment
from it against the one from the paper's start (the same minimum). Bounds are stated where set.
"""

import dataclasses

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.camera import Wand
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import PaperConfig, calibrate_paper
from wandcal.calib.resection_start import calibrate_resection
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed, six_paper

START = PaperConfig(max_pair_samples=600)  # as --method bundle's start (stages.start)


def _specs(scene):
    return [c.spec for c in scene.rig.cameras]


def _ring8():
    return ring_aimed(n_cams=8, radius_mm=1500.0, height_mm=750.0)


def _two_marker(scene):
    return dataclasses.replace(scene, wand=Wand.two_marker(scene.wand.ac_mm))


def _worst(rig, scene, reference):
    errs = compare_rigs(rig, rig_in_camera_frame(scene.rig, reference))
    return (max(e.focal_pct for e in errs), max(e.rotation_deg for e in errs), max(e.position_mm for e in errs))


@pytest.mark.parametrize("make_scene", [six_paper, _ring8, lambda: _two_marker(six_paper()),
                                        lambda: _two_marker(_ring8())])
def test_noise_free_observations_return_the_exact_rig(make_scene):
    """sigma = 0: every camera's focal, rotation and position to 1e-9 relative (measured <= 2e-13
    on all four rigs: the first pair's cost (6) and each resection have the truth as an exact
    minimum). The aimed ring's first pair goes through the field-of-view search."""
    scene = make_scene()
    sess = generate_observations(scene, 400, 0.0, np.random.default_rng(3))
    res = calibrate_resection(sess.obs, _specs(scene), scene.wand, None, START)
    assert res is not None
    truth = rig_in_camera_frame(scene.rig, res.reference)
    assert sorted(res.rig.names) == sorted(scene.rig.names)
    for cam in res.rig.cameras:
        t = truth[cam.name]
        assert abs(cam.intrinsics.f_px / t.intrinsics.f_px - 1) < 1e-9, cam.name
        assert np.abs(cam.pose.R - t.pose.R).max() < 1e-9, cam.name
        assert np.linalg.norm(cam.pose.t - t.pose.t) <= 1e-9 * max(np.linalg.norm(t.pose.t), 1.0), cam.name
    assert [p.focal_source for p in res.pairs[1:]] == ["resection"] * (len(scene.rig.cameras) - 2)
    assert all(path[-1] == res.reference for path in res.graph.paths.values())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_start_is_within_the_papers_bands_and_the_bundle_reaches_the_same_minimum(seed):
    """Aimed 8-camera ring, sigma = 0.5 px, 400 poses. The start's worst camera within the
    paper's start bands (tests/calib/test_paper.py: 2.5 %, 1.6 deg, 40 mm; measured on seeds
    0-2: 0.66-1.11 %, 0.12-0.48 deg, 16-19 mm, the paper's start 0.43-1.14 %, 0.25-0.54 deg,
    20-30 mm); lower bounds show the noise acts. The bundle adjustment from it lands where the
    one from the paper's start does: 1e-4 % focal, 1e-5 deg, 1e-3 mm (measured <= 8e-7 %,
    2e-7 deg, 2e-5 mm: the solver's stopping tolerance)."""
    scene = _ring8()
    sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
    specs = _specs(scene)
    res = calibrate_resection(sess.obs, specs, scene.wand, None, START)
    f, r, c = _worst(res.rig, scene, res.reference)
    assert 0.05 < f < 2.5 and 0.02 < r < 1.6 and 1.0 < c < 40.0, (f, r, c)
    paper = calibrate_paper(sess.obs, specs, scene.wand, None, START)
    ours = bundle_adjust(sess.obs, res.rig, scene.wand, BundleConfig(intrinsics="f")).rig
    theirs = bundle_adjust(sess.obs, paper.rig, scene.wand, BundleConfig(intrinsics="f")).rig
    d = compare_rigs(ours, theirs)
    assert max(e.focal_pct for e in d) < 1e-4 and max(e.rotation_deg for e in d) < 1e-5
    assert max(e.position_mm for e in d) < 1e-3


@pytest.fixture(scope="module")
def six():
    scene = six_paper()
    return scene, generate_observations(scene, 300, 0.3, np.random.default_rng(4))


def test_reference_and_known_intrinsics(six):
    """A given reference is the world (its pose the identity); a known camera keeps its
    intrinsics exactly and says so; the others stay within the bands above."""
    scene, sess = six
    known = {"cam3": scene.rig["cam3"].intrinsics}
    res = calibrate_resection(sess.obs, _specs(scene), scene.wand, "cam2", START, known=known)
    assert res.reference == "cam2" and res.rig.world_frame == "camera:cam2"
    assert np.abs(res.rig["cam2"].pose.R - np.eye(3)).max() < 1e-12 and np.abs(res.rig["cam2"].pose.t).max() < 1e-9
    assert res.rig["cam3"].intrinsics == known["cam3"]
    assert [p.focal_source for p in res.pairs[1:] if p.cam_j == "cam3"] == ["known"]  # resected at its focal
    f, r, c = _worst(res.rig, scene, "cam2")
    assert 0.01 < f < 2.5 and 0.01 < r < 1.6 and 0.5 < c < 40.0, (f, r, c)


def _with_camera(obs: WandObservations, name: str, uv) -> WandObservations:
    all_uv = obs.uv.copy()
    all_uv[obs.index(name)] = uv
    return WandObservations(obs.camera_names, obs.frames, all_uv)


def test_cameras_outside_the_view_graph_are_left_out_as_the_papers_start_says():
    """Aimed 8-camera ring: a camera that never sees the wand and one that shares only 5 samples
    (min_shared 8) are left out with the paper's start's reasons, word for word; the others
    placed within the bands above."""
    scene = _ring8()
    sess = generate_observations(scene, 300, 0.3, np.random.default_rng(4))
    obs = _with_camera(sess.obs, "cam4", np.nan)
    few = np.full_like(obs.uv[0], np.nan)
    few[:5] = obs.uv[obs.index("cam1"), :5]
    obs = _with_camera(obs, "cam1", few)
    res = calibrate_resection(obs, _specs(scene), scene.wand, None, START)
    paper = calibrate_paper(obs, _specs(scene), scene.wand, None, START)
    assert [n for n, _ in res.graph.left_out] == ["cam1", "cam4"]
    assert res.graph.left_out == paper.graph.left_out
    assert sorted(res.rig.names) == ["cam0", "cam2", "cam3", "cam5", "cam6", "cam7"] and res.reference == "cam0"
    f, r, c = _worst(res.rig, scene, "cam0")
    assert 0.01 < f < 2.5 and 0.01 < r < 1.6 and 0.5 < c < 40.0, (f, r, c)


def test_a_camera_whose_markers_fit_no_pose_gives_none(six, caplog):
    """A camera whose samples are shuffled among themselves (its images of the wand belong to
    other frames: no pose fits 80 % of its markers within 10 px): None."""
    scene, sess = six
    k = sess.obs.index("cam5")
    uv = sess.obs.uv[k][np.random.default_rng(0).permutation(sess.obs.n_samples)]
    obs = _with_camera(sess.obs, "cam5", uv)
    with caplog.at_level("INFO", logger="wandcal.calib.resection_start"):
        assert calibrate_resection(obs, _specs(scene), scene.wand, None, START) is None
    assert "camera cam5 fits no pose" in caplog.text
