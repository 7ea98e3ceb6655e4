"""``bench scale --peers``: aniposelib's bundle adjustment beside wandcal's (wandcal.bench.peers)."""

import importlib.util
import sys

import numpy as np
import pytest

from wandcal.bench.bundle import worst_errors
from wandcal.bench.peers import MISSING, PeersUnavailable, _true_pp_start, peer_row, require_aniposelib, ring_session
from wandcal.calib.evaluate import rig_in_camera_frame


def test_missing_aniposelib_is_a_one_line_error_before_any_work(monkeypatch):
    """Without aniposelib (its import made to fail) the peer row stops at once with the install
    hint, a ValueError (the CLI's exit 2), before the child process or the scene."""
    monkeypatch.setitem(sys.modules, "aniposelib", None)  # `import aniposelib` now raises ImportError
    with pytest.raises(PeersUnavailable) as e:
        require_aniposelib()
    assert str(e.value) == MISSING == "bench scale --peers needs aniposelib: pip install 'wandcal[bench]'"
    assert isinstance(e.value, ValueError)
    with pytest.raises(PeersUnavailable, match=r"pip install 'wandcal\[bench\]'"):
        peer_row(None, None, None)  # no input is looked at


@pytest.mark.skipif(importlib.util.find_spec("aniposelib") is None, reason="aniposelib not installed (wandcal[bench])")
def test_aniposelib_on_three_aimed_cameras_comes_near_the_truth():
    """3 cameras x 200 samples (sigma 0.5 px), start seed 0 (worst 0.70 % / 0.71 deg / 26 mm):
    aniposelib ends at worst 0.115 % / 0.024 deg / 2.6 mm (measured), median error 0.44 px, its free
    scale 0.994. The bands are a few times the measured values either way; the start lies outside
    them (so the fit, not the start, passes). About 30 s: jax and numba compile in the child."""
    scene, sess = ring_session(3, 200)
    truth = rig_in_camera_frame(scene.rig, "cam0")
    start = worst_errors(rig_in_camera_frame(_true_pp_start(scene.rig, np.random.default_rng(0)), "cam0"), truth)
    assert start[0] > 0.5 and start[1] > 0.2 and start[2] > 10.0, start
    row = peer_row(scene.rig, sess.obs, scene.wand, seed=0)
    assert not row["timed_out"] and row["n_points"] == 600 and row["n_views"] == 1800, row
    assert 0.01 < row["worst_focal_pct"] < 0.5, row
    assert 0.003 < row["worst_rotation_deg"] < 0.2, row
    assert 0.3 < row["worst_position_mm"] < 10.0, row
    assert 0.3 < row["median_error_px"] < 0.6, row  # sigma 0.5 px per axis, the mean over 3 views of its norm
    assert abs(row["scale"] - 1.0) < 0.03, row
    assert row["time_s"] > 0 and row["peak_rss_mb"] > row["base_rss_mb"] > 0, row


def test_peers_is_an_option_of_bench_scale_only(capsys):
    from wandcal.cli import main

    assert main(["bench", "paper", "--peers"]) == 2
    err = capsys.readouterr().err
    assert "--peers is an option of `wandcal bench scale`" in err and err.count("\n") == 1, err


def test_bench_scale_peers_without_aniposelib_exits_2_before_any_run(monkeypatch, capsys):
    import builtins

    from wandcal.cli import main

    real_import = builtins.__import__

    def no_aniposelib(name, *args, **kwargs):
        if name == "aniposelib" or name.startswith("aniposelib."):
            raise ImportError("no aniposelib")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_aniposelib)
    assert main(["bench", "scale", "--peers", "--sizes", "2x40"]) == 2
    assert "bench scale --peers needs aniposelib: pip install 'wandcal[bench]'" in capsys.readouterr().err
