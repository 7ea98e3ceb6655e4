import numpy as np
import pytest

from pipeline.sync import match_nearest_times


def test_nearest_times_one_to_one_within_tolerance():
    t_ref = np.array([0.0, 0.025, 0.050, 0.075, 0.100])
    t_oth = np.array([0.001, 0.0262, 0.0265, 0.090, 0.1004])  # 0.075 has no partner within 3 ms
    i, j = match_nearest_times(t_ref, t_oth, 0.003)
    assert i.tolist() == [0, 1, 4] and j.tolist() == [0, 1, 4]


def test_drop_in_other_camera_does_not_shift_pairs():
    rng = np.random.default_rng(0)
    t = np.arange(200) / 40.0
    keep = np.sort(rng.choice(200, 150, replace=False))
    i, j = match_nearest_times(t, t[keep] + rng.normal(0, 1e-4, 150), 0.005)
    assert np.array_equal(i, keep) and np.array_equal(j, np.arange(150))


def test_bad_arguments():
    with pytest.raises(ValueError, match="sorted"):
        match_nearest_times([1.0, 0.0], [0.0], 0.1)
    with pytest.raises(ValueError, match="positive"):
        match_nearest_times([0.0], [0.0], 0.0)
