"""Wand identification: find the wand's three markers among a camera's blobs, order them A, B, C, track them.

Pure functions over pixel arrays (no I/O). One camera at a time:

1. *Static blobs* (reflections, other cameras' rings: a blob that sits within ``static_radius_px``
   of the same place in a large share of the frames) are set aside.
2. *Candidate triples* per frame: two ends and a middle blob within ``collinearity_px`` of the
   line through them, whose division ratio is compatible with the wand's under perspective (below).
3. *Tracking*: a dynamic programme over the frames picks at most one triple per frame so that
   chosen triples of frames up to ``max_gap_frames`` apart move and deform little, keep their
   image ratio, and are well shaped; frames where no triple fits are skipped. A track shorter
   than ``min_track_frames`` (the wand whole for a frame or two between occlusions or merges) is
   kept only when the frames around it show its markers moving on as a partial wand: frames
   where at least two of its markers (or, once their motion is known, one) lie where they are
   predicted, enough to make up ``min_track_frames``, with each marker seen in two frames near
   each other, and none that contradicts it (:mod:`detectors.partial_wands`).
4. *Ordering* along each track: a two-label chain (the nearer-end rule of
   :func:`order_wand_triplet`, or its flip) whose neighbours must keep the A->C direction, so that
   frames whose ratio alone cannot tell the ends apart (the wand along the line of sight) inherit
   the ordering of their neighbours, and lone flips are overruled.
5. *Confidence*: per frame, how much worse the best alternative (another triple, no wand, the other
   ordering) would make the whole solution; frames under ``min_confidence`` are skipped, never guessed.

Perspective and the division ratio
----------------------------------
Let the wand's ends lie at depths ``z_A`` and ``z_C`` and B at ``f = |AB| / |AC|`` of the way.
The image of B divides the image segment in the ratio ``r = |ab| / |ac|`` with (the cross-ratio
of A, B, C and the line's vanishing point is preserved; Hartley & Zisserman, 2nd ed., sec. 2.5)

    r / (1 - r) = (z_C / z_A) * f / (1 - f),   i.e.   logit(r) = logit(f) + log(z_C / z_A).

So the image ratio strays from ``f`` by exactly the log of the ends' depth ratio ``k``. A wand of
length ``L`` whose centre is at distance ``D`` has ``k <= (D + L/2) / (D - L/2)``; the default
``max_depth_ratio = 1.5`` admits wands up to 40 % of their distance (157 mm at >= 0.4 m) in a frame
on its own, and ``max_depth_ratio_tracked = 3`` (157 mm at >= 0.16 m) where neighbours vouch for the
frame. Pixel noise widens the window by three standard deviations of ``logit(r)``. The
nearer-end rule is wrong only when ``k > (1 - f) / f`` (1.85 for 55/157 mm), where ``r`` passes
0.5: such frames are resolved by the tracking or skipped.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields

import numpy as np

from calib.errors import CalibrationError
from detectors.distractors import is_static, learn_static_blobs

__all__ = ["WandConfig", "WandTrack", "identify_wands", "estimate_b_fraction", "order_wand_triplet",
           "SKIP_REASONS"]

log = logging.getLogger(__name__)

SKIP_REASONS = ("no blobs", "fewer than three candidates", "no collinear triple", "not tracked", "short track",
                "ambiguous", "ambiguous order", "b_fraction not estimable")
"""Every reason a frame can be skipped for, in :attr:`WandTrack.reasons`."""

_BIG = 100.0  # unary cost of an ordering whose ratio is outside even the tracked window
_LOGIT_DRIFT_PER_FRAME = 0.03  # change of logit(r) per frame besides noise (the wand turning in depth; the
# stress preset's largest is 0.03)
_MAX_HYPOTHESES = 64  # candidate triples kept per frame (lowest shape cost first)
_ORDER_MEMORY_FRAMES = 10  # the ends' depth ratio persists about this long: so many frames' ratios are one vote


def _logit(x):
    return np.log(x) - np.log1p(-x)


@dataclass(frozen=True)
class WandConfig:
    """Tolerances of wand identification; pixels are image pixels, "per frame" is per frame-number step.

    Attributes
    ----------
    collinearity_px : float
        Largest distance (px) of the middle blob from the line through the ends, plus
        ``collinearity_rel`` times the ends' distance (lens distortion bends long wands). Default 2.
    collinearity_rel : float
        See ``collinearity_px``. Default 0.01.
    max_depth_ratio : float
        Largest ratio of the ends' depths (> 1) accepted in a frame on its own: the image ratio
        may stray from ``b_fraction`` by ``log(max_depth_ratio)`` in logit (module docstring).
        Default 1.5 (wand length up to 40 % of its distance).
    max_depth_ratio_tracked : float
        The same bound for frames whose neighbours vouch for them, >= ``max_depth_ratio``. Default 3.
    position_noise_px : float
        Standard deviation of a blob centre (px, >= 0), which widens the ratio window of short wands
        by three standard deviations. Default 0.5.
    min_length_px : float
        Shortest image distance between the ends (px). Default 5.
    max_jump_px : float
        Largest displacement of any marker between consecutive frames (px per frame). Default 60.
    accel_px : float
        Expected change of the middle marker's velocity per frame (px per frame per frame): B is
        predicted from its velocity over the previous two frames of the track. Default 8 (the
        stress preset's largest is 9, ci-small's 5).
    deform_px, deform_rel : float
        Expected change per frame of each end's position relative to B (px), plus ``deform_rel``
        times the image length: the wand turning. Defaults 3 px and 0.25.
    max_gap_frames : int
        Frames (>= 1) a track may bridge over missing, occluded or dropped frames. Default 5.
    min_track_frames : int
        Frames (>= 1) a track needs to be kept, the neighbouring frames that show part of its
        wand where it is predicted counted too (module docstring, step 3); shorter tracks are
        skipped as "short track". Default 3 (a lone frame has no neighbour to check it against).
    min_confidence : float
        Frames with confidence below this (in [0, 1)) are skipped. Default 0.5.
    max_candidates : int
        Blobs (>= 3) considered per frame; the brightest (``peak``, column 3) or largest (``area``,
        column 2) when the blobs have those columns, else the first. Default 30.
    static_radius_px : float
        Radius (px) within which a blob counts as at the same place in another frame. Default 1.
    static_min_fraction : float
        A blob is static when that many frames (a fraction in (0, 1]) have a blob at its place...
        Default 0.3.
    static_min_frames : int
        ...and at least this many frames (>= 2). Default 20.

    Raises
    ------
    ValueError
        A field out of range; the message names it and gives the value received.
    """

    collinearity_px: float = 2.0
    collinearity_rel: float = 0.01
    max_depth_ratio: float = 1.5
    max_depth_ratio_tracked: float = 3.0
    position_noise_px: float = 0.5
    min_length_px: float = 5.0
    max_jump_px: float = 60.0
    accel_px: float = 8.0
    deform_px: float = 3.0
    deform_rel: float = 0.25
    max_gap_frames: int = 5
    min_track_frames: int = 3
    min_confidence: float = 0.5
    max_candidates: int = 30
    static_radius_px: float = 1.0
    static_min_fraction: float = 0.3
    static_min_frames: int = 20

    def __post_init__(self):
        ints = {"max_gap_frames": 1, "min_track_frames": 1, "max_candidates": 3, "static_min_frames": 2}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ints:
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < ints[f.name]:
                    raise ValueError(f"WandConfig.{f.name} must be an integer >= {ints[f.name]}, got {v!r}")
                object.__setattr__(self, f.name, int(v))
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(v):
                raise ValueError(f"WandConfig.{f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for name in ("collinearity_px", "min_length_px", "max_jump_px", "accel_px", "deform_px", "static_radius_px"):
            if getattr(self, name) <= 0:
                raise ValueError(f"WandConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("collinearity_rel", "position_noise_px", "deform_rel"):
            if getattr(self, name) < 0:
                raise ValueError(f"WandConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.max_depth_ratio <= 1:
            raise ValueError(f"WandConfig.max_depth_ratio must be > 1, got {self.max_depth_ratio!r}")
        if self.max_depth_ratio_tracked < self.max_depth_ratio:
            raise ValueError(f"WandConfig.max_depth_ratio_tracked must be >= max_depth_ratio "
                             f"({self.max_depth_ratio}), got {self.max_depth_ratio_tracked!r}")
        if not 0 <= self.min_confidence < 1:
            raise ValueError(f"WandConfig.min_confidence must be in [0, 1), got {self.min_confidence!r}")
        if not 0 < self.static_min_fraction <= 1:
            raise ValueError(f"WandConfig.static_min_fraction must be in (0, 1], got {self.static_min_fraction!r}")


@dataclass(frozen=True, eq=False)
class WandTrack:
    """The wand identified in one camera's frames.

    Attributes
    ----------
    frames : (n,) int64
        Frame numbers, as given.
    uv : (n, 3, 2) float64
        A, B, C (px); NaN where no wand was identified.
    indices : (n, 3) int64
        Row of A, B, C in that frame's blob array; -1 where no wand.
    confidence : (n,) float64
        In [0, 1]; 0 where no wand.
    b_fraction : float
        ``|AB| / |AC|`` used: the one given, or the estimate (< 0.5); NaN if it could not be estimated.
    reasons : tuple of str
        ``""`` where a wand was identified, else why the frame was skipped (one of
        :data:`SKIP_REASONS`).
    static : (m, 3) float64
        The static blobs set aside (``u, v, radius_px``, :func:`detectors.distractors.learn_static_blobs`).
    """

    frames: np.ndarray
    uv: np.ndarray
    indices: np.ndarray
    confidence: np.ndarray
    b_fraction: float
    reasons: tuple
    static: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def found(self) -> np.ndarray:
        """(n,) bool, True where a wand was identified."""
        return self.indices[:, 0] >= 0

    @property
    def n_wand(self) -> int:
        """Number of frames with a wand."""
        return int(self.found.sum())

    def skipped_counts(self) -> dict:
        """``{reason: count}`` over the skipped frames (only reasons that occur)."""
        out = {}
        for r in self.reasons:
            if r:
                out[r] = out.get(r, 0) + 1
        return out


def _rule_swaps(near_uv, far_uv, middle_uv, b_fraction: float) -> np.ndarray:
    """(m,) bool: True where A is ``far_uv`` rather than ``near_uv`` under the ordering rule.

    The rule: A is the end nearer B when ``b_fraction < 0.5``, the farther one otherwise
    (``near_uv``/``far_uv`` are the two ends, (m, 2), in any order; ties go to ``near_uv``).
    """
    d0 = np.linalg.norm(np.asarray(middle_uv) - near_uv, axis=-1)
    d1 = np.linalg.norm(np.asarray(middle_uv) - far_uv, axis=-1)
    nearer_is_first = d0 <= d1
    return nearer_is_first if b_fraction > 0.5 else ~nearer_is_first


def order_wand_triplet(points_px, b_fraction: float) -> np.ndarray:
    """Order three image points of one wand as A, B, C.

    Parameters
    ----------
    points_px : (3, 2) array_like
        The three marker centres in any order, pixels.
    b_fraction : float
        ``|AB| / |AC|`` of the wand, in (0, 1), not 0.5 (e.g. 55 / 157).

    Returns
    -------
    (3, 2) float64
        A, B, C. The two points farthest apart are the ends, the third is B; A is the end nearer
        B when ``b_fraction < 0.5`` (the farther one otherwise). Under perspective the image
        ratio differs from ``b_fraction``, but the nearer end stays the nearer one unless the
        wand points almost along the line of sight; such frames need the temporal tracking of
        :func:`identify_wands`.

    Raises
    ------
    ValueError
        Wrong shape, non-finite points, or ``b_fraction`` not in (0, 0.5) U (0.5, 1).
    """
    p = np.asarray(points_px, dtype=np.float64)
    if p.shape != (3, 2) or not np.all(np.isfinite(p)):
        raise ValueError(f"points_px must be three finite (u, v) points, shape (3, 2), got {p.shape}")
    _check_b_fraction(b_fraction)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    k = 3 - i - j
    a, c = (j, i) if _rule_swaps(p[i][None], p[j][None], p[k][None], b_fraction)[0] else (i, j)
    return p[[a, k, c]]


def _check_b_fraction(b_fraction) -> float:
    if isinstance(b_fraction, bool) or not isinstance(b_fraction, (int, float, np.integer, np.floating)) \
            or not (0.0 < b_fraction < 1.0) or b_fraction == 0.5:
        raise ValueError(f"b_fraction must be in (0, 1) and not 0.5 (|AB| = |BC| cannot be ordered), got {b_fraction!r}")
    return float(b_fraction)


def _check_inputs(frames, blobs) -> tuple[np.ndarray, list]:
    fr = np.asarray(frames)
    if fr.ndim != 1 or (fr.size and not np.issubdtype(fr.dtype, np.integer)):
        raise ValueError(f"frames must be a 1-D array of integer frame numbers, got shape {fr.shape}, dtype {fr.dtype}")
    fr = fr.astype(np.int64)
    if np.any(np.diff(fr) <= 0):
        i = int(np.flatnonzero(np.diff(fr) <= 0)[0])
        raise ValueError(f"frames must be strictly increasing, got {fr[i]} then {fr[i + 1]} at index {i}")
    if len(blobs) != fr.size:
        raise ValueError(f"blobs must hold one array per frame ({fr.size}), got {len(blobs)}")
    out = []
    for i, b in enumerate(blobs):
        b = np.asarray(b, dtype=np.float64)
        if b.size == 0:
            b = np.zeros((0, 2))
        if b.ndim != 2 or b.shape[1] < 2:
            raise ValueError(f"blobs[{i}] (frame {fr[i]}) must be (n, >=2) with u, v first, got shape {b.shape}")
        if not np.all(np.isfinite(b[:, :2])):
            raise ValueError(f"blobs[{i}] (frame {fr[i]}) has non-finite u, v")
        out.append(b)
    return fr, out


def _static_masks(blobs: list, config: WandConfig) -> tuple[list, np.ndarray]:
    """Per frame, (n_i,) bool True for blobs that cannot be wand markers, and the learned static
    blobs ``(m, 3)``; nothing is static in fewer than ``static_min_frames`` frames.

    A blob is excluded when it is static (:func:`detectors.distractors.is_static`) or when it
    covers a static position without being it: a marker merged with a distractor, whose centroid
    is pulled towards the distractor by pixels. "Covers" means the static position lies within
    the blob's radius ``sqrt(area / pi)`` (third column, when given; else 3 ``static_radius_px``)
    plus the static blob's match radius plus 1 px.
    """
    sizes = [b.shape[0] for b in blobs]
    if len(blobs) < config.static_min_frames or sum(sizes) == 0:
        return [np.zeros(s, dtype=bool) for s in sizes], np.zeros((0, 3))
    static = learn_static_blobs(blobs, radius_px=config.static_radius_px, min_fraction=config.static_min_fraction)
    masks = []
    for b in blobs:
        excluded = is_static(b, static)
        if static.shape[0] and b.shape[0]:
            r_blob = np.sqrt(np.maximum(b[:, 2], 0.0) / np.pi) if b.shape[1] > 2 else \
                np.full(b.shape[0], 3.0 * config.static_radius_px)
            d = np.linalg.norm(b[:, None, :2] - static[None, :, :2], axis=2)
            excluded |= np.any(d < r_blob[:, None] + static[None, :, 2] + 1.0, axis=1)
        masks.append(excluded)
    return masks, static


def _candidates(b: np.ndarray, static: np.ndarray, max_candidates: int) -> np.ndarray:
    """Rows of ``b`` to search: not static, at most ``max_candidates`` (brightest or largest first)."""
    rows = np.flatnonzero(~static)
    if rows.size > max_candidates:
        if b.shape[1] >= 3:
            key = b[rows, 3] if b.shape[1] >= 4 else b[rows, 2]
            rows = rows[np.argsort(-key, kind="stable")[:max_candidates]]
            rows.sort()
        else:
            rows = rows[:max_candidates]
    return rows


def _collinear_triples(uv: np.ndarray, config: WandConfig):
    """Every (end, middle, end) triple of ``uv`` (m, 2) with the middle near the segment.

    Returns ``near, mid, far`` (t,) int (the ends ordered so that ``near`` is nearer the middle),
    ``rho`` (t,) = |near mid| / |near far| in (0, 0.5], ``length`` (t,) px and ``z_col`` (t,) in [0, 1]
    (distance of the middle from the line over the collinearity tolerance).
    """
    m = uv.shape[0]
    i, j = np.triu_indices(m, 1)
    e = uv[j] - uv[i]
    length = np.linalg.norm(e, axis=1)
    keep = length >= config.min_length_px
    i, j, e, length = i[keep], j[keep], e[keep], length[keep]
    w = uv[None, :, :] - uv[i][:, None, :]  # (pairs, m, 2)
    t = (w @ e[:, :, None])[..., 0] / length[:, None] ** 2
    perp = np.abs(w[..., 0] * e[:, None, 1] - w[..., 1] * e[:, None, 0]) / length[:, None]
    tol = config.collinearity_px + config.collinearity_rel * length
    ok = (perp <= tol[:, None]) & (t > 0.0) & (t < 1.0)
    ok[np.arange(i.size), i] = ok[np.arange(i.size), j] = False  # t rounds to 0 or 1 for the ends themselves
    p, k = np.nonzero(ok)
    t, z_col = t[p, k], perp[p, k] / tol[p]
    first_near = t <= 0.5
    near = np.where(first_near, i[p], j[p])
    far = np.where(first_near, j[p], i[p])
    return near, k, far, np.minimum(t, 1.0 - t), length[p], z_col


def _ratio_tolerances(rho, length, config: WandConfig):
    """(strict, tracked) half-widths of the logit window, noise included."""
    sig = config.position_noise_px * math.sqrt(2.0) / (length * rho * (1.0 - rho))
    return math.log(config.max_depth_ratio) + 3.0 * sig, math.log(config.max_depth_ratio_tracked) + 3.0 * sig, sig


@dataclass(frozen=True, eq=False)
class _Hypotheses:
    """Candidate triples of one frame, labelled by the nearer-end rule (A near B)."""

    rows: np.ndarray  # (s, 3) rows in the frame's blob array: near end, middle, far end
    uv: np.ndarray  # (s, 3, 2)
    cost: np.ndarray  # (s,) shape cost: collinearity^2 + ratio z^2
    unary: np.ndarray  # (s, 2) ordering cost: rule, flipped
    logit: np.ndarray  # (s,) logit of the image ratio
    sig_logit: np.ndarray  # (s,)
    length: np.ndarray  # (s,)


def _frame_hypotheses(b: np.ndarray, rows: np.ndarray, f_int: float, config: WandConfig) -> _Hypotheses | None:
    if rows.size < 3:
        return None
    near, mid, far, rho, length, z_col = _collinear_triples(b[rows, :2], config)
    rho = np.clip(rho, 1e-6, 0.5)
    strict, tracked, sig = _ratio_tolerances(rho, length, config)
    lr, lf = _logit(rho), _logit(f_int)
    dev_rule, dev_flip = np.abs(lr - lf), np.abs(-lr - lf)
    keep = dev_rule <= tracked
    if not keep.any():
        return None
    z_rule, z_flip = dev_rule / strict, dev_flip / strict
    cost = z_col ** 2 + z_rule ** 2
    unary = np.stack([np.where(dev_rule <= tracked, z_rule ** 2, _BIG), np.where(dev_flip <= tracked, z_flip ** 2, _BIG)],
                     axis=1)
    sel = np.flatnonzero(keep)
    sel = sel[np.argsort(cost[sel], kind="stable")[:_MAX_HYPOTHESES]]
    tri = np.stack([rows[near[sel]], rows[mid[sel]], rows[far[sel]]], axis=1)
    return _Hypotheses(tri, b[tri, :2], cost[sel], unary[sel], lr[sel], sig[sel], length[sel])


def _transition(p: _Hypotheses, q: _Hypotheses, gap: int, config: WandConfig, vel=None) -> np.ndarray:
    """Cost (s_p, s_q) of following a triple of ``p`` by one of ``q`` ``gap`` frames later; inf
    where a marker jumps too far. ``vel`` (s_p, 2): B's velocity at each ``p`` triple (px per
    frame, NaN where unknown) predicts B in ``q``."""
    same = (p.uv[:, 2] - p.uv[:, 0]) @ (q.uv[:, 2] - q.uv[:, 0]).T >= 0.0  # rule labels keep A->C's direction
    pa = np.where(same[..., None], p.uv[:, None, 0], p.uv[:, None, 2])
    pc = np.where(same[..., None], p.uv[:, None, 2], p.uv[:, None, 0])
    da = q.uv[None, :, 0] - pa
    dc = q.uv[None, :, 2] - pc
    db = q.uv[None, :, 1] - p.uv[:, None, 1]
    jump = np.maximum(np.maximum(np.linalg.norm(da, axis=-1), np.linalg.norm(dc, axis=-1)), np.linalg.norm(db, axis=-1))
    sig_def = (config.deform_px + config.deform_rel * np.minimum(p.length[:, None], q.length[None, :])) * math.sqrt(gap)
    deform = (np.sum((da - db) ** 2, axis=-1) + np.sum((dc - db) ** 2, axis=-1)) / sig_def ** 2
    sig_l = np.hypot(p.sig_logit[:, None], q.sig_logit[None, :]) + _LOGIT_DRIFT_PER_FRAME * gap
    dl = np.abs(q.logit[None, :] - p.logit[:, None])  # min(r, 1 - r) persists, whichever end is A
    motion = (np.linalg.norm(db, axis=-1) / (config.max_jump_px * gap)) ** 2
    if vel is not None:
        known = np.isfinite(vel[:, 0])
        if known.any():
            resid = np.linalg.norm(db - gap * np.nan_to_num(vel)[:, None, :], axis=-1)
            predicted = (resid / (config.accel_px * gap ** 1.5)) ** 2
            motion = np.where(known[:, None], predicted, motion)
    cost = deform + (dl / sig_l) ** 2 + motion
    cost[jump > config.max_jump_px * gap] = np.inf
    return cost


def _velocity(p: _Hypotheses, hp, q: _Hypotheses, hq, gap: int) -> np.ndarray:
    """B's velocity (n, 2) px per frame from triple ``hp`` of ``p`` to triples ``hq`` of ``q``."""
    return (q.uv[hq, 1] - p.uv[hp, 1]) / gap


_GAIN = 9.0  # cost saved by each frame given a wand (a triple costs its shape cost plus transitions)
_START = 6.0  # cost of starting a track


def _track(hyps: list, frames: np.ndarray, config: WandConfig) -> list:
    """Dynamic programme: at most one triple per frame. Returns tracks, each a list of (t, h)."""
    n = len(hyps)
    best = [None] * n
    vel = [None] * n  # B's velocity at each state along its best path (NaN at a track start)
    back = [None] * n  # per t: (prev_t (s,), prev_h (s,)); prev_t = -1: track start
    start_ptr = [None] * n
    f_val, f_ptr = 0.0, None
    recent = []
    for t in range(n):
        q = hyps[t]
        if q is None:
            continue
        recent = [u for u in recent if frames[t] - frames[u] <= config.max_gap_frames]
        s = q.cost.size
        cost = np.full(s, f_val + _START)
        pt = np.full(s, -1)
        ph = np.zeros(s, dtype=np.int64)
        for u in recent:
            c = best[u][:, None] + _transition(hyps[u], q, int(frames[t] - frames[u]), config, vel[u])
            j = np.argmin(c, axis=0)
            v = c[j, np.arange(s)]
            better = v < cost
            cost[better], pt[better], ph[better] = v[better], u, j[better]
        best[t] = q.cost - _GAIN + cost
        back[t], start_ptr[t] = (pt, ph), f_ptr
        vel[t] = np.full((s, 2), np.nan)
        for u in np.unique(pt[pt >= 0]):
            on = np.flatnonzero(pt == u)
            vel[t][on] = _velocity(hyps[u], ph[on], q, on, int(frames[t] - frames[u]))
        h = int(np.argmin(best[t]))
        if best[t][h] < f_val:
            f_val, f_ptr = float(best[t][h]), (t, h)
        recent.append(t)
    tracks, node, cur = [], f_ptr, []
    while node is not None:
        t, h = node
        cur.append((t, h))
        pt, ph = back[t]
        if pt[h] >= 0:
            node = (int(pt[h]), int(ph[h]))
        else:
            tracks.append(cur[::-1])
            cur, node = [], start_ptr[t]
    return tracks[::-1]


def _choice_margins(track: list, hyps: list, frames: np.ndarray, config: WandConfig, supported: bool = False) \
        -> np.ndarray:
    """(len(track),) cost increase of the best alternative (another triple, or none) at each frame.
    ``supported``: a lone frame's wand is vouched for by partial wands around it
    (:func:`detectors.partial_wands.partial_support`), so leaving it out costs a track start, as
    for a track's end."""
    out = np.empty(len(track))
    for m, (t, h) in enumerate(track):
        q = hyps[t]
        local = q.cost - _GAIN
        prev = track[m - 1] if m > 0 else None
        nxt = track[m + 1] if m + 1 < len(track) else None
        v_prev = None  # B's velocity at prev, from the frame before it
        if m > 1:
            (t2, h2), (t1, h1) = track[m - 2], prev
            v_prev = _velocity(hyps[t2], [h2], hyps[t1], [h1], int(frames[t1] - frames[t2]))
        if prev is None:
            local = local + _START
            v_here = None
        else:
            gap = int(frames[t] - frames[prev[0]])
            local = local + _transition(hyps[prev[0]], q, gap, config, v_prev)[prev[1]]
            v_here = _velocity(hyps[prev[0]], np.full(q.cost.size, prev[1]), q, np.arange(q.cost.size), gap)
        if nxt is not None:
            local = local + _transition(q, hyps[nxt[0]], int(frames[nxt[0]] - frames[t]), config, v_here)[:, nxt[1]]
        if prev is not None and nxt is not None:
            gap = int(frames[nxt[0]] - frames[prev[0]])
            none = _START if gap > config.max_gap_frames else \
                min(_START, _transition(hyps[prev[0]], hyps[nxt[0]], gap, config, v_prev)[prev[1], nxt[1]])
        else:
            none = _START if (prev is None and (nxt is not None or supported)) else 0.0
        alt = np.delete(local, h)
        out[m] = min(none, alt.min() if alt.size else np.inf) - local[h]
    return out


def _order_track(track: list, hyps: list, frames: np.ndarray, config: WandConfig):
    """Two-label chain along a track: label 1 = flip the rule's ends. Returns (labels, margins)."""
    k = len(track)
    unary = np.stack([hyps[t].unary[h] for t, h in track]) / min(k, _ORDER_MEMORY_FRAMES)
    same = np.ones(k - 1, dtype=bool)
    w = np.zeros(k - 1)
    for m in range(k - 1):
        (t0, h0), (t1, h1) = track[m], track[m + 1]
        gap = int(frames[t1] - frames[t0])
        p, q = hyps[t0], hyps[t1]
        ep = p.uv[h0, 2] - p.uv[h0, 0]
        eq = q.uv[h1, 2] - q.uv[h1, 0]
        dot = float(ep @ eq)
        sig = (config.deform_px + config.deform_rel * min(p.length[h0], q.length[h1])) * gap
        same[m], w[m] = dot >= 0.0, min(_BIG, abs(dot) / sig ** 2)
    pair = np.empty((k - 1, 2, 2))  # pair[m, l0, l1]
    pair[:, 0, 0] = pair[:, 1, 1] = np.where(same, 0.0, w)
    pair[:, 0, 1] = pair[:, 1, 0] = np.where(same, w, 0.0)
    fwd = np.empty((k, 2))
    bwd = np.zeros((k, 2))
    fwd[0] = unary[0]
    for m in range(1, k):
        fwd[m] = unary[m] + np.min(fwd[m - 1][:, None] + pair[m - 1], axis=0)
    for m in range(k - 2, -1, -1):
        bwd[m] = np.min(pair[m] + (unary[m + 1] + bwd[m + 1])[None, :], axis=1)
    total = fwd + bwd
    labels = np.argmin(total, axis=1)
    return labels, np.abs(total[:, 1] - total[:, 0])


def estimate_b_fraction(blobs, config: WandConfig | None = None, min_frames: int = 10) -> float:
    """Estimate the wand's ``|AB| / |AC|`` (< 0.5) from frames with a single clean collinear triple.

    Parameters
    ----------
    blobs : sequence of (n_i, >=2) array_like
        Blobs per frame, (u, v) first (px); frames of several cameras may be pooled.
    config : WandConfig, optional
        Collinearity, length and candidate limits.
    min_frames : int
        Frames with exactly one collinear triple needed.

    Returns
    -------
    float
        The median over those frames of ``min(r, 1 - r)``, ``r`` the image division ratio. By the
        module's perspective law ``logit(r) = logit(f) + log(k)``, the median is unbiased when the
        ends' depth ratio ``k`` is as often above 1 as below.

    Raises
    ------
    ValueError
        Bad ``blobs`` or ``min_frames``.
    CalibrationError
        Fewer than ``min_frames`` usable frames, or a median too near 0.5 (|AB| ~ |BC|) to tell A from C.
    """
    config = WandConfig() if config is None else config
    if isinstance(min_frames, bool) or not isinstance(min_frames, (int, np.integer)) or min_frames < 1:
        raise ValueError(f"min_frames must be an integer >= 1, got {min_frames!r}")
    _, arrays = _check_inputs(np.arange(len(blobs)), blobs)
    statics, _ = _static_masks(arrays, config)
    rhos = []
    for b, st in zip(arrays, statics):
        rows = _candidates(b, st, config.max_candidates)
        if rows.size < 3:
            continue
        _, _, _, rho, _, _ = _collinear_triples(b[rows, :2], config)
        if rho.size == 1:
            rhos.append(float(rho[0]))
    if len(rhos) < min_frames:
        raise CalibrationError(f"cannot estimate the wand's |AB|/|AC|: only {len(rhos)} frames show a single collinear "
                               f"triple of blobs (need {min_frames}); give the wand's lengths")
    est = float(np.median(rhos))
    if est > 0.45:
        raise CalibrationError(f"the wand's |AB|/|AC| looks like {est:.3f}, too near 0.5 to tell A from C; "
                               "use a wand with clearly unequal |AB| and |BC|")
    return est


def identify_wands(frames, blobs, b_fraction: float | None = None, config: WandConfig | None = None) -> WandTrack:
    """Identify and order the wand's markers A, B, C in each frame of one camera.

    Parameters
    ----------
    frames : (n,) array_like of int
        Frame numbers, strictly increasing; gaps are frames that are missing.
    blobs : sequence of n (n_i, >=2) array_like
        Each frame's blobs (px), (u, v) first; further columns ``area`` (2) and ``peak`` (3), if
        present, choose the candidates when a frame has more than ``config.max_candidates`` blobs.
        Any number of spurious or static blobs may be present.
    b_fraction : float, optional
        ``|AB| / |AC|`` of the wand in (0, 1), not 0.5; ``None`` estimates it from the frames
        (:func:`estimate_b_fraction`; then A is the end nearer B).
    config : WandConfig, optional

    Returns
    -------
    WandTrack
        Per frame, A, B, C (px), the rows they came from, a confidence in [0, 1], or why the frame
        was skipped. When ``b_fraction`` is ``None`` and cannot be estimated, every frame is
        skipped as "b_fraction not estimable" and ``b_fraction`` is NaN.

    Raises
    ------
    ValueError
        ``frames`` not 1-D integers or not strictly increasing, ``blobs`` of the wrong length or a
        frame's array not (n_i, >=2) finite u, v, a bad ``b_fraction`` or ``config``.

    Notes
    -----
    The module docstring gives the steps and the perspective bound on the image ratio.

    References
    ----------
    R. Hartley and A. Zisserman, *Multiple View Geometry*, 2nd ed., sec. 2.5 (the cross-ratio).
    """
    from detectors.partial_wands import partial_support  # builds on this module

    config = WandConfig() if config is None else config
    if not isinstance(config, WandConfig):
        raise ValueError(f"config must be a WandConfig, got {type(config).__name__}")
    fr, arrays = _check_inputs(frames, blobs)
    n = fr.size
    uv = np.full((n, 3, 2), np.nan)
    idx = np.full((n, 3), -1, dtype=np.int64)
    conf = np.zeros(n)
    if b_fraction is None:
        try:
            b_fraction = estimate_b_fraction(arrays, config) if n else math.nan
        except CalibrationError as e:
            log.warning("%s", e)
            return WandTrack(fr, uv, idx, conf, math.nan, ("b_fraction not estimable",) * n)
    else:
        b_fraction = _check_b_fraction(b_fraction)
    if n == 0:
        return WandTrack(fr, uv, idx, conf, b_fraction, ())
    f_int = min(b_fraction, 1.0 - b_fraction)
    reasons = ["not tracked"] * n
    statics, static = _static_masks(arrays, config)
    hyps, candidates = [], []
    for t, (b, st) in enumerate(zip(arrays, statics)):
        rows = _candidates(b, st, config.max_candidates)
        candidates.append(b[rows, :2])
        h = _frame_hypotheses(b, rows, f_int, config)
        if h is None:
            reasons[t] = "no blobs" if b.shape[0] == 0 else \
                "fewer than three candidates" if rows.size < 3 else "no collinear triple"
        hyps.append(h)
    tracks = _track(hyps, fr, config)
    chosen = {t: hyps[t].uv[h] for track in tracks if len(track) >= config.min_track_frames for t, h in track}
    for track in tracks:
        supported = len(track) < config.min_track_frames
        if supported and not partial_support(track, hyps, fr, candidates, chosen, config):
            for t, _ in track:
                reasons[t] = "short track"
            continue
        c_margin = _choice_margins(track, hyps, fr, config, supported)
        labels, o_margin = _order_track(track, hyps, fr, config)
        for (t, h), mc, lab, mo in zip(track, c_margin, labels, o_margin):
            c_choice, c_order = 1.0 - math.exp(-max(mc, 0.0) / 2.0), 1.0 - math.exp(-mo / 2.0)
            if c_choice * c_order < config.min_confidence:
                reasons[t] = "ambiguous" if c_choice <= c_order else "ambiguous order"
                continue
            rows = hyps[t].rows[h]
            swap = bool(lab) != (b_fraction > 0.5)  # rule labels put A at the end nearer B
            rows = rows[::-1] if swap else rows
            idx[t], uv[t] = rows, arrays[t][rows, :2]
            conf[t], reasons[t] = c_choice * c_order, ""
    return WandTrack(fr, uv, idx, conf, float(b_fraction), tuple(reasons), static)
