"""16-bit frames and cameras that show nothing (issue 16), through ``wandcal detect``.

16-bit PNG and TIFF frames (8-bit data times 257, and 8-bit data shifted into the top of 12 bits)
give the 8-bit frames' wand to the last bits: the threshold scales with the data's grey step
(:func:`wandcal.detectors.blobs.auto_threshold`). A camera whose frames are all black, saturated
or flat has no blob and a warning naming it and saying which (:mod:`wandcal.stages.detect_checks`).
The frames are the committed sample's (3 cameras, the first 40 frames each).
"""

from __future__ import annotations

import csv
import json
import shutil

import cv2
import numpy as np
import pytest

from wandcal.cli import main
from wandcal.renders.sample_session import FRAMES_DIR
from wandcal.stages.detect_checks import diagnose_frames

N = 40
CAMERAS = ("cam0", "cam1", "cam2")


def _copy(dst, convert=None, suffix=".png", cameras=CAMERAS):
    for cam in CAMERAS:
        (dst / cam).mkdir(parents=True)
        for png in sorted((FRAMES_DIR / cam).glob("*.png"))[:N]:
            if convert is None or cam not in cameras:
                shutil.copy(png, dst / cam / png.name)
            else:
                cv2.imwrite(str(dst / cam / (png.stem + suffix)), convert(cv2.imread(str(png), cv2.IMREAD_UNCHANGED)))
    return dst


def _observations(work) -> dict:
    with open(work / "observations.csv", newline="") as f:
        return {(r["camera"], int(r["frame"]), r["marker"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}


@pytest.fixture(scope="module")
def eight_bit(tmp_path_factory):
    root = tmp_path_factory.mktemp("depth")
    assert main(["detect", str(_copy(root / "f8")), "-o", str(root / "w8"), "--wand", "70,140"]) == 0
    return _observations(root / "w8")


@pytest.mark.parametrize("suffix, convert", [
    (".png", lambda im: im.astype(np.uint16) * 257),
    (".tif", lambda im: im.astype(np.uint16) * 257),
    (".tiff", lambda im: im.astype(np.uint16) << 4),  # 12-bit data: grey step 16
], ids=["png x257", "tiff x257", "tiff 12-bit"])
def test_16_bit_frames_give_the_8_bit_wand(tmp_path, eight_bit, suffix, convert):
    """Measured: the same rows, within 6e-14 px (x257) and 0 (12-bit)."""
    assert main(["detect", str(_copy(tmp_path / "f", convert, suffix)), "-o", str(tmp_path / "w"),
                 "--wand", "70,140"]) == 0
    got = _observations(tmp_path / "w")
    assert set(got) == set(eight_bit) and len(got) > 300
    assert max(np.hypot(got[k][0] - eight_bit[k][0], got[k][1] - eight_bit[k][1]) for k in got) < 1e-9


@pytest.mark.parametrize("convert, words", [
    (lambda im: np.zeros_like(im), "its frames are all black (brightest pixel 0 of 255"),
    (lambda im: np.full_like(im, 255), "its frames are saturated (100 % of the pixels at 255"),
    (lambda im: np.full(im.shape, 65535, np.uint16), "its frames are saturated (100 % of the pixels at 65535"),
    (lambda im: np.full_like(im, 90), "its frames are flat (every pixel 90"),
], ids=["black", "saturated", "saturated 16-bit", "flat"])
def test_a_blank_camera_is_named_with_the_reason(tmp_path, capsys, convert, words):
    frames = _copy(tmp_path / "f", convert, cameras=("cam2",))
    assert main(["detect", str(frames), "-o", str(tmp_path / "w"), "--wand", "70,140"]) == 0
    out = capsys.readouterr().out
    cam = json.loads((tmp_path / "w" / "detect_report.json").read_text())["cameras"]
    assert cam["cam2"]["n_blobs"] == 0 and cam["cam2"]["n_wand_frames"] == 0
    assert cam["cam2"]["warning"].startswith("camera 'cam2': ") and words in cam["cam2"]["warning"]
    assert words in out
    assert "warning" not in cam["cam0"] and cam["cam0"]["n_wand_frames"] > 0


def test_frames_that_are_fine_get_no_warning():
    """A dark frame with one bright spot, and a frame mostly saturated but not half, say nothing;
    nor do frames of mixed kinds."""
    dark = np.full((48, 64), 6, np.uint8)
    dark[20:23, 30:33] = 200
    lamp = np.full((48, 64), 20, np.uint8)
    lamp[:20] = 255
    assert diagnose_frames("c", [dark] * 3) is None
    assert diagnose_frames("c", [lamp] * 3) is None
    assert diagnose_frames("c", [np.zeros((48, 64), np.uint8), np.full((48, 64), 255, np.uint8)]) is None
    assert diagnose_frames("c", [np.zeros((48, 64), np.float32)]) is None
