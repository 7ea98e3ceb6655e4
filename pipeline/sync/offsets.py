"""Start offsets of unsynchronised cameras, found from the wand itself.

A camera that started ``d`` frames after the reference shows, at its frame ``s``, the wand of the
reference's frame ``s + d``. For each candidate whole-frame offset ``d`` the markers A, B, C of two
cameras are paired frame by frame; only at the true offset are the pairs images of the same 3-D
points, so only there does one epipolar geometry fit (almost) all of them. The score of an offset is the number of
marker pairs within ``threshold_px`` (Sampson distance) of the geometry fitted robustly to them
(:func:`wandcal.sync.epipolar.epipolar_inlier_counts`). The estimate is the best score; its confidence is
``1 - rival / best``, the rival being the best score outside the peak around the best (a slowly
moving wand makes the neighbours of the true offset nearly as good: at 40 Hz on the real session
offsets +-1 score 90 % of the best, +-2 70 %; they are no rival).

Cost: every candidate is scored at once (batched normal equations from the points' products,
:func:`wandcal.calib.fundamental.fit_epipolar_products`) on every k-th frame, at most
``quick_frames`` first and, unless their peak stands clear of every rival (``quick_confidence``),
at most ``coarse_frames``; a short list (the peak's top five, the best rivals) is rescored on at
most ``fine_frames`` frames with the distortion-aware model. The work per camera pair grows with
those three counts and the search range rather than with the session's length. It runs on the
cores available (``OffsetConfig.threads``): the pairs of a round of :func:`estimate_offsets` at
once, and a pair alone (a 2-camera rig) with its candidates' chunks at once; the results do not
depend on the number of threads (:mod:`wandcal.sync.threads`).

Cameras are linked to a reference (the camera with the most whole-wand frames: A, B, C, or a 2-marker
wand's A and C); a camera whose
pair with the reference is not reliable (too few shared frames, an ambiguous or weak fit) is linked
through a camera placed before it instead; one that stays unreliable keeps offset 0 and is reported
so (:class:`CameraOffset`).

The scoring's references are :mod:`wandcal.sync.epipolar`'s.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_array, check_frame_numbers, check_int, check_number, check_positive
from wandcal.calib.observations import complete_views, markers_shown
from wandcal.sync.epipolar import (epipolar_inlier_counts, fit_end_labels, lifted_inlier_counts, lifted_products,
                                   point_normalizer)
from wandcal.sync.threads import available_cores, thread_map
from wandcal.sync.triangles import confirm_by_triangles

__all__ = ["OffsetConfig", "PairOffset", "CameraOffset", "estimate_pair_offset", "estimate_offsets"]

log = logging.getLogger(__name__)

PEAK_HALF_WIDTH = 2
"""Offsets either side of the coarse best that are rescored: the true offset is among them."""
NONZERO_MIN_INLIER_FRACTION = 0.75
"""Share of the paired markers a non-zero offset must explain to be applied. True offsets measure
0.78-1.0; on studio12's strongly distorted lenses (exact, synchronised ground truth) the pair
cam7-cam5 scores offset +1 at 0.65 and 0 at 0.49: without this rule +1 would be applied."""
ZERO_MARGIN = 1.2
"""A non-zero offset must score this many times offset 0's score to be applied (when 0 is in the
search range): equal frame numbers are the default (DESIGN.md)."""
TIE_TOLERANCE = 0.01
"""Offsets of the peak scoring within this fraction of the best count as tied, and the one
nearest 0 is taken: equal frame numbers stay simultaneous (DESIGN.md) unless the wand clearly
says otherwise. Hardware-synchronised cameras with a slow wand (a tenth of a 30 Hz wave's motion
per frame) score offset -1 highest without this rule; a true offset of one frame scores its
neighbours 5-10 % lower on the real recording, well outside the tolerance."""


@dataclass(frozen=True)
class OffsetConfig:
    """How camera start offsets are searched and when an estimate is trusted.

    Attributes
    ----------
    max_offset_frames : int
        Candidate offsets between two cameras are the integers in ``[-max_offset_frames,
        max_offset_frames]`` (frames, >= 0; 0 disables the search). Default 100: a render's
        ``sync.max_offset_frames = 50`` puts two cameras up to 100 frames apart.
    threshold_px : float
        Sampson distance (px, > 0) under which a marker pair is consistent with the fitted
        epipolar geometry. Default 2.0: several times the detection noise (0.1-0.3 px), under a
        frame's motion of a waved wand.
    min_confidence : float
        ``1 - rival / best`` under which an estimate is ambiguous and not applied (in [0, 1)).
        Default 0.5: true offsets measure 0.70-0.91 (ground truth of ci-small, stress and
        studio12 with offsets up to +-50 frames and 1 ms jitter; rendered ci-small frames; the
        real session, 0.87), 0.59-0.91 between paper6's cameras, which share a few dozen frames;
        pairs of unrelated sessions 0-0.45, a wand held still 0.18, 26 frames of a 2-D toy
        motion that no epipolar geometry explains 0.31.
    min_inlier_fraction : float
        Share of the paired markers at the best offset that must be consistent (in (0, 1]).
        Default 0.5: true offsets measure 0.78-1.0 (0.95 with 2 % of frames A/C swapped),
        unrelated sessions 0.13-0.27.
    min_inlier_frames : int
        Least number of whole-wand frames' worth of consistent pairs (``score / 3``, a 2-marker
        wand's ``score / 2``) for an estimate to be applied. Default 30 (90 pairs for the lifted model's 16 entries).
    coarse_frames : int
        Frames of the second camera used to score every candidate where the quick scan's are not
        kept (>= 1). Default 200 (measured on the pairs named under ``fine_frames``: with 100 the
        rivals found differ, and 9 verdicts of short LED and slow-wand pairs change, 4 of them
        reliable ones).
    fine_frames : int
        Frames used to rescore the short list (>= 1), every k-th frame of a longer session.
        Default 600. Measured on the 414 camera pairs scored in the sync, LED, two-marker and
        real-data tests (MoCapRasp, the LED and two-ball recordings among them) and on bench
        scale's rings (2 x 400 to 48 x 20,000) and the sample session: every offset and verdict
        is the same with 1500, 1000, 600, 400 and 300 frames; with 200 the first change (6 pairs
        of 229-300 frames, none of them reliable before, move their best offset); on the 94 pairs
        of 400 frames or more the first verdict changes at 150 frames and the first offset at 100
        (31 -> 30). 600 keeps a factor of 3 over the first change; confidences of reliable pairs
        then move by at most -0.03 from 1500's.
    quick_frames : int
        Frames of the second camera that score every candidate first (>= 0; 0, or where they
        would be as many as the coarse scan's: straight to those). Their scores stand for the
        coarse scan's where their peak is clear (``quick_confidence``). Default 50: a quarter of
        the coarse scan's frames, about half its time (each candidate's three 9 x 9 eigen-solves
        do not shrink with the frames).
    quick_confidence : float
        ``1 - rival / best`` of the quick scores (the best outside the peak, :func:`_peak`, over
        the best) from which they are kept (in (0, 1]). Default 0.8, measured on 428 recorded
        pair searches (the sync, LED, two-marker, MultiCamSelfCal, import and real-data tests,
        bench scale's rings 2 x 400 to 24 x 5000, the demo): of the 413 with more than 50 frames
        the 106 kept all end with the same offset and verdict as the coarse scan gives (their
        final confidences within 0.072 of it, all of them 0.80 or more; a single LED's three
        among them stay above :data:`wandcal.sync.triangles.LED_SOLO_CONFIDENCE`), the rings'
        pairs among them (0.86-0.91); the first verdict changes where 0.6-0.7 is kept. Real
        recordings' pairs score 0.75-0.87 and are scanned on ``coarse_frames`` after the quick
        scan (about half as much again) where they miss 0.8.
    n_rivals : int
        Best candidates outside the peak that are rescored (>= 1). Default 4.
    threads : int
        Threads the search runs on (>= 0): the camera pairs of a round at once, and the
        candidates' chunks of a pair scored alone (:func:`estimate_offsets`). Default 0: the
        cores this process may use (:func:`wandcal.sync.threads.available_cores`); 1: in the
        caller's thread. Every result is the same for any number.
    """

    max_offset_frames: int = 100
    threshold_px: float = 2.0
    min_confidence: float = 0.5
    min_inlier_fraction: float = 0.5
    min_inlier_frames: int = 30
    coarse_frames: int = 200
    fine_frames: int = 600
    quick_frames: int = 50
    quick_confidence: float = 0.8
    n_rivals: int = 4
    threads: int = 0

    def __post_init__(self):
        for name, low in (("max_offset_frames", 0), ("min_inlier_frames", 0), ("coarse_frames", 1),
                          ("fine_frames", 1), ("quick_frames", 0), ("n_rivals", 1), ("threads", 0)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, ge=low))
        object.__setattr__(self, "threshold_px", check_positive(self.threshold_px, "threshold_px"))
        object.__setattr__(self, "quick_confidence",
                           check_number(self.quick_confidence, "quick_confidence", gt=0, le=1))
        object.__setattr__(self, "min_confidence", check_number(self.min_confidence, "min_confidence", ge=0, lt=1))
        object.__setattr__(self, "min_inlier_fraction",
                           check_number(self.min_inlier_fraction, "min_inlier_fraction", gt=0, le=1))


@dataclass(frozen=True)
class PairOffset:
    """The offset of camera ``cam_j`` relative to camera ``cam_i``.

    Attributes
    ----------
    cam_i, cam_j : str
    offset_frames : int
        ``cam_j``'s slot ``s`` (frame number, or time in frame periods) is simultaneous with
        ``cam_i``'s slot ``s + offset_frames``.
    score, n_matched : int
        Consistent and paired markers at that offset.
    rival_offset_frames : int or None
        The best-scoring offset outside the peak (None if every candidate is in the peak).
    rival_score : int
    confidence : float
        ``1 - rival_score / score`` (0 when ``score`` is 0).
    reliable : bool
        Good enough to apply; otherwise ``reason`` says why not.
    reason : str
    """

    cam_i: str
    cam_j: str
    offset_frames: int
    score: int
    n_matched: int
    rival_offset_frames: int | None
    rival_score: int
    confidence: float
    reliable: bool
    reason: str


@dataclass(frozen=True)
class CameraOffset:
    """One camera's start offset relative to the reference camera, as estimated and as applied.

    Attributes
    ----------
    camera : str
    offset_frames : int
        Applied: the camera's slot ``s`` becomes the reference's slot ``s + offset_frames``
        (0 when not applied).
    estimate_frames : int or None
        The best offset found, relative to the reference (0 for the reference; None where no
        pair could be scored).
    confidence : float or None
        Of the weakest link on the way to the reference (None for the reference and where no
        pair could be scored).
    score, n_matched : int or None
        Consistent and paired markers of the link that placed the camera (None for the
        reference).
    applied : bool
        False: ambiguous or too weak; the camera keeps offset 0 and ``status`` says why.
    via : str or None
        The camera of that link (the reference, or a camera placed through it).
    status : str
        ``"reference"``, ``"estimated"``, ``"given"``, or why the estimate was not applied.
    """

    camera: str
    offset_frames: int
    estimate_frames: int | None
    confidence: float | None
    score: int | None
    n_matched: int | None
    applied: bool
    via: str | None
    status: str

    def to_dict(self) -> dict:
        """JSON-ready, without the name (the key of the report's ``cameras``)."""
        d = dataclasses.asdict(self)
        del d["camera"]
        return d


SLOT_TABLE_SPAN = 16
"""Camera i's slots span at most this many times their number (plus 64) for :func:`_slot_index` to
look candidates up in a table of the span (one gather) instead of a binary search each."""


def _slot_index(slots_i, slots_j, offsets) -> tuple:
    """``(idx, hit)`` (K, n): the index into camera i's slots of slot ``offsets`` after each of camera
    j's slots, where ``hit``; clipped to a valid index (of a non-empty ``slots_i``) elsewhere:
    ``searchsorted``'s, looked up (for slots spanning at most :data:`SLOT_TABLE_SPAN` times their
    number) in a table of every slot of the span."""
    K, n = offsets.size, slots_j.size
    if not slots_i.size:
        return np.zeros((K, n), np.int64), np.zeros((K, n), bool)
    target = slots_j[None, :] + offsets[:, None]
    span = int(slots_i[-1] - slots_i[0]) + 1
    if span <= SLOT_TABLE_SPAN * slots_i.size + 64:
        table = np.searchsorted(slots_i, np.arange(slots_i[0], slots_i[-1] + 1))  # the last entry: size - 1
        idx = table[np.clip(target - slots_i[0], 0, span - 1)]
    else:
        idx = np.minimum(np.searchsorted(slots_i, target), slots_i.size - 1)
    return idx, slots_i[idx] == target


def _paired_frames(slots_i, uv_i, slots_j, offsets) -> tuple:
    """Camera i's markers ``offsets`` frames after each of camera j's frames: (K, n, 3, 2), NaN-free
    only where ``hit`` (K, n)."""
    K, n = offsets.size, slots_j.size
    idx, hit = _slot_index(slots_i, slots_j, offsets)
    a = uv_i[idx] if slots_i.size else np.full((K, n, 3, 2), np.nan)
    return a, hit


def _paired(slots_i, uv_i, slots_j, uv_j, offsets) -> tuple:
    """Marker pairs of camera j's frames with camera i's frames ``offsets`` later: (K, 3n, 2) x 2, (K, 3n).
    ``uv_j`` (n, 3, 2), or (K, n, 3, 2): one labelling per candidate
    (:func:`wandcal.sync.epipolar.end_distances`)."""
    K, n = offsets.size, slots_j.size
    a, hit = _paired_frames(slots_i, uv_i, slots_j, offsets)
    b = np.broadcast_to(uv_j, (K, n, 3, 2))
    valid = hit[..., None] & np.all(np.isfinite(a), axis=-1) & np.all(np.isfinite(b), axis=-1)
    return a.reshape(K, 3 * n, 2), b.reshape(K, 3 * n, 2), valid.reshape(K, 3 * n)


def _relabelled(slots_i, uv_i, slots_j, uv_j, offsets, threshold_px, T_i, T_j, threads=1) -> np.ndarray:
    """(K, n, 3, 2): camera j's 2-marker frames labelled, per candidate offset and frame, as its
    ends fit camera i's better (:func:`wandcal.sync.epipolar.end_distances` from the midpoints, then refitted
    until the labelling settles, :func:`wandcal.sync.epipolar.fit_end_labels`, on ``threads``)."""
    a, _ = _paired_frames(slots_i, uv_i, slots_j, offsets)
    b = np.broadcast_to(uv_j, a.shape)
    same, swapped = fit_end_labels(a, b, threshold_px, T_i, T_j, threads=threads)
    return np.where((swapped < same)[..., None, None], b[..., ::-1, :], b)


def _subsample(track, n_max: int) -> "_Track":
    """Every k-th frame of a :class:`_Track`, so that at most ``n_max`` remain (deterministic)."""
    step = max(1, int(np.ceil(track.slots.size / n_max)))
    return _Track(track.slots[::step], track.uv[::step], track.T, track.products[:, ::step], track.finite[::step])


def _scores(cam_i, cam_j, offsets, threshold_px, lifted, label_free=False, threads=1) -> tuple:
    """``(scores, n_matched)`` of each candidate offset of two :class:`_Track`:
    :func:`wandcal.sync.epipolar.epipolar_inlier_counts` of its marker pairs (:func:`_paired`)
    and how many there are. Each camera's points, normalised, lifted and multiplied out once
    (:func:`wandcal.sync.epipolar.lifted_products`), are gathered per candidate (the same numbers,
    fitted alike), unless camera j's labelling differs per candidate (``label_free``).
    ``threads``: of the fits' chunks."""
    slots_i, uv_i, T_i = cam_i.slots, cam_i.uv, cam_i.T
    slots_j, uv_j, T_j = cam_j.slots, cam_j.uv, cam_j.T
    if slots_i.size == 0 or slots_j.size == 0:  # a camera without wand frames: nothing pairs
        return np.zeros(offsets.size, np.int64), np.zeros(offsets.size, np.int64)
    if label_free:
        uv_j = _relabelled(slots_i, uv_i, slots_j, uv_j, offsets, threshold_px, T_i, T_j, threads)
        a, b, valid = _paired(slots_i, uv_i, slots_j, uv_j, offsets)
        return epipolar_inlier_counts(a, b, valid, threshold_px, lifted, T_i, T_j, threads), valid.sum(axis=1)
    K, n = offsets.size, 3 * slots_j.size
    idx, hit = _slot_index(slots_i, slots_j, offsets)
    valid = (hit[..., None] & np.take(cam_i.finite, idx, axis=0)).reshape(K, n) & cam_j.finite.reshape(1, n)
    t = 10 if lifted else 6  # the products the fits use
    qa = np.take(cam_i.products[:t], idx, axis=1).reshape(t, K, n)  # camera i's frames, planes first
    qb = cam_j.products[:t].reshape(t, 1, n)
    return (lifted_inlier_counts(qa, qb, valid, threshold_px, lifted, T_i[0, 0], T_j[0, 0], threads),
            valid.sum(axis=1))


def _peak(score: np.ndarray) -> tuple:
    """``(k, lo, hi, outside)`` of candidate scores: the best ``k`` (the first of equals), the
    first and last index of the peak around it and the indices outside it, in order.

    The peak reaches as far as the score stays above a quarter of the way from the background
    (the median score) to the top, and beyond that as long as it keeps falling; a rival is a
    candidate outside it.
    """
    k = int(np.argmax(score))
    level = np.median(score) + 0.25 * (score[k] - np.median(score))
    lo = k
    while lo > 0 and (score[lo - 1] > level or score[lo - 1] <= score[lo]):
        lo -= 1
    hi = k
    while hi < score.size - 1 and (score[hi + 1] > level or score[hi + 1] <= score[hi]):
        hi += 1
    return k, lo, hi, np.r_[0:lo, hi + 1:score.size]


def _confidence(best, rival) -> float:
    """``1 - rival / best`` (at least 0; 0 where ``best`` is 0): how clearly a best score stands
    above its rival's."""
    return max(0.0, 1.0 - float(rival) / float(best)) if best > 0 else 0.0


@dataclass(frozen=True, eq=False)
class _Track:
    """One camera's frames as the offset search uses them, prepared once per camera (its pairs
    share them): ``slots`` (n,) int64 strictly increasing, ``uv`` (n, 3, 2) px (NaN allowed),
    ``T`` its :func:`wandcal.sync.epipolar.point_normalizer`, ``products`` (10, n, 3) its
    :func:`wandcal.sync.epipolar.lifted_products` planes first (a frame's three markers contiguous
    in each plane: a candidate's gather takes whole frames), ``finite`` (n, 3) which markers are
    seen, prepared once per camera instead of in each of its pairs (the same results)."""

    slots: np.ndarray
    uv: np.ndarray
    T: np.ndarray
    products: np.ndarray
    finite: np.ndarray


def _check_track(slots, uv, name) -> _Track:
    """One camera's :class:`_Track`: strictly increasing int64 slots, (n, 3, 2) float64 markers
    (NaN allowed), or a ValueError naming the camera."""
    slots = check_frame_numbers(slots, f"camera {name}: slots")
    uv = check_array(uv, (slots.size, 3, 2), f"camera {name}: uv", finite=False)
    T = point_normalizer(uv)
    return _Track(slots, uv, T, lifted_products(uv, T), np.all(np.isfinite(uv), axis=-1))


def estimate_pair_offset(slots_i, uv_i, slots_j, uv_j, config: OffsetConfig = OffsetConfig(),
                         names: tuple = ("i", "j"), label_free: bool = False) -> PairOffset:
    """The whole-frame offset of camera j relative to camera i that best fits one epipolar geometry.

    Parameters
    ----------
    slots_i, slots_j : (n_i,), (n_j,) int
        Each camera's frame numbers (or times in frame periods), strictly increasing.
    uv_i, uv_j : (n_i, 3, 2), (n_j, 3, 2) float
        Markers A, B, C (px) at those frames, NaN where missing.
    config : OffsetConfig
    names : (str, str)
        The cameras' names, for the result and its messages.
    label_free : bool
        A 2-marker wand whose ends are not yet labelled alike in both cameras: each candidate
        offset scores every frame of camera j under the labelling of its ends that fits camera
        i's better (:func:`wandcal.sync.epipolar.end_distances`). Default False.

    Returns
    -------
    PairOffset
        ``j``'s slot ``s`` is simultaneous with ``i``'s slot ``s + offset_frames``; ``reliable``
        is False (with the reason) when fewer than ``m min_inlier_frames`` pairs (m markers a
        frame: 3, or 2 for a 2-marker wand) or under
        ``min_inlier_fraction`` of them are consistent, when the best offset is at the end of
        the search range, or when the confidence is under ``min_confidence``.

    Raises
    ------
    ValueError
        Slots not strictly increasing integers, or ``uv`` of the wrong shape.
    """
    return _pair_offset(_check_track(slots_i, uv_i, names[0]), _check_track(slots_j, uv_j, names[1]), config,
                        names, label_free, _threads(config))[0]


def _threads(config: OffsetConfig) -> int:
    """The threads ``config`` asks for (its ``threads``; 0: the cores available)."""
    return config.threads or available_cores()


def _pair_offsets(jobs: list, config: OffsetConfig, label_free: bool, threads: int) -> list:
    """``[_pair_offset(cam_i, cam_j, config, names, label_free) for cam_i, cam_j, names in jobs]``
    on ``threads`` threads, never more at once: the pairs at once on ``min(threads, len(jobs))``,
    each fitting its candidates' chunks on ``threads // len(jobs)`` (a 2-camera rig's one pair:
    on all of them). The same results as one thread, in the order of ``jobs``. Whole pairs share
    out better than chunks: a last pair left over (5 pairs on 2 threads) gained nothing from its
    chunks on both threads after the other pairs."""
    chunk_threads = max(1, threads // max(len(jobs), 1))
    return thread_map(lambda job: _pair_offset(job[0], job[1], config, job[2], label_free, chunk_threads), jobs,
                      threads)


def _pair_offset(cam_i: _Track, cam_j: _Track, config: OffsetConfig, names: tuple, label_free: bool,
                 threads: int = 1) -> tuple:
    """``(PairOffset, confirmable)`` of :func:`estimate_pair_offset` (of two :class:`_Track`):
    ``confirmable`` True for a single LED's pair that is not reliable only for its confidence, or
    only for the share of its pairs needed to move a camera off equal frame numbers (a fraction of
    a frame between the cameras: neither whole offset fits all): a consistent triangle of cameras
    may confirm it (:func:`wandcal.sync.triangles.confirm_by_triangles`). With both failings, or a
    pair that fails otherwise, it is not: unrelated sessions' triangles of such pairs agreed (2 of
    40). ``threads``: those that fit the candidates' chunks
    (:func:`wandcal.sync.epipolar.lifted_inlier_counts`)."""
    D, thr = config.max_offset_frames, config.threshold_px
    offsets = np.arange(-D, D + 1)
    coarse = _coarse_scores(cam_i, cam_j, offsets, config, label_free, threads)
    k0, lo, hi, outside = _peak(coarse)
    rivals = offsets[outside[np.argsort(-coarse[outside], kind="stable")[:config.n_rivals]]]
    near = offsets[max(lo, k0 - PEAK_HALF_WIDTH):min(hi, k0 + PEAK_HALF_WIDTH) + 1]
    if not np.any(near == 0):  # offset 0 (equal frame numbers) is always rescored: see TIE_TOLERANCE
        near = np.sort(np.append(near, 0))
        rivals = rivals[rivals != 0]
    short = np.concatenate([near, rivals])
    fine, matched = _scores(cam_i, _subsample(cam_j, config.fine_frames), short, thr, True, label_free, threads)
    peak = fine[:near.size]
    tied = np.flatnonzero(peak >= (1.0 - TIE_TOLERANCE) * peak.max())
    k = int(tied[np.argmin(np.abs(near[tied]))])
    d1, s1, m1 = int(short[k]), int(fine[k]), int(matched[k])
    d2, s2 = None, 0
    if rivals.size:
        k2 = near.size + int(np.argmax(fine[near.size:]))
        d2, s2 = int(short[k2]), int(fine[k2])
    confidence = _confidence(s1, s2)
    zero_score = int(peak[np.flatnonzero(near == 0)[0]]) if np.any(near == 0) else None
    reason = ""
    n_markers = len(markers_shown(np.concatenate([cam_i.uv, cam_j.uv])))
    need = n_markers * config.min_inlier_frames  # frames' worth of pairs
    few, loose = s1 < need, s1 < config.min_inlier_fraction * m1
    at_end, ambiguous = D > 0 and abs(d1) == D, confidence < config.min_confidence
    thin = d1 != 0 and s1 < NONZERO_MIN_INLIER_FRACTION * m1
    tied_zero = d1 != 0 and zero_score is not None and s1 < ZERO_MARGIN * zero_score
    if few:
        reason = (f"too few shared wand frames: {s1} consistent marker pairs at offset {d1:+d} "
                  f"(need {need})")
    elif loose:
        reason = (f"no offset fits: at best {d1:+d}, {s1} of {m1} marker pairs are within {thr:g} px of one "
                  f"epipolar geometry (need {config.min_inlier_fraction:.0%})")
    elif at_end:
        reason = f"the best offset {d1:+d} is at the end of the search range (raise max_offset_frames)"
    elif ambiguous:
        reason = (f"ambiguous: offset {d1:+d} scores {s1}, offset {d2:+d} scores {s2} "
                  f"(confidence {confidence:.2f} < {config.min_confidence:g})")
    elif thin:
        reason = (f"offset {d1:+d} fits only {s1} of {m1} marker pairs (need {NONZERO_MIN_INLIER_FRACTION:.0%} to "
                  "move a camera off equal frame numbers)")
    elif tied_zero:
        reason = (f"offset {d1:+d} scores {s1}, not clearly more than equal frame numbers ({zero_score}; need "
                  f"{ZERO_MARGIN:g}x)")
    # ambiguous alone, or confident but short of the share that moves a camera off equal frame numbers
    confirmable = n_markers == 1 and not (few or loose or at_end) and (ambiguous != (thin or tied_zero))
    return PairOffset(names[0], names[1], d1, s1, m1, d2, s2, float(confidence), not reason, reason), confirmable


def _coarse_scores(cam_i: _Track, cam_j: _Track, offsets, config: OffsetConfig, label_free: bool,
                   threads: int) -> np.ndarray:
    """(K,) the coarse scan's scores of the candidate ``offsets`` (plain ``F``): on at most
    ``config.quick_frames`` of camera j's frames first, kept where their peak's confidence
    (:func:`_peak_confidence`) reaches ``config.quick_confidence``; otherwise, and where the quick
    scan would take as many frames (``quick_frames`` 0, or a short camera j), on at most
    ``config.coarse_frames``."""
    thr = config.threshold_px
    coarse = _subsample(cam_j, config.coarse_frames)
    quick = _subsample(cam_j, config.quick_frames) if config.quick_frames else coarse
    if quick.slots.size < coarse.slots.size:
        score, _ = _scores(cam_i, quick, offsets, thr, False, label_free, threads)
        if _peak_confidence(score) >= config.quick_confidence:
            return score
    return _scores(cam_i, coarse, offsets, thr, False, label_free, threads)[0]


def _peak_confidence(score: np.ndarray) -> float:
    """:func:`_confidence` of candidate scores' best over the best outside its peak
    (:func:`_peak`); 0 where every candidate is in the peak (no rival: nothing the peak is seen to
    stand clear of)."""
    k, _, _, outside = _peak(score)
    return _confidence(score[k], score[outside].max()) if outside.size else 0.0


def estimate_offsets(names, slots, uvs, config: OffsetConfig = OffsetConfig(), label_free: bool = False) -> tuple:
    """Every camera's start offset relative to a reference camera, linked over the camera graph.

    Parameters
    ----------
    names : sequence of str
    slots : sequence of (n_c,) int
        Each camera's frame numbers (or times in frame periods), strictly increasing.
    uvs : sequence of (n_c, 3, 2) float
        Markers A, B, C (px), NaN where missing.
    config : OffsetConfig
    label_free : bool
        As :func:`estimate_pair_offset` (a 2-marker wand whose ends are not labelled alike yet).

    Returns
    -------
    reference : str or None
        The camera with the most whole-wand frames (the first of equals); None without cameras.
    cameras : list of CameraOffset
        In the order of ``names``.
    pairs : list of PairOffset
        Every pair scored, in the order scored.

    Notes
    -----
    The reference is paired with every other camera; the cameras whose pair is reliable are
    placed. Each camera still unplaced is then paired with the cameras placed in the last round,
    and so on, taking its most confident reliable link (its confidence is the weakest on its way
    to the reference). A single LED's cameras (three or more) are then kept only where their link
    is reliable with :data:`wandcal.sync.triangles.LED_SOLO_CONFIDENCE` or a triangle of cameras
    agrees, which also places cameras whose links were only ambiguous
    (:func:`wandcal.sync.triangles.confirm_by_triangles`). A camera never reliably linked keeps
    offset 0, with a warning that says why. The pairs of a round are scored at once on
    ``config.threads`` (:func:`_pair_offsets`), then taken in order as one thread takes them:
    every result is the same.
    """
    names = list(names)
    if len(slots) != len(names) or len(uvs) != len(names):
        raise ValueError(f"names, slots and uvs must have the same length, got {len(names)}, {len(slots)}, "
                         f"{len(uvs)}")
    tracks = [_check_track(s, u, n) for n, s, u in zip(names, slots, uvs)]
    if not names:
        return None, [], []
    shown = markers_shown(np.concatenate([t.uv for t in tracks]))
    n_full = [int(complete_views(t.uv, shown).sum()) for t in tracks]
    ref = int(np.argmax(n_full))
    placed = {ref: (0, 1.0)}  # camera -> (offset relative to the reference, confidence of its path)
    confirmable = {}  # (camera, camera) -> a single LED's pair that a triangle may confirm (_pair_offset)
    link: dict = {}  # camera -> (PairOffset, confidence): the link that placed it, or its best unreliable one
    pairs, new, threads = [], [ref], _threads(config)
    while new and len(placed) < len(names):
        found = {}
        round_ = [(r, k) for k in range(len(names)) if k not in placed and n_full[k] > 0 for r in new]
        scored = _pair_offsets([(tracks[r], tracks[k], (names[r], names[k])) for r, k in round_], config, label_free,
                               threads)
        for (r, k), (p, confirmable[names[r], names[k]]) in zip(round_, scored):
            pairs.append(p)
            log.debug("sync %s -> %s: offset %+d, score %d of %d, rival %s (%d), confidence %.3f%s", p.cam_i,
                      p.cam_j, p.offset_frames, p.score, p.n_matched, p.rival_offset_frames, p.rival_score,
                      p.confidence, "" if p.reliable else f" ({p.reason})")
            conf = min(p.confidence, placed[r][1])
            if p.reliable and (k not in found or conf > found[k][2]):
                found[k] = (r, p, conf)
            elif k not in found and (k not in link or p.score > link[k][0].score):
                link[k] = (p, conf)
        for k, (r, p, conf) in found.items():
            placed[k] = (placed[r][0] + p.offset_frames, conf)
            link[k] = (p, conf)
        new = list(found)
    triangles, dropped = {}, {}
    if len(shown) == 1:  # a single LED
        def score_pair(a: int, b: int) -> tuple:
            return _pair_offset(tracks[a], tracks[b], config, (names[a], names[b]), label_free, threads)

        triangles, dropped = confirm_by_triangles(names, n_full, ref, placed, link, pairs, confirmable, score_pair)
    return names[ref], [_camera_offset(k, names, ref, placed, link, triangles.get(k), dropped.get(k))
                        for k in range(len(names))], pairs


def _camera_offset(k: int, names: list, ref: int, placed: dict, link: dict, triangle: tuple | None = None,
                   unconfirmed: tuple | None = None) -> CameraOffset:
    """``triangle``: the other two cameras of the triangle that confirmed a single LED's camera;
    ``unconfirmed``: ``(estimate, why)`` of a single LED's camera that was not placed."""
    name = names[k]
    if k == ref:
        return CameraOffset(name, 0, 0, None, None, None, True, None, "reference")
    if k in placed:
        (p, _), (off, conf) = link[k], placed[k]
        status = "estimated" if triangle is None else \
            f"estimated, confirmed by the triangle with {triangle[0]} and {triangle[1]}" + \
            ("" if p.reliable else f" (its link to {p.cam_i} alone: {p.reason})")
        return CameraOffset(name, int(off), int(off), float(conf), p.score, p.n_matched, True, p.cam_i, status)
    if unconfirmed is not None:
        p, conf = link[k]
        estimate, why = unconfirmed
        (log.warning if estimate != 0 else log.info)("camera %s: start offset not applied (kept 0): %s", name, why)
        return CameraOffset(name, 0, int(estimate), float(conf), p.score, p.n_matched, False, p.cam_i,
                            f"not applied, offset 0 kept: {why}")
    if k not in link:
        why = "no wand frames"
        log.info("camera %s: start offset not estimated (kept 0): %s", name, why)
        return CameraOffset(name, 0, None, None, None, None, False, None, f"not applied, offset 0 kept: {why}")
    p, conf = link[k]
    estimate = placed[names.index(p.cam_i)][0] + p.offset_frames
    # Keeping 0 matters only when the best estimate was another offset; otherwise it is a note.
    (log.warning if estimate != 0 else log.info)("camera %s: start offset not applied (kept 0): %s", name, p.reason)
    return CameraOffset(name, 0, int(estimate), float(conf), p.score, p.n_matched, False, p.cam_i,
                        f"not applied, offset 0 kept: {p.reason}")
