"""Synchronisation of a single LED's tracks (marker A only): whole-frame start offsets from the
epipolar consistency of one point per frame, fractional clock shifts below a frame, and the
samples handed to the calibration (``SyncResult.obs``: A only).

The sessions are synthetic: a seeded random 3-D path (a sum of sinusoids of 0.3-1 Hz per axis,
a hand waving a LED, within ci-small's wand box) seen by ci-small's four cameras at 30 Hz, each
camera's frames starting a known number of frames (and fraction of a frame) apart, with 0.3 ms
time-stamp jitter, 0.1 px centre noise and 3 % of the views dropped. The real one is
MultiCamSelfCal's own recording (../shared/realdata/mcsc_strawlab_4cam, skipped when absent).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import CameraSpec
from wandcal.calib.observations import ONE_MARKER, CameraTrack
from wandcal.stages.synchronize import run_synchronize

FPS = 30.0
SLOW_HZ = (0.15, 0.6)
"""A slow LED path's frequencies (1-3 oscillations in 5 s): the hard case for one point a frame."""


def led_session(seed: int, offsets, shifts, n_frames: int = 300, timed: bool = True, noise_px: float = 0.1,
                jitter_ms: float = 0.3, freq_hz=(0.3, 1.0)) -> dict:
    """``{camera: CameraTrack}`` (A only): camera k's frame j is taken at ``(j + offsets[k] +
    shifts[k]) / FPS`` on the session clock (plus jitter); its time stamps are ``j / FPS`` plus
    the jitter (its own clock), or none (``timed`` False). ``freq_hz``: the range of the path's
    frequencies."""
    from wandcal.calib.projection import in_image, project
    from wandcal.renders.presets import ci_small

    scene = ci_small().scene
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(scene.box_min_mm, float), np.asarray(scene.box_max_mm, float)
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    freq, phase = rng.uniform(*freq_hz, (3, 4)), rng.uniform(0, 2 * np.pi, (3, 4))
    amp = rng.uniform(0.5, 1.0, (3, 4))
    amp /= amp.sum(axis=1, keepdims=True)

    def path(t):
        return centre + half * np.sum(amp * np.sin(2 * np.pi * freq * t[:, None, None] + phase), axis=2)

    tracks = {}
    for k, cam in enumerate(scene.rig.cameras):
        j = np.arange(n_frames)
        jitter = np.clip(rng.normal(0, jitter_ms * 1e-3, n_frames), -3e-3 * jitter_ms, 3e-3 * jitter_ms)
        uv, z = project(path((j + 40 + offsets[k] + shifts[k]) / FPS + jitter), cam)
        keep = in_image(uv, cam.width, cam.height) & (z > 0) & (rng.random(n_frames) > 0.03)
        markers = np.full((n_frames, 3, 2), np.nan)
        markers[:, 0] = uv + rng.normal(0, noise_px, uv.shape)
        tracks[cam.name] = CameraTrack(j[keep], (j / FPS + jitter)[keep] if timed else None, markers[keep])
    return tracks


def _draw(seed: int, fractional: bool) -> tuple:
    rng = np.random.default_rng(100 + seed)
    offsets = rng.integers(-30, 31, 4)
    shifts = rng.uniform(-0.45, 0.45, 4) if fractional else np.zeros(4)
    return offsets, shifts


def _relative(result, values) -> dict:
    """The truth relative to the result's reference camera, per camera."""
    names = list(result.report["cameras"])
    ref = names.index(result.report["reference"])
    return {n: float(values[k] - values[ref]) for k, n in enumerate(names)}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_led_offsets_found_exactly_by_frame_number(seed):
    """No time stamps, whole-frame offsets up to +-30 (60 apart): every camera's offset is found
    and applied (confidences measured 0.59-0.85 over 36 cameras of 12 seeds; the gate is 0.5), and the
    samples hold marker A only, B and C NaN: the calibration's contract."""
    offsets, shifts = _draw(seed, False)
    result = run_synchronize(led_session(seed, offsets, shifts, timed=False))
    want = _relative(result, offsets)
    got = {n: c["offset_frames"] for n, c in result.report["cameras"].items()}
    assert got == {n: int(round(v)) for n, v in want.items()}, (got, want)
    assert all(c["applied"] for c in result.report["cameras"].values())
    obs = result.obs
    assert obs.marker_names == ONE_MARKER and np.all(np.isnan(obs.uv[:, :, 1:]))
    assert np.all(obs.seen().sum(axis=1) >= 270)  # of 300 (3 % dropped, a few off the image): measured 286-298


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_led_subframe_shifts_recovered(seed):
    """Time stamps, offsets up to +-30 frames and fractional shifts up to +-0.45 period apart:
    the whole-frame offset and the applied fractional shift together are within 0.05 period of
    the truth for every camera (measured max 0.014 period over 18 cameras of 6 seeds, every one
    applied; before the stretches were measured under the session's geometry, seed 1's cam1
    was refused here, and on a slower 0.15-0.6 Hz path 12 of 18 were, with estimates up to 0.18
    period off)."""
    offsets, shifts = _draw(seed, True)
    result = run_synchronize(led_session(seed, offsets, shifts))
    want = _relative(result, offsets + shifts)
    sub = result.report["subframe"]["cameras"]
    for n, c in result.report["cameras"].items():
        clock = sub[n]["clock"]
        got = c["offset_frames"] + (clock["shift_s"] * FPS if clock else 0.0)
        assert abs(got - want[n]) < 0.05, (n, got, want[n], clock and clock["status"])
    assert result.obs.marker_names == ONE_MARKER


def test_led_no_shift_is_invented():
    """Whole-frame offsets only (the true fractional shift 0, 0.3 ms jitter): no camera's clock is
    shifted by more than 0.02 period (measured: none applied over 6 seeds, estimates within
    0.01 period)."""
    for seed in (0, 1):
        offsets, shifts = _draw(seed, False)
        result = run_synchronize(led_session(seed, offsets, shifts))
        want = _relative(result, offsets)
        for n, c in result.report["cameras"].items():
            clock = result.report["subframe"]["cameras"][n]["clock"]
            assert c["offset_frames"] == round(want[n])
            assert clock is None or abs(clock["shift_s"] * FPS) < 0.02, (n, clock)


MCSC = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "mcsc_strawlab_4cam"


@pytest.mark.skipif(not (MCSC / "points.dat").exists(), reason="../shared/realdata/mcsc_strawlab_4cam is absent")
def test_real_led_session_stays_synchronised(tmp_path):
    """MultiCamSelfCal's own 4-camera LED recording (hardware-synchronised: one points.dat
    column per instant), imported: the search finds offset 0 for every camera with confidence
    0.9 or more (measured 0.95-0.96: the rivals score 4-5 % of the best), so nothing is moved."""
    from wandcal.cli import main
    from wandcal.formats.observations_csv import read_observations_csv

    assert main(["import", "mcsc", str(MCSC), "-o", str(tmp_path / "w")]) == 0
    cams = json.loads((tmp_path / "w" / "cameras.json").read_text())
    specs = [CameraSpec(n, c["width"], c["height"]) for n, c in cams.items()]
    result = run_synchronize(read_observations_csv(tmp_path / "w" / "observations.csv", specs))
    for n, c in result.report["cameras"].items():
        assert c["offset_frames"] == 0 and c["estimate_frames"] == 0, (n, c)
        assert c["status"] == "reference" or c["confidence"] >= 0.9, (n, c)


def _unrelated(seed: int, n_frames: int, freq_hz=SLOW_HZ) -> dict:
    """Four cameras of four unrelated LED sessions (each camera its own path), no time stamps."""
    sessions = [led_session(1000 + 4 * seed + k, np.zeros(4, int), np.zeros(4), n_frames, timed=False,
                            freq_hz=freq_hz) for k in range(4)]
    names = list(sessions[0])
    return {n: sessions[k][n] for k, n in enumerate(names)}


def test_led_short_slow_session_placed_by_triangles_and_unrelated_cameras_not_moved():
    """150 frames (5 s) of a slow path: a pair alone is often ambiguous, and may be wrong, but
    three cameras whose pairs agree confirm each other. Measured over 12 seeds: 30 of 36 cameras
    placed, none wrongly (without the triangles 12 placed, one of them wrongly: seed 2's cam1).
    Four cameras that watched unrelated slow sessions: no camera moved (measured 0 of 40
    sessions; without the triangles seeds 35 and 36 each moved a camera, -43 and -18 frames,
    at confidence 0.64 and 0.63)."""
    for seed in (2, 3, 4):
        offsets, shifts = _draw(seed, False)
        result = run_synchronize(led_session(seed, offsets, shifts, n_frames=150, timed=False, freq_hz=SLOW_HZ))
        want = _relative(result, offsets)
        for n, c in result.report["cameras"].items():
            assert not c["applied"] or c["offset_frames"] == round(want[n]), (seed, n, c)
            assert c["applied"] or seed == 2, (seed, n, c)
        assert any("triangle" in c["status"] for c in result.report["cameras"].values())
    for seed in (35, 36):
        result = run_synchronize(_unrelated(seed, 150))
        assert all(c["offset_frames"] == 0 for c in result.report["cameras"].values()), result.report["cameras"]


def test_led_short_session_placed_by_triangles_and_unrelated_cameras_not_moved():
    """150 frames (5 s) of the path: a pair alone is often ambiguous (before the triangles 15 of
    36 cameras of 12 seeds kept offset 0), but three cameras whose pairs agree confirm each other:
    every camera placed, none wrongly (measured 36 of 36). Four cameras that watched unrelated
    sessions: no camera moved (measured 0 of 36 over 12 seeds of slow 0.15-0.6 Hz paths, where
    a pair alone reached confidence 0.65 with 102 of 122 pairs consistent; 0 of 24 on 300
    frames)."""
    for seed in (3, 9):  # the seeds whose pairs with the reference are ambiguous
        offsets, shifts = _draw(seed, False)
        result = run_synchronize(led_session(seed, offsets, shifts, n_frames=150, timed=False))
        want = _relative(result, offsets)
        for n, c in result.report["cameras"].items():
            assert c["applied"] and c["offset_frames"] == round(want[n]), (n, c)
        assert any("triangle" in c["status"] for c in result.report["cameras"].values())
    for seed in (0, 1):
        result = run_synchronize(_unrelated(seed, 150))
        assert all(c["offset_frames"] == 0 for c in result.report["cameras"].values()), result.report["cameras"]
