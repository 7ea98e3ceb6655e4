"""The synchronizer: camera start offsets found from the wand, applied by frame number or by time;
time-stamped cameras interpolated to the reference's instants, their fractional clock offsets and
rate errors found from the wand (:mod:`wandcal.sync.subframe`).

Tracks come from the renderer's ground truth without images (:func:`wandcal.renders.render.plan_session`
of ``ci-small``: 4 cameras, 30 Hz, a waved wand): each camera's own frame numbers, optionally its
own time stamps (``j / fps`` plus jitter, starting at 0 whatever its offset).
"""

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import CameraSpec
from wandcal.formats.json_io import read_observations_csv, write_observations_csv
from wandcal.sync.match import common_period, frame_period, group_by_time, synchronize, time_slots
from wandcal.sync.subframe import SubframeConfig
from wandcal.sync.epipolar import epipolar_distances, epipolar_inlier_counts
from wandcal.sync.offsets import OffsetConfig, _paired, estimate_offsets, estimate_pair_offset
from wandcal.renders.presets import ci_small, studio12
from wandcal.renders.render import plan_session
from wandcal.renders.timing import SyncConfig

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
    synced = synchronize({n: (f, None, uv) for n, (f, uv) in tracks.items()})
    obs, report = synced.obs, synced.report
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
    true session times do, to 0.02 px (measured 0.0054 px: the offsets are whole periods of the
    period fitted to the jittered stamps, 1.1e-7 s short of 1/30 s, so 50 frames land 6 us early
    and the interpolated markers move by that; exactly, with interpolation off), and every
    offset is the true one."""
    plan = _plan(seed=2, n_frames=300, sync=SyncConfig(max_offset_frames=50, jitter_ms=0.5))
    obs = plan.observations()
    rng = np.random.default_rng(3)
    local, session = {}, {}
    for k, cp in enumerate(plan.cameras):
        frames, uv = _spoil(rng, obs.frames, obs.uv[k], swap=0.0)
        local[cp.camera.name] = (frames, cp.clock.local_s[frames], uv)
        session[cp.camera.name] = (frames, cp.clock.time_s[frames], uv)
    result = synchronize(local)
    synced, report = result.obs, result.report
    est, want = _relative(report, {cp.camera.name: cp.clock.offset_frames for cp in plan.cameras})
    assert est == want, f"estimated {est}, true {want} (frames)"
    assert report["matched_by"] == "time_s" and abs(report["period_s"] - 1 / 30) < 1e-6
    oracle = synchronize(session, offsets="none").obs
    np.testing.assert_array_equal(np.isnan(synced.uv), np.isnan(oracle.uv))
    np.testing.assert_allclose(synced.uv, oracle.uv, rtol=0, atol=0.02)
    nearest = SubframeConfig(interpolate=False)
    np.testing.assert_array_equal(synchronize(local, subframe=nearest).obs.uv,
                                  synchronize(session, offsets="none", subframe=nearest).obs.uv)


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
    cams = out.report["cameras"]
    assert out.report["reference"] == "cam0"
    assert cams["cam1"]["offset_frames"] == 120 and cams["cam1"]["via"] == "cam0"
    assert cams["cam2"]["offset_frames"] == 210 and cams["cam2"]["via"] == "cam1" and cams["cam2"]["applied"]
    assert cams["cam2"]["confidence"] <= cams["cam1"]["confidence"] + 1e-12


def test_too_few_frames_keeps_offset_zero_and_says_so(caplog):
    """Two cameras sharing 20 frames (60 marker pairs, under the 90 required): offset 0 is kept,
    the report and a warning say why."""
    obs = plan_session(ci_small(), 60, np.random.default_rng(5)).observations()
    tracks = {"cam0": (np.arange(20), None, obs.uv[0, 20:40]), "cam1": (np.arange(60), None, obs.uv[1])}
    with caplog.at_level(logging.WARNING, logger="wandcal.sync.offsets"):
        out = synchronize(tracks)
    cams = out.report["cameras"]
    weak = cams["cam0"]
    assert out.report["reference"] == "cam1"
    assert weak["offset_frames"] == 0 and not weak["applied"] and "too few shared wand frames" in weak["status"]
    assert any("cam0" in r.getMessage() and "not applied" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(out.obs.frames, np.arange(60))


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
    assert all(c["offset_frames"] == 0 for c in out.report["cameras"].values())


def test_given_and_disabled_offsets():
    obs = plan_session(ci_small(), 50, np.random.default_rng(8)).observations()
    tracks = {n: (obs.frames, None, obs.uv[k]) for k, n in enumerate(obs.camera_names)}
    given = synchronize(tracks, offsets={"cam1": 5})
    assert given.obs.frames[0] == 0 and given.obs.frames[-1] == 54
    assert given.report["cameras"]["cam1"] == {"offset_frames": 5, "estimate_frames": 5, "confidence": None,
                                                     "score": None, "n_matched": None, "applied": True,
                                                     "via": None, "status": "given"}
    for off in ("none", {}):
        np.testing.assert_array_equal(synchronize(tracks, offsets=off).obs.uv, obs.uv)
    assert synchronize(tracks, config=OffsetConfig(max_offset_frames=0)).report["cameras"]["cam0"]["status"] \
        == "not estimated"


@pytest.mark.parametrize("kwargs,message", [
    ({"offsets": "maybe"}, "offsets must be one of auto, none or a mapping"),
    ({"offsets": {"camX": 1}}, r"offsets: unknown camera\(s\) camX"),
    ({"offsets": {"cam0": 1.5}}, "offsets must be whole frames"),
    ({"config": {"max_offset_frames": 5}}, "config must be a wandcal.sync.offsets.OffsetConfig"),
    ({"tolerance_frac": 0.6}, r"tolerance_frac must be in \(0, 0.5\)"),
])
def test_bad_arguments_name_themselves(kwargs, message):
    tracks = {"cam0": (np.arange(3), None, np.zeros((3, 3, 2))), "cam1": (np.arange(3), None, np.zeros((3, 3, 2)))}
    with pytest.raises(ValueError, match=message):
        synchronize(tracks, **kwargs)


@pytest.mark.parametrize("field,value,message", [
    ("max_offset_frames", -1, r"max_offset_frames must be an integer >= 0, got -1 \(int\)"),
    ("max_offset_frames", 3.0, r"max_offset_frames must be an integer >= 0, got 3.0 \(float\)"),
    ("threshold_px", 0.0, r"threshold_px must be a positive number, got 0.0 \(float\)"),
    ("threshold_px", "2", r"threshold_px must be a positive number, got '2' \(str\)"),
    ("min_confidence", 1.0, r"min_confidence must be a number in \[0, 1\), got 1.0 \(float\)"),
    ("min_inlier_fraction", 0.0, r"min_inlier_fraction must be a number in \(0, 1\]"),
    ("min_inlier_fraction", float("nan"), r"min_inlier_fraction must be a number in \(0, 1\], got nan"),
    ("coarse_frames", 0, "coarse_frames must be an integer >= 1"),
    ("quick_frames", -1, "quick_frames must be an integer >= 0"),
    ("quick_confidence", 0.0, r"quick_confidence must be a number in \(0, 1\], got 0.0"),
    ("quick_confidence", 1.5, r"quick_confidence must be a number in \(0, 1\], got 1.5"),
    ("n_rivals", True, r"n_rivals must be an integer >= 1, got True \(bool\)"),
    ("threads", -1, r"threads must be an integer >= 0, got -1 \(int\)"),
    ("threads", 2.0, r"threads must be an integer >= 0, got 2.0 \(float\)"),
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
    with pytest.raises(ValueError, match=r"x_i and x_j must be arrays of shape \(K, n, 2\)"):
        epipolar_inlier_counts(x_i, x_j[:, :5], valid, 1.0)


def _distance_summary(d) -> list:
    """Per candidate set: ``[finite distances, their sum, their median]``."""
    out = []
    for row in d:
        f = row[np.isfinite(row)]
        out.append([int(f.size), float(f.sum()), float(np.median(f)) if f.size else None])
    return out


def _assert_summaries_equal(got, want, what):
    for g, w in zip(got, want, strict=True):
        assert g[0] == w[0], f"{what}: {g[0]} finite distances, recorded {w[0]}"
        for x, y in zip(g[1:], w[1:]):
            assert (x is None and y is None) or abs(x - y) <= 1e-8 * abs(y) + 1e-11, f"{what}: {x!r}, recorded {y!r}"


def test_offsets_unchanged_by_the_shared_fit():
    """The offset search gives what it gave before its epipolar fit and Sampson distance moved to
    wandcal.calib.fundamental (recorded at commit c460aa1 in ``data/sync_offsets_before_shared_fit.json``):
    estimate_offsets on the fixture of test_known_offsets_recovered_by_frame_number, and
    estimate_pair_offset, epipolar_inlier_counts and epipolar_distances on three studio12 pairs
    (strong distortion: the lifted fit and its ridge) and on ci-small candidate sets, plain and
    lifted. Counts, offsets and confidences are asserted equal; distances (their sum and median
    per candidate set) to 1e-8 relative plus 1e-11 px. Measured on the recording machine: every
    output bit-identical until the normal matrices came from the points' symmetric products
    (fit_epipolar_products, the sums in another order); since then counts, offsets and
    confidences still equal, distances within 4.0e-10 relative, and the median distances of
    noise-free sets (~1e-12 px) within 1.3e-13 px: rounding magnified by the lifted normal
    matrices' squared condition. The searches run as recorded, without the quick scan
    (``quick_frames`` 0); with it (the default) every pair's offset, score, matched pairs,
    verdict and reason and every camera's applied offset and status are the recording's, and the
    pairs' confidences within 0.072 (the bound measured on 428 recorded searches, these among
    them: OffsetConfig.quick_confidence; here 0.033 at most), as rivals are found on 50 frames."""
    want = json.loads((Path(__file__).parent / "data" / "sync_offsets_before_shared_fit.json").read_text())
    plan = _plan()
    rng = np.random.default_rng(1)
    tracks = {n: (*_spoil(rng, f, uv),) for n, (f, uv) in _windows(plan, [0, 50, -50, 37]).items()}
    names = list(tracks)
    recorded = OffsetConfig(quick_frames=0)

    def assert_quick_agrees(p, w: dict):
        got = dataclasses.asdict(p)
        fields = ("cam_i", "cam_j", "offset_frames", "score", "n_matched", "reliable", "reason")
        assert {k: got[k] for k in fields} == {k: w[k] for k in fields}
        assert abs(got["confidence"] - w["confidence"]) <= 0.072, (got, w)

    frames, uvs = [tracks[n][0] for n in names], [tracks[n][1] for n in names]
    _, cams, pairs = estimate_offsets(names, frames, uvs, recorded)
    assert [dataclasses.asdict(p) for p in pairs] == want["estimate_offsets_ci_small"]["pairs"]
    assert [dataclasses.asdict(c) for c in cams] == want["estimate_offsets_ci_small"]["cameras"]
    _, quick_cams, quick_pairs = estimate_offsets(names, frames, uvs)
    assert len(quick_pairs) == len(pairs)
    for p, w in zip(quick_pairs, want["estimate_offsets_ci_small"]["pairs"]):
        assert_quick_agrees(p, w)
    want_cams = want["estimate_offsets_ci_small"]["cameras"]
    assert [(c.offset_frames, c.applied, c.status) for c in quick_cams] == \
        [(c["offset_frames"], c["applied"], c["status"]) for c in want_cams]
    cases = [("ci_small cam0-cam1 offsets 45..55", *tracks[names[0]], *tracks[names[1]], np.arange(45, 56))]
    rs = studio12()
    rs = dataclasses.replace(rs, faults=dataclasses.replace(rs.faults, dropped_rate=0.0), sync=SyncConfig())
    obs = plan_session(rs, 240, np.random.default_rng(4)).observations()
    s = np.arange(obs.frames.size)
    for ci, cj in [(0, 10), (7, 5), (2, 3)]:
        p = estimate_pair_offset(s, obs.uv[ci], s, obs.uv[cj], OffsetConfig(max_offset_frames=20, quick_frames=0))
        assert dataclasses.asdict(p) == want[f"estimate_pair_offset studio12 cam{ci}-cam{cj}"]
        assert_quick_agrees(estimate_pair_offset(s, obs.uv[ci], s, obs.uv[cj], OffsetConfig(max_offset_frames=20)),
                            want[f"estimate_pair_offset studio12 cam{ci}-cam{cj}"])
        cases.append((f"studio12 cam{ci}-cam{cj} offsets -3..3", s, obs.uv[ci], s, obs.uv[cj], np.arange(-3, 4)))
    for what, s_i, uv_i, s_j, uv_j, offsets in cases:
        a, b, valid = _paired(s_i, uv_i, s_j, uv_j, offsets)
        for lifted in (False, True):
            key = f"{what} lifted={lifted}"
            counts = epipolar_inlier_counts(a, b, valid, 2.0, lifted)
            assert counts.tolist() == want["candidate_sets"][key]["counts"], key
            _assert_summaries_equal(_distance_summary(epipolar_distances(a, b, valid, 2.0, lifted)),
                                    want["candidate_sets"][key]["distances"], key)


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
    from wandcal.calib.observations import WandObservations

    write_observations_csv(tmp_path / "observations.csv", WandObservations(tuple(names), np.arange(300), uv))
    specs = [CameraSpec(n, 640, 480) for n in names]
    tracks = read_observations_csv(tmp_path / "observations.csv", specs)
    est, want = _relative(synchronize(tracks).report, dict(zip(names, true[:3])))
    assert est == want
    raw = synchronize(tracks, offsets="none")
    assert raw.obs.frames.tolist() == list(range(300)) and raw.report["offsets"] == "none"


@pytest.mark.skipif(not (REAL / "blobs.csv").exists(), reason="../shared/realdata is not present")
def test_real_recording_shares_one_clock():
    """The MoCapRasp recording (two cameras, own frame numbers, one clock at 40 Hz): offset 0,
    confidence 0.87 measured (bound 0.7), 3810 of 3822 marker pairs consistent; the samples are
    those of matching with the offsets given as 0. Below a frame the wand says more: cam0's
    markers interpolated 5.2 ms later than its time stamps (0.21 of a period) fit cam1's
    epipolar geometry with half the median Sampson distance (0.175 -> 0.085 px), so that shift
    is applied (bounds 4-6.5 ms, improvement > 30 %); no rate error applied (-20 ppm estimated
    over six stretches, under three standard errors). The calibration's reprojection RMS drops
    from 0.21 to 0.13 px with it, its wand score from 0.689 to 0.683 %."""
    from wandcal.calib.camera import Wand
    from wandcal.detectors.ordering import order_blob_frames
    from wandcal.formats.blobs_csv import read_blobs_csv
    from wandcal.formats.json_io import read_cameras_json

    specs = read_cameras_json(REAL / "cameras.json")
    tracks = order_blob_frames(read_blobs_csv(REAL / "blobs.csv", specs), Wand(55.0, 102.0).b_fraction).tracks
    synced = synchronize(tracks)
    obs, report = synced.obs, synced.report
    for name, c in report["cameras"].items():
        assert c["offset_frames"] == 0 and c["applied"], (name, c)
        if c["status"] != "reference":
            assert c["confidence"] > 0.7 and c["score"] > 0.95 * c["n_matched"], c
    np.testing.assert_array_equal(obs.uv, synchronize(tracks, offsets={}).obs.uv)
    clock = report["subframe"]["cameras"]["cam0"]["clock"]
    assert report["subframe"]["reference"] == "cam1" and clock["partner"] == "cam1"
    assert clock["applied"] and 4e-3 < clock["shift_s"] < 6.5e-3 and clock["improvement"] > 0.3, clock
    assert clock["rate_ppm"] == 0.0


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
    report = synchronize(tracks).report
    assert {n: c["offset_frames"] for n, c in report["cameras"].items()} == {n: 0 for n in obs0.camera_names}


def _exact_rows(track_uv, view_uv) -> np.ndarray:
    """(n_views,) index of the row of ``track_uv`` equal to each view (NaN equal to NaN), -1 if none."""
    same = np.all((track_uv[None] == view_uv[:, None]) | (np.isnan(track_uv[None]) & np.isnan(view_uv[:, None])),
                  axis=(2, 3))
    return np.where(same.any(axis=1), np.argmax(same, axis=1), -1)


@pytest.mark.parametrize("jitter_ms,median_px,p99_px,max_px", [(0.5, 0.003, 0.025, 0.35), (1.0, 0.005, 0.05, 0.7)])
def test_interpolated_views_match_the_true_projections(jitter_ms, median_px, p99_px, max_px):
    """Rendered clocks (offsets up to +-50 frames, jitter, 3 % of frames dropped, exact
    projections, 2400 views of 1850 samples over seeds 0-2): each sample is at a reference
    frame's instant, and every other camera's view is the true projection of the wand at that
    instant. Measured, cubic (the default) at 0.5 ms: median error 0.0007 px, 99th percentile
    0.0076 px, worst 0.11 px (a marker missing in the frame after a dropped one, taken from the
    nearest frame 0.5 ms away); at 1 ms 0.0014, 0.015, 0.22 px. Linear interpolation: 0.0077,
    0.055, 0.14 px (0.5 ms); the nearest frame (interpolation off): 0.069, 0.58, 1.04 px. Bounds
    three to four times the measured."""
    from wandcal.calib.projection import project_points

    errors, n_interpolated = [], 0
    for seed in range(3):
        plan = _plan(seed=seed, n_frames=300, sync=SyncConfig(max_offset_frames=50, jitter_ms=jitter_ms))
        obs = plan.observations()
        rng = np.random.default_rng(seed + 20)
        tracks = {}
        for k, cp in enumerate(plan.cameras):
            frames, uv = _spoil(rng, obs.frames, obs.uv[k], nan=0.0, swap=0.0)
            tracks[cp.camera.name] = (frames, cp.clock.local_s[frames], uv)
        synced = synchronize(tracks)
        out, report = synced.obs, synced.report
        r = out.index(report["reference"])
        frames_r, _, uv_r = tracks[report["reference"]]
        row = _exact_rows(uv_r, out.uv[r])
        has = row >= 0
        markers = plan.trajectory.markers_at(plan.cameras[r].clock.time_s[frames_r[row[has]]])
        for k, cp in enumerate(plan.cameras):
            if k != r:
                truth, _ = project_points(markers, cp.camera.intrinsics, cp.camera.pose)
                e = np.linalg.norm(out.uv[k, has] - truth, axis=-1)
                errors.append(e[np.isfinite(e)])
        sub = report["subframe"]
        assert sub["method"] == "cubic" and sub["n_interpolated"] > 2 * out.n_samples and sub["n_nearest"] < 5
        n_interpolated += sub["n_interpolated"]
    e = np.concatenate(errors)
    assert np.median(e) < median_px and np.percentile(e, 99) < p99_px and e.max() < max_px, \
        f"median {np.median(e):.4f} px, 99 % {np.percentile(e, 99):.4f} px, worst {e.max():.4f} px " \
        f"({n_interpolated} views interpolated)"


def test_neighbours_swapped_missing_or_dropped_are_not_interpolated_across():
    """A wand moving 10 px per frame (33 ms), one camera interpolated at instants 10 ms after
    each frame: exact between good frames; not across an A/C exchange, a dropped frame or a
    frame number gap (the instant is 0.3 period from both frames: the view is left out); a marker
    missing in one neighbour is taken from the other side's extrapolation only when the instant
    lies within ``nearest_periods``; the nearest frame is kept as it is only when no neighbour
    supports an extrapolation."""
    from wandcal.sync.subframe import DROPPED, EXACT, EXTRAPOLATED, INTERPOLATED, NEAREST, interpolate_at

    period = 1 / 30
    n = 12
    t = np.arange(n) * period
    frames = np.arange(n)
    uv = np.stack([np.stack([10 * frames + 100, np.full(n, 50.0 + m * 30)], axis=-1) for m in range(3)], axis=1)
    uv[4] = uv[4, ::-1]  # A and C exchanged in frame 4
    keep = frames != 8  # frame 8 dropped
    at = t + 0.010
    out, how = interpolate_at(t[keep], uv[keep], at, period, frames[keep])
    want_u = 10 * (at / period) + 100
    for f in (0, 1, 2, 5, 9, 10):
        assert how[f] == INTERPOLATED and np.allclose(out[f, :, 0], want_u[f]), (f, out[f], how[f])
    for f in (3, 4, 7):  # brackets frame 4 (exchanged) or the gap left by frame 8
        assert how[f] == DROPPED and np.isnan(out[f]).all(), (f, how[f])
    assert how[11] == DROPPED  # after the last frame, 0.3 period away
    near = t + 0.002  # 0.06 period after each frame: within nearest_periods (0.1)
    out, how = interpolate_at(t[keep], uv[keep], near, period, frames[keep])
    assert how[7] == EXTRAPOLATED and np.allclose(out[7, :, 0], 10 * near[7] / period + 100)  # from frames 6, 7
    assert how[4] == NEAREST and np.array_equal(out[4], uv[4])  # exchanged: no neighbour agrees with it
    assert how[11] == EXTRAPOLATED and how[0] == INTERPOLATED
    out, how = interpolate_at(t[keep], uv[keep], t[keep], period, frames[keep])
    assert np.all(how == EXACT) and np.array_equal(out, uv[keep])
    holed = uv.copy()
    holed[10, 1] = np.nan  # B missing in frame 10
    out, how = interpolate_at(t, holed, near, period, None)  # B of 9 + 2 ms: extrapolated from frames 8, 9
    assert how[9] == INTERPOLATED and np.allclose(out[9, :, 0], 10 * near[9] / period + 100)
    out, how = interpolate_at(t, holed, t + 0.010, period, None)  # 0.3 period: B left out
    assert how[9] == INTERPOLATED and np.isnan(out[9, 1]).all() and np.allclose(out[9, [0, 2], 0], want_u[9])
    renumbered = np.where(frames >= 9, frames + 1, frames)  # a frame-number gap between 8 and 9
    _, how = interpolate_at(t, uv, t + 0.010, period, renumbered)
    assert how[8] == DROPPED and how[9] == INTERPOLATED


def _clock_tracks(seed, n, shift_frames, rate_ppm, jitter_ms=0.5, noise_px=0.1, fps=30.0):
    """ci-small's wand seen by its four cameras, camera k's frame j at session time
    ``2 + shift_frames[k] / fps + local * (1 + rate_ppm[k] 1e-6)``, ``local = j / fps`` + jitter
    (its time stamps); markers inside the image with ``noise_px`` of noise, then 3 % of frames
    dropped, 5 % of markers blanked, 1 % of frames A/C exchanged. Returns the tracks and, per
    camera, its ``(shift_frames, rate_ppm)``."""
    from wandcal.calib.projection import project_points

    plan = plan_session(ci_small(), n + 150, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 50)
    tracks, clocks = {}, {}
    sigma = jitter_ms * 1e-3
    for k, cp in enumerate(plan.cameras):
        j = np.arange(n)
        local = j / fps + np.clip(rng.normal(0, sigma, n), -3 * sigma, 3 * sigma)

        def session(t, k=k):
            return 2.0 + shift_frames[k] / fps + np.asarray(t) * (1 + rate_ppm[k] * 1e-6)

        uv, depth = project_points(plan.trajectory.markers_at(session(local)), cp.camera.intrinsics, cp.camera.pose)
        inside = (depth > 0) & np.all((uv > 0) & (uv < np.array([cp.camera.width, cp.camera.height]) - 1), axis=-1)
        uv = np.where(inside[..., None], uv + rng.normal(0, noise_px, uv.shape), np.nan)
        frames, uv = _spoil(rng, j, uv, swap=0.01)
        tracks[cp.camera.name] = (frames, local[frames], uv)
        clocks[cp.camera.name] = (shift_frames[k] / fps, rate_ppm[k] * 1e-6)
    return tracks, clocks


def _clock_errors_s(report, tracks, clocks) -> dict:
    """Per camera, the worst error (s) over its frames of its time stamps mapped to the
    reference's clock (whole-frame offset and clock fit applied) against the truth."""
    ref, period = report["reference"], report["period_s"]
    out = {}
    for name, (_, local, _) in tracks.items():
        cam = report["cameras"][name]
        clock = report["subframe"]["cameras"][name]["clock"] or {"shift_s": 0.0, "rate_ppm": 0.0, "centre_s": 0.0}
        t = local + cam["offset_frames"] * period
        est = t + clock["shift_s"] + clock["rate_ppm"] * 1e-6 * (t - clock["centre_s"])
        (shift, rate), (shift_ref, rate_ref) = clocks[name], clocks[ref]
        true = (shift + local * (1 + rate) - shift_ref) / (1 + rate_ref)  # the reference's stamp at that instant
        out[name] = float(np.max(np.abs(est - true)))
    return out


def test_fractional_start_offsets_are_found_and_applied():
    """Start offsets of 20.3, -30.45 and 10.2 frames relative to cam0 (300 frames, 0.5 ms jitter,
    0.1 px noise, drops, blanks, exchanges): the whole frames are found, and the fraction from the
    wand (median Sampson distance of the interpolated markers against the reference's):
    every camera's clock is then within 0.6 ms of the truth over all its frames (measured, seeds
    0-2: 0.001-0.34 ms; without the fraction 3.3-15 ms), the median distance falls from 0.26-1.2
    px to 0.061-0.070 px (improvement 74-94 %, bound 50 %), and the best shifts of three or four
    stretches of the session agree. The same cameras with whole-frame offsets: nothing applied
    (best improvement at most 5 %, the threshold 15 %), clocks within 0.01 ms (bound 0.1 ms)."""
    tracks, clocks = _clock_tracks(0, 300, [0, 20.3, -30.45, 10.2], [0, 0, 0, 0])
    report = synchronize(tracks).report
    errors = _clock_errors_s(report, tracks, clocks)
    sub = report["subframe"]["cameras"]
    for name, err in errors.items():
        clock = sub[name]["clock"]
        assert err < 0.6e-3, f"{name}: clock {err * 1e3:.3f} ms off ({clock})"
        if name != report["reference"]:
            assert clock["applied"] and clock["improvement"] > 0.5, (name, clock)
    off = synchronize(tracks, subframe=SubframeConfig(refine="off")).report
    assert max(_clock_errors_s(off, tracks, clocks).values()) > 3e-3
    json.dumps(report)
    tracks, clocks = _clock_tracks(0, 300, [0, 20.0, -30.0, 10.0], [0, 0, 0, 0])
    report = synchronize(tracks).report
    for name, c in report["subframe"]["cameras"].items():
        if name != report["reference"]:
            assert not c["clock"]["applied"] and c["clock"]["improvement"] < 0.1, (name, c["clock"])
            assert c["clock"]["shift_s"] == 0.0 and "not applied" in c["clock"]["status"]
    assert max(_clock_errors_s(report, tracks, clocks).values()) < 0.1e-3


def test_clock_rate_is_found_over_a_long_session():
    """1500 frames (50 s) with clocks 100, -80 and 30 ppm off cam0's and fractional offsets: the
    rate is the slope of the best shift over six stretches of the session, applied where over
    three standard errors; every camera's clock is then within 0.5 ms of the truth over the
    whole session (measured, seed 1: 0.05-0.35 ms; the shift alone leaves 2.1-5.2 ms at the
    ends), rates within 15 ppm (measured 0.3-8.3 ppm off). 300 frames are too few: no rate is
    estimated."""
    tracks, clocks = _clock_tracks(1, 1500, [0, 20.3, -30.45, 10.2], [0, 100, -80, 30])
    report = synchronize(tracks).report
    ref = report["reference"]
    rate = {"cam0": 0.0, "cam1": 100.0, "cam2": -80.0, "cam3": 30.0}
    for name, err in _clock_errors_s(report, tracks, clocks).items():
        clock = report["subframe"]["cameras"][name]["clock"]
        assert err < 0.5e-3, f"{name}: clock {err * 1e3:.3f} ms off ({clock})"
        if name != ref:
            true_ppm = rate[name] - rate[ref]
            assert clock["applied"] and abs(clock["rate_ppm"] - true_ppm) < 15, (name, true_ppm, clock)
    short, _ = _clock_tracks(1, 300, [0, 20.3, -30.45, 10.2], [0, 100, -80, 30])
    for c in synchronize(short).report["subframe"]["cameras"].values():
        assert c["clock"] is None or (c["clock"]["estimate_rate_ppm"] is None and c["clock"]["rate_ppm"] == 0.0)


def test_sub_frame_report_and_options():
    """The report counts every camera's views by kind; with interpolation off there is none;
    frame numbers without times are matched whole (no sub-frame section)."""
    plan = _plan(seed=5, n_frames=120, sync=SyncConfig(max_offset_frames=10, jitter_ms=0.5))
    obs = plan.observations()
    tracks = {cp.camera.name: (obs.frames, cp.clock.local_s, obs.uv[k]) for k, cp in enumerate(plan.cameras)}
    synced = synchronize(tracks)
    out, sub = synced.obs, synced.report["subframe"]
    views = np.isfinite(out.uv).any(axis=(2, 3)).sum(axis=1)
    for k, name in enumerate(out.camera_names):
        c = sub["cameras"][name]
        assert c["n_exact"] + c["n_interpolated"] + c["n_extrapolated"] + c["n_nearest"] == views[k], (name, c)
    assert sub["n_interpolated"] == sum(c["n_interpolated"] for c in sub["cameras"].values())
    assert synchronize(tracks, subframe=SubframeConfig(interpolate=False)).report["subframe"] is None
    assert synchronize({n: (f, None, u) for n, (f, _, u) in tracks.items()}).report["subframe"] is None
    linear = synchronize(tracks, subframe=SubframeConfig(method="linear"))
    assert linear.report["subframe"]["method"] == "linear" and linear.obs.n_samples == out.n_samples


@pytest.mark.parametrize("kwargs,message", [
    ({"method": "spline"}, "method must be one of linear, cubic"),
    ({"refine": "yes"}, "refine must be one of auto, off"),
    ({"interpolate": 1}, r"interpolate must be True or False, got 1 \(int\)"),
    ({"max_gap_periods": 1.0}, "max_gap_periods must be a number > 1"),
    ({"nearest_periods": 0.6}, r"nearest_periods must be a number in \[0, 0.5\]"),
    ({"max_shift_periods": 0}, r"max_shift_periods must be a number in \(0, 1\]"),
    ({"threshold_px": True}, r"threshold_px must be a positive number, got True \(bool\)"),
    ({"min_improvement": 1.0}, r"min_improvement must be a number in \(0, 1\)"),
    ({"refine_frames": 0}, "refine_frames must be an integer >= 1"),
    ({"keep_clocks": ["cam1"]}, r"keep_clocks must be a tuple of camera names, got \['cam1'\] \(list\)"),
    ({"keep_clocks": (1,)}, "keep_clocks must be a tuple of camera names"),
])
def test_subframe_config_validated(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SubframeConfig(**kwargs)
    with pytest.raises(ValueError, match="subframe must be a wandcal.sync.subframe.SubframeConfig"):
        synchronize({"c0": (np.arange(3), np.arange(3) / 30, np.zeros((3, 3, 2)))}, subframe={"method": "linear"})



def test_sync_step_config_checks_offsets_as_synchronize_does():
    """SyncConfig refuses what synchronize refuses (one check, wandcal.sync.match.check_offsets);
    camera names are checked later, when the tracks are known."""
    from wandcal.stages.synchronize import SyncConfig

    assert SyncConfig(offsets={"camX": 3}).offsets == {"camX": 3}
    for bad, message in (("maybe", "offsets must be one of auto, none or a mapping"),
                         (3, "offsets must be one of auto, none or a mapping"),
                         ({"cam1": 1.5}, "offsets must be whole frames")):
        with pytest.raises(ValueError, match=message):
            SyncConfig(offsets=bad)
