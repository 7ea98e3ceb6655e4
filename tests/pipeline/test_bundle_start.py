"""The start of ``--method bundle`` (stages.start): the resection start, then the paper's pairs on
the central views, then on every view.

A fisheye ring (wandcal.bench.bundle.fisheye_ring, focals ~300 px on 1280 x 800: fields of
view past 150 deg), seeded: no pinhole fits its outer views, so the resection start cannot place
its cameras and the pairs on the central views start it, unless they leave a camera out.
"""

import dataclasses

import numpy as np

from wandcal.bench.bundle import fisheye_ring
from wandcal.calib.lens_models import central_views
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import PaperConfig
from wandcal.calib.resection_start import calibrate_resection
from wandcal.calib.viewgraph import shared_counts
from wandcal.renders.observations import generate_observations
from wandcal.stages.cache import StageCache
from wandcal.stages.start import BUNDLE_START_PAIR_SAMPLES, run_start

WIDE_FOCAL_PX = (300.0, 310.0, 290.0, 305.0)


def _fisheye_session(seed=3):
    scene = dataclasses.replace(fisheye_ring(focal_px=WIDE_FOCAL_PX), box_min_mm=np.full(3, -1000.0),
                                box_max_mm=np.full(3, 1000.0))
    obs = generate_observations(scene, 300, 0.2, np.random.default_rng(seed)).obs
    return scene, obs, [c.spec for c in scene.rig.cameras]


def _start(obs, specs, wand, tmp_path):
    return run_start(obs, specs, wand, "cam0", "bundle", PaperConfig(), StageCache(tmp_path, enabled=False)).paper


def test_a_fisheye_rig_starts_from_the_pairs_on_its_central_views(tmp_path):
    """The resection start gives up (its cameras fit no pinhole within 10 px); the start's
    pairs then have the central views' shared samples, fewer than all the views', and place
    every camera."""
    scene, obs, specs = _fisheye_session()
    config = PaperConfig(max_pair_samples=BUNDLE_START_PAIR_SAMPLES)
    assert calibrate_resection(obs, specs, scene.wand, "cam0", config) is None
    start = _start(obs, specs, scene.wand, tmp_path)
    assert sorted(start.rig.names) == ["cam0", "cam1", "cam2", "cam3"] and not start.graph.left_out
    central, every = shared_counts(central_views(obs, specs)), shared_counts(obs)
    for p in start.pairs:
        i, j = obs.index(p.cam_i), obs.index(p.cam_j)
        assert p.n_shared == central[i, j] < every[i, j], (p.cam_i, p.cam_j)


def test_where_the_central_views_leave_a_camera_out_every_view_starts_it(tmp_path):
    """cam3 sees the wand only off centre (none of its views within 0.6 of half the image's
    smaller side): the central views' pairs would leave it out, so the start is the pairs on
    every view, and it places all four cameras."""
    scene, obs, specs = _fisheye_session()
    uv = np.array(obs.uv)
    central = np.isfinite(central_views(obs, specs).uv[..., 0]).all(axis=-1)
    uv[3][central[3]] = np.nan
    obs = WandObservations(obs.camera_names, obs.frames, uv)
    assert not np.isfinite(central_views(obs, specs).uv[3]).any() and np.isfinite(uv[3]).all(axis=(1, 2)).sum() >= 30
    start = _start(obs, specs, scene.wand, tmp_path)
    assert sorted(start.rig.names) == ["cam0", "cam1", "cam2", "cam3"] and not start.graph.left_out
    every = shared_counts(obs)
    assert any(p.n_shared == every[obs.index(p.cam_i), obs.index(p.cam_j)] for p in start.pairs if "cam3" in
               (p.cam_i, p.cam_j))
