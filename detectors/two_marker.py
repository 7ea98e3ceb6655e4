"""A 2-marker wand found among one camera's blobs and tracked: its two ends per frame, in segments.

Pure functions over pixel arrays (no I/O), one camera at a time:

1. *Static blobs* are set aside as for the 3-marker wand (:func:`wandcal.detectors.wand.identify_wands`,
   the same masks and :class:`wandcal.detectors.wand.WandConfig` settings).
2. *Tracking*, frame by frame: while a track is alive (its last frame at most
   ``max_gap_frames`` before), both ends are predicted at constant velocity and every ordered
   pair of candidate blobs is scored by its squared distance to the prediction, in units of
   the expected prediction error ``position_noise_px + accel_px * gap ** 1.5`` (a track's first
   step, without a velocity: ``max_jump_px * gap / 3``). The best pair is taken when the next
   best *other* pair is clearly worse ("ambiguous": confidence ``1 - exp(-margin / 2)`` under
   ``min_confidence``, the frame skipped, the track kept), each end lies within ``max_jump_px``
   per frame of its prediction (twice that on a track's first step, where only the last position
   predicts: a fast wand) and the image length changes by less than a factor 1.5 ("jump"
   otherwise, the track ends: an end hidden and a spurious blob in its place). A frame with one candidate is skipped ("one blob": an end
   hidden, or both ends fused).
3. *Segments*: within a track the ends keep their labels by continuity. Where continuity
   cannot tell the ends apart — the swapped labelling of the chosen pair scores within the
   confidence margin of the chosen one (the ends crossing: the wand pointing at the camera;
   the margin is measured in units of the larger of the expected and the actual prediction
   error), or the last positions alone (no velocity) would label the ends the other way or
   not clearly (a wand turning or reversing fast), a gap longer than ``max_gap_frames``, a
   jump — the track ends, and a new one starts only in a
   frame with exactly two candidates (which pair is the wand is then not a choice). Each
   segment's A/C labelling is arbitrary: :mod:`wandcal.detectors.end_labels` makes them agree
   across cameras (or by blob size, ``ends_by_size``). Segments shorter than
   ``min_track_frames`` are skipped ("short track").

The 3-marker signature (:func:`three_marker_share`) tells a 2-marker ``--wand L`` given for a
3-marker wand's frames: there, most frames hold three collinear blobs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wandcal.calib.checks import check_instance
from wandcal.detectors.wand import FrameTrack, WandConfig, _candidates, _check_inputs, _static_masks

__all__ = ["SIZE_AGREEMENT", "SIZE_RATIO", "TWO_MARKER_SKIP_REASONS", "EndsTrack", "identify_two_marker",
           "predict_track", "size_contradictions", "size_flips", "three_marker_share", "two_marker_share"]

TWO_MARKER_SKIP_REASONS = ("no blobs", "one blob", "ambiguous", "jump", "no track", "short track", "unlabelled",
                           "contradicted")
"""Every reason a frame can be skipped for, in :attr:`EndsTrack.reasons` ("no track": more than
two candidates and no live track to choose between them; "unlabelled": its segment's labelling
could not be decided, :meth:`EndsTrack.flipped`; "contradicted": its own epipolar votes
contradict its segment's labelling, :meth:`EndsTrack.without`)."""

_MAX_PAIR_BLOBS = 12  # candidates per frame scored against a prediction (nearest to it first)
_FIRST_STEP_JUMP = 2.0  # a track's first step (no velocity yet) may move this many max_jump_px per frame
_MAX_LENGTH_CHANGE = 1.5  # the image length may grow or shrink by at most this factor from one wand frame to the next


@dataclass(frozen=True, eq=False)
class EndsTrack(FrameTrack):
    """The 2-marker wand tracked in one camera's frames (:func:`identify_two_marker`).

    Attributes
    ----------
    frames : (n,) int64
        Frame numbers, as given.
    uv : (n, 3, 2) float64
        End A in slot 0, end C in slot 2 (px; B, slot 1, NaN); NaN where no wand.
    indices : (n, 3) int64
        Rows of A, -1, C in the frame's blob array; -1 where no wand.
    confidence : (n,) float64
        In [0, 1]; 0 where no wand.
    segment : (n,) int64
        The segment of each wand frame (0, 1, ... in frame order), -1 where no wand. Within a
        segment A and C are the same ends; across segments the labelling is arbitrary.
    reasons : tuple of str
        ``""`` where a wand was found, else one of :data:`TWO_MARKER_SKIP_REASONS`.
    static : (m, 3) float64
        The static blobs set aside.
    area : (n, 2) float64
        The blob areas (px^2) of A and C (the blobs' column 2), NaN where unknown.
    three_marker_share : float
        :func:`three_marker_share` of these frames.
    """

    frames: np.ndarray
    uv: np.ndarray
    indices: np.ndarray
    confidence: np.ndarray
    segment: np.ndarray
    reasons: tuple
    static: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    area: np.ndarray | None = None
    three_marker_share: float = 0.0
    b_fraction: float = math.nan
    b_fraction_seen: float = math.nan

    @property
    def n_segments(self) -> int:
        return int(self.segment.max()) + 1 if self.segment.size and self.segment.max() >= 0 else 0

    def flipped(self, flip) -> "EndsTrack":
        """This track with the segments where ``flip`` (one bool per segment) is True relabelled
        (A <-> C), and those where ``flip`` is None dropped (their frames' reason ``"unlabelled"``)."""
        flip = list(flip)
        if len(flip) != self.n_segments:
            raise ValueError(f"flip must hold one entry per segment ({self.n_segments}), got {len(flip)}")
        uv, idx, conf, seg = self.uv.copy(), self.indices.copy(), self.confidence.copy(), self.segment.copy()
        area = self.areas.copy()
        reasons = list(self.reasons)
        for s, f in enumerate(flip):
            at = np.flatnonzero(self.segment == s)
            if f is None:
                uv[at], idx[at], conf[at], seg[at] = np.nan, -1, 0.0, -1
                for t in at.tolist():
                    reasons[t] = "unlabelled"
            elif f:
                uv[at], idx[at], area[at] = uv[at][:, ::-1], idx[at][:, ::-1], area[at][:, ::-1]
        return EndsTrack(self.frames, uv, idx, conf, seg, tuple(reasons), self.static, area, self.three_marker_share)

    def without(self, views) -> "EndsTrack":
        """This track without the wand at the frames ``views`` ((n,) bool), their reason ``"contradicted"``."""
        views = np.asarray(views, bool)
        uv, idx, conf, seg = self.uv.copy(), self.indices.copy(), self.confidence.copy(), self.segment.copy()
        uv[views], idx[views], conf[views], seg[views] = np.nan, -1, 0.0, -1
        reasons = tuple("contradicted" if v else r for r, v in zip(self.reasons, views.tolist()))
        return EndsTrack(self.frames, uv, idx, conf, seg, reasons, self.static, self.areas, self.three_marker_share)

    @property
    def areas(self) -> np.ndarray:
        """(n, 2) areas of A and C (NaN where unknown)."""
        return np.full((self.frames.size, 2), np.nan) if self.area is None else self.area


def _confidence(margin):
    return 1.0 - np.exp(-np.maximum(margin, 0.0) / 2.0)


def start_tracking(frames, blobs, config: WandConfig | None) -> tuple:
    """The common start of a per-camera tracker (the 2-marker wand's ends, a single LED):
    ``(config, frames, blob arrays, uv (n, 3, 2) NaN, blob indices (n, 3) -1, confidences 0,
    segments -1, reasons "", static (the static blobs' mask), rows (each frame's candidate blobs))``,
    the inputs checked (:func:`wandcal.detectors.wand._check_inputs`); ``static`` and ``rows``
    None for no frame."""
    config = WandConfig() if config is None else config
    check_instance(config, WandConfig, "config")
    fr, arrays = _check_inputs(frames, blobs)
    n = fr.size
    static = rows = None
    if n:
        statics, static = _static_masks(arrays, config)
        rows = [_candidates(b, st, config.max_candidates) for b, st in zip(arrays, statics)]
    return (config, fr, arrays, np.full((n, 3, 2), np.nan), np.full((n, 3), -1, dtype=np.int64), np.zeros(n),
            np.full(n, -1, dtype=np.int64), [""] * n, static, rows)


def predict_track(pos, vel, gap: float, config: WandConfig) -> tuple:
    """A track's constant-velocity prediction ``gap`` frames after its last frame (module
    docstring, step 2): ``(predicted, sigma_px, max_step_px)``.

    ``pos`` (k, 2) the tracked points' last positions (px), ``vel`` (k, 2) their velocities (px
    per frame) or None on a track's first step; ``sigma_px`` the expected prediction error
    (``position_noise_px + accel_px * gap ** 1.5``; without a velocity ``max_jump_px * gap / 3``),
    ``max_step_px`` the farthest a point may lie from its prediction (``max_jump_px * gap``,
    :data:`_FIRST_STEP_JUMP` times that without a velocity). Shared by the 2-marker wand's ends and
    the single LED (:mod:`wandcal.detectors.led`).
    """
    if vel is None:
        return pos + 0.0, config.max_jump_px * gap / 3.0, config.max_jump_px * gap * _FIRST_STEP_JUMP
    return pos + vel * gap, config.position_noise_px + config.accel_px * gap ** 1.5, config.max_jump_px * gap * 1.0


def identify_two_marker(frames, blobs, config: WandConfig | None = None) -> EndsTrack:
    """Find and track a 2-marker wand's ends in each frame of one camera (module docstring).

    Parameters
    ----------
    frames : (n,) array_like of int
        Frame numbers, strictly increasing; gaps are frames that are missing.
    blobs : sequence of n (n_i, >= 2) array_like
        Each frame's blobs (px), (u, v) first; ``area`` (column 2) and ``peak`` (3) choose the
        candidates when a frame has more than ``config.max_candidates``.
    config : WandConfig, optional
        Static blobs, ``max_jump_px``, ``accel_px``, ``position_noise_px``, ``min_length_px``,
        ``max_gap_frames``, ``min_track_frames``, ``min_confidence``, ``max_candidates``.

    Returns
    -------
    EndsTrack

    Raises
    ------
    ValueError
        As :func:`wandcal.detectors.wand.identify_wands` (bad frames, blobs or config).
    """
    config, fr, arrays, uv, idx, conf, seg, reasons, static, rows = start_tracking(frames, blobs, config)
    n = fr.size
    if n == 0:
        return EndsTrack(fr, uv, idx, conf, seg, ())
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
        if r.size == 1:
            reasons[t] = "one blob"
            continue
        choice = None
        if alive:
            gap = float(fr[t] - fr[last_t])
            pred, sig, step = predict_track(pos, vel, gap, config)
            near = np.argsort(np.minimum(np.sum((pts - pred[0]) ** 2, 1), np.sum((pts - pred[1]) ** 2, 1)),
                              kind="stable")[:_MAX_PAIR_BLOBS]
            i, j = np.meshgrid(near, near, indexing="ij")
            off = i != j
            i, j = i[off], j[off]
            cost = (np.sum((pts[i] - pred[0]) ** 2, 1) + np.sum((pts[j] - pred[1]) ** 2, 1)) / sig ** 2
            k = int(np.argmin(cost))
            a, c = int(i[k]), int(j[k])
            length, before = np.linalg.norm(pts[a] - pts[c]), np.linalg.norm(pos[0] - pos[1])
            if max(np.linalg.norm(pts[a] - pred[0]), np.linalg.norm(pts[c] - pred[1])) > step or \
                    not before / _MAX_LENGTH_CHANGE <= length <= before * _MAX_LENGTH_CHANGE:
                reasons[t] = "jump"
                alive = False
            else:
                other = ~(((i == a) & (j == c)) | ((i == c) & (j == a)))
                c_pair = float(_confidence(cost[other].min() - cost[k])) if other.any() else 1.0
                swapped = np.flatnonzero((i == c) & (j == a))[0]
                # the labelling's margin in units of the larger of the expected and the actual
                # prediction error (a wand turning faster than accel_px allows is not trusted more)
                inflate = max(1.0, cost[k] / 2.0)
                c_swap = float(_confidence((cost[swapped] - cost[k]) / inflate))
                if vel is not None:  # the last positions alone must label the ends the same way
                    keep = np.sum((pts[a] - pos[0]) ** 2) + np.sum((pts[c] - pos[1]) ** 2)
                    swap = np.sum((pts[c] - pos[0]) ** 2) + np.sum((pts[a] - pos[1]) ** 2)
                    c_swap = min(c_swap, float(_confidence((swap - keep) / max(keep / 2.0, sig ** 2))))
                if c_pair < config.min_confidence:
                    reasons[t] = "ambiguous"
                    continue
                if c_swap < config.min_confidence:  # the ends cannot be told apart by continuity
                    alive = False
                else:
                    choice = (a, c, c_pair * c_swap)
        if choice is None:
            if r.size != 2:
                reasons[t] = reasons[t] or "no track"
                continue
            if np.linalg.norm(pts[1] - pts[0]) < config.min_length_px:
                reasons[t] = "one blob"
                continue
            choice = (0, 1, 1.0)
            n_seg += 1
            vel = None
        else:
            gap = float(fr[t] - fr[last_t])
            vel = (pts[[choice[0], choice[1]]] - pos) / gap
        a, c, cf = choice
        pos = pts[[a, c]].copy()
        alive, last_t = True, t
        uv[t, 0], uv[t, 2] = pts[a], pts[c]
        idx[t, 0], idx[t, 2] = r[a], r[c]
        conf[t], seg[t], reasons[t] = cf, n_seg - 1, ""
    seg = _drop_short(seg, reasons, config.min_track_frames)
    gone = seg < 0
    uv[gone], idx[gone], conf[gone] = np.nan, -1, 0.0
    area = np.full((n, 2), np.nan)
    for t in np.flatnonzero(~gone).tolist():
        if arrays[t].shape[1] > 2:
            area[t] = arrays[t][idx[t, [0, 2]], 2]
    share = _three_share([arrays[t][r, :2] for t, r in enumerate(rows)], config)
    return EndsTrack(fr, uv, idx, conf, seg, tuple(reasons), static, area, share)


SIZE_RATIO = 1.3
"""A frame tells the ends apart by size when one blob's area is this many times the other's
(balls of 3 and 4 mm: 1.78 in area; the real 2-ball recording's radii 36 and 47-50 px: 1.7-1.9).
Perspective alone makes the nearer of two equal balls larger by the square of the ends' depth
ratio: 1.3 for a 200 mm wand at 1.5 m pointing at the camera (ci-small-2m), so a smaller ratio
would label equal ends by depth."""
SIZE_AGREEMENT = 0.9
"""Share of a segment's telling frames that must agree for its flip to be decided by size."""


def size_flips(track: EndsTrack, small_first: bool = True) -> tuple:
    """Each segment's flip so that A is the smaller blob (``small_first``) or the larger.

    Frames whose areas differ by less than :data:`SIZE_RATIO` tell nothing and keep their
    segment's labels (continuity); a segment's flip is its telling frames' majority when at
    least :data:`SIZE_AGREEMENT` of them (and 2 or more) agree, else None (left out).

    Returns ``(flips, why)``: one entry per segment (False, True or None), and ``{segment: reason}``
    for those left out.
    """
    ratio = np.log(track.areas[:, 0]) - np.log(track.areas[:, 1])  # log(A / C)
    flips, why = [], {}
    for s in range(track.n_segments):
        r = ratio[track.segment == s]
        r = r[np.isfinite(r)]
        a_small = int(np.sum(r < -math.log(SIZE_RATIO)))
        a_large = int(np.sum(r > math.log(SIZE_RATIO)))
        tell = a_small + a_large
        if tell < 2 or max(a_small, a_large) < SIZE_AGREEMENT * tell:
            flips.append(None)
            why[s] = (f"its blob sizes do not tell the ends apart ({a_small} frames say A is the smaller, "
                      f"{a_large} the larger, {r.size - tell} neither)")
            continue
        flips.append(bool((a_large > a_small) == small_first))
    return flips, why


def size_contradictions(track: EndsTrack, small_first: bool = True) -> np.ndarray:
    """(n,) bool: wand frames of ``track`` (already labelled, :func:`size_flips` applied) whose
    blobs clearly say the other way: A larger (``small_first``) or smaller by :data:`SIZE_RATIO`."""
    with np.errstate(invalid="ignore"):
        ratio = np.log(track.areas[:, 0]) - np.log(track.areas[:, 1])
        wrong = ratio > math.log(SIZE_RATIO) if small_first else ratio < -math.log(SIZE_RATIO)
    return track.found & wrong


def _drop_short(seg: np.ndarray, reasons: list, min_frames: int) -> np.ndarray:
    """Segments of fewer than ``min_frames`` frames dropped ("short track"), the others renumbered 0, 1, ..."""
    out = np.full(seg.size, -1, dtype=np.int64)
    ids, counts = np.unique(seg[seg >= 0], return_counts=True)
    keep = ids[counts >= min_frames]
    for t in np.flatnonzero((seg >= 0) & ~np.isin(seg, keep)).tolist():
        reasons[t] = "short track"
    on = np.isin(seg, keep)
    out[on] = np.searchsorted(keep, seg[on])
    return out


def _candidate_points(blobs, config: WandConfig) -> list:
    _, arrays = _check_inputs(np.arange(len(blobs)), blobs)
    statics, _ = _static_masks(arrays, config)
    return [b[_candidates(b, st, config.max_candidates), :2] for b, st in zip(arrays, statics)]


def three_marker_share(blobs, config: WandConfig | None = None) -> float:
    """Share of the frames (with any candidate blob) whose candidates are exactly three collinear
    blobs (the middle within ``collinearity_px + collinearity_rel * length`` of the line through
    the other two): near 1 for a 3-marker wand's frames, near 0 for a 2-marker wand's."""
    config = WandConfig() if config is None else config
    return _three_share(_candidate_points(blobs, config), config)


def _three_share(pts: list, config: WandConfig) -> float:
    seen = [p for p in pts if len(p)]
    if not seen:
        return 0.0
    hits = 0
    for p in seen:
        if len(p) != 3:
            continue
        d = np.linalg.norm(p[:, None] - p[None], axis=2)
        i, j = np.unravel_index(np.argmax(d), d.shape)
        k = 3 - i - j
        e = p[j] - p[i]
        length = float(np.hypot(*e))
        if length < config.min_length_px:
            continue
        w = p[k] - p[i]
        hits += abs(w[0] * e[1] - w[1] * e[0]) / length <= config.collinearity_px + config.collinearity_rel * length
    return hits / len(seen)


def two_marker_share(blobs, config: WandConfig | None = None) -> float:
    """Share of the frames (with any candidate blob) whose candidates are exactly two blobs: near
    1 for a 2-marker wand's frames, small for a 3-marker wand's."""
    config = WandConfig() if config is None else config
    pts = [p for p in _candidate_points(blobs, config) if len(p)]
    return sum(len(p) == 2 for p in pts) / len(pts) if pts else 0.0
