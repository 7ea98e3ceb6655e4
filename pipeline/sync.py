"""Matching cameras in time (the synchronizer). Issue 6 extends this with frame offsets and
interpolation; here: nearest-timestamp pairing within a tolerance."""

from __future__ import annotations

import numpy as np


def match_nearest_times(t_ref_s, t_other_s, tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Pair each reference time with the nearest other time, one to one, within a tolerance.

    Parameters
    ----------
    t_ref_s, t_other_s : (n,), (m,) array_like
        Sorted timestamps in seconds (one camera's frames each).
    tolerance_s : float
        Largest accepted time difference, e.g. a fifth of the frame period.

    Returns
    -------
    idx_ref, idx_other : int arrays of equal length
        Matched indices; an "other" frame is used at most once (the nearer reference wins).
    """
    t_ref = np.asarray(t_ref_s, dtype=np.float64)
    t_oth = np.asarray(t_other_s, dtype=np.float64)
    if tolerance_s <= 0:
        raise ValueError(f"tolerance_s must be positive, got {tolerance_s}")
    if t_ref.size == 0 or t_oth.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    if np.any(np.diff(t_ref) < 0) or np.any(np.diff(t_oth) < 0):
        raise ValueError("timestamps must be sorted in increasing order")
    j = np.clip(np.searchsorted(t_oth, t_ref), 1, max(t_oth.size - 1, 1))
    j0 = np.maximum(j - 1, 0)
    j = np.where(np.abs(t_oth[j0] - t_ref) <= np.abs(t_oth[np.minimum(j, t_oth.size - 1)] - t_ref), j0,
                 np.minimum(j, t_oth.size - 1))
    dt = np.abs(t_oth[j] - t_ref)
    ok = dt <= tolerance_s
    i_ref, i_oth, dt = np.flatnonzero(ok), j[ok], dt[ok]
    order = np.lexsort((dt, i_oth))  # per other frame, the nearest reference first
    first = np.ones(order.size, dtype=bool)
    first[1:] = i_oth[order][1:] != i_oth[order][:-1]
    keep = np.sort(order[first])
    return i_ref[keep], i_oth[keep]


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
