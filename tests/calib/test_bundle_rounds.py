"""The diagnosis fits stop where their samples stop moving, with the decisions of the full fits."""

import numpy as np

from wandcal.calib import bundle_rounds
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.observations import WandObservations
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed


def test_fits_that_stop_early_diagnose_as_the_full_fits(monkeypatch):
    scene = ring_aimed(n_cams=8, radius_mm=1500.0, height_mm=750.0)
    sess = generate_observations(scene, 300, 0.5, np.random.default_rng(8))
    uv = sess.obs.uv.copy()
    seen = sess.obs.seen()
    rng = np.random.default_rng(1)
    for s in range(0, 24, 3):  # 8 corrupted views: A and C exchanged, or one marker 15 px off
        k = rng.choice(np.flatnonzero(seen[:, s]))
        if s % 2:
            uv[k, s] = uv[k, s, ::-1]
        else:
            uv[k, s, rng.integers(3)] += 15.0
    obs = WandObservations(sess.obs.camera_names, sess.obs.frames, uv, sess.obs.marker_names)
    config = BundleConfig(intrinsics="f")
    views = []  # views linearised by each step of the diagnosis fits (fit_wand_masked)
    blocks = bundle_rounds.jacobian_blocks

    def counted(problem, *args, **kwargs):
        views.append(problem.n_obs)
        return blocks(problem, *args, **kwargs)

    monkeypatch.setattr(bundle_rounds, "jacobian_blocks", counted)
    early = bundle_adjust(obs, scene.rig, scene.wand, config)
    early_views, views[:] = sum(views), []
    assert early_views > 0  # the corrupted samples were diagnosed
    monkeypatch.setattr(bundle_rounds, "FIT_QUIET_STEPS", 10**9)  # every hypothesis takes all its steps
    full = bundle_adjust(obs, scene.rig, scene.wand, config)
    assert early_views < sum(views)  # the settled hypotheses stopped being linearised
    key = [(r["camera"], r["frame"], r["reason"]) for r in early.rejected]
    assert key == [(r["camera"], r["frame"], r["reason"]) for r in full.rejected]
    assert {r["reason"] for r in early.rejected} >= {"swapped", "marker"}
    # the poses the diagnoses start the next round from differ by the last steps' gains (each below
    # 1e-12 of its cost); the rounds end at the same minimum: measured 7e-16 in focal, 1.6e-12 mm
    for a, b in zip(early.rig.cameras, full.rig.cameras):
        assert abs(a.intrinsics.f_px / b.intrinsics.f_px - 1.0) < 1e-9
        assert np.abs(a.pose.center - b.pose.center).max() < 1e-6
