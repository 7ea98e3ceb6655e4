"""A single LED found among one camera's blobs and tracked: one bright moving point per frame.

Pure functions over pixel arrays (no I/O), one camera at a time, with the 2-marker wand's pieces:

1. *Static blobs* are set aside as for the wands (:func:`wandcal.detectors.wand.identify_wands`,
   the same masks and :class:`wandcal.detectors.wand.WandConfig` settings): lamp reflections,
   the other cameras' rings.
2. *Tracking*, frame by frame: the LED is the one candidate left. While a track is alive (its
   last frame at most ``max_gap_frames`` before), the LED is predicted at constant velocity
   (:func:`wandcal.detectors.two_marker.predict_track`, the ends' tracker) and every candidate is
   scored by its squared distance to the prediction in units of the expected prediction error.
   The nearest is taken when the next nearest is clearly farther (confidence ``1 - exp(-margin /
   2)`` at least ``min_confidence``; else the frame is skipped as "ambiguous", the track kept)
   and it lies within the step a track may make and :data:`GATE_SIGMAS` expected errors of the
   prediction ("jump" otherwise: the track ends; a frame with exactly one candidate then starts
   a new track). Without a
   live track a frame starts one only when it has exactly one candidate; with several, which is
   the LED is not a choice ("ambiguous").
3. *Segments* (the frames of one track) shorter than ``min_track_frames`` are dropped ("short
   track"): a spurious blob alone in a frame while the LED is hidden starts a track that
   nothing continues.

:func:`one_blob_share` is the single LED's signature (near 1 in a LED session's frames): the
detection infers ``--object led`` from it where no wand can be ordered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wandcal.detectors.two_marker import _candidate_points, _confidence, _drop_short, predict_track, start_tracking
from wandcal.detectors.wand import FrameTrack, WandConfig

__all__ = ["GATE_SIGMAS", "LED_SKIP_REASONS", "LedTrack", "identify_led", "one_blob_share"]

GATE_SIGMAS = 4.0
"""A candidate farther than this many expected prediction errors from a live track's prediction
(or than the track's step) is a "jump", not the LED. A wand's ends are also held by their
length; a LED has nothing else, and a spurious blob 40 px from the prediction one frame after
the LED vanished is otherwise taken."""

LED_SKIP_REASONS = ("no blobs", "ambiguous", "jump", "short track")
"""Every reason a frame can be skipped for, in :attr:`LedTrack.reasons` ("ambiguous": several
candidates and no live track to choose between them, or two about equally near its prediction)."""


@dataclass(frozen=True, eq=False)
class LedTrack(FrameTrack):
    """The single LED tracked in one camera's frames (:func:`identify_led`).

    Attributes
    ----------
    frames : (n,) int64
        Frame numbers, as given.
    uv : (n, 3, 2) float64
        The LED in slot 0 (marker A, px; B and C NaN); NaN where none was found.
    indices : (n, 3) int64
        Row of the LED in the frame's blob array, then -1, -1; -1 where none.
    confidence : (n,) float64
        In [0, 1]; 0 where none.
    segment : (n,) int64
        The track (0, 1, ... in frame order) of each LED frame, -1 where none.
    reasons : tuple of str
        ``""`` where the LED was found, else one of :data:`LED_SKIP_REASONS`.
    static : (m, 3) float64
        The static blobs set aside.
    """

    frames: np.ndarray
    uv: np.ndarray
    indices: np.ndarray
    confidence: np.ndarray
    segment: np.ndarray
    reasons: tuple
    static: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_segments(self) -> int:
        return int(self.segment.max()) + 1 if self.segment.size and self.segment.max() >= 0 else 0


def identify_led(frames, blobs, config: WandConfig | None = None) -> LedTrack:
    """Find and track a single LED in each frame of one camera (module docstring).

    Parameters
    ----------
    frames : (n,) array_like of int
        Frame numbers, strictly increasing; gaps are frames that are missing.
    blobs : sequence of n (n_i, >= 2) array_like
        Each frame's blobs (px), (u, v) first; ``area`` (column 2) and ``peak`` (3) choose the
        candidates when a frame has more than ``config.max_candidates``.
    config : WandConfig, optional
        Static blobs, ``max_jump_px``, ``accel_px``, ``position_noise_px``, ``max_gap_frames``,
        ``min_track_frames``, ``min_confidence``, ``max_candidates``.

    Returns
    -------
    LedTrack

    Raises
    ------
    ValueError
        As :func:`wandcal.detectors.wand.identify_wands` (bad frames, blobs or config).
    """
    config, fr, arrays, uv, idx, conf, seg, reasons, static, rows = start_tracking(frames, blobs, config)
    n = fr.size
    if n == 0:
        return LedTrack(fr, uv, idx, conf, seg, ())
    n_seg, alive = 0, False
    last_t, pos, vel = -1, None, None
    for t in range(n):
        r = rows[t]
        pts = arrays[t][r, :2]
        if alive and fr[t] - fr[last_t] > config.max_gap_frames:
            alive = False
        if r.size == 0:
            reasons[t] = "no blobs"
            continue
        choice = None
        if alive:
            gap = float(fr[t] - fr[last_t])
            pred, sig, step = predict_track(pos, vel, gap, config)
            cost = np.sum((pts - pred) ** 2, axis=1) / sig ** 2
            order = np.argsort(cost, kind="stable")
            k = int(order[0])
            if np.linalg.norm(pts[k] - pred) > min(step, GATE_SIGMAS * sig):
                reasons[t] = "jump"
                alive = False
            else:
                c = float(_confidence(cost[order[1]] - cost[k])) if r.size > 1 else 1.0
                if c < config.min_confidence:
                    reasons[t] = "ambiguous"
                    continue
                choice = (k, c)
        if choice is None:
            if r.size != 1:
                reasons[t] = reasons[t] or "ambiguous"
                continue
            choice = (0, 1.0)
            n_seg += 1
            vel = None
        else:
            vel = (pts[choice[0]] - pos) / float(fr[t] - fr[last_t])
        k, c = choice
        pos = pts[k].copy()
        alive, last_t = True, t
        uv[t, 0], idx[t, 0], conf[t], seg[t], reasons[t] = pts[k], r[k], c, n_seg - 1, ""
    seg = _drop_short(seg, reasons, config.min_track_frames)
    gone = seg < 0
    uv[gone], idx[gone], conf[gone] = np.nan, -1, 0.0
    return LedTrack(fr, uv, idx, conf, seg, tuple(reasons), static)


def one_blob_share(blobs, config: WandConfig | None = None) -> float:
    """Share of the frames (with any candidate blob, static blobs set aside) whose candidates are
    exactly one blob: near 1 for a single LED's frames, near 0 for a wand's."""
    config = WandConfig() if config is None else config
    pts = [p for p in _candidate_points(blobs, config) if len(p)]
    return sum(len(p) == 1 for p in pts) / len(pts) if pts else 0.0
