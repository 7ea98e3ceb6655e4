"""``wandcal bench detect --memory`` (wandcal.bench.detect_memory): its frames and its table (no timed assertions)."""

import cv2
import numpy as np

from wandcal.bench.detect_memory import B_FRACTION, FRAME_SIZE, memory_table, write_frames
from wandcal.detectors.blobs import detect_blobs


def test_synthetic_frames_show_the_wand_and_the_lamp(tmp_path):
    """Every frame: four blobs, the lamp at (20, 20) and three collinear markers with B at
    B_FRACTION of A -> C (markers drawn at whole pixels: B off the ideal point by < 1 px, the
    symmetric spots' centroids at whole pixels to 1e-6 px on the flat background)."""
    write_frames(tmp_path, 40)
    files = sorted((tmp_path / "cam0").glob("*.png"))
    assert [f.name for f in files[:2]] == ["000000.png", "000001.png"] and len(files) == 40
    for f in files[::13]:
        image = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        assert image.shape == FRAME_SIZE[::-1] and image.dtype == np.uint8
        uv = detect_blobs(image)[:, :2]
        assert uv.shape == (4, 2) and np.allclose(uv, np.round(uv), atol=1e-6), uv
        lamp = np.all(np.abs(uv - 20.0) < 1e-6, axis=1)
        assert lamp.sum() == 1
        a, b, c = _ends_first(uv[~lamp])
        assert np.linalg.norm(b - (a + B_FRACTION * (c - a))) < 1.0


def _ends_first(points):
    """The three markers as (A, B, C): A and C the farthest pair, A the one nearer B (B_FRACTION < 0.5)."""
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    k = 3 - i - j
    a, c = (i, j) if d[i, k] < d[j, k] else (j, i)
    return points[a], points[k], points[c]


def test_memory_table_on_short_sessions():
    """300 frames of one camera, 150 of two: the rows in the order given, the wand found
    in every frame of every camera, four blobs a frame, the peak above the base in each child."""
    table = memory_table([(1, 300), (2, 150)])
    cols = table["columns"]
    rows = [dict(zip(cols, r)) for r in table["rows"]]
    assert [(r["cameras"], r["frames"]) for r in rows] == [(1, 300), (2, 150)]
    for r in rows:
        assert r["wand frames"] == r["cameras"] * r["frames"] and r["blobs"] == 4 * r["wand frames"], r
        assert r["peak MB"] > r["base MB"] > 0 and r["detect s"] > 0, r
