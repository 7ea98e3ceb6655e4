"""Where the ``"auto"`` choice's fits posed every sample, the rounds go on from its state
(wandcal.calib.bundle, wandcal.calib.bundle_auto.choice_posed_every_sample)."""

import numpy as np
import pytest

from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.bundle_auto import choice_posed_every_sample
from tests.calib.test_bundle_auto_score import _ring


def test_a_small_session_is_posed_whole_by_the_choice_and_a_long_one_is_thinned():
    """The split's training samples are thinned to max(CHOICE_TRAIN_MIN, 75 per camera) = 600
    here: 300 samples are all trained on or held out, 2000 are not."""
    cfg = BundleConfig(intrinsics="auto")
    for n, whole in ((300, True), (2000, False)):
        scene, obs, start = _ring(3, n, 0)
        assert choice_posed_every_sample(cfg, obs.seen()) is whole


def test_the_rounds_start_from_the_choices_state_and_reach_the_same_rig():
    """Four ideal cameras, 300 samples: auto chooses f, and its first round starts from the
    choice's fit: its cost there is far lower than at the start, where intrinsics="f"'s rounds
    begin (measured on seeds 1-3: 620-635 against 16,000-22,500; bound 10x), and the rounds take
    fewer steps (4 + 3 against 6 + 4-5), to the same rig (focal within 1e-7 relative,
    positions within 1e-3 mm: both converge to ftol 1e-10; measured 3-9e-9, 1.2-1.8e-5 mm)."""
    scene, obs, start = _ring(4, 300, 1)
    auto = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="auto"))
    plain = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics="f"))
    assert auto.model == "f"
    assert auto.rounds[0]["initial_cost"] < 0.1 * plain.rounds[0]["initial_cost"]
    assert sum(r["n_iterations"] for r in auto.rounds) < sum(r["n_iterations"] for r in plain.rounds)
    for a, b in zip(auto.rig.cameras, plain.rig.cameras):
        assert a.intrinsics.f_px == pytest.approx(b.intrinsics.f_px, rel=1e-7)
        assert np.abs(a.pose.t - b.pose.t).max() < 1e-3
