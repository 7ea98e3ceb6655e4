"""Blobs whose shape says they are not one marker at one place: fused markers and long streaks.

A wand pointing at a camera puts two of its markers on nearly the same pixels: they *fuse* into
one blob whose centroid lies between them, a place no marker is. A marker moving fast during the
exposure smears into a *streak*; its centroid is the marker's mean position over the exposure,
which strays from the mid-exposure position as the path curves (by ``s^2 / (24 R)`` px for a
streak of length ``s`` on a path of radius ``R``: 0.03 px at s = 6, 0.3 px at s = 20 for R = 60
px, measured below). Neither is a measurement to trust, and a frame showing one must not be
measured as if the wand were whole.

:func:`elongated_blobs` finds them in one frame. The blob detector
(:func:`wandcal.detectors.blobs.detect_blobs`) already drops every component with circularity
below :attr:`~wandcal.detectors.blobs.BlobConfig.min_circularity` (0.5 by default: a streak longer
than six times the marker's own standard deviation across it, about 1.5 marker diameters; two
equal markers more than 3.5 of those sigmas apart); those are found again here, the detector run
with no circularity filter, and each is *streak* or *fused*. Blobs the detector keeps but whose
circularity is under :data:`CHECK_CIRCULARITY` are checked for the fused signature too (a pair
overlapping by more than half is round enough to pass the filter).

Fused or streak: the profile along the blob's major axis is the marker's own profile convolved
with a box of length ``s`` (a streak) or with two points ``d`` apart (two fused markers).
Cumulants add under convolution, so with the marker's own variance and fourth cumulant taken
from the minor axis (the marker is round), the excess along the major axis, ``V = var_major -
var_minor`` and ``k4 = k4_major - k4_minor``, has ``rho = -k4 / V^2`` = 1.2 for a box and 2 for
two equal points (``6 - 1 / (w (1 - w))`` for weights ``w, 1 - w``: 1.24 at 0.3/0.7).
:data:`FUSED_RHO` = 1.6 lies between. Measured on rendered blobs (the renderer's disks of
radius 3 px, PSF 0.8 px, 2 DN noise; ``tests/detectors/test_blob_shapes.py``): streaks of 6 to
20 px rho 1.22-1.30, saturated ones (clipped at 255) 1.29-1.50 once dropped (10 px and more);
fused equal pairs 4 to 7 px apart 1.97-2.45, pairs at 1 : 0.6 brightness 1.72-2.80. On ci-small
(seed 5) every blob the ground truth shows to be two markers was dropped or flagged (rho 1.69
and more for 95 %) and no single marker was flagged (all single markers have circularity >=
0.95). A saturated blob's profile is clipped, which is not a convolution: a kept blob with a flat
top (:data:`SATURATED_PIXELS` pixels at its peak) is not tested (on the stress preset's 8 ms blur
many single saturated streaks reach rho 2).

:func:`untrusted_frames` then decides, per camera, which frames the elongated blobs spoil: set
aside the ones that stay put (a static elongated reflection, learned as the static distractors
are), a frame is spoiled when one lies on or next to the identified wand (so it is, or hides, one
of its markers) or when no wand was identified there at all (then it says why).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from wandcal.calib.checks import check_instance
from wandcal.detectors.blobs import BlobConfig, _threshold_level, detect_blobs, to_grey
from wandcal.detectors.distractors import is_static, learn_static_blobs

__all__ = ["CHECK_CIRCULARITY", "ELONGATED_COLUMNS", "FUSED", "FUSED_RHO", "KINDS", "MIN_EXCESS", "SATURATED_PIXELS",
           "STREAK", "elongated_blobs", "shape_moments", "untrusted_frames"]

ELONGATED_COLUMNS = ("u", "v", "kind", "sigma_major_px")
"""Columns of :func:`elongated_blobs`'s array: centre (px), :data:`FUSED` or :data:`STREAK`, and
the standard deviation of the blob's light along its major axis (px)."""
FUSED = 1.0
STREAK = 2.0
KINDS = {FUSED: "fused", STREAK: "streak"}
"""The skip reason of each kind (detect_report.json ``skipped``)."""
CHECK_CIRCULARITY = 0.7
"""Kept blobs less round than this are checked for the fused signature: two equal markers 3 px
apart (radius 3 px) have 0.75, 4 px apart 0.66; single sharp markers on ci-small have >= 0.95."""
MIN_EXCESS = 1.2
"""...and only when their excess variance along the major axis is at least this many times the
minor axis's variance (``V / var_minor``; below it rho is dominated by the marker's own shape:
measured 1.6-3.4 on single blurred markers of the stress preset with 0.4-0.9)."""
FUSED_RHO = 1.6
"""``rho`` (module docstring) from which an elongated blob is two fused markers rather than a streak."""
SATURATED_PIXELS = 3
"""A blob with at least this many pixels at its peak value has a flat, clipped top."""
NEAR_WAND_PX = 3.0
"""An elongated blob spoils a frame whose wand passes within this many pixels plus twice the
blob's major sigma of its centre."""


def shape_moments(grey: np.ndarray, u: float, v: float, area: float, level: float, background: float,
                  grow_px: int = 1) -> tuple | None:
    """``(circularity, excess, rho, sigma_major_px, saturated)`` of the component above ``level``
    at ``(u, v)`` (module docstring), or None when no pixel above the level is near there.

    The moments are intensity-weighted (``grey - background``) over the component grown by
    ``grow_px`` (less other components), as the blob detector's centre; ``excess`` is ``V /
    var_minor``.
    """
    h, w = grey.shape
    half = 2 * int(math.ceil(math.sqrt(max(area, 1.0)))) + grow_px + 3
    iu, iv = int(round(u)), int(round(v))
    x0, y0, x1, y1 = max(iu - half, 0), max(iv - half, 0), min(iu + half + 1, w), min(iv + half + 1, h)
    patch = grey[y0:y1, x0:x1]
    n, labels = cv2.connectedComponents((patch > level).astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    ys, xs = np.nonzero(labels)
    k = int(np.argmin((xs + x0 - u) ** 2 + (ys + y0 - v) ** 2))
    j = labels[ys[k], xs[k]]
    own = (labels == j).astype(np.uint8)
    if grow_px:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
        region = cv2.dilate(own, kernel).astype(bool) & ~((labels != 0) & (labels != j))
    else:
        region = own.astype(bool)
    ry, rx = np.nonzero(region)
    wgt = patch[ry, rx].astype(np.float64) - background
    total = wgt.sum()
    if not total > 0:
        return None
    xc, yc = (wgt * rx).sum() / total, (wgt * ry).sum() / total
    dx, dy = rx - xc, ry - yc
    cov = np.array([[(wgt * dx * dx).sum(), (wgt * dx * dy).sum()], [0.0, (wgt * dy * dy).sum()]]) / total
    cov[1, 0] = cov[0, 1]
    _, vec = np.linalg.eigh(cov)
    p, q = dx * vec[0, 1] + dy * vec[1, 1], dx * vec[0, 0] + dy * vec[1, 0]
    v_major, v_minor = (wgt * p * p).sum() / total, (wgt * q * q).sum() / total
    k4_major = (wgt * p ** 4).sum() / total - 3.0 * v_major ** 2
    k4_minor = (wgt * q ** 4).sum() / total - 3.0 * v_minor ** 2
    excess = v_major - v_minor
    rho = -(k4_major - k4_minor) / excess ** 2 if excess > 0 else math.nan
    circularity = math.sqrt(max(v_minor + 1.0 / 12.0, 0.0) / (v_major + 1.0 / 12.0)) if v_major > -1.0 / 12.0 else 0.0
    values = patch[own.astype(bool)]
    saturated = int(np.count_nonzero(values == values.max())) >= SATURATED_PIXELS
    return (circularity, excess / v_minor if v_minor > 0 else math.inf, rho, math.sqrt(max(v_major, 0.0)),
            saturated)


def _rows_not_in(rows: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """The rows of ``rows`` whose (u, v) are not those of a row of ``kept`` (the detector computes a
    blob's centre alike whatever its filters keep)."""
    if rows.shape[0] == 0 or kept.shape[0] == 0:
        return rows
    have = {(float(a), float(b)) for a, b in kept[:, :2].tolist()}
    return rows[[(float(a), float(b)) not in have for a, b in rows[:, :2].tolist()]]


def elongated_blobs(image, blobs: np.ndarray | None = None, config: BlobConfig | None = None) -> np.ndarray:
    """The fused markers and long streaks of one frame (module docstring).

    Parameters
    ----------
    image : (h, w) or (h, w, 3) array_like
        The frame, as :func:`wandcal.detectors.blobs.detect_blobs` takes it.
    blobs : (n, 4) ndarray, optional
        ``detect_blobs(image, config)`` when already computed.
    config : BlobConfig, optional

    Returns
    -------
    (m, 4) float64
        Columns :data:`ELONGATED_COLUMNS`; ``(0, 4)`` when there are none.
    """
    config = BlobConfig() if config is None else check_instance(config, BlobConfig, "config")
    grey = np.ascontiguousarray(to_grey(image))
    if blobs is None:
        blobs = detect_blobs(grey, config)
    dropped = np.zeros((0, 4))
    if config.min_circularity > 0:
        dropped = _rows_not_in(detect_blobs(grey, dataclasses.replace(config, min_circularity=0.0)), blobs)
    borderline = np.zeros((0, 4))
    if config.min_circularity < CHECK_CIRCULARITY and blobs.shape[0]:
        borderline = _rows_not_in(blobs, detect_blobs(grey, dataclasses.replace(config,
                                                                                 min_circularity=CHECK_CIRCULARITY)))
    if not (dropped.shape[0] or borderline.shape[0]):
        return np.zeros((0, 4))
    level, background = _threshold_level(grey, config)
    out = []
    for rows, is_dropped in ((dropped, True), (borderline, False)):
        for u, v, area, _ in rows.tolist():
            m = shape_moments(grey, u, v, area, level, background, config.grow_px)
            if m is None:
                continue
            _, excess, rho, sigma_major, saturated = m
            fused = math.isfinite(rho) and rho >= FUSED_RHO
            if is_dropped:
                out.append((u, v, FUSED if fused else STREAK, sigma_major))
            elif fused and excess >= MIN_EXCESS and not saturated:
                out.append((u, v, FUSED, sigma_major))
    out.sort(key=lambda r: (r[1], r[0]))
    return np.array(out, np.float64).reshape(-1, 4)


def _distance_to_wand(points: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(k,) distance (px) of ``points`` (k, 2) to the polyline through a wand's markers ``uv`` (3, 2),
    NaN rows left out (a single point's distance when one marker is left)."""
    pts = uv[np.all(np.isfinite(uv), axis=1)]
    if pts.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    d = np.min(np.linalg.norm(points[:, None, :] - pts[None, :, :], axis=2), axis=1)
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return d


def untrusted_frames(track, elongated, *, static_radius_px: float = 1.0, static_min_fraction: float = 0.3,
                     static_min_frames: int = 20, keep_reasons=("b_fraction not estimable",)):
    """One camera's wand track without the frames its elongated blobs spoil (module docstring).

    Parameters
    ----------
    track : WandTrack, EndsTrack or LedTrack
        The camera's identification (``frames``, ``uv``, ``indices``, ``confidence``, ``reasons``,
        and ``segment`` for the tracks that have one).
    elongated : sequence of (m_i, 4) arrays
        :func:`elongated_blobs` of each of the track's frames.
    static_radius_px, static_min_fraction, static_min_frames
        As :class:`wandcal.detectors.wand.WandConfig`'s: elongated blobs that stay put (a static
        reflection) are set aside.
    keep_reasons : tuple of str
        Skip reasons that are kept even when the frame shows an elongated blob.

    Returns
    -------
    track : the same type as ``track``
        With the spoiled wand frames removed (uv NaN, indices -1) and the reason of every frame
        showing an elongated blob "fused" or "streak" (fused when it shows both).
    dropped : (n,) bool
        The frames whose wand was removed.
    """
    n = track.frames.size
    if len(elongated) != n:
        raise ValueError(f"elongated must hold one array per frame ({n}), got {len(elongated)}")
    dropped = np.zeros(n, bool)
    if not any(e.shape[0] for e in elongated):
        return track, dropped
    static = np.zeros((0, 3))
    if n >= static_min_frames:
        static = learn_static_blobs([e[:, :2] for e in elongated], radius_px=static_radius_px,
                                    min_fraction=static_min_fraction)
    reasons = list(track.reasons)
    found = track.found
    changed = False
    for t, e in enumerate(elongated):
        if e.shape[0] == 0:
            continue
        if static.shape[0]:
            e = e[~is_static(e[:, :2], static)]
            if e.shape[0] == 0:
                continue
        kind = KINDS[FUSED] if np.any(e[:, 2] == FUSED) else KINDS[STREAK]
        if found[t]:
            near = _distance_to_wand(e[:, :2], track.uv[t]) <= NEAR_WAND_PX + 2.0 * e[:, 3]
            if not near.any():
                continue
            kind = KINDS[FUSED] if np.any(e[near, 2] == FUSED) else KINDS[STREAK]
            dropped[t] = True
        elif reasons[t] in keep_reasons:
            continue
        if reasons[t] != kind:
            reasons[t], changed = kind, True
    if not (changed or dropped.any()):
        return track, dropped
    uv, idx, conf = track.uv.copy(), track.indices.copy(), track.confidence.copy()
    uv[dropped], idx[dropped], conf[dropped] = np.nan, -1, 0.0
    fields = {"uv": uv, "indices": idx, "confidence": conf, "reasons": tuple(reasons)}
    if hasattr(track, "segment"):
        seg = track.segment.copy()
        seg[dropped] = -1
        fields["segment"] = seg
    return dataclasses.replace(track, **fields), dropped
