"""Matching cameras in time (the synchronizer). Issue 6 extends this with frame offsets and
interpolation; here: grouping frames of all cameras by timestamp within a tolerance, or by equal
frame numbers (hardware sync)."""

from __future__ import annotations

import logging

import numpy as np

from calib.observations import WandObservations

__all__ = ["group_by_time", "synchronize"]

log = logging.getLogger(__name__)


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


def synchronize(tracks: dict, tolerance_frac: float = 0.25) -> WandObservations:
    """Match the cameras' wand images in time: the samples of the calibration.

    Parameters
    ----------
    tracks : dict camera -> (frames, time_s, uv)
        Per camera: ``frames`` (n,) int frame numbers, ``time_s`` (n,) float seconds or None,
        ``uv`` (n, 3, 2) pixels of A, B, C (NaN where a marker is missing).
    tolerance_frac : float
        When every camera has timestamps, frames are simultaneous when they lie within this
        fraction of the shortest median frame period (:func:`group_by_time`).

    Returns
    -------
    WandObservations
        Cameras in the order of ``tracks``. Matched by time: ``frames`` are sample ids 0..n-1 in
        time order. Otherwise (hardware sync): equal frame numbers are simultaneous and
        ``frames`` are those numbers. A dropped frame leaves a gap; it never shifts the pairing.
    """
    if not 0.0 < tolerance_frac < 0.5:
        raise ValueError(f"tolerance_frac must be in (0, 0.5), got {tolerance_frac}")
    names = list(tracks)
    frames = [np.asarray(tracks[n][0], np.int64) for n in names]
    uvs = [np.asarray(tracks[n][2], np.float64).reshape(-1, 3, 2) for n in names]
    times = [None if tracks[n][1] is None else np.asarray(tracks[n][1], np.float64) for n in names]
    timed = all(t is not None and np.all(np.isfinite(t)) for t in times) and any(f.size for f in frames)
    if timed:
        periods = [np.median(np.diff(np.sort(t))) for t in times if t.size > 1]
        periods = [p for p in periods if p > 0]
        tol = tolerance_frac * min(periods) if periods else 1e-3
        groups = group_by_time(times, tol)
        uv = np.full((len(names), groups.shape[1], 3, 2), np.nan)
        for k in range(len(names)):
            has = groups[k] >= 0
            uv[k, has] = uvs[k][groups[k, has]]
        log.info("matched %d cameras by time_s (tolerance %.4f s): %d samples", len(names), tol, groups.shape[1])
        return WandObservations(tuple(names), np.arange(groups.shape[1]), uv)
    all_frames = np.unique(np.concatenate(frames)) if frames else np.zeros(0, np.int64)
    uv = np.full((len(names), all_frames.size, 3, 2), np.nan)
    for k in range(len(names)):
        uv[k, np.searchsorted(all_frames, frames[k])] = uvs[k]
    return WandObservations(tuple(names), all_frames, uv)
