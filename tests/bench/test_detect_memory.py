"""``wandcal bench detect --memory`` (wandcal.bench.detect_memory): its frames and its table (no timed assertions)."""

import cv2
import numpy as np

from wandcal.bench.detect_memory import B_FRACTION, FRAME_SIZE, memory_table, wand_points, write_frames
from wandcal.detectors.blobs import detect_blobs


def test_synthetic_frames_show_the_wand_and_the_lamp(tmp_path):
    """Every frame: four blobs, at the drawn centres (wand_points) within 0.05 px (measured 0.010 px
    at worst: 8-bit Gaussian spots, sigma 1.2 px, on a flat background); B at B_FRACTION of A -> C;
    no frame's blobs those of the frame before (the detect stage would drop it as a repeat)."""
    write_frames(tmp_path, 40)
    files = sorted((tmp_path / "cam0").glob("*.png"))
    assert [f.name for f in files[:2]] == ["000000.png", "000001.png"] and len(files) == 40
    before = None
    for k, f in enumerate(files):
        image = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        assert image.shape == FRAME_SIZE[::-1] and image.dtype == np.uint8
        uv = detect_blobs(image)[:, :2]
        truth = wand_points(k)
        assert uv.shape == (4, 2), (k, uv)
        assert np.max(np.min(np.linalg.norm(truth[:, None] - uv[None], axis=-1), axis=1)) < 0.05, (k, uv, truth)
        assert before is None or not np.array_equal(np.sort(uv, axis=0), np.sort(before, axis=0)), k
        before = uv
    a, b, c = wand_points(7)[:3]
    assert np.linalg.norm(b - (a + B_FRACTION * (c - a))) < 1e-9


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
