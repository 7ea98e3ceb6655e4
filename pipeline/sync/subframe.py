"""Sub-frame matching of time-stamped cameras: every camera's markers interpolated to one instant.

Cameras that are not hardware-synchronised expose at different instants even once their whole-frame
start offsets are known (:mod:`wandcal.sync.offsets`): per-frame jitter (the renderer's 0.5 ms
puts two cameras up to 3 ms apart), a fractional start offset, a clock that runs slightly fast.
Pairing each camera's nearest frame then pairs images of a wand that has moved in between, which
the calibration cannot tell from a lens or pose error (ci-small rendered with 0.5 ms jitter: ten
times the error of a synchronised session).

Here every sample is formed at one instant, the reference camera's frame time (or, where the
reference has no frame, the time its frame would have had), and every other camera's markers A, B,
C are interpolated to that instant from its own frames bracketing it (:func:`interpolate_at`):
in the image, by the cubic through the two bracketing frames and their outer neighbours
(``method="cubic"``, the default; ten times closer to the true projection than ``"linear"``,
between the two bracketing frames only, on the renderer's exact projections). A view
is interpolated only from frames that are consecutive (no dropped frame between, at most
``max_gap_periods`` apart) and consistent (no marker jumps by more than twice the wand's length,
A and C not exchanged between them); otherwise, within ``nearest_periods`` of the nearest frame,
the view is extrapolated from that frame and its consecutive neighbours on the other side, or,
where it has none, the nearest frame is kept as it is; else the view is left out of that sample.
A marker missing in one of the frames is never interpolated across: it is extrapolated (or taken
from the nearest frame) within ``nearest_periods``, else left out.

The camera's frame times are first put on the reference clock: the whole-frame offset
(:mod:`wandcal.sync.offsets`) and the fractional shift and rate error found from the wand
(:mod:`wandcal.sync.clock`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import (check_array, check_bool, check_choice, check_int, check_number, check_positive,
                                  describe)
from wandcal.calib.observations import WandObservations

__all__ = ["SubframeConfig", "EXACT", "INTERPOLATED", "EXTRAPOLATED", "NEAREST", "DROPPED", "NONE",
           "interpolate_at", "sample_instants", "match_subframe"]

log = logging.getLogger(__name__)

NONE, DROPPED, NEAREST, EXTRAPOLATED, INTERPOLATED, EXACT = 0, -1, 1, 2, 3, 4
"""How :func:`interpolate_at` formed a view: no frame near the instant (``NONE``), a frame within
half a period that could not be used (``DROPPED``), the nearest frame as it is (``NEAREST``),
extrapolated from the nearest frame and its neighbours on the other side (``EXTRAPOLATED``),
interpolated (``INTERPOLATED``), a frame at the instant itself (``EXACT``, within :data:`EXACT_S`)."""
EXACT_S = 1e-7
"""A frame this close to the instant (s) is taken as it is: the reference's own frames, and cameras
whose time stamps agree (hardware synchronised, the renderer without jitter)."""
COUNTS = {"n_exact": EXACT, "n_interpolated": INTERPOLATED, "n_extrapolated": EXTRAPOLATED, "n_nearest": NEAREST,
          "n_dropped": DROPPED}
"""The views of each kind that :func:`match_subframe` counts per camera."""
MAX_STEP_LENGTHS = 2.0
"""Frames whose markers move by more than this many wand image lengths (|AC|) between them are not
interpolated between (a wand found elsewhere, a marker mistaken for another)."""
METHODS = ("linear", "cubic")
REFINE_MODES = ("auto", "off")
@dataclass(frozen=True)
class SubframeConfig:
    """How time-stamped cameras are matched below one frame.

    Attributes
    ----------
    interpolate : bool
        Form each sample at one instant and interpolate the other cameras to it (default True);
        False: frames within the matching tolerance of each other are grouped, each camera's as
        it is (:func:`wandcal.sync.match.group_by_time`).
    method : {"linear", "cubic"}
        ``"cubic"`` (default): the cubic through the two bracketing frames and one more on each
        side (a quadratic where one outer frame is missing or not consecutive, linear where
        both are); ``"linear"``: between the two bracketing frames. Measured on ci-small's
        exact projections with 0.5 ms jitter: cubic 0.0006 px median error, linear 0.007 px;
        rendered and detected (0.008 px RMS detection noise), the calibration with cubic is
        within 1.3 times a synchronised session's errors, with linear within 3 times. With 0.2 px
        of noise the two are alike (0.23 px).
    max_gap_periods : float
        Bracketing frames further apart than this (frame periods of the camera, > 1) are not
        consecutive: a frame was dropped between them. Default 1.5.
    nearest_periods : float
        A view that cannot be interpolated is extrapolated from the camera's nearest frame and
        its neighbours (or that frame is kept as it is) when the frame lies within this (frame
        periods, in [0, 0.5]) of the instant. Default 0.1 (3.3 ms at 30 Hz: 3 sigma of 0.5 ms
        jitter on two clocks is 2.1 ms).
    refine : {"auto", "off"}
        ``"auto"`` (default): estimate each camera's fractional shift (and rate error) from the
        wand and apply it when it improves the epipolar consistency by ``min_improvement``.
    max_shift_periods : float
        Fractional shifts searched either side of the whole-frame offset (frame periods, in
        (0, 1]). Default 0.5.
    min_improvement : float
        Relative decrease of the median Sampson distance needed to apply a shift (in (0, 1)).
        Default 0.15. Measured on ci-small tracks (300 frames, 4 seeds, 0.5-1 ms jitter, 0 or
        0.2 px noise): with jitter only (true shift 0) the best shift improves it by at most 6 %;
        a true shift of 0.05 period by 27 % (median, 0.2 px noise; 96 % without noise), 0.1 period
        52 %, 0.3 period 82 %. The real two-camera recording: 51 % (a 5.2 ms shift at 40 Hz).
    min_rate_frames : int
        Three-marker (or 2-marker) frames the partner must have over the camera's span for a rate
        error to be estimated (the slope of the best shifts over stretches of the session, at
        least four). Default 800. A single LED's from 160 (``LED_RATE_FRAMES``,
        :mod:`wandcal.sync.clock`).
    refine_frames : int
        Partner frames used to score each shift (at most; every k-th). Default 800.
    threshold_px : float
        Sampson distance (px) of an inlier of the robust fit (:func:`epipolar_distances`).
        Default 2.0.
    keep_clocks : tuple of str
        Cameras whose clocks are not refined: their frame times are used as they are (after the
        whole-frame offset). Default none. :func:`wandcal.stages.calibrate.run_calibrate` reads the
        observations again with a camera here when the bundle adjustment, with its lens model,
        fits better without the shift the epipolar check applied.
    """

    interpolate: bool = True
    method: str = "cubic"
    max_gap_periods: float = 1.5
    nearest_periods: float = 0.1
    refine: str = "auto"
    max_shift_periods: float = 0.5
    min_improvement: float = 0.15
    min_rate_frames: int = 800
    refine_frames: int = 800
    threshold_px: float = 2.0
    keep_clocks: tuple = ()

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "interpolate", check_bool(self.interpolate, "interpolate"))
        check_choice(self.method, "method", METHODS)
        check_choice(self.refine, "refine", REFINE_MODES)
        set_(self, "max_gap_periods", check_number(self.max_gap_periods, "max_gap_periods", gt=1))
        set_(self, "nearest_periods", check_number(self.nearest_periods, "nearest_periods", ge=0, le=0.5))
        set_(self, "max_shift_periods", check_number(self.max_shift_periods, "max_shift_periods", gt=0, le=1))
        set_(self, "min_improvement", check_number(self.min_improvement, "min_improvement", gt=0, lt=1))
        set_(self, "threshold_px", check_positive(self.threshold_px, "threshold_px"))
        for name in ("min_rate_frames", "refine_frames"):
            set_(self, name, check_int(getattr(self, name), name, ge=1))
        if not (isinstance(self.keep_clocks, tuple) and all(isinstance(n, str) for n in self.keep_clocks)):
            raise ValueError(f"keep_clocks must be a tuple of camera names, got {describe(self.keep_clocks)}")


def _towards_a(v: np.ndarray) -> np.ndarray:
    """(n, 2) the wand's direction towards A in views (n, 3, 2): ``A - C``, else ``A - B``, else
    ``B - C``, whichever markers the view has; NaN with fewer than two."""
    out = v[:, 0] - v[:, 2]
    for d in (v[:, 0] - v[:, 1], v[:, 1] - v[:, 2]):
        out = np.where(np.isfinite(out).all(axis=-1, keepdims=True), out, d)
    return out


def _consistent(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) bool: views ``b`` follow ``a`` (n, 3, 2) closely enough to be interpolated between.

    They share a marker, none moves by more than :data:`MAX_STEP_LENGTHS` times the wand's image
    length, and the wand does not turn by 90 degrees or more between them (:func:`_towards_a`;
    A and C exchanged turn it by 180).
    """
    with np.errstate(invalid="ignore"):
        length = np.fmax(np.linalg.norm(a[:, 2] - a[:, 0], axis=-1), np.linalg.norm(b[:, 2] - b[:, 0], axis=-1))
        step = np.linalg.norm(b - a, axis=-1)  # (n, 3), NaN where a marker is missing
        bad = ~np.isfinite(step).any(axis=1)
        limit = np.where(np.isfinite(length), MAX_STEP_LENGTHS * length, np.inf)
        bad |= np.any(step > limit[:, None], axis=1)
        bad |= np.sum(_towards_a(a) * _towards_a(b), axis=-1) <= 0
    return ~bad


def interpolate_at(time_s, uv, at_s, period_s: float, frames=None, config: SubframeConfig = SubframeConfig(),
                   nearest: bool = True) -> tuple:
    """One camera's markers at given instants, from the frames that bracket each.

    Parameters
    ----------
    time_s : (n,) array_like
        The camera's frame times (s) on the clock of ``at_s``, strictly increasing.
    uv : (n, 3, 2) array_like
        Markers A, B, C (px) at those frames, NaN where missing.
    at_s : (m,) array_like
        The instants (s).
    period_s : float
        The camera's frame period (s, > 0).
    frames : (n,) array_like of int, optional
        Its frame numbers: bracketing frames must then also be numbered consecutively.
    config : SubframeConfig
        ``method``, ``max_gap_periods``, ``nearest_periods``.
    nearest : bool
        Keep the nearest frame as it is where nothing else is possible (default True).

    Returns
    -------
    uv_at : (m, 3, 2) float64
        Interpolated between the bracketing frames where they are linked (consecutive and
        consistent, :func:`_consistent`; ``method``: cubic through four frames, else a quadratic
        through three, else linear); otherwise, within ``nearest_periods`` of the nearest frame,
        extrapolated from it and its linked neighbours on the other side (three frames, or two),
        else that frame as it is (``nearest``). A marker missing in one of the frames is never
        interpolated across: it is extrapolated or taken from the nearest frame within
        ``nearest_periods``, else NaN. NaN where there is no view.
    how : (m,) int8
        :data:`EXACT`, :data:`INTERPOLATED`, :data:`EXTRAPOLATED`, :data:`NEAREST`,
        :data:`DROPPED` (a frame within half a period that could not be used) or :data:`NONE`.

    Raises
    ------
    ValueError
        Times not strictly increasing, shapes that do not match, or a period that is not positive.
    """
    t = np.asarray(time_s, np.float64).ravel()
    uv = check_array(uv, (t.size, 3, 2), "uv", finite=False)
    at = np.asarray(at_s, np.float64).ravel()
    if t.size > 1 and np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ValueError(f"time_s must be strictly increasing, got {t[i]!r} then {t[i + 1]!r} at index {i}")
    period_s = check_positive(period_s, "period_s")
    return _interpolate(t, uv, _links(t, uv, frames, period_s, config), at, period_s, config, nearest)


def _interpolate(t, uv, link, at, period_s, config, nearest) -> tuple:
    """:func:`interpolate_at` on checked arrays, ``link`` from :func:`_links`."""
    out = np.full((at.size, 3, 2), np.nan)
    how = np.full(at.size, NONE, np.int8)
    if t.size == 0 or at.size == 0:
        return out, how
    n = t.size
    i = np.clip(np.searchsorted(t, at, side="right") - 1, 0, n - 1)  # t[i] <= at where possible
    j = np.minimum(i + 1, n - 1)
    d_i, d_j = np.abs(at - t[i]), np.abs(t[j] - at)
    near = np.where(d_j < d_i, j, i)
    d_near = np.minimum(d_i, d_j)
    exact = d_near <= EXACT_S
    cubic = config.method == "cubic"
    val, ok = _through(t, uv, link, i, 2, at, (t[i] <= at) & (at < t[j]) & ~exact)
    if cubic:  # the cubic through i - 1 .. i + 2, else a quadratic with i and i + 1, else linear
        for first, count in ((i, 3), (i - 1, 3), (i - 1, 4)):
            v, done = _through(t, uv, link, first, count, at, ok)
            val = np.where(done[:, None, None] & np.isfinite(v), v, val)
    close = (d_near <= config.nearest_periods * period_s) & ~exact
    after = at > t[near]
    ext = np.full_like(val, np.nan)
    for k in ((3, 2) if cubic else (2,)):  # from the nearest frame and its neighbours away from the instant
        e, _ = _through(t, uv, link, np.where(after, near - (k - 1), near), k, at, close)
        ext = np.where(np.isnan(ext), e, ext)
    raw = np.where((close & nearest)[:, None, None], uv[near], np.nan)
    fill = np.where(np.isnan(ext), raw, ext)
    val = np.where(np.isnan(val), fill, val)
    interp = ok & np.isfinite(val).any(axis=(1, 2))
    out[interp] = val[interp]
    how[interp] = INTERPOLATED
    extrap = ~interp & close & np.isfinite(ext).any(axis=(1, 2))
    out[extrap] = fill[extrap]
    how[extrap] = EXTRAPOLATED
    keep = ~interp & ~extrap & (exact | (nearest & close)) & np.isfinite(uv[near]).any(axis=(1, 2))
    out[keep] = uv[near[keep]]
    how[keep & exact] = EXACT
    how[keep & ~exact] = NEAREST
    how[(how == NONE) & (d_near <= 0.5 * period_s)] = DROPPED
    return out, how


def _links(t, uv, frames, period_s, config) -> np.ndarray:
    """(n - 1,) bool: frames ``k`` and ``k + 1`` are consecutive and consistent."""
    if t.size < 2:
        return np.zeros(0, bool)
    link = np.diff(t) <= config.max_gap_periods * period_s
    if frames is not None:
        link &= np.diff(np.asarray(frames, np.int64).ravel()) == 1
    return link & _consistent(uv[:-1], uv[1:])


def _through(t, uv, link, start, count, at, rows) -> tuple:
    """The polynomial through frames ``start .. start + count - 1`` (Lagrange, at their own times)
    at ``at``, for the ``rows`` where those frames exist and are linked: ``(m, 3, 2)`` values (NaN
    elsewhere, and for a marker missing in one of the frames) and the ``(m,)`` rows done."""
    n, m = t.size, at.size
    out = np.full((m, 3, 2), np.nan)
    can = rows & (start >= 0) & (start + count - 1 <= n - 1)
    for k in range(count - 1):
        can[can] &= link[start[can] + k]
    if not can.any():
        return out, can
    idx = start[can, None] + np.arange(count)[None, :]  # (q, count)
    ts, x = t[idx], at[can]
    weight = np.ones_like(ts)
    for a in range(count):
        for b in range(count):
            if a != b:
                weight[:, a] *= (x - ts[:, b]) / (ts[:, a] - ts[:, b])
    out[can] = np.einsum("qk,qkmc->qmc", weight, uv[idx])
    return out, can


def sample_instants(ref_time_s, all_times_s, period_s: float) -> tuple:
    """The instants of the samples: the reference camera's frame times and the times its missing
    frames would have had.

    Parameters
    ----------
    ref_time_s : (n_r,) array_like
        The reference camera's frame times (s), strictly increasing, at least one.
    all_times_s : sequence of (n_c,) array_like
        Every camera's frame times (s) on the reference clock.
    period_s : float
        The frame period (s) of the grid.

    Returns
    -------
    instants_s : (m,) float64
        Increasing: one per slot of the reference's frame grid (a line fitted to its times) that
        any camera has a frame in; the reference's own time where it has a frame there.
    is_ref : (m,) bool
        The instant is a reference frame's time.
    """
    tr = np.asarray(ref_time_s, np.float64)
    s_ref = np.round((tr - tr[0]) / period_s)
    slope, intercept = (np.polyfit(s_ref, tr, 1) if np.ptp(s_ref) > 0 else (period_s, tr[0]))
    slope = slope if slope > 0 else period_s
    s_ref = np.round((tr - intercept) / slope).astype(np.int64)
    s_all = np.unique(np.concatenate([np.round((np.asarray(t, np.float64) - intercept) / slope).astype(np.int64)
                                      for t in all_times_s] + [s_ref]))
    slots, first = np.unique(s_ref, return_index=True)
    at = intercept + slope * s_all.astype(np.float64)
    pos = np.searchsorted(slots, s_all)
    is_ref = (pos < slots.size) & (slots[np.minimum(pos, slots.size - 1)] == s_all)
    at[is_ref] = tr[first[pos[is_ref]]]
    order = np.argsort(at, kind="stable")
    return at[order], is_ref[order]


def match_subframe(names, times, uvs, periods, reference: int, frames=None,
                   config: SubframeConfig = SubframeConfig()) -> tuple:
    """Samples at the reference camera's instants, every camera interpolated to them.

    Parameters
    ----------
    names : sequence of str
    times : sequence of (n_c,) array_like
        Each camera's frame times (s) on the reference clock (offsets and clock fits applied),
        any order.
    uvs : sequence of (n_c, 3, 2) array_like
        Markers A, B, C (px), NaN where missing.
    periods : sequence of float
        Each camera's frame period (s); the reference's is the grid's.
    reference : int
        Index of the reference camera (must have a frame).
    frames : sequence of (n_c,) int, optional
        Frame numbers (consecutive frames must then be numbered consecutively).
    config : SubframeConfig

    Returns
    -------
    obs : WandObservations
        ``frames`` are sample ids 0..n-1 in time order; samples where some camera has a view.
    counts : dict camera -> dict
        Views of each kind (:data:`COUNTS`: ``n_exact``, ``n_interpolated``, ``n_extrapolated``,
        ``n_nearest``, ``n_dropped``).
    instants_s : (n,) float64
        The samples' instants (s, reference clock).
    """
    names = list(names)
    order = [np.argsort(np.asarray(t, np.float64), kind="stable") for t in times]
    ts = [np.asarray(t, np.float64)[o] for t, o in zip(times, order)]
    us = [np.asarray(u, np.float64).reshape(-1, 3, 2)[o] for u, o in zip(uvs, order)]
    fs = [None] * len(names) if frames is None else [np.asarray(f, np.int64)[o] for f, o in zip(frames, order)]
    ts, us, fs = zip(*[_strictly_increasing(t, u, f) for t, u, f in zip(ts, us, fs)]) if names else ((), (), ())
    at, _ = sample_instants(ts[reference], ts, periods[reference])
    uv = np.full((len(names), at.size, 3, 2), np.nan)
    counts = {}
    for k, name in enumerate(names):
        uv[k], how = interpolate_at(ts[k], us[k], at, periods[k], fs[k], config)
        counts[name] = {key: int(np.sum(how == code)) for key, code in COUNTS.items()}
    keep = np.isfinite(uv).any(axis=(0, 2, 3))
    log.info("matched %d cameras at %s's instants (%s): %d samples; interpolated %s", len(names), names[reference],
             config.method, int(keep.sum()), ", ".join(f"{n} {c['n_interpolated']}" for n, c in counts.items()))
    return WandObservations(tuple(names), np.arange(int(keep.sum())), uv[:, keep]), counts, at[keep]


def _strictly_increasing(t, uv, f) -> tuple:
    """The first frame of each run of equal times (sorted input)."""
    if t.size < 2:
        return t, uv, f
    keep = np.r_[True, np.diff(t) > 0]
    return t[keep], uv[keep], None if f is None else f[keep]
