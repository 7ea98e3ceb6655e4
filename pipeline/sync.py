"""Matching cameras in time (the synchronizer). Issue 6 extends this with frame offsets and
interpolation; here: grouping frames of all cameras by timestamp within a tolerance."""

from __future__ import annotations

import numpy as np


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
