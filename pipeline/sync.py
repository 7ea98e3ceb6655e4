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
