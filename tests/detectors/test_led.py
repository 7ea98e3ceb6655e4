"""A single LED tracked in one camera (wandcal.detectors.led): the one moving blob found among
static and spurious blobs, frames skipped by reason (ambiguous, jump, short track, no blobs), the
one-blob signature that the detection infers a LED from.

The frames are built from ground truth: ci-small's planned wand's marker A (a smooth 3-D path)
projected into each camera, with Gaussian centre noise, static distractors, single-frame spurious
blobs and dropped views, each seeded (tests/detectors/test_two_marker.py's ``blob_frames``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from wandcal.detectors.led import LED_SKIP_REASONS, identify_led, one_blob_share
from wandcal.detectors.two_marker import two_marker_share
from wandcal.detectors.wand import WandConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_two_marker import _plan, blob_frames  # noqa: E402


@pytest.fixture(scope="module")
def plan():
    return _plan()


def test_led_found_among_static_and_spurious_blobs(plan):
    """ci-small, every camera, 400 frames, 0.2 px noise, 2 static blobs, 5 % spurious, 2 % dropped:
    the LED is found in at least 95 % of the frames that show it (measured 96.9-98.2 %), every
    found frame that shows it within 1 px of the truth (measured max 0.80 px: 0.2 px noise, 4
    sigma over 1250 views), at most 1 % of the found frames where the truth shows none (measured
    0 of 273-344 here; other seeds 0-2, a spurious blob a few px from where the LED vanished),
    the static blobs set aside and never taken; each skipped frame gives a documented reason."""
    for cam in range(plan.n_cams):
        uv = plan.uv[cam]
        rng = np.random.default_rng(10 + cam)
        blobs = blob_frames(uv, rng, markers=(0,), spurious=0.05)
        t = identify_led(np.arange(uv.shape[0]), blobs)
        seen = np.all(np.isfinite(uv[:, 0]), axis=1)
        f = t.found
        assert (f & seen).sum() >= 0.95 * seen.sum(), (cam, (f & seen).sum(), seen.sum())
        err = np.linalg.norm(t.uv[f & seen, 0] - uv[f & seen, 0], axis=1)
        assert err.max() < 1.0, (cam, err.max())
        assert (f & ~seen).sum() <= 0.01 * f.sum(), (cam, (f & ~seen).sum())
        assert t.static.shape[0] == 2
        d_static = np.linalg.norm(t.uv[f, 0][:, None] - t.static[None, :, :2], axis=2)
        assert d_static.min() > 3.0, d_static.min()
        assert np.all(np.isnan(t.uv[f, 1:])) and np.all(t.indices[f, 1:] == -1)
        assert set(t.skipped_counts()) <= set(LED_SKIP_REASONS)
        assert sum(t.skipped_counts().values()) == uv.shape[0] - t.n_wand


def _line(n=40, start=(100.0, 200.0), step=(4.0, 1.5)):
    """A LED moving at constant velocity: (n, 2) px."""
    return np.asarray(start) + np.arange(n)[:, None] * np.asarray(step)


def _frames(points, extra=None):
    """Blobs (k, 4) per frame: the LED, plus ``extra`` {frame: [(u, v), ...]}."""
    out = []
    for f, p in enumerate(points):
        rows = [[*p, 20.0, 200.0]] + [[*q, 20.0, 200.0] for q in (extra or {}).get(f, [])]
        out.append(np.array(rows))
    return out


def test_two_blobs_near_the_prediction_are_ambiguous_and_counted():
    """A second blob 1 px from the LED: which is the LED is not clear, the frame is skipped as
    ambiguous (and counted) and the track goes on; a blob far from the prediction is not taken."""
    pts = _line()
    t = identify_led(np.arange(40), _frames(pts, {20: [pts[20] + (1.0, 0.0)], 25: [(500.0, 50.0)]}))
    assert t.reasons[20] == "ambiguous" and not t.found[20]
    assert t.skipped_counts() == {"ambiguous": 1}
    assert t.found[25] and np.allclose(t.uv[25, 0], pts[25])
    assert t.n_segments == 1


def test_several_blobs_without_a_track_are_ambiguous():
    """Two moving blobs from the start: no track says which is the LED; nothing is guessed."""
    a, b = _line(), _line(start=(400.0, 100.0), step=(-3.0, 2.0))
    t = identify_led(np.arange(40), _frames(a, {f: [b[f]] for f in range(40)}))
    assert t.n_wand == 0 and t.skipped_counts() == {"ambiguous": 40}


def test_a_jump_ends_the_track_and_a_lone_blob_starts_a_new_one():
    """The LED 200 px off its prediction (found elsewhere after a frame): the far frame, its only
    blob, starts a new track that the next frames continue; a lone blob after the track is lost
    (``max_gap_frames`` 1) that no frame continues is a short track."""
    pts = _line()
    pts[20:] += (200.0, 0.0)
    t = identify_led(np.arange(40), _frames(pts))
    assert t.n_wand == 40 and t.n_segments == 2
    assert t.segment[19] == 0 and t.segment[20] == 1
    empty = [np.zeros((0, 4))] * 3
    lone = _frames(_line(20)) + empty + [np.array([[300.0, 300.0, 20.0, 200.0]])] + empty
    t = identify_led(np.arange(len(lone)), lone, WandConfig(max_gap_frames=1))
    assert t.reasons[23] == "short track" and t.n_wand == 20
    assert t.skipped_counts() == {"no blobs": 6, "short track": 1}


def test_jump_when_the_only_blob_is_far_from_a_live_track():
    """A live track whose frame holds one blob 150 px off its prediction and a second, farther
    one: neither is within the gate, the frame is a jump (two candidates cannot start a track)."""
    pts = _line()
    frames = _frames(pts)
    frames[20] = np.array([[pts[20][0] + 150.0, pts[20][1], 20.0, 200.0], [50.0, 450.0, 20.0, 200.0]])
    t = identify_led(np.arange(40), frames)
    assert t.reasons[20] == "jump"
    assert t.skipped_counts() == {"jump": 1}


def test_one_blob_share_tells_a_led_from_wands(plan):
    """The signature of a LED: one candidate blob in most frames (measured 0.99 here), against
    a 2-marker wand's frames (0.14: an end outside the image or dropped) and a 3-marker wand's
    (0.06); the two static blobs of every frame do not count."""
    uv = plan.uv[0]
    led = blob_frames(uv, np.random.default_rng(1), markers=(0,))
    two = blob_frames(uv, np.random.default_rng(1), markers=(0, 2))
    three = blob_frames(uv, np.random.default_rng(1), markers=(0, 1, 2))
    assert one_blob_share(led) > 0.9 and one_blob_share(two) < 0.3 and one_blob_share(three) < 0.2
    assert two_marker_share(led) < 0.1
    assert one_blob_share([]) == 0.0
