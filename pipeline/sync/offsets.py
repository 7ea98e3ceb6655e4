"""Start offsets of unsynchronised cameras, found from the wand itself.

A camera that started ``d`` frames after the reference shows, at its frame ``s``, the wand of the
reference's frame ``s + d``. For each candidate whole-frame offset ``d`` the markers A, B, C of two
cameras are paired frame by frame; only at the true offset are the pairs images of the same 3-D
points, so only there does one epipolar geometry fit (almost) all of them. The score of an offset is the number of
marker pairs within ``threshold_px`` (Sampson distance) of the geometry fitted robustly to them
(:func:`epipolar_inlier_counts`). The estimate is the best score; its confidence is
``1 - rival / best``, the rival being the best score outside the peak around the best (a slowly
moving wand makes the neighbours of the true offset nearly as good: at 40 Hz on the real session
offsets +-1 score 90 % of the best, +-2 70 %; they are no rival).

Cost: every candidate is scored at once (batched normal equations,
:func:`wandcal.calib.fundamental.fit_epipolar_batch`) on every k-th frame, at most
``coarse_frames``; a short list (the peak's top five, the best rivals) is rescored on at most
``fine_frames`` frames with the distortion-aware model. The work per camera pair grows with
those two counts and the search range rather than with the session's length.

Cameras are linked to a reference (the camera with the most whole-wand frames: A, B, C, or a 2-marker
wand's A and C); a camera whose
pair with the reference is not reliable (too few shared frames, an ambiguous or weak fit) is linked
through a camera placed before it instead; one that stays unreliable keeps offset 0 and is reported
so (:class:`CameraOffset`).

References
----------
Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 11.1-11.2 (normalised 8-point),
11.4.3 (Sampson distance). Fitzgibbon, "Simultaneous linear estimation of multiple view geometry
and lens distortion", CVPR 2001 (division model). Robust fit: least squares followed by trimmed
refits (the "concentration steps" of Rousseeuw & Van Driessen, "Computing LTS regression for large
data sets", 2006).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_array, check_frame_numbers, check_int, check_number, check_positive
from wandcal.calib.fundamental import (epipolar_rows, fit_epipolar_batch, hartley_normalization, lift_points,
                                       normalize_points, sampson_distance_batch)
from wandcal.calib.observations import complete_views, markers_shown

__all__ = ["OffsetConfig", "PairOffset", "CameraOffset", "end_distances", "epipolar_distances", "fit_end_labels",
           "epipolar_inlier_counts", "estimate_pair_offset", "estimate_offsets"]

log = logging.getLogger(__name__)

MIN_PAIRS = 16
"""Marker pairs needed to fit the 16 entries of the lifted epipolar matrix."""
TRIM_FRACTION = 0.5
"""Fraction of each candidate's pairs (the closest to the least-squares fit) that the first refit keeps."""
LIFT_RIDGE = 1e-3
"""Ridge on the lifted entries of ``G`` (relative to the mean diagonal of the normal matrix). With
little distortion the 16 entries have near-null directions away from the plain ``F``, and the
fitted ``G`` then keeps none of the true offset's pairs once made rank 2 (paper6, cam2-cam1: 0 of
565); 1e-3 keeps 562 there and still fits studio12's distortion (all 1649 pairs of cam0-cam10)."""
PEAK_HALF_WIDTH = 2
"""Offsets either side of the coarse best that are rescored: the true offset is among them."""
NONZERO_MIN_INLIER_FRACTION = 0.75
"""Share of the paired markers a non-zero offset must explain to be applied. True offsets measure
0.78-1.0; on studio12's strongly distorted lenses (exact, synchronised ground truth) the pair
cam7-cam5 scores offset +1 at 0.65 and 0 at 0.49: without this rule +1 would be applied."""
ZERO_MARGIN = 1.2
"""A non-zero offset must score this many times offset 0's score to be applied (when 0 is in the
search range): equal frame numbers are the default (DESIGN.md)."""
LED_SOLO_CONFIDENCE = 0.8
"""A single LED's camera (in a session of three cameras or more) is placed by its link alone when
the link is reliable with this confidence; otherwise only where a triangle of cameras confirms
it (:func:`estimate_offsets`). One point a frame fits a wrong geometry more easily than a wand:
cameras that watched unrelated LED sessions (150 frames of slow 0.15-0.6 Hz synthetic paths)
scored 78 of 90 pairs consistent at confidence 0.54 and 102 of 122 at 0.65, reliable under the
wands' rules; true links measure 0.59-0.85 (synthetic, 300 frames), 0.59-0.90 (ci-small-led
renders of 120 frames), 0.95-0.96 (MultiCamSelfCal's real recording)."""
TRIANGLE_SLACK_FRAMES = 1
"""Frames by which a triangle's reliable pair between reliably placed cameras may miss their
estimates and still agree: cameras a fraction of a frame apart round their pairs' whole-frame
offsets each their own way (38.4 - 28.7 = 9.7: -10, where the estimates 38 and 29 say -9). A pair
or an estimate that is only confirmable must agree exactly: on slow paths the neighbours of the
true offset score nearly as well, and one frame of slack confirmed a camera one frame off."""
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
        Frames of the second camera used to score every candidate (>= 1). Default 200.
    fine_frames : int
        Frames used to rescore the short list (>= 1). Default 1500.
    n_rivals : int
        Best candidates outside the peak that are rescored (>= 1). Default 4.
    """

    max_offset_frames: int = 100
    threshold_px: float = 2.0
    min_confidence: float = 0.5
    min_inlier_fraction: float = 0.5
    min_inlier_frames: int = 30
    coarse_frames: int = 200
    fine_frames: int = 1500
    n_rivals: int = 4

    def __post_init__(self):
        for name, low in (("max_offset_frames", 0), ("min_inlier_frames", 0), ("coarse_frames", 1),
                          ("fine_frames", 1), ("n_rivals", 1)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, ge=low))
        object.__setattr__(self, "threshold_px", check_positive(self.threshold_px, "threshold_px"))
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


def epipolar_inlier_counts(x_i, x_j, valid, threshold_px: float, lifted: bool = True, T_i=None,
                           T_j=None) -> np.ndarray:
    """Consistent pairs of each candidate correspondence set under its own robustly fitted geometry.

    The geometry is a fundamental matrix ``x_j^T F x_i = 0``, then (``lifted``) the epipolar
    constraint of two cameras with one-parameter division-model radial distortion,
    ``lift(x_j)^T G lift(x_i) = 0`` with ``lift(x) = (x, y, 1, x^2 + y^2)`` and ``G`` a rank-2
    (4, 4) matrix fitted linearly (16 unknowns) on the pairs that ``F`` kept. A plain ``F``
    leaves residuals of several pixels on distorted lenses (``studio12``: k1 down to -0.23),
    enough for an offset one frame wrong to fit better than the true one; ``G`` fits the true
    offset's pairs to the detection noise.

    Parameters
    ----------
    x_i, x_j : (K, n, 2) array_like
        K candidate sets of n pixel pairs (any values where not ``valid``).
    valid : (K, n) bool
        Which pairs exist.
    threshold_px : float
        Sampson distance (px) of an inlier.
    lifted : bool
        Refit with the distortion-aware ``G`` after ``F`` (default True).
    T_i, T_j : (3, 3), optional
        Normalising similarities of the two images (:func:`wandcal.calib.fundamental.hartley_normalization`
        of all their points); default: from the valid points given.

    Returns
    -------
    (K,) int
        Inliers of each set after a least-squares ``F``, a refit on the closest half and a refit
        on the pairs within 4 times the threshold (counted under that ``F``); with ``lifted``, a
        refit of ``F`` on the pairs within the threshold and ``G`` fitted on those it keeps
        (counted under ``G``). 0 for a set with fewer than :data:`MIN_PAIRS` pairs.

    References
    ----------
    Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and lens distortion",
    CVPR 2001 (the division model, whose undistorted point is linear in ``lift(x)``); Hartley &
    Zisserman sec. 11.2 (normalisation), 11.4.3 (Sampson distance).
    """
    d, n_valid = _robust_distances(x_i, x_j, valid, threshold_px, lifted, T_i, T_j)
    return np.where(n_valid >= MIN_PAIRS, (d < threshold_px).sum(axis=1), 0)


def epipolar_distances(x_i, x_j, valid, threshold_px: float, lifted: bool = True, T_i=None,
                       T_j=None, fit=None) -> np.ndarray:
    """Sampson distances (px) of every pair under its set's robustly fitted epipolar geometry.

    The fit of :func:`epipolar_inlier_counts` (same arguments), whose inliers are the pairs
    under ``threshold_px``; here every valid pair's distance is returned, e.g. for the median
    distance as a measure of how well a set of correspondences fits one geometry. ``fit`` (K, n)
    bool, optional: the pairs the geometry is fitted to (default every valid pair); the other
    valid pairs are only measured under it.

    Returns
    -------
    (K, n) float
        Distances (px); ``inf`` where not ``valid`` and for every pair of a set with fewer than
        :data:`MIN_PAIRS` valid pairs to fit.
    """
    d, n_valid = _robust_distances(x_i, x_j, valid, threshold_px, lifted, T_i, T_j, fit)
    return np.where((n_valid >= MIN_PAIRS)[:, None], d, np.inf)


def _robust_distances(x_i, x_j, valid, threshold_px, lifted, T_i, T_j, fit=None) -> tuple:
    """``(K, n)`` distances under the final fit of :func:`epipolar_inlier_counts` and ``(K,)`` valid pairs;
    ``fit`` (K, n) bool, optional: the pairs the geometry is fitted to (default every valid one),
    the others only measured under it."""
    x_i, x_j = np.asarray(x_i, np.float64), np.asarray(x_j, np.float64)
    valid = np.asarray(valid, bool)
    if valid.ndim != 2:
        raise ValueError(f"valid must be an array of shape (K, n), got shape {valid.shape}")
    K, n = valid.shape
    if x_i.shape != (K, n, 2) or x_j.shape != (K, n, 2):
        raise ValueError(f"x_i and x_j must be arrays of shape (K, n, 2) = ({K}, {n}, 2), got shapes {x_i.shape} "
                         f"and {x_j.shape}")
    x_i = np.where(valid[..., None], x_i, 0.0)
    x_j = np.where(valid[..., None], x_j, 0.0)
    T_i = _normalizer(x_i[valid]) if T_i is None else np.asarray(T_i, np.float64)
    T_j = _normalizer(x_j[valid]) if T_j is None else np.asarray(T_j, np.float64)
    la = lift_points(normalize_points(x_i, T_i))
    lb = lift_points(normalize_points(x_j, T_j))
    rows = {3: epipolar_rows(la[..., :3], lb[..., :3])}
    fit = valid if fit is None else valid & np.asarray(fit, bool)
    n_valid = fit.sum(axis=1)

    def distances(weight, m):
        G = fit_epipolar_batch(rows[m], weight.astype(np.float64), ridge=LIFT_RIDGE if m == 4 else 0.0,
                               solver="normal").G
        return np.where(valid, sampson_distance_batch(G, la, lb, T_i[0, 0], T_j[0, 0]), np.inf)

    def refit(weight, factor, m):
        new = fit & (distances(weight, m) < factor * threshold_px)
        return np.where((new.sum(axis=1) >= MIN_PAIRS)[:, None], new, weight)

    d = distances(fit, 3)
    d_fit = np.where(fit, d, np.inf)
    kth = np.maximum(np.ceil(TRIM_FRACTION * n_valid).astype(int) - 1, 0)
    cut = np.take_along_axis(np.partition(d_fit, kth, axis=1), kth[:, None], axis=1)
    weight = refit(fit & (d <= cut), 4.0, 3)
    m = 3
    if lifted:
        rows[4] = epipolar_rows(la, lb)
        weight, m = refit(weight, 1.0, 3), 4
    return distances(weight, m), n_valid


def _paired_frames(slots_i, uv_i, slots_j, offsets) -> tuple:
    """Camera i's markers ``offsets`` frames after each of camera j's frames: (K, n, 3, 2), NaN-free
    only where ``hit`` (K, n)."""
    K, n = offsets.size, slots_j.size
    target = slots_j[None, :] + offsets[:, None]
    idx = np.clip(np.searchsorted(slots_i, target), 0, max(slots_i.size - 1, 0))
    hit = slots_i[idx] == target if slots_i.size else np.zeros((K, n), bool)
    a = uv_i[idx] if slots_i.size else np.full((K, n, 3, 2), np.nan)
    return a, hit


def _paired(slots_i, uv_i, slots_j, uv_j, offsets) -> tuple:
    """Marker pairs of camera j's frames with camera i's frames ``offsets`` later: (K, 3n, 2) x 2, (K, 3n).
    ``uv_j`` (n, 3, 2), or (K, n, 3, 2): one labelling per candidate (:func:`end_distances`)."""
    K, n = offsets.size, slots_j.size
    a, hit = _paired_frames(slots_i, uv_i, slots_j, offsets)
    b = np.broadcast_to(uv_j, (K, n, 3, 2))
    valid = hit[..., None] & np.all(np.isfinite(a), axis=-1) & np.all(np.isfinite(b), axis=-1)
    return a.reshape(K, 3 * n, 2), b.reshape(K, 3 * n, 2), valid.reshape(K, 3 * n)


def end_distances(a, b, threshold_px: float, labels=None, T_i=None, T_j=None) -> tuple:
    """Sampson distances (px) of a 2-marker wand's ends under both labellings, whatever the labels.

    Parameters
    ----------
    a, b : (K, n, 3, 2) array_like
        K candidate sets of n paired frames of two cameras (ends in slots 0 and 2; a frame
        counts where all four ends are finite).
    threshold_px : float
        As :func:`epipolar_inlier_counts`.
    labels : (K, n) bool, optional
        The labelling to fit the geometry to: True where b's ends are swapped against a's. Default:
        none known, the geometry is fitted to the ends' midpoints (label-free; under perspective
        a midpoint's image is off the image midpoint by ``|ac| log(z_C / z_A) / 4``, a few px at
        most for wands short against their distance, which the trimmed refit absorbs).
    T_i, T_j : (3, 3), optional
        Normalising similarities (default: from the points given).

    Returns
    -------
    same, swapped : (K, n) float
        Per frame the larger Sampson distance of its two end pairs as labelled and with b's ends
        swapped, under the robust plain-F fit (:func:`epipolar_distances`, ``lifted`` False); inf
        where the frame does not count or its set has too few frames.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    K, n = a.shape[:2]
    ok = np.all(np.isfinite(a[..., [0, 2], :]), axis=(-2, -1)) & np.all(np.isfinite(b[..., [0, 2], :]),
                                                                       axis=(-2, -1))
    a0, a2, b0, b2 = a[..., 0, :], a[..., 2, :], b[..., 0, :], b[..., 2, :]
    if labels is None:
        fit_i, fit_j = 0.5 * (a0 + a2), 0.5 * (b0 + b2)
    else:
        sw = np.asarray(labels, bool)[..., None]
        fit_i, fit_j = np.concatenate([a0, a2], 1), np.concatenate([np.where(sw, b2, b0), np.where(sw, b0, b2)], 1)
    m = fit_i.shape[1]
    x_i = np.concatenate([fit_i, a0, a2, a0, a2], axis=1)
    x_j = np.concatenate([fit_j, b0, b2, b2, b0], axis=1)
    valid = np.concatenate([ok] * (m // n + 4), axis=1)
    fit = np.zeros_like(valid)
    fit[:, :m] = valid[:, :m]
    T_i = _normalizer(a[..., [0, 2], :]) if T_i is None else T_i
    T_j = _normalizer(b[..., [0, 2], :]) if T_j is None else T_j
    d, n_fit = _robust_distances(x_i, x_j, valid, threshold_px, False, T_i, T_j, fit)
    d = np.where((n_fit >= MIN_PAIRS)[:, None], d, np.inf)[:, m:].reshape(K, 4, n)
    return np.maximum(d[:, 0], d[:, 1]), np.maximum(d[:, 2], d[:, 3])


def _relabelled(slots_i, uv_i, slots_j, uv_j, offsets, threshold_px, T_i, T_j) -> np.ndarray:
    """(K, n, 3, 2): camera j's 2-marker frames labelled, per candidate offset and frame, as its
    ends fit camera i's better (:func:`end_distances` from the midpoints, then refitted once on
    that labelling)."""
    a, _ = _paired_frames(slots_i, uv_i, slots_j, offsets)
    b = np.broadcast_to(uv_j, a.shape)
    same, swapped = fit_end_labels(a, b, threshold_px, T_i, T_j)
    return np.where((swapped < same)[..., None, None], b[..., ::-1, :], b)


LABEL_ROUNDS = 8
"""Refits of :func:`fit_end_labels` at most. From the midpoints' geometry the labelling settles
in 5-6 refits on ci-small (3 % of the frames then differ from the truth, as many as under the
geometry of the true labels: the wand along an epipolar line, distortion)."""


def fit_end_labels(a, b, threshold_px: float, T_i=None, T_j=None, rounds: int = LABEL_ROUNDS) -> tuple:
    """:func:`end_distances` of a 2-marker wand's paired frames, refitted until the labelling
    they choose (swapped where ``swapped < same``) stops changing, ``rounds`` refits at most; the
    first fit is the midpoints'. Returns the last ``(same, swapped)``."""
    same, swapped = end_distances(a, b, threshold_px, None, T_i, T_j)
    for _ in range(rounds):
        labels = swapped < same
        same, swapped = end_distances(a, b, threshold_px, labels, T_i, T_j)
        if np.array_equal(swapped < same, labels):
            break
    return same, swapped


def _subsample(slots, uv, n_max: int) -> tuple:
    """Every k-th frame, so that at most ``n_max`` remain (deterministic)."""
    step = max(1, int(np.ceil(slots.size / n_max)))
    return slots[::step], uv[::step]


def _scores(slots_i, uv_i, slots_j, uv_j, offsets, threshold_px, lifted, T_i, T_j, label_free=False) -> tuple:
    if label_free:
        uv_j = _relabelled(slots_i, uv_i, slots_j, uv_j, offsets, threshold_px, T_i, T_j)
    a, b, valid = _paired(slots_i, uv_i, slots_j, uv_j, offsets)
    return epipolar_inlier_counts(a, b, valid, threshold_px, lifted, T_i, T_j), valid.sum(axis=1)


def _hill(score: np.ndarray, k: int) -> tuple[int, int]:
    """First and last index of the peak around ``score[k]``.

    The peak reaches as far as the score stays above a quarter of the way from the background
    (the median score) to the top, and beyond that as long as it keeps falling; a rival is a
    candidate outside it.
    """
    level = np.median(score) + 0.25 * (score[k] - np.median(score))
    lo = k
    while lo > 0 and (score[lo - 1] > level or score[lo - 1] <= score[lo]):
        lo -= 1
    hi = k
    while hi < score.size - 1 and (score[hi + 1] > level or score[hi + 1] <= score[hi]):
        hi += 1
    return lo, hi


def _normalizer(uv) -> np.ndarray:
    """:func:`wandcal.calib.fundamental.hartley_normalization` of the finite points of (..., 2) ``uv``."""
    pts = np.asarray(uv, np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    return hartley_normalization(pts) if pts.shape[0] else np.eye(3)


def _check_track(slots, uv, name) -> tuple:
    """One camera's ``(slots, uv)``: strictly increasing int64 slots, (n, 3, 2) float64 markers (NaN allowed)."""
    slots = check_frame_numbers(slots, f"camera {name}: slots")
    return slots, check_array(uv, (slots.size, 3, 2), f"camera {name}: uv", finite=False)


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
        i's better (:func:`end_distances`). Default False.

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
    return _pair_offset(slots_i, uv_i, slots_j, uv_j, config, names, label_free)[0]


def _pair_offset(slots_i, uv_i, slots_j, uv_j, config: OffsetConfig, names: tuple, label_free: bool) -> tuple:
    """``(PairOffset, confirmable)`` of :func:`estimate_pair_offset`: ``confirmable`` True for a
    single LED's pair that is not reliable only for its confidence, or only for the share of its
    pairs needed to move a camera off equal frame numbers (a fraction of a frame between the
    cameras: neither whole offset fits all): a consistent triangle of cameras may confirm it
    (:func:`_confirm_by_triangles`). With both failings, or a pair that fails otherwise, it is
    not: unrelated sessions' triangles of such pairs agreed (2 of 40)."""
    slots_i, uv_i = _check_track(slots_i, uv_i, names[0])
    slots_j, uv_j = _check_track(slots_j, uv_j, names[1])
    D, thr = config.max_offset_frames, config.threshold_px
    offsets = np.arange(-D, D + 1)
    T_i, T_j = _normalizer(uv_i), _normalizer(uv_j)
    cs, cuv = _subsample(slots_j, uv_j, config.coarse_frames)
    coarse, _ = _scores(slots_i, uv_i, cs, cuv, offsets, thr, False, T_i, T_j, label_free)
    k0 = int(np.argmax(coarse))
    lo, hi = _hill(coarse, k0)
    outside = np.r_[0:lo, hi + 1:offsets.size]
    rivals = offsets[outside[np.argsort(-coarse[outside], kind="stable")[:config.n_rivals]]]
    near = offsets[max(lo, k0 - PEAK_HALF_WIDTH):min(hi, k0 + PEAK_HALF_WIDTH) + 1]
    if not np.any(near == 0):  # offset 0 (equal frame numbers) is always rescored: see TIE_TOLERANCE
        near = np.sort(np.append(near, 0))
        rivals = rivals[rivals != 0]
    short = np.concatenate([near, rivals])
    fs, fuv = _subsample(slots_j, uv_j, config.fine_frames)
    fine, matched = _scores(slots_i, uv_i, fs, fuv, short, thr, True, T_i, T_j, label_free)
    peak = fine[:near.size]
    tied = np.flatnonzero(peak >= (1.0 - TIE_TOLERANCE) * peak.max())
    k = int(tied[np.argmin(np.abs(near[tied]))])
    d1, s1, m1 = int(short[k]), int(fine[k]), int(matched[k])
    d2, s2 = None, 0
    if rivals.size:
        k2 = near.size + int(np.argmax(fine[near.size:]))
        d2, s2 = int(short[k2]), int(fine[k2])
    confidence = max(0.0, 1.0 - s2 / s1) if s1 > 0 else 0.0
    zero_score = int(peak[np.flatnonzero(near == 0)[0]]) if np.any(near == 0) else None
    reason = ""
    n_markers = len(markers_shown(np.concatenate([uv_i, uv_j])))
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
    is reliable with :data:`LED_SOLO_CONFIDENCE` or a triangle of cameras agrees, which also
    places cameras whose links were only ambiguous (:func:`_confirm_by_triangles`). A camera never
    reliably linked keeps offset 0, with a warning that says why.
    """
    names = list(names)
    if len(slots) != len(names) or len(uvs) != len(names):
        raise ValueError(f"names, slots and uvs must have the same length, got {len(names)}, {len(slots)}, "
                         f"{len(uvs)}")
    tracks = [_check_track(s, u, n) for n, s, u in zip(names, slots, uvs)]
    if not names:
        return None, [], []
    shown = markers_shown(np.concatenate([u for _, u in tracks]))
    n_full = [int(complete_views(u, shown).sum()) for _, u in tracks]
    ref = int(np.argmax(n_full))
    placed = {ref: (0, 1.0)}  # camera -> (offset relative to the reference, confidence of its path)
    confirmable = {}  # (camera, camera) -> a single LED's pair that a triangle may confirm (_pair_offset)
    link: dict = {}  # camera -> (PairOffset, confidence): the link that placed it, or its best unreliable one
    pairs, new = [], [ref]
    while new and len(placed) < len(names):
        found = {}
        for k in (k for k in range(len(names)) if k not in placed and n_full[k] > 0):
            for r in new:
                p, confirmable[names[r], names[k]] = _pair_offset(*tracks[r], *tracks[k], config, (names[r], names[k]),
                                                                  label_free)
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
        triangles, dropped = _confirm_by_triangles(names, tracks, config, label_free, n_full, ref, placed, link, pairs,
                                                   confirmable)
    return names[ref], [_camera_offset(k, names, ref, placed, link, triangles.get(k), dropped.get(k))
                        for k in range(len(names))], pairs


def _confirm_by_triangles(names, tracks, config, label_free, n_full, ref, placed, link, pairs, confirmable) -> tuple:
    """A single LED's placements, each confirmed by a triangle of cameras (three cameras or more).

    Every camera with an estimate (placed by a reliable link, or a link only confirmable,
    ``confirmable[(camera, camera)]`` of :func:`_pair_offset`; the reference's is 0) is kept when
    the link that placed it is reliable with :data:`LED_SOLO_CONFIDENCE` from a kept camera, or
    when it belongs to a triangle of kept cameras whose three pairs, each reliable or
    confirmable, agree with their estimates (camera j's estimate is camera i's plus the best
    offset of the pair (i, j), exactly or within :data:`TRIANGLE_SLACK_FRAMES`);
    cameras with neither are dropped until every camera kept has one. Three pairs' best offsets
    agreeing by chance is unlikely (measured: no camera of 40 unrelated four-camera sessions of
    150 frames moved, where the pairs alone moved one in 2), while each pair of a short true
    session may be ambiguous alone (150 frames of slow paths: 30 of 36 cameras placed, none
    wrongly, where the pairs alone placed 12, one of them one frame off). Updates ``placed``
    (and ``pairs`` with the pairs scored for it); returns ``({camera index: (name, name)}``, the
    other two cameras of the triangle of each camera kept, and ``{camera index: (estimate,
    why)}`` for those dropped).
    """
    est, conf, solo, guessed = {ref: 0}, {ref: 1.0}, {}, set()  # guessed: estimates from confirmable links
    for k in range(len(names)):
        if k == ref or n_full[k] == 0:
            continue
        if k in placed:
            est[k], conf[k] = placed[k]
            p = link[k][0]
            if p.reliable and p.confidence >= LED_SOLO_CONFIDENCE:
                solo[k] = names.index(p.cam_i)
        elif k in link and confirmable.get((link[k][0].cam_i, names[k])) and names.index(link[k][0].cam_i) in placed:
            p, conf[k] = link[k]
            est[k] = placed[names.index(p.cam_i)][0] + p.offset_frames
            guessed.add(k)
    if sum(1 for k in range(len(names)) if n_full[k] > 0) < 3:
        return {}, {}  # no triangle to be had: two cameras keep what their pair says
    scored = {(p.cam_i, p.cam_j): p for p in pairs}

    def agrees(a, b) -> float | None:
        """The confidence of the pair (a, b) (scored once, either way round) when it is reliable or
        confirmable and agrees with the estimates; else None."""
        p = scored.get((names[a], names[b])) or scored.get((names[b], names[a]))
        if p is None:
            p, confirmable[names[a], names[b]] = _pair_offset(*tracks[a], *tracks[b], config, (names[a], names[b]),
                                                              label_free)
            scored[names[a], names[b]] = p
            pairs.append(p)
        i, j = names.index(p.cam_i), names.index(p.cam_j)
        ok = p.reliable or confirmable.get((p.cam_i, p.cam_j), False)
        slack = TRIANGLE_SLACK_FRAMES if p.reliable and i not in guessed and j not in guessed else 0
        return p.confidence if ok and abs(est[i] + p.offset_frames - est[j]) <= slack else None

    kept, triangle, changed = set(est), {}, True
    while changed:
        changed = False
        for k in sorted(kept - {ref}):
            if solo.get(k) in kept:
                continue
            found = None
            others = sorted(kept - {k})
            for x, a in enumerate(others):
                c_a = agrees(a, k)
                if c_a is None:
                    continue
                for b in others[x + 1:]:
                    c_b = agrees(b, k)
                    c_ab = agrees(a, b) if c_b is not None else None
                    if c_ab is not None:
                        found = ((a, b), min(c_a, c_b, c_ab))
                        break
                if found:
                    break
            if found is None:
                kept.discard(k)
                changed = True
            else:
                triangle[k] = found
    dropped = {}
    for k, offset in est.items():
        if k == ref:
            continue
        if k in kept:
            placed[k] = (offset, min(conf[k], triangle[k][1]) if k in triangle else conf[k])
            continue
        placed.pop(k, None)
        dropped[k] = (offset, f"no triangle of cameras confirms offset {offset:+d} (a single LED's pair alone can "
                              "fit a wrong offset: each camera's must agree with two others')")
    return {k: (names[a], names[b]) for k, ((a, b), _) in triangle.items() if k in kept and k not in solo}, dropped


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
