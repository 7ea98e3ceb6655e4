"""The offset search's gathered scoring (wandcal.sync.offsets._scores: each camera's lifted points
gathered coordinate by coordinate, wandcal.sync.epipolar.lifted_inlier_counts) against the
general path (epipolar_inlier_counts on the marker pairs of _paired), on ci-small ground truth with
a known offset, dropped frames, blanked markers and A/C swapped in some frames."""

import numpy as np

from wandcal.sync.epipolar import epipolar_inlier_counts
from wandcal.sync.offsets import _check_track, _paired, _scores, _subsample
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

