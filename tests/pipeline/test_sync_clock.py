"""Clock shifts and rate errors of unsynchronised cameras, found from the wand
(:mod:`wandcal.sync.clock`), against the renderer's own camera clocks (:mod:`wandcal.renders.timing`).

The sessions are the planned (not drawn) ``ci-small-led`` (a single LED, 300 frames) and
``ci-small-2m`` (a 2-marker wand, 240 frames): whole-frame start offsets up to +-20 frames,
clock-rate errors up to 50 ppm, 0.3 ms jitter. Each camera's time stamps are its own clock
(``local_s``, what its ``timestamps.csv`` holds) and its markers the exact projections plus
Gaussian noise of the detector's centroid error measured on those renders (``wandcal bench e2e``:
0.015 px per coordinate for the LED, 0.008 px for the 2-marker wand). Over 10 s, two clocks 50
ppm apart drift 0.5 ms; at 30 Hz a frame is 33 ms, so what is measured here is a few hundredths
of a frame. ``studio12-2m`` (300 frames) adds lenses with distortion, which the epipolar check
does not model.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wandcal.renders.presets import ci_small_2m, ci_small_led, studio12_2m
from wandcal.renders.render import plan_session
from wandcal.renders.timing import SyncConfig
from wandcal.sync.match import synchronize

PRESETS = {"led": (ci_small_led, 300, 0.015), "2m": (ci_small_2m, 240, 0.008), "studio12-2m": (studio12_2m, 300, 0.01)}


def _session(kind: str, seed: int, sync: SyncConfig | None = None) -> tuple:
    """``(tracks, plan)``: each camera's ``(frames, own time stamps, markers + noise)`` where it sees
    the wand, the preset's clocks (or ``sync``)."""
    preset, n_frames, noise_px = PRESETS[kind]
    rs = preset()
    if sync is not None:
        rs = dataclasses.replace(rs, sync=sync)
    plan = plan_session(rs, n_frames, np.random.default_rng(seed))
    obs = plan.observations()
    rng = np.random.default_rng(seed + 1000)
    tracks = {}
    for k, cp in enumerate(plan.cameras):
        seen = np.isfinite(obs.uv[k]).any(axis=(1, 2))
        frames = obs.frames[seen]
        uv = obs.uv[k, seen] + rng.normal(0.0, noise_px, obs.uv[k, seen].shape)
        tracks[cp.camera.name] = (frames, cp.clock.local_s[frames], uv)
    return tracks, plan


def _clock_errors_ms(report: dict, tracks: dict, plan) -> dict:
    """Per camera but the reference, ``(error, error without the fraction)``: the worst (ms, over
    its frames) of its time stamps put on the reference's clock by the whole-frame offset and
    the clock fit, and by the offset alone, against the reference's own stamp at that instant."""
    fps = plan.render_scene.fps
    clocks = {cp.camera.name: cp.clock for cp in plan.cameras}
    ref, period = report["reference"], report["period_s"]
    ck_ref = clocks[ref]
    out = {}
    for name, (frames, local, _) in tracks.items():
        if name == ref:
            continue
        ck = clocks[name]
        true = ((ck.offset_frames - ck_ref.offset_frames) / fps + local * (1 + ck.rate_ppm * 1e-6)) / (
            1 + ck_ref.rate_ppm * 1e-6)
        t = local + report["cameras"][name]["offset_frames"] * period
        clock = report["subframe"]["cameras"][name]["clock"] or {"shift_s": 0.0, "rate_ppm": 0.0, "centre_s": 0.0}
        est = t + clock["shift_s"] + clock["rate_ppm"] * 1e-6 * (t - clock["centre_s"])
        out[name] = (1e3 * float(np.max(np.abs(est - true))), 1e3 * float(np.max(np.abs(t - true))))
    return out


@pytest.mark.parametrize("kind,bound_ms,ratio", [("led", 0.12, 0.2), ("2m", 0.45, 1.05)])
def test_clock_shift_and_rate_recovered(kind, bound_ms, ratio):
    """Seed 0 of each preset: every camera's clock is within ``bound_ms`` of the truth over the
    whole session, the worst camera within ``ratio`` of the worst with the whole-frame offsets
    alone. Measured: LED 0.042-0.072 ms (0.16-0.84 ms without the fraction: 0.09 of it; rates
    -93 / -87 / -11 ppm found for -84 / -86 / -19, every one applied). 2-marker (no rate under
    ``min_rate_frames``): 0.083-0.402 ms, cam1's shift applied (0.232 -> 0.148 ms), the others
    left as they are (the worst, cam3's -55 ppm drift, 0.402 ms either way). Before the finer
    search (a 0.167 ms floor on the stretches' standard error, rates only from 800 frames) none
    of these was applied. The lower bound (0.005 ms) checks that the truth is not compared with
    itself."""
    tracks, plan = _session(kind, 0)
    report = synchronize(tracks).report
    errors = _clock_errors_ms(report, tracks, plan)
    assert len(errors) == 3
    worst, worst_raw = (max(e[i] for e in errors.values()) for i in (0, 1))
    assert 0.005 < worst < bound_ms, errors
    assert worst < ratio * worst_raw, errors


def test_distorted_lenses_get_no_invented_rate():
    """``studio12-2m`` (12 cameras with distorted lenses, which the epipolar geometry does not
    model: median Sampson distances 0.2-0.3 px for 0.01 px of noise), 300 frames, seed 0: no
    camera's clock ends further from the truth than with the whole-frame offsets alone (measured:
    worst 0.348 ms either way, 1 of 11 applied), and no rate error over 200 ppm (the preset's
    clocks are within 50 ppm) is applied. Measured with a 2-marker wand's stretches under the
    session's best clock (as an LED's): rates of 400-800 ppm applied, a clock 2.7 ms off; with
    rates from 160 frames for a wand too, a 451 ppm rate on this session matched by its true
    times (bench e2e's 'truth, exact': 10 mm instead of 0.02)."""
    tracks, plan = _session("studio12-2m", 0)
    report = synchronize(tracks).report
    errors = _clock_errors_ms(report, tracks, plan)
    assert len(errors) == 11
    assert max(e for e, _ in errors.values()) <= 1.1 * max(r for _, r in errors.values()), errors
    for name, c in report["subframe"]["cameras"].items():
        assert c["clock"] is None or abs(c["clock"]["rate_ppm"]) < 200, (name, c["clock"])


def test_cameras_on_one_clock_get_no_shift():
    """Clocks that agree get no clock fit: the LED session fully synchronised (no offsets, no
    jitter), and the 2-marker one with start offsets up to +-20 frames and 0.3 ms of jitter but
    no rate errors (no fraction to find). Measured: no camera applied in either (the best shifts
    of the stretches within 0.04 ms of 0, under 3 standard errors). Cameras with 0.3 ms of jitter
    and a single LED can be fooled: over LED seeds 0-3, 2 of 12 cameras got a clock 0.12-0.14
    ms off (median Sampson distance at the 0.01 px noise floor lowered by 18-30 %), a case the
    bundle adjustment's clock check (:func:`wandcal.stages.bundle.check_clock_shifts`) judges."""
    for kind, sync in (("led", SyncConfig()), ("2m", SyncConfig(max_offset_frames=20, jitter_ms=0.3))):
        tracks, plan = _session(kind, 0, sync)
        report = synchronize(tracks).report
        for name, c in report["subframe"]["cameras"].items():
            assert c["clock"] is None or not c["clock"]["applied"], (kind, name, c["clock"])
        assert max(e for e, _ in _clock_errors_ms(report, tracks, plan).values()) < 0.005
