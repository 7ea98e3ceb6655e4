"""A camera's fractional clock shift and clock-rate error against its partner, found from the wand.

A camera's clock on the reference clock is ``t + offset + shift_s + rate (t - centre)``: its time
stamps ``t``, the whole-frame ``offset`` (:mod:`wandcal.sync.offsets`), and a fractional
``shift_s`` and a rate error found here (:func:`refine_clock`): the shift (and rate) under which
the camera's markers, interpolated at the partner's instants (:mod:`wandcal.sync.subframe`), fit
one epipolar geometry with the partner's best (least median Sampson distance).

References
----------
Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 11.4.3 (Sampson distance).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wandcal.calib.observations import complete_views, markers_shown
from wandcal.sync.epipolar import MIN_PAIRS, epipolar_distances
from wandcal.sync.subframe import SubframeConfig, _interpolate, _links

__all__ = ["ClockFit", "refine_clock"]

COARSE_STEP = 0.1
"""Shift grid of the first pass of :func:`refine_clock` (frame periods)."""
FINE_STEP = 0.01
"""Shift grid around the coarse best (frame periods)."""
FINEST_STEP = 0.001
"""Shift grid around the fine best (frame periods), refined by a parabola through its best three:
0.033 ms at 30 Hz, at or below the scatter of the stretches' best shifts on the renders."""
SHIFT_STEPS = (COARSE_STEP, FINE_STEP, FINEST_STEP)
RATE_STEPS = (0.02, 0.002)
"""Grids of a rate error, as the frame periods it moves the ends of the session by (each finer
one within one coarser step of the best), within :data:`RATE_SPAN`: at 30 Hz over 10 s, 133 then
13 ppm."""
RATE_SPAN = 0.2
"""Shifts searched about the session's best in each stretch of the session, and once a rate is
applied, and how far a rate of the joint fit may move the ends of the session (frame periods):
100 ppm moves a 30 Hz camera 0.1 period in 33 s."""
SEGMENT_FRAMES = 40
"""Least partner frames per stretch of the session whose best shifts check the session's."""
MAX_SEGMENTS = 6
"""Most stretches."""
LED_RATE_FRAMES = 160
"""Partner frames from which a single LED's rate error is estimated (four stretches), below
``min_rate_frames``."""
SIGMAS = 3.0
"""A shift (or rate) is applied only when the stretches' best shifts put it this many standard
errors from 0, and the session's best shift within this many of theirs (plus two fine steps)."""


@dataclass(frozen=True)
class ClockFit:
    """A camera's fractional shift and rate error relative to its partner, as found and as applied.

    Attributes
    ----------
    camera : str
    partner : str or None
        The camera it was fitted against (the reference, or the camera that placed it).
    shift_s : float
        Added to the camera's times after the whole-frame offset (s; 0 when not applied).
    rate_ppm : float
        Its clock runs fast by this (parts per million; 0 when not applied): ``rate_ppm * 1e-6
        * (t - centre_s)`` is added as well.
    centre_s : float
        The time (camera clock after the whole-frame offset, s) about which the rate acts.
    estimate_shift_s, estimate_rate_ppm : float or None
        What was found (None where nothing could be fitted; the rate also where the session is
        too short).
    median_px_before, median_px_best : float or None
        Median Sampson distance (px) of the camera's interpolated markers against its partner's
        at the whole-frame offset, and at the estimated shift (and rate).
    improvement : float or None
        ``1 - median_px_best / median_px_before``.
    n_pairs : int
        Marker pairs of the fit.
    applied : bool
    status : str
    """

    camera: str
    partner: str | None
    shift_s: float
    rate_ppm: float
    centre_s: float
    estimate_shift_s: float | None
    estimate_rate_ppm: float | None
    median_px_before: float | None
    median_px_best: float | None
    improvement: float | None
    n_pairs: int
    applied: bool
    status: str

    def correct(self, time_s) -> np.ndarray:
        """(n,) the camera's times (s, after the whole-frame offset) on the partner's clock."""
        t = np.asarray(time_s, np.float64)
        return t + self.shift_s + self.rate_ppm * 1e-6 * (t - self.centre_s)

    def to_dict(self) -> dict:
        """JSON-ready, without the name."""
        d = dataclasses.asdict(self)
        del d["camera"]
        return d


def _median_distances(ref_t, ref_uv, track, period_s, shifts_s, rates, centre_s, config, anchor=None) -> tuple:
    """Median Sampson distance (px) of the camera (``track``: times, markers, links) interpolated
    at the partner's instants, per candidate ``(shift, rate)``: ``(K,)`` medians (inf where too
    few pairs) and ``(K,)`` pair counts. ``anchor`` ((m, 2), (m, 2)), optional: marker pairs
    (partner, camera) that each candidate's geometry is fitted to instead of its own pairs, which
    are then only measured (:func:`_anchor_pairs`)."""
    K = shifts_s.size
    a = np.broadcast_to(ref_uv, (K,) + ref_uv.shape)
    # the camera's time t maps to t + shift + rate (t - centre) on the partner's clock
    local = (ref_t[None, :] - shifts_s[:, None] + (rates * centre_s)[:, None]) / (1.0 + rates[:, None])
    b, _ = _interpolate(*track, local.ravel(), period_s, config, False)
    b = b.reshape((K,) + ref_uv.shape)
    valid = np.all(np.isfinite(a) & np.isfinite(b), axis=-1).reshape(K, -1)
    if anchor is None:
        d = epipolar_distances(a.reshape(K, -1, 2), b.reshape(K, -1, 2), valid, config.threshold_px)
    else:
        m = anchor[0].shape[0]
        x_i = np.concatenate([np.broadcast_to(anchor[0], (K, m, 2)), a.reshape(K, -1, 2)], axis=1)
        x_j = np.concatenate([np.broadcast_to(anchor[1], (K, m, 2)), b.reshape(K, -1, 2)], axis=1)
        fit = np.concatenate([np.ones((K, m), bool), np.zeros_like(valid)], axis=1)
        d = epipolar_distances(x_i, x_j, fit | np.concatenate([fit[:, :m], valid], axis=1), config.threshold_px,
                               fit=fit)[:, m:]
    d = np.sort(np.where(valid & np.isfinite(d), d, np.inf), axis=1)
    n = np.isfinite(d).sum(axis=1)
    lo, hi = np.maximum((n - 1) // 2, 0)[:, None], np.maximum(n // 2, 0)[:, None]
    med = 0.5 * (np.take_along_axis(d, lo, axis=1) + np.take_along_axis(d, hi, axis=1))[:, 0]
    return np.where(n >= MIN_PAIRS, med, np.inf), n


def _search(score, lo, hi, steps) -> tuple:
    """``(x, median_px, n_pairs)`` minimising ``score`` (``(K,)`` candidates -> ``(K,)`` medians,
    ``(K,)`` pair counts) over ``[lo, hi]``: a grid of ``steps[0]`` from ``lo``, then each finer
    step's grid within one coarser step of the best so far, and a parabola through the best three
    of the last grid (kept if no worse); ``(None, inf, 0)`` where nothing could be scored."""
    grid = np.arange(lo, hi + 1e-9 * steps[0], steps[0])
    best, best_med, best_n = None, np.inf, 0
    for level, step in enumerate(steps):
        if level:
            wide = steps[level - 1]
            grid = np.unique(np.clip(np.arange(best - wide, best + wide + 1e-9 * step, step), lo, hi))
        med, n = score(grid)
        k = int(np.argmin(med))
        if not np.isfinite(med[k]):
            break
        if med[k] <= best_med:
            best, best_med, best_n = float(grid[k]), float(med[k]), int(n[k])
    if best is None or not 0 < k < grid.size - 1 or not np.all(np.isfinite(med[k - 1:k + 2])) or grid[k] != best:
        return best, best_med, best_n
    y0, y1, y2 = med[k - 1:k + 2]
    den = y0 - 2 * y1 + y2
    if den > 0:
        x = float(np.clip(grid[k] + 0.5 * (y0 - y2) / den * (grid[k + 1] - grid[k]), grid[k - 1], grid[k + 1]))
        med_x, n_x = score(np.array([x]))
        if med_x[0] <= best_med:
            return x, float(med_x[0]), int(n_x[0])
    return best, best_med, best_n


def _best_shift(ref_t, ref_uv, track, period_s, centre_s, rate, lo, hi, config, anchor=None,
                steps=SHIFT_STEPS) -> tuple:
    """``(shift_s, median_px, n_pairs)`` minimising the median distance over ``[lo, hi]`` (s) at
    ``rate`` (:func:`_search` with ``steps``, frame periods; ``anchor``: as :func:`_median_distances`)."""
    def score(shifts):
        return _median_distances(ref_t, ref_uv, track, period_s, shifts, np.full(shifts.size, rate), centre_s, config,
                                 anchor)
    return _search(score, lo, hi, [step * period_s for step in steps])


def _best_rate(ref_t, ref_uv, track, period_s, centre_s, shift, half_span, lo, hi, config, steps=RATE_STEPS) -> tuple:
    """``(rate, median_px, n_pairs)`` minimising the median distance at ``shift`` over rates that
    move the ends of the scored frames (``half_span`` s from ``centre_s``) by ``[lo, hi]`` (s)
    (:func:`_search` with ``steps``, frame periods of end movement)."""
    def score(ends):
        return _median_distances(ref_t, ref_uv, track, period_s, np.full(ends.size, shift), ends / half_span,
                                 centre_s, config)
    end, med, n = _search(score, lo, hi, [step * period_s for step in steps])
    return (None if end is None else end / half_span), med, n


def _joint_fit(st, su, track, period_s, centre, shift, best, config) -> tuple:
    """``(shift, rate, median_px, n_pairs)``: the shift and rate error that together minimise the
    median distance over the scored frames, from the best shift at rate 0 (``shift``, ``best``):
    the best rate at that shift (its ends moved by at most :data:`RATE_SPAN`), the best shift
    at that rate (within :data:`COARSE_STEP`), then both once more on their finest grids
    (the rate acts about ``centre``, so the two hardly depend on each other). ``rate`` None where
    no rate lowers the median."""
    half = 0.5 * float(st[-1] - st[0])
    if half <= 0:
        return shift, None, best, 0
    rate, n = 0.0, 0
    wide = RATE_SPAN * period_s
    for rate_steps, shift_steps in ((RATE_STEPS, SHIFT_STEPS[1:]), (RATE_STEPS[-1:], SHIFT_STEPS[-1:])):
        r, med_r, n_r = _best_rate(st, su, track, period_s, centre, shift, half, rate * half - wide, rate * half + wide,
                                   config, rate_steps)
        if r is None or med_r >= best:
            break
        rate, best, n = r, med_r, n_r
        wide = rate_steps[0] * period_s
        lo = shift - COARSE_STEP * period_s if len(shift_steps) > 1 else shift - SHIFT_STEPS[-2] * period_s
        s, med_s, n_s = _best_shift(st, su, track, period_s, centre, rate, lo, 2 * shift - lo, config, None,
                                    shift_steps)
        if s is not None and med_s < best:
            shift, best, n = s, med_s, n_s
    return shift, (rate if n else None), best, n


def _segment_shifts(rt, ru, track, period_s, centre, lo, hi, config, anchor=None) -> np.ndarray:
    """``(n_seg, 2)``: median time and best shift (s, in ``[lo, hi]``) of each stretch of the
    partner's frames (:data:`SEGMENT_FRAMES` at least, at most :data:`MAX_SEGMENTS` stretches);
    stretches where no shift could be scored are left out (``anchor``: as :func:`_median_distances`)."""
    n_seg = int(min(MAX_SEGMENTS, rt.size // SEGMENT_FRAMES))
    points = []
    for part in np.array_split(np.arange(rt.size), max(n_seg, 1)) if n_seg else []:
        p = part[::max(1, int(np.ceil(part.size / config.refine_frames)))]
        shift, _, _ = _best_shift(rt[p], ru[p], track, period_s, centre, 0.0, lo, hi, config, anchor)
        if shift is not None:
            points.append((float(np.median(rt[p])), shift))
    return np.array(points).reshape(-1, 2)


def _anchor_pairs(ref_t, ref_uv, track, period_s, shift_s, rate, centre_s, config) -> tuple:
    """``((m, 2), (m, 2))``: the partner's markers at ``ref_t`` and the camera's interpolated to
    them at ``shift_s`` and ``rate`` (about ``centre_s``), where both are seen: the geometry a
    single LED's stretches are measured under (:func:`refine_clock`)."""
    b, _ = _interpolate(*track, (ref_t - shift_s + rate * centre_s) / (1.0 + rate), period_s, config, False)
    ok = np.all(np.isfinite(ref_uv) & np.isfinite(b), axis=-1)
    return ref_uv[ok], b[ok]


def _fit_segments(points, centre, with_rate, floor_s) -> tuple:
    """``(shift, se_shift, rate, se_rate)`` of the stretches' best shifts against time, robustly:
    their median (``rate`` None), or with ``with_rate`` (at least four stretches) the Theil-Sen
    line about ``centre``; standard errors from the median absolute deviation (at least
    ``floor_s`` for the shift, the same over the stretches' time spread for the rate)."""
    x, y = points[:, 0] - centre, points[:, 1]
    n = x.size
    if with_rate and n >= 4 and np.ptp(x) > 0:
        i, j = np.triu_indices(n, 1)
        keep = x[j] != x[i]
        slope = float(np.median((y[j] - y[i])[keep] / (x[j] - x[i])[keep]))
        intercept = float(np.median(y - slope * x))
        sigma = 1.4826 * float(np.median(np.abs(y - intercept - slope * x)))
        spread = float(np.sqrt(np.sum((x - x.mean()) ** 2)))
        return intercept, max(sigma / np.sqrt(n), floor_s), slope, max(sigma, floor_s) / spread
    c = float(np.median(y))
    return c, max(1.4826 * float(np.median(np.abs(y - c))) / np.sqrt(n), floor_s), None, None


def refine_clock(name: str, partner: str, ref_time_s, ref_uv, time_s, uv, period_s: float,
                 config: SubframeConfig = SubframeConfig()) -> ClockFit:
    """A camera's fractional time shift (and clock-rate error) against its partner, from the wand.

    Parameters
    ----------
    name, partner : str
        The camera and the camera it is fitted against (for the result and its messages).
    ref_time_s : (n_p,) array_like
        The partner's frame times (s, on the reference clock), strictly increasing.
    ref_uv : (n_p, 3, 2) array_like
        Its markers (px), NaN where missing.
    time_s : (n,) array_like
        The camera's frame times (s), its whole-frame offset applied, strictly increasing.
    uv : (n, 3, 2) array_like
        Its markers (px).
    period_s : float
        The camera's frame period (s).
    config : SubframeConfig
        ``max_shift_periods``, ``min_improvement``, ``min_rate_frames``, ``refine_frames``,
        ``threshold_px``.

    Returns
    -------
    ClockFit
        The shift within ``max_shift_periods`` (grids of :data:`COARSE_STEP`, :data:`FINE_STEP`
        and :data:`FINEST_STEP`, each about the best of the one before, and a parabola through
        the best three, kept if no worse) that minimises the median Sampson distance of the
        camera's markers interpolated at the partner's instants (robust epipolar fit,
        :func:`wandcal.sync.epipolar.epipolar_distances`). The same search over stretches of the
        session (at least three of :data:`SEGMENT_FRAMES`, each within :data:`RATE_SPAN` of the
        session's best) checks it: it is applied only when their median is :data:`SIGMAS`
        standard errors from 0 (from their scatter; at least half the finest step), the
        session's best agrees with it, and the median distance falls by ``min_improvement``.
        A wand lens model that does not fit (strong distortion) lets a wrong shift lower the
        median too, but not the same shift in every stretch. With at least four stretches (and
        ``min_rate_frames``) the stretches' shifts are fitted by a (Theil-Sen) line: a slope
        :data:`SIGMAS` standard errors from 0 is a rate error, applied with the shift found again
        under it. A single LED's stretches are measured under the geometry of the session's best
        shift and rate found together (:func:`_joint_fit`).
    """
    rt, ru = np.asarray(ref_time_s, np.float64), np.asarray(ref_uv, np.float64)
    t, u = np.asarray(time_s, np.float64), np.asarray(uv, np.float64)
    shown = markers_shown(np.concatenate([ru, u]))
    full = complete_views(ru, shown)
    full &= (rt >= t[0]) & (rt <= t[-1]) if t.size else False
    rt, ru = rt[full], ru[full]
    step = max(1, int(np.ceil(rt.size / config.refine_frames)))
    st, su = rt[::step], ru[::step]
    centre = float(np.median(st)) if st.size else 0.0
    span = config.max_shift_periods * period_s

    def result(status, before=None, n=0, shift=None, rate=None, best=None, gain=None, applied_rate=None):
        applied = status == "applied"
        return ClockFit(name, partner, float(shift) if applied else 0.0,
                        float(applied_rate) * 1e6 if applied and applied_rate is not None else 0.0, centre,
                        None if shift is None else float(shift), None if rate is None else float(rate * 1e6),
                        before, best, gain, n, applied, status)

    if st.size < MIN_PAIRS:
        kind = {3: "three-marker", 2: "two-marker"}.get(len(shown), "LED")
        return result(f"not refined: {st.size} shared {kind} frames with {partner}")
    track = (t, u, _links(t, u, None, period_s, config))
    before, n0 = _median_distances(st, su, track, period_s, np.zeros(1), np.zeros(1), centre, config)
    before = float(before[0]) if np.isfinite(before[0]) else None
    shift, best, n = _best_shift(st, su, track, period_s, centre, 0.0, -span, span, config)
    if shift is None or before is None:
        return result(f"not refined: too few interpolated marker pairs with {partner}", before, int(n0[0]))
    # a rate from fewer frames only for a single LED (its stretches under the joint clock's
    # geometry agree): a wand's own-geometry stretches confirmed a 451 ppm rate on a synchronised
    # studio12-2m session (distorted lenses), its rig then 10 mm off
    min_frames = min(config.min_rate_frames, LED_RATE_FRAMES) if len(shown) == 1 else config.min_rate_frames
    with_rate = rt.size >= max(min_frames, 4 * SEGMENT_FRAMES)
    # A single LED's stretches give one point a frame: a stretch of its path alone lets each
    # shift's own geometry absorb the shift (biased stretch shifts, measured on synthetic
    # sessions), so its stretches are measured under the geometry of the session's best clock,
    # its shift and rate found together. (A 2-marker wand's stretches measured so agree better on
    # ci-small-2m, but with studio12's distorted lenses they then confirm rates of 400-800 ppm
    # that are not there: its stretches keep their own geometry.)
    anchor = None
    if len(shown) == 1:
        j_shift, j_rate, _, _ = (_joint_fit(st, su, track, period_s, centre, shift, best, config) if with_rate
                                 else (shift, None, best, n))
        anchor = _anchor_pairs(st, su, track, period_s, j_shift, j_rate or 0.0, centre, config)
    points = _segment_shifts(rt, ru, track, period_s, centre, shift - RATE_SPAN * period_s,
                             shift + RATE_SPAN * period_s, config, anchor)
    if points.shape[0] < 3:
        return result(f"not applied: too few frames shared with {partner} to check the shift in three stretches "
                      f"of {SEGMENT_FRAMES}", before, n, shift, None, best, 1.0 - best / before if before > 0 else 0.0)
    floor = 0.5 * FINEST_STEP * period_s
    mean, se, rate, se_rate = _fit_segments(points, centre, with_rate, floor)
    rate_on = rate is not None and abs(rate) > SIGMAS * se_rate
    if rate_on:
        s2, best2, n2 = _best_shift(st, su, track, period_s, centre, rate, mean - RATE_SPAN * period_s,
                                    mean + RATE_SPAN * period_s, config)
        if s2 is None or best2 >= best:
            rate_on = False
        else:
            shift, best, n = s2, best2, n2
    if not rate_on:
        mean, se, _, _ = _fit_segments(points, centre, False, floor)
    estimate_rate = rate
    gain = 1.0 - best / before if before > 0 else 0.0
    slack = SIGMAS * se + 2 * FINE_STEP * period_s
    why = ""
    if not (rate_on or abs(mean) > SIGMAS * se):
        why = (f"the best shifts of {points.shape[0]} stretches, {mean * 1e3:+.3f} +- {se * 1e3:.3f} ms (median), "
               f"are not {SIGMAS:g} standard errors from 0")
    elif abs(shift - mean) > slack:
        why = (f"the session's best shift {shift * 1e3:+.3f} ms disagrees with its stretches' "
               f"{mean * 1e3:+.3f} +- {se * 1e3:.3f} ms (a lens the epipolar model does not fit?)")
    elif gain < config.min_improvement:
        why = (f"the best shift, {shift * 1e3:+.3f} ms, lowers the median Sampson distance by {gain:.1%} "
               f"(need {config.min_improvement:.0%})")
    if why:
        return result(f"not applied: {why}", before, n, shift, estimate_rate, best, gain)
    return result("applied", before, n, shift, estimate_rate, best, gain, rate if rate_on else None)
