"""Fused markers and long streaks (issue 16): found in a frame, told apart, and the frames they spoil.

The blobs are the renderer's (:func:`wandcal.renders.frames.add_streak`: disks of radius 3 px,
PSF 0.8 px, 2 DN of read noise over a 10 DN background, 8 bits), so the shapes are those the
detector meets in rendered sessions.
"""

from __future__ import annotations

import numpy as np
import pytest

from wandcal.detectors.blob_shapes import FUSED, STREAK, elongated_blobs, shape_moments, untrusted_frames
from wandcal.detectors.blobs import BlobConfig, _threshold_level, detect_blobs
from wandcal.detectors.wand import WandTrack
from wandcal.renders.frames import add_streak


def _frame(marks, seed=0, noise=2.0):
    """8-bit frame 160 x 120 with ``marks`` = [(path (S, 2), radius, level)]: each mark integrated along its path."""
    im = np.zeros((120, 160), np.float32)
    for uv, r, level in marks:
        uv = np.asarray(uv, float).reshape(-1, 2)
        add_streak(im, uv, [r] * len(uv), [level / len(uv)] * len(uv), 0.8, 4)
    im += 10.0 + np.random.default_rng(seed).normal(0.0, noise, im.shape)
    return np.clip(np.rint(im), 0, 255).astype(np.uint8)


def _arc(length_px, radius_px=60.0, centre=(80.0, 60.0)):
    """A path of ``length_px`` along an arc of ``radius_px``, its middle at ``centre`` (1 px steps)."""
    th = np.linspace(-0.5, 0.5, int(np.ceil(length_px)) + 1) * length_px / radius_px
    return np.c_[centre[0] + radius_px * np.sin(th), centre[1] + radius_px * (1.0 - np.cos(th))]


@pytest.mark.parametrize("level", [200.0, 800.0])
@pytest.mark.parametrize("length", [10.0, 14.0, 20.0])
def test_long_streak_is_a_streak(level, length):
    """A streak the detector drops (circularity < 0.5: 10 px and more here) is reported as a streak,
    saturated (800 DN clipped at 255) or not; rho measured 1.22-1.50 (FUSED_RHO 1.6)."""
    im = _frame([(_arc(length), 3.0, level)])
    assert detect_blobs(im).shape[0] == 0
    odd = elongated_blobs(im)
    assert odd.shape == (1, 6) and odd[0, 2] == STREAK and abs(np.sin(odd[0, 4])) < 0.05  # along u
    assert 1.0 * length < odd[0, 5] < 1.25 * length  # the smear: the streak's length (measured 1.03-1.16 times it)
    assert np.hypot(odd[0, 0] - 80.0, odd[0, 1] - 60.0) < length ** 2 / 24 / 60 + 0.1  # the arc's mean position


@pytest.mark.parametrize("length", [0.0, 4.0, 8.0])
def test_short_streak_is_trusted(length):
    """Streaks up to 8 px (1.3 marker diameters) stay one trusted marker: no elongated blob; the
    centroid strays from the mid-exposure position by s^2 / (24 R) = 0.044 px at 8 px on a 60 px arc
    (measured 0.053 with the noise)."""
    im = _frame([(_arc(length) if length else [[80.0, 60.0]], 3.0, 200.0)])
    assert detect_blobs(im).shape[0] == 1
    assert elongated_blobs(im).shape[0] == 0


@pytest.mark.parametrize("level", [200.0, 800.0])
@pytest.mark.parametrize("weight", [1.0, 0.6])
@pytest.mark.parametrize("sep", [5.0, 6.0, 7.0, 8.0])
def test_fused_pair_is_fused(sep, weight, level):
    """Two markers 5-8 px apart (radius 3 px; the second at ``weight`` of the first's level; 800 DN
    saturates) are one blob, kept by the detector up to 6-7 px apart and dropped beyond: either
    way reported fused (rho measured 1.72-2.45)."""
    im = _frame([([[80.0 - sep / 2, 60.0]], 3.0, level), ([[80.0 + sep / 2, 60.0]], 3.0, level * weight)])
    odd = elongated_blobs(im)
    assert odd.shape == (1, 6) and odd[0, 2] == FUSED and abs(np.sin(odd[0, 4])) < 0.05
    assert abs(odd[0, 1] - 60.0) < 0.1


def test_separate_markers_and_round_marker_are_not_elongated():
    im = _frame([([[40.0, 60.0]], 3.0, 200.0), ([[80.0, 60.0]], 3.0, 120.0), ([[120.0, 30.0]], 2.0, 90.0)])
    assert detect_blobs(im).shape[0] == 3
    assert elongated_blobs(im).shape == (0, 6)


def test_shape_moments_of_a_round_marker():
    """A round marker: circularity near 1 (measured 0.99), excess variance near 0."""
    im = _frame([([[80.3, 60.7]], 3.0, 200.0)])
    level, bg = _threshold_level(im, BlobConfig())
    circ, excess, _, sigma, _, _ = shape_moments(im, 80.3, 60.7, 30.0, level, bg)
    assert 0.95 < circ <= 1.0 and excess < 0.1 and 1.0 < sigma < 2.0


def _track(n=30):
    """A wand track of ``n`` frames, A, B, C on a horizontal line moving right 2 px a frame, every
    frame found."""
    u = 20.0 + 2.0 * np.arange(n)
    uv = np.stack([np.c_[u, np.full(n, 50.0)], np.c_[u + 10, np.full(n, 50.0)], np.c_[u + 30, np.full(n, 50.0)]], 1)
    return WandTrack(np.arange(n, dtype=np.int64), uv, np.tile([0, 1, 2], (n, 1)).astype(np.int64), np.ones(n), 0.33,
                     ("",) * n)


def test_untrusted_frames_drops_the_wand_next_to_an_elongated_blob():
    """An elongated blob on the wand's line (frame 3, fused) or next to it (frame 5, a streak 4 px
    off) removes the wand from that frame; one far from the wand (frame 7) does not; a frame without
    a wand (frame 9) gets the reason; an elongated reflection at one place in every frame is ignored."""
    t = _track()
    t = WandTrack(t.frames, t.uv, t.indices, t.confidence, t.b_fraction, tuple("fewer than three candidates"
                                                                               if k == 9 else "" for k in range(30)))
    t.uv[9], t.indices[9] = np.nan, -1
    static = [[140.0, 100.0, STREAK, 3.0, 0.5, 9.0]]
    odd = [np.array(static) for _ in range(30)]
    odd[3] = np.array(static + [[t.uv[3, 0, 0] + 2.0, 50.0, FUSED, 2.5, 0.0, 7.0]])
    odd[5] = np.array(static + [[t.uv[5, 1, 0], 54.0, STREAK, 2.0, 1.2, 6.0]])
    odd[7] = np.array(static + [[t.uv[7, 0, 0], 90.0, FUSED, 2.5, 0.0, 7.0]])
    odd[9] = np.array(static + [[60.0, 60.0, FUSED, 2.5, 0.0, 7.0]])
    new, dropped = untrusted_frames(t, odd)
    assert dropped.tolist() == [k in (3, 5) for k in range(30)]
    assert new.reasons[3] == "fused" and new.reasons[5] == "streak" and new.reasons[7] == "" and new.reasons[9] == "fused"
    assert np.all(np.isnan(new.uv[[3, 5]])) and np.all(new.indices[[3, 5]] == -1)
    assert new.n_wand == 27 and new.skipped_counts() == {"fused": 2, "streak": 1}
    same, none = untrusted_frames(t, [np.array(static)] * 30)
    assert same is t and not none.any()


def test_untrusted_frames_checks_its_input():
    with pytest.raises(ValueError, match="one array per frame"):
        untrusted_frames(_track(5), [np.zeros((0, 6))] * 4)
    with pytest.raises(ValueError, match="one array per frame"):
        untrusted_frames(_track(5), [np.zeros((0, 6))] * 5, [np.zeros((0, 4))] * 4)


def test_a_streak_pointing_at_a_round_blob_is_fused():
    """Frame 0: a streak-shaped blob whose axis (along u) points at a round blob 20 px on: fused
    (two unequal markers and the wand's next one). Frame 1: the round blob 20 px across the axis:
    a streak. Frame 2: the blob it points at is itself elongated (the wand sliding along itself,
    every marker streaked): a streak."""
    t = _track(3)
    t = WandTrack(np.array([0, 5, 10]), np.full((3, 3, 2), np.nan), np.full((3, 3), -1), np.zeros(3), 0.33,
                  ("fewer than three candidates",) * 3)  # frames apart: no neighbour to compare motion with
    odd = [np.array([[50.0, 50.0, STREAK, 3.0, 0.02, 9.0]]), np.array([[50.0, 50.0, STREAK, 3.0, 0.02, 9.0]]),
           np.array([[50.0, 50.0, STREAK, 3.0, 0.02, 9.0], [70.0, 50.0, STREAK, 3.0, 0.0, 9.0]])]
    blobs = [np.array([[70.0, 50.4, 30.0, 200.0]]), np.array([[50.0, 70.0, 30.0, 200.0]]),
             np.array([[70.0, 50.0, 30.0, 200.0]])]
    new, dropped = untrusted_frames(t, odd, blobs)
    assert new.reasons == ("fused", "streak", "streak") and not dropped.any()


def test_a_streak_that_hardly_moves_is_fused():
    """A streak-shaped blob with a 12 px smear: 1 px from a blob of the next frame, it cannot have
    moved its smear's length during the exposure (markers fused, e.g. a wand pointed at the camera:
    fused); 15 px from the nearest blob of both neighbours, it can (a streak); without a
    neighbouring frame, it stays a streak."""
    t = WandTrack(np.array([0, 1, 5, 6, 20]), np.full((5, 3, 2), np.nan), np.full((5, 3), -1), np.zeros(5), 0.33,
                  ("fewer than three candidates",) * 5)
    row = [50.0, 50.0, STREAK, 3.5, 1.0, 12.0]
    odd = [np.array([row]), np.zeros((0, 6)), np.array([row]), np.zeros((0, 6)), np.array([row])]
    blobs = [np.zeros((0, 4)), np.array([[51.0, 50.0, 30.0, 200.0]]), np.zeros((0, 4)),
             np.array([[65.0, 50.0, 30.0, 200.0]]), np.zeros((0, 4))]
    new, _ = untrusted_frames(t, odd, blobs)
    assert new.reasons == ("fused", "fewer than three candidates", "streak", "fewer than three candidates", "streak")


def test_untrusted_frames_of_a_two_marker_track():
    """A 2-marker wand's EndsTrack: the frame whose ends pass by a fused blob loses its wand and its
    segment (-1), the others keep theirs."""
    from wandcal.detectors.two_marker import EndsTrack

    n = 6
    uv = np.full((n, 3, 2), np.nan)
    uv[:, 0] = np.c_[20.0 + 3 * np.arange(n), np.full(n, 40.0)]
    uv[:, 2] = uv[:, 0] + [40.0, 0.0]
    t = EndsTrack(np.arange(n, dtype=np.int64), uv, np.tile([0, -1, 1], (n, 1)).astype(np.int64), np.ones(n),
                  np.zeros(n, np.int64), ("",) * n)
    odd = [np.zeros((0, 6))] * n
    odd[2] = np.array([[uv[2, 0, 0] + 20.0, 41.0, FUSED, 2.5, 0.0, 7.0]])
    new, dropped = untrusted_frames(t, odd)
    assert dropped.tolist() == [False, False, True, False, False, False]
    assert new.segment.tolist() == [0, 0, -1, 0, 0, 0] and new.reasons[2] == "fused" and new.n_wand == 5
    assert isinstance(new, EndsTrack) and np.all(np.isnan(new.uv[2]))
