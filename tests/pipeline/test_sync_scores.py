"""The offset search's gathered scoring (wandcal.sync.offsets._scores: each camera's lifted points'
products gathered frame by frame, wandcal.sync.epipolar.lifted_inlier_counts) against the
general path (epipolar_inlier_counts on the marker pairs of _paired), on ci-small ground truth with
a known offset, dropped frames, blanked markers and A/C swapped in some frames; and the quick scan
that stands for the coarse one where its peak is clear (_coarse_scores, _peak_confidence)."""

import numpy as np
import pytest

from wandcal.renders.presets import ci_small
from wandcal.renders.render import plan_session
from wandcal.sync.epipolar import (_kth_smallest, _robust_fit, epipolar_inlier_counts, lifted_inlier_counts,
                                   lifted_products)
from wandcal.sync.offsets import (SLOT_TABLE_SPAN, OffsetConfig, _check_track, _coarse_scores, _pair_offset, _paired,
                                  _peak_confidence, _scores, _slot_index, _subsample)
from tests.pipeline.test_sync import _plan, _spoil, _windows


def _pair(seed=1, offset=37):
    plan = _plan()
    rng = np.random.default_rng(seed)
    (fi, ui), (fj, uj) = [(*_spoil(rng, f, uv),) for f, uv in _windows(plan, [0, offset, 0, 0]).values()][:2]
    return (fi, ui), (fj, uj)


def test_gathered_scores_are_the_general_counts_and_peak_at_the_true_offset():
    """Counts of 41 candidate offsets around the true +37 frames, plain and lifted, every 2nd
    frame of camera j (the coarse scan's subsampling): the gathered path gives the same counts as
    epipolar_inlier_counts of the paired markers, exactly (the same fits; measured: equal), and
    both peak at the true offset with over 85 % of its pairs consistent (measured 93 %, plain and
    lifted) and the best candidate 3 or more frames away under half of it (measured 0.21 plain,
    0.25 lifted). The gathered path gives camera j's points once for every set (the stacked
    product of fit_epipolar_products), the general one per set."""
    (fi, ui), (fj, uj) = _pair()
    ti, tj = _check_track(fi, ui, "i"), _check_track(fj, uj, "j")
    sub = _subsample(tj, tj.slots.size // 2)
    offsets = np.arange(17, 58)
    a, b, valid = _paired(ti.slots, ti.uv, sub.slots, sub.uv, offsets)
    for lifted in (False, True):
        got, matched = _scores(ti, sub, offsets, 2.0, lifted)
        want = epipolar_inlier_counts(a, b, valid, 2.0, lifted, ti.T, tj.T)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(matched, valid.sum(axis=1))
        k = int(np.argmax(got))
        assert offsets[k] == 37
        assert got[k] > 0.85 * matched[k], (got[k], matched[k])
        far = np.abs(offsets - offsets[k]) >= 3
        assert got[far].max() < 0.5 * got[k], (got[far].max(), got[k])



def test_slot_lookup_is_the_binary_search():
    """_slot_index (a table of the span for slots spanning at most SLOT_TABLE_SPAN times their
    number, else a binary search each) against searchsorted clipped to a valid index, on 200 seeded
    slot sets with gaps of 1-3 frames (the table) and 1-200 frames (the search), empty ones among
    them: the same indices and hits, exactly."""
    rng = np.random.default_rng(4)
    paths = set()
    for trial in range(200):
        gap = 4 if trial % 2 else 201
        si = np.cumsum(rng.integers(1, gap, size=int(rng.integers(0, 50)))) + int(rng.integers(-60, 60))
        sj = np.sort(rng.choice(np.arange(-150, 300), size=int(rng.integers(0, 40)), replace=False))
        offsets = np.arange(-int(rng.integers(0, 30)), int(rng.integers(0, 30)) + 1)
        idx, hit = _slot_index(si, sj, offsets)
        target = sj[None, :] + offsets[:, None]
        want = np.clip(np.searchsorted(si, target), 0, max(si.size - 1, 0))
        np.testing.assert_array_equal(idx, want)
        np.testing.assert_array_equal(hit, si[want] == target if si.size else np.zeros(target.shape, bool))
        if si.size:
            paths.add(int(si[-1] - si[0]) + 1 <= SLOT_TABLE_SPAN * si.size + 64)
    assert paths == {True, False}


def test_kth_smallest_of_each_row_is_the_sorted_rows_entry():
    """_kth_smallest (one partition of rows padded with -inf and inf) against np.sort, on 50 seeded
    rows of 0-40 finite distances among inf, each its own k (0 to the last finite one): equal."""
    rng = np.random.default_rng(6)
    d = np.where(rng.random((50, 40)) < rng.random((50, 1)), rng.exponential(size=(50, 40)), np.inf)
    n_finite = np.isfinite(d).sum(axis=1)
    kth = np.minimum((rng.random(50) * n_finite).astype(int), np.maximum(n_finite - 1, 0))
    np.testing.assert_array_equal(_kth_smallest(d, kth), np.sort(d, axis=1)[np.arange(50), kth])


def test_fitting_the_first_pairs_is_the_fit_mask_of_them():
    """_robust_fit with fit_cols (the first pairs of each set fitted, only they measured until the
    last fit: end_distances' fitted ends) against the fit mask of those pairs over all of them: the
    same distances, exactly (measured: equal), on 12 candidate offsets of ci-small with dropped
    frames and blanked markers, the first 40 % of each set's pairs fitted."""
    (fi, ui), (fj, uj) = _pair()
    ti, tj = _check_track(fi, ui, "i"), _check_track(fj, uj, "j")
    a, b, valid = _paired(ti.slots, ti.uv, tj.slots, tj.uv, np.arange(31, 43))
    qa, qb = lifted_products(a, ti.T, False), lifted_products(b, tj.T, False)
    c = int(0.4 * valid.shape[1])
    mask = np.zeros_like(valid)
    mask[:, :c] = True
    want, n_want = _robust_fit(qa, qb, valid, 2.0, False, ti.T[0, 0], tj.T[0, 0], fit=mask)
    got, n_got = _robust_fit(qa, qb, valid, 2.0, False, ti.T[0, 0], tj.T[0, 0], fit_cols=c)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(n_got, n_want)
    assert np.isfinite(got).sum() == valid.sum() and n_got.min() > 100


@pytest.mark.parametrize("lifted, t", [(True, 6), (False, 3)])
def test_lifted_inlier_counts_names_missing_products(lifted, t):
    """Too few products for the model (the lifted G needs all 10, F the first 6) is a ValueError
    that says so, not an index error deep in the fit."""
    qa = np.ones((t, 2, 20))
    with pytest.raises(ValueError, match=f"must hold {10 if lifted else 6} products"):
        lifted_inlier_counts(qa, qa[:, :1], np.ones((2, 20), bool), 2.0, lifted, 1.0, 1.0)


@pytest.mark.parametrize("empty", ["i", "j", "both"])
def test_a_pair_with_a_camera_without_frames_is_not_reliable(empty):
    """estimate_pair_offset of a camera that has no wand frames (either side, or both): no
    offset scores, and the estimate is not reliable for too few shared frames (no error)."""
    from wandcal.sync.offsets import estimate_pair_offset

    rng = np.random.default_rng(5)
    slots, uv = np.arange(50), rng.uniform(0, 640, (50, 3, 2))
    none, no_uv = np.zeros(0, np.int64), np.zeros((0, 3, 2))
    i = (none, no_uv) if empty in ("i", "both") else (slots, uv)
    j = (none, no_uv) if empty in ("j", "both") else (slots, uv)
    p = estimate_pair_offset(*i, *j)
    assert not p.reliable and p.score == 0 and p.n_matched == 0 and "too few shared wand frames" in p.reason


def test_peak_confidence_is_the_best_over_the_best_outside_its_peak():
    """_peak_confidence: 1 - rival / best with the rival the best outside _peak's peak. Scores
    whose median is 7.5 put the peak's level at 30.6: the peak around 100 takes 50 and 60 and
    what falls away from them (indices 0-7), so the rival is the 20 beyond (0.8, not the 60 of
    the peak's shoulder: 0.4); every candidate in the peak (no rival to stand clear of), no
    consistent pair, a tie outside the peak: 0."""
    score = np.array([1, 2, 10, 50, 100, 60, 5, 3, 20, 2])
    assert _peak_confidence(score) == pytest.approx(0.8, abs=1e-15)
    assert _peak_confidence(np.array([1, 5, 9, 5, 1])) == 0.0
    assert _peak_confidence(np.zeros(7, int)) == 0.0
    assert _peak_confidence(np.array([9, 1, 0, 1, 0, 9])) == 0.0  # the peak ends where the scores rise again


def _ring_tracks():
    from wandcal.bench.peers import ring_session

    obs = ring_session(2, 400)[1].obs
    return _check_track(obs.frames, obs.uv[0], "cam0"), _check_track(obs.frames, obs.uv[1], "cam1")


def test_quick_scan_stands_for_the_coarse_scan_where_its_peak_is_clear():
    """bench scale's 2 x 400 ring (synchronised, 0.5 px): the quick scan (every 8th frame of
    camera j, 50) peaks at offset 0 with confidence 0.91 (>= quick_confidence 0.8), so its
    scores are the coarse scan's, and the search ends where the 200 frames' scan does: offset 0,
    1200 of 1200 pairs, reliable, the confidence within 0.01 (measured 0.979 against 0.976; its
    rival moved). Without the quick scan (quick_frames 0) the coarse scores are the 200 frames'
    exactly, and so they are with quick_confidence 1 (the gate decides) and with coarse_frames 40
    (no quick scan longer than the coarse one)."""
    ti, tj = _ring_tracks()
    config = OffsetConfig(threads=1)
    offsets = np.arange(-100, 101)
    quick, _ = _scores(ti, _subsample(tj, 50), offsets, 2.0, False)
    coarse, _ = _scores(ti, _subsample(tj, 200), offsets, 2.0, False)
    assert 0.85 < _peak_confidence(quick) < 0.95 and offsets[np.argmax(quick)] == 0
    np.testing.assert_array_equal(_coarse_scores(ti, tj, offsets, config, False, 1), quick)
    np.testing.assert_array_equal(_coarse_scores(ti, tj, offsets, OffsetConfig(quick_frames=0), False, 1), coarse)
    np.testing.assert_array_equal(_coarse_scores(ti, tj, offsets, OffsetConfig(quick_confidence=1.0), False, 1),
                                  coarse)
    np.testing.assert_array_equal(_coarse_scores(ti, tj, offsets, OffsetConfig(coarse_frames=40, quick_confidence=1e-9),
                                                 False, 1), _scores(ti, _subsample(tj, 40), offsets, 2.0, False)[0])
    got = _pair_offset(ti, tj, config, ("cam0", "cam1"), False)[0]
    want = _pair_offset(ti, tj, OffsetConfig(quick_frames=0, threads=1), ("cam0", "cam1"), False)[0]
    assert (got.offset_frames, got.score, got.n_matched, got.reliable) == (want.offset_frames, want.score,
                                                                          want.n_matched, want.reliable) == \
        (0, 1200, 1200, True)
    assert abs(got.confidence - want.confidence) < 0.01 and got.confidence > 0.95


def test_an_unclear_quick_scan_falls_back_to_the_coarse_scan():
    """A camera filming another session (test_sync's unrelated pair): the quick scan's best (19
    pairs) ties with a candidate outside its peak, confidence 0 < 0.8, and the coarse scores are
    the 200 frames' exactly."""
    a = plan_session(ci_small(), 240, np.random.default_rng(6)).observations()
    b = plan_session(ci_small(), 240, np.random.default_rng(106)).observations()
    ti, tj = _check_track(a.frames, a.uv[0], "cam0"), _check_track(b.frames, b.uv[1], "cam1")
    offsets = np.arange(-100, 101)
    quick, _ = _scores(ti, _subsample(tj, 50), offsets, 2.0, False)
    coarse, _ = _scores(ti, _subsample(tj, 200), offsets, 2.0, False)
    assert _peak_confidence(quick) == 0.0 and not np.array_equal(quick, coarse)
    np.testing.assert_array_equal(_coarse_scores(ti, tj, offsets, OffsetConfig(), False, 1), coarse)
