"""observations.csv's column reader on each of its ways to a camera and a sample: camera names
compared as 8-byte words or as bytes, frame numbers ranked by marking or by sorting."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wandcal.calib.observations import WandObservations
from wandcal.formats.json_io import read_cameras_json, read_observations_csv, write_observations_csv
from wandcal.formats.observations_csv import MARKERS, _name_table, _parse_columns, _unique_inverse


@pytest.mark.parametrize("names", [("c", "cam_0001", "12345678"),  # every name 8 bytes or fewer: words
                                   ("c", "cam_0001", "a_camera_named_long")])  # one longer: bytes
@pytest.mark.parametrize("frames", [[3, 4, 7, 9, 10, 12], [-5, 0, 2, 10**12, 10**12 + 1, 4 * 10**15]])
def test_written_observations_read_back_exactly(tmp_path, names, frames):
    """A written file reads back as written (ground truth: the arrays written), for names that
    the reader compares as words and as bytes, and for frame numbers it ranks by marking (a
    session's span) and by sorting (a span of 4e15); a marker missing in some views."""
    rng = np.random.default_rng(11)
    n = len(frames)
    uv = rng.uniform(0.0, 470.0, (3, n, 3, 2))
    uv[rng.random((3, n, 3)) < 0.25] = np.nan
    uv[1, 2] = np.nan  # a camera that does not see one sample at all
    obs = WandObservations(names, np.array(frames), uv)
    (tmp_path / "cameras.json").write_text(json.dumps({c: {"width": 640, "height": 480} for c in names}))
    write_observations_csv(tmp_path / "observations.csv", obs)
    tracks = read_observations_csv(tmp_path / "observations.csv", read_cameras_json(tmp_path / "cameras.json"))
    cam_index = {name: k for k, name in enumerate(names)}
    # the way this case is for: the column reader (not its row-by-row fallback), names as words or bytes
    assert _parse_columns(tmp_path / "observations.csv", cam_index, {m: i for i, m in enumerate(MARKERS)}) is not None
    assert (_name_table(cam_index)[2] is not None) == all(len(name) <= 8 for name in names)
    for c, name in enumerate(names):
        seen = np.isfinite(uv[c]).any(axis=(1, 2))
        track = tracks[name]
        assert track.time_s is None
        assert track.frames.dtype == np.int64 and track.frames.tolist() == np.array(frames)[seen].tolist()
        np.testing.assert_array_equal(track.uv, uv[c, seen])  # repr written: every double back to the bit


def test_unique_inverse_is_numpy_unique():
    """The marking way and the sorting way give np.unique's values and inverse (dtypes too):
    narrow and wide spans, repeats, negatives, the empty column."""
    rng = np.random.default_rng(5)
    columns = [rng.integers(0, 40, 300), rng.integers(-10**6, 10**6, 300), np.sort(rng.integers(-3, 400, 500)),
               np.array([-2**62, 0, 5, 2**62, 5]), np.zeros(0, np.int64), np.array([7])]
    for f in columns:
        f = np.asarray(f, np.int64)
        want, got = np.unique(f, return_inverse=True), _unique_inverse(f)
        for w, g in zip(want, got):
            assert w.dtype == g.dtype and w.shape == g.shape and np.array_equal(w, g)
