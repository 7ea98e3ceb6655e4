"""Footage that fights back (issue 16), through ``wandcal detect``: a single LED's frames where it
fuses with a moving spot or smears into a long streak are skipped for that reason (counted in
detect_report.json), never measured; the other frames measured as before.

The session is synthetic: one 160 x 120 camera, 40 frames of the renderer's blobs (radius 3 px,
PSF 0.8 px, 2 DN noise), the LED on a circle, the frames either side of the streak dropped (a
streak longer than the LED's motion from frame to frame would be markers fused instead:
:data:`wandcal.detectors.blob_shapes.STILL_FRACTION`).
"""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np

from wandcal.cli import main
from wandcal.renders.frames import add_streak

N = 40
FUSED_FRAME, STREAK_FRAME = 12, 25


def _led(k):
    a = 2 * np.pi * k / N
    return 80.0 + 40.0 * np.cos(a), 60.0 + 30.0 * np.sin(a)


def _session(folder):
    cam = folder / "cam0"
    cam.mkdir(parents=True)
    rng = np.random.default_rng(4)
    for k in range(N):
        if abs(k - STREAK_FRAME) == 1:
            continue  # dropped: a 16 px streak is not the 5.5 px a frame the LED moves in the others
        im = np.zeros((120, 160), np.float32)
        u, v = _led(k)
        if k == STREAK_FRAME:  # a 16 px streak through the LED's place
            path = np.c_[np.linspace(u - 8, u + 8, 17), np.full(17, v)]
            add_streak(im, path, [3.0] * 17, [200.0 / 17] * 17, 0.8, 4)
        else:
            add_streak(im, [[u, v]], [3.0], [200.0], 0.8, 4)
        if k == FUSED_FRAME:  # a second spot 6 px away: one blob with the LED
            add_streak(im, [[u + 6.0, v]], [3.0], [200.0], 0.8, 4)
        im += 10.0 + rng.normal(0.0, 2.0, im.shape)
        cv2.imwrite(str(cam / f"{k:04d}.png"), np.clip(np.rint(im), 0, 255).astype(np.uint8))


def test_fused_and_streaked_led_frames_are_skipped(tmp_path):
    _session(tmp_path / "frames")
    work = tmp_path / "work"
    assert main(["detect", str(tmp_path / "frames"), "-o", str(work), "--object", "led"]) == 0
    report = json.loads((work / "detect_report.json").read_text())
    skipped = report["cameras"]["cam0"]["skipped"]
    assert skipped.get("fused") == 1 and skipped.get("streak") == 1
    with open(work / "observations.csv", newline="") as f:
        rows = {int(r["frame"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}
    assert FUSED_FRAME not in rows and STREAK_FRAME not in rows
    assert len(rows) >= N - 6
    err = [np.hypot(u - _led(k)[0], v - _led(k)[1]) for k, (u, v) in rows.items()]
    assert max(err) < 0.1  # the rendered blobs' centroid noise (measured max 0.032 px)
