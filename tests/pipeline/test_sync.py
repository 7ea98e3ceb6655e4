import numpy as np
import pytest

from pipeline.sync import group_by_time


def test_drop_in_one_camera_does_not_shift_pairs():
    """cam1 keeps 150 of 200 frames (0.1 ms clock jitter): every kept frame joins its own instant."""
    rng = np.random.default_rng(0)
    t = np.arange(200) / 40.0
    keep = np.sort(rng.choice(200, 150, replace=False))
    g = group_by_time([t, t[keep] + rng.normal(0, 1e-4, 150)], 0.005)
    assert g.shape == (2, 200)
    assert np.array_equal(g[0], np.arange(200))
    assert np.array_equal(np.flatnonzero(g[1] >= 0), keep) and np.array_equal(g[1][keep], np.arange(150))
