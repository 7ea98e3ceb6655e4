"""The synchronizer: camera start offsets found from the wand, applied by frame number or by time.

Tracks come from the renderer's ground truth without images (:func:`sample_renders.render.plan_session`
of ``ci-small``: 4 cameras, 30 Hz, a waved wand): each camera's own frame numbers, optionally its
own time stamps (``j / fps`` plus jitter, starting at 0 whatever its offset).
"""

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from calib.camera import CameraSpec
from pipeline.io import read_observations_csv, write_observations_csv
from pipeline.sync import common_period, frame_period, group_by_time, sync_report, synchronize, time_slots
from pipeline.sync_offsets import OffsetConfig, epipolar_inlier_counts, estimate_pair_offset
from sample_renders.presets import ci_small
from sample_renders.render import plan_session
from sample_renders.timing import SyncConfig

REAL = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "mocaprasp_7jun" / "wandcal"


def _plan(seed=0, n_frames=400, sync=None):
    rs = ci_small()
    sync = SyncConfig() if sync is None else sync
    rs = dataclasses.replace(rs, faults=dataclasses.replace(rs.faults, dropped_rate=0.0), sync=sync)
    return plan_session(rs, n_frames, np.random.default_rng(seed))


def _windows(plan, offsets, n_own=300, margin=50):
    """Each camera's own frames ``0..n_own-1``; camera k's frame j shows session frame
    ``j + margin + offsets[k]``: ``{name: (frames, uv)}``."""
    obs = plan.observations()
    out = {}
    for k, name in enumerate(obs.camera_names):
        session = np.arange(n_own) + margin + offsets[k]
        out[name] = (np.arange(n_own), obs.uv[k, session])
    return out


def _spoil(rng, frames, uv, drop=0.03, nan=0.05, swap=0.02):
    """Drop frames, blank single markers (NaN) and exchange A and C in a few frames."""
    keep = rng.random(frames.size) >= drop
    frames, uv = frames[keep], uv[keep].copy()
    uv[rng.random(uv.shape[:2]) < nan] = np.nan
    swapped = rng.random(frames.size) < swap
    uv[swapped] = uv[swapped, ::-1]
    seen = np.isfinite(uv).any(axis=(1, 2))
    return frames[seen], uv[seen]


def _relative(report, truth):
    """Estimated and true offsets relative to the report's reference camera."""
    ref = report["reference"]
    est = {n: c["offset_frames"] for n, c in report["cameras"].items()}
    return est, {n: truth[n] - truth[ref] for n in truth}


def test_drop_in_one_camera_does_not_shift_pairs():
    """cam1 keeps 150 of 200 frames (0.1 ms clock jitter): every kept frame joins its own instant."""
    rng = np.random.default_rng(0)
    t = np.arange(200) / 40.0
    keep = np.sort(rng.choice(200, 150, replace=False))
    g = group_by_time([t, t[keep] + rng.normal(0, 1e-4, 150)], 0.005)
    assert g.shape == (2, 200)
    assert np.array_equal(g[0], np.arange(200))
    assert np.array_equal(np.flatnonzero(g[1] >= 0), keep) and np.array_equal(g[1][keep], np.arange(150))


def test_known_offsets_recovered_by_frame_number():
    """Offsets 0, +50, -50, +37 frames, 3 % of frames dropped, 5 % of markers NaN, A/C swapped in
    2 % of frames: every offset exact, each with confidence >= 0.7 (measured 0.80-0.87) and over
    90 % of the paired markers consistent (measured 95-97 %: the swapped frames are the rest).
    The samples are then the session's instants: camera k's sample at reference frame f shows
    the session frame of the reference's frame f."""
    plan = _plan()
    true = [0, 50, -50, 37]
    rng = np.random.default_rng(1)
    tracks = {n: (*_spoil(rng, f, uv),) for n, (f, uv) in _windows(plan, true).items()}
    obs = synchronize({n: (f, None, uv) for n, (f, uv) in tracks.items()})
    report = sync_report(obs)
    est, want = _relative(report, dict(zip(obs.camera_names, true)))
    assert est == want, f"estimated {est}, true {want} (frames)"
    assert report["matched_by"] == "frame" and report["offsets"] == "auto"
    for name, c in report["cameras"].items():
        assert c["applied"], f"{name}: {c['status']}"
        if c["status"] != "reference":
            assert c["confidence"] >= 0.7 and c["score"] > 0.9 * c["n_matched"], (name, c)
    for k, name in enumerate(obs.camera_names):
        frames, uv = tracks[name]
        idx = np.searchsorted(obs.frames, frames + est[name])
        np.testing.assert_array_equal(obs.uv[k, idx], uv)
        assert np.sum(np.isfinite(obs.uv[k, :, 0, 0])) == np.sum(np.isfinite(uv[:, 0, 0]))
    json.dumps(report)


def test_offsets_recovered_from_own_time_stamps():
    """Rendered clocks: offsets up to +-50 frames, 0.5 ms jitter; each camera's time stamps start
    at 0 (``local_s``). The offsets (whole periods) added to them give the same samples as the
    true session times do, and every offset is the true one."""
    plan = _plan(seed=2, n_frames=300, sync=SyncConfig(max_offset_frames=50, jitter_ms=0.5))
    obs = plan.observations()
    rng = np.random.default_rng(3)
    local, session = {}, {}
    for k, cp in enumerate(plan.cameras):
        frames, uv = _spoil(rng, obs.frames, obs.uv[k], swap=0.0)
        local[cp.camera.name] = (frames, cp.clock.local_s[frames], uv)
        session[cp.camera.name] = (frames, cp.clock.time_s[frames], uv)
    synced = synchronize(local)
    report = sync_report(synced)
    est, want = _relative(report, {cp.camera.name: cp.clock.offset_frames for cp in plan.cameras})
    assert est == want, f"estimated {est}, true {want} (frames)"
    assert report["matched_by"] == "time_s" and abs(report["period_s"] - 1 / 30) < 1e-6
    oracle = synchronize(session, offsets="none")
    np.testing.assert_array_equal(synced.uv, oracle.uv)


def test_camera_far_from_the_reference_is_placed_through_another():
    """cam0 (the reference, most frames) sees session frames 0-219, cam1 120-319, cam2 210-399:
    cam2 shares 10 frames with cam0 (too few), 110 with cam1; it is placed through cam1 at
    +210 frames (cam1 +120, cam2 - cam1 +90)."""
    obs = plan_session(ci_small(), 400, np.random.default_rng(4)).observations()
    spans = {"cam0": (0, 220), "cam1": (120, 320), "cam2": (210, 400)}
    tracks = {}
    for name, (a, b) in spans.items():
        k = obs.index(name)
        tracks[name] = (np.arange(b - a), None, obs.uv[k, a:b])
    out = synchronize(tracks, config=OffsetConfig(max_offset_frames=250))
    cams = sync_report(out)["cameras"]
    assert sync_report(out)["reference"] == "cam0"
    assert cams["cam1"]["offset_frames"] == 120 and cams["cam1"]["via"] == "cam0"
    assert cams["cam2"]["offset_frames"] == 210 and cams["cam2"]["via"] == "cam1" and cams["cam2"]["applied"]
    assert cams["cam2"]["confidence"] <= cams["cam1"]["confidence"] + 1e-12


def test_too_few_frames_keeps_offset_zero_and_says_so(caplog):
    """Two cameras sharing 20 frames (60 marker pairs, under the 90 required): offset 0 is kept,
    the report and a warning say why."""
    obs = plan_session(ci_small(), 60, np.random.default_rng(5)).observations()
    tracks = {"cam0": (np.arange(20), None, obs.uv[0, 20:40]), "cam1": (np.arange(60), None, obs.uv[1])}
    with caplog.at_level(logging.WARNING, logger="pipeline.sync_offsets"):
        out = synchronize(tracks)
    cams = sync_report(out)["cameras"]
    weak = cams["cam0"]
    assert sync_report(out)["reference"] == "cam1"
    assert weak["offset_frames"] == 0 and not weak["applied"] and "too few shared wand frames" in weak["status"]
    assert any("cam0" in r.getMessage() and "not applied" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(out.frames, np.arange(60))


def test_unrelated_or_still_wand_is_not_applied():
    """A camera filming another session (no offset fits: 19 % of the pairs consistent at best,
    bound 30 %; 13-27 % over 8 seeds), and a wand held still (a flat score: three fixed points
    with 0.1 px noise fit every offset, 715 of 717 pairs at the best, 583 at a rival 44 frames
    away, confidence 0.18) are reported and left at offset 0."""
    a = plan_session(ci_small(), 240, np.random.default_rng(6)).observations()
    b = plan_session(ci_small(), 240, np.random.default_rng(106)).observations()
    p = estimate_pair_offset(a.frames, a.uv[0], b.frames, b.uv[1], names=("cam0", "cam1"))
    assert not p.reliable and p.score < 0.3 * p.n_matched and "no offset fits" in p.reason, p
    rng = np.random.default_rng(7)
    still = a.uv[:2, 100] + rng.normal(0, 0.1, (240, 2, 3, 2))  # (240, cams, 3, 2)
    if np.isnan(still).any():
        pytest.skip("sample 100 not seen by both cameras")
    q = estimate_pair_offset(np.arange(240), still[:, 0], np.arange(240), still[:, 1])
    assert not q.reliable and "ambiguous" in q.reason and q.confidence < 0.5, q
    out = synchronize({"c0": (np.arange(240), None, still[:, 0]), "c1": (np.arange(240), None, still[:, 1])})
    assert all(c["offset_frames"] == 0 for c in sync_report(out)["cameras"].values())


def test_given_and_disabled_offsets():
    obs = plan_session(ci_small(), 50, np.random.default_rng(8)).observations()
    tracks = {n: (obs.frames, None, obs.uv[k]) for k, n in enumerate(obs.camera_names)}
    given = synchronize(tracks, offsets={"cam1": 5})
    assert given.frames[0] == 0 and given.frames[-1] == 54
    assert sync_report(given)["cameras"]["cam1"] == {"offset_frames": 5, "estimate_frames": 5, "confidence": None,
                                                     "score": None, "n_matched": None, "applied": True,
                                                     "via": None, "status": "given"}
    for off in ("none", {}):
        np.testing.assert_array_equal(synchronize(tracks, offsets=off).uv, obs.uv)
    assert sync_report(synchronize(tracks, config=OffsetConfig(max_offset_frames=0)))["cameras"]["cam0"]["status"] \
        == "not estimated"
    assert sync_report(obs) is None


@pytest.mark.parametrize("kwargs,message", [
    ({"offsets": "maybe"}, "offsets must be one of auto, none or a mapping"),
    ({"offsets": {"camX": 1}}, r"offsets: unknown camera\(s\) camX"),
    ({"offsets": {"cam0": 1.5}}, "offsets must be whole frames"),
    ({"config": {"max_offset_frames": 5}}, "config must be a pipeline.sync_offsets.OffsetConfig"),
    ({"tolerance_frac": 0.6}, r"tolerance_frac must be in \(0, 0.5\)"),
])
def test_bad_arguments_name_themselves(kwargs, message):
    tracks = {"cam0": (np.arange(3), None, np.zeros((3, 3, 2))), "cam1": (np.arange(3), None, np.zeros((3, 3, 2)))}
    with pytest.raises(ValueError, match=message):
        synchronize(tracks, **kwargs)


@pytest.mark.parametrize("field,value,message", [
    ("max_offset_frames", -1, "max_offset_frames must be an integer >= 0, got -1"),
    ("threshold_px", 0.0, "threshold_px must be a positive number"),
    ("min_confidence", 1.0, r"min_confidence must be a number in \[0, 1\)"),
    ("min_inlier_fraction", 0.0, r"min_inlier_fraction must be a number in \(0, 1\]"),
    ("coarse_frames", 0, "coarse_frames must be an integer >= 1"),
    ("n_rivals", True, "n_rivals must be an integer >= 1, got True"),
])
def test_offset_config_validated(field, value, message):
    with pytest.raises(ValueError, match=message):
        OffsetConfig(**{field: value})


def test_inlier_counts_of_exact_pairs_and_shapes():
    """Exact projections (one session, no offset): every valid pair consistent; a set with
    fewer than 16 pairs scores 0; a shape mismatch names both shapes."""
    obs = plan_session(ci_small(), 60, np.random.default_rng(9)).observations()
    x_i, x_j = obs.uv[0].reshape(1, -1, 2), obs.uv[1].reshape(1, -1, 2)
    valid = np.all(np.isfinite(x_i) & np.isfinite(x_j), axis=-1)
    few = valid & (np.cumsum(valid, axis=1) <= 15)
    counts = epipolar_inlier_counts(np.concatenate([x_i, x_i]), np.concatenate([x_j, x_j]),
                                    np.concatenate([valid, few]), 1.0)
    assert counts.tolist() == [int(valid.sum()), 0]
    with pytest.raises(ValueError, match=r"x_i and x_j must have shape \(K, n, 2\)"):
        epipolar_inlier_counts(x_i, x_j[:, :5], valid, 1.0)


def test_time_slots_follow_each_cameras_phase():
    """Frames half a period off the grid with 1 ms jitter, 2 % dropped, 3000 frames at 60 Hz:
    consecutive whole periods (no frame rounded to its neighbour's slot), and the fitted
    period is within 1e-7 s of 1/60, with or without the frame numbers."""
    rng = np.random.default_rng(10)
    j = np.sort(rng.choice(3000, 2940, replace=False))
    t = (j + 0.5) / 60.0 + np.clip(rng.normal(0, 1e-3, j.size), -3e-3, 3e-3)
    for frames in (None, j):
        period, n_periods = frame_period(t, frames)
        assert abs(period - 1 / 60) < 1e-7 and n_periods == j[-1] - j[0]
        slots = time_slots(t, period)
        np.testing.assert_array_equal(slots - slots[0], j - j[0])
    assert frame_period([1.0]) == (None, 0.0)


def test_period_of_a_camera_with_few_frames_far_apart():
    """A camera seeing 21 frames in three bursts over 380 frames (1 ms jitter, 60 Hz): counted by
    its frame numbers, its period is within 2e-6 s; the common period is that of the camera
    spanning the most periods, not the one whose short, gappy track fits worst."""
    rng = np.random.default_rng(12)
    j = np.r_[0:7, 200:207, 373:380]
    t = j / 60.0 + np.clip(rng.normal(0, 1e-3, j.size), -3e-3, 3e-3)
    assert abs(frame_period(t, j)[0] - 1 / 60) < 2e-6
    full = np.arange(400)
    t_full = full / 60.0 + np.clip(rng.normal(0, 1e-3, 400), -3e-3, 3e-3)
    assert abs(common_period([t, t_full], [j, full]) - 1 / 60) < 1e-6


def test_observations_csv_without_times_is_shifted(tmp_path):
    """observations.csv with each camera's own frame numbers: read with the offsets applied
    (cam1 +40, cam2 -25 relative to cam0), or as written with ``offsets="none"``."""
    plan = _plan(seed=11)
    true = [0, 40, -25, 0]
    windows = _windows(plan, true)
    names = list(windows)[:3]
    uv = np.stack([windows[n][1] for n in names])
    from calib.observations import WandObservations

    write_observations_csv(tmp_path / "observations.csv", WandObservations(tuple(names), np.arange(300), uv))
    specs = [CameraSpec(n, 640, 480) for n in names]
    obs = read_observations_csv(tmp_path / "observations.csv", specs)
    report = sync_report(obs)
    est, want = _relative(report, dict(zip(names, true[:3])))
    assert est == want
    raw = read_observations_csv(tmp_path / "observations.csv", specs, offsets="none")
    assert raw.frames.tolist() == list(range(300)) and sync_report(raw)["offsets"] == "none"


@pytest.mark.skipif(not (REAL / "blobs.csv").exists(), reason="../shared/realdata is not present")
def test_real_recording_shares_one_clock():
    """The MoCapRasp recording (two cameras, own frame numbers, one clock at 40 Hz): offset 0,
    confidence 0.87 measured (bound 0.7), 3810 of 3822 marker pairs consistent; the samples are
    those of matching without offsets."""
    from calib.camera import Wand
    from pipeline.blobs_csv import order_blob_frames, read_blobs_csv
    from pipeline.io import read_cameras_json

    specs = read_cameras_json(REAL / "cameras.json")
    tracks, _, _ = order_blob_frames(read_blobs_csv(REAL / "blobs.csv", specs), Wand(55.0, 102.0).b_fraction)
    obs = synchronize(tracks)
    report = sync_report(obs)
    for name, c in report["cameras"].items():
        assert c["offset_frames"] == 0 and c["applied"], (name, c)
        if c["status"] != "reference":
            assert c["confidence"] > 0.7 and c["score"] > 0.95 * c["n_matched"], c
    np.testing.assert_array_equal(obs.uv, synchronize(tracks, offsets="none").uv)


def test_synchronised_slow_wand_keeps_equal_frame_numbers():
    """Hardware-synchronised cameras and a wand moving a tenth of the usual distance per frame
    (the 30 Hz track linearly interpolated 10x), 0.2 px noise: offsets 0 and +-1 then explain
    nearly the same pairs, and equal frame numbers must stay simultaneous (DESIGN.md) unless the
    wand clearly says otherwise: every camera's offset is 0."""
    plan = _plan(n_frames=80)
    obs0 = plan.observations()
    rng = np.random.default_rng(4)
    t = np.arange(0, 79, 0.1)
    tracks = {}
    for k, name in enumerate(obs0.camera_names):
        uv = obs0.uv[k]
        lo = np.floor(t).astype(int)
        w = (t - lo)[:, None, None]
        slow = (1 - w) * uv[lo] + w * uv[lo + 1] + rng.normal(0, 0.2, (t.size, 3, 2))
        keep = np.all(np.isfinite(slow), axis=(1, 2))
        tracks[name] = (np.arange(t.size)[keep], None, slow[keep])
    report = sync_report(synchronize(tracks))
    assert {n: c["offset_frames"] for n, c in report["cameras"].items()} == {n: 0 for n in obs0.camera_names}
