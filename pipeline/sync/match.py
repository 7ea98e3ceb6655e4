"""Matching cameras in time (the synchronizer).

Each camera's wand frames become samples shared with the other cameras. Before matching, each
camera's unknown constant start offset (whole frames) is estimated from the wand itself and
applied (:mod:`wandcal.sync.offsets`): a camera started ``d`` frames after the reference has its
frame ``j`` (or its time ``t``) moved to the reference camera's frame ``j + d`` (or time
``t + d * period``). Without timestamps, equal frame numbers are then simultaneous. When every
camera has timestamps, each sample is formed at one of the reference camera's instants and every
other camera's markers are interpolated to it from its own frames, after an optional fractional
shift and rate correction of its clock found from the wand (:mod:`wandcal.sync.subframe`); or, with
interpolation off, frames within a tolerance of each other are grouped (:func:`group_by_time`).
:func:`synchronize` returns a :class:`SyncResult`: the samples, the report of what was estimated
and applied, and the sample each camera frame went to.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from wandcal.calib.observations import WandObservations, complete_views, markers_shown
from wandcal.sync.clock import ClockFit, refine_clock
from wandcal.sync.subframe import COUNTS, SubframeConfig, match_subframe
from wandcal.sync.offsets import CameraOffset, OffsetConfig, estimate_offsets

__all__ = ["OFFSET_MODES", "SyncResult", "check_offsets", "common_period", "frame_period", "group_by_time", "synchronize",
           "time_slots"]

log = logging.getLogger(__name__)

OFFSET_MODES = ("auto", "none")
"""``offsets`` of :func:`synchronize` other than a mapping of known offsets."""



@dataclass(frozen=True, eq=False)
class SyncResult:
    """What :func:`synchronize` made of the cameras' tracks.

    Attributes
    ----------
    obs : WandObservations
        The samples (see :func:`synchronize`, Returns).
    report : dict
        JSON-ready: ``matched_by`` (``"time_s"`` or ``"frame"``), ``offsets`` (``"auto"``,
        ``"none"`` or ``"given"``), ``reference``, ``period_s`` (time matching), ``cameras`` (per
        camera :meth:`wandcal.sync.offsets.CameraOffset.to_dict`: ``offset_frames`` applied,
        ``estimate_frames``, ``confidence``, ``score``, ``n_matched``, ``applied``, ``via``,
        ``status``), ``pairs`` (every camera pair scored), ``config``, ``subframe`` (None unless
        matched at sub-frame instants: ``method``, ``reference``, totals ``n_exact``,
        ``n_interpolated``, ``n_nearest``, ``n_dropped``, and per camera those counts, its
        ``period_s`` and ``clock``, :meth:`wandcal.sync.clock.ClockFit.to_dict` or None).
        No time taken: the same tracks give the same report (the calibration's ``timings_s``
        says how long the step took).
    timeline : dict camera -> (frames, samples)
        For each camera frame given to :func:`synchronize`, the sample of ``obs`` (its
        ``frames`` value) it went to, -1 for none: for drawing per-frame data (e.g. the
        detection recording) on the samples' timeline.
    """

    obs: WandObservations
    report: dict
    timeline: dict


def group_by_time(times_s: list, tolerance_s: float) -> np.ndarray:
    """Group the frames of several cameras into simultaneous samples by their timestamps.

    Parameters
    ----------
    times_s : list of (n_c,) array_like
        Each camera's frame times in seconds (any order).
    tolerance_s : float
        Frames belong to one sample when they lie within this of the sample's first frame.

    Returns
    -------
    (n_cams, n_samples) int
        Index into each camera's ``times_s`` per sample, -1 where the camera has no frame.
        Samples are in time order; a camera contributes at most one frame per sample, so a
        dropped frame leaves a gap instead of shifting the pairing.
    """
    if tolerance_s <= 0:
        raise ValueError(f"tolerance_s must be positive, got {tolerance_s}")
    t = np.concatenate([np.asarray(x, dtype=np.float64) for x in times_s]) if times_s else np.zeros(0)
    cam = np.concatenate([np.full(len(x), k) for k, x in enumerate(times_s)]) if times_s else np.zeros(0, int)
    idx = np.concatenate([np.arange(len(x)) for x in times_s]) if times_s else np.zeros(0, int)
    order = np.argsort(t, kind="stable")
    groups = []
    start, members = None, {}
    for o in order:
        if start is None or t[o] - start > tolerance_s or cam[o] in members:
            if members:
                groups.append(members)
            start, members = t[o], {}
        members[cam[o]] = idx[o]
    if members:
        groups.append(members)
    out = np.full((len(times_s), len(groups)), -1, dtype=np.int64)
    for s, g in enumerate(groups):
        for c, i in g.items():
            out[c, s] = i
    return out


def frame_period(time_s, frames=None) -> tuple:
    """A camera's frame period (s): the least-squares slope of its times against whole periods.

    With frame numbers that count the frames (the times lie within a quarter period of a line
    through them), the slope of the times against the frame numbers. Otherwise each interval is
    counted as a whole number of periods, the interval over the current estimate rounded
    (starting from the median interval, refined twice), and the slope is taken against the
    cumulative count. Over thousands of frames this matters: a median interval 0.04 % off (1 ms
    jitter at 60 Hz) shifts frame 3000 by 1.2 periods.

    Parameters
    ----------
    time_s : (n,) array_like
        The camera's frame times (s).
    frames : (n,) array_like, optional
        Its frame numbers (counting frames, gaps where frames are missing).

    Returns
    -------
    period_s : float or None
        None with fewer than two distinct times.
    n_periods : float
        Whole periods between the first and last time (how well the slope is determined).
    """
    period, count, _ = _period_count(time_s, frames)
    return period, (0.0 if count is None else float(count[-1] - count[0]))


def _period_count(time_s, frames=None) -> tuple:
    """``(period_s, count, t)`` of :func:`frame_period`: the whole periods ``count`` of each sorted
    time ``t`` (None when fewer than two distinct times or less than one period spanned)."""
    t = np.asarray(time_s, np.float64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    dt = np.diff(t)
    if not np.any(dt > 0):
        return None, None, t
    period = float(np.median(dt[dt > 0]))
    if frames is not None:
        f = np.asarray(frames, np.float64)[order]
        if np.all(np.diff(f) >= 1):
            slope, intercept = np.polyfit(f, t, 1)
            if slope > 0 and np.all(np.abs(t - intercept - slope * f) < 0.25 * slope):
                return float(slope), f, t
    for _ in range(3):
        count = np.concatenate([[0.0], np.cumsum(np.round(dt / period))])
        if count[-1] < 1:
            return period, None, t
        period = float(np.polyfit(count, t, 1)[0])
    return period, count, t


POOL_TOLERANCE = 2e-4
"""Cameras whose own periods lie within this fraction of the best-determined camera's share one
period fit (:func:`common_period`): clock-rate errors of a few dozen ppm, not different frame rates
(59.94 and 60 Hz differ by 1e-3)."""


def common_period(times, frames=None) -> float | None:
    """The frame period (s) that slots all cameras.

    Among the cameras whose median interval is within 10 % of the shortest (the fastest, when
    frame rates differ), the best-determined :func:`frame_period` (most periods spanned) is
    refined by one least-squares slope over every camera whose own period is within
    :data:`POOL_TOLERANCE` of it (a line per camera, one common slope). Whole-frame offsets are
    applied in these periods: at 30 Hz with 0.5 ms jitter, one camera of 240 frames gives the
    period to 5e-7 s (25 us over a 50-frame offset), four cameras to half that.
    """
    frames = [None] * len(times) if frames is None else frames
    fits = []
    for t, f in zip(times, frames):
        if len(t) > 1:
            period, count, ts = _period_count(t, f)
            m = np.median(np.diff(ts))
            if m > 0 and period is not None and period > 0:
                fits.append((m, period, count, ts))
    if not fits:
        return None
    fastest = min(m for m, _, _, _ in fits)
    fast = [x for x in fits if x[0] <= 1.1 * fastest]
    best = max(fast, key=lambda x: 0.0 if x[2] is None else x[2][-1] - x[2][0])[1]
    pool = [(c, ts) for _, p, c, ts in fast if c is not None and abs(p - best) <= POOL_TOLERANCE * best]
    den = sum(float(np.sum((c - c.mean()) ** 2)) for c, _ in pool)
    if den <= 0:
        return best
    return sum(float(np.sum((c - c.mean()) * (ts - ts.mean()))) for c, ts in pool) / den


def time_slots(time_s, period_s: float) -> np.ndarray:
    """Whole frame periods of each timestamp, about the camera's own phase.

    Parameters
    ----------
    time_s : (n,) array_like
        One camera's frame times (s).
    period_s : float
        The frame period (s, > 0).

    Returns
    -------
    (n,) int64
        ``round((t - phase) / period_s)``, ``phase`` being the circular mean of ``t`` modulo the
        period, so that jitter of a camera whose frames fall half-way between multiples of the
        period does not round some frames up and others down.
    """
    if not period_s > 0:
        raise ValueError(f"period_s must be positive, got {period_s!r}")
    t = np.asarray(time_s, np.float64)
    if t.size == 0:
        return np.zeros(0, np.int64)
    phase = np.angle(np.mean(np.exp(2j * np.pi * (t % period_s) / period_s))) / (2 * np.pi) * period_s
    return np.round((t - phase) / period_s).astype(np.int64)


def _unique_slots(slots: np.ndarray, uv: np.ndarray) -> tuple:
    """Sorted unique slots with their markers (the first frame of a repeated slot)."""
    order = np.argsort(slots, kind="stable")
    s, first = np.unique(slots[order], return_index=True)
    return s, uv[order][first]


def check_offsets(offsets, names=None) -> None:
    """ValueError unless ``offsets`` is one of :data:`OFFSET_MODES` or a mapping camera -> whole
    frames; with ``names``, every camera of the mapping must be one of them."""
    if isinstance(offsets, str):
        if offsets not in OFFSET_MODES:
            raise ValueError(f"offsets must be one of {', '.join(OFFSET_MODES)} or a mapping camera -> frames, "
                             f"got {offsets!r}")
        return
    if not isinstance(offsets, Mapping):
        raise ValueError(f"offsets must be one of {', '.join(OFFSET_MODES)} or a mapping camera -> frames, "
                         f"got {type(offsets).__name__}")
    unknown = [] if names is None else [k for k in offsets if k not in names]
    if unknown:
        raise ValueError(f"offsets: unknown camera(s) {', '.join(map(str, unknown))} (cameras: {', '.join(names)})")
    bad = {k: v for k, v in offsets.items() if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer))}
    if bad:
        raise ValueError(f"offsets must be whole frames, got {bad}")


def _offsets(offsets, names, slots, uvs, config: OffsetConfig) -> tuple:
    """``(reference, [CameraOffset], [PairOffset])`` for the ``offsets`` mode of :func:`synchronize`."""
    if isinstance(offsets, Mapping):
        cams = [CameraOffset(n, int(offsets.get(n, 0)), int(offsets.get(n, 0)), None, None, None, True, None, "given")
                for n in names]
        return None, cams, []
    if offsets == "none" or config.max_offset_frames == 0:
        return None, [CameraOffset(n, 0, None, None, None, None, False, None, "not estimated") for n in names], []
    return estimate_offsets(names, slots, uvs, config)


def _report(mode, offsets, reference, period_s, config, cams, pairs, subframe=None) -> dict:
    return {
        "matched_by": mode,
        "offsets": offsets if isinstance(offsets, str) else "given",
        "reference": reference,
        "period_s": period_s,
        "offset_units": "frame periods of period_s" if mode == "time_s" else "frame numbers",
        "cameras": {c.camera: c.to_dict() for c in cams},
        "pairs": [{"cameras": [p.cam_i, p.cam_j], "offset_frames": p.offset_frames, "score": p.score,
                   "n_matched": p.n_matched, "rival_offset_frames": p.rival_offset_frames,
                   "rival_score": p.rival_score, "confidence": p.confidence, "reliable": p.reliable,
                   "reason": p.reason} for p in pairs],
        "config": dataclasses.asdict(config),
        "subframe": subframe,
    }


def _match_by_time(names, times, uvs, tolerance_s: float, frames) -> tuple:
    """``(obs, timeline)``: samples of frames within ``tolerance_s`` of each other
    (:func:`group_by_time`), ids 0..n-1."""
    groups = group_by_time(times, tolerance_s)
    uv = np.full((len(names), groups.shape[1], 3, 2), np.nan)
    timeline = {}
    for k in range(len(names)):
        has = groups[k] >= 0
        uv[k, has] = uvs[k][groups[k, has]]
        samples = np.full(len(times[k]), -1, np.int64)
        samples[groups[k, has]] = np.flatnonzero(has)
        timeline[names[k]] = (np.asarray(frames[k]), samples)
    log.info("matched %d cameras by time_s (tolerance %.4f s): %d samples", len(names), tolerance_s, groups.shape[1])
    return WandObservations(tuple(names), np.arange(groups.shape[1]), uv), timeline


def _match_by_frame(names, frames, uvs) -> WandObservations:
    """Samples of equal frame numbers: the union of all cameras' frames."""
    all_frames = np.unique(np.concatenate(frames)) if frames else np.zeros(0, np.int64)
    uv = np.full((len(names), all_frames.size, 3, 2), np.nan)
    for k in range(len(names)):
        uv[k, np.searchsorted(all_frames, frames[k])] = uvs[k]
    return WandObservations(tuple(names), all_frames, uv)


def _placement_order(cams, reference: int) -> list:
    """Camera indices, each after the camera that placed it (``via``); the reference first."""
    names = [c.camera for c in cams]
    order, rest = [reference], [k for k in range(len(cams)) if k != reference]
    while rest:
        ready = [k for k in rest if cams[k].via not in names or names.index(cams[k].via) in order] or rest
        order += ready
        rest = [k for k in rest if k not in ready]
    return order


def _subframe_match(names, times, frames, uvs, cams, reference, period, offsets, subframe: SubframeConfig) -> tuple:
    """Samples at the reference's instants (:func:`wandcal.sync.subframe.match_subframe`), each camera's
    clock first refined from the wand (:func:`wandcal.sync.clock.refine_clock`) unless ``refine``
    is off or ``offsets`` is ``"none"``: ``(obs, report, timeline)``."""
    own = [frame_period(t, f)[0] or period for t, f in zip(times, frames)]
    order = [np.argsort(t, kind="stable") for t in times]
    tracks = [(t[o], f[o], u[o]) for t, f, u, o in zip(times, frames, uvs, order)]
    fits: dict[int, ClockFit | None] = {k: None for k in range(len(names))}
    corrected = [t for t, _, _ in tracks]
    if subframe.refine == "auto" and offsets != "none":
        for k in _placement_order(cams, reference)[1:]:
            c = cams[k]
            if not c.applied or names[k] in subframe.keep_clocks:
                continue
            p = names.index(c.via) if c.via in names and c.via != c.camera else reference
            t, _, u = tracks[k]
            if t.size < 2 or corrected[p].size < 2:
                continue
            keep = np.r_[True, np.diff(corrected[p]) > 0]
            mono = np.r_[True, np.diff(t) > 0]
            pu = tracks[p][2]
            fit = refine_clock(names[k], names[p], corrected[p][keep], pu[keep], t[mono], u[mono], own[k], subframe)
            fits[k] = fit
            corrected[k] = fit.correct(t)
            log.log(logging.INFO if fit.applied else logging.DEBUG, "camera %s clock against %s: shift %s ms, "
                    "rate %s ppm, median Sampson %s -> %s px (%s)", names[k], names[p],
                    _fmt(fit.estimate_shift_s, 1e3), _fmt(fit.estimate_rate_ppm, 1.0), _fmt(fit.median_px_before),
                    _fmt(fit.median_px_best), fit.status)
    obs, counts, instants = match_subframe(names, corrected, [u for _, _, u in tracks], own, reference,
                                           [f for _, f, _ in tracks], subframe)
    timeline = {n: (tracks[k][1], _nearest(instants, corrected[k], 0.5 * own[k])) for k, n in enumerate(names)}
    cam_reports = {n: {**counts[n], "period_s": own[k], "clock": None if fits[k] is None else fits[k].to_dict()}
                   for k, n in enumerate(names)}
    totals = {key: sum(c[key] for c in counts.values()) for key in COUNTS}
    return obs, {"method": subframe.method, "reference": names[reference], **totals, "cameras": cam_reports,
                 "config": {**dataclasses.asdict(subframe), "keep_clocks": list(subframe.keep_clocks)}}, timeline


def _nearest(instants: np.ndarray, times: np.ndarray, within: float) -> np.ndarray:
    """Index of the instant nearest each time (-1 where none lies within ``within``)."""
    instants = np.asarray(instants, np.float64)
    if instants.size == 0:
        return np.full(np.size(times), -1, np.int64)
    j = np.clip(np.searchsorted(instants, times), 1, max(instants.size - 1, 1))
    lo = np.clip(j - 1, 0, instants.size - 1)
    hi = np.clip(j, 0, instants.size - 1)
    pick = np.where(np.abs(instants[lo] - times) <= np.abs(instants[hi] - times), lo, hi)
    return np.where(np.abs(instants[pick] - times) <= within, pick, -1).astype(np.int64)


def _fmt(x, scale=1.0) -> str:
    return "-" if x is None else f"{x * scale:.3f}"


def synchronize(tracks: dict, tolerance_frac: float = 0.25, offsets="auto", config: OffsetConfig | None = None,
                subframe: SubframeConfig | None = None) -> SyncResult:
    """Match the cameras' wand images in time: the samples of the calibration.

    Parameters
    ----------
    tracks : dict camera -> (frames, time_s, uv)
        Per camera: ``frames`` (n,) int frame numbers (unique), ``time_s`` (n,) float seconds
        or None, ``uv`` (n, 3, 2) pixels of A, B, C (NaN where a marker is missing).
    tolerance_frac : float
        With timestamps and ``subframe.interpolate`` off, frames are simultaneous when they lie
        within this fraction of the shortest median frame period (:func:`group_by_time`).
    offsets : {"auto", "none"} or mapping camera -> int
        Each camera's constant start offset in whole frames: ``"auto"`` (default) estimated from
        the wand (:func:`wandcal.sync.offsets.estimate_offsets`) and applied where reliable;
        ``"none"``: taken as 0 (and no fractional clock refinement); a mapping: these offsets (0
        for cameras not in it). A camera's frame ``j`` becomes frame ``j + offset``; with
        timestamps, its time ``t`` becomes ``t + offset * period`` (:func:`common_period`).
    config : OffsetConfig, optional
        The offset search (default ``OffsetConfig()``); ``max_offset_frames = 0`` is ``"none"``.
    subframe : wandcal.sync.subframe.SubframeConfig, optional
        Matching of time-stamped cameras below one frame (default ``SubframeConfig()``: samples at
        the reference camera's instants, the other cameras linearly interpolated to them, each
        camera's fractional clock shift estimated and applied where it clearly helps).

    Returns
    -------
    SyncResult
        ``obs``: cameras in the order of ``tracks``. With timestamps: ``frames`` are sample ids
        0..n-1 in time order. Otherwise: equal frame numbers (after the offsets) are
        simultaneous and ``frames`` are those numbers, the reference camera's numbering. A
        dropped frame leaves a gap; it never shifts the pairing. ``report``: what was estimated
        and applied; ``timeline``: the sample of every camera frame.

    Raises
    ------
    ValueError
        Bad ``tolerance_frac``, ``offsets``, ``config`` or ``subframe``, or a track of the wrong
        shape.
    """
    if not 0.0 < tolerance_frac < 0.5:
        raise ValueError(f"tolerance_frac must be in (0, 0.5), got {tolerance_frac}")
    config = OffsetConfig() if config is None else config
    if not isinstance(config, OffsetConfig):
        raise ValueError(f"config must be a wandcal.sync.offsets.OffsetConfig, got {type(config).__name__}")
    subframe = SubframeConfig() if subframe is None else subframe
    if not isinstance(subframe, SubframeConfig):
        raise ValueError(f"subframe must be a wandcal.sync.subframe.SubframeConfig, got {type(subframe).__name__}")
    names = list(tracks)
    check_offsets(offsets, names)
    frames = [np.asarray(tracks[n][0], np.int64).ravel() for n in names]
    uvs = [np.asarray(tracks[n][2], np.float64).reshape(-1, 3, 2) for n in names]
    for n, f, u in zip(names, frames, uvs):
        if f.size != u.shape[0]:
            raise ValueError(f"camera {n}: {f.size} frames but {u.shape[0]} rows of markers")
    times = [None if tracks[n][1] is None else np.asarray(tracks[n][1], np.float64) for n in names]
    timed = all(t is not None and np.all(np.isfinite(t)) for t in times) and any(f.size for f in frames)
    period = None
    if timed:
        for n, t, f in zip(names, times, frames):
            if t.size != f.size:
                raise ValueError(f"camera {n}: {f.size} frames but {t.size} times")
        medians = [np.median(np.diff(np.sort(t))) for t in times if t.size > 1]
        medians = [p for p in medians if p > 0]
        period = common_period(times, frames)
        slots = [time_slots(t, period) if period else np.arange(t.size) for t in times]
    else:
        slots = frames
    tracks_by_slot = [_unique_slots(s, u) for s, u in zip(slots, uvs)]
    reference, cams, pairs = _offsets(offsets, names, [s for s, _ in tracks_by_slot], [u for _, u in tracks_by_slot],
                                      config)
    shift = [c.offset_frames for c in cams]
    sub = None
    if timed and subframe.interpolate and period:
        shown = markers_shown(np.concatenate(uvs))
        ref = names.index(reference) if reference in names else \
            int(np.argmax([complete_views(u, shown).sum() for u in uvs]))
        obs, sub, timeline = _subframe_match(names, [t + d * period for t, d in zip(times, shift)], frames, uvs, cams, ref,
                                   period, offsets, subframe)
    elif timed:
        tol = tolerance_frac * min(medians) if medians else 1e-3
        obs, timeline = _match_by_time(names, [t + d * (period or 0.0) for t, d in zip(times, shift)], uvs, tol,
                                       frames)
    else:
        obs = _match_by_frame(names, [f + d for f, d in zip(frames, shift)], uvs)
        timeline = {n: (f, f + d) for n, f, d in zip(names, frames, shift)}
    moved = {c.camera: c.offset_frames for c in cams if c.offset_frames}
    if moved:
        log.info("start offsets applied (frames, relative to %s): %s", reference or "the given frame numbers",
                 ", ".join(f"{n} {d:+d}" for n, d in moved.items()))
    report = _report("time_s" if timed else "frame", offsets, reference, period, config, cams, pairs, sub)
    return SyncResult(obs, report, timeline)
