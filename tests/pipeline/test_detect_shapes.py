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


def test_the_renderers_pointed_wand_is_never_measured(tmp_path):
    """ci-small (60 frames, seed 1) with the wand pointed at a camera once a second
    (wandcal.renders.footage, ground_truth/fused.csv: 32 camera frames with fused markers): none of
    those frames is in observations.csv; most are skipped as fused or streak (measured 22 of 32:
    13 fused, 9 streak, 10 'fewer than three candidates' where the markers merge into a round
    blob); the other observations within 0.1 px of the truth (measured max 0.039 px)."""
    import dataclasses

    from wandcal.render_cmd import run_render
    from wandcal.renders.footage import FootageConfig
    from wandcal.renders.presets import ci_small
    from wandcal.stages.detect import read_wand_tracks

    scene = dataclasses.replace(ci_small(), footage=FootageConfig(fused_rate_hz=1.0))
    run_render(scene, tmp_path / "s", seed=1, n_frames=60, progress=False)
    work = tmp_path / "w"
    assert main(["detect", str(tmp_path / "s"), "-o", str(work)]) == 0
    with open(tmp_path / "s" / "ground_truth" / "fused.csv", newline="") as f:
        fused = {(r["camera"], int(r["frame"])) for r in csv.DictReader(f)}
    with open(work / "observations.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(fused) >= 20 and not fused & {(r["camera"], int(r["frame"])) for r in rows}
    report = json.loads((work / "detect_report.json").read_text())
    tracks = read_wand_tracks(work / "wand_tracks.npz", report["fingerprint"])
    reasons = {(n, f): r for n, (frames, _, _, why, _) in tracks.items() for f, r in zip(frames.tolist(), why)}
    named = [reasons.get(k) for k in fused]
    assert sum(r in ("fused", "streak") for r in named) >= len(fused) // 2 and named.count("fused") >= 8
    with open(tmp_path / "s" / "ground_truth" / "observations.csv", newline="") as f:
        truth = {(r["camera"], r["frame"], r["marker"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}
    err = [np.hypot(float(r["u"]) - truth[k][0], float(r["v"]) - truth[k][1])
           for r in rows if (k := (r["camera"], r["frame"], r["marker"])) in truth]
    assert len(err) > 400 and max(err) < 0.1
